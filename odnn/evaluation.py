"""Evaluation of a trained sensor: the paper's metrics and what goes beyond them.

* Classification: accuracy and confusion matrix of the brightest region over a freshly drawn
  test set (uniform pistons in each subrange), with or without aberration and misalignment. The
  brightest region is that of the photodiodes' weighted energies ``g_k E_k`` with the sensor's gains
  (:attr:`odnn.regions.RegionLayout.gains`); the accuracy is also reported with equal gains (the
  paper's readout) and with gains calibrated in place on the device under test.
* The paper's estimate (centre of the predicted subrange): RMSE and MAE, plain and wrapped.
  Plain errors treat a P0/P9 confusion as 0.9 wave; wrapped errors take the physical
  distance on the circle (0.1 wave). Even with every label right the bin centre has RMS
  error 0.1 / sqrt(12) = 0.0289 wave (MAE 0.025 wave): the paper's "RMSE 0.024 wave" is
  below that floor, so it matches an MAE, not an RMSE.
* Continuous readout: the ten energies fitted with the calibrated sinusoid model
  (:mod:`odnn.readout`), RMSE without noise and under Poisson photon noise at several photon
  counts, beside the Cramer-Rao bound. Under aberration shared by several pistons, also its
  zero-point error on each aberrated bench (:func:`odnn.readout.lock_bias_waves`): the floor of a
  closed loop on that readout, calibrated on the design's bench; and how far the aberrations move each edge of
  the brightest-region decision (:func:`edge_shift_metrics`), which is what the argmax accuracy loses.

The calibration used by the continuous readout is the evaluated device's own response
without aberration (what a lab calibration of the built sensor would measure); aberrations
drawn per sample are unknown to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from .checks import require_in_range, require_int, require_non_negative, require_real
from .data import bin_center_waves, label_of, wrap_waves
from .perturbation import Perturbation
from .readout import (
    cramer_rao_rms_waves,
    edge_crossings_waves,
    fit_phase,
    fit_region_gains,
    lock_bias_waves,
    poisson_weights,
)
from .sensor import PistonSensor, SensorResponse, brightest_region
from .training import subrange_edges_rad

BIN_FLOOR_RMSE_WAVES = 0.1 / math.sqrt(12)


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate.

    Attributes:
        samples: Test pistons, spread equally over the subranges (paper: 2000).
        seed: Seed of pistons, aberrations and photon noise.
        aberration_waves: RMS Zernike aberration per sub-aperture, drawn per sample.
        shift_neurons: Lateral shift of one layer, in neurons (whole neurons in the point model,
            multiples of ``1 / subpixels`` in the block model, any value with square pixels).
        shift_layer: Index of the shifted layer (0 = the focal-plane layer).
        shift_axis: ``"x"`` (along the baseline) or ``"y"`` (across it).
        axial_shift_m: Change of the gaps named by ``axial_gap``, metres.
        axial_gap: ``"all"`` (every gap between layers, the paper's Fig. 6), ``"1"``, ``"2"``, ...
            (the gap after that layer) or ``"out"`` (last layer to the photodiodes).
        tilt_neurons: ``(dx, dy)`` image motion of the focal field, neurons.
        rezero: Also score the argmax against the piston plus the measured piston bias (a
            sensor re-zeroed on the bench: the bias of a layer-1 or image shift along the
            baseline is a zero-point error, not a failure).
        photon_counts: Photons entering the telescope per reading, for the noise study.
        batch: Samples per brute-force batch when aberrations are drawn per sample.
        pistons_per_aberration: Pistons sharing one aberration realisation (1: a fresh one per
            sample, as the paper draws them; k > 1 costs 2 / k network passes per sample instead of 1).
    """

    samples: int = 2000
    seed: int = 1
    aberration_waves: float = 0.0
    shift_neurons: float = 0.0
    shift_layer: int = 1
    shift_axis: str = "x"
    axial_shift_m: float = 0.0
    axial_gap: str = "all"
    tilt_neurons: tuple[float, float] = (0.0, 0.0)
    rezero: bool = False
    photon_counts: tuple[float, ...] = (1e3, 1e4, 1e5, 1e6)
    batch: int = 8
    pistons_per_aberration: int = 1

    def __post_init__(self) -> None:
        require_int("samples", self.samples, minimum=10)
        require_in_range("aberration_waves", self.aberration_waves, 0.0, 0.5)
        require_in_range("shift_neurons", self.shift_neurons, -50.0, 50.0)
        require_int("shift_layer", self.shift_layer, minimum=0)
        if self.shift_axis not in ("x", "y"):
            raise ValueError(f"shift_axis must be 'x' (along the baseline) or 'y', got {self.shift_axis!r}")
        require_real("axial_shift_m", self.axial_shift_m)
        if abs(self.axial_shift_m) > 0.05:
            raise ValueError(f"axial_shift_m must be within +-0.05 m, got {self.axial_shift_m}")
        if self.axial_gap != "all" and self.axial_gap != "out" and not self.axial_gap.isdigit():
            raise ValueError(f"axial_gap must be 'all', 'out' or a layer number 1, 2, ..., got {self.axial_gap!r}")
        if len(self.tilt_neurons) != 2:
            raise ValueError(f"tilt_neurons must be a (dx, dy) pair in neurons, got {self.tilt_neurons!r}")
        for t in self.tilt_neurons:
            require_in_range("tilt_neurons entry", t, -50.0, 50.0)
        for n in self.photon_counts:
            require_non_negative("photon_counts entry", n)
        require_int("batch", self.batch, minimum=1)
        require_int("pistons_per_aberration", self.pistons_per_aberration, minimum=1)

    def perturbation(self, n_layers: int) -> Perturbation:
        """The bench state this configuration describes, for a network of ``n_layers`` layers."""
        if self.shift_layer >= n_layers:
            raise ValueError(f"shift_layer {self.shift_layer} does not exist; the network has layers "
                             f"0..{n_layers - 1}")
        shifts = [(0.0, 0.0)] * n_layers
        if self.shift_neurons:
            s = self.shift_neurons
            shifts[self.shift_layer] = (0.0, s) if self.shift_axis == "x" else (s, 0.0)
        gaps = [0.0] * n_layers
        if self.axial_shift_m:
            if self.axial_gap == "all":
                gaps[:-1] = [self.axial_shift_m] * (n_layers - 1)
            elif self.axial_gap == "out":
                gaps[-1] = self.axial_shift_m
            else:
                gap = int(self.axial_gap)
                if not 1 <= gap <= n_layers - 1:
                    raise ValueError(f"axial_gap {gap} does not exist; the gaps between layers are 1..{n_layers - 1} "
                                     "(and 'out' to the photodiodes)")
                gaps[gap - 1] = self.axial_shift_m
        dx, dy = self.tilt_neurons
        return Perturbation(layer_shifts_neurons=tuple(shifts) if self.shift_neurons else (),
                            gap_errors_m=tuple(gaps) if self.axial_shift_m else (),
                            image_shift_neurons=(float(dy), float(dx)))


