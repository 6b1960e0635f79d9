"""Linear state-space models of the disturbance, for the Kalman controllers (waves, per frame).

``x' = F x + w``, ``w ~ N(0, Q)``, disturbance ``d = C x``. Two models:

* :func:`piston_rate_model`: the generic ``[piston, rate]`` model (a random walk with a slowly
  varying rate), no knowledge of the scenario;
* :func:`scenario_model`: the disturbance of a :class:`~phasing_env.disturbances.DisturbanceConfig`
  as the environment draws it, with the environment's own discretisation
  (:func:`phasing_env.disturbances.frame_parameters`): a random walk holding the static offset and
  the drift, the turbulence's two filter stages, and one oscillator ``(A sin theta, A cos theta)``
  per vibration line (known frequency, unknown phase). This is the classic LQG design: the
  controller knows the disturbance's statistics, never its realisation.

:func:`loop_model` augments either for the loop: a delay state holding the previous frame's
disturbance (an exposure integrates the residual from one frame's end to the next, so the
sensor sees the mid-frame value) and optionally a flux-scale state (the episode's aberrations
change the throughput by a few per cent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odnn.checks import require_non_negative
from phasing_env.config import NOISE_BLOCK_FRAMES
from phasing_env.disturbances import DisturbanceConfig, frame_parameters
from phasing_env.disturbances.config import two_pole_gains

#: Smallest random-walk step kept in every model, waves per frame: lets the filter follow slow
#: model errors (the sensor's zero moves with the episode's aberrations by about 1e-3 waves).
FLOOR_STEP_WAVES = 2e-4
#: Relative process noise of a vibration oscillator per frame (amplitude and phase nearly fixed).
OSCILLATOR_JITTER = 1e-3
#: RMS (waves) of the noise given to the delay state: exact would be 0, but a singular covariance
#: breaks the Cholesky factorisation of the unscented filter; 1e-5 waves is far below any signal.
DELAY_JITTER_WAVES = 1e-5


@dataclass(frozen=True)
class DisturbanceModel:
    """``x' = F x + w``, ``w ~ N(0, Q)``, ``d = C x`` in waves, starting from ``N(x0, P0)``.

    Attributes:
        F: ``(n, n)`` transition per frame.
        Q: ``(n, n)`` process noise covariance per frame.
        C: ``(n,)`` disturbance read-out row.
        x0: ``(n,)`` prior mean.
        P0: ``(n, n)`` prior covariance.
        labels: Name of each state.
    """

    F: np.ndarray
    Q: np.ndarray
    C: np.ndarray
    x0: np.ndarray
    P0: np.ndarray
    labels: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of states."""
        return self.F.shape[0]


def _block_diag(blocks: list[np.ndarray]) -> np.ndarray:
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i:i + k, i:i + k] = b
        i += k
    return out


def combine_parts(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]],
                  x0: np.ndarray | None = None) -> DisturbanceModel:
    """Independent components ``(F, Q, C, P0, labels)`` summed into one disturbance (prior mean
    ``x0``, default zero)."""
    F = _block_diag([p[0] for p in parts])
    Q = _block_diag([p[1] for p in parts])
    C = np.concatenate([p[2] for p in parts])
    P0 = _block_diag([p[3] for p in parts])
    labels = tuple(name for p in parts for name in p[4])
    return DisturbanceModel(F, Q, C, np.zeros(F.shape[0]) if x0 is None else np.asarray(x0, dtype=np.float64), P0,
                            labels)


def piston_rate_model(piston_step_waves: float = 3e-3, rate_step_waves: float = 5e-4,
                      start_range_waves: float = 0.4, start_rate_waves: float = 0.01) -> DisturbanceModel:
    """The generic ``[piston, rate]`` model: ``p' = p + v + w_p``, ``v' = v + w_v``.

    Args:
        piston_step_waves: RMS of ``w_p`` per frame (unpredictable motion).
        rate_step_waves: RMS of ``w_v`` per frame (change of the rate).
        start_range_waves: Half-width of the uniform prior of the starting piston.
        start_rate_waves: RMS prior of the rate, waves per frame.
    """
    for name, value in (("piston_step_waves", piston_step_waves), ("rate_step_waves", rate_step_waves),
                        ("start_range_waves", start_range_waves), ("start_rate_waves", start_rate_waves)):
        require_non_negative(name, value, "waves")
    F = np.array([[1.0, 1.0], [0.0, 1.0]])
    Q = np.diag([piston_step_waves**2, rate_step_waves**2])
    P0 = np.diag([start_range_waves**2 / 3 + 1e-12, start_rate_waves**2 + 1e-12])
    return combine_parts([(F, Q, np.array([1.0, 0.0]), P0, ("piston", "rate"))])


def _two_pole(rms_waves: float, rho: float, name: str) -> tuple:
    """The critically damped process (two equal poles ``rho``) of RMS ``rms_waves`` as the environment's
    turbulence generates it."""
    drive, couple, corr = two_pole_gains(rho)
    F = np.array([[rho, 0.0], [couple, rho]])  # u' = rho u + drive n; v' = rho v + couple u
    Q = np.diag([drive**2, 0.0])
    P0 = np.array([[1.0, corr], [corr, 1.0]])  # stationary
    return F, Q, np.array([0.0, rms_waves]), P0, (f"{name}_u", f"{name}_v")


