"""Scalar free-space propagation between parallel planes.

Array layout: fields are ``(..., N, N)`` complex on a square grid of pitch ``pitch_m``;
row index = y, column index = x. All transfer functions and kernels are built in float64
and only then cast to the field's dtype: ``kz z`` is about 1.15e6 rad at 11 cm, and building
it in float32 costs tenths of a radian of phase (docs/PHYSICS.md, "precision trap"). The carrier
``exp(i k z)`` is reduced modulo 2 pi separately and the rest uses ``kz - k = -kt^2 / (k + kz)``.

Two methods:

* :func:`angular_spectrum` multiplies the (zero-padded) spectrum by the exact transfer function
  ``H = exp(i kz z)``, ``kz = sqrt(k^2 - kx^2 - ky^2)``, the transfer-function form of the
  first Rayleigh-Sommerfeld solution. Optional band limit of Matsushima & Shimobaba (Opt.
  Express 17, 19662 (2009)).
* :func:`rayleigh_sommerfeld` evaluates the paper's eq. (3) directly: a linear convolution of the
  field with the sampled impulse response ``w = z / r^2 (1 / (2 pi r) + 1 / (i lambda)) exp(i k r)``
  (in this package's ``exp(+i k r)`` convention), times the pixel area. It is the reference the
  angular spectrum is tested against.
"""

from __future__ import annotations

import math
from functools import lru_cache

import torch

from .checks import require_int, require_positive, require_real
from .fourier import centered_coordinates


def max_diffraction_spread_m(pitch_m: float, wavelength_m: float, distance_m: float) -> float:
    """Lateral reach of the steepest wave a grid can carry: ``z tan(asin(lambda / (2 dx)))``."""
    sin_theta = min(wavelength_m / (2 * pitch_m), 1.0)
    if sin_theta >= 1.0:
        return math.inf
    return abs(distance_m) * sin_theta / math.sqrt(1 - sin_theta**2)


def minimum_pad_factor(n: int, pitch_m: float, wavelength_m: float, distance_m: float, *,
                       at_least: float = 2.0) -> float:
    """Smallest pad factor (a multiple of 0.25, at least ``at_least``) that passes :func:`check_padding`."""
    spread_m = max_diffraction_spread_m(pitch_m, wavelength_m, distance_m)
    return max(at_least, math.ceil((1 + spread_m / (n * pitch_m)) * 4 + 1e-9) / 4)


def check_padding(n: int, pitch_m: float, wavelength_m: float, distance_m: float, pad_factor: float) -> None:
    """Raise ``ValueError`` if light can wrap around the padded FFT window onto the ``n``-sample field.

    The FFT makes the propagation periodic with the padded window's width ``P``. Light from a
    point of the ``n``-sample field can reach the (cropped) field again through the periodic
    copy only after travelling ``P - n`` samples sideways, so the window is wrap-free when ``P - n``
    exceeds the lateral reach of the steepest wave the grid carries (:func:`max_diffraction_spread_m`).
    """
    n_padded = round(n * pad_factor)
    spread_m = max_diffraction_spread_m(pitch_m, wavelength_m, distance_m)
    if spread_m >= (n_padded - n) * pitch_m:
        needed = 1 + spread_m / (n * pitch_m)
        raise ValueError(
            f"pad_factor={pad_factor} pads {n} samples to {n_padded}, but light spreads up to "
            f"{spread_m * 1e3:.3g} mm over distance_m={distance_m} (grid pitch {pitch_m} m, wavelength "
            f"{wavelength_m} m) and would wrap around the {n_padded * pitch_m * 1e3:.3g} mm window; increase "
            f"pad_factor to at least {math.ceil(needed * 4 + 1e-9) / 4} or shorten the distance"
        )


def _validate(n: int, pitch_m: float, wavelength_m: float, distance_m: float, pad_factor: float) -> int:
    require_int("n", n, minimum=2)
    require_positive("pitch_m", pitch_m, "m")
    require_positive("wavelength_m", wavelength_m, "m")
    require_real("distance_m", distance_m)
    require_positive("pad_factor", pad_factor, fix="use 2 for the paper's network")
    if pad_factor < 1:
        raise ValueError(f"pad_factor must be >= 1, got {pad_factor}; use 1 (no padding) or more")
    return round(n * pad_factor)