@dataclass
class EvalResult:
    """Everything :func:`evaluate` measured; ``metrics`` is the ``--json`` payload."""

    metrics: dict
    true_waves: torch.Tensor
    true_labels: torch.Tensor
    energies: torch.Tensor
    extras: dict = field(default_factory=dict)


def configure_misalignment(sensor: PistonSensor, config: EvalConfig) -> PistonSensor:
    """A copy of ``sensor`` with the bench state of ``config`` applied (or ``sensor`` itself)."""
    perturbation = config.perturbation(sensor.network.config.n_layers)
    if perturbation.is_nominal:
        return sensor
    network = sensor.network.clone()
    network.set_perturbation(perturbation)
    return PistonSensor(network, device=sensor.device, dtype=sensor.dtype)


def draw_test_pistons(samples: int, n_subranges: int, generator: torch.Generator) -> torch.Tensor:
    """``samples`` pistons (waves), an equal share uniform in each subrange (remainder spread)."""
    per = torch.full((n_subranges,), samples // n_subranges)
    per[: samples % n_subranges] += 1
    width = 1.0 / n_subranges
    parts = [-0.5 + width * (k + torch.rand(int(per[k]), generator=generator, dtype=torch.float64))
             for k in range(n_subranges)]
    return torch.cat(parts)


@torch.no_grad()
def region_energies_for(sensor: PistonSensor, waves: torch.Tensor, aberration_waves: float,
                        generator: torch.Generator, batch: int, per_aberration: int = 1,
                        response: SensorResponse | None = None) -> torch.Tensor:
    """Region energies ``(S, K)`` (fractions of the incoming light) for pistons in waves.

    Without aberration: exact from one calibration (two passes). With aberration drawn per sample
    (``per_aberration`` 1): brute force, one pass per sample (cheaper than two passes per distinct
    realisation). With ``per_aberration`` k > 1: one realisation for every k pistons, assigned at
    random (two passes per realisation, exact for each of its pistons by the linearity theorem).
    ``response``: ``sensor.calibrate()`` when the caller has it already (used without aberration).
    """
    return energies_and_realisations(sensor, waves, aberration_waves, generator, batch, per_aberration, response)[0]


@torch.no_grad()
def energies_and_realisations(sensor: PistonSensor, waves: torch.Tensor, aberration_waves: float,
                              generator: torch.Generator, batch: int, per_aberration: int = 1,
                              response: SensorResponse | None = None
                              ) -> tuple[torch.Tensor, SensorResponse | None, torch.Tensor | None]:
    """:func:`region_energies_for`'s energies and, where it calibrates the aberration realisations
    (``per_aberration`` > 1, aberration > 0), their responses ``(R, K)`` on the CPU and the realisation
    of each piston ``(S,)`` (else None, None)."""
    phase = sensor.phase_rad(waves * sensor.wavelength_m)
    if aberration_waves == 0:
        response = sensor.calibrate() if response is None else response
        return response.energies(phase.to(sensor.device)).cpu(), None, None
    if per_aberration > 1:
        owner = torch.randperm(waves.numel(), generator=generator) // per_aberration  # (S,) realisation of each
        aberr = sensor.telescope.random_aberrations(int(owner.max()) + 1, aberration_waves, generator)
        realisations = sensor.calibrate_realisations(aberr)
        a, b, c = realisations.a[owner], realisations.b[owner], realisations.c[owner]
        return a + b * torch.cos(phase)[:, None] + c * torch.sin(phase)[:, None], realisations, owner
    out = []
    for start in range(0, waves.numel(), batch):
        chunk = waves[start:start + batch]
        aberr = sensor.telescope.random_aberrations(chunk.numel(), aberration_waves, generator)
        out.append(sensor.region_energies(chunk * sensor.wavelength_m, aberr).double().cpu())
    return torch.cat(out), None, None


def bootstrap_rms_interval(x: torch.Tensor, seed: int, resamples: int = 2000, level: float = 0.95) -> list[float]:
    """Percentile bootstrap interval ``[low, high]`` of the RMS of ``x`` (its own generator, seeded
    by ``seed``: the evaluation's draws stay as they are)."""
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randint(x.numel(), (resamples, x.numel()), generator=gen)
    rms = x.to(torch.float64)[idx].pow(2).mean(-1).sqrt()
    tail = (1 - level) / 2
    return [torch.quantile(rms, tail).item(), torch.quantile(rms, 1 - tail).item()]


def _rms_finite(x: np.ndarray) -> float:
    """RMS of the finite entries of ``x`` (NaN where there are none)."""
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def common_edge_shift(shift: np.ndarray) -> np.ndarray:
    """The mean ``(R,)`` over each row of edge shifts ``(R, K)`` of its finite entries (NaN where the
    row has none: no two neighbours cross)."""
    finite = np.isfinite(shift)
    count = finite.sum(1)
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, np.where(finite, shift, 0.0).sum(1) / count, np.nan)


