"""The diffractive network: phase-only layers separated by free space, read out by regions.

Array layout: phases are ``(M, N, N)`` float32 radians, one value per neuron (N = 400 neurons of
15 um by default); fields are ``(..., n, n)`` complex64 (or complex128) on the network's own
input and output grids (:attr:`DiffractiveNetwork.input_sampling`, ``output_sampling``), which
depend on the pixel model; region energies are ``(..., n_regions)`` real.

Optical path: the focal field meets layer 1 in the focal plane, each layer multiplies the
field by its transmission ``a exp(i phase)``, free space of ``layer_spacing_m`` separates
successive layers, and ``output_distance_m`` separates the last layer from the photodiodes.
Each layer is a plate of ``N x N`` neurons in an opaque holder: light outside it is lost.

Pixel models (``NetworkConfig.pixels``), see docs/PHYSICS.md ("pixels are squares"):

* ``"point"``: the paper's eq. (5): one sample per neuron, on the neuron grid. A grid of pitch
  ``dx`` carries angles up to ``lambda / (2 dx)`` (0.02 rad) only; a fabricated plate, piecewise
  constant over each 15 um square, diffracts light beyond that, which this model does not see.
* ``"square"`` (the default): each neuron is a square of constant phase, exactly. Fields are
  band-limited to a grid of pitch ``dx / m`` (``m = subpixels``) over a padded window; the
  product of a field and a plate is formed alias-free on a grid twice as fine, from the plate's
  exact spectrum (``sinc(dx fx) sinc(dx fy)`` times the neurons' discrete spectrum), and then
  band-limited again. Light steeper than the grid carries is dropped, not folded back; at
  ``m = 2`` (0.04 rad) that is the light that misses a 6 mm layer 11 cm away. Lateral shifts of
  any size are exact (a phase ramp on the plate's spectrum). Accuracy and light converge at
  ``m = 2`` for the paper's geometry (``piston reproduce`` prints the convergence table).
* ``"block"``: each neuron an ``m x m`` block of samples of constant phase at pitch ``dx / m``,
  propagated on that grid. Simple and independent of the square model, but the sampled blocks
  fold the steep light back into the band, so it converges like ``1 / m``; it is kept as the
  cross-check that the square model is the continuum limit. ``m = 1`` is the point model.

Fabrication: every phase used for a reported result is quantised to ``phase_levels`` levels
``2 pi q / L``, ``q = 0..L-1``. Training keeps the quantiser in the forward pass and passes
gradients straight through it (the straight-through estimator), so the network that is good
is the quantised one. Bench errors (shifts, gaps, level depths, phase noise, detuning) come as a
:class:`odnn.perturbation.Perturbation`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import torch
from torch import nn

from .checks import require_int, require_positive
from .dispersion import MATERIALS, check_material, phase_scale, synthetic_wavelength_m
from .perturbation import NOMINAL, Perturbation
from .propagation import (
    apply_transfer_function,
    build_transfer_function_cpu64,
    check_padding,
    crop_to,
    minimum_pad_factor,
    pad_to,
    transfer_function,
)
from .regions import RegionLayout
from .telescope import FieldSampling, TelescopeConfig

PIXEL_MODELS = ("point", "square", "block")
#: Gap error a network read in another model leaves room for: the 1.25 mm of the paper's axial study,
#: and the 1.5 mm of the vaccination ranges.
GAP_MARGIN_M = 1.5e-3


@dataclass(frozen=True)
class NetworkConfig:
    """Geometry, fabrication and optical model of the diffractive network (SI units).

    Attributes:
        n_layers: Number of phase layers M (paper: 3).
        layer_spacing_m: Free space between successive layers, metres (paper: 11 cm).
        output_distance_m: Last layer to photodiode plane, metres; ``None`` means equal to the
            layer spacing (docs/PHYSICS.md's default; the paper is silent).
        pad_factor: Width of the propagation window over the layer's width (2: a 6 mm layer is
            propagated in a 12 mm window). It must keep light from wrapping round the window onto
            the next layer (checked, with the fix, for the gaps and the grid's steepest light).
        phase_levels: Fabrication levels of each phase (paper: 8, eight-step binary optics).
        amplitude: Also learn a transmission in (0, 1] per neuron (the paper's phase-only
            network has amplitude 1).
        band_limit: Apply the Matsushima band limit in each hop (inactive at the defaults).
        regions: Layout of the photodiode regions.
        pixels: The pixel model: ``"square"`` (physical square pixels, the default),
            ``"point"`` (the paper's one sample per neuron) or ``"block"`` (the plain m x m block
            sampling, a cross-check); see the module docstring.
        subpixels: Samples per neuron side ``m`` (1 for ``"point"``; the square model is
            converged at 2 in the paper's geometry).
        material: The layers' material, for the dispersion of their phases
            (:data:`odnn.dispersion.MATERIALS`, e.g. ``"fused_silica"``), or ``None``: the phases scale
            as ``1 / lambda`` (dispersion neglected, as for a small detuning).
        second_wavelength_m: A second band the sensor reads (``None``: one, the telescope's
            wavelength). A dichroic in front of the photodiodes sends each band to its own copy of
            the regions, so each band has its ten readings; the same layers see both, their phases
            scaled by the material's dispersion (docs/PHYSICS.md, "Two wavelengths"). Needs a
            ``material``.
    """

    n_layers: int = 3
    layer_spacing_m: float = 0.11
    output_distance_m: float | None = None
    pad_factor: float = 2.0
    phase_levels: int = 8
    amplitude: bool = False
    band_limit: bool = False
    regions: RegionLayout = field(default_factory=RegionLayout)
    pixels: str = "square"
    subpixels: int = 2
    material: str | None = None
    second_wavelength_m: float | None = None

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
        if self.pixels not in PIXEL_MODELS:
            raise ValueError(f"pixels must be one of {', '.join(PIXEL_MODELS)}, got {self.pixels!r}")
        require_int("subpixels", self.subpixels, minimum=1, maximum=16)
        if self.pixels == "point" and self.subpixels != 1:
            raise ValueError(f"the point model samples each neuron once, so subpixels must be 1, got "
                             f"{self.subpixels}; use pixels='square' for physical pixels sampled finer")
        check_material(self.material)
        if self.second_wavelength_m is not None:
            require_positive("second_wavelength_m", self.second_wavelength_m, "m", "e.g. 640e-9 beside 600e-9")
            if self.material is None:
                raise ValueError("a second wavelength needs the layers' material for the dispersion of their phases; "
                                 f"pass material= one of {', '.join(sorted(MATERIALS))}")

    @property
    def output_m(self) -> float:
        """Distance from the last layer to the photodiode plane in metres."""
        return self.layer_spacing_m if self.output_distance_m is None else self.output_distance_m

    def describe(self) -> str:
        """The pixel model in words, e.g. ``square pixels, m = 2``."""
        if self.pixels == "point":
            return "point neurons (the paper's model)"
        return f"{self.pixels} pixels, m = {self.subpixels}"


def window_pad_factor(telescope: TelescopeConfig, pixels: str, subpixels: int, longest_gap_m: float, *,
                      shift_neurons: float = 0.0, wavelength_error_m: float = 0.0) -> float:
    """Pad factor (a multiple of 0.25) whose window stays wrap-free for the grid's steepest light at the
    longest detuned wavelength over ``longest_gap_m``, with room in the square model for two plates
    shifted by up to ``shift_neurons`` each in opposite directions (at least 2 in the point model, as
    the paper's network has)."""
    pad = minimum_pad_factor(subpixels * telescope.grid_n, telescope.focal_pitch_m / subpixels,
                             telescope.wavelength_m + wavelength_error_m, longest_gap_m,
                             at_least=2.0 if pixels == "point" else 1.0)
    if pixels == "square" and shift_neurons:
        pad = math.ceil((pad + 2 * shift_neurons / telescope.grid_n) * 4) / 4
    return pad


def check_bands(telescope: TelescopeConfig, config: NetworkConfig) -> None:
    """``ValueError`` unless a second band differs from the telescope's wavelength by little enough for
    a useful range: its synthetic wavelength at least two waves of the first."""
    second = config.second_wavelength_m
    if second is None:
        return
    first = telescope.wavelength_m
    if second == first:
        raise ValueError(f"second_wavelength_m equals the telescope's wavelength ({first} m); the two bands would "
                         "see the same phase: choose another, e.g. 640e-9 beside 600e-9")
    waves = synthetic_wavelength_m(first, second) / first
    if waves < 2:
        raise ValueError(f"bands of {first * 1e9:g} and {second * 1e9:g} nm have a synthetic wavelength of only "
                         f"{waves:.2f} waves (under 2: no range beyond one wave); bring the second wavelength "
                         "closer to the first")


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


def subpixel_weights(n_neurons: int, m: int, pixels: str) -> torch.Tensor:
    """``(m n, n)`` float64 share of fine sample ``i`` in neuron ``j`` on a model's output grid.

    Block: sample ``i`` lies in neuron ``i // m``. Square: samples sit at ``(i - mn // 2) dx / m``
    and neuron ``j`` spans ``(j - n // 2 -+ 1/2) dx``; for even ``m`` a sample on a boundary
    counts half to each side (the trapezoid rule for the band-limited intensity).
    """
    fine = torch.arange(m * n_neurons, dtype=torch.float64)
    if pixels == "block":
        return (fine[:, None] // m == torch.arange(n_neurons, dtype=torch.float64)[None, :]).double()
    offset = fine - (m * n_neurons) // 2  # in fine samples from the axis
    centre = m * (torch.arange(n_neurons, dtype=torch.float64) - n_neurons // 2)
    d = (offset[:, None] - centre[None, :]).abs()
    return (d < m / 2).double() + 0.5 * (d == m / 2).double()


class DiffractiveNetwork(nn.Module):
    """M phase-only diffractive layers and the photodiode regions behind them.

    Args:
        telescope: Telescope geometry; its focal grid (``grid_n``, ``focal_pitch_m``) is the
            neuron grid and its wavelength the design wavelength.
        config: Network geometry, fabrication and pixel model.
        generator: Randomness for the initial phases (uniform in [0, 2 pi)).

    Attributes:
        phase: ``(M, N, N)`` trainable phases in radians (float32); the optics sees their
            quantised values unless :attr:`quantized` is False.
        quantized: Whether the forward pass quantises (True by default, and for every result).
        perturbation: The bench state used when :meth:`forward` is given none (the design by
            default; see :meth:`set_perturbation`).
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
        self.perturbation = NOMINAL
        check_bands(self.telescope, self.config)
        for wavelength in self.wavelengths_m:
            self._check_window(self.gaps_m, wavelength)
        self.register_buffer("region_masks", self._output_region_masks(), persistent=False)
        if self.config.pixels == "square":
            k = torch.fft.fftfreq(self.product_n, dtype=torch.float64) * self.product_n  # signed index, FFT order
            self.register_buffer("_frequency_index", k, persistent=False)
            self.register_buffer("_pixel_sinc", torch.sinc(k / self.window_neurons), persistent=False)
            sign = 1 - 2 * torch.remainder(torch.round(k), 2)  # (-1)^k; k from fftfreq is an integer only to rounding
            self.register_buffer("_pixel_sinc_centred", self._pixel_sinc * sign, persistent=False)
        h = self._transfer_functions(self.gaps_m, self.telescope.wavelength_m, cached=True)
        self.register_buffer("transfer", h.to(torch.complex64), persistent=False)
        self.register_buffer("transfer_double", h, persistent=False)

    # ------------------------------------------------------------------ bands
    @property
    def wavelengths_m(self) -> tuple[float, ...]:
        """The bands the photodiodes read: the design wavelength, and the second one if any."""
        second = self.config.second_wavelength_m
        return (self.telescope.wavelength_m,) if second is None else (self.telescope.wavelength_m, second)

    # ------------------------------------------------------------------ grids
    @property
    def subpixels(self) -> int:
        """Samples per neuron side on the propagation grid (1 for the point model)."""
        return self.config.subpixels

    @property
    def sample_pitch_m(self) -> float:
        """Pitch of the propagation and output grids, metres (``dx / m``)."""
        return self.telescope.focal_pitch_m / self.subpixels

    @property
    def window_neurons(self) -> int:
        """Width of the square model's propagation window in neurons: ``N pad_factor`` rounded up to an
        even number (the band-limited grids split their spectra into equal halves)."""
        return 2 * math.ceil(round(self.telescope.grid_n * self.config.pad_factor, 9) / 2)

    @property
    def propagation_n(self) -> int:
        """Samples per side of the padded propagation grid."""
        if self.config.pixels == "square":
            return self.subpixels * self.window_neurons
        return round(self.subpixels * self.telescope.grid_n * self.config.pad_factor)

    @property
    def product_n(self) -> int:
        """Samples per side of the grid where the square model forms field x plate (twice as fine)."""
        return 2 * self.propagation_n

    @property
    def input_sampling(self) -> FieldSampling:
        """Where the network wants the focal field: the neuron grid (point), the fine grid with each
        block centred on its neuron (block), or the square model's product grid over the window."""
        n, m, dx = self.telescope.grid_n, self.subpixels, self.telescope.focal_pitch_m
        if self.config.pixels == "square":
            return FieldSampling(self.product_n, dx / (2 * m))
        # Fine sample m j + (m - 1) / 2 of block j must sit on neuron j's centre (j - n // 2) dx.
        offset = -(m * (n // 2) + (m - 1) / 2 - (m * n) // 2) * dx / m
        return FieldSampling(m * n, dx / m, offset)

    @property
    def output_sampling(self) -> FieldSampling:
        """Grid of the output field: ``m N`` samples at pitch ``dx / m`` over the layer (in the square
        model from neuron 0's centre to half a neuron past neuron N - 1's)."""
        n, m, dx = self.telescope.grid_n, self.subpixels, self.telescope.focal_pitch_m
        offset = self.input_sampling.offset_m if self.config.pixels != "square" else 0.0
        return FieldSampling(m * n, dx / m, offset)

    @property
    def gaps_m(self) -> tuple[float, ...]:
        """Design free-space distances after each layer (last one to the photodiodes), metres."""
        return tuple([self.config.layer_spacing_m] * (self.config.n_layers - 1) + [self.config.output_m])

    def _check_window(self, gaps_m: Sequence[float], wavelength_m: float | None = None,
                      slips_neurons: Sequence[float] | None = None) -> None:
        """Every gap wrap-free at ``wavelength_m`` (default: the design's); ``slips_neurons`` is how far
        the square model's plate after each gap is shifted against the one before it (the light of a
        shifted plate starts nearer the window's edge)."""
        tel = self.telescope
        wavelength = tel.wavelength_m if wavelength_m is None else wavelength_m
        n, m = tel.grid_n, self.subpixels
        for i, d in enumerate(gaps_m):
            if d <= 0:
                raise ValueError(f"a layer gap became {d} m after the gap error; keep gaps positive")
            slip = 0.0 if slips_neurons is None else abs(slips_neurons[i])
            if self.config.pixels == "square":  # the window actually used, less the slip
                pad = (self.window_neurons - slip) / n
            else:
                pad = self.config.pad_factor
            check_padding(m * n, self.sample_pitch_m, wavelength, d, pad)

    def _transfer_functions(self, gaps_m: Sequence[float], wavelength_m: float, cached: bool) -> torch.Tensor:
        """``(M, P, P)`` complex128 transfer functions in FFT order (built in float64)."""
        p, pitch = self.propagation_n, self.sample_pitch_m
        if cached:
            hs = [transfer_function(p, pitch, wavelength_m, d, pad_factor=1.0, band_limit=self.config.band_limit,
                                    dtype=torch.complex128) for d in gaps_m]
        else:
            hs = [build_transfer_function_cpu64(p, float(pitch), float(wavelength_m), float(d), self.config.band_limit)
                  for d in gaps_m]
        return torch.stack(hs).to(self.phase.device)

    def _output_region_masks(self) -> torch.Tensor:
        masks = self.config.regions.masks(self.telescope.grid_n)  # (K, N, N) on neurons
        if self.config.pixels == "point":
            return masks
        w = subpixel_weights(self.telescope.grid_n, self.subpixels, self.config.pixels).float()  # (mN, N)
        return torch.einsum("iy,kyx,jx->kij", w, masks, w)

    def set_perturbation(self, perturbation: Perturbation | None) -> None:
        """Make ``perturbation`` (None: the design) the bench state of every later pass."""
        p = NOMINAL if perturbation is None else perturbation
        if not isinstance(p, Perturbation):
            raise TypeError(f"perturbation must be an odnn Perturbation or None, got {type(p).__name__}")
        self.check_perturbation(p)
        self.perturbation = p

    def check_perturbation(self, p: Perturbation) -> None:
        """Raise ``ValueError`` unless this network's pixel model can represent bench state ``p``."""
        cfg = self.config
        p.check_layers(cfg.n_layers)
        n = self.telescope.grid_n
        step = 1.0 if cfg.pixels == "point" else (1.0 / self.subpixels if cfg.pixels == "block" else 0.0)
        for i, shift in enumerate(p.layer_shifts_neurons):
            for value in shift:
                if abs(value) >= n:
                    raise ValueError(f"layer {i} shifted by {value} neurons leaves the {n}-neuron grid; "
                                     "shift by less than the layer's width")
                if step and abs(value / step - round(value / step)) > 1e-9:
                    raise ValueError(
                        f"layer {i} shift of {value} neurons is not a multiple of {step:g} neuron, which the "
                        f"{cfg.describe()} model cannot represent; round it, or use pixels='square' "
                        "(exact for any shift)")
        slips = None
        if cfg.pixels == "square" and p.layer_shifts_neurons:
            room = (self.window_neurons - n) / 2  # a plate shifted further would wrap round the window
            for i, shift in enumerate(p.layer_shifts_neurons):
                if max(abs(v) for v in shift) > room:
                    raise ValueError(f"layer {i} shifted by {shift} neurons would wrap round the {self.window_neurons}"
                                     f"-neuron window; shift by at most {room:g} neurons or increase pad_factor")
            # how far each plate is shifted against what its light meets next: the next plate, and for the
            # last one the (fixed) photodiode plane
            slips = [max(abs(a - b) for a, b in zip(p.shift(i), p.shift(i + 1), strict=True))
                     for i in range(cfg.n_layers - 1)] + [max(abs(v) for v in p.shift(cfg.n_layers - 1))]
        if p.gap_errors_m or p.wavelength_m is not None or slips is not None:
            gaps = [d + p.gap_error(i) for i, d in enumerate(self.gaps_m)]
            self._check_window(gaps, p.wavelength_m, slips)

    # ------------------------------------------------------------------ optics
    def layer_phases(self, perturbation: Perturbation | None = None) -> torch.Tensor:
        """``(M, N, N)`` phases the light sees (quantised with straight-through gradient), with the
        fabrication errors and detuning of ``perturbation`` (default: :attr:`perturbation`)."""
        p = self.perturbation if perturbation is None else perturbation
        phase = straight_through_quantize(self.phase, self.config.phase_levels) if self.quantized else self.phase
        scale = torch.tensor([p.scale(i) for i in range(self.config.n_layers)], dtype=phase.dtype,
                             device=phase.device)
        if p.wavelength_m is not None:  # etched depth fixed: phase ~ (n(lambda) - 1) / lambda
            scale = scale * phase_scale(self.config.material, p.wavelength_m, self.telescope.wavelength_m)
        if bool((scale != 1).any()):
            phase = phase * scale[:, None, None]
        if p.phase_noise_rad:
            gen = torch.Generator().manual_seed(p.phase_noise_seed)
            noise = torch.randn(phase.shape, generator=gen, dtype=torch.float32) * p.phase_noise_rad
            phase = phase + noise.to(phase.device)
        return phase

    def neuron_transmissions(self, perturbation: Perturbation | None = None) -> torch.Tensor:
        """``(M, N, N)`` complex transmission ``a exp(i phase)`` of each neuron (unshifted)."""
        phase = self.layer_phases(perturbation)
        amp = torch.ones_like(phase) if self.amplitude_logit is None else torch.sigmoid(self.amplitude_logit)
        return torch.polar(amp, phase)

    def layer_transmissions(self, perturbation: Perturbation | None = None, centred: bool = False) -> torch.Tensor:
        """``(M, n, n)`` transmissions on the grid where the model multiplies field and plate.

        Point and block: the neurons (as ``m x m`` blocks), shifted by whole samples, dark where
        the plate left. Square: the plate band-limited to the product grid, from its exact spectrum, with
        any shift as a phase ramp, in FFT order (origin at index 0), or with ``centred`` in the order of the
        focal field (origin at index ``n / 2``: the same samples, rolled by half the grid).
        """
        p = self.perturbation if perturbation is None else perturbation
        t = self.neuron_transmissions(p)
        m = self.subpixels
        if self.config.pixels != "square":
            if m > 1:
                t = t.repeat_interleave(m, dim=-2).repeat_interleave(m, dim=-1)
            if p.layer_shifts_neurons:
                t = torch.stack([_shift(t[i], round(p.shift(i)[0] * m), round(p.shift(i)[1] * m))
                                 for i in range(t.shape[0])])
            return t
        n_l, q = self.window_neurons, self.product_n
        # Discrete spectrum of the neurons over the window (neuron N // 2 at the origin); periodic in
        # the frequency index with period n_l, so the product grid's spectrum is its tiling.
        spectrum = torch.fft.fft2(torch.fft.ifftshift(pad_to(t, n_l), dim=(-2, -1)))
        spectrum = spectrum.repeat(1, q // n_l, q // n_l)  # (M, Q, Q)
        # Rolling the plate by half the (even) grid multiplies its spectrum by (-1)^(ky + kx): folded into the sinc.
        sinc = (self._pixel_sinc_centred if centred else self._pixel_sinc).to(spectrum.real.dtype)
        spectrum = spectrum * (sinc[:, None] * sinc[None, :])
        if p.layer_shifts_neurons:
            k = self._frequency_index
            ramps = []
            for i in range(t.shape[0]):
                dy, dx = p.shift(i)
                ph_y, ph_x = (-2 * math.pi / n_l) * dy * k, (-2 * math.pi / n_l) * dx * k
                ramps.append(torch.polar(torch.ones_like(ph_y), ph_y)[:, None]
                             * torch.polar(torch.ones_like(ph_x), ph_x)[None, :])
            spectrum = spectrum * torch.stack(ramps).to(spectrum.dtype)
        # t(x) = sum_k T(f_k) exp(2 pi i f_k x) / L^2 with T = dx^2 sinc sinc T~ and L = n_l dx: the
        # samples are (Q / n_l)^2 = (2 m)^2 times ifft2 (which divides by Q^2).
        return torch.fft.ifft2(spectrum) * (2 * m) ** 2

    def transfer_functions(self, perturbation: Perturbation | None = None, double: bool = False) -> torch.Tensor:
        """``(M, P, P)`` transfer functions of the gaps of ``perturbation`` (cached for the design)."""
        p = self.perturbation if perturbation is None else perturbation
        if not p.gap_errors_m and p.wavelength_m is None:
            return self.transfer_double if double else self.transfer
        gaps = [d + p.gap_error(i) for i, d in enumerate(self.gaps_m)]
        h = self._transfer_functions(gaps, p.wavelength_m or self.telescope.wavelength_m, cached=False)
        return h if double else h.to(torch.complex64)

    def forward(self, field: torch.Tensor,
                perturbation: Perturbation | Sequence[Perturbation] | None = None) -> torch.Tensor:
        """Output-plane field ``(..., n_out, n_out)`` for focal fields ``(..., n_in, n_in)`` on
        :attr:`input_sampling`.

        Args:
            field: Complex focal fields.
            perturbation: The bench state (default :attr:`perturbation`), or one per entry of the
                field's first dimension (training draws one per aberration realisation).
        """
        n_in = self.input_sampling.n
        if field.shape[-2:] != (n_in, n_in):
            raise ValueError(
                f"field must end in ({n_in}, {n_in}) (the network's input grid for "
                f"{self.config.describe()}), got {tuple(field.shape)}; build it with the sensor's "
                "Telescope (PistonSensor(network).telescope)"
            )
        if not torch.is_complex(field):
            raise TypeError(f"field must be complex, got {field.dtype}")
        double = field.dtype == torch.complex128
        if perturbation is None or isinstance(perturbation, Perturbation):
            p = self.perturbation if perturbation is None else perturbation
            if p is not self.perturbation:
                self.check_perturbation(p)
            t = self.layer_transmissions(p, centred=True).to(field.dtype)
            h = self.transfer_functions(p, double).to(field.dtype)
            flat = field.reshape(-1, n_in, n_in)
            chunk = self._cpu_chunk(field.device, max(h.shape[-1], n_in), field.element_size())
            if chunk < flat.shape[0] and not torch.is_grad_enabled():
                # A few samples at a time stay in the CPU's cache: about twice as fast at 400 x 400 here, and
                # bit for bit the same (each sample's FFTs are computed alike). With autograd the batch goes
                # at once, so the gradients keep the summation order of one batch.
                out = torch.cat([self._propagate(part, t, h) for part in flat.split(chunk)])
                return out.reshape(*field.shape[:-2], *out.shape[-2:])
            return self._propagate(field, t, h)
        draws = list(perturbation)
        if len(draws) != field.shape[0]:
            raise ValueError(f"{len(draws)} perturbations for a batch of {field.shape[0]}; give one per entry "
                             "of the field's first dimension")
        for p in draws:
            self.check_perturbation(p)
        t = torch.stack([self.layer_transmissions(p, centred=True) for p in draws]).to(field.dtype)  # (G, M, n, n)
        h = torch.stack([self.transfer_functions(p, double) for p in draws]).to(field.dtype)  # (G, M, P, P)
        extra = (1,) * (field.ndim - 3)  # broadcast each draw over the field's middle dimensions
        return self._propagate(field, t.reshape(t.shape[0], *extra, *t.shape[1:]).movedim(-3, 0),
                               h.reshape(h.shape[0], *extra, *h.shape[1:]).movedim(-3, 0))

    def _propagate(self, field: torch.Tensor, t: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The layers and gaps; ``t[i]`` and ``h[i]`` broadcast against the field."""
        if self.config.pixels != "square":
            for i in range(self.config.n_layers):
                field = apply_transfer_function(field * t[i], h[i])
            return field
        # Every field stays in the focal field's centred order (origin at index n / 2) and the plates come
        # centred too (layer_transmissions(centred=True)): rolling a field by half the even grid multiplies its
        # spectrum by (-1)^(ky + kx), and the factor that a roll before each FFT would put in cancels the one
        # that the roll after the next inverse FFT would, so no field is ever rolled.
        q, p = self.product_n, self.propagation_n
        u = field
        spectrum = None
        for i in range(self.config.n_layers):
            if spectrum is not None:  # band-limited field of the last gap, interpolated exactly
                u = _BandToGrid.apply(spectrum, q)
            spectrum = _GridToBand.apply(u * t[i], p) * h[i]
        # The spectrum is Q-normalised: ifft2 on the P grid (which divides by P^2, not Q^2) gives the field's
        # samples times 4; unit energy on the P grid (a quarter of the samples of the product grid) needs x 2.
        return crop_to(torch.fft.ifft2(spectrum) / 2, self.output_sampling.n)

    def square_pass_reference(self, field: torch.Tensor, perturbation: Perturbation | None = None) -> torch.Tensor:
        """The square model's pass on one bench state (default :attr:`perturbation`) written out plainly, for
        tests and benchmarks: plates in FFT order, every field rolled to FFT order and back, the crops and the
        zero padding through autograd's own slicing. :meth:`forward` must equal it (to the plates' complex64
        rounding) and is faster."""
        if self.config.pixels != "square":
            raise ValueError(f"square_pass_reference is the square model's; this network is {self.config.describe()}")
        t = self.layer_transmissions(perturbation).to(field.dtype)
        h = self.transfer_functions(perturbation, double=field.dtype == torch.complex128).to(field.dtype)
        q, p = self.product_n, self.propagation_n
        u, spectrum = torch.fft.ifftshift(field, dim=(-2, -1)), None
        for i in range(self.config.n_layers):
            if spectrum is not None:
                u = torch.fft.ifft2(_pad_spectrum(spectrum, q))
            spectrum = _crop_spectrum(torch.fft.fft2(u * t[i]), p) * h[i]
        return crop_to(torch.fft.fftshift(torch.fft.ifft2(spectrum), dim=(-2, -1)) / 2, self.output_sampling.n)

    @staticmethod
    def _cpu_chunk(device: torch.device, n_padded: int, element_bytes: int) -> int:
        """Samples per chunk of a gradient-free CPU pass (``CPU_CHUNK_BYTES`` of padded field); a
        GPU takes the whole batch."""
        if device.type != "cpu":
            return 1 << 62
        return max(1, CPU_CHUNK_BYTES // (n_padded * n_padded * element_bytes))

    def region_energies(self, output_field: torch.Tensor) -> torch.Tensor:
        """Energy on each region ``(..., n_regions)`` of an output field ``(..., n_out, n_out)``."""
        return torch.einsum("...yx,kyx->...k", output_field.abs() ** 2, self.region_masks.to(output_field.real.dtype))

    def level_maps(self) -> torch.Tensor:
        """``(M, N, N)`` uint8 fabrication levels of the design phases."""
        return phase_to_levels(self.phase.detach(), self.config.phase_levels)

    def in_model(self, pixels: str, subpixels: int, margin_m: float = GAP_MARGIN_M) -> DiffractiveNetwork:
        """The same layers read with another pixel model, in a window that stays wrap-free for the
        new grid's steepest light over the longest gap plus ``margin_m`` (grown, never shrunk)."""
        tel, cfg = self.telescope, self.config
        longest = max(cfg.layer_spacing_m, cfg.output_m) + margin_m
        pad = max(cfg.pad_factor, minimum_pad_factor(subpixels * tel.grid_n, tel.focal_pitch_m / subpixels,
                                                     max(self.wavelengths_m), longest, at_least=1.0))
        return self.clone(replace(cfg, pixels=pixels, subpixels=subpixels, pad_factor=pad))

    def clone(self, config: NetworkConfig | None = None, telescope: TelescopeConfig | None = None
              ) -> DiffractiveNetwork:
        """A copy with the same phases and no perturbation, in ``config``'s model and ``telescope``'s
        optics if given (e.g. the same layers read with another pixel model:
        ``net.clone(replace(net.config, pixels=..., subpixels=...))``; the grid must stay the same)."""
        cfg = replace(self.config) if config is None else config
        tel = self.telescope if telescope is None else telescope
        other = DiffractiveNetwork(tel, cfg, torch.Generator().manual_seed(0))
        other.load_state_dict(self.state_dict())
        other.quantized = self.quantized
        return other.to(self.phase.device)


class _GridToBand(torch.autograd.Function):
    """``crop(fft2(u), p)``: the ``p x p`` lowest frequencies of fields on the product grid. Its gradient is the
    adjoint, ``Q^2 ifft2(pad(g))``, computed directly: autograd through the crop's slices and concatenations
    would allocate and add several full-size zero arrays per layer. (Reverse mode only: no ``jvp``, no vmap.)"""

    @staticmethod
    def forward(ctx: Any, u: torch.Tensor, p: int) -> torch.Tensor:
        ctx.q = u.shape[-1]
        return _crop_spectrum(torch.fft.fft2(u), p)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return torch.fft.ifft2(_pad_spectrum(grad, ctx.q), norm="forward"), None  # the unscaled inverse: Q^2 ifft2


class _BandToGrid(torch.autograd.Function):
    """``ifft2(pad(spectrum, q))``: a band-limited field on the product grid; its gradient is the adjoint,
    ``crop(fft2(g)) / Q^2``."""

    @staticmethod
    def forward(ctx: Any, spectrum: torch.Tensor, q: int) -> torch.Tensor:
        ctx.p = spectrum.shape[-1]
        return torch.fft.ifft2(_pad_spectrum(spectrum, q))

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return _crop_spectrum(torch.fft.fft2(grad, norm="forward"), ctx.p), None  # fft2 / Q^2


def _crop_spectrum(spectrum: torch.Tensor, p: int) -> torch.Tensor:
    """The ``p x p`` lowest frequencies of an FFT-ordered spectrum (``p`` even), still FFT-ordered."""
    half = p // 2
    rows = torch.cat([spectrum[..., :half, :], spectrum[..., -half:, :]], dim=-2)
    return torch.cat([rows[..., :half], rows[..., -half:]], dim=-1)


def _pad_spectrum(spectrum: torch.Tensor, q: int) -> torch.Tensor:
    """Inverse of :func:`_crop_spectrum`: zeros at the frequencies above the ``p x p`` band."""
    p = spectrum.shape[-1]
    half = p // 2
    out = spectrum.new_zeros(*spectrum.shape[:-2], q, q)
    out[..., :half, :half] = spectrum[..., :half, :half]
    out[..., :half, -half:] = spectrum[..., :half, -half:]
    out[..., -half:, :half] = spectrum[..., -half:, :half]
    out[..., -half:, -half:] = spectrum[..., -half:, -half:]
    return out


def _shift(layer: torch.Tensor, dy: int, dx: int, fill: float = 0.0) -> torch.Tensor:
    """Shift a ``(n, n)`` map by whole samples; vacated samples get ``fill`` (0: the opaque holder)."""
    n = layer.shape[-1]
    out = torch.full_like(layer, fill)
    ys = slice(max(dy, 0), n + min(dy, 0))
    xs = slice(max(dx, 0), n + min(dx, 0))
    yd = slice(max(-dy, 0), n + min(-dy, 0))
    xd = slice(max(-dx, 0), n + min(-dx, 0))
    out[ys, xs] = layer[yd, xd]
    return out


__all__ = [
    "PIXEL_MODELS",
    "DiffractiveNetwork",
    "NetworkConfig",
    "phase_to_levels",
    "quantize_phase",
    "straight_through_quantize",
    "subpixel_weights",
]
