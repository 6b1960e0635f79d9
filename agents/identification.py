"""Identify the disturbance from telemetry: what an honest model-based controller may know.

A telescope gives its controller readings, not the simulator's configuration. The disturbance is
reconstructed from what the loop measures (pseudo-open-loop telemetry: the measured residual plus
the known mirror position, :func:`pseudo_open_loop`) and a model is fitted to it, as SPHERE's
auto-tuned LQG identifies its tip/tilt vibrations (Petit et al., Proc. SPIE 9148, 2014):

1. vibration lines, one at a time (:func:`identify`): the highest peak of the Hann-windowed,
   zero-padded periodogram of the increments (where a walk is white) that stands
   :data:`LINE_THRESHOLD` times above the local median of the spectrum is refined by least
   squares (a sinusoid plus a quadratic baseline, the frequency by a bounded scalar search around
   the peak), subtracted, and the next is sought; finally every line's frequency is refined once
   more with the others removed, and a line is kept if the joint fit without it is worse by
   :data:`LINE_SIGNIFICANCE` residual variances;
2. the rest as an integrated AR(1) process seen through white measurement noise: its increments
   ``u`` follow ``u' = phi u + e`` (``phi = 0``: a random walk, a drift; ``phi`` near 1: a smooth
   motion, turbulence or seeing, whose momentum predicts the next frames), and the
   autocovariances of the measured increments at lags ``0 .. MAX_LAG`` are
   ``var(u) + 2 sigma_n^2``, ``phi var(u) - sigma_n^2``, ``phi^k var(u)``, fitted by bounded least
   squares.

:meth:`IdentifiedDisturbance.model` turns the result into the Kalman model of
:mod:`agents.disturbance_model` (the same oscillators and walk the oracle model has, with the
identified numbers). Units: waves and frames; frequencies in hertz.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import scipy.optimize

from odnn.checks import require_int, require_positive

from .disturbance_model import FLOOR_STEP_WAVES, OSCILLATOR_JITTER, DisturbanceModel, combine_parts

#: Fewest frames :func:`identify` accepts.
MIN_FRAMES = 64
#: A peak is a candidate line when it stands this many times above the local median of the
#: periodogram (noise alone: about one bin in 250); the joint fit's :data:`LINE_SIGNIFICANCE`
#: then decides.
LINE_THRESHOLD = 8.0
#: A line is kept when dropping it from the joint fit raises the residual sum of squares by this
#: many residual variances (twice an F statistic with 2 degrees of freedom: noise alone exceeds 40
#: about once in 5e8 trials).
LINE_SIGNIFICANCE = 40.0
#: Lowest frequency searched for lines, in frequency resolutions ``frame_rate / frames`` (below it a
#: walk's leakage and the baseline fit absorb the signal).
LOWEST_LINE_BINS = 1.5
#: Most lines :func:`identify` looks for.
MAX_LINES = 6
#: Lags of the increment-variance fit (walk step and noise).
MAX_LAG = 8
#: States of the walk in :meth:`IdentifiedDisturbance.model` (the walk and its step), before the lines'.
WALK_STATES = 2
#: Zero padding of the periodogram (frequency grid finer than the resolution by this factor).
PADDING = 16


@dataclass(frozen=True)
class Line:
    """A vibration line ``amplitude sin(2 pi f t + phase)``.

    Attributes:
        frequency_hz: Its frequency.
        amplitude_waves: Its peak amplitude.
        phase_rad: Its phase at the last frame of the telemetry.
        frequency_error_hz: The least-squares standard error of the frequency.
    """

    frequency_hz: float
    amplitude_waves: float
    phase_rad: float
    frequency_error_hz: float


@dataclass(frozen=True)
class IdentifiedDisturbance:
    """A disturbance model fitted to telemetry.

    Attributes:
        frame_rate_hz: The telemetry's frame rate.
        frames: Frames it was fitted on.
        walk_step_waves: RMS step per frame of the walk (its increments' RMS).
        step_correlation: ``phi``, the correlation of successive steps (0: a random walk).
        noise_waves: RMS of the telemetry's white measurement noise.
        lines: The vibration lines, strongest first.
        last_waves: The walk's value at the last frame (the telemetry minus the lines there).
        last_step_waves: Its step at the last frame (the mean of the last few).
    """

    frame_rate_hz: float
    frames: int
    walk_step_waves: float
    step_correlation: float
    noise_waves: float
    lines: tuple[Line, ...]
    last_waves: float
    last_step_waves: float

    def model(self, start: str = "last", start_range_waves: float = 0.4) -> DisturbanceModel:
        """The Kalman model: the walk and its step, ``(w, u)`` with ``w' = w + u'``, ``u' = phi u + e``
        (plus a walk of :data:`~agents.disturbance_model.FLOOR_STEP_WAVES`), and one oscillator
        ``(A sin theta, A cos theta)`` per line, whose process noise follows its frequency's
        uncertainty.

        Args:
            start: The prior: ``"last"``, the state at the last frame of the telemetry (to continue
                the loop it came from); ``"new"``, a new episode of the same disturbance (lines of
                the identified amplitudes at unknown phases, the walk uniform in
                ``+-start_range_waves``).
            start_range_waves: The walk's prior half-width for ``start="new"``.
        """
        if start not in ("last", "new"):
            raise ValueError(f"start must be 'last' or 'new', got {start!r}")
        phi, step2 = self.step_correlation, self.walk_step_waves**2
        drive2 = step2 * (1 - phi * phi)  # e's variance keeps u stationary
        F = np.array([[1.0, phi], [0.0, phi]])
        Q = drive2 * np.ones((2, 2)) + np.diag([FLOOR_STEP_WAVES**2, 0.0])
        walk_var = step2 + FLOOR_STEP_WAVES**2 + (self.noise_waves**2 if start == "last" else start_range_waves**2 / 3)
        P0 = np.diag([walk_var, step2 + 1e-12])
        parts = [(F, Q, np.array([1.0, 0.0]), P0, ("walk", "walk_step"))]
        x0 = [self.last_waves, self.last_step_waves] if start == "last" else [0.0, 0.0]
        for j, line in enumerate(self.lines):
            rate = 2 * math.pi * line.frequency_hz / self.frame_rate_hz
            cs, sn = math.cos(rate), math.sin(rate)
            slip = 2 * math.pi * line.frequency_error_hz / self.frame_rate_hz  # phase error per frame
            q = (math.hypot(OSCILLATOR_JITTER, slip) * line.amplitude_waves) ** 2
            if start == "last":
                p0 = (0.1 * line.amplitude_waves) ** 2 + self.noise_waves**2
                x0 += [line.amplitude_waves * math.sin(line.phase_rad), line.amplitude_waves * math.cos(line.phase_rad)]
            else:
                p0 = line.amplitude_waves**2 / 2  # a uniform phase: zero mean, A^2 / 2 per component
                x0 += [0.0, 0.0]
            parts.append((np.array([[cs, sn], [-sn, cs]]), np.eye(2) * q, np.array([1.0, 0.0]), np.eye(2) * p0,
                          (f"line_{j}_sin", f"line_{j}_cos")))
        return combine_parts(parts, np.array(x0))


def pseudo_open_loop(residual_waves: np.ndarray, mirror_waves: np.ndarray) -> np.ndarray:
    """The disturbance the loop saw: measured residual plus the (known) mirror position, frame by
    frame (both at the same instant, e.g. mid-frame)."""
    r, m = np.asarray(residual_waves, dtype=np.float64), np.asarray(mirror_waves, dtype=np.float64)
    if r.shape != m.shape:
        raise ValueError(f"residual_waves {r.shape} and mirror_waves {m.shape} must have the same shape; give one "
                         "of each per frame")
    return r + m


def _design(t: np.ndarray, omega: float) -> np.ndarray:
    """Columns ``cos(omega t), sin(omega t), 1, u, u^2`` (``u``: ``t`` scaled to [-1, 1], for the baseline)."""
    u = t / max(t[-1], 1.0) * 2 - 1
    return np.stack([np.cos(omega * t), np.sin(omega * t), np.ones_like(t), u, u * u], axis=1)


def _line_cost(x: np.ndarray, t: np.ndarray) -> Callable[[float], float]:
    """``cost(omega)``: the residual sum of squares of the least-squares fit of :func:`_design`'s five
    columns to ``x`` at the frequency ``omega`` (rad per frame), in closed form.

    With ``q`` an orthonormal basis of the baseline columns and ``r``, ``c``, ``s`` the data, cosine and
    sine with the baseline projected out, it is ``|r|^2 - g^T G^-1 g`` (``G`` the 2 x 2 Gram matrix of
    ``c, s``, ``g`` their products with ``r``): no solve of the whole design per trial frequency. Where
    ``G`` is near singular (a frequency the baseline nearly spans) it falls back to that solve.
    """
    q = np.linalg.qr(_design(t, 0.0)[:, 2:])[0]
    r = x - q @ (q.T @ x)
    rr = float(r @ r)

    def cost(omega: float) -> float:
        cs = np.stack([np.cos(omega * t), np.sin(omega * t)])
        cs -= (cs @ q) @ q.T
        gram = cs @ cs.T
        g = cs @ r
        det = gram[0, 0] * gram[1, 1] - gram[0, 1] ** 2
        if det <= 1e-9 * gram[0, 0] * gram[1, 1]:
            a = _design(t, omega)
            return float(np.sum((x - a @ np.linalg.lstsq(a, x, rcond=None)[0]) ** 2))
        return rr - (gram[1, 1] * g[0] ** 2 - 2 * gram[0, 1] * g[0] * g[1] + gram[0, 0] * g[1] ** 2) / det

    return cost


def _fit_line(x: np.ndarray, t: np.ndarray, omega0: float, half_width: float) -> tuple[float, np.ndarray, float]:
    """Least-squares sinusoid near ``omega0`` (rad per frame): frequency, coefficients, residual power."""
    cost = _line_cost(x, t)
    lo, hi = max(omega0 - half_width, 1e-6), min(omega0 + half_width, math.pi - 1e-6)
    best = scipy.optimize.minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7})
    omega = float(best.x)
    coef, *_ = np.linalg.lstsq(_design(t, omega), x, rcond=None)
    return omega, coef, float(best.fun)


def _periodogram(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (rad per frame) and power of the Hann-windowed, zero-padded periodogram."""
    n = x.shape[0]
    w = np.hanning(n)
    spec = np.abs(np.fft.rfft((x - x.mean()) * w, PADDING * n)) ** 2
    return np.linspace(0.0, math.pi, spec.shape[0]), spec


def _local_median(p: np.ndarray, half: int) -> np.ndarray:
    """Median of ``p`` over ``+-half`` samples around each one, the ends mirrored (scipy's running median:
    the same values as the median of each window, without sorting every window anew)."""
    return scipy.ndimage.median_filter(p, size=2 * half + 1, mode="mirror")


def identify(disturbance_waves: np.ndarray, frame_rate_hz: float, max_lines: int = MAX_LINES) -> IdentifiedDisturbance:
    """Fit vibration lines and a walk (an integrated AR(1) process) seen through white noise to a
    disturbance sequence (see the module docstring).

    Args:
        disturbance_waves: ``(T,)`` pseudo-open-loop disturbance, one sample per frame
            (:func:`pseudo_open_loop`), at least :data:`MIN_FRAMES`.
        frame_rate_hz: Its frame rate.
        max_lines: Most lines to look for.

    Raises:
        ValueError: Too few frames, NaN or inf in the telemetry, a bad rate or line count.
    """
    x = np.asarray(disturbance_waves, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"disturbance_waves must be one sample per frame, shape (T,), got {x.shape}")
    if x.shape[0] < MIN_FRAMES:
        raise ValueError(f"identification needs at least {MIN_FRAMES} frames of telemetry, got {x.shape[0]}; record "
                         "a longer stretch (lines need a few periods)")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"disturbance_waves contains {int(np.sum(~np.isfinite(x)))} NaN or inf samples; drop the "
                         "frames without a reading (e.g. drop-outs) before identifying")
    fs = require_positive("frame_rate_hz", frame_rate_hz, "Hz")
    require_int("max_lines", max_lines, 0, 50)
    n = x.shape[0]
    t = np.arange(n, dtype=np.float64)
    resolution = 2 * math.pi / n  # rad per frame
    baseline = _design(t, 0.0)[:, 2:]
    rest = x - baseline @ np.linalg.lstsq(baseline, x, rcond=None)[0]
    found: list[float] = []
    lowest = LOWEST_LINE_BINS * resolution
    for _ in range(max_lines):
        # Peaks are sought in the increments, where a walk is white (its 1/f^2 leakage would look like lines).
        omega, spec = _periodogram(np.diff(rest))
        usable = omega >= lowest
        floor = _local_median(spec, 8 * PADDING)
        ratio = np.where(usable, spec / np.maximum(floor, 1e-300), 0.0)
        k = int(np.argmax(ratio))
        if ratio[k] < LINE_THRESHOLD:
            break
        w, coef, _ = _fit_line(rest, t, float(omega[k]), resolution)
        if w < lowest or any(abs(w - f) < resolution for f in found):
            break  # slow motion the baseline leaves, or the same line again (its residue)
        found.append(w)
        rest = rest - _design(t, w)[:, :2] @ coef[:2]
    # Refine each frequency with the others removed, then fit all lines and the baseline jointly.
    for j in range(len(found)):
        others = [f for i, f in enumerate(found) if i != j]
        a = np.concatenate([baseline] + [_design(t, f)[:, :2] for f in others], axis=1)
        target = x - a @ np.linalg.lstsq(a, x, rcond=None)[0]
        found[j] = _fit_line(target, t, found[j], 0.5 * resolution)[0]
    found = _significant(x, t, baseline, found)
    a = np.concatenate([baseline] + [_design(t, f)[:, :2] for f in found], axis=1)
    coef = np.linalg.lstsq(a, x, rcond=None)[0]
    residual = x - a @ coef
    dof = max(n - a.shape[1], 1)
    sigma2 = float(residual @ residual) / dof
    lines = []
    walk_part = x - sum((_design(t, f)[:, :2] @ coef[3 + 2 * j:5 + 2 * j] for j, f in enumerate(found)),
                        np.zeros(n))
    for j, w in enumerate(found):
        ca, cb = coef[3 + 2 * j], coef[4 + 2 * j]  # ca cos(w t) + cb sin(w t)
        amp = math.hypot(ca, cb)
        # amp sin(w t + phase) = amp sin(phase) cos(w t) + amp cos(phase) sin(w t)
        phase = math.atan2(ca, cb) + w * (n - 1)
        # Cramer-Rao bound of a sinusoid's frequency in white noise: var(w) = 12 sigma^2 / (amp^2 n^3)
        err = math.sqrt(12 * sigma2 / max(amp * amp * n**3, 1e-300))
        lines.append(Line(w * fs / (2 * math.pi), amp, math.remainder(phase, 2 * math.pi), err * fs / (2 * math.pi)))
    lines.sort(key=lambda line: -line.amplitude_waves)
    step, phi, noise = _walk_and_noise(walk_part)
    tail = np.diff(walk_part[-5:])
    return IdentifiedDisturbance(fs, n, step, phi, noise, tuple(lines), float(walk_part[-1]), float(phi * tail.mean()))


