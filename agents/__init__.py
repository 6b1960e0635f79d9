"""agents: controllers that close the co-phasing loop, their comparison and training.

Every controller has the surface of a stable-baselines3 model (:class:`PolicyPredictor`:
``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)``,
and ``reset()``), so one evaluation loop runs them all and any SB3 model drops in:

* :class:`BangBang` (``bang-bang``) and :class:`Integrator` (``integrator``) on the paper's
  bin-centre readout (:mod:`agents.classical`);
* :class:`KalmanController` (``kalman``: linear filter on the bin centre), :class:`EKFController`
  (``ekf``) and :class:`UKFController` (``ukf``) on the calibrated ten-region response, their
  disturbance model identified from telemetry (:mod:`agents.kalman`, filterpy;
  :func:`identify`, :mod:`agents.identification`); :class:`EKFOracle` (``ekf-oracle``) and
  :class:`UKFOracle` (``ukf-oracle``), the same filters on the simulator's disturbance settings:
  an upper bound, not a telescope's controller;
* :class:`PolicyController` (``ppo``, ``sac``): a policy trained by ``piston train-rl``
  (:mod:`agents.rl`) that sees only the readings and its own actions (:mod:`agents.features`);
  :func:`load_policy` loads the shipped one.

:func:`make` builds a controller by name from the registry (:mod:`agents.registry`, where
:func:`register` adds one), :func:`evaluate` measures one on an environment,
:func:`compare` runs the table of ``piston compare``, :class:`RerunLogger` records a loop,
:func:`calibrate` measures the sensor's response on the telescope (an open-loop actuator scan)
for ``make(name, env, calibration=...)``.

Modules: :mod:`~agents.plant` (what controllers know of the plant), :mod:`~agents.readout`,
:mod:`~agents.base`, :mod:`~agents.classical`, :mod:`~agents.disturbance_model`,
:mod:`~agents.identification`, :mod:`~agents.kalman`, :mod:`~agents.features`, :mod:`~agents.policy`, :mod:`~agents.rl`,
:mod:`~agents.evaluation`, :mod:`~agents.comparison`, :mod:`~agents.plotting`,
:mod:`~agents.rerun_logger`, :mod:`~agents.registry`, :mod:`~agents.calibration` and :mod:`~agents.cli`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .base import Controller, PolicyPredictor
from .calibration import InSituCalibration, calibrate
from .classical import BangBang, Integrator
from .comparison import CompareResult, compare
from .evaluation import METRIC_KEYS, Episode, evaluate, rollout, rollouts
from .identification import IdentifiedDisturbance, identify, pseudo_open_loop
from .kalman import EKFController, EKFOracle, KalmanController, UKFController, UKFOracle
from .policy import PolicyController, TrainedPolicy, load_policy, shipped_policy_path
from .registry import CLASSICAL_NAMES, CONTROLLER_NAMES, Entry, builder, make, register

if TYPE_CHECKING:
    from .rerun_logger import RerunLogger


def __getattr__(name: str) -> Any:
    # rerun loads only when a recording is asked for.
    if name == "RerunLogger":
        from .rerun_logger import RerunLogger

        return RerunLogger
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CLASSICAL_NAMES",
    "CONTROLLER_NAMES",
    "METRIC_KEYS",
    "BangBang",
    "CompareResult",
    "Controller",
    "EKFController",
    "EKFOracle",
    "Entry",
    "Episode",
    "IdentifiedDisturbance",
    "InSituCalibration",
    "Integrator",
    "KalmanController",
    "PolicyController",
    "PolicyPredictor",
    "RerunLogger",
    "TrainedPolicy",
    "UKFController",
    "UKFOracle",
    "builder",
    "calibrate",
    "compare",
    "evaluate",
    "identify",
    "load_policy",
    "make",
    "pseudo_open_loop",
    "register",
    "rollout",
    "rollouts",
    "shipped_policy_path",
]
