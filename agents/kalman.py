"""Kalman controllers built on filterpy: the filter estimates the disturbance, the mirror cancels
its prediction.

All three estimate the *disturbance* (the pseudo-open-loop piston): the residual the sensor sees
is ``d - m`` and the controller knows the mirror ``m`` exactly from its actuator replica
(:class:`agents.plant.ActuatorReplica`). Each frame:

1. ``predict``: advance the state one frame;
2. ``update`` with the frame just read (exposed from the end of the previous frame to the end
   of this one, so the sensor sees the residual at mid-frame; :mod:`agents.disturbance_model`);
3. control: the next command reaches the mirror ``latency_frames + 1`` frames from now, so the
   mirror is sent to the disturbance predicted for then (``C F^(L+1) x``), through the
   replica's lag and latency (:meth:`agents.plant.ActuatorReplica.action_for`).

Measurements:

* :class:`KalmanController` (``kalman``): filterpy ``KalmanFilter`` on the paper's bin-centre
  estimate, a ``[piston, rate]`` model, measurement noise of a uniform error over one bin
  (``w^2 / 12``); the wrapped bin estimate is unwrapped around the prediction.
* :class:`EKFController` (``ekf``): filterpy ``ExtendedKalmanFilter`` whose measurement is the
  ten readings themselves, modelled by the calibrated response
  ``scale (a + sinc(h) (b cos phi + c sin phi)) + dark`` at the mid-frame phase ``phi`` (``h``:
  half the phase swept in the frame), with the environment's noise variance at the predicted
  signal. It tracks piston far below the bin size, to the photon-noise limit.
* :class:`UKFController` (``ukf``): the same model with filterpy's ``UnscentedKalmanFilter``.
* :class:`UnwrappingEKF` (``ekf-unwrap``): the honest EKF on a two-wavelength sensor, its state
  placed on the right fringe by the two bands (``sensor="dual"``).

Their disturbance model (``disturbance=``):

* ``"identified"`` (``ekf``, ``ukf``): honest. The filter records pseudo-open-loop telemetry (the
  calibrated least-squares phase of each frame, unwrapped around the filter's prediction, plus the
  mirror's mid-frame position: what a telescope measures); ``identify_after`` frames into an
  episode (:data:`IDENTIFY_AFTER`) it fits vibration lines and a walk to it
  (:func:`agents.identification.identify`) and continues on that model, refitted every
  ``reidentify_every`` frames on the episode's last ``window`` frames, so a disturbance that
  changes is followed. The filter's estimate of the disturbance carries over each change of model.
  The first episode starts on the generic ``[piston, rate]`` model; later ones on the model
  identified last (the telescope's vibrations outlive an episode), at unknown line phases.
* ``"scenario"`` (``ekf-oracle``, ``ukf-oracle``, :class:`EKFOracle`, :class:`UKFOracle`): the
  disturbance statistics read from the simulator's configuration (random walk, turbulence stages,
  one oscillator per vibration line: :func:`agents.disturbance_model.scenario_model`). This is LQG
  with perfect knowledge of the disturbance: an upper bound no telescope's telemetry gives, named
  as one.
* ``"generic"``: the ``[piston, rate]`` model throughout.

Each episode starts from the model's prior, updated once, linearly, with the calibrated
least-squares phase of the first frame (so the non-linear filter starts near the truth even for a
0.4-wave offset).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from filterpy.kalman import update as kalman_update
from filterpy.kalman.unscented_transform import unscented_transform

from odnn.checks import require_int
from phasing_env.exposure import phase_and_contrast

from .base import Controller
from .calibration import InSituCalibration
from .disturbance_model import DisturbanceModel, LoopModel, loop_model, piston_rate_model, scenario_model
from .identification import MIN_FRAMES, WALK_STATES, IdentifiedDisturbance, identify
from .readout import FringeTracker, PhaseReadout, TwoWavelengthReadout, bin_estimate_waves

#: Prior RMS of the flux scale (aberrations of 0.05 waves RMS cost a few per cent of throughput).
SCALE_PRIOR_SIGMA = 0.05
#: Variance (waves^2) added to the first frame's phase: the sensor's zero moves with the episode's
#: aberrations (about 2e-3 waves RMS) and the nominal calibration does not know it.
CALIBRATION_ERROR_WAVES = 3e-3
#: Frames of an episode before an honest filter's first identification (a 17 Hz line shows 1.7
#: periods at 1 kHz, above the lowest frequency the identification searches).
IDENTIFY_AFTER = 100
#: Frames between re-identifications, and the most recent frames each one uses.
REIDENTIFY_EVERY = 100
IDENTIFY_WINDOW = 600
#: The disturbance models of the EKF and UKF (see the module docstring).
DISTURBANCES = ("identified", "scenario", "generic")


def _wrap(x: float) -> float:
    """Wrap waves into [-0.5, 0.5)."""
    return (x + 0.5) % 1.0 - 0.5


class _LoopFilterController(Controller):
    """Shared parts: the loop model, the first-frame initialisation and the control law."""

    def _build_model(self) -> LoopModel:
        raise NotImplementedError

    def _setup(self) -> None:
        self.model = self._build_model()
        self._fit = PhaseReadout(self.plant)
        self._ahead = self.model.ahead_row(self.plant.latency_frames + 1)
        self._row = self.model.disturbance_row

    # The filter's state as a column vector and its covariance (subclasses store them in filterpy).
    def _get(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _set(self, x: np.ndarray, P: np.ndarray) -> None:
        raise NotImplementedError

    def _initial_state(self, readings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prior updated with the first frame's least-squares phase (and flux scale)."""
        m = self.model
        x = m.x0.reshape(-1, 1).copy()
        P = m.P0.copy()
        s, u, v = self._fit.solve(readings)
        phi = math.atan2(v, u)
        z = [phi / (2 * math.pi)]
        rows = [m.disturbance_row]  # piston held during the first frame: d = C x
        phase_var = self._fit.phase_variance_waves2(phi)
        var = [phase_var + CALIBRATION_ERROR_WAVES**2]
        if m.scale_index is not None:
            e = np.zeros(m.n)
            e[m.scale_index] = 1.0
            z.append(s)
            rows.append(e)
            var.append(phase_var * (2 * math.pi) ** 2)  # relative error of the fringe amplitude ~ phase error (rad)
        x, P = kalman_update(x, P, np.array(z).reshape(-1, 1), np.diag(var), np.array(rows))
        return x, P

    def _start(self, readings: np.ndarray) -> float:
        x, P = self._initial_state(readings)
        self._set(x, P)
        return self._control()

    def _control(self) -> float:
        x, _ = self._get()
        x = x.ravel()
        self.estimate_waves = float(self._row @ x) - self.actuator.mirror_waves
        return self.actuator.action_for(float(self._ahead @ x))

    # Mirror positions at the two ends of the frame just read.
    def _mirror_ends(self) -> tuple[float, float]:
        return self.actuator.previous_mirror_waves, self.actuator.mirror_waves


