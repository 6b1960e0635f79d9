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
  these can, as the identified Kalman filters' telemetry does, from the readings alone;
* with ``predictor_order`` p > 0, the pseudo-open-loop piston one and two frames ahead, relative to
  the command (as the first feature), predicted by an autoregressive model of order p (and a
  constant) that recursive least squares fits to the episode's own pseudo-open-loop piston, frame by
  frame, forgetting with a time constant of ``predictor_frames`` (Haykin, *Adaptive Filter Theory*,
  ch. 10; the two-frame prediction iterates the model once more). A line's frequency and phase, and a
  drift's rate, are what a prediction needs and what a short window of history shows only through a
  function the policy would have to learn for every frequency; the fit adapts to each episode's
  disturbance as the identified Kalman filters do. It holds the current piston until it has
  ``2 p`` frames of the episode.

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
#: Number of predictor features (the piston one and two frames ahead).
PREDICTION_SIZE = 2
#: Initial covariance of the predictor's recursive least squares, in units of ``INCREMENT_SCALE_WAVES``
#: (a weak prior: the first frames of data dominate it).
_PREDICTOR_PRIOR = 1e4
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
        predictor_order: Order of the autoregressive predictor of the pseudo-open-loop piston (0: none).
        predictor_frames: The predictor's forgetting time constant, frames.
    """

    history_frames: int = 16
    action_frames: int = 2
    telemetry_frames: int = 200
    predictor_order: int = 0
    predictor_frames: int = 200

    def __post_init__(self) -> None:
        for name, low in (("history_frames", 1), ("action_frames", 0)):
            value = getattr(self, name)
            require_int(name, value, low, 64, "the policy needs at least the current frame" if low else "")
        require_int("telemetry_frames", self.telemetry_frames, 0, 10**6, "pass a time constant in frames (0: none)")
        require_int("predictor_order", self.predictor_order, 0, 64, "pass the autoregressive order (0: no predictor)")
        require_int("predictor_frames", self.predictor_frames, 2, 10**6,
                    "pass the predictor's forgetting time constant in frames")

    @property
    def size(self) -> int:
        """Length of the feature vector."""
        return (self.history_frames + 2 + self.action_frames + (TELEMETRY_SIZE if self.telemetry_frames else 0)
                + (PREDICTION_SIZE if self.predictor_order else 0))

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
        self._x = np.zeros((n, 4))  # this frame's p, p^2, (dp)^2, (d2p)^2
        self._origin = np.zeros(n)  # the episode's first piston
        self._frames = np.zeros(n, dtype=np.int64)
        p = self.config.predictor_order
        if p:
            self._forget = 1.0 - 1.0 / self.config.predictor_frames
            # the regressors: the last p pistons about the origin (newest first, increment scale) and a constant
            self._ar_x = np.zeros((n, p + 1))
            self._ar_theta = np.zeros((n, p + 1))  # the model: p coefficients and a constant
            self._ar_cov = np.zeros((n, p + 1, p + 1))  # the recursive least squares' inverse information
            self._ar_frames = np.zeros(n, dtype=np.int64)
            self._ar_restart(slice(None))

    def reset(self, idx: np.ndarray | None = None) -> None:
        """Forget the episodes of loops ``idx`` (None: all): their next frame is the first."""
        sel = slice(None) if idx is None else idx
        self._actions[sel] = 0.0
        self._started[sel] = False
        self.phase_waves[sel] = math.nan
        self._moments[sel] = 0.0
        self._weights[sel] = 0.0
        self._frames[sel] = 0
        if self.config.predictor_order:
            self._ar_restart(sel)

    def _ar_restart(self, sel: slice | np.ndarray) -> None:
        """Forget the predictor's fit of loops ``sel``."""
        self._ar_x[sel, :-1] = 0.0
        self._ar_x[sel, -1] = 1.0
        self._ar_theta[sel] = 0.0
        self._ar_cov[sel] = _PREDICTOR_PRIOR * np.eye(self.config.predictor_order + 1)
        self._ar_frames[sel] = 0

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
            self._origin[fresh] = piston[fresh]
            self._started[fresh] = True
        h, na = self.config.history_frames, self.config.action_frames
        out = np.empty((self.n, self.config.size))
        out[:, 0] = (hist[:, 0] - command_waves) * self._inv_step
        out[:, 1:h] = (hist[:, :-1] - hist[:, 1:]) * (1.0 / INCREMENT_SCALE_WAVES)
        out[:, h] = np.cos(2 * math.pi * phase)
        out[:, h + 1] = np.sin(2 * math.pi * phase)
        out[:, h + 2:h + 2 + na] = self._actions
        col = h + 2 + na
        if self._alpha:
            out[:, col:col + TELEMETRY_SIZE] = self._telemetry(hist)
            col += TELEMETRY_SIZE
        if self.config.predictor_order:
            ahead = self._predict(piston)  # (n, 2) waves
            out[:, col:] = (ahead - command_waves[:, None]) * self._inv_step
        np.maximum(out, -FEATURE_LIMIT, out=out)  # np.clip, without its wrappers' cost at one loop
        np.minimum(out, FEATURE_LIMIT, out=out)
        return out.astype(np.float32)

    def _telemetry(self, hist: np.ndarray) -> np.ndarray:
        """``(n, 3)`` the telemetry statistics after this frame (the history ``hist``, newest first,
        holds the first frame repeated until the episode has more: those differences are not
        counted). Basic IEEE arithmetic only, so that a loop's numbers do not depend on the batch."""
        frames = self._frames
        frames += 1
        x, h0 = self._x, hist[:, 0]
        p = np.subtract(h0, self._origin, out=x[:, 0])  # about the first frame: no cancellation in the spread
        np.multiply(p, p, out=x[:, 1])
        if hist.shape[1] > 1:
            d1 = h0 - hist[:, 1]
            np.multiply(d1, d1, out=x[:, 2])
        else:
            x[:, 2] = 0.0
        if hist.shape[1] > 2:
            d2 = h0 - 2 * hist[:, 1] + hist[:, 2]
            np.multiply(d2, d2, out=x[:, 3])
        else:
            x[:, 3] = 0.0
        a, m, w = self._alpha, self._moments, self._weights
        if frames.min() >= _TELEMETRY_STARTS[-1]:  # every statistic counts in every loop: the same arithmetic
            m += a * (x - m)
            w += a * (1.0 - w)
            mean = m / w
        else:
            live = frames[:, None] >= _TELEMETRY_STARTS  # a difference counts from the frame that has its predecessors
            np.copyto(m, m + a * (x - m), where=live)
            np.copyto(w, w + a * (1.0 - w), where=live)
            mean = np.divide(m, w, out=np.zeros_like(m), where=w > 0)
        out = np.empty((self.n, TELEMETRY_SIZE))
        out[:, 0] = np.sqrt(np.maximum(mean[:, 1] - mean[:, 0] * mean[:, 0], 0.0)) / SPREAD_SCALE_WAVES
        out[:, 1] = np.sqrt(mean[:, 2]) / INCREMENT_SCALE_WAVES
        out[:, 2] = np.sqrt(mean[:, 3]) / INCREMENT_SCALE_WAVES
        return out

    def _predict(self, piston: np.ndarray) -> np.ndarray:
        """``(n, 2)`` the pseudo-open-loop piston one and two frames after this one's, waves: the
        autoregressive model's predictions after its recursive least-squares update with ``piston``
        ``(n,)`` (the current piston itself until a loop has ``2 p`` frames, or where it is not finite).
        Elementwise arithmetic and per-loop reductions only, so that a loop's numbers do not depend on
        the batch."""
        p, lam, add = self.config.predictor_order, self._forget, np.add.reduce
        x, theta, cov = self._ar_x, self._ar_theta, self._ar_cov  # x: the last p pistons (newest first), 1
        finite = np.isfinite(piston)
        steady = finite.all() and self._ar_frames.min() >= 2 * p  # every loop fits and predicts
        if steady:
            y = (piston - self._origin) * (1.0 / INCREMENT_SCALE_WAVES)
            fit = None
        else:
            y = np.where(finite, piston - self._origin, 0.0) * (1.0 / INCREMENT_SCALE_WAVES)
            fit = finite & (self._ar_frames >= p)
        if steady or fit.any():  # recursive least squares with forgetting, on the regressors of this frame's piston
            px = add(cov * x[:, None, :], axis=2)  # cov x (cov is symmetric); no BLAS, whose sums may follow alignment
            denom = lam + add(x * px, axis=1)
            gain = px * ((y - add(x * theta, axis=1)) / denom)[:, None]
            update = px[:, :, None] * px[:, None, :] / denom[:, None, None]  # symmetric to the last bit
            if steady or fit.all():
                theta += gain
                cov -= update
                cov *= 1.0 / lam
            else:
                np.copyto(theta, theta + gain, where=fit[:, None])
                np.copyto(cov, (cov - update) * (1.0 / lam), where=fit[:, None, None])
        if steady or finite.all():
            x[:, 1:p] = x[:, :p - 1]
            x[:, 0] = y
            self._ar_frames += 1
        else:
            x[finite, 1:p] = x[finite, :p - 1]
            x[finite, 0] = y[finite]
            self._ar_frames += finite
        ahead = np.empty((self.n, PREDICTION_SIZE))
        one = ahead[:, 0] = add(x * theta, axis=1)
        ahead[:, 1] = one * theta[:, 0] + add(x[:, :p - 1] * theta[:, 1:p], axis=1) + theta[:, p]
        ahead *= INCREMENT_SCALE_WAVES
        ahead += self._origin[:, None]
        if not steady:
            hold = ~finite | (self._ar_frames < 2 * p)
            ahead[hold] = piston[hold, None]
        return ahead
