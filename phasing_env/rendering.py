"""``rgb_array`` frames: the output plane, the photodiode readings and the residual trace.

A frame is ``(PANEL_PX, 2 * PANEL_PX + TRACE_FRAMES + 16, 3)`` uint8 (256 x 912), three panels
left to right:

1. the output-plane intensity (log scale, 4 decades) with the photodiode regions outlined;
2. the normalised readings as bars, region 0 on the left (scaled to the largest reading);
3. the true residual over the last frames, in waves: the centre line is 0, the faint lines
   +-0.25 waves, the edges +-0.5 waves (beyond them the loop has lost lock; drawn in red).

Pure numpy, no fonts: cheap enough to record every frame.
"""

from __future__ import annotations

import numpy as np

PANEL_PX = 256
TRACE_FRAMES = 384
_BACKGROUND = np.array([24, 24, 28], dtype=np.uint8)
_GRID = np.array([70, 70, 80], dtype=np.uint8)
_TRACE = np.array([120, 220, 255], dtype=np.uint8)
_LOST = np.array([255, 80, 60], dtype=np.uint8)
_BOX = np.array([90, 255, 140], dtype=np.uint8)
# Anchors of a dark-to-bright colour map (black, violet, orange, pale yellow).
_CMAP_X = np.array([0.0, 0.35, 0.7, 1.0])
_CMAP_RGB = np.array([[0, 0, 4], [120, 28, 109], [237, 105, 37], [252, 255, 164]], dtype=np.float64)


def colormap(values: np.ndarray) -> np.ndarray:
    """Map ``values`` in [0, 1] ``(...)`` to RGB ``(..., 3)`` uint8."""
    x = np.clip(values, 0.0, 1.0)
    return np.stack([np.interp(x, _CMAP_X, _CMAP_RGB[:, c]) for c in range(3)], axis=-1).astype(np.uint8)


def _plane_panel(intensity: np.ndarray, boxes: list[tuple[int, int, int, int]]) -> np.ndarray:
    n = intensity.shape[0]
    pick = (np.arange(PANEL_PX) * n) // PANEL_PX  # nearest neuron of each panel pixel
    img = intensity[np.ix_(pick, pick)]
    peak = float(img.max())
    scaled = np.log10(np.maximum(img, peak * 1e-4) / peak) / 4 + 1 if peak > 0 else np.zeros_like(img)
    panel = colormap(scaled)
    for y0, y1, x0, x1 in boxes:
        ya, yb = (y0 * PANEL_PX) // n, min((y1 * PANEL_PX) // n, PANEL_PX - 1)
        xa, xb = (x0 * PANEL_PX) // n, min((x1 * PANEL_PX) // n, PANEL_PX - 1)
        panel[ya, xa:xb + 1] = panel[yb, xa:xb + 1] = _BOX
        panel[ya:yb + 1, xa] = panel[ya:yb + 1, xb] = _BOX
    return panel


def _bar_panel(readings: np.ndarray) -> np.ndarray:
    panel = np.empty((PANEL_PX, PANEL_PX, 3), dtype=np.uint8)
    panel[...] = _BACKGROUND
    k = readings.size
    top = float(readings.max()) if readings.size and readings.max() > 0 else 1.0
    width = PANEL_PX // max(k, 1)
    for i, value in enumerate(readings):
        height = round((PANEL_PX - 8) * max(float(value), 0.0) / top)
        colour = colormap(np.array(0.25 + 0.75 * i / max(k - 1, 1)))
        panel[PANEL_PX - height:, i * width + 2:(i + 1) * width - 2] = colour
    return panel


def _trace_panel(trace_waves: np.ndarray) -> np.ndarray:
    width = TRACE_FRAMES
    panel = np.empty((PANEL_PX, width, 3), dtype=np.uint8)
    panel[...] = _BACKGROUND

    def row(waves: np.ndarray) -> np.ndarray:
        return np.clip(np.round((0.5 - waves) * (PANEL_PX - 1)), 0, PANEL_PX - 1).astype(np.int64)

    for level in (-0.25, 0.0, 0.25):
        panel[row(np.array(level)), :] = _GRID
    t = trace_waves[-width:]
    t = t[np.flatnonzero(np.isnan(t))[-1] + 1:] if np.isnan(t).any() else t  # the current episode only
    if t.size:
        rows = row(t)
        lost = np.abs(t) > 0.5
        cols = np.arange(width - t.size, width)
        for j in range(t.size):  # connect consecutive samples with a vertical run
            lo = rows[j] if j == 0 else min(rows[j], rows[j - 1])
            hi = rows[j] if j == 0 else max(rows[j], rows[j - 1])
            panel[lo:hi + 1, cols[j]] = _LOST if lost[j] else _TRACE
    return panel


def compose_frame(intensity: np.ndarray, boxes: list[tuple[int, int, int, int]], readings: np.ndarray,
                  trace_waves: np.ndarray) -> np.ndarray:
    """One ``rgb_array`` frame.

    Args:
        intensity: ``(N, N)`` output-plane intensity.
        boxes: ``(y0, y1, x0, x1)`` of each region, in neurons.
        readings: ``(K,)`` normalised photodiode readings.
        trace_waves: ``(T,)`` residual history in waves, oldest first (NaN marks an episode start:
            only what follows the last NaN is drawn).
    """
    gap = np.empty((PANEL_PX, 8, 3), dtype=np.uint8)
    gap[...] = _BACKGROUND
    return np.concatenate([_plane_panel(intensity, boxes), gap, _bar_panel(np.asarray(readings, dtype=np.float64)),
                           gap, _trace_panel(np.asarray(trace_waves, dtype=np.float64))], axis=1)