def edge_shift_metrics(realisations: SensorResponse, calibration: SensorResponse, gains: np.ndarray) -> dict:
    """How far the aberrations move the decision edges (:func:`odnn.readout.edge_crossings_waves`, with the
    sensor's ``gains``) from where the unaberrated ``calibration`` has them, over the benches ``realisations``:
    ``edge_shift_rms_waves`` (every edge of every bench), ``edge_shift_common_rms_waves`` (the mean shift of
    a bench's edges, RMS over the benches: the part a re-zeroing would remove) and
    ``edge_misplacement_rms_waves`` (the unaberrated crossings from the design edges, the clean bench's
    misreadings). Every piston between an edge and its crossing is misread: a noise-free bench whose
    neighbouring regions decide every edge misreads exactly the fraction ``sum_k |crossing_k - edge_k|`` of
    the pistons (``tests/odnn/test_readout.py``), so these shifts are what the argmax accuracy loses to the
    aberrations. ``edge_crossings_missing`` counts the edges whose two regions never cross (left out of the
    RMS)."""
    design = edge_crossings_waves(calibration, gains)[0]
    edges = subrange_edges_rad(design.size).numpy() / (2 * math.pi)
    shifted = edge_crossings_waves(realisations, gains)
    shift = wrap_waves(shifted - design)
    finite = np.isfinite(shift)
    misplaced = wrap_waves(design - edges)
    common = common_edge_shift(shift)
    return {
        "edge_shift_rms_waves": _rms_finite(shift),
        "edge_shift_common_rms_waves": _rms_finite(common),
        "edge_misplacement_rms_waves": _rms_finite(misplaced),
        "edge_crossings_missing": int((~finite).sum()),
    }


