"""The diffractive network: phase-only layers separated by free space, read out by regions.

Array layout: fields are ``(..., N, N)`` complex64 (or complex128) on the layer grid (the
focal grid of the telescope: N = 400 neurons of 15 um by default); phases are ``(M, N, N)``
float32 radians; region energies are ``(..., n_regions)`` real.

Optical path: the focal field meets layer 1 in the focal plane, each layer multiplies the
field by ``a exp(i phase)``, free space of ``layer_spacing_m`` separates successive layers,
and ``output_distance_m`` separates the last layer from the photodiode plane.

Fabrication: every phase used for a reported result is quantised to ``phase_levels`` levels
``2 pi q / L``, ``q = 0..L-1``. Training keeps the quantiser in the forward pass and passes
gradients straight through it (the straight-through estimator), so the network that is good
is the quantised one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import torch
from torch import nn

from ._checks import require_int, require_positive, require_real
from .propagation import apply_transfer_function, check_padding, transfer_function
from .regions import RegionLayout
from .telescope import TelescopeConfig


@dataclass(frozen=True)
class NetworkConfig:
    """Geometry and fabrication of the diffractive network (SI units).

    Attributes:
        n_layers: Number of phase layers M (paper: 3).
        layer_spacing_m: Free space between successive layers, metres (paper: 11 cm).
        output_distance_m: Last layer to photodiode plane, metres; ``None`` means equal to the
            layer spacing (PHYSICS.md's default; the paper is silent).
        pad_factor: Zero padding of every angular-spectrum hop (2: a 400 grid runs on 800).
        phase_levels: Fabrication levels of each phase (paper: 8, eight-step binary optics).
        amplitude: Also learn a transmission in (0, 1] per neuron (the paper's phase-only
            network has amplitude 1).
        band_limit: Apply the Matsushima band limit in each hop (inactive at the defaults).
        regions: Layout of the photodiode regions.
    """

    n_layers: int = 3
    layer_spacing_m: float = 0.11
    output_distance_m: float | None = None
    pad_factor: float = 2.0
    phase_levels: int = 8
    amplitude: bool = False
    band_limit: bool = False
    regions: RegionLayout = field(default_factory=RegionLayout)

    def __post_init__(self) -> None:
        require_int("n_layers", self.n_layers, minimum=1, maximum=16)
        require_positive("layer_spacing_m", self.layer_spacing_m, "m", "The paper uses 0.11.")
        if self.output_distance_m is not None:
            require_positive("output_distance_m", self.output_distance_m, "m")
        require_positive("pad_factor", self.pad_factor)
        if self.pad_factor < 1:
            raise ValueError(f"pad_factor must be >= 1, got {self.pad_factor}")
        require_int("phase_levels", self.phase_levels, minimum=2, maximum=256)
        if isinstance(self.regions, dict):
            object.__setattr__(self, "regions", RegionLayout(**self.regions))

    @property
    def output_m(self) -> float:
        """Distance from the last layer to the photodiode plane in metres."""
        return self.layer_spacing_m if self.output_distance_m is None else self.output_distance_m


#: Padded field per chunk of a gradient-free CPU pass: 6, 2 and 1 complex64 samples at grids of 200,
#: 400 and 800 (chunks of 2 to 4 were fastest on the 2-core development machine at 200 and 400;
#: ``piston bench --sections optics`` shows the effect as odnn's batch-16 forward against the loop).
CPU_CHUNK_BYTES = 12 * 2**20


def quantize_phase(phase: torch.Tensor, levels: int) -> torch.Tensor:
    """Nearest of ``levels`` equally spaced phases ``2 pi q / levels`` (values in [0, 2 pi))."""
    step = 2 * math.pi / levels
    return torch.remainder(torch.round(phase / step), levels) * step


def phase_to_levels(phase: torch.Tensor, levels: int) -> torch.Tensor:
    """Integer level map ``q`` in ``0..levels-1`` (uint8) of the quantised phase."""
    step = 2 * math.pi / levels
    return torch.remainder(torch.round(phase / step), levels).to(torch.uint8)


def straight_through_quantize(phase: torch.Tensor, levels: int) -> torch.Tensor:
    """Quantised phase in the forward pass, identity gradient in the backward pass."""
    return phase + (quantize_phase(phase, levels) - phase).detach()


class DiffractiveNetwork(nn.Module):
    """M phase-only diffractive layers and the photodiode regions behind them.

    Args:
        telescope: Telescope geometry; its focal grid (``grid_n``, ``focal_pitch_m``) and
            wavelength define the layers' grid and the propagation.
        config: Network geometry and fabrication.
        generator: Randomness for the initial phases (uniform in [0, 2 pi)).

    Attributes:
        phase: ``(M, N, N)`` trainable phases in radians (float32); the optics sees their
            quantised values unless :attr:`quantized` is False.
        quantized: Whether the forward pass quantises (True by default, and for every result).
    """

    def __init__(
        self,
        telescope: TelescopeConfig | None = None,
        config: NetworkConfig | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.telescope = telescope if telescope is not None else TelescopeConfig()
        self.config = config if config is not None else NetworkConfig()
        n = self.telescope.grid_n
        m = self.config.n_layers
        init = torch.rand(m, n, n, generator=generator) * (2 * math.pi)
        self.phase = nn.Parameter(init)
        # Transmission as sigmoid(logit); starts near 1.
        self.amplitude_logit = nn.Parameter(torch.full((m, n, n), 4.0)) if self.config.amplitude else None
        self.quantized = True
        self.register_buffer("region_masks", self.config.regions.masks(n), persistent=False)
        self._lateral_shift_px: dict[int, tuple[int, int]] = {}
        self._gap_errors_m: tuple[float, ...] = (0.0,) * m
        self._build_transfer_functions()

    # ------------------------------------------------------------------ geometry
    @property
    def gaps_m(self) -> tuple[float, ...]:
        """Free-space distances after each layer (last one to the photodiodes), metres."""
        nominal = [self.config.layer_spacing_m] * (self.config.n_layers - 1) + [self.config.output_m]
        return tuple(d + e for d, e in zip(nominal, self._gap_errors_m, strict=True))

    def _build_transfer_functions(self) -> None:
        tel, cfg = self.telescope, self.config
        hs = []
        for d in self.gaps_m:
            if d <= 0:
                raise ValueError(f"a layer gap became {d} m after the axial error; keep gaps positive")
            check_padding(tel.grid_n, tel.focal_pitch_m, tel.wavelength_m, d, cfg.pad_factor)
            hs.append(transfer_function(tel.grid_n, tel.focal_pitch_m, tel.wavelength_m, d,
                                        pad_factor=cfg.pad_factor, band_limit=cfg.band_limit,
                                        dtype=torch.complex128))
        device = self.phase.device
        h = torch.stack(hs).to(device)  # (M, P, P), built in float64 (see odnn.propagation)
        self.register_buffer("transfer", h.to(torch.complex64), persistent=False)
        self.register_buffer("transfer_double", h, persistent=False)

    def set_misalignment(
        self,
        lateral_shift_px: dict[int, tuple[int, int]] | None = None,
        gap_errors_m: tuple[float, ...] | list[float] | None = None,
    ) -> None:
        """Displace layers to study alignment tolerance (paper's discussion and Fig. 6).

        Args:
            lateral_shift_px: ``{layer_index: (dy, dx)}`` shifts of a layer's mask in neurons
                (integers; the vacated edge gets phase 0).
            gap_errors_m: Change of each gap after a layer, metres (length M; the last entry
                is the gap to the photodiodes). ``None`` keeps the current gaps.
        """
        m = self.config.n_layers
        shifts = dict(lateral_shift_px or {})
        for layer, (dy, dx) in shifts.items():
            require_int("layer index", layer, minimum=0, maximum=m - 1)
            require_int("dy", dy)
            require_int("dx", dx)
        self._lateral_shift_px = {int(k): (int(v[0]), int(v[1])) for k, v in shifts.items()}
        if gap_errors_m is not None:
            errors = tuple(require_real("gap_errors_m entry", e) for e in gap_errors_m)
            if len(errors) != m:
                raise ValueError(f"gap_errors_m needs {m} entries (one per gap), got {len(errors)}")
            self._gap_errors_m = errors
            self._build_transfer_functions()

    # ------------------------------------------------------------------ optics
    def layer_phases(self) -> torch.Tensor:
        """``(M, N, N)`` phases the light sees (quantised with straight-through gradient)."""
        phase = straight_through_quantize(self.phase, self.config.phase_levels) if self.quantized else self.phase
        if self._lateral_shift_px:
            phase = torch.stack([
                _shift(phase[i], *self._lateral_shift_px[i]) if i in self._lateral_shift_px else phase[i]
                for i in range(phase.shape[0])
            ])
        return phase

    def layer_transmissions(self) -> torch.Tensor:
        """``(M, N, N)`` complex transmissions ``a exp(i phase)``."""
        phase = self.layer_phases()
        if self.amplitude_logit is None:
            return torch.polar(torch.ones_like(phase), phase)
        amp = torch.sigmoid(self.amplitude_logit)
        if self._lateral_shift_px:
            amp = torch.stack([
                _shift(amp[i], *self._lateral_shift_px[i], fill=1.0) if i in self._lateral_shift_px else amp[i]
                for i in range(amp.shape[0])
            ])
        return torch.polar(amp, phase)

    def forward(self, field: torch.Tensor) -> torch.Tensor:
        """Output-plane field ``(..., N, N)`` for focal fields ``(..., N, N)`` complex."""
        n = self.telescope.grid_n
        if field.shape[-2:] != (n, n):
            raise ValueError(
                f"field must end in ({n}, {n}) (the layer grid), got {tuple(field.shape)}; "
                "build it with a Telescope of the same TelescopeConfig"
            )
        if not torch.is_complex(field):
            raise TypeError(f"field must be complex, got {field.dtype}")
        t = self.layer_transmissions().to(field.dtype)
        h = self.transfer_double if field.dtype == torch.complex128 else self.transfer
        flat = field.reshape(-1, n, n)
        chunk = self._cpu_chunk(field.device, h.shape[-1], field.element_size())
        if chunk < flat.shape[0] and not torch.is_grad_enabled():
            # A few samples at a time stay in the CPU's cache: about twice as fast at 400 x 400 here, and
            # bit for bit the same (each sample's FFTs are computed alike). With autograd the batch goes
            # at once, so the gradients keep the summation order of one batch.
            return torch.cat([self._propagate(part, t, h) for part in flat.split(chunk)]).reshape(field.shape)
        return self._propagate(field, t, h)

    def _propagate(self, field: torch.Tensor, t: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        for i in range(self.config.n_layers):
            field = apply_transfer_function(field * t[i], h[i])
        return field

    @staticmethod
    def _cpu_chunk(device: torch.device, n_padded: int, element_bytes: int) -> int:
        """Samples per chunk of a gradient-free CPU pass (``CPU_CHUNK_BYTES`` of padded field); a
        GPU takes the whole batch."""
        if device.type != "cpu":
            return 1 << 62
        return max(1, CPU_CHUNK_BYTES // (n_padded * n_padded * element_bytes))

    def region_energies(self, output_field: torch.Tensor) -> torch.Tensor:
        """Energy on each region ``(..., n_regions)`` of an output field ``(..., N, N)``."""
        return torch.einsum("...yx,kyx->...k", output_field.abs() ** 2, self.region_masks.to(output_field.real.dtype))

    def level_maps(self) -> torch.Tensor:
        """``(M, N, N)`` uint8 fabrication levels of the (unshifted) phases."""
        return phase_to_levels(self.phase.detach(), self.config.phase_levels)

    def clone(self) -> DiffractiveNetwork:
        """A copy with the same phases and no misalignment (for studies that perturb it)."""
        other = DiffractiveNetwork(self.telescope, replace(self.config), torch.Generator().manual_seed(0))
        other.load_state_dict(self.state_dict())
        other.quantized = self.quantized
        return other.to(self.phase.device)


def _shift(layer: torch.Tensor, dy: int, dx: int, fill: float = 0.0) -> torch.Tensor:
    """Shift a ``(N, N)`` map by whole pixels; vacated pixels get ``fill`` (phase 0 and
    transmission 1: an unpatterned substrate)."""
    n = layer.shape[-1]
    out = torch.full_like(layer, fill)
    ys = slice(max(dy, 0), n + min(dy, 0))
    xs = slice(max(dx, 0), n + min(dx, 0))
    yd = slice(max(-dy, 0), n + min(-dy, 0))
    xd = slice(max(-dx, 0), n + min(-dx, 0))
    out[ys, xs] = layer[yd, xd]
    return out


__all__ = [
    "DiffractiveNetwork",
    "NetworkConfig",
    "phase_to_levels",
    "quantize_phase",
    "straight_through_quantize",
]
