"""What :class:`~phasing_env.piston_env.PistonEnv` and :class:`~phasing_env.vector_env.PistonVectorEnv`
share: argument validation, spaces, reset options and the attributes controllers read."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from odnn.telescope import TelescopeConfig

from . import _validation as v
from .actuator import ActuatorConfig
from .disturbances import DisturbanceConfig, frame_parameters, resolve_scenario
from .kernel import NOISE_BLOCK_FRAMES, SIGNAL_HIGH, PistonKernel, Settings
from .photodiodes import PhotodiodeConfig
from .sensor_model import Calibration, SensorLike, SensorModel, get_sensor_model

#: Registered episode length: one second of a 1 kHz loop.
MAX_EPISODE_STEPS = 1000
#: Default scenario: every kind of disturbance at once.
DEFAULT_SCENARIO = "mixed"
#: Default photons per frame entering the network.
DEFAULT_PHOTON_FLUX = 1e5
#: Reset options understood by both environments.
RESET_OPTIONS = ("scenario", "photon_flux")


def _config(name: str, value: Any, cls: type) -> Any:
    """A config instance from an instance, a mapping of its fields, or None (defaults)."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        try:
            return cls(**value)
        except TypeError as exc:
            raise TypeError(f"{name}: {exc}; the fields of {cls.__name__} are "
                            f"{list(cls.__dataclass_fields__)}") from None
    raise TypeError(f"{name} must be a {cls.__name__}, a dict of its fields or None, got {type(value).__name__}")


def photon_flux_value(value: Any) -> float:
    """Validated photons per frame entering the network."""
    return v.non_negative("photon_flux", value, "photons per frame",
                          "pass the photons entering the network per frame (default 1e5; 0 for darkness)")


@dataclass(frozen=True)
class Setup:
    """Validated constructor arguments of either environment."""

    model: SensorModel
    settings: Settings
    scenario: DisturbanceConfig
    photon_flux: float
    telescope: TelescopeConfig


def build_setup(
    scenario: str | DisturbanceConfig,
    photon_flux: float,
    sensor: SensorLike,
    actuator: ActuatorConfig | Mapping | None,
    photodiodes: PhotodiodeConfig | Mapping | None,
    frame_rate_hz: float,
    brute_force: bool,
    observe_command: bool,
    aberration_rms_waves: float,
    aberration_pool_size: int,
    aberration_pool_seed: int,
    terminate_on_loss_of_lock: bool,
    telescope: TelescopeConfig | None,
) -> Setup:
    """Validate every argument (cheap checks first), then load the sensor."""
    scenario = resolve_scenario(scenario)
    photon_flux = photon_flux_value(photon_flux)
    actuator = _config("actuator", actuator, ActuatorConfig)
    photodiodes = _config("photodiodes", photodiodes, PhotodiodeConfig)
    frame_rate_hz = v.positive("frame_rate_hz", frame_rate_hz, "Hz", "pass the loop rate in hertz (default 1000)")
    for name, flag in (("brute_force", brute_force), ("observe_command", observe_command),
                       ("terminate_on_loss_of_lock", terminate_on_loss_of_lock)):
        if not isinstance(flag, bool):
            raise TypeError(f"{name} must be True or False, got {flag!r}")
    aberration_rms_waves = v.in_range("aberration_rms_waves", aberration_rms_waves, 0.0, 0.5, "waves",
                                      "pass the RMS Zernike aberration per sub-aperture (paper: 0.05)")
    aberration_pool_size = v.integer("aberration_pool_size", aberration_pool_size, 0, 100_000,
                                     "pass the number of calibrated realisations (0: fresh every reset)")
    aberration_pool_seed = v.integer("aberration_pool_seed", aberration_pool_seed, 0, 2**63 - 1,
                                     "pass a non-negative integer")
    telescope = telescope if telescope is not None else TelescopeConfig()
    if not isinstance(telescope, TelescopeConfig):
        raise TypeError(f"telescope must be an odnn TelescopeConfig or None, got {type(telescope).__name__}")
    frame_parameters(scenario, frame_rate_hz, NOISE_BLOCK_FRAMES)  # checks the scenario against the frame rate
    settings = Settings(actuator, photodiodes, frame_rate_hz, aberration_rms_waves, aberration_pool_size,
                        aberration_pool_seed, brute_force, observe_command, terminate_on_loss_of_lock)
    model = get_sensor_model(sensor, telescope)
    return Setup(model, settings, scenario, photon_flux, telescope)


def reset_overrides(setup: Setup, options: Mapping[str, Any] | None) -> tuple[DisturbanceConfig, float]:
    """Scenario and photon flux of the episodes a reset starts (options override the defaults)."""
    if options is None:
        return setup.scenario, setup.photon_flux
    if not isinstance(options, Mapping):
        raise TypeError(f"options must be a dict or None, got {options!r} of type {type(options).__name__}; "
                        f"pass e.g. {{'scenario': 'static'}} (keys {list(RESET_OPTIONS)})")
    if not options:
        return setup.scenario, setup.photon_flux
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(f"unknown reset options {unknown}: allowed {list(RESET_OPTIONS)}; remove the others")
    scenario = resolve_scenario(options["scenario"]) if "scenario" in options else setup.scenario
    flux = photon_flux_value(options["photon_flux"]) if "photon_flux" in options else setup.photon_flux
    frame_parameters(scenario, setup.settings.frame_rate_hz, NOISE_BLOCK_FRAMES)  # before anything changes
    return scenario, flux


