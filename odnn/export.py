"""Export of the fabricated masks: level maps, pictures and height maps.

For a phase-only layer of levels ``q`` (0..L-1) the phase is ``2 pi q / L`` and the etch depth
that produces it in a material of index ``n`` in air is ``h = q lambda / (L (n - 1))``.
"""

from __future__ import annotations

import json
import math
import os
from numbers import Real
from pathlib import Path

import numpy as np

from .checks import out_of_range
from .io import atomic_path, atomic_write_text
from .network import DiffractiveNetwork
from .plotting import layers_figure, save_figure


def check_refractive_index(refractive_index: object) -> float:
    """``refractive_index`` as a float, or ``TypeError`` / ``ValueError`` saying what is allowed."""
    if isinstance(refractive_index, bool) or not isinstance(refractive_index, Real):
        raise TypeError(f"refractive_index must be a real number, got {refractive_index!r} of type "
                        f"{type(refractive_index).__name__}")
    n = float(refractive_index)
    if not (math.isfinite(n) and n > 1):
        raise out_of_range("refractive_index", refractive_index, "a finite number > 1",
                           "the mask material must be optically denser than air (fused silica: 1.46)")
    return n


def height_map_m(levels: np.ndarray, n_levels: int, wavelength_m: float, refractive_index: float) -> np.ndarray:
    """Etch depth in metres of each level for a mask of ``refractive_index`` in air."""
    check_refractive_index(refractive_index)
    return levels.astype(np.float64) * wavelength_m / (n_levels * (refractive_index - 1))


def export_masks(network: DiffractiveNetwork, out_dir: str | os.PathLike[str],
                 refractive_index: float = 1.46) -> list[Path]:
    """Write ``levels.npy`` (M, N, N uint8), ``heights_m.npy``, ``layers.png`` and ``masks.json``."""
    out = Path(out_dir)
    cfg, tel = network.config, network.telescope
    levels = network.level_maps().cpu().numpy()
    heights = height_map_m(levels, cfg.phase_levels, tel.wavelength_m, refractive_index)  # checks the index first
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, array in (("levels.npy", levels), ("heights_m.npy", heights)):
        with atomic_path(out / name) as tmp, open(tmp, "wb") as fh:
            np.save(fh, array)
        written.append(out / name)
    save_figure(layers_figure(levels, cfg.phase_levels, "fabrication levels"), out / "layers.png")
    written.append(out / "layers.png")
    meta = {
        "layers": cfg.n_layers, "neurons": tel.grid_n, "pitch_m": tel.focal_pitch_m,
        "phase_levels": cfg.phase_levels, "wavelength_m": tel.wavelength_m,
        "refractive_index": refractive_index,
        "depth_per_level_m": tel.wavelength_m / (cfg.phase_levels * (refractive_index - 1)),
        "layer_spacing_m": cfg.layer_spacing_m, "output_distance_m": cfg.output_m,
        "levels_file": "levels.npy (uint8, layer, y, x)", "heights_file": "heights_m.npy (float64 metres)",
    }
    atomic_write_text(out / "masks.json", json.dumps(meta, indent=2))
    written.append(out / "masks.json")
    return written
