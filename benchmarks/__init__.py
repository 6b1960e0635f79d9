"""Benchmarks of the optics, training, environment and controllers: ``piston bench``, or
``python -m benchmarks [section ...] [options]`` from the repository's root (a source checkout's
package, not installed with the library).

Every figure is timed against a baseline in the same run and reported as a median with its
spread (:mod:`benchmarks.timing`); :func:`run` collects them, :mod:`~benchmarks.report`
writes them as JSON and as ``docs/PERFORMANCE.md``. No timing is asserted anywhere in the tests.
"""

from __future__ import annotations

import datetime as _dt
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from .timing import Record

#: The sections, in the order they run.
SECTIONS: tuple[str, ...] = ("env", "optics", "training", "controllers", "rl", "sweep")


@dataclass(frozen=True)
class Plan:
    """Sizes and repeats of one benchmark run."""

    optics_grids: tuple[int, ...]
    optics_repeats: int
    training_grids: tuple[int, ...]
    training_batch: int
    training_repeats: int
    env_counts: tuple[int, ...]
    env_repeats: int
    controller_steps: int
    controller_repeats: int
    compare_episodes: int  # 0: no piston compare timing
    compare_repeats: int
    rl_envs: tuple[int, ...]
    rl_timesteps: int
    rl_repeats: int
    sweep_cells: int
    sweep_episodes: int
    sweep_repeats: int


#: The full run (its duration is in the report's ``duration_s``; docs/PERFORMANCE.md for the last one).
FULL = Plan(optics_grids=(200, 400, 800), optics_repeats=5, training_grids=(200, 400, 800), training_batch=64,
            training_repeats=3, env_counts=(1, 64, 1024, 8192), env_repeats=7, controller_steps=1000,
            controller_repeats=3, compare_episodes=2, compare_repeats=2, rl_envs=(8, 64),
            rl_timesteps=20_480, rl_repeats=3,
            sweep_cells=4, sweep_episodes=8, sweep_repeats=2)
#: ``--quick``: the same figures at the smallest sizes.
QUICK = Plan(optics_grids=(200,), optics_repeats=3, training_grids=(200,), training_batch=64, training_repeats=2,
             env_counts=(1, 64, 1024), env_repeats=3, controller_steps=300, controller_repeats=1, compare_episodes=0,
             compare_repeats=1, rl_envs=(8,), rl_timesteps=4096,
             rl_repeats=1, sweep_cells=0, sweep_episodes=2, sweep_repeats=1)


def run(sections: Sequence[str] = SECTIONS, quick: bool = False, sensor: Path | None = None,
        device: torch.device | None = None, log: Callable[[Record], None] | None = None,
        command: str = "") -> dict[str, Any]:
    """Run the benchmark sections and return the report (see :mod:`benchmarks.report`).

    Args:
        sections: Which of :data:`SECTIONS` to run.
        quick: Use :data:`QUICK` instead of :data:`FULL`.
        sensor: Sensor file of the env and controller figures (default: the shipped sensor).
        device: Torch device of the optics and training figures (default: CUDA when available).
        log: Called with each record as soon as it is measured (default: print it).
        command: The command line, recorded in the report.
    """
    from odnn.training import pick_device

    from . import controllers, env, optics, rl, sweep, training
    from .report import machine

    unknown = [s for s in sections if s not in SECTIONS]
    if unknown or not sections:
        raise ValueError(f"sections {list(sections)}: allowed a non-empty subset of {list(SECTIONS)}")
    plan = QUICK if quick else FULL
    device = pick_device("auto") if device is None else device
    log = log if log is not None else (lambda r: print(r.line(), flush=True))
    started = _dt.datetime.now(_dt.timezone.utc)
    t0 = time.perf_counter()
    load_before = os.getloadavg()[0]
    records: list[Record] = []
    for section in SECTIONS:
        if section not in sections:
            continue
        if section == "env":
            records += env.run(sensor, plan.env_counts, plan.env_repeats, quick, log)
        elif section == "optics":
            records += optics.run(plan.optics_grids, plan.optics_repeats, device, log)
        elif section == "training":
            records += training.run(plan.training_grids, plan.training_batch, plan.training_repeats, device, log)
        elif section == "controllers":
            records += controllers.run(sensor, plan.controller_steps, plan.controller_repeats, log,
                                       plan.compare_episodes, plan.compare_repeats)
        elif section == "rl":
            records += rl.run(sensor, plan.rl_envs, plan.rl_timesteps, plan.rl_repeats, log)
        else:
            records += sweep.run(sensor, plan.sweep_cells, plan.sweep_episodes, plan.sweep_repeats, log)
    return {
        "format": "piston-bench/1",
        "command": command,
        "quick": quick,
        "sections": [s for s in SECTIONS if s in sections],
        "plan": plan.__dict__,
        "machine": machine(device, load_before, os.getloadavg()[0]),
        "started_utc": started.isoformat(timespec="seconds"),
        "duration_s": round(time.perf_counter() - t0, 1),
        "records": [r.to_json() for r in records],
    }


__all__ = ["FULL", "QUICK", "SECTIONS", "Plan", "Record", "run"]
