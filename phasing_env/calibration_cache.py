"""Calibrations on disk, shared by every process of a machine: a new environment process (a notebook
kernel, a vector-env worker, a Ray worker, the next `piston compare`) reads the responses that an earlier
one computed instead of propagating them again.

What is stored is exactly what :class:`phasing_env.sensor_model.SensorModel` computed: float64 arrays of a
sensor file's nominal response, its aberration pools and their image-motion tables, bit for bit. An entry
is found by a key that names everything its numbers depend on: the sensor file's checksum, the telescope,
the network configuration it is read in, the pool's settings, the complex dtype, the device, the torch and
numpy versions, and a digest of the source of ``odnn`` and ``phasing_env`` (so any change of the code
invalidates every entry). The key is stored in the entry and compared on reading; a damaged or foreign
entry is computed again and rewritten. Entries are written atomically.

Where: ``$PISTON_CACHE_DIR``, else ``$XDG_CACHE_HOME/odnn-phasing/calibrations`` (``~/.cache`` without
it). ``PISTON_CACHE_DIR=off`` (or empty) turns the cache off. Delete the directory to empty it.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np
import torch

from odnn.io import atomic_path

#: The environment variable naming the cache directory (``off`` or empty: no cache).
ENV_VAR = "PISTON_CACHE_DIR"
_FORMAT = "piston-calibration-1"


def cache_dir() -> Path | None:
    """The cache directory, or None when the cache is off."""
    value = os.environ.get(ENV_VAR)
    if value is not None:
        return None if value.strip().lower() in ("", "off", "0", "none") else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "odnn-phasing" / "calibrations"


@functools.cache
def source_digest() -> str:
    """SHA-256 of the source of the packages whose code computes a calibration, and of the versions of
    the libraries it runs on."""
    import odnn
    import phasing_env

    h = hashlib.sha256(f"torch {torch.__version__} numpy {np.__version__}".encode())
    for package in (odnn, phasing_env):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def _entry(key: dict) -> tuple[Path, str] | None:
    directory = cache_dir()
    if directory is None:
        return None
    text = json.dumps({"format": _FORMAT, "source": source_digest(), **key}, sort_keys=True, default=str)
    return directory / f"{hashlib.sha256(text.encode()).hexdigest()[:40]}.npz", text


def load(key: dict) -> dict[str, np.ndarray] | None:
    """The arrays stored under ``key`` (read-only float64), or None when absent, damaged or off."""
    entry = _entry(key)
    if entry is None or not entry[0].is_file():
        return None
    path, text = entry
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["__key__"]) != text:
                return None
            arrays = {name: np.array(data[name], dtype=np.float64) for name in data.files if name != "__key__"}
    except (OSError, ValueError, KeyError, EOFError):  # a damaged entry is computed again
        return None
    for a in arrays.values():
        a.setflags(write=False)
    return arrays


def store(key: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` under ``key`` (atomically; a cache that cannot be written is skipped)."""
    entry = _entry(key)
    if entry is None:
        return
    path, text = entry
    buffer = io.BytesIO()
    np.savez(buffer, __key__=np.array(text), **{k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            Path(tmp).write_bytes(buffer.getvalue())
    except OSError:
        return


__all__ = ["ENV_VAR", "cache_dir", "load", "source_digest", "store"]
