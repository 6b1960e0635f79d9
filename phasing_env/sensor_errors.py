"""The true sensor's hardware errors: what the bench has and the design has not (numpy only).

``Piston-v0`` steps with the sensor as built, while the controllers read the design's calibration
(``env.unwrapped.plant.calibration``), as on a bench whose plates sit a little off their nominal
places. :class:`SensorErrors` states the errors, fixed or drawn at random; each becomes an
:class:`odnn.perturbation.Perturbation` that the sensor propagates exactly (``docs/PHYSICS.md``,
"misalignment and the fringe").

Every number may instead be a ``(low, high)`` range: the errors are then drawn uniformly per
realisation (the phase error's RMS too), from the aberration pool's seed when the environment
keeps a pool (each pooled realisation gets its own bench state, calibrated once), or from the
episode's generator when it draws a fresh realisation at every reset.

Conventions (those of this package's users, converted once here): a layer shift is ``(dx, dy)``
in neurons, x along the baseline; gap ``i`` is the free space after layer ``i``, the last one the
gap to the photodiodes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from odnn.checks import out_of_range, require_int, require_real
from odnn.perturbation import Perturbation

#: A fixed value or a ``(low, high)`` range drawn uniformly.
Value = float | tuple[float, float]


def _value(name: str, value: Any, non_negative: bool = False) -> Value:
    """A validated number or ``(low, high)`` range (a range of equal ends is the number)."""
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise out_of_range(name, value, "a number or a (low, high) range", "give two ends")
        low, high = require_real(f"{name}[0]", value[0]), require_real(f"{name}[1]", value[1])
        if low > high:
            raise out_of_range(name, value, "a (low, high) range with low <= high", f"write ({high}, {low})")
        out: Value = low if low == high else (low, high)
    else:
        out = require_real(name, value)
    if non_negative and min(_ends(out)) < 0:
        raise out_of_range(name, value, ">= 0", "an RMS is zero or positive")
    return out


def _ends(value: Value) -> tuple[float, float]:
    return value if isinstance(value, tuple) else (value, value)


def _rounded(shifts: list[tuple[float, float]], step: float | None) -> list[tuple[float, float]]:
    if not step:
        return shifts
    return [(round(x / step) * step, round(y / step) * step) for x, y in shifts]


def _draw(value: Value, rng: np.random.Generator) -> float:
    if isinstance(value, tuple):
        return float(rng.uniform(*value))
    return float(value)


@dataclass(frozen=True)
class SensorErrors:
    """Hardware errors of the true sensor (all zero: the design).

    Attributes:
        layer_shifts_neurons: One ``(dx, dy)`` lateral shift per layer, in neurons (x along the
            baseline), or ``()`` for none. The sensor's pixel model must represent it (square
            pixels: any value; blocks: multiples of ``1 / m``; point neurons: whole neurons).
        gap_errors_m: One change per gap in metres (after each layer; the last is the gap to the
            photodiodes), or ``()`` for none.
        phase_error_rms_rad: RMS of an independent Gaussian phase error of every neuron (etch
            roughness); the pattern comes from ``phase_error_seed`` when fixed, from the draw
            when it is a range.
        wavelength_offset_m: The light's wavelength minus the design's (the source or the filter
            off its nominal centre); the sensor then reads ``phi = 2 pi r / (lambda + offset)``
            while the loop's residual and reward stay at the design wavelength.
        phase_error_seed: Seed of the fixed etch-roughness pattern.

    Each number may be a ``(low, high)`` range instead (see the module docstring).
    """

    layer_shifts_neurons: Sequence[tuple[Value, Value]] = ()
    gap_errors_m: Sequence[Value] = ()
    phase_error_rms_rad: Value = 0.0
    wavelength_offset_m: Value = 0.0
    phase_error_seed: int = 0

    def __post_init__(self) -> None:
        put = object.__setattr__
        shifts = []
        for i, shift in enumerate(self.layer_shifts_neurons):
            if not isinstance(shift, (tuple, list)) or len(shift) != 2:
                raise out_of_range(f"layer_shifts_neurons[{i}]", shift, "a (dx, dy) pair in neurons",
                                   "give one pair per layer, each entry a number or a (low, high) range")
            shifts.append((_value(f"layer_shifts_neurons[{i}][0]", shift[0]),
                           _value(f"layer_shifts_neurons[{i}][1]", shift[1])))
        put(self, "layer_shifts_neurons", tuple(shifts))
        put(self, "gap_errors_m", tuple(_value(f"gap_errors_m[{i}]", g) for i, g in enumerate(self.gap_errors_m)))
        put(self, "phase_error_rms_rad", _value("phase_error_rms_rad", self.phase_error_rms_rad, non_negative=True))
        put(self, "wavelength_offset_m", _value("wavelength_offset_m", self.wavelength_offset_m))
        put(self, "phase_error_seed", require_int("phase_error_seed", self.phase_error_seed, 0, 2**63 - 1))

    @classmethod
    def coerce(cls, value: Any) -> SensorErrors | None:
        """``value`` as :class:`SensorErrors`: an instance, a mapping of its fields, or None (none)."""
        if value is None or isinstance(value, cls):
            return None if value is None or value.is_nominal else value
        if isinstance(value, Mapping):
            try:
                errors = cls(**value)
            except TypeError as exc:
                raise TypeError(f"sensor_errors: {exc}; the fields are {list(cls.__dataclass_fields__)}") from None
            return None if errors.is_nominal else errors
        raise TypeError("sensor_errors must be a SensorErrors, a dict of its fields or None, got "
                        f"{type(value).__name__}")

    def _numbers(self) -> list[Value]:
        return [v for s in self.layer_shifts_neurons for v in s] + [*self.gap_errors_m, self.phase_error_rms_rad,
                                                                     self.wavelength_offset_m]

    @property
    def is_nominal(self) -> bool:
        """Whether no error can be non-zero."""
        return all(_ends(v) == (0.0, 0.0) for v in self._numbers())

    @property
    def is_random(self) -> bool:
        """Whether any entry is a range (drawn per realisation)."""
        return any(isinstance(v, tuple) for v in self._numbers())

    @property
    def detuned(self) -> bool:
        """Whether the light's wavelength can differ from the design's."""
        return _ends(self.wavelength_offset_m) != (0.0, 0.0)

    def perturbation(self, design_wavelength_m: float, rng: np.random.Generator | None = None,
                     shift_step: float | None = None) -> Perturbation:
        """One bench state: the fixed errors, or a draw from ``rng`` (needed when :attr:`is_random`);
        drawn shifts are rounded to multiples of ``shift_step`` neurons (the sensor's pixel model:
        1 for point neurons, ``1 / m`` for blocks; None for square pixels, exact at any shift)."""
        if self.is_random and rng is None:
            raise ValueError("sensor errors with ranges need a generator to draw from, got rng=None; pass a "
                             "numpy Generator")
        pick = (lambda v: _draw(v, rng)) if rng is not None else (lambda v: float(_ends(v)[0]))
        shifts = [(pick(x), pick(y)) for x, y in self.layer_shifts_neurons]
        gaps = [pick(g) for g in self.gap_errors_m]
        rms, offset = pick(self.phase_error_rms_rad), pick(self.wavelength_offset_m)
        seed = self.phase_error_seed
        if rng is not None and self.is_random:
            drawn_seed = int(rng.integers(2**62))  # drawn whatever is random, so the stream's order is fixed
            if isinstance(self.phase_error_rms_rad, tuple):  # a fixed etch error keeps its plate
                seed = drawn_seed
        return self._build(design_wavelength_m, _rounded(shifts, shift_step), gaps, rms, offset, seed)

    def extremes(self, design_wavelength_m: float, shift_step: float | None = None) -> list[Perturbation]:
        """The bench states at the ends of every range: all low, all high, each entry at its largest
        magnitude, and the layers alternately at opposite ends (the largest shift of a plate against
        the next); the sensor must represent all of them."""
        def big(v: Value) -> float:
            lo, hi = _ends(v)
            return hi if abs(hi) >= abs(lo) else lo

        def build(shifts: list[tuple[float, float]], pick: object) -> Perturbation:
            return self._build(design_wavelength_m, _rounded(shifts, shift_step),
                               [pick(g) for g in self.gap_errors_m], pick(self.phase_error_rms_rad),
                               pick(self.wavelength_offset_m), self.phase_error_seed)

        out = []
        for pick in (lambda v: _ends(v)[0], lambda v: _ends(v)[1], big):
            out.append(build([(pick(x), pick(y)) for x, y in self.layer_shifts_neurons], pick))
        for first in (0, 1):  # alternate ends from layer to layer
            shifts = [(_ends(x)[(i + first) % 2], _ends(y)[(i + first) % 2])
                      for i, (x, y) in enumerate(self.layer_shifts_neurons)]
            out.append(build(shifts, big))
        return out

    @staticmethod
    def _build(wavelength: float, shifts: list[tuple[float, float]], gaps: list[float], rms: float, offset: float,
               seed: int) -> Perturbation:
        if offset <= -wavelength:
            raise out_of_range("wavelength_offset_m", offset, f"> -{wavelength:g} (the design wavelength)",
                               "the light's wavelength must stay positive")
        return Perturbation(layer_shifts_neurons=tuple((dy, dx) for dx, dy in shifts),  # odnn's order is (dy, dx)
                            gap_errors_m=tuple(gaps), phase_noise_rad=rms, phase_noise_seed=seed,
                            wavelength_m=wavelength + offset if offset else None)

    def as_dict(self) -> dict:
        """Plain values (for JSON records)."""
        return {"layer_shifts_neurons": [list(s) for s in self.layer_shifts_neurons],
                "gap_errors_m": list(self.gap_errors_m), "phase_error_rms_rad": self.phase_error_rms_rad,
                "wavelength_offset_m": self.wavelength_offset_m, "phase_error_seed": self.phase_error_seed}