def single_spaces(n_regions: int, observe_command: bool) -> tuple[spaces.Box, spaces.Box]:
    """Observation and action spaces of one environment."""
    low = np.zeros(n_regions + observe_command, dtype=np.float32)
    high = np.full(n_regions + observe_command, SIGNAL_HIGH, dtype=np.float32)
    if observe_command:
        low[-1], high[-1] = -1.0, 1.0
    return (spaces.Box(low, high, dtype=np.float32),
            spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32))


class PlantAttributes:
    """Read-only attributes of the plant for controllers (on ``env.unwrapped``).

    Attributes:
        wavelength_m: Wavelength in metres.
        max_step_m: Actuator increment of a full action (``|a| = 1``) per frame, metres.
        frame_rate_hz: Loop rate; ``frame_period_s`` is its inverse.
        latency_frames: Frames between a command and the mirror starting to follow it.
        photon_flux: Default photons per frame entering the network (a reset may override it;
            ``kernel.photon_flux`` holds each episode's).
        calibration: The sensor's nominal (aberration-free) calibration: numpy ``(K,)`` arrays
            ``a, b, c`` with ``E_k(phi) = a_k + b_k cos(phi) + c_k sin(phi)``, ``phi = 2 pi r / lambda``,
            as fractions of the light entering the telescope. The expected observation ``k`` is
            ``E_k(phi) + dark_signal`` (the readings are normalised by ``QE * photon_flux``).
        n_regions: Number of photodiodes K; observation entries ``0 .. K-1``.
        command_index: Index of the previous command in the observation (None when not observed).
    """

    _setup: Setup
    kernel: PistonKernel

    @property
    def wavelength_m(self) -> float:
        """Wavelength in metres (the sensor's)."""
        return self._setup.model.wavelength_m

    @property
    def actuator(self) -> ActuatorConfig:
        """The actuator's config."""
        return self._setup.settings.actuator

    @property
    def photodiodes(self) -> PhotodiodeConfig:
        """The photodiodes' config."""
        return self._setup.settings.photodiodes

    @property
    def scenario(self) -> DisturbanceConfig:
        """The default disturbance (a reset may override it)."""
        return self._setup.scenario

    @property
    def max_step_m(self) -> float:
        """Actuator increment of a full action per frame, metres."""
        return self._setup.settings.actuator.max_step_m

    @property
    def frame_rate_hz(self) -> float:
        """Loop rate, hertz."""
        return self._setup.settings.frame_rate_hz

    @property
    def frame_period_s(self) -> float:
        """Duration of one frame, seconds."""
        return 1.0 / self._setup.settings.frame_rate_hz

    @property
    def latency_frames(self) -> int:
        """Frames between a command and the mirror starting to follow it."""
        return self._setup.settings.actuator.latency_frames

    @property
    def photon_flux(self) -> float:
        """Default photons per frame entering the network."""
        return self._setup.photon_flux

    @property
    def calibration(self) -> Calibration:
        """Nominal (aberration-free) ``a, b, c`` of the sensor, numpy ``(K,)`` each."""
        return self._setup.model.nominal

    @property
    def sensor_model(self) -> SensorModel:
        """The loaded sensor (torch), its nominal calibration and aberration pools."""
        return self._setup.model

    @property
    def n_regions(self) -> int:
        """Number of photodiodes K."""
        return self._setup.model.n_regions

    @property
    def command_index(self) -> int | None:
        """Index of the previous action in the observation (None when not observed)."""
        return self._setup.model.n_regions if self._setup.settings.observe_command else None

    @property
    def dark_signal(self) -> float:
        """Dark electrons per frame in observation units (added to every expected reading), at the
        constructor's ``photon_flux``; an episode whose flux a reset option overrides normalises
        by that flux instead."""
        pd = self._setup.settings.photodiodes
        return pd.dark_e_per_frame(self.frame_rate_hz) / max(pd.quantum_efficiency * self._setup.photon_flux, 1.0)

    def observation_variance(self, expected_signal: np.ndarray, photon_flux: float | None = None) -> np.ndarray:
        """Variance of each photodiode reading (observation units) whose expected value is
        ``expected_signal`` (for a measurement model): shot noise, read noise, ADC rounding.

        Args:
            expected_signal: ``(..., K)`` expected normalised readings.
            photon_flux: Photons per frame (default: the environment's).
        """
        pd = self._setup.settings.photodiodes
        flux = self._setup.photon_flux if photon_flux is None else photon_flux_value(photon_flux)
        norm = max(pd.quantum_efficiency * flux, 1.0)
        mean_e = np.asarray(expected_signal, dtype=np.float64) * norm
        return pd.signal_variance_e2(mean_e) / norm**2


def make_kernel(setup: Setup, n: int) -> PistonKernel:
    """A kernel for ``n`` environments with placeholder generators (seeded at the first reset)."""
    return PistonKernel(n, setup.model, setup.settings, [np.random.default_rng(0) for _ in range(n)])

