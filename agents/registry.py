"""Controllers by name: :func:`make`, :func:`builder` and :func:`register`.

Every controller, classical or learned, is one entry: a name and a function that prepares it
(reads a policy file, say) and returns a factory from an environment to a
:class:`~agents.base.PolicyPredictor`. A new controller is a module with its class and one
:func:`register` call here.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from .base import PolicyPredictor
from .classical import BangBang, Integrator, UnwrappingIntegrator
from .kalman import EKFController, EKFOracle, KalmanController, UKFController, UKFOracle, UnwrappingEKF

#: A factory of controllers for environments.
Factory = Callable[[gym.Env], PolicyPredictor]


@dataclass(frozen=True)
class Entry:
    """One registered controller.

    Attributes:
        name: Its name (``piston compare --controllers``).
        prepare: ``prepare(policy, **kwargs) -> factory``; ``policy`` is None for classical entries.
        learned: Whether it reads a trained policy (``policy=``, ``--policy``).
        arguments: The callable whose keyword arguments it takes after the environment (a classical
            controller's class; None: ``calibration=`` only).
    """

    name: str
    prepare: Callable[..., Factory]
    learned: bool = False
    arguments: Callable[..., Any] | None = None  # what takes the keyword arguments (a classical controller's class)


_REGISTRY: dict[str, Entry] = {}


def register(entry: Entry) -> None:
    """Add a controller (its name must be new)."""
    if entry.name in _REGISTRY:
        raise ValueError(f"a controller named {entry.name!r} is registered already; pick another name")
    _REGISTRY[entry.name] = entry


def _classical(cls: type) -> Entry:
    def prepare(policy: None, **kwargs: Any) -> Factory:
        return lambda env: cls(env, **kwargs)

    return Entry(cls.name, prepare, arguments=cls)


def _trained(algo: str) -> Entry:
    """The entry of policies trained with ``algo``: ``policy=`` names the file (``ppo``: the
    shipped policy by default); a file trained with another algorithm is refused, so a table
    never shows a policy under another algorithm's name."""

    def prepare(policy: str | os.PathLike[str] | None, **kwargs: Any) -> Factory:
        from .policy import load_policy, policy_path, shipped_policy_path

        calibration = kwargs.pop("calibration", None)
        if kwargs:
            raise ValueError(f"a trained policy's arguments must be calibration= only, got {sorted(kwargs)}; remove "
                             "the others")
        if policy is None and load_policy().algo != algo:
            raise ValueError(f"controller {algo!r} needs policy= (--policy FILE): the shipped policy "
                             f"{shipped_policy_path()} is not a {algo} policy")
        trained = load_policy(policy)
        if trained.algo != algo:
            raise ValueError(f"policy {policy_path(policy)} was trained with {trained.algo}, not {algo}; name it as "
                             f"controller {trained.algo!r}")
        return lambda env: trained.controller(env, calibration)

    return Entry(algo, prepare, learned=True)


for _cls in (BangBang, Integrator, KalmanController, EKFController, UKFController, EKFOracle, UKFOracle):
    register(_classical(_cls))
register(_trained("ppo"))  # the shipped policy by default

#: The built-in controllers, in the order comparisons list them (:func:`controller_names` adds any
#: registered since).
CONTROLLER_NAMES: tuple[str, ...] = tuple(_REGISTRY)
#: The built-in classical (non-learned) controllers.
CLASSICAL_NAMES: tuple[str, ...] = tuple(n for n, e in _REGISTRY.items() if not e.learned)
# SAC policies: registered, but not among the defaults (no SAC policy is shipped: it needs policy=).
register(_trained("sac"))
# The two-wavelength sensor's controllers: not among the defaults (the default sensor reads one band).
register(_classical(UnwrappingIntegrator))
register(_classical(UnwrappingEKF))


def check_arguments(name: str, kwargs: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` unless controller ``name`` takes the keyword arguments ``kwargs``."""
    e = entry(name)
    allowed = ["calibration"] if e.arguments is None else [
        p for p in inspect.signature(e.arguments).parameters if p not in ("self", "env")]
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"controller {name!r} takes the arguments {allowed}, got {unknown}; check the spelling")


def controller_names() -> tuple[str, ...]:
    """Every name :func:`make` accepts now, built-in first, then in the order they were registered."""
    return tuple(_REGISTRY)


def entry(name: str) -> Entry:
    """The entry of ``name`` (ValueError naming the allowed ones otherwise)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown controller {name!r}: allowed {list(_REGISTRY)}")
    return _REGISTRY[name]


def builder(name: str, policy: str | os.PathLike[str] | None = None, **kwargs: Any) -> Factory:
    """Prepare controller ``name`` once (a learned one loads its policy now) and return its
    factory: ``builder("ekf")(env)``.

    Args:
        name: One of :data:`CONTROLLER_NAMES`: ``bang-bang``, ``integrator``, ``kalman`` (linear
            filter on the bin centre), ``ekf`` / ``ukf`` (non-linear filters on the calibrated
            readings, their disturbance model identified from telemetry), ``ekf-oracle`` /
            ``ukf-oracle`` (the same on the simulator's disturbance settings: an upper bound),
            ``ppo`` / ``sac`` (a policy trained with that algorithm: ``policy=``, by default
            the shipped PPO policy); and, for a two-wavelength sensor (``sensor="dual"``), ``unwrap``
            (the integrator on its tracked piston) and ``ekf-unwrap`` (the honest EKF over many waves).
        policy: For a learned controller: a policy file or run directory (default: the shipped policy).
        **kwargs: Arguments of the controller's class (e.g. ``ki=0.4`` for the integrator);
            every controller takes ``calibration=``, a response measured on the telescope
            (:func:`agents.calibrate`) in place of the design's.
    """
    e = entry(name)
    if policy is not None and not e.learned:
        raise ValueError(f"policy= applies to trained controllers, not to {name!r}")
    return e.prepare(policy, **kwargs)


def make(name: str, env: gym.Env, policy: str | os.PathLike[str] | None = None, **kwargs: Any) -> PolicyPredictor:
    """Build the controller ``name`` for ``env`` (see :func:`builder`)."""
    return builder(name, policy, **kwargs)(env)
