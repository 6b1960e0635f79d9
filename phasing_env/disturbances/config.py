"""Disturbances of the differential piston: static offset, random-walk drift, vibration lines and
atmospheric differential piston, and their sums, as named presets.

The disturbance ``d(t)`` is the differential piston (metres of optical path) that the actuator
must cancel; the plant's residual is ``d - actuator position``. It is a sum of independent parts,
sampled at the end of every frame of period ``T = 1 / frame_rate_hz``:

* static: ``s ~ U(-static_offset_range_m, +static_offset_range_m)`` drawn at reset, then constant;
* drift: a random walk starting at ``U(-drift_start_range_m, +drift_start_range_m)`` whose step per
  frame is normal with RMS ``drift_rate_m_per_sqrt_s * sqrt(T)`` (a diffusion, so the drift does
  not depend on the frame rate chosen);
* vibration: ``sum_j A_j sin(2 pi f_j t + phi_j)`` with phases ``phi_j ~ U(0, 2 pi)`` at reset; a
  line may wander (a reaction wheel's speed is not constant): its frequency is ``f_j (1 + delta(t))``
  with ``delta`` a stationary Ornstein-Uhlenbeck process of RMS ``vibration_wander_fraction[j]``,
  shared by the lines of one ``vibration_wander_group`` (a wheel's harmonics);
* events: piston steps (a normal jump that stays), gusts (a raised-cosine excursion of random sign)
  and flux drop-outs (the light of both sub-apertures, a cloud, or of the second, a blocked
  sub-aperture, dimmed to ``dropout_transmission`` for ``dropout_duration_s``), each started in a
  frame with probability ``rate / frame_rate_hz``;
* seeing: the differential piston of a frozen-flow von Karman layer from its physical parameters
  (:mod:`~phasing_env.disturbances.seeing`: the theory of Conan, Rousset & Madec and an exact
  synthesis of it);
* turbulence: stationary Gaussian noise of RMS ``turbulence_rms_m`` through a critically damped
  second-order low-pass filter (two equal real poles). Its power spectrum is
  ``S(f) ∝ 1 / (1 + (f / f_c)^2)^2``, flat below the corner ``f_c = 1 / (2 pi tau_f)`` and falling
  as ``f^-4`` above it, and its autocorrelation is ``(1 + |t| / tau_f) exp(-|t| / tau_f)``. The
  coherence time ``tau_c`` is defined as the lag where the autocorrelation falls to ``1/e``, so
  ``tau_f = tau_c / 2.1462``. Kolmogorov turbulence gives a two-aperture differential piston whose
  spectrum falls between ``f^-8/3`` and ``f^-17/3`` at high frequency (Conan, Rousset & Madec,
  JOSA A 12, 1559 (1995)); ``f^-4`` sits between the two, and keeps frame-to-frame steps small.
  (The classic ``D(tau_0) = 1 rad^2`` definition does not apply: at 0.1 waves RMS the structure
  function never reaches 1 rad^2.) The discrete filter is exact: its stationary RMS is exactly
  ``turbulence_rms_m`` at any frame rate.

Presets (a 1 kHz loop, in waves of the paper's 600 nm; stored in metres):

=============  ==============================================================  ====================
preset         definition                                                      open-loop RMS
=============  ==============================================================  ====================
``static``     offset uniform in +-0.4 waves, then nothing moves                0.2309 waves (138.6 nm)
``drift``      walk of 0.005 waves RMS per frame from U(+-0.2 waves)            0.1607 waves (96.4 nm)
``vibration``  0.05 waves at 17 Hz + 0.02 waves at 53 Hz, random phases         0.0381 waves (22.8 nm)
``turbulence`` 0.1 waves RMS, coherence time 50 ms                              0.1000 waves (60.0 nm)
``mixed``      half the drift (rate and start), the vibration, half the         0.1020 waves (61.2 nm)
               turbulence (0.05 waves RMS, 50 ms)
``seeing``     von Karman layer: r0 = 0.10 m at 500 nm, 10 m/s along the        0.0820 waves (49.2 nm)
               baseline, L0 = 25 m, the paper's 20 mm baseline and 10 mm
               sub-apertures; 1/e time 4.29 ms
``space``      a reaction wheel (0.02, 0.01, 0.005 waves at 37, 74, 111 Hz,         0.0650 waves (39.0 nm)
               wandering together by 3 % RMS), a cryocooler (0.015, 0.006 waves
               at 45, 90 Hz, 0.5 %), wander time 0.5 s; thermal drift of
               0.001 waves RMS per frame from U(+-0.1 waves)
=============  ==============================================================  ====================

The open-loop RMS is the root of the expected mean square of ``d`` over an episode of 1000
frames at 1 kHz (the registered episode length), from :meth:`DisturbanceConfig.open_loop_rms_m`;
only the drift's depends on the episode length (its variance grows linearly in time).

How they are sampled lives in :mod:`phasing_env.disturbances.state`, one state object per kind.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from odnn.checks import config_from, require_bool, require_in_range, require_int, require_positive, require_real_tuple
from odnn.telescope import TelescopeConfig

from .image_motion import ImageMotionConfig, ImageMotionParameters, image_motion_parameters
from .seeing import SeeingConfig, SeeingModel, r0_scale, seeing_model, seeing_statistics

#: Lines advancing more than this phase per frame (an eighth of a cycle: above 125 Hz at 1 kHz) are
#: integrated within the frame (``phasing_env.exposure``); slower ones move almost linearly over a
#: frame (the linear path misses a line by at most ``A (2 pi f T)^2 / 8``: 8 % of its amplitude here).
FAST_LINE_RAD_PER_FRAME = math.pi / 4

#: The paper's wavelength; the presets are specified in waves of it and stored in metres.
PAPER_WAVELENGTH_M: float = TelescopeConfig.wavelength_m
#: Frame rate at which the presets' per-frame drift is stated (1 kHz).
PRESET_FRAME_RATE_HZ: float = 1000.0
#: Autocorrelation ``(1 + s) exp(-s)`` of the critically damped filter equals ``1/e`` at this ``s``.
ONE_OVER_E_LAG = 2.146193220620583
#: Largest exponent ``rows * T / tau_f`` the closed-form block recursion accepts (``exp(600)`` < 1e261).
_MAX_BLOCK_EXPONENT = 600.0
#: Largest size of any part of a disturbance (1 mm, about 1700 waves, a hundred times the default
#: actuator stroke): a sanity bound that catches unit mistakes (a size given in nm or um as metres
#: is far beyond it), not a limit of the arithmetic.
MAX_DISTURBANCE_M: float = 1e-3


#: Parameters that ``DisturbanceConfig.ranges`` may draw per episode.
RANGE_FIELDS = ("drift_rate_m_per_sqrt_s", "drift_start_range_m", "dropout_rate_hz", "dropout_transmission",
                "gust_amplitude_m", "gust_rate_hz", "seeing_r0_m", "static_offset_range_m", "step_rate_hz",
                "step_rms_m", "turbulence_coherence_time_s", "turbulence_rms_m", "vibration_amplitude_scale",
                "vibration_frequency_scale")


@dataclass(frozen=True)
class DisturbanceConfig:
    """A differential-piston disturbance: the sum of the parts whose sizes are non-zero.

    Attributes:
        static_offset_range_m: Half-width of the uniform static offset drawn at reset, metres.
        drift_start_range_m: Half-width of the uniform starting point of the random walk, metres.
        drift_rate_m_per_sqrt_s: Random-walk diffusion, metres per sqrt(second): the RMS step
            per frame is this times ``sqrt(1 / frame_rate_hz)``.
        vibration_amplitudes_m: Peak amplitude of each vibration line, metres.
        vibration_frequencies_hz: Frequency of each vibration line, hertz (same length).
        turbulence_rms_m: RMS of the atmospheric differential piston, metres (0 switches it off).
        turbulence_coherence_time_s: Lag at which its autocorrelation falls to ``1/e``, seconds.
        allow_aliasing: Accept vibration lines at or above the loop's Nyquist frequency (half the
            frame rate), which the frames sample at an alias (a 1010 Hz line at 1 kHz shows at
            10 Hz); False (default) refuses them when the environment is built.
        vibration_wander_fraction: Per line, the RMS of its frequency's relative wander (0: a fixed
            line; empty: all fixed): a reaction wheel's speed drifts, so its line wanders as
            ``f_j (1 + delta(t))`` with ``delta`` a stationary Ornstein-Uhlenbeck process.
        vibration_wander_group: Per line, the wander process it follows (lines of one group share
            ``delta``, so a wheel's harmonics stay harmonics; empty: every line its own). Lines of a
            group must have the same wander fraction.
        vibration_wander_time_s: Correlation time of the wander (the OU process's 1/e time).
        step_rate_hz: Mean rate of sudden piston steps (a segment or a delay line slipping), per
            second; each frame has the probability ``step_rate_hz / frame_rate_hz`` of one.
        step_rms_m: RMS of a step's size (normal; a step stays until the loop corrects it).
        gust_rate_hz: Mean rate of wind gusts, per second (each frame's probability as above).
        gust_amplitude_m: Peak of a gust's piston excursion (a raised cosine, random sign).
        gust_duration_s: Duration of a gust.
        dropout_rate_hz: Mean rate of flux drop-outs, per second (each frame's probability as above).
        dropout_duration_s: Duration of a drop-out.
        dropout_transmission: Fraction of the light left during a drop-out (0: total, 0.5: half).
        dropout_aperture: ``"both"`` (a cloud: all the light dims, the fringe keeps its contrast)
            or ``"one"`` (the second sub-aperture blocked: its light and the fringe fade).
        ranges: Parameters drawn anew for every episode (domain randomisation): a mapping (or
            pairs) from a name of :data:`RANGE_FIELDS` to ``(low, high)``, drawn uniformly from the
            episode's generator; the field itself keeps the nominal value (what
            :meth:`open_loop_rms_m` and the oracle controllers read). ``vibration_amplitude_scale``
            and ``vibration_frequency_scale`` multiply every line; ``seeing_r0_m`` replaces the
            seeing's Fried parameter.
        seeing: Atmospheric differential piston from physical parameters
            (:class:`~phasing_env.disturbances.seeing.SeeingConfig`, a dict of its fields, or None):
            a frozen-flow von Karman layer, synthesised exactly from its theory. It replaces the
            generic ``turbulence`` (give one of the two).
        image_motion: Common and differential tip/tilt of the sub-apertures' images
            (:class:`~phasing_env.disturbances.image_motion.ImageMotionConfig`, a dict of its fields,
            or None: still images). It moves the light on the sensor, not the piston.

    Every size, and the drift rate, lies in ``[0, MAX_DISTURBANCE_M]`` (1 mm).
    """

    static_offset_range_m: float = 0.0
    drift_start_range_m: float = 0.0
    drift_rate_m_per_sqrt_s: float = 0.0
    vibration_amplitudes_m: tuple[float, ...] = field(default=())
    vibration_frequencies_hz: tuple[float, ...] = field(default=())
    turbulence_rms_m: float = 0.0
    turbulence_coherence_time_s: float = 0.05
    allow_aliasing: bool = False
    vibration_wander_fraction: tuple[float, ...] = field(default=())
    vibration_wander_group: tuple[int, ...] = field(default=())
    vibration_wander_time_s: float = 1.0
    step_rate_hz: float = 0.0
    step_rms_m: float = 0.0
    gust_rate_hz: float = 0.0
    gust_amplitude_m: float = 0.0
    gust_duration_s: float = 0.05
    dropout_rate_hz: float = 0.0
    dropout_duration_s: float = 0.02
    dropout_transmission: float = 0.0
    dropout_aperture: str = "both"
    ranges: Mapping[str, tuple[float, float]] | tuple = ()
    seeing: SeeingConfig | Mapping | None = None
    image_motion: ImageMotionConfig | Mapping | None = None

    def __post_init__(self) -> None:
        big = MAX_DISTURBANCE_M
        require_in_range("static_offset_range_m", self.static_offset_range_m, 0.0, big, "m",
                         "pass the half-width of the offset in metres (0 for none)")
        require_in_range("drift_start_range_m", self.drift_start_range_m, 0.0, big, "m",
                         "pass the half-width of the walk's start in metres (0 for none)")
        require_in_range("drift_rate_m_per_sqrt_s", self.drift_rate_m_per_sqrt_s, 0.0, big, "m/sqrt(s)",
                         "pass the walk's diffusion rate (0 for no drift)")
        amps = require_real_tuple("vibration_amplitudes_m", self.vibration_amplitudes_m)
        freqs = require_real_tuple("vibration_frequencies_hz", self.vibration_frequencies_hz)
        object.__setattr__(self, "vibration_amplitudes_m", amps)
        object.__setattr__(self, "vibration_frequencies_hz", freqs)
        if len(amps) != len(freqs):
            raise ValueError(
                f"vibration_amplitudes_m has {len(amps)} entries but vibration_frequencies_hz has "
                f"{len(freqs)}; give one frequency per vibration line"
            )
        for i, a in enumerate(amps):
            require_in_range(f"vibration_amplitudes_m[{i}]", a, 0.0, big, "m", "pass a peak amplitude in metres")
        for i, f in enumerate(freqs):
            require_positive(f"vibration_frequencies_hz[{i}]", f, "Hz", "pass a frequency in hertz")
        require_in_range("turbulence_rms_m", self.turbulence_rms_m, 0.0, big, "m", "pass an RMS in metres (0 for none)")
        require_positive("turbulence_coherence_time_s", self.turbulence_coherence_time_s, "s",
                         "pass the 1/e decorrelation time in seconds (the presets use 0.05)")
        require_bool("allow_aliasing", self.allow_aliasing)
        wander = require_real_tuple("vibration_wander_fraction", self.vibration_wander_fraction) or (0.0,) * len(amps)
        groups = tuple(self.vibration_wander_group) or tuple(range(len(amps)))
        for name, value in (("vibration_wander_fraction", wander), ("vibration_wander_group", groups)):
            if len(value) != len(amps):
                raise ValueError(f"{name} has {len(value)} entries but there are {len(amps)} vibration lines; give "
                                 "one per line, or () for the default")
        for i, (frac, g) in enumerate(zip(wander, groups, strict=True)):
            require_in_range(f"vibration_wander_fraction[{i}]", frac, 0.0, 0.5, "",
                             "pass the RMS relative frequency wander (0.03: 3 %)")
            require_int(f"vibration_wander_group[{i}]", g, 0, len(amps) - 1, "name a line index as the group")
            lead = groups.index(g)
            if wander[lead] != frac:
                raise ValueError(f"vibration_wander_fraction[{i}] must equal that of line {lead} of its wander group "
                                 f"{g} ({wander[lead]!r}), got {frac!r}; the lines of a group share one wander")
        object.__setattr__(self, "vibration_wander_fraction", wander)
        object.__setattr__(self, "vibration_wander_group", groups)
        require_positive("vibration_wander_time_s", self.vibration_wander_time_s, "s",
                         "pass the wander's correlation time in seconds")
        for name in ("step_rate_hz", "gust_rate_hz", "dropout_rate_hz"):
            require_in_range(name, getattr(self, name), 0.0, 1e6, "per second", "pass a mean rate (0 for none)")
        require_in_range("step_rms_m", self.step_rms_m, 0.0, big, "m", "pass the RMS step size in metres")
        require_in_range("gust_amplitude_m", self.gust_amplitude_m, 0.0, big, "m", "pass the gust's peak in metres")
        for name in ("gust_duration_s", "dropout_duration_s"):
            require_positive(name, getattr(self, name), "s", "pass a duration in seconds")
        require_in_range("dropout_transmission", self.dropout_transmission, 0.0, 1.0, "",
                         "pass the fraction of light left (0: total drop-out)")
        if self.dropout_aperture not in ("both", "one"):
            raise ValueError(f"dropout_aperture must be 'both' (a cloud) or 'one' (a blocked sub-aperture), got "
                             f"{self.dropout_aperture!r}; pick one of the two")
        seeing = config_from("seeing", self.seeing, SeeingConfig)
        object.__setattr__(self, "seeing", seeing)
        object.__setattr__(self, "image_motion", config_from("image_motion", self.image_motion, ImageMotionConfig))
        if seeing is not None and self.turbulence_rms_m > 0:
            raise ValueError(f"turbulence_rms_m must be 0 when seeing is given, got {self.turbulence_rms_m!r}; "
                             "both describe the atmosphere's differential piston: keep one")
        self._set_ranges()

    def _set_ranges(self) -> None:
        items = self.ranges.items() if isinstance(self.ranges, Mapping) else self.ranges
        ranges = []
        for item in items:
            if not isinstance(item, (tuple, list)) or len(item) != 2:
                raise ValueError(f"ranges must map names to (low, high) pairs, got the entry {item!r}; pass e.g. "
                                 "{'turbulence_rms_m': (1e-8, 6e-8)}")
            name, bounds = item
            if name not in RANGE_FIELDS:
                raise ValueError(f"ranges names must be in {list(RANGE_FIELDS)}, got {name!r}; check the spelling")
            if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
                raise ValueError(f"ranges[{name!r}] must be a (low, high) pair, got {bounds!r}")
            low, high = require_real_tuple(f"ranges[{name!r}]", bounds)
            if low > high:
                raise ValueError(f"ranges[{name!r}] must have low <= high, got {bounds!r}; write ({high}, {low})")
            ranges.append((name, (low, high)))
        ranges.sort()
        names = [n for n, _ in ranges]
        if len(set(names)) != len(names):
            raise ValueError(f"ranges must name each parameter once, got {names}; merge the repeated ones")
        if "seeing_r0_m" in names and self.seeing is None:
            raise ValueError("ranges['seeing_r0_m'] must come with seeing=, got seeing=None; give the seeing whose "
                             "r0 is drawn")
        object.__setattr__(self, "ranges", tuple(ranges))
        for end in (0, 1):  # both ends must be valid configurations
            self.drawn([end] * len(ranges))

    def drawn(self, uniforms: list[float] | np.ndarray) -> DisturbanceConfig:
        """The episode's configuration for ``uniforms`` in [0, 1), one per entry of :attr:`ranges`
        (sorted by name); without ranges, the configuration itself."""
        if not self.ranges:
            return self
        changes: dict[str, object] = {"ranges": ()}
        for (name, (low, high)), u in zip(self.ranges, uniforms, strict=True):
            value = low + (high - low) * float(u)
            if name == "vibration_amplitude_scale":
                changes["vibration_amplitudes_m"] = tuple(a * value for a in self.vibration_amplitudes_m)
            elif name == "vibration_frequency_scale":
                changes["vibration_frequencies_hz"] = tuple(f * value for f in self.vibration_frequencies_hz)
            elif name == "seeing_r0_m":
                changes["seeing"] = dataclasses.replace(self.seeing, r0_m=value)
            else:
                changes[name] = value
        try:
            return dataclasses.replace(self, **changes)
        except ValueError as exc:
            raise ValueError(f"ranges: a draw is invalid: {exc}") from None

    def scaled(self, factor: float) -> DisturbanceConfig:
        """This disturbance with every size multiplied by ``factor`` (> 0): the static offset, the
        walk's start and rate, the lines' amplitudes, the turbulence's RMS, the steps and gusts, and
        the ranges of those sizes; the seeing's Fried parameter (and its range) becomes
        ``r0 factor^(-6/5)``, since its piston RMS goes as ``r0^(-5/6)``. So every part's RMS, and
        :meth:`open_loop_rms_m`, scale by ``factor``. Frequencies, time scales, event rates,
        drop-outs and image motion are kept."""
        f = require_positive("factor", factor, "", "pass the factor on the disturbance's sizes, e.g. 2.0")
        if f == 1.0:
            return self
        sizes = ("static_offset_range_m", "drift_start_range_m", "drift_rate_m_per_sqrt_s", "turbulence_rms_m",
                 "step_rms_m", "gust_amplitude_m")
        r0 = f ** (-6 / 5)
        changes: dict[str, object] = {k: getattr(self, k) * f for k in sizes}
        changes["vibration_amplitudes_m"] = tuple(a * f for a in self.vibration_amplitudes_m)
        if self.seeing is not None:
            changes["seeing"] = dataclasses.replace(self.seeing, r0_m=self.seeing.r0_m * r0)
        by = {**dict.fromkeys(sizes, f), "seeing_r0_m": r0}
        changes["ranges"] = tuple((name, (low * by.get(name, 1.0), high * by.get(name, 1.0)))
                                  for name, (low, high) in self.ranges)
        try:
            return dataclasses.replace(self, **changes)
        except ValueError as exc:
            raise ValueError(f"scaled({factor!r}): {exc}") from None

    @property
    def has_events(self) -> bool:
        """Whether steps, gusts or drop-outs can happen."""
        return ((self.step_rate_hz > 0 and self.step_rms_m > 0) or (self.gust_rate_hz > 0 and self.gust_amplitude_m > 0)
                or (self.dropout_rate_hz > 0 and self.dropout_transmission < 1))

    @property
    def n_lines(self) -> int:
        """Number of vibration lines."""
        return len(self.vibration_amplitudes_m)

    def open_loop_rms_m(self, n_frames: int = 1000, frame_rate_hz: float = PRESET_FRAME_RATE_HZ) -> float:
        """Root of the expected mean square of the disturbance over frames ``0 .. n_frames - 1``.

        The parts are independent and zero-mean, so their variances add: ``s^2 / 3`` (static),
        ``w^2 / 3 + sigma^2 (n_frames - 1) / 2`` (walk from ``U(+-w)`` with per-frame step
        ``sigma``), ``sum A_j^2 / 2`` (vibration), ``turbulence_rms_m^2`` and the seeing's
        variance (:func:`~phasing_env.disturbances.seeing.seeing_statistics`; both stationary).
        """
        n_frames = require_int("n_frames", n_frames, 1, 10**12, "pass the episode length in frames")
        frame_rate_hz = require_positive("frame_rate_hz", frame_rate_hz, "Hz", "pass the loop rate")
        step = self.drift_rate_m_per_sqrt_s / math.sqrt(frame_rate_hz)
        var = (self.static_offset_range_m**2 / 3 + self.drift_start_range_m**2 / 3
               + step**2 * (n_frames - 1) / 2
               + sum(a * a / 2 for a in self.vibration_amplitudes_m)
               + self.turbulence_rms_m**2
               + (seeing_statistics(self.seeing)[0] ** 2 if self.seeing is not None else 0.0))
        return math.sqrt(var)


def _waves(x: float) -> float:
    return x * PAPER_WAVELENGTH_M


def _drift_rate(step_waves_per_frame: float) -> float:
    """Diffusion rate giving ``step_waves_per_frame`` RMS per frame at the preset 1 kHz."""
    return _waves(step_waves_per_frame) * math.sqrt(PRESET_FRAME_RATE_HZ)


#: The named scenarios (see the module docstring for their open-loop RMS).
PRESETS: MappingProxyType[str, DisturbanceConfig] = MappingProxyType({
    "static": DisturbanceConfig(static_offset_range_m=_waves(0.4)),
    "drift": DisturbanceConfig(drift_start_range_m=_waves(0.2), drift_rate_m_per_sqrt_s=_drift_rate(0.005)),
    "vibration": DisturbanceConfig(vibration_amplitudes_m=(_waves(0.05), _waves(0.02)),
                                   vibration_frequencies_hz=(17.0, 53.0)),
    "turbulence": DisturbanceConfig(turbulence_rms_m=_waves(0.1), turbulence_coherence_time_s=0.05),
    "mixed": DisturbanceConfig(drift_start_range_m=_waves(0.1), drift_rate_m_per_sqrt_s=_drift_rate(0.0025),
                               vibration_amplitudes_m=(_waves(0.05), _waves(0.02)),
                               vibration_frequencies_hz=(17.0, 53.0),
                               turbulence_rms_m=_waves(0.05), turbulence_coherence_time_s=0.05),
    "seeing": DisturbanceConfig(seeing=SeeingConfig()),
    "space": DisturbanceConfig(
        drift_start_range_m=_waves(0.1), drift_rate_m_per_sqrt_s=_drift_rate(0.001),
        vibration_amplitudes_m=(_waves(0.02), _waves(0.01), _waves(0.005), _waves(0.015), _waves(0.006)),
        vibration_frequencies_hz=(37.0, 74.0, 111.0, 45.0, 90.0),
        vibration_wander_fraction=(0.03, 0.03, 0.03, 0.005, 0.005), vibration_wander_group=(0, 0, 0, 3, 3),
        vibration_wander_time_s=0.5),
})


#: Name of :data:`COARSE` as a scenario.
COARSE_NAME = "coarse"

#: Beyond one wave, for a two-wavelength sensor: a static piston uniform in +-3 um (+-5 waves at 600 nm, a
#: sparse aperture just after coarse alignment) plus the ``drift`` preset's walk (0.005 waves RMS per frame
#: from U(+-0.2 waves)); open-loop RMS 1.74 um. ``scenario="coarse"``. Not among :data:`PRESETS`, which
#: stay inside the one-wave range a one-band sensor reads (and which comparisons run by default): a
#: one-band sensor locks on whatever fringe is nearest.
COARSE = DisturbanceConfig(static_offset_range_m=3e-6, drift_start_range_m=_waves(0.2),
                           drift_rate_m_per_sqrt_s=_drift_rate(0.005))

#: Name of :data:`RANDOMISED` as a scenario.
RANDOMISED_NAME = "randomised"

#: Domain randomisation over the presets: every part of them at once, each size drawn per episode
#: from zero to about the largest preset's, the two vibration lines scaled to anywhere in 5-200 Hz
#: (20 and 60 Hz nominal, x 0.25-3.3), the atmospheric piston's 1/e time from 4 ms (the seeing
#: preset's) to 0.1 s (the seeing's von Karman layer itself is not drawn: at 1 kHz its statistics are
#: within the generic turbulence's range). ``scenario="randomised"``; what ``piston train-rl``
#: trains on by default and held-out seeds of it test on. Not a preset: its nominal fields (what an
#: oracle controller would read) describe no episode.
RANDOMISED = DisturbanceConfig(
    static_offset_range_m=_waves(0.4), drift_start_range_m=_waves(0.2), drift_rate_m_per_sqrt_s=_drift_rate(0.005),
    vibration_amplitudes_m=(_waves(0.05), _waves(0.02)), vibration_frequencies_hz=(20.0, 60.0),
    turbulence_rms_m=_waves(0.1), turbulence_coherence_time_s=0.05,
    ranges={
        "static_offset_range_m": (0.0, _waves(0.4)),
        "drift_start_range_m": (0.0, _waves(0.2)),
        "drift_rate_m_per_sqrt_s": (0.0, _drift_rate(0.006)),
        "vibration_amplitude_scale": (0.0, 1.5),
        "vibration_frequency_scale": (0.25, 3.3),
        "turbulence_rms_m": (0.0, _waves(0.1)),
        "turbulence_coherence_time_s": (0.004, 0.1),
    },
)


def resolve_scenario(scenario: str | DisturbanceConfig) -> DisturbanceConfig:
    """A preset by name, :data:`RANDOMISED` for ``"randomised"``, :data:`COARSE` for ``"coarse"``, or the
    given config."""
    if isinstance(scenario, DisturbanceConfig):
        return scenario
    if isinstance(scenario, str):
        if scenario == RANDOMISED_NAME:
            return RANDOMISED
        if scenario == COARSE_NAME:
            return COARSE
        if scenario not in PRESETS:
            raise ValueError(
                f"scenario = {scenario!r} is not a preset: allowed {sorted(PRESETS)}, {RANDOMISED_NAME!r}, "
                f"{COARSE_NAME!r} or a "
                "DisturbanceConfig; check the spelling or build a DisturbanceConfig"
            )
        return PRESETS[scenario]
    raise TypeError(
        f"scenario must be a preset name {sorted(PRESETS)} or a DisturbanceConfig, got {scenario!r} of type "
        f"{type(scenario).__name__}; pass e.g. 'mixed' or DisturbanceConfig(**fields) for a dict of fields"
    )


@dataclass(frozen=True)
class EventParameters:
    """Events per frame: each frame starts a step, a gust or a drop-out with its probability.

    Attributes:
        step_probability: Of a step per frame.
        step_rms_m: RMS step size.
        gust_probability: Of a gust per frame.
        gust_profile_m: ``(L,)`` the excursion of a gust over its frames (before its sign).
        dropout_probability: Of a drop-out per frame.
        dropout_frames: Frames a drop-out lasts.
        dropout_transmission: Light left during it.
        dropout_one_aperture: Whether it blocks the second sub-aperture (else both).
    """

    step_probability: float
    step_rms_m: float
    gust_probability: float
    gust_profile_m: tuple[float, ...]
    dropout_probability: float
    dropout_frames: int
    dropout_transmission: float
    dropout_one_aperture: bool


def _event_parameters(config: DisturbanceConfig, frame_rate_hz: float) -> EventParameters:
    probabilities = []
    for name in ("step_rate_hz", "gust_rate_hz", "dropout_rate_hz"):
        p = getattr(config, name) / frame_rate_hz
        if p > 0.1:
            raise ValueError(f"{name} must be <= {0.1 * frame_rate_hz:g} per second at frame_rate_hz = "
                             f"{frame_rate_hz:g} (at most one event in ten frames), got {getattr(config, name)!r}")
        probabilities.append(p)
    frames = max(2, round(config.gust_duration_s * frame_rate_hz))
    k = np.arange(1, frames)
    profile = config.gust_amplitude_m * 0.5 * (1 - np.cos(2 * math.pi * k / frames)) if config.gust_rate_hz else []
    return EventParameters(probabilities[0] if config.step_rms_m else 0.0, config.step_rms_m,
                           probabilities[1] if config.gust_amplitude_m else 0.0, tuple(float(x) for x in profile),
                           probabilities[2] if config.dropout_transmission < 1 else 0.0,
                           max(1, round(config.dropout_duration_s * frame_rate_hz)), config.dropout_transmission,
                           config.dropout_aperture == "one")


@dataclass(frozen=True)
class FrameParameters:
    """A :class:`DisturbanceConfig` discretised at one frame rate (all per frame, SI units).

    Attributes:
        static_range_m: Half-width of the static offset.
        start_range_m: Half-width of the walk's start.
        walk_step_m: RMS walk step per frame.
        turb_rms_m: Stationary RMS of the turbulence.
        turb_rho: Pole ``exp(-T / tau_f)`` of each filter stage.
        vib_amp_m: ``(J,)`` peak amplitudes.
        vib_rad_per_frame: ``(J,)`` phase advance ``2 pi f_j T`` per frame.
        vib_wander: ``(J,)`` relative RMS frequency wander of each line (0: fixed).
        vib_group: ``(J,)`` the wander group of each line.
        wander_rho: Pole ``exp(-T / tau)`` of the wander process per frame.
        events: The steps, gusts and drop-outs per frame (:class:`EventParameters`), or None.
        seeing: The seeing's synthesis at this frame rate (at the reference r0), or None.
        seeing_scale: The factor from that synthesis to this r0.
        seeing_rms_m: Its open-loop RMS (0 without seeing).
        seeing_time_s: The 1/e time of its autocorrelation (0 without seeing).
        period_s: The frame period.
        image_motion: The image motion per frame, or None (still images).
    """

    static_range_m: float
    start_range_m: float
    walk_step_m: float
    turb_rms_m: float
    turb_rho: float
    vib_amp_m: tuple[float, ...]
    vib_rad_per_frame: tuple[float, ...]
    vib_wander: tuple[float, ...] = ()
    vib_group: tuple[int, ...] = ()
    wander_rho: float = 1.0
    events: EventParameters | None = None
    seeing: SeeingModel | None = field(default=None, compare=False)
    seeing_scale: float = 1.0
    seeing_rms_m: float = 0.0
    seeing_time_s: float = 0.0
    period_s: float = 1e-3
    image_motion: ImageMotionParameters | None = None

    @property
    def turb_drive_gain(self) -> float:
        """``sqrt(1 - rho^2)``: keeps the first stage at unit variance."""
        return two_pole_gains(self.turb_rho)[0]

    @property
    def turb_couple_gain(self) -> float:
        """``(1 - rho^2) / sqrt(1 + rho^2)``: keeps the second stage at unit variance."""
        return two_pole_gains(self.turb_rho)[1]

    @property
    def turb_stage_correlation(self) -> float:
        """Stationary correlation ``rho / sqrt(1 + rho^2)`` of the two filter stages."""
        return two_pole_gains(self.turb_rho)[2]

    @property
    def seeing_rho(self) -> float:
        """Pole of the two-pole process with the seeing's 1/e time (a filter's approximation of it)."""
        return math.exp(-ONE_OVER_E_LAG / (self.seeing_time_s / self.period_s)) if self.seeing_time_s else 0.0


def two_pole_gains(rho: float) -> tuple[float, float, float]:
    """Drive gain ``sqrt(1 - rho^2)``, coupling ``(1 - rho^2) / sqrt(1 + rho^2)`` and stationary stage
    correlation ``rho / sqrt(1 + rho^2)`` of a unit-variance critically damped process with poles ``rho``."""
    rho2 = rho * rho
    return math.sqrt(1.0 - rho2), (1.0 - rho2) / math.sqrt(1.0 + rho2), rho / math.sqrt(1.0 + rho2)


def frame_parameters(config: DisturbanceConfig, frame_rate_hz: float, block_rows: int) -> FrameParameters:
    """Discretise ``config`` at ``frame_rate_hz`` for blocks of ``block_rows`` frames."""
    if config.ranges:  # both ends of every range must be valid at this frame rate
        for end in (0.0, 1.0):
            try:
                frame_parameters(config.drawn([end] * len(config.ranges)), frame_rate_hz, block_rows)
            except ValueError as exc:
                raise ValueError(f"ranges: at the {'low' if end == 0 else 'high'} end of {dict(config.ranges)}: "
                                 f"{exc}") from None
    period = 1.0 / frame_rate_hz
    nyquist = 0.5 * frame_rate_hz
    if not config.allow_aliasing:
        for i, (f, frac) in enumerate(zip(config.vibration_frequencies_hz, config.vibration_wander_fraction,
                                          strict=True)):
            if f >= nyquist:
                raise ValueError(
                    f"vibration_frequencies_hz[{i}] must be < {nyquist:g} Hz (the Nyquist frequency at "
                    f"frame_rate_hz = {frame_rate_hz:g}), got {f!r}; the frames would sample it at an alias "
                    f"of {abs(f - frame_rate_hz * round(f / frame_rate_hz)):g} Hz: raise the frame rate, or set "
                    "allow_aliasing=True if that is intended"
                )
            if f * (1 + 4 * frac) >= nyquist:
                raise ValueError(
                    f"vibration_frequencies_hz[{i}] with its wander must stay < {nyquist:g} Hz (the Nyquist frequency "
                    f"at frame_rate_hz = {frame_rate_hz:g}), got {f!r} Hz wandering by {frac:g} (4 sigma: "
                    f"{f * (1 + 4 * frac):g} Hz); raise the frame rate, or set allow_aliasing=True if that is intended"
                )
    if config.vibration_wander_fraction and max(config.vibration_wander_fraction) > 0:
        if block_rows * period / config.vibration_wander_time_s > _MAX_BLOCK_EXPONENT:
            raise ValueError(
                f"vibration_wander_time_s must be >= {block_rows * period / _MAX_BLOCK_EXPONENT:.3g} s at "
                f"frame_rate_hz = {frame_rate_hz:g}, got {config.vibration_wander_time_s!r}; a wheel's speed "
                "wanders over many frames: raise it")
        for i, (f, frac) in enumerate(zip(config.vibration_frequencies_hz, config.vibration_wander_fraction,
                                          strict=True)):
            fastest = FAST_LINE_RAD_PER_FRAME * frame_rate_hz / (2 * math.pi)
            if frac > 0 and f > fastest:
                raise ValueError(
                    f"vibration_frequencies_hz[{i}] must be <= {fastest:g} Hz for a wandering line at "
                    f"frame_rate_hz = {frame_rate_hz:g} (an eighth of a cycle per frame: faster lines are "
                    f"integrated within the frame, which only fixed lines are), got {f!r}; raise the frame rate "
                    "or set its vibration_wander_fraction to 0")
    tau_f = config.turbulence_coherence_time_s / ONE_OVER_E_LAG
    if block_rows * period / tau_f > _MAX_BLOCK_EXPONENT:
        shortest = block_rows * period * ONE_OVER_E_LAG / _MAX_BLOCK_EXPONENT
        raise ValueError(
            f"turbulence_coherence_time_s must be >= {shortest:.3g} s at frame_rate_hz = {frame_rate_hz}, got "
            f"{config.turbulence_coherence_time_s!r}; the model needs the turbulence to stay correlated over a "
            "fraction of a frame: raise it or the frame rate"
        )
    return FrameParameters(
        static_range_m=config.static_offset_range_m,
        start_range_m=config.drift_start_range_m,
        walk_step_m=config.drift_rate_m_per_sqrt_s * math.sqrt(period),
        turb_rms_m=config.turbulence_rms_m,
        turb_rho=math.exp(-period / tau_f),
        vib_amp_m=config.vibration_amplitudes_m,
        vib_rad_per_frame=tuple(2 * math.pi * f * period for f in config.vibration_frequencies_hz),
        vib_wander=config.vibration_wander_fraction,
        vib_group=config.vibration_wander_group,
        wander_rho=math.exp(-period / config.vibration_wander_time_s),
        events=_event_parameters(config, frame_rate_hz) if config.has_events else None,
        seeing=None if config.seeing is None else seeing_model(r0_scale(config.seeing)[0], float(frame_rate_hz),
                                                               block_rows),
        seeing_scale=1.0 if config.seeing is None else r0_scale(config.seeing)[1],
        seeing_rms_m=0.0 if config.seeing is None else seeing_statistics(config.seeing)[0],
        seeing_time_s=0.0 if config.seeing is None else seeing_statistics(config.seeing)[1],
        period_s=period,
        image_motion=(None if config.image_motion is None
                      else image_motion_parameters(config.image_motion, frame_rate_hz)),
    )
