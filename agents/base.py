"""The surface every controller shares with a stable-baselines3 model.

``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)``
and ``reset()``: one evaluation loop (:func:`agents.evaluation.evaluate`) runs every controller,
and any SB3 model drops in. A controller serves one environment: ``observation`` is ``(obs_dim,)``
(action ``(1,)``) or a batch of one ``(1, obs_dim)`` (action ``(1, 1)``), as SB3 returns.

A new episode starts at the first call after :meth:`Controller.reset` or construction, or when
``episode_start`` is true (SB3's convention); the controller then initialises itself from that
first observation. Subclasses implement :meth:`Controller._start` and :meth:`Controller._act` in
waves; the base class clips the action to [-1, 1], rounds it to float32 (what the environment
receives) and advances the actuator replica with exactly that value.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from .plant import ActuatorReplica, PlantModel

if TYPE_CHECKING:
    from .calibration import InSituCalibration


@runtime_checkable
class PolicyPredictor(Protocol):
    """What the evaluation loop drives: stable-baselines3's ``predict`` surface (its
    ``PolicyPredictor``), so that every controller here and any SB3 model fit. A controller may
    also define ``reset()``, called before each episode."""

    def predict(self, observation: np.ndarray, state: tuple[np.ndarray, ...] | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = False
                ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The action for ``observation`` and the next recurrent state."""
        ...


def _single_observation(observation: Any, obs_dim: int) -> tuple[np.ndarray, bool]:
    """The observation as ``(obs_dim,)`` float64 and whether it came as a batch of one."""
    obs = np.asarray(observation, dtype=np.float64)
    if obs.ndim == 2 and obs.shape[0] == 1:
        return obs[0], True
    if obs.ndim != 1 or obs.shape[0] != obs_dim:
        raise ValueError(
            f"observation must have shape ({obs_dim},) or (1, {obs_dim}), got {obs.shape}; classical "
            "controllers serve one environment: make one controller per sub-environment"
        )
    return obs, False


def _episode_starts(episode_start: Any) -> bool:
    if episode_start is None:
        return False
    return bool(np.asarray(episode_start).reshape(-1)[0])


class Controller:
    """Base class of the controllers (SB3 ``predict`` surface).

    Args:
        env: The ``Piston-v0`` environment it will control (wrapped or not); only its published
            controller attributes are read.
        calibration: A response measured on the telescope (:func:`agents.calibrate`) to use
            instead of the design's (None: the design's, ``env.unwrapped.plant.calibration``).

    Attributes:
        plant: What the controller knows of the plant.
        actuator: Its replica of the actuator.
        estimate_waves: Its latest estimate of the residual at the end of the last frame (waves;
            NaN before the first observation), for logging.
    """

    #: Name under which :func:`agents.make` builds it.
    name: ClassVar[str] = "controller"
    #: Whether :meth:`_act` reads every band's photodiodes (``plant.n_readings``) rather than the design
    #: band's ``K`` (a one-band controller reads those alone, whatever the sensor).
    reads_all_bands: ClassVar[bool] = False

    def __init__(self, env: gym.Env, calibration: InSituCalibration | None = None) -> None:
        self.plant = PlantModel.from_env(env, calibration)
        self.actuator = ActuatorReplica(self.plant)
        self._obs_dim = self.plant.n_readings + (self.plant.command_index is not None)
        self._n_read = self.plant.n_readings if self.reads_all_bands else self.plant.n_regions
        self._setup()
        self.reset()

    def _setup(self) -> None:
        """Build what depends on the plant (called once, before the first :meth:`reset`)."""

    def reset(self) -> None:
        """Forget the episode: the next observation starts a new one."""
        self.actuator.reset()
        self._started = False
        self.estimate_waves = math.nan

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action for ``observation`` (SB3 signature; ``state`` is passed through, the controller
        keeps its own, and ``deterministic`` is ignored: classical controllers are)."""
        obs, batched = _single_observation(observation, self._obs_dim)
        readings = obs[:self._n_read]
        if _episode_starts(episode_start) or not self._started:
            self.reset()
            self._started = True
            action = self._start(readings)
        else:
            action = self._act(readings)
        action = float(np.float32(min(max(action, -1.0), 1.0)))  # exactly what the env will apply
        self.actuator.step(action)
        out = np.array([[action]] if batched else [action], dtype=np.float32)
        return out, state

    def _start(self, readings: np.ndarray) -> float:
        """Action for the first observation of an episode (default: as any other)."""
        return self._act(readings)

    def _act(self, readings: np.ndarray) -> float:
        """Action in units of ``max_step`` for the photodiode readings ``(K,)`` of the last frame (``(B K,)``
        where :attr:`reads_all_bands`)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
