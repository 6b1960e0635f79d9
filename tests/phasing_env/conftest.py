"""Fixtures shared by the environment's tests."""

from __future__ import annotations

import gymnasium as gym
import pytest

import phasing_env  # noqa: F401  (registers Piston-v0)
from phasing_env import PistonEnv

from . import SENSOR


@pytest.fixture(scope="module")
def env() -> PistonEnv:
    """An unwrapped ``Piston-v0`` with the test sensor, reset with seed 0."""
    env = gym.make("Piston-v0", sensor=SENSOR).unwrapped
    env.reset(seed=0)
    return env
