"""Trained-sensor files: save atomically with a checksum, load with clear errors.

A sensor file is a ``torch.save`` dictionary holding only tensors and plain values (loaded
with ``weights_only=True``):

* ``format`` = ``"odnn-sensor"``, ``format_version`` = 2 (1 is read too);
* ``telescope`` and ``network``: the full configurations (dicts of SI values), including the
  pixel model the sensor was trained in (``pixels``, ``subpixels``; version-1 files predate them
  and were all trained in the paper's point model), the photodiode gains (``regions.gains``,
  written only when they are not all equal) and the layers' material and second band (``material``,
  ``second_wavelength_m``, written only when set);
* ``levels``: ``(M, N, N)`` uint8 fabrication levels (the phases are ``2 pi q / L``);
* ``amplitude``: ``(M, N, N)`` float32 transmissions, or ``None`` for phase-only networks;
* ``metrics``, ``training``: what the training command measured and how it was run;
* ``sha256``: checksum of the configurations, levels and amplitude, verified on load.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict
from importlib import resources
from pathlib import Path
from typing import Any

import torch

from .io import atomic_path
from .network import DiffractiveNetwork, NetworkConfig
from .regions import RegionLayout
from .sensor import PistonSensor
from .telescope import TelescopeConfig

FORMAT = "odnn-sensor"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)


class SensorFileError(ValueError):
    """A sensor file that is missing, corrupt, truncated, of another format or mismatched."""


#: The sensors shipped with the package, by name. ``robust`` was trained with square pixels and random
#: bench errors (vaccination) and is read with square pixels at m = 2; ``paper-model`` is the first-round
#: sensor, trained in the paper's point model (one sample per neuron, perfect alignment), which the
#: reproduction reads; ``dual`` is the robust sensor fine-tuned to read a second band (560 nm beside
#: 600 nm, fused silica) for the fringe order over many waves (:mod:`odnn.two_wavelength`).
SHIPPED_SENSORS = {"robust": "sensor_robust.pt", "paper-model": "sensor_paper.pt", "dual": "sensor_dual.pt"}
#: The name :func:`load_sensor` and the environment use when given no sensor.
DEFAULT_SENSOR = "robust"


def shipped_sensor_path(name: str = DEFAULT_SENSOR) -> Path:
    """Path of a sensor shipped with the package (by default the one everything uses).

    Raises:
        SensorFileError: ``name`` is not one of :data:`SHIPPED_SENSORS`.
    """
    if name not in SHIPPED_SENSORS:
        raise SensorFileError(f"no shipped sensor is named {name!r}; the names are "
                              f"{', '.join(sorted(SHIPPED_SENSORS))} (or pass a sensor file's path)")
    return Path(str(resources.files("odnn") / "data" / SHIPPED_SENSORS[name]))


def resolve_sensor(path_or_name: str | os.PathLike[str] | None) -> Path:
    """A sensor file's path from a path, a shipped name (:data:`SHIPPED_SENSORS`) or ``None`` (the
    default shipped sensor). An existing file wins over a name."""
    if path_or_name is None:
        return shipped_sensor_path()
    path = Path(path_or_name)
    if not path.exists() and str(path_or_name) in SHIPPED_SENSORS:
        return shipped_sensor_path(str(path_or_name))
    return path


def _checksum(telescope: dict, network: dict, levels: torch.Tensor, amplitude: torch.Tensor | None) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"telescope": telescope, "network": network}, sort_keys=True).encode())
    h.update(levels.contiguous().numpy().tobytes())
    if amplitude is not None:
        h.update(amplitude.contiguous().numpy().tobytes())
    return h.hexdigest()


def _plain(obj: Any) -> Any:
    """Tuples to lists recursively (JSON-stable form of a dataclass dict)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def save_network(
    network: DiffractiveNetwork,
    path: str | os.PathLike[str],
    metrics: dict | None = None,
    training: dict | None = None,
) -> str:
    """Write a trained network atomically; returns the checksum."""
    telescope = _plain(asdict(network.telescope))
    net_cfg = _plain(asdict(network.config))
    if net_cfg["regions"].get("gains") is None:  # equal gains: the file reads as before the gains existed
        net_cfg["regions"].pop("gains", None)
    for key in ("material", "second_wavelength_m"):  # likewise one band without a material
        if net_cfg.get(key) is None:
            net_cfg.pop(key, None)
    levels = network.level_maps().cpu()
    amplitude = (torch.sigmoid(network.amplitude_logit.detach()).cpu().float()
                 if network.amplitude_logit is not None else None)
    digest = _checksum(telescope, net_cfg, levels, amplitude)
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "telescope": telescope,
        "network": net_cfg,
        "levels": levels,
        "amplitude": amplitude,
        "metrics": metrics or {},
        "training": training or {},
        "sha256": digest,
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return digest


def _telescope_from_dict(d: dict) -> TelescopeConfig:
    d = dict(d)
    d["aperture_diameters_m"] = tuple(d["aperture_diameters_m"])
    d["aperture_centers_m"] = tuple(tuple(c) for c in d["aperture_centers_m"])
    d["noll_indices"] = tuple(d["noll_indices"])
    return TelescopeConfig(**d)


def _network_from_dict(d: dict) -> NetworkConfig:
    d = dict(d)
    d["regions"] = RegionLayout(**d["regions"])
    d.setdefault("pixels", "point")  # version-1 files: every one was trained in the point model
    d.setdefault("subpixels", 1)
    return NetworkConfig(**d)