class KalmanController(_LoopFilterController):
    """Linear Kalman filter on the bin-centre estimate, ``[piston, rate]`` state (filterpy).

    Args:
        env: The environment.
        piston_step_waves: Process noise of the piston per frame, waves RMS.
        rate_step_waves: Process noise of the rate per frame, waves RMS.
    """

    name = "kalman"

    def __init__(self, env: gym.Env, piston_step_waves: float = 3e-3, rate_step_waves: float = 3e-4,
                 calibration: InSituCalibration | None = None) -> None:
        self.piston_step_waves, self.rate_step_waves = float(piston_step_waves), float(rate_step_waves)
        super().__init__(env, calibration)

    def _build_model(self) -> LoopModel:
        return loop_model(piston_rate_model(self.piston_step_waves, self.rate_step_waves))

    def _setup(self) -> None:
        super()._setup()
        m = self.model
        self.kf = KalmanFilter(dim_x=m.n, dim_z=1)
        self.kf.F = m.F
        self.kf.Q = m.Q
        self.kf.H = m.mid_frame_row.reshape(1, -1)
        self.kf.R = np.array([[(1.0 / self.plant.n_regions) ** 2 / 12]])  # uniform error over one bin

    def _get(self) -> tuple[np.ndarray, np.ndarray]:
        return self.kf.x, self.kf.P

    def _set(self, x: np.ndarray, P: np.ndarray) -> None:
        self.kf.x, self.kf.P = x, P

    def _initial_state(self, readings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = self.model
        z = bin_estimate_waves(readings, self.plant)
        return kalman_update(m.x0.reshape(-1, 1).copy(), m.P0.copy(), np.array([[z]]), self.kf.R,
                             m.disturbance_row.reshape(1, -1))

    def _act(self, readings: np.ndarray) -> float:
        self.kf.predict()
        m0, m1 = self._mirror_ends()
        mirror_mid = 0.5 * (m0 + m1)
        predicted = (self.kf.H @ self.kf.x).item()
        measured = bin_estimate_waves(readings, self.plant) + mirror_mid
        self.kf.update(np.array([[predicted + _wrap(measured - predicted)]]))  # unwrap around the prediction
        return self._control()

    def __repr__(self) -> str:
        return f"KalmanController(piston_step_waves={self.piston_step_waves}, rate_step_waves={self.rate_step_waves})"


def sigma_points(n: int) -> MerweScaledSigmaPoints:
    """The UKF's sigma points for ``n`` states: Merwe's scaled points, alpha 0.3, beta 2, kappa 0."""
    return MerweScaledSigmaPoints(n, alpha=0.3, beta=2.0, kappa=0.0)


class LinearProcessUKF(UnscentedKalmanFilter):
    """filterpy's ``UnscentedKalmanFilter`` for a linear process ``x' = F x`` and a measurement
    function of all sigma points at once: the same filter, faster.

    The prediction is ``F x`` and ``F P F^T + Q``, which is what the unscented transform of the
    sigma points moved through a linear ``F`` returns (exactly: filterpy's points are symmetric about
    ``x`` and reproduce ``P``); the update passes the sigma points through ``h`` in one vectorised
    call, with filterpy's sigma points and unscented transform (plain means and residuals), instead of
    a Python loop over the ``2 n + 1`` points. ``tests/agents/test_controllers.py`` checks it against
    the stock filter.

    Args:
        F: ``(n, n)`` state transition.
        hx_points: ``hx_points(points (S, n), **hx_args) -> (S, dim_z)``.
        dim_z: Measurement size.
        points: filterpy sigma points (e.g. :func:`sigma_points`).
    """

    def __init__(self, F: np.ndarray, hx_points: Any, dim_z: int, points: Any) -> None:
        self._F = np.asarray(F, dtype=np.float64)
        self._hx_points = hx_points
        super().__init__(dim_x=self._F.shape[0], dim_z=dim_z, dt=1.0, fx=lambda x, dt: self._F @ x,
                         hx=lambda x, **kw: hx_points(x[None, :], **kw)[0], points=points)

    def predict(self, dt: float | None = None, UT: Any = None, fx: Any = None, **fx_args: Any) -> None:
        """The prior ``F x``, ``F P F^T + Q`` and its sigma points (the arguments are filterpy's, unused)."""
        self.x = self._F @ self.x
        self.P = self._F @ self.P @ self._F.T + self.Q
        self.sigmas_f = self.points_fn.sigma_points(self.x, self.P)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def update(self, z: np.ndarray, R: np.ndarray | None = None, **hx_args: Any) -> None:  # type: ignore[override]
        """The UKF update with the measurement ``z`` ``(dim_z,)``; ``hx_args`` go to ``hx_points``."""
        R = self.R if R is None else R
        self.sigmas_h = self._hx_points(self.sigmas_f, **hx_args)
        zp, self.S = unscented_transform(self.sigmas_h, self.Wm, self.Wc, R)
        self.SI = self.inv(self.S)
        pxz = ((self.sigmas_f - self.x) * self.Wc[:, None]).T @ (self.sigmas_h - zp)
        self.K = pxz @ self.SI
        self.y = np.asarray(z, dtype=np.float64) - zp
        self.x = self.x + self.K @ self.y
        self.P = self.P - self.K @ self.S @ self.K.T
        self.z = np.array(z, dtype=np.float64)
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None


class _CalibratedResponse:
    """The measurement model of the EKF and UKF: the ten expected readings of a loop state."""

    def __init__(self, controller: _LoopFilterController) -> None:
        self.plant = controller.plant
        cal = controller.plant.calibration
        self.a, self.b, self.c = cal.a, cal.b, cal.c
        self.dark = controller.plant.dark_signal
        m = controller.model
        self.row = m.disturbance_row
        self.prev = m.previous_index
        self.scale = m.scale_index

    def terms(self, x: np.ndarray, m0: float, m1: float) -> tuple[float, float, float, float]:
        """Mid-frame phase (rad), fringe contrast ``sinc(h)``, flux scale of state ``x``."""
        x = x.ravel()
        psi1 = math.pi * (float(self.row @ x) - m1)  # half phases pi r at the frame's end and start
        psi0 = math.pi * (float(x[self.prev]) - m0)
        phi, contrast = phase_and_contrast(psi0, psi1)  # the environment's exposure
        scale = float(x[self.scale]) if self.scale is not None else 1.0
        return float(phi), float(contrast), scale, psi1 - psi0

    def hx(self, x: np.ndarray, m0: float, m1: float) -> np.ndarray:
        phi, contrast, scale, _ = self.terms(x, m0, m1)
        return self.plant.expected_readings(phi, contrast, scale)

    def hx_points(self, points: np.ndarray, m0: float, m1: float) -> np.ndarray:
        """``(S, K)``: :meth:`hx` of each row of ``points`` ``(S, N)`` in one vectorised call."""
        psi1 = math.pi * (points @ self.row - m1)
        psi0 = math.pi * (points[:, self.prev] - m0)
        phi, contrast = phase_and_contrast(psi0, psi1)
        scale = points[:, self.scale, None] if self.scale is not None else 1.0
        return self.plant.expected_readings(phi[:, None], contrast[:, None], scale)

    def jacobian(self, x: np.ndarray, m0: float, m1: float) -> np.ndarray:
        """``(K, N)``: through the mid-frame phase ``phi = pi (r0 + r1)``, the contrast
        ``sinc(h)``, ``h = pi (r1 - r0)``, and the scale."""
        phi, contrast, scale, half = self.terms(x, m0, m1)
        cos, sin = math.cos(phi), math.sin(phi)
        fringe = self.b * cos + self.c * sin
        d_fringe = (-self.b * sin + self.c * cos) * (scale * contrast * math.pi)  # per unit of r0 and of r1
        if abs(half) > 1e-6:
            d_contrast = (half * math.cos(half) - math.sin(half)) / half**2 * math.pi  # per unit of r1
        else:
            d_contrast = -half / 3 * math.pi
        d_r1 = d_fringe + scale * d_contrast * fringe
        d_r0 = d_fringe - scale * d_contrast * fringe
        H = np.outer(d_r1, self.row)
        H[:, self.prev] += d_r0
        if self.scale is not None:
            H[:, self.scale] = self.a + contrast * fringe
        return H


class EKFController(_LoopFilterController):
    """Extended Kalman filter on the ten calibrated readings (filterpy ``ExtendedKalmanFilter``).

    Args:
        env: The environment.
        disturbance: ``"identified"`` (from telemetry, honest), ``"scenario"`` (the simulator's
            disturbance settings: an oracle) or ``"generic"`` (``[piston, rate]``); see the module
            docstring.
        estimate_scale: Estimate the flux scale of the episode as a state.
        calibration: A measured response in place of the design's.
        identify_after: Frames on the generic model before the first identification.
        reidentify_every: Frames between identifications after that.
        window: Most recent frames each identification uses.
    """

    name = "ekf"

    def __init__(self, env: gym.Env, disturbance: str = "identified", estimate_scale: bool = True,
                 calibration: InSituCalibration | None = None, identify_after: int = IDENTIFY_AFTER,
                 reidentify_every: int = REIDENTIFY_EVERY, window: int = IDENTIFY_WINDOW) -> None:
        if disturbance not in DISTURBANCES:
            raise ValueError(f"disturbance = {disturbance!r} is not supported: allowed {list(DISTURBANCES)}")
        self.disturbance, self.estimate_scale = disturbance, bool(estimate_scale)
        self.identify_after = require_int("identify_after", identify_after, MIN_FRAMES, 10**9,
                                          f"identify on at least {MIN_FRAMES} frames")
        self.reidentify_every = require_int("reidentify_every", reidentify_every, 1, 10**9, "pass a number of frames")
        self.window = require_int("window", window, MIN_FRAMES, 10**9,
                                  f"identify on at least {MIN_FRAMES} frames")
        #: The disturbance identified last (None before the first identification).
        self.identified: IdentifiedDisturbance | None = None
        super().__init__(env, calibration)

    def _base_model(self) -> DisturbanceModel:
        p = self.plant
        if self.disturbance == "scenario":
            return scenario_model(p.scenario, p.frame_rate_hz, p.wavelength_m)
        return piston_rate_model()

    def _build_model(self) -> LoopModel:
        return loop_model(self._base_model(), SCALE_PRIOR_SIGMA if self.estimate_scale else None)

    def _setup(self) -> None:
        super()._setup()
        self._make_filter()

    def _make_filter(self) -> None:
        m = self.model
        self.response = _CalibratedResponse(self)
        self.filter = ExtendedKalmanFilter(dim_x=m.n, dim_z=self.plant.n_regions)
        self.filter.F = m.F
        self.filter.Q = m.Q

    def reset(self) -> None:
        super().reset()
        self._telemetry: list[float] = []
        if self.disturbance == "identified" and self.identified is not None:
            # A new episode of the same telescope: the last model, its lines at unknown phases.
            self._install(loop_model(self.identified.model(start="new"),
                                     SCALE_PRIOR_SIGMA if self.estimate_scale else None))

    @property
    def telemetry_waves(self) -> np.ndarray:
        """The episode's pseudo-open-loop telemetry so far, one sample per frame after the first
        (``disturbance="identified"`` only; empty otherwise)."""
        return np.array(self._telemetry)

    def _install(self, model: LoopModel, x: np.ndarray | None = None, P: np.ndarray | None = None) -> None:
        """Run on ``model`` from now on (with state ``x``, ``P``, when given)."""
        self.model = model
        self._ahead = model.ahead_row(self.plant.latency_frames + 1)
        self._row = model.disturbance_row
        self._make_filter()
        if x is not None:
            self._set(x, P)

    def _get(self) -> tuple[np.ndarray, np.ndarray]:
        return self.filter.x, self.filter.P

    def _set(self, x: np.ndarray, P: np.ndarray) -> None:
        self.filter.x, self.filter.P = x.reshape(-1, 1), P

    def _act(self, readings: np.ndarray) -> float:
        f = self.filter
        f.predict()
        ends = self._mirror_ends()
        if self.disturbance == "identified":
            self._record(readings, ends)
        variance = self.plant.observation_variance(self.response.hx(f.x, *ends))
        f.update(readings.reshape(-1, 1), self._jacobian, self._hx, R=np.diag(variance), args=ends, hx_args=ends)
        if self.disturbance == "identified":
            self._maybe_identify()
        return self._control()

    def _record(self, readings: np.ndarray, ends: tuple[float, float]) -> None:
        """One frame of pseudo-open-loop telemetry: the frame's measured residual (unwrapped around
        the prediction) plus the mirror at mid-frame."""
        x, _ = self._get()
        mirror_mid = 0.5 * (ends[0] + ends[1])
        predicted = float(self.model.mid_frame_row @ x.ravel()) - mirror_mid
        measured = predicted + _wrap(float(self._fit.phase_waves(readings)) - predicted)
        self._telemetry.append(measured + mirror_mid)

    def _maybe_identify(self) -> None:
        n = len(self._telemetry)
        if n < self.identify_after or (n - self.identify_after) % self.reidentify_every:
            return
        ident = identify(np.array(self._telemetry[-self.window:]), self.plant.frame_rate_hz)
        self.identified = ident
        old = self.model
        x_old, p_old = self._get()
        x_old = x_old.ravel()
        d_end, cov_end = float(old.disturbance_row @ x_old), old.disturbance_row @ p_old
        base = ident.model()
        new = loop_model(base, SCALE_PRIOR_SIGMA if self.estimate_scale else None)
        # The identified state refers to the last telemetry sample (mid-frame): advance the lines half
        # a frame to the frame's end, and give the walk what the filter knows of the disturbance.
        x = new.x0.copy()
        first = WALK_STATES  # the walk and its step come first, then two states per line
        half = np.eye(base.n)
        for j in range(len(ident.lines)):
            rate = 0.5 * 2 * math.pi * ident.lines[j].frequency_hz / self.plant.frame_rate_hz
            c, s_ = math.cos(rate), math.sin(rate)
            half[first + 2 * j:first + 2 + 2 * j, first + 2 * j:first + 2 + 2 * j] = [[c, s_], [-s_, c]]
        x[:base.n] = half @ x[:base.n]
        x[0] = d_end - float(base.C[first:] @ x[first:base.n])
        P = new.P0.copy()
        P[:base.n, :base.n] = half @ P[:base.n, :base.n] @ half.T
        # walk, previous and scale: the old filter's (co)variances of the disturbance, the delay and the scale
        keep_old = [old.previous_index] + ([old.scale_index] if old.scale_index is not None else [])
        keep_new = [new.previous_index] + ([new.scale_index] if new.scale_index is not None else [])
        x[keep_new] = x_old[keep_old]
        P[0, 0] = float(cov_end @ old.disturbance_row)
        P[np.ix_(keep_new, keep_new)] = p_old[np.ix_(keep_old, keep_old)]
        P[0, keep_new] = P[keep_new, 0] = cov_end[keep_old]
        P[1:base.n, keep_new] = P[keep_new, 1:base.n] = 0.0  # the step and lines start independent of the rest
        self._install(new, x, P)

    def _hx(self, x: np.ndarray, m0: float, m1: float) -> np.ndarray:
        return self.response.hx(x, m0, m1).reshape(-1, 1)

    def _jacobian(self, x: np.ndarray, m0: float, m1: float) -> np.ndarray:
        return self.response.jacobian(x, m0, m1)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(disturbance={self.disturbance!r}, estimate_scale={self.estimate_scale})"


class UKFController(EKFController):
    """Unscented Kalman filter on the ten calibrated readings (filterpy ``UnscentedKalmanFilter``,
    Merwe's scaled sigma points). Same models and arguments as :class:`EKFController`."""

    name = "ukf"

    def _make_filter(self) -> None:
        m = self.model
        self.response = _CalibratedResponse(self)
        self.filter = LinearProcessUKF(m.F, self.response.hx_points, dim_z=self.plant.n_regions,
                                       points=sigma_points(m.n))
        self.filter.Q = m.Q

    def _get(self) -> tuple[np.ndarray, np.ndarray]:
        return self.filter.x.reshape(-1, 1), self.filter.P

    def _set(self, x: np.ndarray, P: np.ndarray) -> None:
        self.filter.x, self.filter.P = x.ravel().copy(), P

    def _act(self, readings: np.ndarray) -> float:
        f = self.filter
        f.predict()
        m0, m1 = self._mirror_ends()
        if self.disturbance == "identified":
            self._record(readings, (m0, m1))
        f.R = np.diag(self.plant.observation_variance(self.response.hx(f.x, m0, m1)))
        f.update(readings, m0=m0, m1=m1)
        if self.disturbance == "identified":
            self._maybe_identify()
        return self._control()


class _Oracle:
    """What the oracle filters share: their model is the simulator's disturbance setting
    (``disturbance="scenario"``), so an episode reset with another one
    (``reset(options={"scenario": ...})``) is refused rather than run on the wrong model. They may
    look: reading the simulator is what makes them oracles. Mixed in before the filter's class."""

    def __init__(self, env: gym.Env, estimate_scale: bool = True, calibration: InSituCalibration | None = None
                 ) -> None:
        kernel = getattr(env.unwrapped, "kernel", None)
        self._configuration = None if kernel is None else kernel.episode_configuration
        super().__init__(env, "scenario", estimate_scale, calibration)

    def _start(self, readings: np.ndarray) -> float:
        episode = None if self._configuration is None else self._configuration(0)
        if episode is not None and episode != self.plant.scenario:
            raise ValueError(f"{self.name}'s model is the environment's configured scenario, but this episode was "
                             f"reset with another one ({episode}); build the oracle on an environment configured "
                             "with that scenario, or use the honest 'ekf' / 'ukf', which identify theirs")
        return super()._start(readings)


class EKFOracle(_Oracle, EKFController):
    """The EKF on the simulator's disturbance settings (``disturbance="scenario"``): LQG with perfect
    knowledge of the disturbance, an upper bound for :class:`EKFController`. An episode reset with
    another scenario than the environment's configured one raises ``ValueError``."""

    name = "ekf-oracle"


class UKFOracle(_Oracle, UKFController):
    """The UKF on the simulator's disturbance settings: an upper bound for :class:`UKFController`
    (and, like :class:`EKFOracle`, refusing an episode of another scenario)."""

    name = "ukf-oracle"


class UnwrappingEKF(EKFController):
    """The honest EKF on a two-wavelength sensor: its state spans many waves.

    The filter's measurement is the design band's ten readings, periodic in one wave, so it follows
    the piston continuously from wherever it starts; a two-wavelength sensor tells it where that is.
    The episode starts from the first frame's unwrapped reading (:class:`~agents.readout.TwoWavelengthReadout`:
    the filter's state moved by the whole waves between it and the fine phase), and every frame's coarse
    reading votes against the filter's estimate (:meth:`agents.readout.FringeTracker.vote`), moving the
    state by whole waves when a window's mean says so. Needs ``sensor="dual"``.

    Args:
        env: The environment.
        vote_frames: Frames of the longest vote window.
        **kwargs: Arguments of :class:`EKFController` (``disturbance``, ``identify_after``, ...).
    """

    name = "ekf-unwrap"
    reads_all_bands = True

    def __init__(self, env: gym.Env, vote_frames: int = 32, **kwargs: Any) -> None:
        self.vote_frames = vote_frames
        super().__init__(env, **kwargs)

    def _setup(self) -> None:
        super()._setup()
        self.tracker = FringeTracker(TwoWavelengthReadout(self.plant), self.vote_frames)

    def _start(self, readings: np.ndarray) -> float:
        unwrapped = self.tracker.start(readings)
        action = super()._start(readings[:self.plant.n_regions])
        jump = round(unwrapped - self.estimate_waves)
        if jump:
            self._shift_waves(jump)
            action = self._control()
        return action

    def _act(self, readings: np.ndarray) -> float:
        action = super()._act(readings[:self.plant.n_regions])
        _, _, coarse = self.tracker.readout.piston_waves(readings)
        jump = self.tracker.vote(float(coarse), self.estimate_waves)
        if jump:
            self._shift_waves(jump)
            action = self._control()
        return action

    def _shift_waves(self, waves: int) -> None:
        """Move the filter's disturbance (now and a frame ago) and its telemetry by whole waves."""
        x, P = self._get()
        x = x.ravel().copy()
        if self.model.disturbance_row[0] != 1.0:
            raise RuntimeError("the disturbance model's first state is not the piston's level; cannot move it")
        x[0] += waves
        x[self.model.previous_index] += waves
        self._set(x, P)
        self._telemetry = [t + waves for t in self._telemetry]

    def __repr__(self) -> str:
        return f"UnwrappingEKF(disturbance={self.disturbance!r}, vote_frames={self.vote_frames})"
