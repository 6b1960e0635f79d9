"""Atmospheric differential piston from physical parameters: theory and exact synthesis.

Two circular sub-apertures of diameter ``D`` whose centres are a baseline ``B`` apart look through
one frozen-flow layer of von Karman turbulence (Fried parameter ``r0`` at 500 nm, outer scale
``L0``) blown at speed ``v`` at an angle to the baseline. The differential piston ``p(t)`` is the
difference of the two aperture-averaged optical paths; its statistics follow from the phase
spectrum (Conan, Rousset & Madec, JOSA A 12, 1559 (1995)):

* phase power spectrum at 500 nm, ``f`` in cycles per metre:
  ``Phi(f) = c r0^(-5/3) (f^2 + L0^-2)^(-11/6)``, ``c = (Gamma(11/6)^2 / (2 pi^(11/3)))
  (24/5 Gamma(6/5))^(5/6) = 0.02290``;
* covariance of the pistons of two apertures ``rho`` apart (metres of path, which is achromatic:
  ``r0`` scales as ``lambda^(6/5)``):
  ``C_p(rho) = (lambda / 2 pi)^2 integral 2 pi f Phi(f) |2 J1(pi D f) / (pi D f)|^2 J0(2 pi f rho) df``;
* frozen flow moves the screen by ``v tau``, so the differential piston's autocovariance is
  ``C(tau) = 2 C_p(|v tau|) - C_p(|B + v tau|) - C_p(|B - v tau|)`` (vectors; ``C(0)`` its variance).

:func:`seeing_autocovariance` evaluates it; :func:`seeing_statistics` gives the RMS and the 1/e
time. :class:`SeeingModel` synthesises the frame-end samples: the autoregressive model of order
:func:`synthesis_order` whose Yule-Walker equations take the exact autocovariance at lags ``0 .. M``, so
that the synthesised process reproduces the theory's autocovariance exactly at every lag up to
``M`` frames (and extends it with maximum entropy beyond; Burg 1967); ``M`` spans
:data:`SEEING_MEMORY_S` whatever the frame rate (96 frames at 1 kHz, 960 at 10 kHz). A block of frames is the
AR recursion unrolled into two matrices, stepped with elementwise operations only (no BLAS
product, so a batch's samples do not depend on its size).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize, special

from odnn.checks import out_of_range, require_positive, require_real

#: Wavelength at which ``r0`` is given.
R0_WAVELENGTH_M = 500e-9
#: ``c`` of the von Karman phase spectrum ``Phi(f) = c r0^(-5/3) (f^2 + L0^-2)^(-11/6)``.
VON_KARMAN_CONSTANT = (math.gamma(11 / 6) ** 2 / (2 * math.pi ** (11 / 3))) * (24 / 5 * math.gamma(6 / 5)) ** (5 / 6)
#: The ``r0`` at which syntheses are computed (others scale its amplitude).
REFERENCE_R0_M = 0.10
#: Least order of the synthesis (lags reproduced exactly, in frames).
AR_ORDER = 96
#: The synthesis reproduces at least this span of lags exactly (96 frames at 1 kHz); a faster loop
#: gets a higher order, up to :data:`MAX_AR_ORDER` (the correlation's tail beyond the span follows
#: the maximum-entropy extension, which falls off faster than the theory).
SEEING_MEMORY_S = 0.096
MAX_AR_ORDER = 2048
#: Spatial frequencies of the quadrature: log-spaced, per decade, from ``1e-4 / L0`` to ``100 / D``.
_NODES_PER_DECADE = 1500


@dataclass(frozen=True)
class SeeingConfig:
    """One frozen-flow von Karman layer seen by the two sub-apertures (SI units).

    Attributes:
        r0_m: Fried parameter at 500 nm (0.10 m: good seeing at a fair site).
        wind_speed_m_per_s: Speed of the layer.
        wind_direction_rad: Angle between the wind and the baseline (0: along it).
        outer_scale_m: Von Karman outer scale ``L0``.
        baseline_m: Distance between the sub-apertures' centres on the sky (the default is the
            paper's pupil, 20 mm; a telescope whose pupil the bench images has its own).
        aperture_diameter_m: Diameter of each sub-aperture (the paper's 10 mm).
    """

    r0_m: float = 0.10
    wind_speed_m_per_s: float = 10.0
    wind_direction_rad: float = 0.0
    outer_scale_m: float = 25.0
    baseline_m: float = 0.02
    aperture_diameter_m: float = 0.01

    def __post_init__(self) -> None:
        require_positive("r0_m", self.r0_m, "m", "pass the Fried parameter at 500 nm (0.10 m is good seeing)")
        require_positive("wind_speed_m_per_s", self.wind_speed_m_per_s, "m/s", "pass the layer's speed (e.g. 10)")
        require_real("wind_direction_rad", self.wind_direction_rad)
        require_positive("outer_scale_m", self.outer_scale_m, "m", "pass the outer scale L0 (e.g. 25)")
        require_positive("baseline_m", self.baseline_m, "m", "pass the sub-apertures' centre distance")
        require_positive("aperture_diameter_m", self.aperture_diameter_m, "m", "pass the sub-aperture diameter")
        if self.aperture_diameter_m > self.baseline_m:
            raise out_of_range("aperture_diameter_m", self.aperture_diameter_m,
                               f"<= baseline_m ({self.baseline_m:g} m)", "the sub-apertures must not overlap")


def piston_covariance_m2(separation_m: np.ndarray | float, r0_m: float, outer_scale_m: float,
                         aperture_diameter_m: float) -> np.ndarray:
    """``C_p(rho)``: covariance (m^2 of optical path) of the pistons of two sub-apertures of
    diameter ``D`` whose centres are ``rho`` apart (``rho = 0``: the variance of one piston)."""
    rho = np.atleast_1d(np.asarray(separation_m, dtype=np.float64))
    d, l0 = aperture_diameter_m, outer_scale_m
    low, high = 1e-4 / l0, 100.0 / d  # the spectrum is flat below 1/L0; the aperture filter kills f >> 1/D
    n = int(_NODES_PER_DECADE * math.log10(high / low)) + 1
    f = np.geomspace(low, high, n)
    x = math.pi * d * f
    weight = VON_KARMAN_CONSTANT * r0_m ** (-5 / 3) * (f * f + l0**-2) ** (-11 / 6) * (2 * special.j1(x) / x) ** 2
    weight *= 2 * math.pi * f * f  # 2 pi f df, and df = f du on the log grid
    weight *= np.gradient(np.log(f))  # trapezoid-like weights in u = ln f
    flat = rho.ravel()
    out = np.concatenate([special.j0(2 * math.pi * flat[i:i + 64, None] * f[None, :]) @ weight
                          for i in range(0, flat.size, 64)]) if flat.size else flat
    return (R0_WAVELENGTH_M / (2 * math.pi)) ** 2 * out.reshape(rho.shape)


def seeing_autocovariance(lags_s: np.ndarray | float, config: SeeingConfig) -> np.ndarray:
    """``C(tau)``: autocovariance (m^2) of the differential piston at lags ``tau`` (seconds)."""
    tau = np.atleast_1d(np.asarray(lags_s, dtype=np.float64))
    vx = config.wind_speed_m_per_s * math.cos(config.wind_direction_rad)
    vy = config.wind_speed_m_per_s * math.sin(config.wind_direction_rad)
    b = config.baseline_m
    shift = np.hypot(vx * tau, vy * tau)
    plus = np.hypot(b + vx * tau, vy * tau)
    minus = np.hypot(b - vx * tau, vy * tau)
    cov = functools.partial(piston_covariance_m2, r0_m=config.r0_m, outer_scale_m=config.outer_scale_m,
                            aperture_diameter_m=config.aperture_diameter_m)
    return 2 * cov(shift) - cov(plus) - cov(minus)


def r0_scale(config: SeeingConfig) -> tuple[SeeingConfig, float]:
    """The configuration at the reference ``r0`` (:data:`REFERENCE_R0_M`) and the factor
    ``(r0 / reference)^(-5/6)`` that scales its differential piston to ``config``'s: ``r0`` sets the
    amplitude only, so every ``r0`` shares one synthesis."""
    return dataclasses.replace(config, r0_m=REFERENCE_R0_M), (config.r0_m / REFERENCE_R0_M) ** (-5 / 6)


def seeing_statistics(config: SeeingConfig) -> tuple[float, float]:
    """``(rms_m, one_over_e_time_s)``: the open-loop RMS of the differential piston and the lag
    at which its autocorrelation first falls to ``1/e``."""
    reference, scale = r0_scale(config)
    rms, tau = _statistics(reference)
    return rms * scale, tau


@functools.lru_cache(maxsize=64)
def _statistics(config: SeeingConfig) -> tuple[float, float]:
    var = float(seeing_autocovariance(0.0, config)[0])
    scale = config.baseline_m / config.wind_speed_m_per_s
    lags = np.linspace(0.0, 4 * scale, 41)
    rho = seeing_autocovariance(lags, config) / var
    below = int(np.argmax(rho < math.exp(-1)))
    if below == 0:
        raise ValueError("the seeing's autocorrelation must fall to 1/e within four baseline crossings, got "
                         f"{rho[-1]:.3f} at {lags[-1]:.3g} s; check the wind speed and the baseline")
    tau = optimize.brentq(lambda t: seeing_autocovariance(t, config)[0] / var - math.exp(-1),
                          lags[below - 1], lags[below], xtol=1e-4 * scale)
    return math.sqrt(var), float(tau)


def levinson(autocovariance: np.ndarray) -> tuple[np.ndarray, float]:
    """AR coefficients ``phi (M,)`` and innovation variance of the Yule-Walker equations for
    ``gamma_0 .. gamma_M``: ``x_t = sum_k phi_k x_(t-k) + e_t`` (Levinson-Durbin)."""
    g = np.asarray(autocovariance, dtype=np.float64)
    order = g.size - 1
    phi = np.zeros(order)
    err = g[0]
    for m in range(order):
        k = (g[m + 1] - np.dot(phi[:m], g[m:0:-1])) / err
        phi[:m] = phi[:m] - k * phi[:m][::-1]
        phi[m] = k
        err *= 1 - k * k
        if err <= 0:
            raise ValueError(f"the seeing's autocovariance must be positive definite, got a singular one at order "
                             f"{m + 1}; lower the frame rate or raise the wind speed")
    return phi, float(err)


@dataclass(frozen=True)
class SeeingModel:
    """The synthesis of a :class:`SeeingConfig` at a frame rate, for blocks of ``rows`` frames.

    With the last ``M`` samples ``h`` (oldest first), the next ``rows`` samples are
    ``past @ h + innovation @ w`` for ``rows`` standard normal drives ``w`` (the AR recursion
    unrolled); the first ``r`` rows of both matrices serve a block that starts ``rows - r`` frames
    late.

    Attributes:
        autocovariance: ``(M + 1,)`` exact ``C(k T)``, m^2.
        past: ``(rows, M)``.
        innovation: ``(rows, rows)`` lower triangular.
        start: ``(M, M)`` Cholesky factor of the stationary law of ``M`` consecutive samples.
    """

    autocovariance: np.ndarray
    past: np.ndarray
    innovation: np.ndarray
    start: np.ndarray

    @property
    def order(self) -> int:
        """``M``."""
        return self.autocovariance.size - 1


def synthesis_order(frame_rate_hz: float) -> int:
    """Order of the synthesis at ``frame_rate_hz``: :data:`SEEING_MEMORY_S` of lags, at least
    :data:`AR_ORDER` and at most :data:`MAX_AR_ORDER` frames."""
    return min(max(AR_ORDER, math.ceil(SEEING_MEMORY_S * frame_rate_hz - 1e-9)), MAX_AR_ORDER)


@functools.lru_cache(maxsize=16)
def seeing_model(config: SeeingConfig, frame_rate_hz: float, rows: int, order: int | None = None) -> SeeingModel:
    """The synthesis of ``config`` at ``frame_rate_hz`` (cached; ``order`` defaults to
    :func:`synthesis_order`)."""
    order = synthesis_order(frame_rate_hz) if order is None else order
    gamma = seeing_autocovariance(np.arange(order + 1) / frame_rate_hz, config)
    phi, innovation_var = levinson(gamma)
    # Unroll: state = the last M samples; each new sample is phi . (newest first) + sigma w.
    m = order
    past = np.zeros((rows, m))
    innov = np.zeros((rows, rows))
    hist_p = np.eye(m)  # rows of the state in terms of the initial history (oldest first)
    hist_w = np.zeros((m, rows))
    sigma = math.sqrt(innovation_var)
    for r in range(rows):
        new_p = phi @ hist_p[::-1]  # phi_1 multiplies the newest sample
        new_w = phi @ hist_w[::-1]
        new_w[r] += sigma
        past[r], innov[r] = new_p, new_w
        hist_p = np.vstack([hist_p[1:], new_p])
        hist_w = np.vstack([hist_w[1:], new_w])
    toeplitz = gamma[np.abs(np.subtract.outer(np.arange(m), np.arange(m)))]
    return SeeingModel(gamma, past, innov, np.linalg.cholesky(toeplitz))
