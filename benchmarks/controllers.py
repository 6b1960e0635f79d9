"""Compute time per step of every controller, against the environment step it drives."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

import phasing_env
from agents.evaluation import rollout
from agents.registry import CONTROLLER_NAMES, make

from .timing import Record, median_spread


def run(sensor: Path | None, steps: int, repeats: int, log: Callable[[Record], None]) -> list[Record]:
    """``predict`` time of each controller on the ``mixed`` preset (single-threaded torch for the policy)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=sensor, max_episode_steps=steps)
        records = []
        for name in CONTROLLER_NAMES:
            controller = make(name, env)
            episodes = [rollout(controller, env, seed=r) for r in range(repeats)]
            rows = [(float(ep.compute_s.mean()), float(ep.env_step_s.mean())) for ep in episodes]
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
