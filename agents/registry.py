"""Controllers by name: :func:`make`."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from .base import Controller
from .classical import BangBang, Integrator
from .kalman import EKFController, KalmanController, UKFController

_CLASSICAL: dict[str, Callable[..., Controller]] = {
    BangBang.name: BangBang,
    Integrator.name: Integrator,
    KalmanController.name: KalmanController,
    EKFController.name: EKFController,
    UKFController.name: UKFController,
}
#: Every name :func:`make` accepts, in the order comparisons list them (``ppo``: the shipped policy).
CONTROLLER_NAMES: tuple[str, ...] = (*_CLASSICAL, "ppo")
#: The classical (non-learned) controllers.
CLASSICAL_NAMES: tuple[str, ...] = tuple(_CLASSICAL)


def make(name: str, env: gym.Env, policy: str | os.PathLike[str] | None = None, **kwargs: Any) -> Controller:
    """Build the controller ``name`` for ``env``.

    Args:
        name: One of :data:`CONTROLLER_NAMES`: ``bang-bang``, ``integrator``, ``kalman`` (linear
            filter on the bin centre), ``ekf`` / ``ukf`` (non-linear filters on the calibrated
            readings), ``ppo`` (a trained policy, by default the shipped one).
        env: The ``Piston-v0`` environment it will control.
        policy: For ``ppo``: a policy file or run directory (default: the shipped policy).
        **kwargs: Arguments of the controller's class (e.g. ``ki=0.4`` for the integrator).
    """
    if name in _CLASSICAL:
        if policy is not None:
            raise ValueError(f"policy= applies to trained controllers, not to {name!r}")
        return _CLASSICAL[name](env, **kwargs)
    if name == "ppo":
        from .policy import load_policy

        trained = load_policy(policy)
        return trained.controller(env)
    raise ValueError(f"unknown controller {name!r}: allowed {list(CONTROLLER_NAMES)}")
