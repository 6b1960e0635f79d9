"""Figures (matplotlib, headless). Every figure is written atomically."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from ._io import atomic_path


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> None:
    """Save ``fig`` atomically (format from the suffix of ``path``) and close it."""
    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".") or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=suffix, bbox_inches=None)
    plt.close(fig)


def focal_plane_figure(
    field: np.ndarray,
    pitch_m: float,
    title: str,
    zoom_pixels: int | None = 100,
) -> Figure:
    """Intensity (log scale) and phase of a focal field ``(N, N)`` complex, axes in mm."""
    n = field.shape[-1]
    if zoom_pixels is not None and zoom_pixels < n:
        s = n // 2 - zoom_pixels // 2
        field = field[s:s + zoom_pixels, s:s + zoom_pixels]
        n_view = zoom_pixels
    else:
        n_view = n
    half = n_view * pitch_m / 2 * 1e3
    extent = (-half, half, -half, half)
    intensity = np.abs(field) ** 2
    peak = intensity.max() if intensity.max() > 0 else 1.0
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), layout="constrained")
    im0 = axes[0].imshow(np.log10(intensity / peak + 1e-6), extent=extent, origin="lower", cmap="inferno",
                         vmin=-6, vmax=0)
    axes[0].set_title("intensity, log10(I / I_peak)")
    fig.colorbar(im0, ax=axes[0], shrink=0.8)
    phase = np.angle(field)
    phase = np.where(intensity > 1e-4 * peak, phase, np.nan)
    im1 = axes[1].imshow(phase, extent=extent, origin="lower", cmap="twilight", vmin=-np.pi, vmax=np.pi)
    axes[1].set_title("phase (rad), where I > 1e-4 I_peak")
    fig.colorbar(im1, ax=axes[1], shrink=0.8)
    x_mm = (np.arange(n_view) - n_view // 2) * pitch_m * 1e3
    axes[2].plot(x_mm, intensity[n_view // 2] / peak, lw=1.2)
    axes[2].set_title("cut along x through the axis")
    axes[2].set_xlabel("x (mm)")
    axes[2].set_ylabel("I / I_peak")
    for ax in axes[:2]:
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    fig.suptitle(title)
    return fig
