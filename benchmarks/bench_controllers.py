"""Time every controller's ``predict`` against one environment step, in one run.

Usage: ``python benchmarks/bench_controllers.py [--steps N] [--repeats R] [--sensor PATH]``.
Prints the median over repeats of the microseconds per call of ``env.step`` and of each
controller's ``predict`` on the ``mixed`` preset, and their ratio to the env step (the CPU here
is shared, so compare ratios within one run rather than absolute times across runs).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

import agents
import phasing_env


def per_step_us(controller: object, env: gym.Env, steps: int, seed: int) -> tuple[float, float]:
    """Microseconds per ``predict`` and per ``env.step`` over one episode of ``steps`` frames."""
    obs, _ = env.reset(seed=seed)
    if hasattr(controller, "reset"):
        controller.reset()
    predict_s = step_s = 0.0
    start = np.array([True])
    for _ in range(steps):
        t0 = time.perf_counter()
        action, _ = controller.predict(obs, episode_start=start)
        t1 = time.perf_counter()
        obs, *_ = env.step(action)
        t2 = time.perf_counter()
        predict_s += t1 - t0
        step_s += t2 - t1
        start = np.array([False])
    return predict_s / steps * 1e6, step_s / steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sensor", default=None, help="sensor file (default: the shipped one)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=args.sensor, max_episode_steps=args.steps + 1)
    print(f"torch {torch.__version__}, {args.steps} steps x {args.repeats} repeats, scenario mixed")
    print(f"{'controller':<12} {'predict us':>11} {'env.step us':>12} {'ratio':>7}")
    for name in agents.CONTROLLER_NAMES:
        controller = agents.make(name, env)
        rows = [per_step_us(controller, env, args.steps, seed=r) for r in range(args.repeats)]
        predict = statistics.median(r[0] for r in rows)
        step = statistics.median(r[1] for r in rows)
        print(f"{name:<12} {predict:>11.1f} {step:>12.1f} {predict / step:>7.2f}")


if __name__ == "__main__":
    main()
