"""The ODNN sensor as the environment sees it: loaded once, calibrated once, then numpy.

The linearity theorem (``docs/PHYSICS.md``) makes the region energies of a sensor with fixed
aberrations exactly ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)``, ``phi = 2 pi r / lambda``
for a differential piston ``r``. Two network passes per aberration realisation give
``(a, b, c)``; the environment then steps with numpy alone. Torch appears only here: at load,
at calibration, for ``brute_force=True`` (one full propagation per quadrature node and step)
and for rendering the output plane.

Aberrations per episode: a fresh realisation costs two network passes (0.1 to 0.5 s on a CPU),
more than a thousand steps, so by default every episode picks one of a *pool* of
``aberration_pool_size`` realisations, drawn from ``torch.Generator().manual_seed(pool_seed)``
and calibrated once per process in one batch. Pool size 0 draws a fresh realisation at every
reset instead (seeded from the environment's generator; slow).

Caching: a sensor file is loaded once per process per (path, modification time, size, expected
geometry); a network or :class:`~odnn.sensor.PistonSensor` object once per object. The nominal
calibration and each pool are computed once per loaded sensor. :func:`clear_cache` empties both.
A sensor file's nominal calibration, pools and image-motion tables are also kept on disk for the next
process (:mod:`phasing_env.calibration_cache`: keyed by the file's checksum, the model, the settings and
the code; ``PISTON_CACHE_DIR=off`` turns it off).

Sensor errors (:class:`~phasing_env.sensor_errors.SensorErrors`): a pool or a fresh draw may be
calibrated for the true sensor instead of the design; each realisation then carries its bench
state (an :class:`odnn.perturbation.Perturbation`), which brute force and rendering propagate too.
The same pool seed gives the same aberrations with and without errors.

Image motion (:mod:`phasing_env.disturbances.image_motion`): :meth:`SensorModel.image_motion` gives a
pool's responses at every image position in a square, ``2 Q`` network passes per realisation
(:mod:`odnn.image_motion`), once per process.

Two wavelengths: a sensor that reads two bands (:attr:`SensorModel.bands`) is calibrated in each (the same
two passes per band and realisation, the band's light seeing the bench as
:meth:`odnn.sensor.PistonSensor.band_perturbation` gives it); its responses lie side by side, the design
band's ``K`` regions first, each band's to its own piston phase ``2 pi r / lambda_band``.

Array layout: calibrations are ``(B K,)`` (nominal) or ``(P, B K)`` (pool) float64 numpy arrays (``B``
bands, 1 for most sensors); aberrations are ``(P, 2, n_modes)`` float64 torch tensors in metres.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import weakref
from dataclasses import dataclass

import numpy as np
import torch

from odnn.image_motion import ImageMotionResponse, tilt_series
from odnn.network import DiffractiveNetwork
from odnn.perturbation import Perturbation
from odnn.sensor import PistonSensor, SensorResponse
from odnn.sensor_io import SensorFileError, load_sensor, read_sensor_file, resolve_sensor
from odnn.telescope import TelescopeConfig

from . import calibration_cache
from .sensor_errors import SensorErrors

#: Realisations calibrated per network call when building a pool (bounds memory).
_CALIBRATION_CHUNK = 4
#: Stream of the generators that draw random sensor errors (beside the seed they share).
_ERROR_STREAM = 0x5E45
#: Gauss-Legendre nodes per frame for ``brute_force=True`` (error ~ h^8 / 8! for a half-span h).
BRUTE_FORCE_NODES = 4

SensorLike = str | os.PathLike | DiffractiveNetwork | PistonSensor | None


@dataclass(frozen=True)
class AberrationPool:
    """Calibrated aberration realisations.

    Attributes:
        aberrations_m: ``(P, 2, n_modes)`` Zernike coefficients in metres, or None (no aberration).
        response: Their responses, numpy ``(P, B K)`` rows (the bands one after the other), each band's
            as a function of the phase at its light's wavelength.
        perturbations: The true sensor's bench state of each realisation, or None (the design).
        phase_scale: ``(P,)`` design wavelength over the light's (the factor from the loop's
            phase ``2 pi r / lambda`` to the phase the sensor sees; ``(P, B)``, one per band, for a
            two-wavelength sensor), or None (the design's wavelengths).
        a_second: ``(P, B K)`` the part of ``a`` that the second sub-aperture's light gives (what a
            blocked sub-aperture removes), or None where not computed (the nominal rows:
            :attr:`SensorModel.nominal_second`).
    """

    aberrations_m: torch.Tensor | None
    response: SensorResponse
    perturbations: tuple[Perturbation, ...] | None = None
    phase_scale: np.ndarray | None = None
    a_second: np.ndarray | None = None

    @property
    def size(self) -> int:
        """Number of realisations."""
        return self.response.a.shape[0]


class SensorModel:
    """A :class:`~odnn.sensor.PistonSensor` with its nominal calibration and aberration pools.

    Args:
        sensor: The loaded sensor.
    """

    def __init__(self, sensor: PistonSensor, cache_key: dict | None = None) -> None:
        self.sensor = sensor
        #: What names this sensor in the calibration cache on disk (:mod:`phasing_env.calibration_cache`),
        #: or None (not cached: a sensor object in memory).
        self.cache_key = cache_key
        #: Bands the photodiodes read (the design band first): a two-wavelength sensor reads ``2 K``
        #: photodiodes, the design band's ``K`` first.
        self.bands = len(sensor.wavelengths_m)
        #: ``(B,)`` each band's piston phase per design-band phase, ``lambda_design / lambda_band``.
        self.band_phase_scale = np.array([self.wavelength_m / w for w in sensor.wavelengths_m])
        self.band_phase_scale.setflags(write=False)
        #: The aberration-free calibration, numpy ``(B K,)`` (:meth:`odnn.sensor.SensorResponse.numpy`), the
        #: bands one after the other, each as a function of its own piston phase ``2 pi r / lambda_band``.
        stored = self._cached({"what": "nominal"})
        if stored is None:
            self.nominal = _concatenate([r.numpy().row(0) for r in sensor.calibrate_bands()])
            self._store({"what": "nominal"}, {"a": self.nominal.a, "b": self.nominal.b, "c": self.nominal.c})
        else:
            self.nominal = SensorResponse(stored["a"], stored["b"], stored["c"])
        #: The photodiode gains of the brightest-region decision in the design band, numpy ``(K,)`` (ones: equal
        #: gains; the second band's photodiodes read with equal gains).
        self.region_gains = sensor.region_gains.numpy()
        self.region_gains.setflags(write=False)
        self._pools: dict[tuple[float, int, int], AberrationPool] = {}
        self._pool_keys: dict[int, dict] = {}  # id of a cached pool -> its key on disk
        self._motion: dict[tuple[int, float], ImageMotionResponse] = {}

    def _cached(self, what: dict) -> dict[str, np.ndarray] | None:
        return None if self.cache_key is None else calibration_cache.load({**self.cache_key, **what})

    def _store(self, what: dict, arrays: dict[str, np.ndarray]) -> None:
        if self.cache_key is not None:
            calibration_cache.store({**self.cache_key, **what}, arrays)

    @property
    def wavelength_m(self) -> float:
        """Wavelength in metres."""
        return self.sensor.wavelength_m

    @property
    def n_regions(self) -> int:
        """Number of photodiode regions K of one band."""
        return self.sensor.n_regions

    @property
    def n_readings(self) -> int:
        """Photodiodes read per frame, ``B K``."""
        return self.bands * self.sensor.n_regions

    def band_states(self, band: int, perturbations: list[Perturbation] | None
                    ) -> Perturbation | list[Perturbation] | None:
        """The bench states seen by band ``band``'s light (None in the design band: the design)."""
        if band == 0:
            return perturbations
        return self.sensor.band_perturbation(band, perturbations)

    def check_scenario(self, scenario: object) -> None:
        """Raise ``ValueError`` for a disturbance this sensor's model cannot step: image motion with a
        two-wavelength sensor (its tables are computed in the design band only)."""
        if self.bands > 1 and getattr(scenario, "image_motion", None) is not None:
            raise ValueError("image_motion is not modelled for a two-wavelength sensor (its response tables are the "
                             "design band's); use a scenario without image motion, or a one-band sensor")

    @property
    def telescope(self) -> TelescopeConfig:
        """Geometry the sensor was built for."""
        return self.sensor.network.telescope

    def check_errors(self, errors: SensorErrors | None) -> None:
        """Raise ``ValueError`` unless this sensor's model represents every bench state of ``errors``
        (the ends of its ranges): a shift within the grid and the pixel model, gaps and detuning
        within the propagation window."""
        if errors is None:
            return
        for p in errors.extremes(self.wavelength_m, self.shift_step):
            for band in range(self.bands):
                try:
                    self.sensor.network.check_perturbation(self.sensor.band_perturbation(band, p))
                except ValueError as exc:
                    raise ValueError(f"sensor_errors: {exc}") from None

    def calibrate(self, aberrations_m: torch.Tensor | None,
                  perturbations: list[Perturbation] | None = None) -> AberrationPool:
        """Calibrate realisations ``(P, 2, n_modes)`` (None: unaberrated, one per perturbation), each
        with its bench state (None: the design), in chunks of two network passes each."""
        count = aberrations_m.shape[0] if aberrations_m is not None else len(perturbations or [])
        bands, seconds = [], []
        for band in range(self.bands):
            states = self.band_states(band, perturbations)
            parts, shares = [], []
            for i in range(0, count, _CALIBRATION_CHUNK):
                part = slice(i, i + _CALIBRATION_CHUNK)
                with torch.no_grad():
                    outputs = self.sensor.subaperture_outputs(
                    None if aberrations_m is None else aberrations_m[part],
                    states if states is None or isinstance(states, Perturbation) else states[part])
                parts.append(self.sensor.response_from_outputs(outputs))
                shares.append(self._second_share(outputs))
            bands.append(SensorResponse(*(torch.cat([getattr(p, k) for p in parts]) for k in ("a", "b", "c"))).numpy())
            seconds.append(np.concatenate(shares))
        return self._pool(aberrations_m, perturbations, _concatenate(bands), np.concatenate(seconds, axis=-1))

    def _pool(self, aberrations_m: torch.Tensor | None, perturbations: list[Perturbation] | None,
              response: SensorResponse, a_second: np.ndarray) -> AberrationPool:
        """The pool record of calibrated realisations (numpy response)."""
        scale = None
        if perturbations is not None and any(p.wavelength_m is not None for p in perturbations):
            scale = np.array([[self.wavelength_m / self.sensor.wavelength_of(self.sensor.band_perturbation(b, p))
                               for b in range(self.bands)] for p in perturbations])
            scale = scale[:, 0] if self.bands == 1 else scale
        return AberrationPool(aberrations_m, response, None if perturbations is None else tuple(perturbations),
                              scale, a_second)

    def image_motion(self, pool: AberrationPool, radius_neurons: float) -> ImageMotionResponse:
        """The responses of a pool's realisations (a pool this model made and keeps) at every image
        position within ``+-radius_neurons``: ``2 Q`` network passes per realisation, once per process
        (:meth:`odnn.sensor.PistonSensor.image_motion_response`)."""
        if self.bands > 1:
            raise ValueError("image motion is not modelled for a two-wavelength sensor; use a one-band sensor")
        key = (id(pool), float(radius_neurons))
        if key not in self._motion:
            series = tilt_series(radius_neurons, self.sensor.telescope)
            disk = self._pool_keys.get(id(pool))
            disk = None if disk is None else {**disk, "what": "image_motion", "radius_neurons": float(radius_neurons)}
            stored = None if disk is None else self._cached(disk)
            if stored is not None:
                self._motion[key] = ImageMotionResponse.stack(series, stored["tables"])
            else:
                self._motion[key] = self.sensor.image_motion_response(  # realisation by realisation inside
                    series, pool.aberrations_m, None if pool.perturbations is None else list(pool.perturbations))
                if disk is not None:
                    self._store(disk, {"tables": self._motion[key].tables})
        return self._motion[key]

    def moved(self, bench: Perturbation | None, positions_neurons: np.ndarray) -> Perturbation:
        """``bench`` (None: the design) with the sub-apertures' images moved by ``positions_neurons``
        ``(2, 2)`` (``(dy, dx)`` each) from where its own tilts put them, for brute force."""
        base = self.sensor.network.perturbation if bench is None else bench
        own = base.subaperture_tilts_neurons or ((0.0, 0.0), (0.0, 0.0))
        return dataclasses.replace(base, subaperture_tilts_neurons=tuple(
            (o[0] + float(p[0]), o[1] + float(p[1])) for o, p in zip(own, np.asarray(positions_neurons), strict=True)))

    def _second_share(self, outputs: torch.Tensor) -> np.ndarray:
        """``(batch, K)`` region energies of the second sub-aperture's light alone (float64)."""
        return self.sensor.network.region_energies(outputs[:, 1].to(torch.complex128)).cpu().numpy()

    @functools.cached_property
    def nominal_second(self) -> np.ndarray:
        """``(B K,)`` the second sub-aperture's part of the nominal ``a`` (two network passes per band, once)."""
        stored = self._cached({"what": "nominal_second"})
        if stored is not None:
            return stored["a_second"]
        with torch.no_grad():
            share = np.concatenate([self._second_share(self.sensor.subaperture_outputs(
                None, self.band_states(b, None)))[0] for b in range(self.bands)])
        self._store({"what": "nominal_second"}, {"a_second": share})
        return share

    @property
    def shift_step(self) -> float | None:
        """Layer shifts this sensor's pixel model represents: multiples of 1 neuron (point), ``1 / m``
        (blocks), any (square pixels: None)."""
        pixels = self.sensor.network.config.pixels
        if pixels == "square":
            return None
        return 1.0 if pixels == "point" else 1.0 / self.sensor.network.subpixels

    def _bench_states(self, errors: SensorErrors | None, rngs: list[np.random.Generator]) -> list[Perturbation] | None:
        if errors is None:
            return None
        return [errors.perturbation(self.wavelength_m, rng if errors.is_random else None, self.shift_step)
                for rng in rngs]

    def _nominal_rows(self, k: int) -> AberrationPool:
        n = self.nominal
        return AberrationPool(None, SensorResponse(*(np.repeat(x[None], k, 0) for x in (n.a, n.b, n.c))))

    def pool(self, rms_waves: float, size: int, seed: int, errors: SensorErrors | None = None) -> AberrationPool:
        """The pool of ``size`` realisations of ``rms_waves`` RMS (cached), of the true sensor with
        ``errors`` (None: the design); rms 0 without errors gives the nominal calibration alone."""
        key = (float(rms_waves), int(size), int(seed), errors)
        if key not in self._pools:  # (explicit generators only: global random state stays untouched)
            states = self._bench_states(errors, [np.random.default_rng([int(seed), _ERROR_STREAM, i])
                                                 for i in range(size)])
            if rms_waves == 0 and states is None:
                self._pools[key] = self._nominal_rows(1)
                return self._pools[key]
            aberrations = None
            if rms_waves:
                gen = torch.Generator().manual_seed(int(seed))
                aberrations = self.sensor.telescope.random_aberrations(size, rms_waves, gen)
            disk = {"what": "pool", "rms_waves": float(rms_waves), "size": int(size), "seed": int(seed),
                    "errors": repr(errors)}
            stored = self._cached(disk)
            if stored is not None:
                response = SensorResponse(stored["a"], stored["b"], stored["c"])
                self._pools[key] = self._pool(aberrations, states, response, stored["a_second"])
            else:
                self._pools[key] = self.calibrate(aberrations, states)
                pool = self._pools[key]
                self._store(disk, {"a": pool.response.a, "b": pool.response.b, "c": pool.response.c,
                                   "a_second": pool.a_second})
            self._pool_keys[id(self._pools[key])] = disk
        return self._pools[key]

    def fresh(self, rms_waves: float, seeds: list[int], errors: SensorErrors | None = None) -> AberrationPool:
        """One new realisation per seed (each from its own ``torch.Generator``; the sensor errors,
        if drawn, from a numpy generator of the same seed), calibrated."""
        states = self._bench_states(errors, [np.random.default_rng([s, _ERROR_STREAM]) for s in seeds])
        if rms_waves == 0:
            return self._nominal_rows(len(seeds)) if states is None else self.calibrate(None, states)
        draws = [self.sensor.telescope.random_aberrations(1, rms_waves, torch.Generator().manual_seed(s))
                 for s in seeds]
        return self.calibrate(torch.cat(draws), states)

    @torch.no_grad()
    def brute_force_energies(self, piston_m: np.ndarray, aberrations_m: list[torch.Tensor | None],
                             perturbations: list[Perturbation | None] | None = None) -> np.ndarray:
        """Region energies by full propagation: pistons ``(k, Q)`` metres -> ``(k, Q, B K)`` (each band's
        regions as fractions of that band's light).

        ``aberrations_m`` holds one ``(1, 2, n_modes)`` realisation (or None) per row, and
        ``perturbations`` the true sensor's bench state of each row (None: the design).
        """
        k, q = piston_m.shape
        pistons = torch.as_tensor(piston_m.reshape(-1), dtype=torch.float64)  # (k * Q,) row-major
        if any(a is None for a in aberrations_m):
            if not all(a is None for a in aberrations_m):
                raise ValueError("brute_force_energies needs aberrations for all rows or for none")
            aberr = None
        else:
            aberr = torch.cat(aberrations_m).repeat_interleave(q, dim=0)  # (k * Q, 2, M)
        states = None
        if perturbations is not None and any(p is not None for p in perturbations):
            states = [p or self.sensor.network.perturbation for p in perturbations]
        elif self.bands > 1:
            states = [self.sensor.network.perturbation] * k
        parts = []
        for band in range(self.bands):
            bench = None
            if states is not None:
                seen = self.sensor.band_perturbation(band, states)
                # one bench state for the batch where all rows share it (one batched pass), else one per sample
                bench = seen[0] if all(p == seen[0] for p in seen) else [p for p in seen for _ in range(q)]
            parts.append(self.sensor.region_energies(pistons, aberr, bench))  # (k * Q, K), the band's light
        energies = torch.cat(parts, dim=-1)
        return energies.detach().cpu().numpy().astype(np.float64).reshape(k, q, -1)

    def brute_force_frame_energies(self, r0_m: np.ndarray, r1_m: np.ndarray, aberrations_m: list[torch.Tensor | None],
                                   perturbations: list[Perturbation | None] | None = None) -> np.ndarray:
        """Frame-averaged region energies ``(k, K)`` of residuals moving linearly from ``r0_m`` to
        ``r1_m`` ``(k,)``, by full propagation at ``BRUTE_FORCE_NODES`` Gauss-Legendre nodes."""
        x, w = np.polynomial.legendre.leggauss(BRUTE_FORCE_NODES)
        nodes = 0.5 * (r0_m + r1_m)[:, None] + 0.5 * (r1_m - r0_m)[:, None] * x[None, :]  # (k, Q) metres
        return np.einsum("q,nqk->nk", 0.5 * w, self.brute_force_energies(nodes, aberrations_m, perturbations))

    @torch.no_grad()
    def output_intensity(self, piston_m: float, aberrations_m: torch.Tensor | None,
                         perturbation: Perturbation | None = None) -> np.ndarray:
        """Output-plane intensity ``(n, n)`` on the network's output grid (fraction of the entering light
        per sample: per neuron in the point model, per ``1 / m^2`` of a neuron with physical pixels), of
        the sensor with ``perturbation`` (None: the design)."""
        field = self.sensor.output_field(torch.tensor([piston_m], dtype=torch.float64), aberrations_m, perturbation)
        return (field[0].abs() ** 2).cpu().numpy().astype(np.float64)

    def region_boxes(self) -> list[tuple[int, int, int, int]]:
        """``(y0, y1, x0, x1)`` bounding box of each region mask, in samples of the output grid."""
        boxes = []
        for mask in self.sensor.network.region_masks.cpu().numpy():
            ys, xs = np.nonzero(mask)
            boxes.append((int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1))
        return boxes