def read_sensor_file(path: str | os.PathLike[str]) -> dict:
    """Load and verify a sensor file's dictionary; raise :class:`SensorFileError` if bad."""
    path = Path(path)
    if not path.exists():
        raise SensorFileError(f"sensor file {path} does not exist; train one with `piston train-odnn`")
    if path.is_dir():
        raise SensorFileError(f"sensor path {path} is a directory; pass the .pt file")
    if path.stat().st_size == 0:
        raise SensorFileError(f"sensor file {path} is empty (0 bytes); retrain or restore it")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt zips and pickles
        raise SensorFileError(
            f"sensor file {path} is corrupt, truncated or not a torch file ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''}); retrain or restore it"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise SensorFileError(f"{path} is not an odnn sensor file (format {FORMAT!r} missing)")
    if payload.get("format_version") not in READABLE_VERSIONS:
        raise SensorFileError(
            f"{path} has sensor format version {payload.get('format_version')!r}; this odnn reads "
            f"versions {', '.join(map(str, READABLE_VERSIONS))}"
        )
    for key in ("telescope", "network", "levels", "sha256"):
        if key not in payload:
            raise SensorFileError(f"sensor file {path} lacks {key!r}; it is incomplete")
    digest = _checksum(payload["telescope"], payload["network"], payload["levels"], payload.get("amplitude"))
    if digest != payload["sha256"]:
        raise SensorFileError(f"sensor file {path} fails its checksum: its contents were altered or damaged")
    return payload


def load_network(path: str | os.PathLike[str] | None = None, device: torch.device | str | None = None,
                 pixels: str | None = None, subpixels: int | None = None) -> DiffractiveNetwork:
    """Rebuild the network stored in a sensor file (a path, a shipped name, or None: the default
    shipped sensor), in the pixel model it was trained in unless ``pixels`` / ``subpixels`` say
    otherwise (the layers are the same; only the optics that reads them changes)."""
    path = resolve_sensor(path)
    payload = read_sensor_file(path)
    try:
        telescope = _telescope_from_dict(payload["telescope"])
        config = _network_from_dict(payload["network"])
        if pixels is not None or subpixels is not None:
            pixels = config.pixels if pixels is None else pixels
            if subpixels is None:  # the file's sampling, or 2 (converged) when leaving the point model
                subpixels = 1 if pixels == "point" else (2 if config.pixels == "point" else config.subpixels)
            NetworkConfig(**{**asdict(config), "pixels": pixels, "subpixels": subpixels})  # validates
        else:
            pixels, subpixels = config.pixels, config.subpixels
    except (TypeError, KeyError, ValueError) as exc:
        raise SensorFileError(f"sensor file {path} holds an invalid configuration: {exc}") from None
    n = telescope.grid_n
    levels = payload["levels"]
    if tuple(levels.shape) != (config.n_layers, n, n):
        raise SensorFileError(
            f"sensor file {path}: levels have shape {tuple(levels.shape)}, expected "
            f"{(config.n_layers, n, n)} from its configuration"
        )
    # A local generator: the random initial phases are overwritten, and loading must not
    # consume the caller's global random state.
    network = DiffractiveNetwork(telescope, config, torch.Generator().manual_seed(0))
    with torch.no_grad():
        network.phase.copy_(levels.to(torch.float32) * (2 * math.pi / config.phase_levels))
        if payload.get("amplitude") is not None:
            amp = payload["amplitude"].clamp(1e-6, 1 - 1e-6)
            network.amplitude_logit.copy_(torch.log(amp / (1 - amp)))
    if (pixels, subpixels) != (config.pixels, config.subpixels):
        network = network.in_model(pixels, subpixels)
    return network.to(device) if device is not None else network


def load_sensor(
    path: str | os.PathLike[str] | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.complex64,
    expect_telescope: TelescopeConfig | None = None,
    pixels: str | None = None,
    subpixels: int | None = None,
) -> PistonSensor:
    """Load a trained sensor (default: the one shipped with the package).

    Args:
        path: A sensor file written by :func:`save_network` (``piston train-odnn``), or the name
            of a shipped one (:data:`SHIPPED_SENSORS`).
        device: Torch device.
        dtype: Complex dtype of the optics.
        expect_telescope: If given, raise :class:`SensorFileError` unless the file was trained
            for exactly this telescope geometry.
        pixels: Read the layers in this pixel model instead of the one they were trained in.
        subpixels: ... with this many samples per neuron side (default: the file's, or 2 when
            moving a point-model sensor to physical pixels).
    """
    network = load_network(path, device, pixels, subpixels)
    if expect_telescope is not None and network.telescope != expect_telescope:
        raise SensorFileError(
            f"sensor file {path} was trained for another telescope geometry ({network.telescope}) "
            f"than the one expected ({expect_telescope})"
        )
    return PistonSensor(network, device=device, dtype=dtype)


def sensor_metadata(path: str | os.PathLike[str] | None = None) -> dict:
    """The ``metrics`` and ``training`` records of a sensor file (default: the shipped one)."""
    payload = read_sensor_file(resolve_sensor(path))
    return {"metrics": payload.get("metrics", {}), "training": payload.get("training", {}),
            "sha256": payload["sha256"]}