@lru_cache(maxsize=16)
def _kz_minus_k_cpu64(n_padded: int, pitch_m: float, wavelength_m: float) -> torch.Tensor:
    """``kz - k = -kt^2 / (k + kz)`` (complex128, FFT order): the distance-independent part of every
    transfer function of one grid and wavelength, without the cancellation of ``kz - k``."""
    f = torch.fft.fftfreq(n_padded, d=pitch_m, dtype=torch.float64)  # cycles / m, FFT order
    fy, fx = torch.meshgrid(f, f, indexing="ij")
    k = 2 * math.pi / wavelength_m
    kt2 = (2 * math.pi) ** 2 * (fx**2 + fy**2)
    kz = torch.sqrt(torch.complex(k**2 - kt2, torch.zeros_like(kt2)))  # imaginary when evanescent
    return -kt2 / (k + kz)


def build_transfer_function_cpu64(
    n_padded: int, pitch_m: float, wavelength_m: float, distance_m: float, band_limit: bool
) -> torch.Tensor:
    """Angular-spectrum transfer function in complex128 on the CPU, fftshift-free layout (not cached:
    :func:`transfer_function` caches it; perturbed gaps and wavelengths call this directly, and share
    the cached ``kz - k`` of their grid and wavelength)."""
    k = 2 * math.pi / wavelength_m
    # exp(i kz z) = exp(i k z) * exp(i (kz - k) z): the carrier reduced modulo 2 pi, the rest in float64.
    carrier = math.fmod(k * distance_m, 2 * math.pi)
    h = torch.exp(1j * (carrier + distance_m * _kz_minus_k_cpu64(n_padded, pitch_m, wavelength_m)))
    if band_limit:
        f = torch.fft.fftfreq(n_padded, d=pitch_m, dtype=torch.float64)
        fy, fx = torch.meshgrid(f, f, indexing="ij")
        # Matsushima & Shimobaba: frequencies beyond this alias in the sampled transfer function.
        df = 1.0 / (n_padded * pitch_m)
        f_limit = 1.0 / (wavelength_m * math.sqrt((2 * df * abs(distance_m)) ** 2 + 1))
        h = h * ((fx.abs() <= f_limit) & (fy.abs() <= f_limit))
    return h


_transfer_function_cpu64 = lru_cache(maxsize=64)(build_transfer_function_cpu64)


def band_limit_active(n: int, pitch_m: float, wavelength_m: float, distance_m: float, pad_factor: float = 2.0) -> bool:
    """Whether the Matsushima band limit would cut any frequency the grid carries."""
    n_padded = _validate(n, pitch_m, wavelength_m, distance_m, pad_factor)
    df = 1.0 / (n_padded * pitch_m)
    f_limit = 1.0 / (wavelength_m * math.sqrt((2 * df * abs(distance_m)) ** 2 + 1))
    return f_limit < 1.0 / (2 * pitch_m)


