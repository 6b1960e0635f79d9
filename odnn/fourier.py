"""Centred discrete Fourier transforms for Fraunhofer optics.

Array layout: fields are ``(..., H, W)`` complex, row index = y, column index = x, and the
optical axis sits at index ``(H // 2, W // 2)``. Coordinates of sample ``i`` are
``(i - N // 2) * pitch``.

Sign convention (used everywhere in the package): fields carry ``exp(+i k r)`` for a path
``r``, so a positive optical path difference adds a positive phase ``2 pi OPD / lambda``, and
the far field of a pupil ``P(x)`` is ``U(u) ∝ ∫ P(x) exp(-i 2 pi x u / (lambda f)) dx``.
"""

from __future__ import annotations

import math

import torch


def centered_coordinates(n: int, pitch_m: float, *, dtype: torch.dtype = torch.float64,
                         device: torch.device | str | None = None) -> torch.Tensor:
    """Sample positions ``(i - n // 2) * pitch_m`` in metres, shape ``(n,)``."""
    return (torch.arange(n, dtype=dtype, device=device) - n // 2) * pitch_m


def centered_fft2(field: torch.Tensor) -> torch.Tensor:
    """Unitary 2-D DFT with the zero frequency at the centre sample (``(..., H, W)``)."""
    shifted = torch.fft.ifftshift(field, dim=(-2, -1))
    return torch.fft.fftshift(torch.fft.fft2(shifted, norm="ortho"), dim=(-2, -1))


def matrix_fourier_transform(
    field: torch.Tensor,
    in_pitch_m: float,
    out_n: int,
    out_pitch_m: float,
    wavelength_m: float,
    focal_length_m: float,
) -> torch.Tensor:
    """Fraunhofer field by a matrix Fourier transform (any input and output sampling).

    Computes ``U(u, v) = (dx^2 / (i lambda f)) sum P(x, y) exp(-i 2 pi (x u + y v) / (lambda f))``
    as two matrix products. Independent of the FFT path, so it also serves as its check.

    Args:
        field: Pupil field ``(..., H, W)`` complex at pitch ``in_pitch_m``.
        in_pitch_m: Pupil sample pitch in metres.
        out_n: Output samples per side.
        out_pitch_m: Output (focal-plane) pitch in metres.
        wavelength_m: Wavelength in metres.
        focal_length_m: Focal length in metres.

    Returns:
        Focal field ``(..., out_n, out_n)`` in units of the input field times 1/metre.
    """
    h, w = field.shape[-2:]
    x = centered_coordinates(w, in_pitch_m, device=field.device)
    y = centered_coordinates(h, in_pitch_m, device=field.device)
    u = centered_coordinates(out_n, out_pitch_m, device=field.device)
    scale = 2 * math.pi / (wavelength_m * focal_length_m)
    # Kernels built in float64: the phase x*u*scale reaches hundreds of radians.
    ax = torch.exp(-1j * scale * torch.outer(u, x)).to(field.dtype)  # (out_n, W)
    ay = torch.exp(-1j * scale * torch.outer(u, y)).to(field.dtype)  # (out_n, H)
    pref = in_pitch_m**2 / (1j * wavelength_m * focal_length_m)
    out = ay @ field @ ax.transpose(-2, -1)
    return out * pref
