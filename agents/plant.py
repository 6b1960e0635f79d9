"""What a controller knows about the plant: the record the environment publishes and a replica
of the actuator driven by the controller's own actions.

A controller never reads the environment's state; it reads the :class:`~phasing_env.PlantSpec`
that ``Piston-v0`` publishes for controllers (``env.unwrapped.plant``: wavelength, actuator and
photodiode configs, nominal calibration, ...) and keeps its own model of where the mirror is.
The actuator is deterministic given the actions, so :class:`ActuatorReplica` reproduces it
exactly with the environment's own frame (:func:`phasing_env.actuator.advance`).

Units: the controllers work in waves (fractions of the wavelength) because the sensor's bins are
0.1 waves wide; :class:`PlantModel` converts from the SI record once.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from odnn.readout import fit_region_gains
from phasing_env import PlantSpec
from phasing_env.actuator import advance, queued_drives

if TYPE_CHECKING:
    from .calibration import InSituCalibration


@dataclass(frozen=True)
class PlantModel(PlantSpec):
    """The plant as published by ``Piston-v0`` (``env.unwrapped.plant``, a :class:`~phasing_env.PlantSpec`,
    whose fields and properties it has), with what controllers add in the units they use."""

    @classmethod
    def from_spec(cls, spec: PlantSpec) -> PlantModel:
        """The controllers' view of a plant record."""
        return cls(**{f.name: getattr(spec, f.name) for f in fields(spec)})

    @classmethod
    def from_env(cls, env: gym.Env, calibration: InSituCalibration | None = None) -> PlantModel:
        """Read the plant record of a ``Piston-v0`` environment (wrapped or not), with a measured
        ``calibration`` (:func:`agents.calibrate`) in place of the design's when given, and the
        photodiode gains set again on it (:func:`odnn.readout.fit_region_gains`)."""
        spec = getattr(env.unwrapped, "plant", None)
        if not isinstance(spec, PlantSpec):
            raise TypeError(
                f"controllers need a Piston-v0 environment; {type(env.unwrapped).__name__} publishes no PlantSpec "
                "as .plant; build it with gymnasium.make('Piston-v0', ...)"
            )
        plant = cls.from_spec(spec)
        if calibration is None:
            return plant
        from .calibration import InSituCalibration

        if not isinstance(calibration, InSituCalibration):
            raise TypeError(f"calibration must be an agents InSituCalibration (from agents.calibrate) or None, got "
                            f"{type(calibration).__name__}")
        calibration.check_for(plant)
        # the photodiode gains are set again on the measured response, as on the bench
        gains = np.asarray(fit_region_gains(calibration.response), dtype=np.float64)
        measured = (calibration.response, calibration.second_band)
        bands = tuple(dataclasses.replace(b, calibration=measured[i]) for i, b in enumerate(plant.bands))
        return dataclasses.replace(plant, calibration=calibration.response, region_gains=gains, bands=bands)

    def band(self, index: int) -> PlantModel:
        """The plant as band ``index``'s photodiodes see it: its calibration (in its own piston phase,
        its light share included) and equal photodiode gains beyond the design band, for a readout of
        that band alone (lengths stay in waves of the design band)."""
        if not 0 <= index < len(self.bands):
            raise ValueError(f"band {index} does not exist: the sensor reads {len(self.bands)} band(s)")
        if index == 0:
            return self
        band = self.bands[index]
        return dataclasses.replace(self, calibration=band.calibration, region_gains=np.ones(self.n_regions))

    @functools.cached_property  # read every frame
    def max_step_waves(self) -> float:
        """Actuator increment of a full action (``|a| = 1``) per frame, waves."""
        return self.max_step_m / self.wavelength_m

    def expected_readings(self, phi_rad: float, contrast: float = 1.0, scale: float = 1.0) -> np.ndarray:
        """Expected observation ``(K,)`` at piston phase ``phi_rad``: ``scale (a + contrast (b cos
        + c sin)) + dark``; ``contrast`` is the fringe loss of motion within the frame."""
        cal = self.calibration
        return scale * (cal.a + contrast * (cal.b * np.cos(phi_rad) + cal.c * np.sin(phi_rad))) + self.dark_signal