def transfer_function(
    n: int,
    pitch_m: float,
    wavelength_m: float,
    distance_m: float,
    *,
    pad_factor: float = 2.0,
    band_limit: bool = False,
    dtype: torch.dtype = torch.complex64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Angular-spectrum transfer function for a padded ``n x n`` grid (cached per geometry).

    Args:
        n: Field samples per side before padding.
        pitch_m: Sample pitch in metres.
        wavelength_m: Wavelength in metres.
        distance_m: Propagation distance in metres (negative propagates backwards).
        pad_factor: Padded size over field size; the padded side is ``round(n * pad_factor)``.
        band_limit: Apply the Matsushima band limit.
        dtype: Complex dtype of the returned tensor.
        device: Device of the returned tensor.

    Returns:
        ``(n_padded, n_padded)`` complex tensor in FFT (unshifted) order.
    """
    n_padded = _validate(n, pitch_m, wavelength_m, distance_m, pad_factor)
    h = _transfer_function_cpu64(n_padded, float(pitch_m), float(wavelength_m), float(distance_m), bool(band_limit))
    return h.to(device=device, dtype=dtype)


def pad_to(field: torch.Tensor, n_padded: int) -> torch.Tensor:
    """Zero-pad ``(..., n, n)`` to ``(..., n_padded, n_padded)`` keeping the centre sample centred."""
    n = field.shape[-1]
    before = n_padded // 2 - n // 2
    after = n_padded - n - before
    return torch.nn.functional.pad(field, (before, after, before, after))


def crop_to(field: torch.Tensor, n: int) -> torch.Tensor:
    """Inverse of :func:`pad_to`: the central ``n x n`` samples."""
    n_padded = field.shape[-1]
    start = n_padded // 2 - n // 2
    return field[..., start:start + n, start:start + n]


def apply_transfer_function(field: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Propagate ``(..., n, n)`` with a padded transfer function ``h`` and crop back to ``n``."""
    n = field.shape[-1]
    n_padded = h.shape[-1]
    padded = pad_to(field, n_padded) if n_padded != n else field
    # ifftshift/fftshift keep the centre sample on the axis; H is symmetric so only phase matters.
    spectrum = torch.fft.fft2(torch.fft.ifftshift(padded, dim=(-2, -1)))
    out = torch.fft.fftshift(torch.fft.ifft2(spectrum * h), dim=(-2, -1))
    return crop_to(out, n) if n_padded != n else out


def angular_spectrum(
    field: torch.Tensor,
    pitch_m: float,
    wavelength_m: float,
    distance_m: float,
    *,
    pad_factor: float = 2.0,
    band_limit: bool = False,
    check: bool = True,
) -> torch.Tensor:
    """Propagate a field by the angular-spectrum method with the exact ``kz``.

    Args:
        field: ``(..., N, N)`` complex field.
        pitch_m: Sample pitch in metres.
        wavelength_m: Wavelength in metres.
        distance_m: Distance in metres.
        pad_factor: Zero padding (2 by default: a 400 grid is propagated on 800).
        band_limit: Apply the Matsushima band limit.
        check: Raise ``ValueError`` when the padding cannot hold the spreading light.

    Returns:
        ``(..., N, N)`` propagated field, same dtype as ``field``.
    """
    if not torch.is_complex(field):
        raise TypeError(f"field must be a complex tensor, got dtype {field.dtype}; use field.to(torch.complex64)")
    if field.ndim < 2 or field.shape[-1] != field.shape[-2]:
        raise ValueError(f"field must be (..., N, N) square, got shape {tuple(field.shape)}")
    n = field.shape[-1]
    if check and pad_factor > 1:
        check_padding(n, pitch_m, wavelength_m, distance_m, pad_factor)
    h = transfer_function(
        n, pitch_m, wavelength_m, distance_m, pad_factor=pad_factor, band_limit=band_limit,
        dtype=field.dtype, device=field.device,
    )
    return apply_transfer_function(field, h)


def rayleigh_sommerfeld_kernel(
    n: int, pitch_m: float, wavelength_m: float, distance_m: float
) -> torch.Tensor:
    """Sampled impulse response of eq. (3) on a ``(2n - 1) x (2n - 1)`` grid, complex128.

    ``w(x, y) = z / r^2 (1 / (2 pi r) + 1 / (i lambda)) exp(i k r) * dx^2``, ``r^2 = x^2 + y^2 + z^2``.
    """
    require_positive("distance_m", distance_m, "m")
    offsets = (torch.arange(2 * n - 1, dtype=torch.float64) - (n - 1)) * pitch_m
    yy, xx = torch.meshgrid(offsets, offsets, indexing="ij")
    r = torch.sqrt(xx**2 + yy**2 + distance_m**2)
    k = 2 * math.pi / wavelength_m
    # exp(i k r) = exp(i k z) exp(i k (r - z)); r - z = rho^2 / (r + z) avoids cancellation.
    phase = math.fmod(k * distance_m, 2 * math.pi) + k * (xx**2 + yy**2) / (r + distance_m)
    w = distance_m / r**2 * (1 / (2 * math.pi * r) + 1 / (1j * wavelength_m)) * torch.exp(1j * phase)
    return w * pitch_m**2


def fourier_upsample(field: torch.Tensor, factor: int) -> torch.Tensor:
    """Band-limited (trigonometric) interpolation of ``(..., n, n)`` onto an ``n * factor`` grid.

    Sample ``i`` of the input lands on sample ``factor * i + (factor * n) // 2 - factor * (n // 2)``.
    """
    factor = require_int("factor", factor, minimum=1)
    if factor == 1:
        return field
    n = field.shape[-1]
    spectrum = torch.fft.fftshift(torch.fft.fft2(torch.fft.ifftshift(field, dim=(-2, -1))), dim=(-2, -1))
    padded = pad_to(spectrum, n * factor)
    fine = torch.fft.fftshift(torch.fft.ifft2(torch.fft.ifftshift(padded, dim=(-2, -1))), dim=(-2, -1))
    return fine * factor**2


def rayleigh_sommerfeld(
    field: torch.Tensor,
    pitch_m: float,
    wavelength_m: float,
    distance_m: float,
    *,
    method: str = "fft",
    upsample: int = 1,
) -> torch.Tensor:
    """Direct Rayleigh-Sommerfeld propagation (paper's eq. (3)) onto the same grid.

    Every output sample is the sum over all input samples of field times kernel: a full linear
    convolution, evaluated either literally (``method="sum"``, O(N^4), for small grids) or by a
    zero-padded FFT convolution that computes the identical sum (``method="fft"``).
    Computation is in complex128; the result is cast back to the field's dtype.

    The sampled kernel is only faithful where its local frequency ``rho / (lambda r)`` stays
    below the grid's Nyquist frequency ``1 / (2 dx)``; beyond that it aliases (at 4 cm on a 15 um
    grid, past 0.8 mm of lateral offset). ``upsample`` interpolates the (band-limited) field
    onto a grid ``upsample`` times finer, convolves there, and samples the result back on the
    original grid, which pushes that limit out by the same factor.

    Args:
        field: ``(..., N, N)`` complex field.
        pitch_m: Sample pitch in metres.
        wavelength_m: Wavelength in metres.
        distance_m: Distance in metres (> 0).
        method: ``"fft"`` or ``"sum"``.
        upsample: Integer refinement of the convolution grid (1 = the field's own grid).

    Returns:
        ``(..., N, N)`` propagated field.
    """
    require_positive("pitch_m", pitch_m, "m")
    require_positive("wavelength_m", wavelength_m, "m")
    upsample = require_int("upsample", upsample, minimum=1)
    if upsample > 1:
        n_coarse = field.shape[-1]
        fine = fourier_upsample(field.to(torch.complex128), upsample)
        out = rayleigh_sommerfeld(fine, pitch_m / upsample, wavelength_m, distance_m, method=method)
        start = (upsample * n_coarse) // 2 - upsample * (n_coarse // 2)
        return out[..., start::upsample, start::upsample].to(field.dtype)
    n = field.shape[-1]
    w = rayleigh_sommerfeld_kernel(n, pitch_m, wavelength_m, distance_m).to(field.device)
    f64 = field.to(torch.complex128)
    if method == "sum":
        # out[p, q] = sum_{i, j} field[i, j] w[p - i + n - 1, q - j + n - 1]
        idx = torch.arange(n, device=field.device)
        rel = idx[:, None] - idx[None, :] + n - 1  # (p, i)
        kern = w[rel[:, None, :, None], rel[None, :, None, :]]  # (p, q, i, j)
        out = torch.einsum("...ij,pqij->...pq", f64, kern)
    elif method == "fft":
        m = 3 * n - 2  # full linear-convolution length, no wrap-around
        fw = torch.fft.fft2(w, s=(m, m))
        ff = torch.fft.fft2(f64, s=(m, m))
        full = torch.fft.ifft2(ff * fw)
        out = full[..., n - 1:2 * n - 1, n - 1:2 * n - 1]
    else:
        raise ValueError(f"method must be 'fft' or 'sum', got {method!r}")
    return out.to(field.dtype)


__all__ = [
    "angular_spectrum",
    "apply_transfer_function",
    "band_limit_active",
    "build_transfer_function_cpu64",
    "centered_coordinates",
    "check_padding",
    "crop_to",
    "fourier_upsample",
    "max_diffraction_spread_m",
    "minimum_pad_factor",
    "pad_to",
    "rayleigh_sommerfeld",
    "rayleigh_sommerfeld_kernel",
    "transfer_function",
]
