"""What :class:`~phasing_env.piston_env.PistonEnv` and :class:`~phasing_env.vector_env.PistonVectorEnv`
share: the loaded configuration, spaces, reset options and the plant record controllers read."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from odnn.sensor import SensorResponse

from .actuator import ActuatorConfig
from .config import NOISE_BLOCK_FRAMES, EnvConfig, photon_flux_value
from .disturbances import DisturbanceConfig, frame_parameters, resolve_scenario
from .kernel import SIGNAL_HIGH, PistonKernel
from .photodiodes import PhotodiodeConfig
from .sensor_model import SensorModel, get_sensor_model

#: Reset options understood by both environments.
RESET_OPTIONS = ("scenario", "photon_flux")


@dataclass(frozen=True)
class Setup:
    """A validated configuration and its loaded sensor."""

    config: EnvConfig
    model: SensorModel


def load(config: EnvConfig) -> Setup:
    """Load (or take from the cache) the sensor of ``config`` and check its sensor errors against it."""
    model = get_sensor_model(config.sensor, config.telescope)
    model.check_errors(config.sensor_errors)
    if model.bands == 1 and config.flux_split is not None:
        raise ValueError(f"flux_split = {config.flux_split!r} splits the light of a two-wavelength sensor, and this "
                         "one reads one band; remove flux_split, or pass sensor='dual'")
    model.check_scenario(config.scenario)
    return Setup(config, model)


def episode_flux(config: EnvConfig) -> float | None:
    """The photon flux the kernel starts an episode with: the configuration's, or None where each
    episode draws its own from ``photon_flux_range``."""
    return None if config.photon_flux_range is not None else config.photon_flux


def reset_overrides(setup: Setup, options: Mapping[str, Any] | None) -> tuple[DisturbanceConfig, float | None]:
    """Scenario and photon flux of the episodes a reset starts (options override the defaults;
    a flux of None: drawn per episode, :func:`episode_flux`)."""
    cfg = setup.config
    if options is None:
        return cfg.scenario, episode_flux(cfg)
    if not isinstance(options, Mapping):
        raise TypeError(f"options must be a dict or None, got {options!r} of type {type(options).__name__}; "
                        f"pass e.g. {{'scenario': 'static'}} (keys {list(RESET_OPTIONS)})")
    if not options:
        return cfg.scenario, episode_flux(cfg)
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(f"unknown reset options {unknown}: allowed {list(RESET_OPTIONS)}; remove the others")
    scenario = resolve_scenario(options["scenario"]) if "scenario" in options else cfg.scenario
    flux = photon_flux_value(options["photon_flux"]) if "photon_flux" in options else episode_flux(cfg)
    frame_parameters(scenario, cfg.frame_rate_hz, NOISE_BLOCK_FRAMES)  # before anything changes
    cfg.check_scenario(scenario)
    setup.model.check_scenario(scenario)
    return scenario, flux


def single_spaces(n_regions: int, observe_command: bool) -> tuple[spaces.Box, spaces.Box]:
    """Observation and action spaces of one environment."""
    low = np.zeros(n_regions + observe_command, dtype=np.float32)
    high = np.full(n_regions + observe_command, SIGNAL_HIGH, dtype=np.float32)
    if observe_command:
        low[-1], high[-1] = -1.0, 1.0
    return (spaces.Box(low, high, dtype=np.float32),
            spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32))


@dataclass(frozen=True)
class BandSpec:
    """One band of the photodiodes (a two-wavelength sensor has two, the design band first).

    Attributes:
        wavelength_m: The band's wavelength.
        calibration: Its nominal response, numpy ``(K,)`` arrays ``a, b, c`` with
            ``E_k = a_k + b_k cos(phi_b) + c_k sin(phi_b)`` in the band's own piston phase
            ``phi_b = 2 pi r / lambda_b``, as fractions of all the light entering the telescope (the
            band's share of it, :attr:`light_fraction`, included).
        phase_scale: ``phi_b / phi``, the band's piston phase per design-band phase
            (``lambda_design / lambda_b``).
        light_fraction: The band's share of the entering light (:attr:`EnvConfig.flux_split`).
        first_reading: Index of its first photodiode in the observation (its ``K`` follow).
    """

    wavelength_m: float
    calibration: SensorResponse
    phase_scale: float
    light_fraction: float
    first_reading: int


@dataclass(frozen=True)
class PlantSpec:
    """What a controller may know of the plant without measuring it: the hardware's data sheet
    and the sensor's nominal calibration (``env.unwrapped.plant``).

    Attributes:
        wavelength_m: Wavelength in metres (the sensor's).
        actuator: The actuator's config.
        photodiodes: The photodiodes' config.
        frame_rate_hz: Loop rate.
        photon_flux: Default photons per frame entering the network (a reset may override it; with
            a ``photon_flux_range``, the range's geometric mean).
        calibration: The sensor's nominal (aberration-free) calibration: numpy ``(K,)`` arrays
            ``a, b, c`` with ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)``, ``phi = 2 pi r / lambda``,
            as fractions of the light entering the telescope. The expected observation ``k`` is
            ``E_k(phi) + dark_signal`` (the readings are normalised by ``QE * photon_flux``).
        observe_command: Whether the previous action is the observation's last entry.
        scenario: The default disturbance (the simulator's setting: a controller that uses it is
            an oracle).
        region_gains: ``(K,)`` gains of the brightest-region decision, ``argmax_k g_k (e_k - dark)``:
            the sensor's photodiode gains (:attr:`odnn.regions.RegionLayout.gains`; ones for a sensor
            without them). The readings themselves are not weighted.
        bands: Every band the photodiodes read (:class:`BandSpec`): one for a one-band sensor (its
            ``calibration`` is :attr:`calibration`), two for a two-wavelength sensor, whose observation
            holds the design band's ``K`` readings, then the second band's ``K``, then the command.
            :attr:`calibration` and :attr:`region_gains` are the design band's (its light share
            included), so a one-band controller reads the first ``K`` readings unchanged.
    """

    wavelength_m: float
    actuator: ActuatorConfig
    photodiodes: PhotodiodeConfig
    frame_rate_hz: float
    photon_flux: float
    calibration: SensorResponse
    observe_command: bool
    scenario: DisturbanceConfig
    region_gains: np.ndarray
    bands: tuple[BandSpec, ...] = ()

    @property
    def n_readings(self) -> int:
        """Photodiodes read per frame: ``K`` per band."""
        return self.n_regions * max(len(self.bands), 1)

    @property
    def max_step_m(self) -> float:
        """Actuator increment of a full action (``|a| = 1``) per frame, metres."""
        return self.actuator.max_step_m

    @property
    def frame_period_s(self) -> float:
        """Duration of one frame, seconds."""
        return 1.0 / self.frame_rate_hz

    @property
    def latency_frames(self) -> int:
        """Frames between a command and the mirror starting to follow it."""
        return self.actuator.latency_frames

    @property
    def n_regions(self) -> int:
        """Number of photodiodes K of a band; the design band's are observation entries ``0 .. K-1``."""
        return self.calibration.a.shape[0]

    @property
    def command_index(self) -> int | None:
        """Index of the previous action in the observation (None when not observed)."""
        return self.n_readings if self.observe_command else None

    @functools.cached_property  # read by the controllers' measurement models every frame
    def dark_signal(self) -> float:
        """Dark electrons per frame in observation units (added to every expected reading), at the
        default ``photon_flux``; an episode whose flux a reset option overrides normalises by that
        flux instead."""
        pd = self.photodiodes
        return pd.dark_e_per_frame(self.frame_rate_hz) / max(pd.quantum_efficiency * self.photon_flux, 1.0)

    def observation_variance(self, expected_signal: np.ndarray, photon_flux: float | None = None) -> np.ndarray:
        """Variance of each photodiode reading (observation units) whose expected value is
        ``expected_signal`` (for a measurement model): shot noise, read noise, ADC rounding.

        Args:
            expected_signal: ``(..., K)`` expected normalised readings.
            photon_flux: Photons per frame (default: the environment's).
        """
        pd = self.photodiodes
        flux = self.photon_flux if photon_flux is None else photon_flux_value(photon_flux)
        norm = max(pd.quantum_efficiency * flux, 1.0)
        mean_e = np.asarray(expected_signal, dtype=np.float64) * norm
        return pd.signal_variance_e2(mean_e) / norm**2


