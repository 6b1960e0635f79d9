"""Training the diffractive piston sensor with the quantiser in the loop.

The recipe is the paper's (AMSGrad, learning rate 0.01, batch 64, 8000 training pistons) with
two changes that trials here measured to matter (docs/PHYSICS.md): the 8-level quantiser sits in the
forward pass (straight-through gradient), and the learning rate decays on a cosine.

Every step uses the linearity theorem: the network sees only the sub-aperture fields of the
step's distinct aberration realisations (two passes each), and the region energies, or the
output intensities for the eq. (7) loss, of every piston in the batch follow exactly.

Losses:

* ``"ce"`` (default): cross-entropy over the ten regions with logits ``T * E_k / sum_j E_j``
  (``T = 150``: the fractions differ by a few per cent between neighbours, and a cooler softmax
  trains to a lower accuracy: 98.6 % at T = 150 against 88 % at T = 20 in a trial here).
* ``"template"``: squared distance of the region fractions from the ideal ten-step
  interferometer ``(1 + cos(phi - theta_k)) / K``, ``theta_k`` at the bin centres.
* ``"mse"``: the paper's eq. (7), the mean squared error between the output intensity and the
  ideal pattern (uniform light on the target region), both normalised to unit sum so that the
  loss is of order one (raw intensities of ~1e-6 per pixel train nothing under Adam).

A two-wavelength network (``NetworkConfig.second_wavelength_m``) adds the same loss in its second band,
on the step's aberrations and bench states, each band on its own piston phase (:func:`band_loss`).

Every loss adds ``efficiency_weight * -log(sum_k E_k)``, which keeps light on the photodiodes,
and ``edge_weight * edge_offset_loss``, which places each subrange edge where its two regions'
responses cross (it took a 3-epoch run from 98.6 % to 99.9 % here); ``edge_common_weight *
edge_common_loss`` weighs on its own the part of that shift common to a draw's ten edges, which no
photodiode gains can move (off by default); ``crb_weight * crb_loss`` weighs the logarithm of each draw's
Cramer-Rao ratio, the continuous readout's photon-noise bound over the ideal two-beam limit, which the light
term sets only in part: the bound also falls with the modulation (off by default); ``zero_point_weight *
zero_point_loss`` weighs each draw's zero-point error, where its continuous readout with the design
calibration reads zero piston: the floor of a loop on that readout (off by default; each step then also runs
the design bench).

With ``train_gains`` the photodiode gains of the brightest-region decision
(:attr:`odnn.regions.RegionLayout.gains`) are trained with the layers: the ``"ce"`` logits and the edge
term read the weighted energies ``g_k E_k`` (the light term reads the light), and the trained gains
are written into the network's region layout after every epoch.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch
from tqdm.auto import tqdm

from .checks import require_in_range, require_int, require_non_negative, require_positive
from .data import PistonDataset, label_of, make_dataset, wrap_waves
from .io import atomic_path
from .network import DiffractiveNetwork, NetworkConfig
from .perturbation import Perturbation, PerturbationRanges, draw_perturbations, predicted_piston_bias_waves
from .readout import fisher_information, lock_bias_waves
from .sensor import PistonSensor, SensorResponse, brightest_region
from .telescope import TelescopeConfig

#: Piston phases of :func:`crb_loss`'s mean over a wave: the energies are first harmonics of the phase, so
#: ``1 / I`` is smooth and the mean converges fast (on the shipped sensor 16 phases give the 720 of
#: :func:`odnn.readout.cramer_rao_rms_waves` to 1e-5, 32 to 1e-9).
CRB_LOSS_PHASES = 64


@dataclass(frozen=True)
class TrainConfig:
    """How to train a sensor.

    Attributes:
        epochs: Passes over the training pistons.
        batch_size: Pistons per step (paper: 64).
        learning_rate: Initial AMSGrad learning rate (paper: 0.01).
        cosine_decay: Decay the learning rate to zero on a cosine over the run.
        loss: ``"ce"`` (region cross-entropy) or ``"mse"`` (paper's eq. (7)).
        ce_temperature: Scale of the region-fraction logits of the ``"ce"`` loss.
        efficiency_weight: Weight of the light-on-detectors term.
        edge_weight: Weight of :func:`edge_offset_loss`, the squared distance of each subrange
            edge from the crossing of its two regions' responses.
        edge_common_weight: Weight of :func:`edge_common_loss`, the squared mean of those distances over
            the edges of each aberration draw (0: off).
        crb_weight: Weight of :func:`crb_loss`, the mean over the aberration draws of the logarithm of
            the continuous readout's Cramer-Rao ratio (``crb_ratio`` of :func:`odnn.evaluation.evaluate`;
            0: off).
        zero_point_weight: Weight of :func:`zero_point_loss`, the squared zero-point error of each draw's
            continuous readout with the design calibration, which a loop on that readout holds (0: off;
            on, every step also runs the design bench, two more passes).
        aberration_waves: RMS Zernike aberration per sub-aperture drawn during training.
        aberration_groups: Distinct aberration realisations per batch (each shared by
            ``batch_size / aberration_groups`` pistons; costs two passes each).
        aberration_rms_uniform: Scale each realisation's RMS by a factor uniform in [0, 1), so that
            training sees every strength from the clean bench up to ``aberration_waves``, instead of
            exactly ``aberration_waves`` in every draw (the default).
        aberration_rms_uniform_fraction: With ``aberration_rms_uniform``, the share of realisations
            so scaled; the others keep exactly ``aberration_waves`` (1: all scaled).
        samples_per_subrange: Pistons per subrange before the split (paper: 1000).
        train_fraction: Training share of each subrange (paper: 0.8).
        init_phase_range: Initial phases are uniform in ``[0, init_phase_range * 2 pi)``: 1 is
            fully random (light scattered over the whole window), 0 starts from flat layers.
        init_sensor: Start from the layers of this sensor file instead (a warm start, e.g. from
            a sensor trained in a cheaper model); ``None`` for the random or flat start.
        seed: Seed of initial phases, data, batch order and aberrations.
        shift_neurons: Vaccination (all ranges off by default, the paper's recipe): every
            aberration group of every step sees its own bench state, with each layer shifted by
            up to this many neurons along x and y (uniform; whole neurons in the point model,
            multiples of ``1 / subpixels`` in the block model, continuous for square pixels).
        gap_error_m: ... each gap changed by up to this many metres.
        image_motion_neurons: ... the focal image moved by up to this many neurons along x and y.
        level_error: ... each layer's levels etched up to this fraction too deep or too shallow.
        phase_noise_rad: ... an independent Gaussian phase error of this RMS on every neuron.
        wavelength_error_m: ... the wavelength detuned by up to this many metres.
        perturbation_probability: Chance that each kind of error is present in a draw (1: every
            kind at once; smaller values mix single errors, combinations and the design).
        train_gains: Train the photodiode gains with the layers (``"ce"`` loss, one band), from the
            warm start's gains or equal gains, at ``gain_learning_rate``.
        gain_learning_rate: Learning rate of the log-gains (on the same cosine as the layers'). The
            relative slope of ``E_k`` at a crossing is about ``m pi / K`` (``m`` the modulation), so a
            1.5 % change of one gain moves its crossings by a tenth of a bin: the gains need steps far
            smaller than the phases' (default a tenth of the layers' default rate).

    A shift of layer 1 or of the image along the baseline reads as a piston (docs/PHYSICS.md); for
    those draws the target subrange is that of the piston plus its predicted bias, so the network
    learns to absorb everything else the shift does.
    """

    epochs: int = 12
    batch_size: int = 64
    learning_rate: float = 0.01
    cosine_decay: bool = True
    loss: str = "ce"
    ce_temperature: float = 150.0
    efficiency_weight: float = 0.1
    edge_weight: float = 100.0
    edge_common_weight: float = 0.0
    crb_weight: float = 0.0
    zero_point_weight: float = 0.0
    aberration_waves: float = 0.0
    aberration_groups: int = 4
    aberration_rms_uniform: bool = False
    aberration_rms_uniform_fraction: float = 1.0
    samples_per_subrange: int = 1000
    train_fraction: float = 0.8
    init_phase_range: float = 1.0
    init_sensor: str | None = None
    seed: int = 0
    shift_neurons: float = 0.0
    gap_error_m: float = 0.0
    image_motion_neurons: float = 0.0
    level_error: float = 0.0
    phase_noise_rad: float = 0.0
    wavelength_error_m: float = 0.0
    perturbation_probability: float = 1.0
    train_gains: bool = False
    gain_learning_rate: float = 0.001

    def __post_init__(self) -> None:
        require_int("epochs", self.epochs, minimum=1)
        require_int("batch_size", self.batch_size, minimum=1)
        require_positive("learning_rate", self.learning_rate)
        if self.loss not in ("ce", "template", "mse"):
            raise ValueError(f"loss must be 'ce', 'template' or 'mse', got {self.loss!r}")
        require_positive("ce_temperature", self.ce_temperature)
        require_non_negative("efficiency_weight", self.efficiency_weight)
        require_non_negative("edge_weight", self.edge_weight)
        require_non_negative("edge_common_weight", self.edge_common_weight)
        require_non_negative("crb_weight", self.crb_weight)
        require_non_negative("zero_point_weight", self.zero_point_weight)
        require_in_range("aberration_waves", self.aberration_waves, 0.0, 0.5)
        require_int("aberration_groups", self.aberration_groups, minimum=1)
        if self.batch_size % self.aberration_groups:
            raise ValueError(
                f"batch_size {self.batch_size} must be a multiple of aberration_groups "
                f"{self.aberration_groups}"
            )
        if self.aberration_rms_uniform and self.aberration_waves == 0:
            raise ValueError("aberration_rms_uniform needs aberration_waves > 0 (the largest RMS of the draws); "
                             "set aberration_waves or drop aberration_rms_uniform")
        require_in_range("aberration_rms_uniform_fraction", self.aberration_rms_uniform_fraction, 0.0, 1.0,
                         "", "pass the share of realisations whose RMS is drawn (1: all)", low_open=True)
        if self.aberration_rms_uniform_fraction < 1 and not self.aberration_rms_uniform:
            raise ValueError("aberration_rms_uniform_fraction < 1 needs aberration_rms_uniform (it says which share "
                             "of the realisations has its RMS drawn); set both or drop the fraction")
        require_int("samples_per_subrange", self.samples_per_subrange, minimum=2)
        require_in_range("init_phase_range", self.init_phase_range, 0.0, 1.0)
        _ = self.perturbation_ranges  # validates the vaccination ranges
        require_positive("gain_learning_rate", self.gain_learning_rate)
        if self.train_gains and self.loss != "ce":
            raise ValueError(f"train_gains needs loss='ce' (the gains weigh the cross-entropy's energies), got "
                             f"loss={self.loss!r}; drop train_gains or use the 'ce' loss")
        if self.init_sensor is not None and self.init_phase_range != 1.0:
            raise ValueError(f"init_phase_range={self.init_phase_range} has no effect with init_sensor (the warm "
                             "start sets every phase); drop one of the two")

    @property
    def perturbation_ranges(self) -> PerturbationRanges:
        """The vaccination ranges as one record."""
        return PerturbationRanges(self.shift_neurons, self.gap_error_m, self.image_motion_neurons,
                                  self.level_error, self.phase_noise_rad, self.wavelength_error_m,
                                  self.perturbation_probability)


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    network: DiffractiveNetwork
    history: list[dict] = field(default_factory=list)
    seconds: float = 0.0


def pick_device(device: str | torch.device | None = "auto") -> torch.device:
    """``"auto"`` picks CUDA when available, else the CPU."""
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def cpu_model() -> str:
    """The processor's model name (``/proc/cpuinfo`` where there is one), else what :mod:`platform` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and ":" in line:
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_description() -> str:
    """One line naming the machine a result came from, with the vector kernels torch runs on it.

    Training is deterministic on one machine, but torch picks its CPU kernels by instruction set
    (``torch.backends.cpu.get_cpu_capability()``: AVX2, AVX512, ...; ``ATEN_CPU_CAPABILITY`` forces one), and
    kernels of another width round differently: a long run on another machine ends in another sensor of the
    same recipe (docs/PHYSICS.md, "That chain end to end, on two machines"). The line names both."""
    gpu = f", CUDA {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    return (f"{platform.system()} {platform.machine()} ({cpu_model()}), {os.cpu_count()} CPUs, torch "
            f"{torch.__version__} ({torch.backends.cpu.get_cpu_capability()} kernels), "
            f"{torch.get_num_threads()} threads{gpu}")


