"""Time the optics: a focal field and one angular-spectrum hop, at 400 and 800 grids.

Usage: ``python benchmarks/bench_optics.py [--repeats R]``. Prints medians and the spread
(min..max) over repeats, in milliseconds, on this machine's CPU (or CUDA when available).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from odnn.propagation import angular_spectrum
from odnn.telescope import Telescope, TelescopeConfig


def timed(fn: Callable[[], object], repeats: int, device: torch.device) -> tuple[float, float, float]:
    """Median, min, max wall time of ``fn`` in ms after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), min(times), max(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    print(f"device {device}, torch {torch.__version__}, threads {torch.get_num_threads()}")
    print(f"{'grid':>5} {'what':<34} {'median ms':>10} {'min..max ms':>16}")
    for n in (400, 800):
        # Keep the paper's 15 um neurons and pupil geometry; a larger grid samples the pupil finer.
        telescope = Telescope(TelescopeConfig(grid_n=n), device=device)
        aberr = telescope.random_aberrations(16, 0.05, torch.Generator().manual_seed(0))
        pist = torch.zeros(16, 2, dtype=torch.float64)
        field = telescope.focal_field(pist[:1])
        batch = telescope.focal_field(pist, aberr)
        rows = [
            ("focal field, batch 1, no aberration", lambda t=telescope, p=pist: t.focal_field(p[:1])),
            ("focal field, batch 16, aberrated", lambda t=telescope, p=pist, a=aberr: t.focal_field(p, a)),
            ("ASM hop 11 cm (2x pad), batch 1", lambda f=field: angular_spectrum(f, 15e-6, 600e-9, 0.11)),
            ("ASM hop 11 cm (2x pad), batch 16", lambda f=batch: angular_spectrum(f, 15e-6, 600e-9, 0.11)),
        ]
        for name, fn in rows:
            med, lo, hi = timed(fn, args.repeats, device)
            print(f"{n:>5} {name:<34} {med:>10.2f} {lo:>7.2f}..{hi:<8.2f}")


if __name__ == "__main__":
    main()