def edge_shift_parts(sensor: PistonSensor, aberrations_m: torch.Tensor) -> dict[str, np.ndarray]:
    """The edge shifts ``(R, K)`` (waves; NaN where two regions never cross) of the benches
    ``aberrations_m`` (``(R, n_apertures, n_modes)``, metres) against the sensor's unaberrated edges
    (with its gains, as :func:`edge_shift_metrics`), split by order in the aberration and by term of
    the response.

    By order: each bench beside its mirror image ``-W`` (the same modes with opposite signs). An edge's
    shift is a smooth function of ``W``: half the difference of the two shifts holds its odd orders (the
    first, the third, ...), half their sum its even ones (the second, ...). A term on the first-order
    change of the energies along the Zernike modes can remove at most the odd part. By term: the
    bench's mean energies ``a`` with the design's fringe terms ``b, c``, and its fringe terms with the
    design's ``a``; to first order in the response's change the two shifts add up to the bench's.

    Returns:
        ``""`` (the bench's shift), ``"_odd"``, ``"_even"``, ``"_mean_term"``, ``"_fringe_terms"``, and
        ``"light"`` ``(R,)``: each bench's light on the regions (``"light_design"``: the design's).
    """
    gains = sensor.region_gains.cpu().numpy()
    design = sensor.calibrate().numpy()
    crossings = edge_crossings_waves(design, gains)[0]
    plus = sensor.calibrate_realisations(aberrations_m).numpy()
    minus = sensor.calibrate_realisations(-aberrations_m).numpy()
    rows = plus.a.shape[0]

    def shift(response: SensorResponse) -> np.ndarray:
        return wrap_waves(edge_crossings_waves(response, gains) - crossings)

    def fixed(x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.atleast_2d(x), (rows, x.shape[-1]))

    s_plus, s_minus = shift(plus), shift(minus)
    return {"": s_plus, "_odd": (s_plus - s_minus) / 2, "_even": (s_plus + s_minus) / 2,
            "_mean_term": shift(SensorResponse(plus.a, fixed(design.b), fixed(design.c))),
            "_fringe_terms": shift(SensorResponse(fixed(design.a), plus.b, plus.c)),
            "light": plus.a.sum(1), "light_design": np.asarray(design.a.sum())}


def edge_shift_orders(sensor: PistonSensor, aberrations_m: torch.Tensor) -> dict:
    """:func:`edge_shift_parts` summarised: ``edge_shift_rms_waves``, ``edge_shift_odd_rms_waves``,
    ``edge_shift_even_rms_waves``, ``edge_shift_mean_term_rms_waves``, ``edge_shift_fringe_terms_rms_waves``
    (each RMS over every finite edge of every bench), each with its ``..._common_rms_waves`` (the mean
    over a bench's edges, RMS over the benches), and ``light_on_regions`` (mean over the benches)
    beside ``light_on_regions_design``."""
    parts = edge_shift_parts(sensor, aberrations_m)
    out = {}
    for name in ("", "_odd", "_even", "_mean_term", "_fringe_terms"):
        out[f"edge_shift{name}_rms_waves"] = _rms_finite(parts[name])
        out[f"edge_shift{name}_common_rms_waves"] = _rms_finite(common_edge_shift(parts[name]))
    out["light_on_regions"] = float(parts["light"].mean())
    out["light_on_regions_design"] = float(parts["light_design"])
    return out


