"""What a built sensor has that its design has not: misalignment, fabrication errors, detuning.

A :class:`Perturbation` is one state of the bench: lateral shifts of each layer, errors of each
gap, image motion of the focal field, errors of the etched phase levels and a detuned wavelength.
The network (:class:`odnn.network.DiffractiveNetwork`) and the sensor (:class:`odnn.sensor.PistonSensor`)
take one for a whole batch, or one per aberration realisation; training draws them at random
(:func:`draw_perturbations`, "vaccination": Mengu et al., Nanophotonics 9, 4207 (2020)).

Physics that no sensor can escape (docs/PHYSICS.md, "misalignment and the fringe"): the fringes
of two sub-apertures separated by the baseline ``B`` have a period ``lambda f / B`` on the first
layer (60 um, four neurons, in the paper's system). Moving the image by ``s`` along the baseline
relative to layer 1 moves the fringes as a piston of ``s B / (lambda f)`` waves does, so a shift
of layer 1, or image motion, along the baseline reads as a piston bias (0.25 waves per neuron
here). :func:`predicted_piston_bias_waves` gives it; evaluation measures it and re-zeroes.

Conventions: shifts are ``(dy, dx)`` in neurons (positive towards increasing row / column); a
shifted layer is the plate moving in its opaque holder, so what it leaves is dark. Gap ``i`` is
the free space after layer ``i`` (the last one is the gap to the photodiodes).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from .checks import require_in_range, require_int, require_non_negative, require_positive, require_real


def _pair(name: str, value: object) -> tuple[float, float]:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ValueError(f"{name} must be a (dy, dx) pair in neurons, got {value!r}")
    return (require_real(f"{name}[0]", value[0]), require_real(f"{name}[1]", value[1]))


@dataclass(frozen=True)
class Perturbation:
    """Hardware errors of one bench state (all zero: the design).

    Attributes:
        layer_shifts_neurons: ``(dy, dx)`` lateral shift of each layer in neurons (one pair per
            layer), or ``()`` for none. The point model takes whole neurons, the block model
            multiples of ``1 / subpixels``, the square-pixel model any value (exactly).
        gap_errors_m: Change of each gap in metres (one per layer: after layer ``i``; the last is
            the gap to the photodiodes), or ``()`` for none.
        image_shift_neurons: ``(dy, dx)`` motion of the whole focal image in neurons, any value: a
            pointing error (envelopes and fringes move together).
        level_scale: Depth of the etched levels relative to the design, per layer (1.02: 2 % too
            deep; a height error scales every phase of that layer), or ``()`` for all 1.
        phase_noise_rad: RMS of an independent Gaussian phase error per neuron (etch roughness).
        phase_noise_seed: Seed of that per-neuron error (the same seed gives the same plate).
        wavelength_m: Wavelength of the light, or ``None`` for the design wavelength. The etched
            phases scale with the network's material (:func:`odnn.dispersion.phase_scale`;
            ``lambda_design / lambda`` when it names none).
        subaperture_tilts_neurons: ``(dy, dx)`` image motion of each sub-aperture about its own
            centre (its tip/tilt: the envelope moves, the fringes stay; :mod:`odnn.image_motion`),
            one pair per sub-aperture, or ``()`` for none.
    """

    layer_shifts_neurons: tuple[tuple[float, float], ...] = ()
    gap_errors_m: tuple[float, ...] = ()
    image_shift_neurons: tuple[float, float] = (0.0, 0.0)
    level_scale: tuple[float, ...] = ()
    phase_noise_rad: float = 0.0
    phase_noise_seed: int = 0
    wavelength_m: float | None = None
    subaperture_tilts_neurons: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        shifts = tuple(_pair(f"layer_shifts_neurons[{i}]", s) for i, s in enumerate(self.layer_shifts_neurons))
        object.__setattr__(self, "layer_shifts_neurons", shifts)
        object.__setattr__(self, "gap_errors_m",
                           tuple(require_real(f"gap_errors_m[{i}]", e) for i, e in enumerate(self.gap_errors_m)))
        object.__setattr__(self, "image_shift_neurons", _pair("image_shift_neurons", self.image_shift_neurons))
        object.__setattr__(self, "level_scale", tuple(
            require_positive(f"level_scale[{i}]", s, fix="1 is the design depth")
            for i, s in enumerate(self.level_scale)))
        require_non_negative("phase_noise_rad", self.phase_noise_rad, "rad")
        require_int("phase_noise_seed", self.phase_noise_seed, minimum=0)
        if self.wavelength_m is not None:
            require_positive("wavelength_m", self.wavelength_m, "m")
        object.__setattr__(self, "subaperture_tilts_neurons", tuple(
            _pair(f"subaperture_tilts_neurons[{i}]", s) for i, s in enumerate(self.subaperture_tilts_neurons)))

    @property
    def is_nominal(self) -> bool:
        """Whether this is the design itself (no error of any kind)."""
        return (all(s == (0.0, 0.0) for s in self.layer_shifts_neurons) and all(e == 0 for e in self.gap_errors_m)
                and self.image_shift_neurons == (0.0, 0.0) and all(s == 1 for s in self.level_scale)
                and self.phase_noise_rad == 0 and self.wavelength_m is None
                and all(s == (0.0, 0.0) for s in self.subaperture_tilts_neurons))

    def check_layers(self, n_layers: int) -> None:
        """Raise ``ValueError`` unless the per-layer entries fit a network of ``n_layers`` layers."""
        for name in ("layer_shifts_neurons", "gap_errors_m", "level_scale"):
            value = getattr(self, name)
            if value and len(value) != n_layers:
                raise ValueError(f"{name} has {len(value)} entries but the network has {n_layers} layers; "
                                 "give one per layer, or () for none")

    def shift(self, layer: int) -> tuple[float, float]:
        """``(dy, dx)`` of one layer in neurons."""
        return self.layer_shifts_neurons[layer] if self.layer_shifts_neurons else (0.0, 0.0)

    def gap_error(self, gap: int) -> float:
        """Error of one gap in metres."""
        return self.gap_errors_m[gap] if self.gap_errors_m else 0.0

    def scale(self, layer: int) -> float:
        """Depth of one layer's levels relative to the design."""
        return self.level_scale[layer] if self.level_scale else 1.0

    def as_dict(self) -> dict:
        """Plain values (for JSON records)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


NOMINAL = Perturbation()
#: Resolution of the drawn detunings (0.25 nm: 17 wavelengths over +-2 nm).
WAVELENGTH_STEP_M = 0.25e-9


@dataclass(frozen=True)
class PerturbationRanges:
    """Ranges of the random bench states drawn in training ("vaccination"); all zero: none.

    Every draw is uniform in ``[-range, range]`` and independent, except the phase noise, which
    is Gaussian with the given RMS. Each kind of error (each layer's shift, each gap, the image
    motion, the level depths, the phase noise, the detuning) is present with ``probability`` and
    otherwise zero, so that draws mix single errors, combinations and the design itself.

    Attributes:
        shift_neurons: Lateral shift of every layer along x and along y, neurons.
        gap_m: Error of every gap, metres.
        image_motion_neurons: Image motion along x and y, neurons.
        level_error: Relative depth error of each layer's levels (0.03: up to 3 %).
        phase_noise_rad: RMS per-neuron phase error.
        wavelength_m: Detuning of the wavelength, metres, drawn on a grid of
            :data:`WAVELENGTH_STEP_M` (each wavelength's telescope is then built once).
        probability: Chance that each kind of error is present in a draw (1: all at once).
    """

    shift_neurons: float = 0.0
    gap_m: float = 0.0
    image_motion_neurons: float = 0.0
    level_error: float = 0.0
    phase_noise_rad: float = 0.0
    wavelength_m: float = 0.0
    probability: float = 1.0

    def __post_init__(self) -> None:
        require_non_negative("shift_neurons", self.shift_neurons, "neurons")
        require_non_negative("gap_m", self.gap_m, "m")
        require_non_negative("image_motion_neurons", self.image_motion_neurons, "neurons")
        require_non_negative("level_error", self.level_error)
        if self.level_error >= 1:
            raise ValueError(f"level_error must be < 1 (a relative depth error), got {self.level_error}")
        require_non_negative("phase_noise_rad", self.phase_noise_rad, "rad")
        require_non_negative("wavelength_m", self.wavelength_m, "m")
        require_in_range("probability", self.probability, 0.0, 1.0, low_open=True)

    @property
    def active(self) -> bool:
        """Whether any range is non-zero."""
        return any(getattr(self, f.name) for f in fields(self) if f.name != "probability")


def draw_perturbations(ranges: PerturbationRanges, count: int, n_layers: int, design_wavelength_m: float,
                       generator: torch.Generator, shift_step_neurons: float = 0.0) -> list[Perturbation]:
    """``count`` independent bench states with the given ranges.

    Args:
        ranges: Half-widths of the uniform draws.
        count: Number of states.
        n_layers: Layers of the network.
        design_wavelength_m: The design wavelength (the detuning is added to it).
        generator: Source of randomness.
        shift_step_neurons: Round lateral shifts to multiples of this (1 for the point model,
            ``1 / subpixels`` for the block model, 0 for the square-pixel model: no rounding).
    """
    count = require_int("count", count, minimum=1)

    def uniform(shape: tuple[int, ...], half: float) -> torch.Tensor:
        return (2 * torch.rand(shape, generator=generator, dtype=torch.float64) - 1) * half

    def present(shape: tuple[int, ...]) -> torch.Tensor:  # 1 where a kind of error is drawn, else 0
        return (torch.rand(shape, generator=generator, dtype=torch.float64) < ranges.probability).double()

    shifts = uniform((count, n_layers, 2), ranges.shift_neurons) * present((count, n_layers, 1))
    if shift_step_neurons:
        shifts = torch.round(shifts / shift_step_neurons) * shift_step_neurons
    gaps = uniform((count, n_layers), ranges.gap_m) * present((count, n_layers))
    motion = uniform((count, 2), ranges.image_motion_neurons) * present((count, 1))
    scales = 1 + uniform((count, n_layers), ranges.level_error) * present((count, 1))
    noisy = present((count,))
    detune = torch.round(uniform((count,), ranges.wavelength_m) * present((count,)) / WAVELENGTH_STEP_M
                         ) * WAVELENGTH_STEP_M
    seeds = torch.randint(0, 2**62, (count,), generator=generator)
    out = []
    for i in range(count):
        out.append(Perturbation(
            layer_shifts_neurons=tuple(tuple(s) for s in shifts[i].tolist()) if ranges.shift_neurons else (),
            gap_errors_m=tuple(gaps[i].tolist()) if ranges.gap_m else (),
            image_shift_neurons=tuple(motion[i].tolist()),
            level_scale=tuple(scales[i].tolist()) if ranges.level_error else (),
            phase_noise_rad=ranges.phase_noise_rad * float(noisy[i]),
            phase_noise_seed=int(seeds[i]) if ranges.phase_noise_rad else 0,
            wavelength_m=design_wavelength_m + float(detune[i]) if ranges.wavelength_m and detune[i] else None,
        ))
    return out


def predicted_piston_bias_waves(perturbation: Perturbation, baseline_xy_m: tuple[float, float],
                                focal_pitch_m: float, wavelength_m: float, focal_length_m: float) -> float:
    """Piston bias (waves) that image motion and a layer-1 shift along the baseline must cause.

    The image moving by ``s`` relative to layer 1 moves the fringes as a differential piston of
    ``s . B / (lambda f)`` waves does (``B``: the vector from sub-aperture 0 to sub-aperture 1).
    """
    (iy, ix), (ly, lx) = perturbation.image_shift_neurons, perturbation.shift(0)
    bx, by = baseline_xy_m
    return ((ix - lx) * bx + (iy - ly) * by) * focal_pitch_m / (wavelength_m * focal_length_m)


__all__ = [
    "NOMINAL",
    "Perturbation",
    "PerturbationRanges",
    "draw_perturbations",
    "predicted_piston_bias_waves",
]