def region_logits(energies: torch.Tensor, temperature: float) -> torch.Tensor:
    """Logits of the ``"ce"`` loss from region energies ``(..., K)``."""
    return temperature * energies / energies.sum(-1, keepdim=True).clamp_min(1e-12)


def batch_loss(
    sensor: PistonSensor,
    outputs: torch.Tensor,
    phi_rad: torch.Tensor,
    labels: torch.Tensor,
    group: torch.Tensor,
    config: TrainConfig,
    progress: float = 1.0,
    edges_rad: torch.Tensor | None = None,
    gains: torch.Tensor | None = None,
    calibration: SensorResponse | None = None,
    bias_waves: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Loss and region energies of a batch from the sub-aperture outputs (linearity theorem).

    Args:
        sensor: The sensor being trained.
        outputs: ``(G, 2, n, n)`` outputs of each group's sub-aperture fields.
        phi_rad: ``(B,)`` piston phases of the light (at its wavelength).
        labels: ``(B,)`` target regions.
        group: ``(B,)`` index of each sample's aberration realisation in ``outputs``.
        config: Loss settings.
        progress: Fraction of the run done, in [0, 1] (ramps the edge term).
        edges_rad: ``(G, K)`` phase of the light at each subrange's upper edge for each group's
            bench state (default: the design's, :func:`subrange_edges_rad`).
        gains: ``(K,)`` photodiode gains that weigh the energies of the ``"ce"`` logits and of the edge
            term (None: equal gains); the returned energies are the light's.
        calibration: The design bench's response (batch 1), needed by the zero-point term.
        bias_waves: ``(G,)`` piston bias each group's bench state predicts (None: none), which the
            zero-point term expects its readout to read at zero piston.
    """
    response = sensor.response_from_outputs(outputs)
    a, b, c = response.a[group], response.b[group], response.c[group]  # (B, K)
    cos, sin = torch.cos(phi_rad)[:, None], torch.sin(phi_rad)[:, None]
    energies = a + b * cos + c * sin  # (B, K), exact
    efficiency = -config.efficiency_weight * torch.log(energies.sum(-1).clamp_min(1e-12)).mean()
    weighted, decided = energies, response
    if gains is not None:
        if config.loss != "ce":
            raise ValueError(f"gains weigh the 'ce' loss only, got loss={config.loss!r}")
        g = gains.to(energies.dtype)
        weighted, decided = energies * g, SensorResponse(response.a * g, response.b * g, response.c * g)
    if config.edge_weight:
        efficiency = efficiency + config.edge_weight * progress * edge_offset_loss(decided, edges_rad)
    if config.edge_common_weight:
        efficiency = efficiency + config.edge_common_weight * progress * edge_common_loss(decided, edges_rad)
    if config.crb_weight:
        efficiency = efficiency + config.crb_weight * crb_loss(response)
    if config.zero_point_weight:
        if calibration is None:
            raise ValueError("zero_point_weight needs the design bench's response: pass calibration= (the "
                             "response of the unperturbed, unaberrated network)")
        efficiency = efficiency + config.zero_point_weight * progress * zero_point_loss(response, calibration,
                                                                                        bias_waves)
    if config.loss == "ce":
        logits = region_logits(weighted, config.ce_temperature)
        loss = torch.nn.functional.cross_entropy(logits.float(), labels)
        return loss + efficiency, energies
    if config.loss == "template":
        k = energies.shape[-1]
        fractions = energies / energies.sum(-1, keepdim=True).clamp_min(1e-12)
        theta = 2 * math.pi * (-0.5 + (torch.arange(k, device=energies.device, dtype=energies.dtype) + 0.5) / k)
        target = (1 + torch.cos(phi_rad[:, None].to(energies.dtype) - theta)) / k
        loss = (k * (fractions - target)).pow(2).mean(-1).mean()
        return loss + efficiency, energies
    # eq. (7): per-pixel intensity of every sample from the two outputs of its group.
    o0, o1 = outputs[:, 0], outputs[:, 1]
    base = (o0.abs() ** 2 + o1.abs() ** 2)[group]  # (B, N, N)
    cross = (o0.conj() * o1)[group]
    intensity = base + 2 * (cross.real * cos[..., None] - cross.imag * sin[..., None])
    intensity = intensity / intensity.sum(dim=(-2, -1), keepdim=True)
    masks = sensor.network.region_masks
    target = masks[labels] / masks[labels].sum(dim=(-2, -1), keepdim=True)
    loss = ((intensity - target) ** 2).sum(dim=(-2, -1)) / (target**2).sum(dim=(-2, -1))
    return loss.mean(), energies


def subrange_edges_rad(k: int, device: torch.device | None = None, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``(K,)`` design phase of the upper edge of each subrange (edge ``k`` between ``k`` and ``k + 1``)."""
    width = 2 * math.pi / k
    return -math.pi + width * torch.arange(1, k + 1, device=device, dtype=dtype)


def edge_offsets(response: SensorResponse, edges_rad: torch.Tensor | None = None) -> torch.Tensor:
    """Signed distance ``(G, K)``, in bin widths, of each subrange edge from where its two regions cross.

    With the exact response, the energies of regions ``k`` and ``k + 1`` differ by
    ``f(phi) = da + db cos(phi) + dc sin(phi)``; to first order they cross ``f(phi_e) / f'(phi_e)``
    away from the edge ``phi_e`` between subranges ``k`` and ``k + 1``.
    """
    k = response.a.shape[-1]
    width = 2 * math.pi / k
    edges = subrange_edges_rad(k, response.a.device, response.a.dtype) if edges_rad is None else edges_rad
    nxt = torch.remainder(torch.arange(k, device=response.a.device) + 1, k)  # edge k lies between k, k+1
    da = response.a - response.a[:, nxt]
    db = response.b - response.b[:, nxt]
    dc = response.c - response.c[:, nxt]
    f = da + db * torch.cos(edges) + dc * torch.sin(edges)
    df = -db * torch.sin(edges) + dc * torch.cos(edges)
    return f / (df.abs() + 1e-3 * response.a.mean(-1, keepdim=True)) / width


def _saturated_square(offset: torch.Tensor) -> torch.Tensor:
    """``offset^2``, Cauchy-saturated at a tenth of a bin: a misplaced layout (offsets of bins, which the
    cross-entropy fixes) neither dominates nor sends huge gradients."""
    scale = 0.1
    return scale**2 * torch.log1p((offset / scale) ** 2)


def edge_offset_loss(response: SensorResponse, edges_rad: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared distance, in bin widths, of each subrange edge from where its two regions cross
    (:func:`edge_offsets`). Every piston between an edge and its crossing is misclassified, so this is
    the loss that argmax accuracy feels once the layout of the regions is right (the cross-entropy
    finds that layout)."""
    return _saturated_square(edge_offsets(response, edges_rad)).mean()


def edge_common_loss(response: SensorResponse, edges_rad: torch.Tensor | None = None) -> torch.Tensor:
    """Squared mean over the ``K`` edges of each row's :func:`edge_offsets` (bin widths), averaged over
    the rows (aberration draws). Photodiode gains calibrated in place on a bench place its edges against
    each other, but their ratios multiply to one around the ring and cannot move every edge the same
    way: this common part is what such a calibration leaves (:func:`odnn.evaluation.in_place_per_bench_metrics`)."""
    return _saturated_square(edge_offsets(response, edges_rad).mean(-1)).mean()


def crb_loss(response: SensorResponse, n_phi: int = CRB_LOSS_PHASES) -> torch.Tensor:
    """Mean over the rows (aberration draws) of ``log crb_ratio``: the RMS over a uniform piston of the
    continuous readout's Cramer-Rao bound for Poisson counts, over the ideal two-beam limit
    ``1 / (2 pi sqrt(N))``, from the exact response (energies as fractions of the entering light).

    Per entering photon the Fisher information is ``I(phi) = sum_k E_k'(phi)^2 / E_k(phi)``
    (:func:`odnn.readout.fisher_information`), 1 for the ideal two-beam measurement, so the ratio is
    ``sqrt(mean_phi 1 / I(phi))``, on ``n_phi`` phases from ``-pi`` (the grid of
    :func:`odnn.readout.cramer_rao_rms_waves`). Light lost off the regions and fringes of low modulation
    both raise it; the light term sees only the first.
    """
    phi = torch.linspace(-math.pi, math.pi, n_phi + 1, device=response.a.device, dtype=response.a.dtype)[:-1]
    fisher = fisher_information(response, phi.expand(response.a.shape[0], n_phi), 1.0)  # (G, T) per photon
    return 0.5 * torch.log((1.0 / fisher.clamp_min(1e-12)).mean(-1)).mean()


def zero_point_loss(response: SensorResponse, calibration: SensorResponse,
                    bias_waves: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over the rows (aberration draws) of the squared zero-point error, in bin widths and
    Cauchy-saturated as the edge terms are: where each draw's continuous readout with the design
    ``calibration`` reads zero piston (:func:`odnn.readout.lock_bias_waves`, the floor of a loop on
    that readout), less the piston bias ``bias_waves`` ``(G,)`` its bench state predicts (None: none).

    The edge terms place the decisions of the brightest region; this one places the phase that the
    least-squares readout, and every controller built on it, holds.
    """
    error = lock_bias_waves(response, calibration)
    if bias_waves is not None:
        error = wrap_waves(error - bias_waves.to(error))
    return _saturated_square(error * response.a.shape[-1]).mean()


def shift_step(net_config: NetworkConfig) -> float:
    """The lateral-shift resolution of a pixel model, in neurons (0: any shift is exact)."""
    if net_config.pixels == "square":
        return 0.0
    return 1.0 / net_config.subpixels


def vaccinated_targets(draws: list[Perturbation], telescope: TelescopeConfig, waves: torch.Tensor,
                       group: torch.Tensor, k: int
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Labels, light phases ``(B,)``, subrange-edge phases ``(G, K)`` and predicted piston biases
    ``(G,)`` (waves) of a batch whose groups see the bench states ``draws``: the target of a piston
    ``p`` is the subrange of ``p`` plus the piston bias its bench state predicts, and the light's
    phase is ``2 pi p / lambda``."""
    (x0, y0), (x1, y1) = telescope.aperture_centers_m[:2]
    bias = torch.tensor([predicted_piston_bias_waves(d, (x1 - x0, y1 - y0), telescope.focal_pitch_m,
                                                     telescope.wavelength_m, telescope.focal_length_m)
                         for d in draws], dtype=torch.float64)  # (G,) waves
    ratio = torch.tensor([telescope.wavelength_m / (d.wavelength_m or telescope.wavelength_m) for d in draws],
                         dtype=torch.float64)  # (G,) lambda_design / lambda
    labels = label_of(waves + bias[group], k)
    phi = 2 * math.pi * waves * ratio[group]
    edges = (subrange_edges_rad(k)[None, :] - 2 * math.pi * bias[:, None]) * ratio[:, None]
    return labels, phi, edges, bias


def band_loss(sensor: PistonSensor, band: int, aberrations_m: torch.Tensor | None, draws: list[Perturbation] | None,
              waves: torch.Tensor, group: torch.Tensor, config: TrainConfig, progress: float) -> torch.Tensor:
    """The loss of a further band of a two-wavelength sensor on the step's aberrations and bench states.

    Each band classifies its own piston phase, so the band trains on the batch's pistons read as
    waves of its own wavelength (the labels, edges and vaccinated targets of that band; the
    linearity theorem makes every phase exact): two more network passes per aberration group.
    """
    network, telescope = sensor.network, sensor.network.telescope
    wavelength = sensor.wavelengths_m[band]
    count = 1 if aberrations_m is None and draws is None else int(group.max()) + 1
    benches = sensor.band_perturbation(band, list(draws) if draws is not None else [network.perturbation] * count)
    labels, phi, edges, _ = vaccinated_targets(benches, replace(telescope, wavelength_m=wavelength), waves, group,
                                               network.config.regions.n_regions)
    outputs = network(sensor.subaperture_fields(aberrations_m, benches), benches)
    dev = outputs.device
    loss, _ = batch_loss(sensor, outputs, phi.to(dev), labels.to(dev), group.to(dev), config, progress, edges.to(dev))
    return loss


def initial_phases(path: str, network: DiffractiveNetwork) -> tuple[torch.Tensor, tuple[float, ...] | None]:
    """The design phases and photodiode gains (None: equal) of a sensor file, for a warm start of
    ``network`` (same grid and layers)."""
    from .sensor_io import load_network

    source = load_network(path)
    if source.phase.shape != network.phase.shape or source.config.phase_levels != network.config.phase_levels:
        raise ValueError(f"init_sensor {path} has layers {tuple(source.phase.shape)} with "
                         f"{source.config.phase_levels} levels; this network needs {tuple(network.phase.shape)} "
                         f"with {network.config.phase_levels}")
    if source.telescope != network.telescope or (source.amplitude_logit is None) != (network.amplitude_logit is None):
        raise ValueError(f"init_sensor {path} was built for another telescope or amplitude setting than this "
                         "network; warm-start from a sensor of the same geometry")
    return source.phase.detach(), source.config.regions.gains


def _gains(log_gains: torch.Tensor) -> torch.Tensor:
    """The photodiode gains ``exp(log_gains)`` scaled to geometric mean 1 (as :func:`odnn.readout.fit_region_gains`
    returns them)."""
    return torch.exp(log_gains - log_gains.mean())


def _with_gains(network: DiffractiveNetwork, log_gains: torch.Tensor) -> None:
    """Write :func:`_gains` into the network's region layout."""
    gains = tuple(float(g) for g in _gains(log_gains.detach().cpu().double()))
    network.config = replace(network.config, regions=replace(network.config.regions, gains=gains))


@torch.no_grad()
def accuracy_no_aberration(sensor: PistonSensor, waves: torch.Tensor, labels: torch.Tensor, band: int = 0) -> float:
    """Argmax accuracy on pistons (waves of the band's wavelength) without aberration (exact, two network
    passes)."""
    response: SensorResponse = sensor.calibrate(perturbation=sensor.band_perturbation(band))
    energies = response.energies(2 * math.pi * waves.to(sensor.device))
    return (sensor.brightest(energies).cpu() == labels).double().mean().item()


def _save_checkpoint(path: Path, network: DiffractiveNetwork, optimizer: torch.optim.Optimizer,
                     scheduler: torch.optim.lr_scheduler.LRScheduler | None, epoch: int, history: list[dict],
                     telescope: TelescopeConfig, net_cfg: NetworkConfig, train_cfg: TrainConfig,
                     seconds: float, log_gains: torch.Tensor | None = None) -> None:
    payload = {
        "format": "odnn-checkpoint",
        "epoch": epoch,
        "network_state": network.state_dict(),
        "optimizer_state": optimizer.state_dict(),
        "scheduler_state": scheduler.state_dict() if scheduler is not None else None,
        "history": history,
        "telescope": asdict(telescope),
        "network_config": asdict(net_cfg),
        "train_config": asdict(train_cfg),
        "seconds": seconds,
        "log_gains": None if log_gains is None else log_gains.detach().cpu(),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | os.PathLike[str]) -> dict:
    """Read a training checkpoint written by :func:`train`; clear errors when it is bad."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist; start without --resume")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise ValueError(f"checkpoint {path} is corrupt or truncated ({type(exc).__name__}); "
                         "delete it and start again") from None
    if not isinstance(payload, dict) or payload.get("format") != "odnn-checkpoint":
        raise ValueError(f"{path} is not an odnn training checkpoint")
    return payload


def train(
    telescope: TelescopeConfig | None = None,
    net_config: NetworkConfig | None = None,
    config: TrainConfig | None = None,
    device: str | torch.device | None = "auto",
    checkpoint: str | os.PathLike[str] | None = None,
    resume: bool = False,
    progress: bool = True,
    dataset: PistonDataset | None = None,
    on_epoch: Callable[[dict], None] | None = None,
) -> TrainResult:
    """Train a diffractive piston sensor.

    Args:
        telescope: Telescope geometry (the paper's by default).
        net_config: Network geometry (the paper's by default).
        config: Training settings.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        checkpoint: File written atomically after every epoch (needed for ``resume``).
        resume: Continue from ``checkpoint``; its configurations must match.
        progress: Show a progress bar.
        dataset: Pistons to train on (the paper's 8000 / 2000 split by default).
        on_epoch: Called with each epoch's record, after its checkpoint is written.

    Returns:
        The trained network (quantised forward pass), the per-epoch history and the time.
    """
    telescope = telescope or TelescopeConfig()
    net_config = net_config or NetworkConfig()
    config = config or TrainConfig()
    dev = pick_device(device)
    if resume and checkpoint is None:
        raise ValueError("resume=True needs a checkpoint path")
    data = dataset or make_dataset(config.samples_per_subrange, config.train_fraction,
                                   net_config.regions.n_regions, config.seed)
    if data.train_labels.max() >= net_config.regions.n_regions:
        raise ValueError("dataset labels exceed the number of regions")
    torch.manual_seed(config.seed)  # entry point: also seeds any library-internal randomness
    network = DiffractiveNetwork(telescope, net_config, torch.Generator().manual_seed(config.seed))
    if config.train_gains and len(network.wavelengths_m) > 1:
        raise ValueError("train_gains trains the gains of one band's photodiodes; this network reads "
                         f"{len(network.wavelengths_m)} bands: drop train_gains")
    start_gains = None
    with torch.no_grad():
        if config.init_sensor is not None:
            phases, start_gains = initial_phases(config.init_sensor, network)
            network.phase.copy_(phases)
        else:
            network.phase.mul_(config.init_phase_range)
    network = network.to(dev)
    sensor = PistonSensor(network, device=dev)
    groups_of_parameters: list[dict] = [{"params": list(network.parameters())}]
    log_gains = None
    if config.train_gains:
        start = torch.zeros(net_config.regions.n_regions, dtype=torch.float64) if start_gains is None else \
            torch.log(torch.tensor(start_gains, dtype=torch.float64))
        log_gains = torch.nn.Parameter(start.to(dev))
        groups_of_parameters.append({"params": [log_gains], "lr": config.gain_learning_rate})
    optimizer = torch.optim.Adam(groups_of_parameters, lr=config.learning_rate, amsgrad=True)
    n_train = data.train_waves.numel()
    steps_per_epoch = math.ceil(n_train / config.batch_size)
    total_steps = steps_per_epoch * config.epochs
    scheduler = (torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, total_steps) / total_steps)))
        if config.cosine_decay else None)
    history: list[dict] = []
    start_epoch = 0
    seconds_before = 0.0
    if resume and checkpoint is not None and Path(checkpoint).exists():
        state = load_checkpoint(checkpoint)
        wanted = {"telescope": (asdict(telescope), asdict(TelescopeConfig())),
                  "network_config": (asdict(net_config), asdict(NetworkConfig())),
                  "train_config": (asdict(config), asdict(TrainConfig()))}
        # a field added since the checkpoint was written reads as its default (e.g. material, train_gains)
        differ = [f"{part}.{k}" for part, (now, default) in wanted.items() for k in sorted(set(now) | set(state[part]))
                  if state[part].get(k, default.get(k, "(absent)")) != now.get(k, "(absent)")]
        if differ:
            raise ValueError(f"checkpoint {checkpoint} was written with other settings ({', '.join(differ)} "
                             "differ); resume with the same options or start afresh")
        network.load_state_dict(state["network_state"])
        if log_gains is not None:
            with torch.no_grad():
                log_gains.copy_(state["log_gains"].to(dev))
            _with_gains(network, log_gains)
        optimizer.load_state_dict(state["optimizer_state"])
        if scheduler is not None and state["scheduler_state"] is not None:
            scheduler.load_state_dict(state["scheduler_state"])
        history = list(state["history"])
        start_epoch = int(state["epoch"]) + 1
        seconds_before = float(state["seconds"])
    t0 = time.perf_counter()
    bar = tqdm(total=total_steps, initial=start_epoch * steps_per_epoch, disable=not progress,
               desc="train-odnn", unit="step", file=sys.stderr, dynamic_ncols=True)
    ranges = config.perturbation_ranges
    vaccinated = ranges.active
    step_size = shift_step(net_config)
    if step_size and 0 < config.shift_neurons < step_size / 2:
        raise ValueError(f"shift_neurons={config.shift_neurons} rounds to no shift at all in the "
                         f"{net_config.describe()} model (shifts are multiples of {step_size:g} neuron); "
                         f"pass at least {step_size / 2:g}, or use pixels='square'")
    fixed_fields = sensor.subaperture_fields() if config.aberration_waves == 0 and not vaccinated else None
    k = net_config.regions.n_regions
    bands = network.wavelengths_m
    for epoch in range(start_epoch, config.epochs):
        # Per-epoch generators: resuming at an epoch reproduces the same batches and aberrations.
        gen = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
        order = torch.randperm(n_train, generator=gen)
        epoch_loss, epoch_correct = 0.0, 0
        network.train()
        for step in range(steps_per_epoch):
            idx = order[step * config.batch_size:(step + 1) * config.batch_size]
            waves = data.train_waves[idx]
            labels = data.train_labels[idx].to(dev)
            phi = 2 * math.pi * waves
            edges = bias = None
            progress_fraction = (epoch * steps_per_epoch + step) / total_steps
            if fixed_fields is None:
                groups = min(config.aberration_groups, idx.numel())
                aberr = (sensor.telescope.random_aberrations(groups, config.aberration_waves, gen)
                         if config.aberration_waves else None)
                if config.aberration_rms_uniform:  # drawn after the modes: the fixed-RMS stream is unchanged
                    scale = torch.rand(groups, 1, 1, generator=gen, dtype=aberr.dtype)
                    if config.aberration_rms_uniform_fraction < 1:  # the others keep the full RMS
                        full = torch.rand(groups, 1, 1, generator=gen) >= config.aberration_rms_uniform_fraction
                        scale = torch.where(full, torch.ones_like(scale), scale)
                    aberr = aberr * scale
                group = torch.arange(idx.numel()) % groups
                draws = draw_perturbations(ranges, groups, net_config.n_layers, telescope.wavelength_m, gen,
                                           step_size) if vaccinated else None
                if draws is not None:
                    labels, phi, edges, bias = vaccinated_targets(draws, telescope, waves, group, k)
                    labels = labels.to(dev)
                outputs = network(sensor.subaperture_fields(aberr, draws), draws)
                calibration = (sensor.response_from_outputs(network(sensor.subaperture_fields()))
                               if config.zero_point_weight else None)  # the design bench: two more passes
            else:
                aberr, draws = None, None
                outputs = network(fixed_fields)
                group = torch.zeros(idx.numel(), dtype=torch.long)
                calibration = sensor.response_from_outputs(outputs) if config.zero_point_weight else None
            gains = None if log_gains is None else _gains(log_gains)
            loss, energies = batch_loss(sensor, outputs, phi.to(dev), labels, group.to(dev), config,
                                        progress_fraction, None if edges is None else edges.to(dev), gains,
                                        calibration, None if bias is None else bias.to(dev))
            for band in range(1, len(bands)):
                loss = loss + band_loss(sensor, band, aberr, draws, waves, group, config, progress_fraction)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            epoch_loss += loss.item() * idx.numel()
            decided = sensor.brightest(energies) if gains is None else brightest_region(energies, gains.detach())
            epoch_correct += int((decided == labels).sum())
            bar.update(1)
        network.eval()
        if log_gains is not None:
            _with_gains(network, log_gains)
        record = {
            "epoch": epoch,
            "loss": epoch_loss / n_train,
            "train_accuracy": epoch_correct / n_train,
            "test_accuracy_no_aberration": accuracy_no_aberration(sensor, data.test_waves, data.test_labels),
            **({"test_accuracy_no_aberration_bands": [
                accuracy_no_aberration(sensor, data.test_waves, data.test_labels, b) for b in range(len(bands))]}
               if len(bands) > 1 else {}),
            "learning_rate": optimizer.param_groups[0]["lr"],
            "seconds": seconds_before + time.perf_counter() - t0,
        }
        history.append(record)
        bar.set_postfix(loss=f"{record['loss']:.4f}", test=f"{record['test_accuracy_no_aberration']:.4f}")
        if checkpoint is not None:
            _save_checkpoint(Path(checkpoint), network, optimizer, scheduler, epoch, history, telescope,
                             net_config, config, record["seconds"], log_gains)
        if on_epoch is not None:
            on_epoch(record)
    bar.close()
    seconds = seconds_before + time.perf_counter() - t0
    return TrainResult(network=network.cpu(), history=history, seconds=seconds)
