"""Compute time per step of every controller, against the environment step it drives."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import phasing_env
from agents.registry import CONTROLLER_NAMES, make

from .timing import Record, median_spread


def _episode(controller: object, env: gym.Env, steps: int, seed: int) -> tuple[float, float]:
    """Seconds per ``predict`` and per ``env.step`` over one episode of ``steps`` frames."""
    obs, _ = env.reset(seed=seed)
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
    return predict_s / steps, step_s / steps


def run(sensor: Path | None, steps: int, repeats: int, log: Callable[[Record], None]) -> list[Record]:
    """``predict`` time of each controller on the ``mixed`` preset (single-threaded torch for the policy)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=sensor, max_episode_steps=steps + 1)
        records = []
        for name in CONTROLLER_NAMES:
            controller = make(name, env)
            rows = [_episode(controller, env, steps, seed=r) for r in range(repeats)]
            med, spread = median_spread([r[0] for r in rows], 1e6)
            ratios = [p / s for p, s in rows]
            rmed, rspread = median_spread(ratios)
            rec = Record("controllers", f"{name} predict", med, "us/step", spread, baseline="Piston-v0 step",
                         baseline_value=median_spread([r[1] for r in rows], 1e6)[0], ratio=rmed,
                         ratio_spread=rspread, ratio_meaning="predict time / env step time",
                         params={"steps": steps})
            records.append(rec)
            log(rec)
        return records
    finally:
        torch.set_num_threads(threads)
