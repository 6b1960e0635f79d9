"""The piston actuator: a fast-steering piston mirror driven by increment commands.

Model, per frame of period ``T`` (the order in which :class:`~phasing_env.kernel.PistonKernel`
applies it):

1. Increment: the action ``a`` in ``[-1, 1]`` adds ``a * max_step_m`` to the commanded position.
2. Stroke: the commanded position is clipped to ``[-stroke_limit_m, +stroke_limit_m]``.
3. DAC: the drive signal is the commanded position rounded to the DAC step
   ``2 * stroke_limit_m / (2**dac_bits - 1)`` (no rounding when ``dac_bits`` is None).
4. Latency: the drive signal reaches the mirror ``latency_frames`` frames later (0: during the
   exposure of the same step; 1, the default: one frame later, the time to read out and compute).
5. Lag: the mirror approaches its drive signal as a first-order system,
   ``y <- u + (y - u) exp(-T / lag_time_constant_s)`` (exact for a drive held over the frame;
   0 moves it at once).

Defaults: a step of 60 nm (0.1 waves, one of the paper's subranges) per frame lets the loop
cancel the largest static offset of the presets (0.4 waves) in four frames while the fastest
preset motion (vibration, about 0.007 waves per frame) uses a few per cent of it; 0.2 ms lag
(an 800 Hz mechanical bandwidth, ordinary for a small piezo stage); +-10 um stroke and a 16-bit
DAC (0.3 nm steps, 5e-4 waves).

:func:`advance` is that frame, written once on arrays: the environment's kernel runs it on its
batch and a controller's replica (:class:`agents.plant.ActuatorReplica`) on its own copy, in its
own length unit (:meth:`ActuatorConfig.constants`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odnn.checks import require_int, require_non_negative, require_positive


@dataclass(frozen=True)
class ActuatorConfig:
    """A piston actuator (SI units).

    Attributes:
        max_step_m: Position increment of a full action (``|a| = 1``) in one frame, metres.
        lag_time_constant_s: First-order time constant of the mirror, seconds (0: instant).
        latency_frames: Whole frames between a command and the mirror starting to follow it.
        stroke_limit_m: Largest commanded ``|position|``, metres.
        dac_bits: Resolution of the drive over the full stroke, or None for an ideal drive.
    """

    max_step_m: float = 60e-9
    lag_time_constant_s: float = 2e-4
    latency_frames: int = 1
    stroke_limit_m: float = 10e-6
    dac_bits: int | None = 16

    def __post_init__(self) -> None:
        require_positive("max_step_m", self.max_step_m, "m",
                         "pass the largest increment per frame in metres (e.g. 60e-9)")
        require_non_negative("lag_time_constant_s", self.lag_time_constant_s, "s",
                             "pass the mirror's time constant in seconds (0 for an instant mirror)")
        require_int("latency_frames", self.latency_frames, 0, 1000, "pass a whole number of frames (default 1)")
        require_positive("stroke_limit_m", self.stroke_limit_m, "m",
                         "pass the largest |position| in metres (e.g. 10e-6)")
        if self.dac_bits is not None:
            require_int("dac_bits", self.dac_bits, 2, 52, "pass the DAC resolution in bits, or None for none")

    @property
    def dac_step_m(self) -> float | None:
        """Drive resolution in metres (None: continuous)."""
        if self.dac_bits is None:
            return None
        return 2 * self.stroke_limit_m / (2**self.dac_bits - 1)

    def lag_decay(self, frame_rate_hz: float) -> float:
        """Fraction ``exp(-T / tau)`` of the mirror's distance to its drive left after a frame."""
        if self.lag_time_constant_s == 0:
            return 0.0
        return math.exp(-1.0 / (frame_rate_hz * self.lag_time_constant_s))

    def constants(self, frame_rate_hz: float, unit_m: float = 1.0) -> ActuatorConstants:
        """The per-frame constants of :func:`advance` with lengths in units of ``unit_m`` metres
        (1: metres, the environment's; the wavelength: waves, the controllers')."""
        dac = self.dac_step_m
        dac_step = None if dac is None else dac / unit_m
        return ActuatorConstants(self.max_step_m / unit_m, self.stroke_limit_m / unit_m, dac_step,
                                 None if dac_step is None else 1.0 / dac_step, self.lag_decay(frame_rate_hz),
                                 self.latency_frames)


@dataclass(frozen=True)
class ActuatorConstants:
    """An actuator at one frame rate, in one length unit.

    Attributes:
        max_step: Increment of a full action.
        stroke: Largest commanded ``|position|``.
        dac_step: Drive resolution (None: continuous).
        inv_dac_step: Its inverse (None: continuous).
        lag_decay: ``exp(-T / tau)`` (0: an instant mirror).
        latency: Frames of delay.
    """

    max_step: float
    stroke: float
    dac_step: float | None
    inv_dac_step: float | None
    lag_decay: float
    latency: int

    def drive(self, command: np.ndarray | float) -> np.ndarray | float:
        """The drive signal of a commanded position (DAC rounding, half to even)."""
        if self.inv_dac_step is None:
            return command
        return np.rint(command * self.inv_dac_step) * self.dac_step

    def lag(self, mirror: np.ndarray | float, drive: np.ndarray | float) -> np.ndarray | float:
        """The mirror after one frame of the first-order lag towards ``drive``."""
        return drive + (mirror - drive) * self.lag_decay if self.lag_decay != 0.0 else drive


def advance(k: ActuatorConstants, command: np.ndarray | float, mirror: np.ndarray | float, queue: np.ndarray,
            slot: int, action: np.ndarray | float) -> tuple[np.ndarray | float, np.ndarray | float, int]:
    """One frame of the actuator (steps 1-5 of the module docstring).

    Args:
        k: The constants.
        command: Commanded position(s) before the frame, ``(n,)`` or a float.
        mirror: Mirror position(s) at the end of the frame before.
        queue: ``(..., latency)`` drive signals on their way to the mirror, a ring whose oldest
            entry is at ``slot`` (updated in place).
        slot: Index of the oldest entry.
        action: Action(s) in ``[-1, 1]``.

    Returns:
        The new command, the mirror at the end of the frame, and the ring's new oldest slot.
    """
    command = np.maximum(np.minimum(command + action * k.max_step, k.stroke), -k.stroke)
    drive = k.drive(command)
    if k.latency:
        drive, queue[..., slot] = queue[..., slot].copy(), drive  # the oldest entry leaves
        slot = (slot + 1) % k.latency
    return command, k.lag(mirror, drive), slot


def queued_drives(queue: np.ndarray, slot: int) -> np.ndarray:
    """The drives in a latency ring, oldest first (the order they reach the mirror): ``np.roll(queue,
    -slot, axis=-1)``, without its general-axis bookkeeping (read every frame by the model-based
    controllers)."""
    return np.concatenate((queue[..., slot:], queue[..., :slot]), axis=-1)
