"""Image motion of each sub-aperture (its tip/tilt) and the exact fast path that follows it.

A tilt of sub-aperture ``j`` about its own centre ``c_j`` multiplies its pupil by
``exp(i 2 pi s . (xi - c_j) / (lambda f))`` and moves its image by ``s`` on the first layer: the
envelope moves, the fringes of the pair stay (a common tilt of both moves both envelopes; a
pointing error, the whole image translated as :attr:`odnn.perturbation.Perturbation.image_shift_neurons`
does, is that common tilt plus the differential piston ``s . B / (lambda f)`` waves).

The sensor's output is linear in each sub-aperture's pupil (docs/PHYSICS.md, the linearity
theorem), so the dependence on ``s`` can be expanded once. With ``t = s / R`` in ``[-1, 1]^2`` and
``u = 2 pi R (xi - c_j) / (lambda f)``, the Jacobi-Anger expansion
``exp(i u t) = J0(u) + 2 sum_m i^m J_m(u) T_m(t)`` (Abramowitz & Stegun 9.1.44-45, with
Chebyshev polynomials ``T_m``) factorises along y and x:

    exp(i (u_y t_y + u_x t_x)) = sum_{m, n} e_m e_n i^(m+n) J_m(u_y) J_n(u_x) T_m(t_y) T_n(t_x)

(``e_0 = 1``, ``e_m = 2``). Truncated to total degree ``m + n <= N`` (:class:`TiltSeries`), each
term's pupil weight ``g_mn(xi)`` is one network pass per sub-aperture; a sub-aperture's output at
any image position in the square is then ``sum T_m(t_y) T_n(t_x) O_mn``, exact up to the series'
tail, which :meth:`TiltSeries.bound` states (its largest value over the pupil's samples). A
Chebyshev series is a near-best polynomial approximation of the phasor on the square: it needs
fewer passes than interpolating a grid of image positions to the same accuracy, and it is valid
only inside the square (``|s_y|, |s_x| <= R``), outside which the polynomials grow: positions
there are refused.

Units: image positions in neurons of the first layer (``focal_pitch_m``), ``(dy, dx)`` per
sub-aperture, positive towards increasing row / column.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.special
import torch

from .checks import require_int, require_positive
from .telescope import Telescope

#: Bound of the truncated series on the pupil weight (absolute; the weight has modulus 1) that
#: :func:`tilt_series` aims for; measured errors of the region energies are ten times smaller (a test).
TILT_SERIES_TOLERANCE = 1e-4
#: Highest total degree :func:`tilt_series` uses (a radius that needs more is refused).
MAX_TILT_DEGREE = 12


def _offsets_m(telescope: Telescope) -> tuple[torch.Tensor, torch.Tensor]:
    """``(n_apertures, n_c)`` y and x offsets of the pupil samples from each sub-aperture's centre."""
    coords = telescope.pupil_coordinates_m
    centers = torch.tensor(telescope.config.aperture_centers_m, dtype=torch.float64)  # (n_ap, 2) (x, y)
    return coords[None, :] - centers[:, 1, None], coords[None, :] - centers[:, 0, None]


def tilt_weights(telescope: Telescope, shifts_neurons: torch.Tensor) -> torch.Tensor:
    """Pupil phasors that move each sub-aperture's image by ``shifts_neurons`` about its centre.

    Args:
        telescope: The telescope (its wavelength sets the phase of a given shift).
        shifts_neurons: ``(batch, n_apertures, 2)`` ``(dy, dx)`` in neurons.

    Returns:
        ``(batch, n_apertures, n_c, n_c)`` complex weights in the telescope's dtype.
    """
    cfg = telescope.config
    s = torch.as_tensor(shifts_neurons, dtype=torch.float64)
    if s.ndim != 3 or tuple(s.shape[1:]) != (cfg.n_apertures, 2):
        raise ValueError(f"shifts_neurons must have shape (batch, {cfg.n_apertures}, 2), one (dy, dx) per "
                         f"sub-aperture, got {tuple(s.shape)}")
    if not torch.isfinite(s).all():
        raise ValueError("shifts_neurons contains NaN or inf; pass finite (dy, dx) in neurons")
    kappa = 2 * math.pi * cfg.focal_pitch_m / (cfg.wavelength_m * cfg.focal_length_m)  # rad per neuron per metre
    oy, ox = _offsets_m(telescope)
    py = kappa * s[..., 0, None] * oy[None]  # (b, n_ap, n_c)
    px = kappa * s[..., 1, None] * ox[None]
    phase = py[..., :, None] + px[..., None, :]
    return torch.polar(torch.ones_like(phase), phase).to(telescope.device, telescope.dtype)