def scenario_model(config: DisturbanceConfig, frame_rate_hz: float, wavelength_m: float) -> DisturbanceModel:
    """The disturbance of ``config`` as :mod:`phasing_env.disturbances` generates it, in waves."""
    fp = frame_parameters(config, frame_rate_hz, NOISE_BLOCK_FRAMES)
    w = 1.0 / wavelength_m
    walk = max(fp.walk_step_m * w, FLOOR_STEP_WAVES)
    start_var = ((fp.static_range_m * w) ** 2 + (fp.start_range_m * w) ** 2) / 3
    parts = [(np.ones((1, 1)), np.full((1, 1), walk**2), np.ones(1), np.full((1, 1), start_var + walk**2),
              ("walk",))]
    if fp.turb_rms_m > 0:
        parts.append(_two_pole(fp.turb_rms_m * w, fp.turb_rho, "turbulence"))
    if fp.seeing_rms_m > 0:
        # The seeing as the two-pole process of the same RMS and 1/e time (the filter's approximation
        # of the von Karman spectrum, which the environment synthesises exactly).
        parts.append(_two_pole(fp.seeing_rms_m * w, fp.seeing_rho, "seeing"))
    wander = fp.vib_wander or (0.0,) * len(fp.vib_amp_m)
    for j, (amp_m, rate) in enumerate(zip(fp.vib_amp_m, fp.vib_rad_per_frame, strict=True)):
        amp = amp_m * w
        cs, sn = math.cos(rate), math.sin(rate)
        F = np.array([[cs, sn], [-sn, cs]])  # (A sin theta, A cos theta) advanced by the line's phase step
        # a wandering line's phase slips by about rate * fraction per frame against the nominal oscillator
        Q = np.eye(2) * (math.hypot(OSCILLATOR_JITTER, rate * wander[j]) * amp) ** 2
        P0 = np.eye(2) * (amp**2 / 2 + 1e-12)  # a uniform phase: zero mean, A^2 / 2 per component
        parts.append((F, Q, np.array([1.0, 0.0]), P0, (f"vibration_{j}_sin", f"vibration_{j}_cos")))
    return combine_parts(parts)


@dataclass(frozen=True)
class LoopModel:
    """A disturbance model augmented for the loop (see the module docstring).

    State ``[x (n), d_previous, scale?]``. Attributes as :class:`DisturbanceModel`, plus:

    Attributes:
        disturbance_row: ``(N,)`` row giving ``d`` at the end of the current frame.
        previous_index: Index of the delay state.
        scale_index: Index of the flux-scale state, or None.
    """

    F: np.ndarray
    Q: np.ndarray
    x0: np.ndarray
    P0: np.ndarray
    disturbance_row: np.ndarray
    previous_index: int
    scale_index: int | None
    labels: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of states."""
        return self.F.shape[0]

    @property
    def mid_frame_row(self) -> np.ndarray:
        """Row giving the mean of the disturbance at the two ends of the current frame."""
        row = 0.5 * self.disturbance_row
        row[self.previous_index] += 0.5
        return row

    def ahead_row(self, frames: int) -> np.ndarray:
        """Row giving the predicted disturbance ``frames`` frames ahead: ``C F^frames``."""
        return self.disturbance_row @ np.linalg.matrix_power(self.F, frames)


def loop_model(model: DisturbanceModel, scale_sigma: float | None = None, scale_step: float = 1e-4) -> LoopModel:
    """Augment ``model`` with the delay state (and a flux-scale state of prior ``N(1, scale_sigma^2)``
    and random-walk step ``scale_step`` per frame when ``scale_sigma`` is given).

    At the start of an episode the first frame is exposed with the piston held, so the delay
    state starts equal to the disturbance: its prior is perfectly correlated with ``C x``.
    """
    n = model.n
    extra = 1 + (scale_sigma is not None)
    N = n + extra
    F = np.zeros((N, N))
    F[:n, :n] = model.F
    F[n, :n] = model.C  # d_previous' = C x
    Q = np.zeros((N, N))
    Q[:n, :n] = model.Q
    Q[n, n] = DELAY_JITTER_WAVES**2
    x0 = np.zeros(N)
    x0[:n] = model.x0
    x0[n] = model.C @ model.x0
    P0 = np.zeros((N, N))
    P0[:n, :n] = model.P0
    cross = model.P0 @ model.C
    P0[:n, n] = P0[n, :n] = cross
    P0[n, n] = model.C @ cross + DELAY_JITTER_WAVES**2
    labels = (*model.labels, "previous")
    scale_index = None
    if scale_sigma is not None:
        scale_index = n + 1
        F[scale_index, scale_index] = 1.0
        Q[scale_index, scale_index] = scale_step**2
        x0[scale_index] = 1.0
        P0[scale_index, scale_index] = scale_sigma**2
        labels = (*labels, "scale")
    row = np.zeros(N)
    row[:n] = model.C
    return LoopModel(F, Q, x0, P0, row, n, scale_index, labels)