def _concatenate(responses: list[SensorResponse]) -> SensorResponse:
    """One numpy response of the bands' responses side by side (along the regions' axis)."""
    if len(responses) == 1:
        return responses[0]
    return SensorResponse(*(np.concatenate([getattr(r, k) for r in responses], axis=-1) for k in ("a", "b", "c")))


_FILE_CACHE: dict[tuple[str, int, int, TelescopeConfig], SensorModel] = {}
_OBJECT_CACHE: weakref.WeakKeyDictionary[object, SensorModel] = weakref.WeakKeyDictionary()


def clear_cache() -> None:
    """Forget every loaded sensor (the next environment reloads and recalibrates)."""
    _FILE_CACHE.clear()
    _OBJECT_CACHE.clear()


def get_sensor_model(sensor: SensorLike, expect_telescope: TelescopeConfig) -> SensorModel:
    """The :class:`SensorModel` of a sensor file (None: the shipped one), a trained network or
    a :class:`~odnn.sensor.PistonSensor`, checked against the expected telescope geometry.

    Raises:
        odnn.sensor_io.SensorFileError: A missing, corrupt or mismatched sensor file.
        ValueError: A network or sensor object built for another geometry or not two apertures.
    """
    if isinstance(sensor, (DiffractiveNetwork, PistonSensor)):
        network = sensor if isinstance(sensor, DiffractiveNetwork) else sensor.network
        if network.telescope != expect_telescope:
            raise ValueError(
                f"sensor was built for another telescope geometry ({network.telescope}) than the "
                f"environment's telescope ({expect_telescope}); pass telescope= matching the sensor, "
                "or a sensor trained for this geometry"
            )
        if sensor not in _OBJECT_CACHE:
            with torch.random.fork_rng(devices=[]):  # leave the caller's global torch state alone
                piston = sensor if isinstance(sensor, PistonSensor) else PistonSensor(sensor)
                _OBJECT_CACHE[sensor] = SensorModel(piston)
        return _OBJECT_CACHE[sensor]
    if sensor is not None and not isinstance(sensor, (str, os.PathLike)):
        raise TypeError(
            "sensor must be a sensor file path, an odnn DiffractiveNetwork, an odnn PistonSensor or "
            f"None (the shipped sensor), got {type(sensor).__name__}"
        )
    path = resolve_sensor(sensor)  # a path, a shipped sensor's name, or None: the default shipped sensor
    try:
        stat = path.stat()
    except OSError:
        raise SensorFileError(
            f"sensor file {path} does not exist; pass an existing file or train one with `piston train-odnn`"
        ) from None
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size, expect_telescope)
    if key not in _FILE_CACHE:
        # Building a network draws its (then overwritten) initial phases from torch's global
        # generator; fork it so that making an environment leaves global random state untouched.
        with torch.random.fork_rng(devices=[]):
            sensor = load_sensor(path, expect_telescope=expect_telescope)
            cache_key = {"sensor_sha256": read_sensor_file(path)["sha256"],
                         "telescope": dataclasses.asdict(sensor.network.telescope),
                         "network": dataclasses.asdict(sensor.network.config), "dtype": str(sensor.dtype),
                         "device": str(sensor.device)}
            _FILE_CACHE[key] = SensorModel(sensor, cache_key)
    return _FILE_CACHE[key]
