"""Controllers by name: the registry, the protocol the evaluation loop drives, a learned entry."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import phasing_env  # noqa: F401  (registers Piston-v0)
from agents import CONTROLLER_NAMES, Entry, PolicyPredictor, builder, evaluate, make, register
from agents.registry import _REGISTRY, controller_names, entry


class _Hold:
    """A controller that never moves the mirror (for the registry's test)."""

    def __init__(self, env: gym.Env, action: float = 0.0) -> None:
        self.action = np.array([action], dtype=np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return self.action, state


@pytest.fixture()
def hold_registered():
    register(Entry("hold", lambda policy, **kw: (lambda env: _Hold(env, **kw))))
    yield
    _REGISTRY.pop("hold")


def test_every_builtin_controller_meets_the_protocol() -> None:
    env = gym.make("Piston-v0")
    for name in CONTROLLER_NAMES:
        assert isinstance(make(name, env), PolicyPredictor), name
    assert [n for n in CONTROLLER_NAMES if entry(n).learned] == ["ppo"]


def test_a_registered_controller_is_made_listed_and_evaluated(hold_registered: None) -> None:
    env = gym.make("Piston-v0", scenario="static")
    assert "hold" in controller_names() and "hold" not in CONTROLLER_NAMES
    controller = builder("hold", action=0.0)(env)
    assert isinstance(controller, _Hold)
    result = evaluate(controller, env, episodes=1, seed=3)
    closed = evaluate(make("bang-bang", env), env, episodes=1, seed=3)
    assert result["residual_rms_waves"] > closed["residual_rms_waves"]  # holding still leaves the static offset


def test_registry_refuses_duplicates_unknown_names_and_policies_for_classical_controllers(
        hold_registered: None) -> None:
    with pytest.raises(ValueError, match="a controller named 'hold' is registered already"):
        register(Entry("hold", lambda policy: None))
    with pytest.raises(ValueError, match="unknown controller 'pid': allowed"):
        make("pid", gym.make("Piston-v0"))
    with pytest.raises(ValueError, match="policy= applies to trained controllers, not to 'ekf'"):
        builder("ekf", policy="policy.zip")
