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
* with ``telemetry_frames`` > 0, three statistics of the episode's own telemetry over that many
  frames (exponentially weighted, bias-corrected at the episode's start as Adam's moments are):
  the RMS of the pseudo-open-loop piston about its mean (scaled by ``SPREAD_SCALE_WAVES``), of its
  increments and of its second differences (by ``INCREMENT_SCALE_WAVES``): how far, how fast and
  how jerkily this episode's disturbance moves, photon noise included. A window of sixteen frames
  cannot tell a static offset from a slow drift, or the photon noise of dim light from motion;
  these can, as the identified Kalman filters' telemetry does, from the readings alone.

Nothing else: the features are what a user of the telescope has (the readings, the policy's own
commands, the actuator's data sheet and the sensor's calibration), never the simulator's
disturbance settings; a policy learns the disturbance from the history, as the identified Kalman
filters do from their telemetry.

Features are clipped to ``[-FEATURE_LIMIT, FEATURE_LIMIT]``. One class computes them for a batch of
loops (:class:`PolicyFeatures`): the training wrapper (:class:`agents.rl.FeatureVecEnv`) steps
many, the controller (:class:`agents.policy.PolicyController`) one, so the two can never disagree.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from odnn.checks import require_int

from .plant import PlantModel
from .readout import PhaseReadout

#: Version of the feature layout, recorded in policy sidecars: a policy trained on another
#: version would receive numbers with other meanings.
FEATURES_VERSION = 3
#: Largest |feature| (ten full steps: one wave for the default actuator).
FEATURE_LIMIT = 10.0
#: Scale of the frame-to-frame increments of the piston history, waves (the fastest preset moves
#: about 0.012 waves per frame).
INCREMENT_SCALE_WAVES = 0.01
#: Scale of the piston's spread about its running mean, waves (the presets' open-loop RMS is 0.04-0.23).
SPREAD_SCALE_WAVES = 0.05
#: Number of telemetry statistics.
TELEMETRY_SIZE = 3
#: The episode frame from which each running mean of :meth:`PolicyFeatures._telemetry` counts (p, p^2,
#: the first and the second difference squared).
_TELEMETRY_STARTS = np.array([1, 1, 2, 3])


@dataclass(frozen=True)
class FeatureConfig:
    """Layout of the policy's observation.

    Attributes:
        history_frames: Frames of pseudo-open-loop piston.
        action_frames: Past actions.
        telemetry_frames: Time constant of the telemetry statistics, frames (0: none).
    """

    history_frames: int = 16
    action_frames: int = 2
    telemetry_frames: int = 200

    def __post_init__(self) -> None:
        for name, low in (("history_frames", 1), ("action_frames", 0)):
            value = getattr(self, name)
            require_int(name, value, low, 64, "the policy needs at least the current frame" if low else "")
        require_int("telemetry_frames", self.telemetry_frames, 0, 10**6, "pass a time constant in frames (0: none)")

    @property
    def size(self) -> int:
        """Length of the feature vector."""
        return self.history_frames + 2 + self.action_frames + (TELEMETRY_SIZE if self.telemetry_frames else 0)

    def to_dict(self) -> dict:
        """Plain values for JSON."""
        return asdict(self)


