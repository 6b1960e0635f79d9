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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import _validation as v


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
        v.positive("max_step_m", self.max_step_m, "m", "pass the largest increment per frame in metres (e.g. 60e-9)")
        v.non_negative("lag_time_constant_s", self.lag_time_constant_s, "s",
                       "pass the mirror's time constant in seconds (0 for an instant mirror)")
        v.integer("latency_frames", self.latency_frames, 0, 1000, "pass a whole number of frames (default 1)")
        v.positive("stroke_limit_m", self.stroke_limit_m, "m", "pass the largest |position| in metres (e.g. 10e-6)")
        if self.dac_bits is not None:
            v.integer("dac_bits", self.dac_bits, 2, 52, "pass the DAC resolution in bits, or None for none")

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
