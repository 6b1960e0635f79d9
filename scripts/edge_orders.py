"""Split how aberrations move a sensor's decision edges into odd and even orders, and into its terms.

The argmax accuracy under aberration is what the edges' shifts leave (``edge_shift_rms_waves`` of
``piston evaluate-odnn``). This script draws ``--benches`` aberration realisations, calibrates the
sensor on each and on its mirror image (the same modes with opposite signs) and prints
:func:`odnn.evaluation.edge_shift_orders`: the odd part of the shifts (first order and up), the even
part (second order and up), and what the bench's mean energies and its fringe terms each do alone::

    python scripts/edge_orders.py --sensor robust --subpixels 1 --aberration-waves 0.05
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

from odnn.evaluation import edge_shift_orders
from odnn.io import atomic_write_text
from odnn.sensor_io import load_sensor


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sensor", default="robust", help="a sensor file or a shipped name")
    parser.add_argument("--pixels", choices=("point", "block", "square"), default=None,
                        help="pixel model to read the layers in (default: the file's)")
    parser.add_argument("--subpixels", type=int, default=None, help="samples per neuron side (default: the file's)")
    parser.add_argument("--aberration-waves", type=float, default=0.05, help="RMS aberration per sub-aperture, waves")
    parser.add_argument("--benches", type=int, default=250, help="aberration realisations")
    parser.add_argument("--seed", type=int, default=12, help="seed of the realisations")
    parser.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    if args.benches < 1 or not 0 < args.aberration_waves <= 0.5:
        parser.error("--benches must be >= 1 and --aberration-waves in (0, 0.5]")
    start = time.perf_counter()
    try:
        sensor = load_sensor(args.sensor, pixels=args.pixels, subpixels=args.subpixels)
    except (OSError, ValueError) as exc:  # a missing or corrupt file, a pixel model out of range
        parser.error(str(exc))
    aberrations = sensor.telescope.random_aberrations(args.benches, args.aberration_waves,
                                                      torch.Generator().manual_seed(args.seed))
    m = edge_shift_orders(sensor, aberrations)
    m["seconds"] = time.perf_counter() - start
    print(f"{args.sensor}, {sensor.network.config.describe()}, {args.aberration_waves} waves, {args.benches} benches "
          f"(seed {args.seed}), mwaves RMS (common part):")
    for key, label in (("", "edges moved"), ("_odd", "odd orders"), ("_even", "even orders"),
                       ("_mean_term", "mean energies alone"), ("_fringe_terms", "fringe terms alone")):
        print(f"  {label:20s} {m[f'edge_shift{key}_rms_waves'] * 1e3:6.2f} "
              f"({m[f'edge_shift{key}_common_rms_waves'] * 1e3:.2f})")
    print(f"  light on the regions {m['light_on_regions'] * 100:.2f} % (unaberrated "
          f"{m['light_on_regions_design'] * 100:.2f} %); {m['seconds']:.0f} s")
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(m, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