def in_place_per_bench_metrics(energies: torch.Tensor, waves: torch.Tensor, owner: torch.Tensor,
                               realisations: SensorResponse, zero_points_waves: torch.Tensor, seed: int = 0) -> dict:
    """Argmax accuracy with the gains calibrated in place on each bench.

    For every realisation ``r``: the gains of :func:`odnn.readout.fit_region_gains` on its own
    noise-free response (what a piston scan on that telescope measures, its aberrations in it), zeroed
    where its readout reads ``zero_points_waves[r]`` (in :func:`evaluate`, the realisation's zero-point
    error: the scan's zero set where the design calibration's continuous readout reads zero, nothing
    else known), scored on its pistons ``owner == r`` (``waves``). Gains move an edge where the two
    regions' ratio changes, and around the ring of ten edges the ratios multiply to one: they place
    each edge against the others but cannot move every edge the same way, and the zero they are fitted
    with hardly matters. What they leave is the common part of the bench's edge shifts (the mean over
    its edges of where the regions cross with those gains, :func:`odnn.readout.edge_crossings_waves`,
    against the design edges; 0 on a bench where no two neighbours cross), which a scan that also knows
    the true zero (the science image's fringe, say) measures and re-zeroes.

    Returns:
        ``accuracy_in_place_per_bench`` (against the true pistons), ``accuracy_in_place_per_bench_rezeroed``
        (against each piston minus its bench's common edge shift), each with its 95 % interval
        (``..._ci``: a percentile bootstrap over the benches, seeded by ``seed``, since pistons that share
        a bench fail together), and ``edge_common_in_place_rms_waves`` (that shift, RMS over the benches).
    """
    k = energies.shape[-1]
    edges = subrange_edges_rad(k).numpy() / (2 * math.pi)
    labels = label_of(waves, k)
    correct, correct_rezeroed, pistons, common = [], [], [], []
    for r in range(realisations.a.shape[0]):
        mine = owner == r
        if not bool(mine.any()):
            continue
        row = realisations.rows(np.array([r]))
        gains = np.asarray(fit_region_gains(row, float(zero_points_waves[r])))
        predicted = brightest_region(energies[mine], torch.tensor(gains, dtype=torch.float64))
        shift = float(np.nan_to_num(common_edge_shift(wrap_waves(edge_crossings_waves(row, gains) - edges))[0]))
        common.append(shift)
        correct.append(int((predicted == labels[mine]).sum()))
        correct_rezeroed.append(int((predicted == label_of(waves[mine] - shift, k)).sum()))
        pistons.append(int(mine.sum()))
    resample = np.random.default_rng(seed).integers(0, len(pistons), (2000, len(pistons)))
    total = np.asarray(pistons)[resample].sum(1)
    out = {}
    for key, hits in (("accuracy_in_place_per_bench", correct), ("accuracy_in_place_per_bench_rezeroed",
                                                                 correct_rezeroed)):
        out[key] = sum(hits) / sum(pistons)
        out[key + "_ci"] = np.percentile(np.asarray(hits)[resample].sum(1) / total, [2.5, 97.5]).tolist()
    out["edge_common_in_place_rms_waves"] = float(np.sqrt(np.mean(np.square(common))))
    return out


def classification_metrics(true_waves: torch.Tensor, energies: torch.Tensor,
                           gains: torch.Tensor | None = None) -> dict:
    """Accuracy, confusion matrix and bin-centre errors (plain and wrapped), in waves, of the
    brightest region of ``gains * energies`` (None: equal gains)."""
    k = energies.shape[-1]
    labels = label_of(true_waves, k)
    predicted = brightest_region(energies, gains)
    confusion = torch.zeros(k, k, dtype=torch.long)
    confusion.index_put_((labels, predicted), torch.ones_like(labels), accumulate=True)
    estimate = bin_center_waves(predicted, k)
    err = estimate - true_waves
    err_wrapped = wrap_waves(err)
    return {
        "accuracy": (predicted == labels).double().mean().item(),
        "rmse_waves": err.pow(2).mean().sqrt().item(),
        "mae_waves": err.abs().mean().item(),
        "rmse_wrapped_waves": err_wrapped.pow(2).mean().sqrt().item(),
        "mae_wrapped_waves": err_wrapped.abs().mean().item(),
        "max_abs_error_wrapped_waves": err_wrapped.abs().max().item(),
        "bin_floor_rmse_waves": BIN_FLOOR_RMSE_WAVES,
        "confusion_matrix": confusion.tolist(),
    }


