"""Tests of the environment. ``PHASING_ENV_TEST_SENSOR`` names the sensor they run with (a file or a
shipped name; unset: the shipped default)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

SENSOR = os.environ.get("PHASING_ENV_TEST_SENSOR")


def open_loop_m(scenario: Any, n_envs: int, steps: int, seed: int, **kwargs: Any) -> tuple[np.ndarray, Any]:
    """Disturbance ``(steps + 1, n_envs)`` in metres with the actuator at rest, over one episode of
    a :class:`~phasing_env.PistonVectorEnv` (returned too, for its kernel's episode state)."""
    from phasing_env import PistonVectorEnv

    venv = PistonVectorEnv(num_envs=n_envs, max_episode_steps=steps + 1, scenario=scenario, sensor=SENSOR, **kwargs)
    _, info = venv.reset(seed=seed)
    rows = [info["disturbance_m"]]
    zeros = np.zeros((n_envs, 1), dtype=np.float32)
    for _ in range(steps):
        rows.append(venv.step(zeros)[4]["disturbance_m"])
    return np.array(rows), venv