class PolicyFeatures:
    """The feature histories of ``n`` loops.

    Args:
        plant: The plant (calibration and actuator scale).
        config: The layout.
        n: Number of loops.
    """

    def __init__(self, plant: PlantModel, config: FeatureConfig | None = None, n: int = 1) -> None:
        self.config = config or FeatureConfig()
        self.n = n
        self.readout = PhaseReadout(plant)
        self._inv_step = 1.0 / plant.max_step_waves
        h, na = self.config.history_frames, self.config.action_frames
        self._pistons = np.zeros((n, h))  # newest first
        self._actions = np.zeros((n, na))
        self._started = np.zeros(n, dtype=bool)
        #: ``(n,)`` the calibrated phase of the last frame, waves (NaN before the first).
        self.phase_waves = np.full(n, math.nan)
        tau = self.config.telemetry_frames
        self._alpha = 1.0 / tau if tau else 0.0
        self._moments = np.zeros((n, 4))  # running means of p, p^2, (dp)^2, (d2p)^2
        self._weights = np.zeros((n, 4))  # their bias corrections, 1 - (1 - alpha)^frames
        self._origin = np.zeros(n)  # the episode's first piston
        self._frames = np.zeros(n, dtype=np.int64)

    def reset(self, idx: np.ndarray | None = None) -> None:
        """Forget the episodes of loops ``idx`` (None: all): their next frame is the first."""
        sel = slice(None) if idx is None else idx
        self._actions[sel] = 0.0
        self._started[sel] = False
        self.phase_waves[sel] = math.nan
        self._moments[sel] = 0.0
        self._weights[sel] = 0.0
        self._frames[sel] = 0

    def record_action(self, actions: np.ndarray) -> None:
        """Remember the actions ``(n,)`` applied after the last observation."""
        if self.config.action_frames:
            self._actions[:, 1:] = self._actions[:, :-1]
            self._actions[:, 0] = actions

    def observe(self, readings: np.ndarray, mirror_mid_waves: np.ndarray, command_waves: np.ndarray) -> np.ndarray:
        """Features ``(n, size)`` float32 after the frames ``readings`` ``(n, K)`` were read, with
        the actuator replica's mirror at mid-frame and its command ``(n,)`` (waves)."""
        phase = self.readout.phase_waves(readings)
        self.phase_waves = phase
        piston = phase + mirror_mid_waves
        hist = self._pistons
        fresh = ~self._started
        hist[:, 1:] = hist[:, :-1]
        hist[:, 0] = piston
        if fresh.any():  # an episode's first frame is held over the whole history
            hist[fresh] = piston[fresh, None]
            self._started[fresh] = True
        h, na = self.config.history_frames, self.config.action_frames
        out = np.empty((self.n, self.config.size))
        out[:, 0] = (hist[:, 0] - command_waves) * self._inv_step
        out[:, 1:h] = (hist[:, :-1] - hist[:, 1:]) * (1.0 / INCREMENT_SCALE_WAVES)
        out[:, h] = np.cos(2 * math.pi * phase)
        out[:, h + 1] = np.sin(2 * math.pi * phase)
        out[:, h + 2:h + 2 + na] = self._actions
        if self._alpha:
            out[:, h + 2 + na:] = self._telemetry(hist)
        np.clip(out, -FEATURE_LIMIT, FEATURE_LIMIT, out=out)
        return out.astype(np.float32)

    def _telemetry(self, hist: np.ndarray) -> np.ndarray:
        """``(n, 3)`` the telemetry statistics after this frame (the history ``hist``, newest first,
        holds the first frame repeated until the episode has more: those differences are not
        counted). Basic IEEE arithmetic only, so that a loop's numbers do not depend on the batch."""
        frames = self._frames = self._frames + 1
        first = frames == 1
        self._origin[first] = hist[first, 0]
        p = hist[:, 0] - self._origin  # about the first frame: no cancellation in the spread
        zero = np.zeros(self.n)
        d1 = hist[:, 0] - hist[:, 1] if hist.shape[1] > 1 else zero
        d2 = hist[:, 0] - 2 * hist[:, 1] + hist[:, 2] if hist.shape[1] > 2 else zero
        a, m, w = self._alpha, self._moments, self._weights
        x = np.stack([p, p * p, d1 * d1, d2 * d2], axis=1)
        live = frames[:, None] >= _TELEMETRY_STARTS  # a difference counts from the frame that has its predecessors
        np.copyto(m, m + a * (x - m), where=live)
        np.copyto(w, w + a * (1.0 - w), where=live)
        mean = np.divide(m, w, out=np.zeros_like(m), where=w > 0)
        out = np.empty((self.n, TELEMETRY_SIZE))
        out[:, 0] = np.sqrt(np.maximum(mean[:, 1] - mean[:, 0] * mean[:, 0], 0.0)) / SPREAD_SCALE_WAVES
        out[:, 1] = np.sqrt(mean[:, 2]) / INCREMENT_SCALE_WAVES
        out[:, 2] = np.sqrt(mean[:, 3]) / INCREMENT_SCALE_WAVES
        return out