def measured_piston_bias_waves(sensor: PistonSensor, device_under_test: PistonSensor, waves: torch.Tensor,
                               response: SensorResponse | None = None,
                               design_response: SensorResponse | None = None) -> float:
    """Zero-point error of a perturbed sensor: the circular mean, over ``waves``, of what the design's
    calibration reads from the perturbed sensor's (noise-free, unaberrated) energies, minus the truth.
    ``response`` and ``design_response``: ``device_under_test.calibrate()`` and ``sensor.calibrate()`` when
    the caller has them already."""
    nominal = sensor.calibrate() if design_response is None else design_response
    nominal = type(nominal)(nominal.a.cpu(), nominal.b.cpu(), nominal.c.cpu())
    response = device_under_test.calibrate() if response is None else response
    energies = response.energies(device_under_test.phase_rad(waves * sensor.wavelength_m)).cpu()
    error = fit_phase(energies, nominal) - 2 * math.pi * waves
    return math.atan2(torch.sin(error).mean().item(), torch.cos(error).mean().item()) / (2 * math.pi)


def evaluate(sensor: PistonSensor, config: EvalConfig | None = None,
             design_response: SensorResponse | None = None) -> EvalResult:
    """Evaluate ``sensor`` on a freshly drawn test set; see the module docstring.

    ``design_response``: ``sensor.calibrate()``, when the caller evaluates one sensor on many benches and
    has it already (it is the same for every bench; read for the piston bias of a perturbed one).

    Besides the paper's metrics, ``metrics`` holds the photon budget of the device under test:
    ``light_on_regions`` (fraction of the entering light on the photodiodes), ``modulation_mean``,
    ``crb_ratio`` (the Cramer-Rao bound of the continuous readout over the ideal two-beam limit
    ``1 / (2 pi sqrt(N))`` waves; independent of N for Poisson light), ``piston_bias_waves`` (the
    zero-point error under the configured bench state, read with the design's calibration) and
    ``accuracy_rezeroed`` (argmax accuracy against the piston plus that bias). With aberration shared
    by ``pistons_per_aberration`` > 1 pistons: ``lock_bias_rms_waves`` (with its 95 % bootstrap
    interval ``lock_bias_rms_ci_waves``), ``lock_bias_mean_waves`` and ``lock_bias_realisations``,
    the zero-point errors of the realisations (:func:`odnn.readout.lock_bias_waves`), and how far they move the
    decision edges (:func:`edge_shift_metrics`: ``edge_shift_rms_waves``, ``edge_shift_common_rms_waves``,
    ``edge_misplacement_rms_waves``, ``edge_crossings_missing``) and ``accuracy_in_place_per_bench`` (gains
    calibrated in place on each aberrated bench), ``accuracy_in_place_per_bench_rezeroed`` and
    ``edge_common_in_place_rms_waves`` (:func:`in_place_per_bench_metrics`). Every accuracy uses
    the sensor's photodiode gains, except ``accuracy_equal_gains`` (the paper's plain argmax) and
    ``accuracy_in_place`` (gains refit on the device under test's noise-free response, as a piston
    scan on the bench would measure it, scored against the re-zeroed piston; the gains are
    ``region_gains_in_place``).
    """
    config = config or EvalConfig()
    gen = torch.Generator().manual_seed(config.seed)
    device_under_test = configure_misalignment(sensor, config)
    k = device_under_test.n_regions
    waves = draw_test_pistons(config.samples, k, gen)
    # its noise-free, unaberrated response (the design's on the design's bench), read three times below
    response = (design_response if device_under_test is sensor and design_response is not None
                else device_under_test.calibrate())
    energies, realisations, owner = energies_and_realisations(device_under_test, waves, config.aberration_waves,
                                                              gen, config.batch, config.pistons_per_aberration,
                                                              response)
    bias = (0.0 if device_under_test is sensor
            else measured_piston_bias_waves(sensor, device_under_test, waves, response, design_response))
    truth = wrap_waves(waves + bias) if config.rezero else waves
    gains = sensor.region_gains
    predicted = sensor.brightest(energies)
    rezeroed_labels = label_of(waves + bias, k)
    metrics = classification_metrics(truth, energies, gains)
    metrics["piston_bias_waves"] = bias
    metrics["accuracy_rezeroed"] = (predicted == rezeroed_labels).double().mean().item()
    metrics["accuracy_raw"] = (predicted == label_of(waves, k)).double().mean().item()
    metrics["accuracy_equal_gains"] = (energies.argmax(-1) == label_of(truth, k)).double().mean().item()
    calibration = type(response)(response.a.cpu(), response.b.cpu(), response.c.cpu())  # in place: the bias is in it
    in_place = torch.tensor(fit_region_gains(calibration, bias), dtype=torch.float64)  # at the design wavelength
    metrics["accuracy_in_place"] = (brightest_region(energies, in_place) == rezeroed_labels).double().mean().item()
    metrics["region_gains"] = gains.tolist()
    metrics["region_gains_in_place"] = in_place.tolist()
    phi = fit_phase(energies, calibration)
    cont_err = wrap_waves(phi / (2 * math.pi) - waves)
    metrics["continuous_rmse_waves"] = cont_err.pow(2).mean().sqrt().item()
    metrics["continuous_mae_waves"] = cont_err.abs().mean().item()
    if realisations is not None:  # a closed loop's floor on these benches, with the unaberrated calibration
        lock = lock_bias_waves(realisations, calibration)
        metrics["lock_bias_rms_waves"] = lock.pow(2).mean().sqrt().item()
        metrics["lock_bias_rms_ci_waves"] = bootstrap_rms_interval(lock, config.seed)
        metrics["lock_bias_mean_waves"] = lock.mean().item()
        metrics["lock_bias_realisations"] = int(lock.numel())
        metrics.update(edge_shift_metrics(realisations, calibration, gains.cpu().numpy()))
        metrics.update(in_place_per_bench_metrics(energies, waves, owner, realisations, lock, config.seed))
    metrics["light_on_regions"] = energies.sum(-1).mean().item()
    metrics["modulation_mean"] = calibration.modulation.mean().item()
    # Poisson light: the bound scales as 1 / sqrt(N), so its ratio to 1 / (2 pi sqrt(N)) is read at N = 1.
    metrics["crb_ratio"] = cramer_rao_rms_waves(calibration, 1.0) * 2 * math.pi
    noise = []
    for photons in config.photon_counts:
        counts = torch.poisson(energies * photons, generator=gen)
        phi_n = fit_phase(counts, calibration, poisson_weights(counts))
        err_n = wrap_waves(phi_n / (2 * math.pi) - waves)
        noise.append({
            "photons": photons,
            "accuracy": (sensor.brightest(counts) == label_of(truth, k)).double().mean().item(),
            "continuous_rmse_waves": err_n.pow(2).mean().sqrt().item(),
            "cramer_rao_rms_waves": cramer_rao_rms_waves(calibration, photons),
        })
    metrics["photon_noise"] = noise
    net_cfg = sensor.network.config
    metrics["config"] = {
        "samples": config.samples, "seed": config.seed, "aberration_waves": config.aberration_waves,
        "pistons_per_aberration": config.pistons_per_aberration,
        "shift_neurons": config.shift_neurons, "shift_layer": config.shift_layer, "shift_axis": config.shift_axis,
        "axial_shift_m": config.axial_shift_m, "axial_gap": config.axial_gap,
        "tilt_neurons": list(config.tilt_neurons), "rezero": config.rezero,
        "pixels": net_cfg.pixels, "subpixels": net_cfg.subpixels,
        "pupil_distance_m": sensor.network.telescope.pupil_distance_m,
    }
    return EvalResult(metrics=metrics, true_waves=truth, true_labels=label_of(truth, k), energies=energies,
                      extras={"calibration": calibration, "sensor": device_under_test})