class ActuatorReplica:
    """The controller's copy of the actuator, advanced with the actions it sends (the
    environment's :func:`~phasing_env.actuator.advance`, in waves).

    Args:
        plant: The plant; positions are kept in waves.

    Attributes:
        command_waves: Commanded position after the stroke clip.
        mirror_waves: Mirror position at the end of the last frame.
        previous_mirror_waves: Mirror position at the end of the frame before.
    """

    def __init__(self, plant: PlantModel) -> None:
        self._k = plant.actuator.constants(plant.frame_rate_hz, unit_m=plant.wavelength_m)
        self.reset()

    def reset(self) -> None:
        """The actuator at rest at 0, as every episode starts."""
        self.command_waves = 0.0
        self.mirror_waves = 0.0
        self.previous_mirror_waves = 0.0
        self._queue = np.zeros(self._k.latency)
        self._slot = 0

    def step(self, action: float) -> None:
        """Advance one frame with ``action`` in [-1, 1] (what the environment will apply)."""
        self.previous_mirror_waves = self.mirror_waves
        command, mirror, self._slot = advance(self._k, self.command_waves, self.mirror_waves, self._queue,
                                              self._slot, action)
        self.command_waves, self.mirror_waves = float(command), float(mirror)

    def action_for(self, target_waves: float) -> float:
        """Action that puts the mirror at ``target_waves`` at the end of the first frame the next
        command reaches (``latency_frames + 1`` frames ahead), clipped to [-1, 1].

        The drives already queued are replayed through the lag; the new command then has to make
        up the rest in one frame: ``m = u (1 - decay) + decay m_before``.
        """
        k = self._k
        mirror = self.mirror_waves
        for queued in queued_drives(self._queue, self._slot).tolist():
            mirror = k.lag(mirror, queued)
        decay = k.lag_decay
        command = (target_waves - decay * mirror) / (1.0 - decay)
        action = (command - self.command_waves) / k.max_step
        return min(max(action, -1.0), 1.0)

    def mirror_ahead(self, frames: int) -> list[float]:
        """Mirror positions at the end of the next ``frames`` frames if no further command came
        (the commands in flight play out, then the drive holds)."""
        k = self._k
        mirror = self.mirror_waves
        queue = queued_drives(self._queue, self._slot).tolist()
        hold = float(k.drive(self.command_waves))
        out = []
        for i in range(frames):
            mirror = k.lag(mirror, queue[i] if i < len(queue) else hold)
            out.append(mirror)
        return out


class ActuatorBatch:
    """:class:`ActuatorReplica` for ``n`` loops at once, on arrays (waves): the replica of a
    training batch.

    Args:
        plant: The plant.
        n: Number of loops.

    Attributes:
        command_waves: ``(n,)`` commanded positions after the stroke clip.
        mirror_waves: ``(n,)`` mirror positions at the end of the last frame.
        previous_mirror_waves: ``(n,)`` the same a frame earlier.
    """

    def __init__(self, plant: PlantModel, n: int) -> None:
        self._k = plant.actuator.constants(plant.frame_rate_hz, unit_m=plant.wavelength_m)
        self.n = n
        self.command_waves = np.zeros(n)
        self.mirror_waves = np.zeros(n)
        self.previous_mirror_waves = np.zeros(n)
        self._queue = np.zeros((n, self._k.latency))
        self._slot = 0

    def reset(self) -> None:
        """Every actuator at rest at 0, as every episode starts (the loops of a batch start together)."""
        for a in (self.command_waves, self.mirror_waves, self.previous_mirror_waves, self._queue):
            a[...] = 0.0
        self._slot = 0

    def step(self, actions: np.ndarray) -> None:
        """Advance one frame with ``actions`` ``(n,)`` in [-1, 1]."""
        self.previous_mirror_waves = self.mirror_waves
        self.command_waves, self.mirror_waves, self._slot = advance(
            self._k, self.command_waves, self.mirror_waves, self._queue, self._slot, actions)

    @property
    def mirror_mid_waves(self) -> np.ndarray:
        """``(n,)`` the mirror at mid-frame of the last frame (the mean of its two ends)."""
        return 0.5 * (self.previous_mirror_waves + self.mirror_waves)
