"""Figures (matplotlib, headless). Every figure is written atomically."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .io import atomic_path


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


def confusion_figure(confusion: np.ndarray, title: str) -> Figure:
    """Confusion matrix (rows: true subrange, columns: predicted)."""
    k = confusion.shape[0]
    fig, ax = plt.subplots(figsize=(5.2, 4.6), layout="constrained")
    im = ax.imshow(confusion, cmap="Blues")
    for i in range(k):
        for j in range(k):
            if confusion[i, j]:
                ax.text(j, i, str(confusion[i, j]), ha="center", va="center", fontsize=7,
                        color="white" if confusion[i, j] > confusion.max() / 2 else "black")
    ax.set_xticks(range(k))
    ax.set_yticks(range(k))
    ax.set_xlabel("predicted subrange")
    ax.set_ylabel("true subrange")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, shrink=0.8)
    return fig


def energy_fraction_figure(fractions: np.ndarray, predicted: np.ndarray, title: str) -> Figure:
    """The paper's Fig. 3: region energy fractions of one test sample per predicted label.

    Args:
        fractions: ``(K, K)``, row ``j`` the ten fractions (sum 1 over regions) of a sample
            predicted as ``j``; rows of labels never predicted are NaN.
        predicted: ``(K,)`` the label of each row.
    """
    k = fractions.shape[0]
    fig, axes = plt.subplots(2, (k + 1) // 2, figsize=(3.0 * ((k + 1) // 2), 5.2), layout="constrained",
                             sharey=True)
    for j, ax in enumerate(axes.flat):
        if j >= k:
            ax.axis("off")
            continue
        colors = ["tab:pink" if i == predicted[j] else "tab:gray" for i in range(k)]
        ax.bar(range(k), np.nan_to_num(fractions[j]) * 100, color=colors)
        ax.set_title(f"predicted {predicted[j]}")
        ax.set_xticks(range(k))
        ax.tick_params(labelsize=7)
    axes.flat[0].set_ylabel("energy fraction (%)")
    axes.flat[(k + 1) // 2].set_ylabel("energy fraction (%)")
    fig.suptitle(title)
    return fig


def output_plane_figure(intensities: list[np.ndarray], titles: list[str], masks: np.ndarray,
                        pitch_m: float, suptitle: str) -> Figure:
    """Output-plane intensities (the paper's Fig. 5) with the region outlines."""
    n = intensities[0].shape[-1]
    half = n * pitch_m / 2 * 1e3
    extent = (-half, half, -half, half)
    fig, axes = plt.subplots(1, len(intensities), figsize=(5.0 * len(intensities), 4.6), layout="constrained")
    axes = np.atleast_1d(axes)
    outline = masks.sum(0)
    for ax, img, t in zip(axes, intensities, titles, strict=True):
        # Speckle: a few hot pixels would set the scale; clip at the 99.9th percentile, sqrt stretch.
        scaled = img / max(float(np.percentile(img, 99.9)), 1e-300)
        im = ax.imshow(np.sqrt(np.clip(scaled, 0, 1)), extent=extent, origin="lower", cmap="inferno")
        ax.contour(outline, levels=[0.5], colors="cyan", linewidths=0.6, extent=extent, origin="lower")
        for k, m in enumerate(masks):
            ys, xs = np.nonzero(m)
            ax.text((xs.mean() - n // 2) * pitch_m * 1e3, (ys.mean() - n // 2) * pitch_m * 1e3, str(k),
                    color="white", ha="center", va="center", fontsize=8)
        ax.set_title(t)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        fig.colorbar(im, ax=ax, shrink=0.8, label="sqrt(I / I_99.9%)")
    fig.suptitle(suptitle)
    return fig


def layers_figure(levels: np.ndarray, n_levels: int, title: str) -> Figure:
    """The fabricated level maps of each layer."""
    m = levels.shape[0]
    fig, axes = plt.subplots(1, m, figsize=(4.6 * m, 4.3), layout="constrained")
    axes = np.atleast_1d(axes)
    for i, ax in enumerate(axes):
        im = ax.imshow(levels[i], cmap="twilight", vmin=0, vmax=n_levels - 1, origin="lower",
                       interpolation="nearest")
        ax.set_title(f"layer {i + 1}")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes, shrink=0.8, label=f"level (phase = 2 pi q / {n_levels})")
    fig.suptitle(title)
    return fig


def noise_figure(rows: list[dict], title: str) -> Figure:
    """Continuous-readout RMSE against photon count, beside the Cramer-Rao bound."""
    photons = [r["photons"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.6, 4.2), layout="constrained")
    ax.loglog(photons, [r["continuous_rmse_waves"] for r in rows], "o-", label="continuous readout (fit)")
    ax.loglog(photons, [r["cramer_rao_rms_waves"] for r in rows], "k--", label="Cramer-Rao bound")
    ax.axhline(0.1 / np.sqrt(12), color="tab:red", ls=":", label="bin-centre floor 0.0289")
    ax.set_xlabel("photons entering the telescope per reading")
    ax.set_ylabel("RMS error (waves)")
    ax.legend()
    ax.set_title(title)
    return fig
