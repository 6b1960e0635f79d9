"""Zernike polynomials in Noll's ordering, normalised to unit RMS over the unit disk.

Array layout: a basis is ``(n_modes, H, W)`` real, one map per Noll index, evaluated on the
pupil grid. Coefficients multiply unit-RMS modes, so the RMS of ``sum_j c_j Z_j`` over the
disk is ``sqrt(sum_j c_j**2)`` (the modes are orthonormal; Noll 1, piston, is excluded from
aberrations because piston is controlled separately).

Reference: R. J. Noll, "Zernike polynomials and atmospheric turbulence", JOSA 66, 207 (1976).
"""

from __future__ import annotations

import math

import torch

from .checks import require_int, require_positive

#: Noll indices of the aberrations the paper draws (tip/tilt to secondary spherical).
DEFAULT_NOLL_INDICES: tuple[int, ...] = tuple(range(2, 16))


def noll_to_nm(j: int) -> tuple[int, int]:
    """Return the radial order ``n`` and signed azimuthal frequency ``m`` of Noll index ``j``.

    Noll's convention: even ``j`` carries ``cos(m theta)`` (``m > 0``), odd ``j`` carries
    ``sin(m theta)`` (returned as ``m < 0``); ``m = 0`` modes are rotationally symmetric.
    """
    j = require_int("noll index j", j, minimum=1)
    n = 0
    while (n + 1) * (n + 2) // 2 < j:
        n += 1
    # Position within radial order n, 0-based; modes in order n are numbered by increasing |m|.
    k = j - n * (n + 1) // 2 - 1
    # Allowed |m| in order n step by 2 from n % 2; each |m| > 0 appears twice (cos and sin).
    m_abs = 2 * (k // 2) + 1 if n % 2 else 2 * ((k + 1) // 2)
    if m_abs == 0:
        return n, 0
    return n, (m_abs if j % 2 == 0 else -m_abs)


def _radial(n: int, m_abs: int, rho: torch.Tensor) -> torch.Tensor:
    """Zernike radial polynomial R_n^m(rho) by its explicit finite sum."""
    out = torch.zeros_like(rho)
    for s in range((n - m_abs) // 2 + 1):
        coef = (
            (-1) ** s
            * math.factorial(n - s)
            / (math.factorial(s) * math.factorial((n + m_abs) // 2 - s) * math.factorial((n - m_abs) // 2 - s))
        )
        out = out + coef * rho ** (n - 2 * s)
    return out


def zernike(j: int, rho: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """Evaluate the unit-RMS Zernike mode of Noll index ``j`` at polar coordinates.

    Args:
        j: Noll index (1 = piston, 2/3 = tip/tilt, 4 = defocus, ...).
        rho: Normalised radius (1 at the sub-aperture edge); values above 1 are evaluated
            by the same polynomial (used only for anti-aliased edge pixels).
        theta: Azimuth in radians.

    Returns:
        The mode, same shape and dtype as ``rho``.
    """
    n, m = noll_to_nm(j)
    norm = math.sqrt(n + 1) if m == 0 else math.sqrt(2 * (n + 1))
    radial = _radial(n, abs(m), rho)
    if m > 0:
        return norm * radial * torch.cos(m * theta)
    if m < 0:
        return norm * radial * torch.sin(-m * theta)
    return norm * radial


def zernike_basis(
    noll_indices: tuple[int, ...],
    x_m: torch.Tensor,
    y_m: torch.Tensor,
    center_m: tuple[float, float],
    diameter_m: float,
    pitch_m: float | None = None,
    supersample: int = 1,
) -> torch.Tensor:
    """Unit-RMS Zernike modes of one circular sub-aperture on a pupil grid.

    With ``supersample > 1`` each pixel holds the mean of the mode over the part of the pixel
    inside the sub-aperture (``supersample**2`` sub-samples), the same sub-samples that
    :func:`odnn.telescope.circular_aperture` uses for its grey edge pixels; edge pixels then
    carry the mode's value where the light actually passes, which keeps the modes
    orthonormal under the anti-aliased pupil weights. Pixels with no covered sub-sample hold
    the mode at their centre.

    Args:
        noll_indices: Noll indices to evaluate.
        x_m: Pupil x coordinates in metres, shape ``(H, W)``.
        y_m: Pupil y coordinates in metres, shape ``(H, W)``.
        center_m: Sub-aperture centre ``(x, y)`` in metres.
        diameter_m: Sub-aperture diameter in metres.
        pitch_m: Pixel pitch in metres (needed when ``supersample > 1``).
        supersample: Sub-samples per pixel side.

    Returns:
        ``(len(noll_indices), H, W)`` real tensor (dimensionless modes of unit RMS).
    """
    radius = require_positive("diameter_m", diameter_m, "m") / 2
    supersample = require_int("supersample", supersample, minimum=1)
    dx = x_m - center_m[0]
    dy = y_m - center_m[1]
    rho = torch.sqrt(dx**2 + dy**2) / radius
    theta = torch.atan2(dy, dx)
    modes = torch.stack([zernike(j, rho, theta) for j in noll_indices])
    if supersample == 1:
        return modes
    pitch_m = require_positive("pitch_m", pitch_m, "m")
    # Only pixels that straddle the edge need sub-sampling; interior ones are exact at the
    # centre to O(pitch^2) and the polynomials are smooth there.
    edge = (rho > 1 - 0.75 * pitch_m / radius) & (rho < 1 + 0.75 * pitch_m / radius)
    offsets = (torch.arange(supersample, dtype=x_m.dtype, device=x_m.device) + 0.5) / supersample - 0.5
    sx = (dx[edge][:, None, None] + offsets[None, None, :] * pitch_m)  # (E, 1, s)
    sy = (dy[edge][:, None, None] + offsets[None, :, None] * pitch_m)  # (E, s, 1)
    sx, sy = torch.broadcast_tensors(sx, sy)  # (E, s, s)
    srho = torch.sqrt(sx**2 + sy**2) / radius
    inside = (srho <= 1).to(x_m.dtype)
    count = inside.sum(dim=(-2, -1))
    stheta = torch.atan2(sy, sx)
    for i, j in enumerate(noll_indices):
        sub = (zernike(j, srho, stheta) * inside).sum(dim=(-2, -1))
        values = modes[i][edge]
        modes[i][edge] = torch.where(count > 0, sub / count.clamp_min(1), values)
    return modes


def random_zernike_coefficients(
    batch: int,
    n_apertures: int,
    n_modes: int,
    rms_m: float,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Draw random Zernike coefficients whose aberration has a given RMS per sub-aperture.

    Coefficients are independent Gaussians, then each sub-aperture's vector is rescaled so
    that its norm, which is the RMS optical path difference of the unit-RMS modes, equals
    ``rms_m`` exactly.

    Args:
        batch: Number of independent realisations.
        n_apertures: Sub-apertures per realisation.
        n_modes: Modes per sub-aperture.
        rms_m: Target RMS wavefront error per sub-aperture, metres of OPD (>= 0).
        generator: Source of randomness (pass one for reproducible draws).
        dtype: Floating dtype of the result.

    Returns:
        ``(batch, n_apertures, n_modes)`` coefficients in metres of OPD.
    """
    batch = require_int("batch", batch, minimum=1)
    if rms_m < 0 or not math.isfinite(rms_m):
        raise ValueError(f"rms_m must be finite and >= 0 metres, got {rms_m!r}")
    c = torch.randn(batch, n_apertures, n_modes, generator=generator, dtype=torch.float64)
    c = c / c.norm(dim=-1, keepdim=True).clamp_min(1e-300) * rms_m
    return c.to(dtype)
