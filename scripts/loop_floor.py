"""Split a controller's closed-loop residual into the offset each episode holds and what moves about it.

With the design calibration, a loop that holds the sensor's readout at zero holds the true piston at
minus the zero-point error of the episode's aberrated bench (``lock_bias_rms_waves`` of ``piston
evaluate-odnn``), and every episode of ``Piston-v0`` draws its bench from a pool of a few realisations.
This script runs each controller on the same seeded episodes with each sensor and prints, per episode,
the pool realisation, minus its zero-point error (where a loop on the calibrated least-squares phase
holds the piston: ``tests/agents/test_loop_floor.py``), the mean of the residual after ``--skip``
frames (the offset) and its standard deviation (the fluctuation), then the RMS of each over the
episodes::

    python scripts/loop_floor.py --sensors robust,FILE.pt --controllers ekf,ekf-oracle --scenario vibration
"""

from __future__ import annotations

import argparse
import json
import sys

import gymnasium as gym
import numpy as np
import torch

import phasing_env  # noqa: F401  (registers Piston-v0)
from agents import registry
from agents.evaluation import rollout
from odnn.readout import lock_bias_waves
from odnn.sensor import SensorResponse


def zero_point_errors(env: gym.Env) -> np.ndarray:
    """``(P,)`` waves: :func:`odnn.readout.lock_bias_waves` of each realisation of the env's pool,
    with the design's calibration (what the controllers read with)."""
    kernel = env.unwrapped.kernel

    def as_torch(r: SensorResponse) -> SensorResponse:
        return SensorResponse(*(torch.tensor(np.atleast_2d(x), dtype=torch.float64) for x in (r.a, r.b, r.c)))

    return lock_bias_waves(as_torch(kernel.pool.response), as_torch(kernel.model.nominal)).numpy()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sensors", default="robust", help="comma-separated sensor files or shipped names")
    parser.add_argument("--controllers", default="ekf,ekf-oracle", help="comma-separated controller names")
    parser.add_argument("--controller-options", default="{}",
                        help='JSON keyword arguments per controller, e.g. \'{"integrator": {"readout": "fit"}}\'')
    parser.add_argument("--scenario", default="vibration", help="a preset of Piston-v0")
    parser.add_argument("--episodes", type=int, default=8, help="episodes, seeds --seed, --seed + 1, ...")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--skip", type=int, default=200, help="frames of acquisition left out of the statistics")
    args = parser.parse_args(argv)
    if args.episodes < 1 or not 0 <= args.skip < 1000:
        parser.error("--episodes must be >= 1 and --skip in [0, 1000) (episodes last 1000 frames)")
    try:
        options = json.loads(args.controller_options)
    except json.JSONDecodeError as err:
        parser.error(f"--controller-options is not JSON ({err}); pass e.g. "
                     "'{\"integrator\": {\"readout\": \"fit\"}}'")
    if not isinstance(options, dict) or not all(isinstance(v, dict) for v in options.values()):
        parser.error("--controller-options must be a JSON object of objects, one per controller name")
    unknown = sorted(set(options) - set(args.controllers.split(",")))
    if unknown:
        parser.error(f"--controller-options names {unknown}, not in --controllers {args.controllers}")
    for sensor in args.sensors.split(","):
        env = gym.make("Piston-v0", sensor=sensor, scenario=args.scenario)
        floor = zero_point_errors(env)
        for name in args.controllers.split(","):
            controller = registry.make(name, env, **options.get(name, {}))
            rows = []
            for k in range(args.episodes):
                episode = rollout(controller, env, seed=args.seed + k)
                r = np.asarray(episode.residual_waves)[args.skip:]
                rows.append((env.unwrapped.kernel.aberration_index.item(0), r.mean(), r.std()))
            pool, mean, std = (np.array(c) for c in zip(*rows, strict=True))
            print(f"{sensor} {name} on {args.scenario}: pool realisation {pool.tolist()}")
            print(f"  minus its zero-point error (mwaves) {np.round(-floor[pool] * 1e3, 2).tolist()}")
            print(f"  offset (mwaves)      {np.round(mean * 1e3, 2).tolist()}")
            print(f"  fluctuation (mwaves) {np.round(std * 1e3, 2).tolist()}")
            print(f"  RMS over episodes: offset {np.sqrt(np.mean(mean ** 2)) * 1e3:.2f}, fluctuation "
                  f"{np.sqrt(np.mean(std ** 2)) * 1e3:.2f}, residual {np.sqrt(np.mean(mean ** 2 + std ** 2)) * 1e3:.2f}"
                  " mwaves")
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
