"""Time Piston-v0 against Gymnasium's CartPole, with every ratio measured in the same run.

Usage: ``python benchmarks/bench_env.py [--sensor PATH] [--repeats R] [--envs N]``.

Three comparisons (unwrapped environments, default settings: ``mixed`` scenario, photon noise,
read noise, 16-bit ADC, latency 1, observing the previous command):

1. single env: time per ``PistonEnv.step`` against ``CartPoleEnv.step`` (issue 4: at most 2x);
2. vector env: env-steps per second of ``PistonVectorEnv`` at N = 1024 against Gymnasium's
   ``CartPoleVectorEnv`` at 1024 (issue 4: at least 2,000,000, half of CartPole's as the goal);
3. fast path against ``brute_force=True`` (a full propagation at each of 4 quadrature nodes).

Blocks of the two contenders alternate and each ratio is the median over the pairs of blocks, so
a machine that is busy with something else slows both sides of a pair alike.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv, CartPoleVectorEnv

from phasing_env import PistonEnv, PistonVectorEnv


def per_call(fn: Callable[[], object], calls: int) -> float:
    """Seconds per call of ``fn`` over a block of ``calls``."""
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


def paired(a: Callable[[], object], b: Callable[[], object], calls: int, repeats: int) -> tuple[float, float, float]:
    """Median seconds per call of ``a`` and ``b`` and the median of their per-pair ratio a / b."""
    per_call(a, calls // 10)  # warm up
    per_call(b, calls // 10)
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(per_call(a, calls))
        tb.append(per_call(b, calls))
    ratios = [x / y for x, y in zip(ta, tb, strict=True)]
    return statistics.median(ta), statistics.median(tb), statistics.median(ratios)


def single_env(sensor: str | None, repeats: int) -> None:
    env = PistonEnv(sensor=sensor)
    env.reset(seed=0)
    action = np.zeros(1, dtype=np.float32)
    cart = CartPoleEnv()
    cart.reset(seed=0)

    def piston_step() -> None:
        env.step(action)

    def cart_step() -> None:
        if cart.step(1)[2]:
            cart.reset()

    tp, tc, ratio = paired(piston_step, cart_step, 20_000, repeats)
    print(f"single env   Piston-v0 {tp * 1e6:7.2f} us/step   CartPole-v1 {tc * 1e6:7.2f} us/step   "
          f"ratio {ratio:5.2f} (target <= 2, goal 1)")


def vector_env(sensor: str | None, n: int, repeats: int) -> None:
    venv = PistonVectorEnv(num_envs=n, sensor=sensor)
    venv.reset(seed=0)
    actions = np.zeros((n, 1), dtype=np.float32)
    cart = CartPoleVectorEnv(num_envs=n)
    cart.reset(seed=0)
    cart_actions = np.ones(n, dtype=np.int64)
    tp, tc, ratio = paired(lambda: venv.step(actions), lambda: cart.step(cart_actions), 640, repeats)
    print(f"vector env   PistonVectorEnv({n}) {n / tp / 1e6:6.2f} M env-steps/s   CartPoleVectorEnv({n}) "
          f"{n / tc / 1e6:6.2f} M env-steps/s   ratio {1 / ratio:5.3f} of CartPole's rate "
          "(targets >= 2 M/s, goal 0.5)")


def brute_force(sensor: str | None) -> None:
    fast = PistonEnv(sensor=sensor)
    brute = PistonEnv(sensor=sensor, brute_force=True)
    fast.reset(seed=0)
    brute.reset(seed=0)
    action = np.full(1, 0.3, dtype=np.float32)
    brute.step(action)  # warm up
    tb = statistics.median(per_call(lambda: brute.step(action), 1) for _ in range(5))
    tf = statistics.median(per_call(lambda: fast.step(action), 2000) for _ in range(5))
    print(f"fast path    {tf * 1e6:7.2f} us/step   brute force {tb * 1e3:7.1f} ms/step   "
          f"ratio brute / fast {tb / tf:8.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sensor", default=None, help="sensor file (default: the shipped sensor)")
    parser.add_argument("--repeats", type=int, default=7, help="pairs of timed blocks per comparison")
    parser.add_argument("--envs", type=int, default=1024, help="sub-environments of the vector comparison")
    args = parser.parse_args()
    print(f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f}, numpy {np.__version__}, gymnasium {gym.__version__}")
    single_env(args.sensor, args.repeats)
    vector_env(args.sensor, args.envs, args.repeats)
    brute_force(args.sensor)


if __name__ == "__main__":
    main()
