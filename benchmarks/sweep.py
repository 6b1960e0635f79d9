"""Ray's cost in a study: the same ``piston sweep compare`` run as a user runs it, each a fresh process,
serially (``--no-ray``) and on a local Ray instance with 1 and with 2 workers, in alternating rounds.

With one worker the ratio to the serial run is Ray's whole overhead (starting the instance, a worker
process that imports the package and loads the sensor, shipping the tasks and rows); with two it
is the speed-up (2 on a 2-core machine with no overhead). The rows of the three runs are the same
(``tests/agents/test_sweep.py``). Every run finds the sensor's calibrations on disk
(:mod:`phasing_env.calibration_cache`, in a directory of its own that one untimed run fills first), as
on a machine where anything ran before: each process and worker loads them instead of calibrating."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from phasing_env.calibration_cache import ENV_VAR

from .timing import Record, median_spread

#: The study timed: two controllers (the honest EKF dominates the cost) on ``drift``.
CONTROLLERS = "integrator,ekf"


def _sweep(sensor: Path | None, fluxes: list[str], episodes: int, ray: list[str], cache: str) -> float:
    """Wall seconds of one ``piston sweep compare`` in a fresh process (into a temporary directory)."""
    with tempfile.TemporaryDirectory() as out:
        argv = [sys.executable, "-m", "agents.cli", "sweep", "compare", "--controllers", CONTROLLERS,
                "--scenarios", "drift", "--flux", *fluxes, "--episodes", str(episodes), "--out", out, *ray]
        if sensor is not None:
            argv += ["--sensor", str(sensor)]
        start = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True, text=True, env={**os.environ, ENV_VAR: cache})
        return time.perf_counter() - start


def run(sensor: Path | None, cells: int, episodes: int, repeats: int, log: Callable[[Record], None]) -> list[Record]:
    """``repeats`` rounds of the serial run and the Ray runs with 1 and 2 workers (nothing when ``cells`` is 0)."""
    if cells <= 0:
        return []
    fluxes = [f"{10.0 ** (3 + k):g}" for k in range(cells)]
    tasks = cells * len(CONTROLLERS.split(","))
    serial, one, two = [], [], []
    with tempfile.TemporaryDirectory(prefix="piston-bench-cache-") as cache:
        _sweep(sensor, fluxes[:1], 1, ["--no-ray"], cache)  # fills the calibration cache
        for _ in range(repeats):
            serial.append(_sweep(sensor, fluxes, episodes, ["--no-ray"], cache))
            one.append(_sweep(sensor, fluxes, episodes, ["--num-cpus", "1"], cache))
            two.append(_sweep(sensor, fluxes, episodes, ["--num-cpus", "2"], cache))
    params = {"cells": cells, "controllers": CONTROLLERS, "episodes": episodes, "tasks": tasks}
    base, _ = median_spread([tasks / t for t in serial])
    records = []
    for workers, times, meaning in (
            (1, one, "Ray's time / the serial run's (1 + Ray's overhead)"),
            (2, two, "the serial run's time / Ray's (speed-up; 2 with no overhead on 2 cores)")):
        value, spread = median_spread([tasks / t for t in times])
        ratios = [t / s for t, s in zip(times, serial, strict=True)] if workers == 1 else \
            [s / t for t, s in zip(times, serial, strict=True)]
        ratio, ratio_spread = median_spread(ratios)
        rec = Record("sweep", f"piston sweep compare on Ray, {workers} worker{'s' if workers > 1 else ''}", value,
                     "tasks/s", spread, baseline="the same sweep with --no-ray", baseline_value=base, ratio=ratio,
                     ratio_spread=ratio_spread, ratio_meaning=meaning, params={**params, "workers": workers},
                     extra={"seconds": [round(t, 2) for t in times], "serial seconds": [round(t, 2) for t in serial]})
        log(rec)
        records.append(rec)
    return records
