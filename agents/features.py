"""What the RL policy sees: a short history of the calibrated readout, relative to the mirror.

A network fed the raw readings would have to learn the sensor (its ten phase offsets differ from
one trained sensor to the next) as well as the control law. The policy instead sees, each frame,
the calibrated least-squares phase (:class:`agents.readout.PhaseReadout`), so a policy trained on
one sensor drives any calibrated sensor. Per frame ``t``:

* the pseudo-open-loop piston ``p_t = phase_t + mirror at mid-frame`` (waves; the mirror comes
  from the actuator replica, driven by the policy's own actions): the current one relative to
  the current command ``c``, in units of the actuator's full step, ``(p_t - c) / max_step`` (an
  ideal controller commands about the predicted disturbance minus ``c``), and its last
  ``history_frames - 1`` frame-to-frame increments ``(p_{t-i} - p_{t-i-1}) / INCREMENT_SCALE_WAVES``
  (the motion the policy must extrapolate over the loop's delay, at a scale where it is of
  order one: the policy's job is a short linear prediction plus the handling of lock, clipping
  and noise);
* ``cos`` and ``sin`` of the current phase (the loop's state on the circle, for acquisition);
* the last ``action_frames`` actions (the commands still in flight);
* with ``scenario_context``, the disturbance's statistics (:func:`scenario_context`): what the
  scenario-aware Kalman filter knows, as seven numbers of order one, so that one policy can
  learn a control law per kind of disturbance.

Features are clipped to ``[-FEATURE_LIMIT, FEATURE_LIMIT]``. The same class serves training (the
:class:`agents.rl.FeatureObservation` wrapper) and inference (:class:`agents.policy.PolicyController`),
so the two can never disagree.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from odnn.checks import require_int
from phasing_env.config import NOISE_BLOCK_FRAMES
from phasing_env.disturbances import DisturbanceConfig, frame_parameters

from .plant import ActuatorReplica, PlantModel
from .readout import PhaseReadout

#: Version of the feature layout, recorded in policy sidecars: a policy trained on another
#: version would receive numbers with other meanings.
FEATURES_VERSION = 2
#: Largest |feature| (ten full steps: one wave for the default actuator).
FEATURE_LIMIT = 10.0
#: Scale of the frame-to-frame increments of the piston history, waves (the fastest preset moves
#: about 0.012 waves per frame).
INCREMENT_SCALE_WAVES = 0.01
#: Length of :func:`scenario_context`.
CONTEXT_SIZE = 7


def scenario_context(config: DisturbanceConfig, frame_rate_hz: float, wavelength_m: float) -> np.ndarray:
    """The disturbance's statistics per frame, in waves, scaled by the presets' sizes to order one:
    static range / 0.4, walk start / 0.2, walk step / 5e-3, atmospheric RMS (turbulence or seeing) / 0.1,
    and of the vibration lines the RMS position / 0.04, velocity / 7e-3 and acceleration / 2e-3 per frame."""
    fp = frame_parameters(config, frame_rate_hz, NOISE_BLOCK_FRAMES)
    w = 1.0 / wavelength_m
    amp = np.asarray(fp.vib_amp_m, dtype=np.float64) * w
    rate = np.asarray(fp.vib_rad_per_frame, dtype=np.float64)
    return np.array([
        fp.static_range_m * w / 0.4, fp.start_range_m * w / 0.2, fp.walk_step_m * w / 5e-3,
        math.hypot(fp.turb_rms_m, fp.seeing_rms_m) * w / 0.1,
        math.sqrt(np.sum(amp**2) / 2) / 0.04, math.sqrt(np.sum((amp * rate) ** 2) / 2) / 7e-3,
        math.sqrt(np.sum((amp * rate**2) ** 2) / 2) / 2e-3,
    ])


@dataclass(frozen=True)
class FeatureConfig:
    """Layout of the policy's observation.

    Attributes:
        history_frames: Frames of pseudo-open-loop piston.
        action_frames: Past actions.
        scenario_context: Append the disturbance's statistics.
    """

    history_frames: int = 16
    action_frames: int = 2
    scenario_context: bool = True

    def __post_init__(self) -> None:
        for name, low in (("history_frames", 1), ("action_frames", 0)):
            value = getattr(self, name)
            require_int(name, value, low, 64, "the policy needs at least the current frame" if low else "")

    @property
    def size(self) -> int:
        """Length of the feature vector."""
        return self.history_frames + 2 + self.action_frames + (CONTEXT_SIZE if self.scenario_context else 0)

    def to_dict(self) -> dict:
        """Plain values for JSON."""
        return asdict(self)


class PolicyFeatures:
    """The feature history of one loop.

    Args:
        plant: The plant (calibration and actuator scale).
        actuator: The replica that follows the actions actually applied (the caller advances it).
        config: The layout.
    """

    def __init__(self, plant: PlantModel, actuator: ActuatorReplica, config: FeatureConfig | None = None) -> None:
        self.config = config or FeatureConfig()
        self.plant = plant
        self.actuator = actuator
        self.readout = PhaseReadout(plant)
        self._inv_step = 1.0 / plant.max_step_waves
        self.set_scenario(plant.scenario)
        self.reset()

    def set_scenario(self, config: DisturbanceConfig) -> None:
        """The disturbance of the coming episodes (for ``scenario_context``)."""
        p = self.plant
        self._context = scenario_context(config, p.frame_rate_hz, p.wavelength_m)

    def reset(self) -> None:
        """Forget the episode (the next frame is the first)."""
        self._pistons: deque[float] = deque(maxlen=self.config.history_frames)
        self._actions: deque[float] = deque([0.0] * self.config.action_frames, maxlen=max(self.config.action_frames, 1))
        self.phase_waves = math.nan

    def record_action(self, action: float) -> None:
        """Remember the action applied after the last observation."""
        if self.config.action_frames:
            self._actions.appendleft(action)

    def observe(self, readings: np.ndarray) -> np.ndarray:
        """Features ``(size,)`` float32 after the frame ``readings`` ``(K,)`` was read."""
        phase = float(self.readout.phase_waves(readings))
        self.phase_waves = phase
        a = self.actuator
        piston = phase + 0.5 * (a.previous_mirror_waves + a.mirror_waves)
        if not self._pistons:
            self._pistons.extend([piston] * self.config.history_frames)  # the first frame held
        else:
            self._pistons.appendleft(piston)
        out = np.empty(self.config.size, dtype=np.float64)
        h = self.config.history_frames
        history = np.fromiter(self._pistons, dtype=np.float64, count=h)  # newest first
        out[0] = (history[0] - a.command_waves) * self._inv_step
        out[1:h] = (history[:-1] - history[1:]) * (1.0 / INCREMENT_SCALE_WAVES)
        out[h] = math.cos(2 * math.pi * phase)
        out[h + 1] = math.sin(2 * math.pi * phase)
        n_act = self.config.action_frames
        if n_act:
            out[h + 2:h + 2 + n_act] = np.fromiter(self._actions, dtype=np.float64, count=n_act)
        if self.config.scenario_context:
            out[h + 2 + n_act:] = self._context
        np.clip(out, -FEATURE_LIMIT, FEATURE_LIMIT, out=out)
        return out.astype(np.float32)
