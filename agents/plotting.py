"""Figures of closed-loop runs: residual traces per scenario and the RMS table."""

from __future__ import annotations

import math
from collections.abc import Mapping

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .evaluation import LOCK_THRESHOLD_WAVES, Episode

#: Frames of the running RMS drawn as a residual trace (declutters the frame-to-frame noise).
TRACE_WINDOW_FRAMES = 10


def running_rms(values: np.ndarray, window: int = TRACE_WINDOW_FRAMES) -> np.ndarray:
    """Root mean square over the last ``window`` frames, ``(T - window + 1,)``."""
    window = max(1, min(window, values.size))
    return np.sqrt(np.convolve(values**2, np.ones(window) / window, mode="valid"))


def residual_axes(ax: plt.Axes, traces: Mapping[str, Episode], title: str,
                  window: int = TRACE_WINDOW_FRAMES) -> None:
    """Running RMS of each controller's residual on ``ax`` (log scale), with the lock threshold
    (lambda / 20) and the loss-of-lock level (lambda / 2)."""
    for name, ep in traces.items():
        rms = running_rms(ep.residual_waves, window)
        ax.plot(ep.time_s[ep.time_s.size - rms.size:] * 1e3, rms, lw=0.9, label=name)
    ax.axhline(LOCK_THRESHOLD_WAVES, color="0.5", lw=0.8, ls=":")
    ax.axhline(0.5, color="tab:red", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_ylim(3e-4, 1.0)
    ax.set_title(title)
    ax.set_xlabel("time (ms)")
    ax.set_ylabel(f"|residual|, {window}-frame RMS (waves)")


def comparison_figure(results: Mapping[str, Mapping[str, Mapping]], traces: Mapping[str, Mapping[str, Episode]]
                      ) -> Figure:
    """Residual traces (first episode of every run) per scenario, and the table of residual RMS."""
    controllers = list(results)
    scenarios = list(next(iter(results.values())))
    n = len(scenarios)
    cols = min(3, n)
    rows = math.ceil(n / cols) + 1
    fig = plt.figure(figsize=(5 * cols, 3.2 * rows), layout="constrained")
    grid = fig.add_gridspec(rows, cols)
    for i, scenario in enumerate(scenarios):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        residual_axes(ax, {c: traces[c][scenario] for c in controllers if scenario in traces.get(c, {})}, scenario)
        if i == 0:
            ax.legend(fontsize=7, ncol=2)
    table_ax = fig.add_subplot(grid[rows - 1, :])
    table_ax.axis("off")
    def cell(m: dict) -> str:
        steady = "-" if m.get("steady_rms_waves") is None else f"{m['steady_rms_waves']:.4f}"
        limits = f"; sat {m['saturated_frames']}, stroke {m['stroke_limited_frames']}" if (
            m.get("saturated_frames") or m.get("stroke_limited_frames")) else ""
        return (f"{m['residual_rms_waves']:.4f} ({m['residual_rms_nm']:.1f} nm), steady {steady}, "
                f"jumps {m.get('fringe_jumps', 0)}{limits}")

    cells = [[cell(results[c][s]) for s in scenarios] for c in controllers]
    table = table_ax.table(cellText=cells, rowLabels=controllers, colLabels=scenarios, loc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(6)
    table.scale(1, 1.3)
    table_ax.set_title("residual RMS, waves (nm); steady-state RMS to the fringe after the first lock; fringe jumps")
    return fig


def training_curve_figure(metadata: Mapping) -> Figure:
    """Periodic evaluation score (geometric mean of the residual RMS over the scenarios) of a
    ``piston train-rl`` run against training steps, from its sidecar."""
    rows = metadata.get("periodic_evaluation", [])
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    ax.plot([r["step"] for r in rows], [r["score_rms_waves"] for r in rows], "o-")
    selected = metadata.get("selected_step")
    if selected is not None:
        ax.axvline(selected, color="0.6", ls="--", label="selected")
        ax.legend()
    ax.set_xlabel("training steps")
    ax.set_ylabel("residual RMS (waves, geometric mean)")
    ax.set_yscale("log")
    ax.set_title(f"{metadata.get('algo', 'policy')}: periodic evaluation")
    return fig