def _significant(x: np.ndarray, t: np.ndarray, baseline: np.ndarray, lines: list[float]) -> list[float]:
    """The lines whose removal from the joint least-squares fit raises the residual by at least
    :data:`LINE_SIGNIFICANCE` residual variances (the weakest dropped first, one at a time)."""
    lines = list(lines)
    while lines:
        def rss(freqs: list[float]) -> float:
            a = np.concatenate([baseline] + [_design(t, f)[:, :2] for f in freqs], axis=1)
            r = x - a @ np.linalg.lstsq(a, x, rcond=None)[0]
            return float(r @ r)

        full = rss(lines)
        variance = full / max(x.shape[0] - baseline.shape[1] - 2 * len(lines), 1)
        stats = [(rss(lines[:j] + lines[j + 1:]) - full) / max(variance, 1e-300) for j in range(len(lines))]
        weakest = int(np.argmin(stats))
        if stats[weakest] >= LINE_SIGNIFICANCE:
            break
        del lines[weakest]
    return lines


def _increment_autocovariance(p: np.ndarray, lags: int) -> tuple[np.ndarray, np.ndarray]:
    """Autocovariances at lags ``0 .. lags`` of the increments of an integrated AR(1) process
    ``(phi, var_u)`` seen through white noise ``var_n``, ``p = (phi, var_u, var_n)``, and their
    ``(lags + 1, 3)`` Jacobian in ``p``: ``phi^k var_u``, plus ``2 var_n`` at lag 0 and ``-var_n`` at lag 1."""
    phi, var_u, var_n = (float(v) for v in p)
    k = np.arange(lags + 1)
    powers = phi**k
    model = powers * var_u
    model[0] += 2 * var_n
    model[1] -= var_n
    jac = np.zeros((lags + 1, 3))
    jac[1:, 0] = k[1:] * powers[:-1] * var_u
    jac[:, 1] = powers
    jac[0, 2], jac[1, 2] = 2.0, -1.0
    return model, jac


def _walk_and_noise(x: np.ndarray) -> tuple[float, float, float]:
    """``(sqrt(var(u)), phi, sigma_n)`` of an integrated AR(1) process seen through white noise,
    from the autocovariances of the increments of ``x`` at lags ``0 .. MAX_LAG`` (a bounded least-squares
    fit of :func:`_increment_autocovariance` with its analytic Jacobian)."""
    d = np.diff(x)
    d = d - d.mean()
    lags = min(MAX_LAG, d.shape[0] // 4)
    g = np.array([np.mean(d[k:] * d[:d.shape[0] - k]) for k in range(lags + 1)])
    scale = max(g[0], 1e-30)
    start = np.array([0.5, 0.5 * scale, 0.25 * scale])
    fit = scipy.optimize.least_squares(lambda p: (_increment_autocovariance(p, lags)[0] - g) / scale, start,
                                       jac=lambda p: _increment_autocovariance(p, lags)[1] / scale,
                                       bounds=([0.0, 0.0, 0.0], [0.995, np.inf, np.inf]))
    phi, var_u, var_n = (float(v) for v in fit.x)
    return math.sqrt(var_u), phi, math.sqrt(var_n)