def plant_spec(setup: Setup) -> PlantSpec:
    """The plant record of a loaded configuration."""
    cfg, model = setup.config, setup.model
    k = model.n_regions
    bands = []
    for b, (wavelength, fraction) in enumerate(zip(model.sensor.wavelengths_m, cfg.light_fractions(model.bands),
                                                   strict=True)):
        part = slice(b * k, (b + 1) * k)
        response = model.nominal if model.bands == 1 else SensorResponse(
            *(fraction * getattr(model.nominal, x)[part] for x in ("a", "b", "c")))
        bands.append(BandSpec(wavelength, response, float(model.band_phase_scale[b]), fraction, b * k))
    return PlantSpec(model.wavelength_m, cfg.actuator, cfg.photodiodes, cfg.frame_rate_hz, cfg.photon_flux,
                     bands[0].calibration, cfg.observe_command, cfg.scenario, model.region_gains, tuple(bands))


class PlantAttributes:
    """Read-only attributes of the plant for controllers (on ``env.unwrapped``): ``plant`` (the
    :class:`PlantSpec` record), ``config`` (the :class:`~phasing_env.config.EnvConfig`), the
    loaded ``sensor_model``, and the record's fields and properties by name (``wavelength_m``,
    ``max_step_m``, ``calibration``, ``dark_signal``, ``observation_variance``, ...)."""

    _setup: Setup
    plant: PlantSpec
    kernel: PistonKernel

    @property
    def config(self) -> EnvConfig:
        """The environment's configuration."""
        return self._setup.config

    @property
    def sensor_model(self) -> SensorModel:
        """The loaded sensor (torch), its nominal calibration and aberration pools."""
        return self._setup.model

    def __getattr__(self, name: str) -> Any:
        # Only reached for names not found otherwise: the plant record's fields and properties.
        if name in _PLANT_NAMES and "plant" in self.__dict__:
            return getattr(self.__dict__["plant"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


_PLANT_NAMES = frozenset({*PlantSpec.__dataclass_fields__, "max_step_m", "frame_period_s", "latency_frames",
                          "n_regions", "n_readings", "command_index", "dark_signal", "observation_variance"})


def make_kernel(setup: Setup, n: int) -> PistonKernel:
    """A kernel for ``n`` environments with placeholder generators (seeded at the first reset)."""
    return PistonKernel(n, setup.model, setup.config, [np.random.default_rng(0) for _ in range(n)])
