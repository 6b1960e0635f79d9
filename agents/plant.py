"""What a controller knows about the plant: the environment's published attributes and a replica
of the actuator driven by the controller's own actions.

A controller never reads the environment's state; it reads the attributes ``Piston-v0`` publishes
for controllers (``env.unwrapped``: wavelength, actuator and photodiode configs, calibration,
latency, ...) and keeps its own model of where the mirror is. The actuator is deterministic given
the actions, so :class:`ActuatorReplica` reproduces it exactly: increment, stroke clip, DAC
rounding, ``latency_frames`` frames of delay and the first-order lag, in the order of
:mod:`phasing_env.actuator`, from the constants of its :class:`~phasing_env.actuator.ActuatorConfig`.

Units: the controllers work in waves (fractions of the wavelength) because the sensor's bins and
the issue's targets are stated in waves; :class:`PlantModel` converts from the SI attributes once.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from phasing_env.actuator import ActuatorConfig
from phasing_env.disturbances import DisturbanceConfig
from phasing_env.sensor_model import Calibration


@dataclass(frozen=True)
class PlantModel:
    """The plant as published by ``Piston-v0`` (``env.unwrapped``), in the units controllers use.

    Attributes:
        wavelength_m: Wavelength, metres.
        max_step_waves: Actuator increment of a full action (``|a| = 1``) per frame, waves.
        frame_period_s: Duration of one frame, seconds.
        frame_rate_hz: Loop rate, hertz.
        latency_frames: Frames between a command and the mirror starting to follow it.
        actuator: The actuator's config (stroke, DAC, lag).
        calibration: Nominal ``a, b, c`` ``(K,)`` of the sensor (fractions of the entering light).
        dark_signal: Dark signal added to every expected reading (observation units).
        n_regions: Number of photodiodes ``K``.
        command_index: Index of the previous action in the observation, or None.
        photon_flux: Photons per frame entering the network (the environment's default).
        scenario: The environment's default disturbance.
        env: The unwrapped environment (for :meth:`observation_variance`).
    """

    wavelength_m: float
    max_step_waves: float
    frame_period_s: float
    frame_rate_hz: float
    latency_frames: int
    actuator: ActuatorConfig
    calibration: Calibration
    dark_signal: float
    n_regions: int
    command_index: int | None
    photon_flux: float
    scenario: DisturbanceConfig
    env: Any

    @classmethod
    def from_env(cls, env: gym.Env) -> PlantModel:
        """Read the controller attributes of a ``Piston-v0`` environment (wrapped or not)."""
        u = env.unwrapped
        missing = [name for name in ("wavelength_m", "max_step_m", "calibration", "latency_frames", "actuator")
                   if not hasattr(u, name)]
        if missing:
            raise TypeError(
                f"controllers need a Piston-v0 environment; {type(u).__name__} lacks {missing}; "
                "build it with gymnasium.make('Piston-v0', ...)"
            )
        wavelength = float(u.wavelength_m)
        return cls(
            wavelength_m=wavelength,
            max_step_waves=float(u.max_step_m) / wavelength,
            frame_period_s=float(u.frame_period_s),
            frame_rate_hz=float(u.frame_rate_hz),
            latency_frames=int(u.latency_frames),
            actuator=u.actuator,
            calibration=u.calibration,
            dark_signal=float(u.dark_signal),
            n_regions=int(u.n_regions),
            command_index=u.command_index,
            photon_flux=float(u.photon_flux),
            scenario=u.scenario,
            env=u,
        )

    def expected_readings(self, phi_rad: float, contrast: float = 1.0, scale: float = 1.0) -> np.ndarray:
        """Expected observation ``(K,)`` at piston phase ``phi_rad``: ``scale (a + contrast (b cos
        + c sin)) + dark``; ``contrast`` is the fringe loss of motion within the frame."""
        cal = self.calibration
        return scale * (cal.a + contrast * (cal.b * np.cos(phi_rad) + cal.c * np.sin(phi_rad))) + self.dark_signal

    def observation_variance(self, expected: np.ndarray) -> np.ndarray:
        """Variance ``(K,)`` of the readings whose expectation is ``expected`` (the env's noise model)."""
        return self.env.observation_variance(expected)


class ActuatorReplica:
    """The controller's copy of the actuator, advanced with the actions it sends.

    Args:
        plant: The plant; positions are kept in waves.

    Attributes:
        command_waves: Commanded position after the stroke clip.
        mirror_waves: Mirror position at the end of the last frame.
        previous_mirror_waves: Mirror position at the end of the frame before.
    """

    def __init__(self, plant: PlantModel) -> None:
        act = plant.actuator
        w = plant.wavelength_m
        self._step = plant.max_step_waves
        self._stroke = act.stroke_limit_m / w
        dac = act.dac_step_m
        self._dac = None if dac is None else dac / w
        self._decay = act.lag_decay(plant.frame_rate_hz)
        self._latency = plant.latency_frames
        self.reset()

    def reset(self) -> None:
        """The actuator at rest at 0, as every episode starts."""
        self.command_waves = 0.0
        self.mirror_waves = 0.0
        self.previous_mirror_waves = 0.0
        self._queue: deque[float] = deque([0.0] * self._latency)

    def _drive(self, command: float) -> float:
        return command if self._dac is None else round(command / self._dac) * self._dac

    def step(self, action: float) -> None:
        """Advance one frame with ``action`` in [-1, 1] (what the environment will apply)."""
        command = min(max(self.command_waves + action * self._step, -self._stroke), self._stroke)
        drive = self._drive(command)
        if self._latency:
            self._queue.append(drive)
            drive = self._queue.popleft()
        self.previous_mirror_waves = self.mirror_waves
        self.mirror_waves = drive + (self.mirror_waves - drive) * self._decay
        self.command_waves = command

    def action_for(self, target_waves: float) -> float:
        """Action that puts the mirror at ``target_waves`` at the end of the first frame the next
        command reaches (``latency_frames + 1`` frames ahead), clipped to [-1, 1].

        The drives already queued are replayed through the lag; the new command then has to make
        up the rest in one frame: ``m = u (1 - decay) + decay m_before``.
        """
        mirror = self.mirror_waves
        for queued in self._queue:
            mirror = queued + (mirror - queued) * self._decay
        command = (target_waves - self._decay * mirror) / (1.0 - self._decay)
        action = (command - self.command_waves) / self._step
        return min(max(action, -1.0), 1.0)

    def mirror_ahead(self, frames: int) -> list[float]:
        """Mirror positions at the end of the next ``frames`` frames if no further command came
        (the commands in flight play out, then the drive holds)."""
        mirror = self.mirror_waves
        queue = list(self._queue)
        hold = self._drive(self.command_waves)
        out = []
        for i in range(frames):
            drive = queue[i] if i < len(queue) else hold
            mirror = drive + (mirror - drive) * self._decay
            out.append(mirror)
        return out
