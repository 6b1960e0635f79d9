"""The environment's configuration: every constructor argument of ``Piston-v0`` and its vector
twin, written once and validated once.

``gymnasium.make("Piston-v0", scenario="static", photon_flux=1e4)`` builds an :class:`EnvConfig`
from the keywords; ``PistonEnv(EnvConfig(...))`` and ``PistonVectorEnv(num_envs, config=...)``
take one directly, and :meth:`EnvConfig.replace` derives another.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from odnn.checks import config_from, require_bool, require_in_range, require_int, require_non_negative, require_positive
from odnn.telescope import TelescopeConfig

from .actuator import ActuatorConfig
from .disturbances import DisturbanceConfig, frame_parameters, resolve_scenario
from .photodiodes import PhotodiodeConfig
from .sensor_errors import SensorErrors
from .sensor_model import SensorLike

#: Registered episode length: one second of a 1 kHz loop.
MAX_EPISODE_STEPS = 1000
#: Default scenario: every kind of disturbance at once.
DEFAULT_SCENARIO = "mixed"
#: Default photons per frame entering the network.
DEFAULT_PHOTON_FLUX = 1e5
#: Fraction of the entering light a two-wavelength sensor sends to its design band (the rest to the second).
DEFAULT_FLUX_SPLIT = 0.5
#: Frames of noise and disturbance prepared ahead per environment (the kernel's block; the
#: turbulence model is checked against it).
NOISE_BLOCK_FRAMES = 64


def _sub_config(name: str, value: Any, cls: type) -> Any:
    """A config instance from an instance, a mapping of its fields, or None (defaults)."""
    return cls() if value is None else config_from(name, value, cls)


def photon_flux_value(value: Any) -> float:
    """Validated photons per frame entering the network."""
    return require_non_negative("photon_flux", value, "photons per frame",
                                "pass the photons entering the network per frame (default 1e5; 0 for darkness)")


def photon_flux_range_value(value: Any) -> tuple[float, float]:
    """Validated ``(low, high)`` photons per frame of :attr:`EnvConfig.photon_flux_range`."""
    fix = "pass (low, high) photons per frame, e.g. (1e3, 1e7)"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"photon_flux_range must be a (low, high) pair, got {value!r}; {fix}")
    low, high = (require_positive(f"photon_flux_range[{i}]", v, "photons per frame", fix) for i, v in enumerate(value))
    if low > high:
        raise ValueError(f"photon_flux_range must have low <= high, got {value!r}; {fix}")
    return (low, high)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a ``Piston-v0`` loop (validated at construction).

    Attributes:
        scenario: A preset name (``static``, ``drift``, ``vibration``, ``turbulence``, ``mixed``)
            or a :class:`~phasing_env.disturbances.DisturbanceConfig`; stored resolved.
        photon_flux: Photons per frame entering the network (>= 0; default 1e5, or the result of
            ``photon_rate_per_s``).
        sensor: A sensor file, a shipped sensor's name, a trained network or a
            :class:`~odnn.sensor.PistonSensor`; None: the shipped default.
        actuator: :class:`~phasing_env.actuator.ActuatorConfig` (or a dict of its fields, or None).
        photodiodes: :class:`~phasing_env.photodiodes.PhotodiodeConfig` (likewise).
        frame_rate_hz: Loop rate; the disturbances, dark current and lag scale with it.
        brute_force: Propagate the full field at four Gauss-Legendre nodes of every frame instead
            of the exact closed form (for checks).
        observe_command: Append the previous action to the observation.
        aberration_rms_waves: RMS Zernike aberration per sub-aperture of each episode.
        aberration_pool_size: Calibrated realisations the episodes draw from (0: a fresh one at
            every reset).
        aberration_pool_seed: Seed of the pool.
        terminate_on_loss_of_lock: End the episode when ``|r| > lambda / 2``.
        telescope: The telescope the sensor must be built for (None: the paper's).
        photon_rate_per_s: Alternatively, photons per second entering the network, as a star
            delivers them: the flux per frame is then ``photon_rate_per_s / frame_rate_hz``, so a
            faster loop gets fewer photons per frame (give one of the two; ``photon_flux`` holds the
            result).
        sensor_errors: The true sensor's hardware errors
            (:class:`~phasing_env.sensor_errors.SensorErrors`, a dict of its fields, or None: the
            design), fixed or drawn per realisation from ranges. The environment steps with the
            true sensor; controllers still read the design's calibration.
        photon_flux_range: Domain randomisation of the light: ``(low, high)`` photons per frame,
            each episode's flux drawn log-uniformly from its generator at reset. ``photon_flux`` then holds the
            geometric mean (the nominal flux of the plant's data sheet); give one of the three.
            A reset option ``photon_flux`` still fixes the flux of the episodes it starts.
        flux_split: For a two-wavelength sensor, the fraction of the entering light (``photon_flux``,
            all bands together) that reaches the design band's photodiodes, the rest reaching the
            second band's, in ``(0, 1)``; None: :data:`DEFAULT_FLUX_SPLIT` (half each: 1e5 photons per
            frame give 5e4 per band). A one-band sensor takes None only.
    """

    scenario: str | DisturbanceConfig = DEFAULT_SCENARIO
    photon_flux: float | None = None
    sensor: SensorLike = None
    actuator: ActuatorConfig | Mapping | None = None
    photodiodes: PhotodiodeConfig | Mapping | None = None
    frame_rate_hz: float = 1000.0
    brute_force: bool = False
    observe_command: bool = True
    aberration_rms_waves: float = 0.05
    aberration_pool_size: int = 8
    aberration_pool_seed: int = 0
    terminate_on_loss_of_lock: bool = False
    telescope: TelescopeConfig | None = field(default=None)
    photon_rate_per_s: float | None = None
    sensor_errors: SensorErrors | Mapping | None = None
    photon_flux_range: tuple[float, float] | None = None
    flux_split: float | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__  # frozen: normalise the fields once, here
        put(self, "scenario", resolve_scenario(self.scenario))
        put(self, "frame_rate_hz", require_positive("frame_rate_hz", self.frame_rate_hz, "Hz",
                                                    "pass the loop rate in hertz (default 1000)"))
        if self.photon_flux_range is not None:
            if self.photon_flux is not None or self.photon_rate_per_s is not None:
                raise ValueError(f"photon_flux_range must come alone, got photon_flux={self.photon_flux!r} and "
                                 f"photon_rate_per_s={self.photon_rate_per_s!r} with it; give one of the three")
            put(self, "photon_flux_range", photon_flux_range_value(self.photon_flux_range))
            low, high = self.photon_flux_range
            put(self, "photon_flux", math.sqrt(low * high))
        elif self.photon_rate_per_s is not None:
            if self.photon_flux is not None:
                raise ValueError(f"photon_flux and photon_rate_per_s must not both be given, got {self.photon_flux!r} "
                                 f"and {self.photon_rate_per_s!r}; give the flux per frame or the rate per second")
            rate = require_non_negative("photon_rate_per_s", self.photon_rate_per_s, "photons per second",
                                        "pass the photons entering the network per second")
            put(self, "photon_rate_per_s", rate)
            put(self, "photon_flux", rate / self.frame_rate_hz)
        else:
            put(self, "photon_flux", photon_flux_value(DEFAULT_PHOTON_FLUX if self.photon_flux is None
                                                       else self.photon_flux))
        put(self, "actuator", _sub_config("actuator", self.actuator, ActuatorConfig))
        put(self, "photodiodes", _sub_config("photodiodes", self.photodiodes, PhotodiodeConfig))
        for name in ("brute_force", "observe_command", "terminate_on_loss_of_lock"):
            require_bool(name, getattr(self, name))
        rms = require_in_range("aberration_rms_waves", self.aberration_rms_waves, 0.0, 0.5, "waves",
                               "pass the RMS Zernike aberration per sub-aperture (paper: 0.05)")
        put(self, "aberration_rms_waves", rms)
        size = require_int("aberration_pool_size", self.aberration_pool_size, 0, 100_000,
                           "pass the number of calibrated realisations (0: fresh every reset)")
        put(self, "aberration_pool_size", size)
        put(self, "aberration_pool_seed", require_int("aberration_pool_seed", self.aberration_pool_seed, 0,
                                                      2**63 - 1, "pass a non-negative integer"))
        telescope = self.telescope if self.telescope is not None else TelescopeConfig()
        if not isinstance(telescope, TelescopeConfig):
            raise TypeError(f"telescope must be an odnn TelescopeConfig or None, got {type(telescope).__name__}")
        put(self, "telescope", telescope)
        put(self, "sensor_errors", SensorErrors.coerce(self.sensor_errors))
        if self.flux_split is not None:
            put(self, "flux_split", require_in_range(
                "flux_split", self.flux_split, 0.0, 1.0, "", "pass the design band's fraction of the light, e.g. 0.5 "
                "(a two-wavelength sensor), or None", low_open=True, high_open=True))
        frame_parameters(self.scenario, self.frame_rate_hz, NOISE_BLOCK_FRAMES)  # scenario against the frame rate
        self.check_scenario(self.scenario)

    def light_fractions(self, bands: int) -> tuple[float, ...]:
        """Each band's share of the entering light for a sensor reading ``bands`` bands (one: all of it;
        two: ``flux_split`` and the rest, :data:`DEFAULT_FLUX_SPLIT` when None)."""
        if bands == 1:
            return (1.0,)
        split = DEFAULT_FLUX_SPLIT if self.flux_split is None else self.flux_split
        return (split, 1.0 - split)

    def check_scenario(self, scenario: DisturbanceConfig) -> None:
        """Raise ``ValueError`` for a scenario this environment cannot run: image motion without a
        calibrated pool (a fresh realisation per episode would cost ``2 Q`` network passes at
        every reset)."""
        fresh = self.aberration_rms_waves > 0 or (self.sensor_errors is not None and self.sensor_errors.is_random)
        if scenario.image_motion is not None and self.aberration_pool_size == 0 and fresh:
            raise ValueError("image_motion needs a calibrated aberration pool, got aberration_pool_size=0; pass "
                             "aberration_pool_size >= 1 (its image-motion tables are computed once per process)")

    @classmethod
    def from_kwargs(cls, config: EnvConfig | None, kwargs: Mapping[str, Any]) -> EnvConfig:
        """``config`` (default: the defaults) with the fields in ``kwargs`` replaced; an unknown
        keyword raises ``TypeError`` naming the fields."""
        if config is not None and not isinstance(config, EnvConfig):
            raise TypeError(f"config must be an EnvConfig or None, got {type(config).__name__}; pass the fields as "
                            "keywords or EnvConfig(**fields)")
        unknown = sorted(set(kwargs) - set(cls.__dataclass_fields__))
        if unknown:
            raise TypeError(f"unknown environment arguments {unknown}: the fields are "
                            f"{list(cls.__dataclass_fields__)}")
        if config is None:
            return cls(**kwargs)
        return config.replace(**kwargs) if kwargs else config

    def replace(self, **changes: Any) -> EnvConfig:
        """A copy with ``changes`` applied (validated again). A configuration given as a photon rate
        keeps its rate (the flux per frame follows a new frame rate) unless ``changes`` names
        ``photon_flux``, which then replaces the rate; a flux range is replaced by a flux or a rate
        in ``changes``, and replaces them."""
        if self.photon_flux_range is not None and "photon_flux_range" not in changes:
            if "photon_flux" in changes or "photon_rate_per_s" in changes:
                changes["photon_flux_range"] = None
            else:
                changes["photon_flux"] = None
        elif changes.get("photon_flux_range") is not None:
            changes.setdefault("photon_flux", None)
            changes.setdefault("photon_rate_per_s", None)
            return dataclasses.replace(self, **changes)
        if self.photon_rate_per_s is not None and "photon_rate_per_s" not in changes:
            if "photon_flux" in changes:
                changes["photon_rate_per_s"] = None
            else:
                changes["photon_flux"] = None
        elif "photon_rate_per_s" in changes and "photon_flux" not in changes:
            changes["photon_flux"] = None
        return dataclasses.replace(self, **changes)