@dataclass(frozen=True)
class TiltSeries:
    """The truncated Jacobi-Anger series of the tilt phasor on ``|s_y|, |s_x| <= radius_neurons``.

    Attributes:
        radius_neurons: Half-width ``R`` of the square of image positions it covers, neurons.
        degree: Highest total Chebyshev degree ``N`` (``m + n <= N``): ``(N + 1)(N + 2) / 2`` terms.
    """

    radius_neurons: float
    degree: int

    def __post_init__(self) -> None:
        require_positive("radius_neurons", self.radius_neurons, "neurons")
        require_int("degree", self.degree, minimum=0, maximum=MAX_TILT_DEGREE)

    @functools.cached_property
    def terms(self) -> tuple[tuple[int, int], ...]:
        """``(m, n)`` degrees along y and x of each term, in order."""
        return tuple((m, k - m) for k in range(self.degree + 1) for m in range(k + 1))

    @functools.cached_property
    def _degrees(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([m for m, _ in self.terms]), np.array([n for _, n in self.terms])

    @property
    def size(self) -> int:
        """Number of terms ``Q`` (network passes per sub-aperture and realisation)."""
        return len(self.terms)

    def _arguments(self, telescope: Telescope) -> tuple[np.ndarray, np.ndarray]:
        """``u_y, u_x`` ``(n_apertures, n_c)`` of the pupil samples (zero weight outside the pupil is
        the pupil map's business)."""
        cfg = telescope.config
        kappa = 2 * math.pi * cfg.focal_pitch_m / (cfg.wavelength_m * cfg.focal_length_m)
        oy, ox = _offsets_m(telescope)
        return (kappa * self.radius_neurons * oy).numpy(), (kappa * self.radius_neurons * ox).numpy()

    def weights(self, telescope: Telescope) -> torch.Tensor:
        """``(Q, n_apertures, n_c, n_c)`` pupil weight ``g_mn`` of each term (complex, the telescope's dtype)."""
        uy, ux = self._arguments(telescope)
        out = []
        for m, n in self.terms:
            cy = (1.0 if m == 0 else 2.0) * scipy.special.jv(m, uy)  # (n_ap, n_c)
            cx = (1.0 if n == 0 else 2.0) * scipy.special.jv(n, ux)
            out.append((1j ** (m + n)) * cy[:, :, None] * cx[:, None, :])
        return torch.as_tensor(np.stack(out)).to(telescope.device, telescope.dtype)

    def bound(self, telescope: Telescope) -> float:
        """Largest error of the truncated phasor over the sub-apertures' pupil samples and the square:
        ``max sum_{m + n > N} |e_m J_m(u_y)| |e_n J_n(u_x)|`` (``|T_m| <= 1``)."""
        uy, ux = self._arguments(telescope)
        inside = (telescope.pupil > 0).cpu().numpy()  # (n_ap, n_c, n_c)
        top = self.degree + 30  # J_m(u) falls like (u / 2)^m / m!: the rest is far below rounding
        orders = np.arange(top + 1)
        scale = np.where(orders == 0, 1.0, 2.0)[:, None, None]
        ay = np.abs(scale * scipy.special.jv(orders[:, None, None], uy[None]))  # (top + 1, n_ap, n_c)
        ax = np.abs(scale * scipy.special.jv(orders[:, None, None], ux[None]))
        total = np.zeros(inside.shape)
        for m in orders:
            tail = ax[max(self.degree - m + 1, 0):].sum(axis=0)  # n > N - m
            total += ay[m][:, :, None] * tail[:, None, :]
        return float(total[inside].max())

    def chebyshev(self, shifts_neurons: np.ndarray) -> np.ndarray:
        """``(..., Q)`` products ``T_m(t_y) T_n(t_x)`` at image positions ``(..., 2)`` ``(dy, dx)`` in neurons.

        Raises:
            ValueError: A position outside the square the series covers.
        """
        t = np.asarray(shifts_neurons, dtype=np.float64) / self.radius_neurons
        if not np.all(np.abs(t) <= 1.0 + 1e-12):
            worst = float(np.max(np.abs(t)))
            raise ValueError(f"image position {worst * self.radius_neurons:.4g} neurons from the axis is outside the "
                             f"+-{self.radius_neurons:g} neurons the image-motion series was calibrated for; "
                             "calibrate a larger radius (more network passes)")
        angle = np.arccos(np.clip(t, -1.0, 1.0))  # T_k(cos a) = cos(k a); the clip only absorbs rounding
        my, nx = self._degrees
        return np.cos(angle[..., 0, None] * my) * np.cos(angle[..., 1, None] * nx)


def tilt_series(radius_neurons: float, telescope: Telescope, tolerance: float = TILT_SERIES_TOLERANCE) -> TiltSeries:
    """The series of lowest degree whose :meth:`~TiltSeries.bound` is at most ``tolerance``.

    Raises:
        ValueError: A radius that needs more than :data:`MAX_TILT_DEGREE`.
    """
    require_positive("tolerance", tolerance)
    for degree in range(MAX_TILT_DEGREE + 1):
        series = TiltSeries(float(radius_neurons), degree)
        if series.bound(telescope) <= tolerance:
            return series
    raise ValueError(f"an image-motion radius of {radius_neurons:g} neurons needs a Chebyshev degree above "
                     f"{MAX_TILT_DEGREE} for {tolerance:g}; keep the image motion smaller (a tip/tilt loop upstream)")


@dataclass(frozen=True)
class ImageMotionResponse:
    """Region responses of aberration realisations at any image positions inside a series' square.

    With the output fields ``O_jq`` of sub-aperture ``j`` for each series term ``q``, and
    ``T_j = TiltSeries.chebyshev(s_j)`` (real), the region sums of the linearity theorem are
    quadratic forms: ``sum_k |O_j|^2 = T_j^T Re(H_j) T_j`` with ``H_j = sum_k conj(O_ja) O_jb``
    (Hermitian, so its imaginary part drops out), and ``sum_k conj(O_0) O_1 = T_0^T G T_1`` with
    ``G = sum_k conj(O_0a) O_1b``.

    Attributes:
        series: The tilt series the tables were computed with.
        tables: ``(P, 4, K, Q, Q)`` float64 per realisation: ``Re(H_0)``, ``Re(H_1)``, ``2 Re(G)``,
            ``-2 Im(G)`` of each region (so that the forms are the two sub-apertures' parts of ``a``,
            then ``b`` and ``c`` of :class:`odnn.sensor.SensorResponse`).
    """

    series: TiltSeries
    tables: np.ndarray

    @classmethod
    def from_fields(cls, series: TiltSeries, masks: torch.Tensor, outputs: list[torch.Tensor]) -> ImageMotionResponse:
        """The tables from each realisation's output fields ``(Q, 2, S)`` on the ``S`` samples that the
        region masks ``(K, S)`` cover (complex128)."""
        weights = masks.to(torch.complex128)
        rows = []
        for o in outputs:
            o0, o1 = o[:, 0], o[:, 1]
            h0, h1, g = (torch.einsum("ks,as,bs->kab", weights, x.conj(), y).cpu().numpy()
                         for x, y in ((o0, o0), (o1, o1), (o0, o1)))
            rows.append(np.stack([h0.real, h1.real, 2 * g.real, -2 * g.imag]))
        return cls.stack(series, np.stack(rows))

    @classmethod
    def stack(cls, series: TiltSeries, tables: np.ndarray) -> ImageMotionResponse:
        """From tables ``(P, 4, K, Q, Q)`` (kept as a read-only float64 copy)."""
        t = np.array(tables, dtype=np.float64)
        if t.ndim != 5 or t.shape[1] != 4 or t.shape[3:] != (series.size, series.size):
            raise ValueError(f"image-motion tables must have shape (P, 4, K, {series.size}, {series.size}), "
                             f"got {t.shape}")
        t.setflags(write=False)
        return cls(series, t)

    @property
    def size(self) -> int:
        """Number of realisations P."""
        return self.tables.shape[0]

    def response(self, rows: np.ndarray, s0_neurons: np.ndarray, s1_neurons: np.ndarray) -> np.ndarray:
        """``(m, 4, K)``: ``a`` of the first sub-aperture's light, ``a`` of the second's, ``b`` and
        ``c`` (``a`` is the sum of the first two), of realisations ``rows`` ``(m,)`` with the
        sub-apertures' images at ``s0_neurons`` and ``s1_neurons`` ``(m, 2)``. The products run row
        by row on each realisation's tables (numpy's own loops, no BLAS call), so a row's result does
        not depend on the others.

        Raises:
            ValueError: A position outside the series' square.
        """
        t = self.series.chebyshev(np.stack([s0_neurons, s1_neurons], axis=1))  # (m, 2, Q)
        # the outer products T_0 T_0, T_1 T_1 and T_0 T_1 (the last for both cross tables), (m, 3, Q^2)
        outer = (t[:, [0, 1, 0], :, None] * t[:, [0, 1, 1], None, :]).reshape(t.shape[0], 3, -1)
        flat = self.tables.reshape(*self.tables.shape[:3], -1)  # (P, 4, K, Q^2), a view
        rows = np.asarray(rows)
        forms = np.empty((rows.shape[0], 4, self.tables.shape[2]))
        groups = [(rows[0], slice(None))] if rows.shape[0] == 1 or np.all(rows == rows[0]) else [
            (p, np.flatnonzero(rows == p)) for p in np.unique(rows)]
        for p, sel in groups:
            forms[sel, :2] = np.einsum("jkz,mjz->mjk", flat[p, :2], outer[sel, :2])
            forms[sel, 2:] = np.einsum("jkz,mz->mjk", flat[p, 2:], outer[sel, 2])
        return forms
