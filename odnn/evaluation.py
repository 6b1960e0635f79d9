"""Evaluation of a trained sensor: the paper's metrics and what goes beyond them.

* Classification: accuracy and confusion matrix of the brightest region over a freshly drawn
  test set (uniform pistons in each subrange), with or without aberration and misalignment.
* The paper's estimate (centre of the predicted subrange): RMSE and MAE, plain and wrapped.
  Plain errors treat a P0/P9 confusion as 0.9 wave; wrapped errors take the physical
  distance on the circle (0.1 wave). Even with every label right the bin centre has RMS
  error 0.1 / sqrt(12) = 0.0289 wave (MAE 0.025 wave): the paper's "RMSE 0.024 wave" is
  below that floor, so it matches an MAE, not an RMSE.
* Continuous readout: the ten energies fitted with the calibrated sinusoid model
  (:mod:`odnn.readout`), RMSE without noise and under Poisson photon noise at several photon
  counts, beside the Cramer-Rao bound.

The calibration used by the continuous readout is the evaluated device's own response
without aberration (what a lab calibration of the built sensor would measure); aberrations
drawn per sample are unknown to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from ._checks import require_in_range, require_int, require_non_negative, require_real
from .data import bin_center_waves, label_of, wrap_waves
from .readout import cramer_rao_rms_waves, fit_phase, poisson_weights
from .sensor import PistonSensor

BIN_FLOOR_RMSE_WAVES = 0.1 / math.sqrt(12)


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate.

    Attributes:
        samples: Test pistons, spread equally over the subranges (paper: 2000).
        seed: Seed of pistons, aberrations and photon noise.
        aberration_waves: RMS Zernike aberration per sub-aperture, drawn per sample.
        shift_neurons: Lateral shift of one layer along x, in neurons.
        shift_layer: Index of the shifted layer (0 = the focal-plane layer).
        axial_shift_m: Change of every gap between successive layers, metres.
        photon_counts: Photons entering the telescope per reading, for the noise study.
        batch: Samples per brute-force batch when aberrations are drawn per sample.
    """

    samples: int = 2000
    seed: int = 1
    aberration_waves: float = 0.0
    shift_neurons: int = 0
    shift_layer: int = 1
    axial_shift_m: float = 0.0
    photon_counts: tuple[float, ...] = (1e3, 1e4, 1e5, 1e6)
    batch: int = 8

    def __post_init__(self) -> None:
        require_int("samples", self.samples, minimum=10)
        require_in_range("aberration_waves", self.aberration_waves, 0.0, 0.5)
        require_int("shift_neurons", self.shift_neurons, minimum=-50, maximum=50)
        require_int("shift_layer", self.shift_layer, minimum=0)
        require_real("axial_shift_m", self.axial_shift_m)
        if abs(self.axial_shift_m) > 0.05:
            raise ValueError(f"axial_shift_m must be within +-0.05 m, got {self.axial_shift_m}")
        for n in self.photon_counts:
            require_non_negative("photon_counts entry", n)
        require_int("batch", self.batch, minimum=1)


@dataclass
class EvalResult:
    """Everything :func:`evaluate` measured; ``metrics`` is the ``--json`` payload."""

    metrics: dict
    true_waves: torch.Tensor
    true_labels: torch.Tensor
    energies: torch.Tensor
    extras: dict = field(default_factory=dict)


def configure_misalignment(sensor: PistonSensor, config: EvalConfig) -> PistonSensor:
    """A copy of ``sensor`` with the misalignment of ``config`` applied (or ``sensor`` itself)."""
    if config.shift_neurons == 0 and config.axial_shift_m == 0:
        return sensor
    m = sensor.network.config.n_layers
    if config.shift_layer >= m:
        raise ValueError(f"shift_layer {config.shift_layer} does not exist; the network has layers 0..{m - 1}")
    network = sensor.network.clone()
    gaps = tuple([config.axial_shift_m] * (m - 1) + [0.0])
    shifts = {config.shift_layer: (0, config.shift_neurons)} if config.shift_neurons else {}
    network.set_misalignment(shifts, gaps)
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
                        generator: torch.Generator, batch: int) -> torch.Tensor:
    """Region energies ``(S, K)`` (fractions of the incoming light) for pistons in waves.

    Without aberration: exact from one calibration (two passes). With per-sample aberration:
    brute force, one pass per sample (cheaper than two passes per distinct realisation).
    """
    if aberration_waves == 0:
        return sensor.calibrate().energies(2 * math.pi * waves.to(sensor.device)).cpu()
    out = []
    for start in range(0, waves.numel(), batch):
        chunk = waves[start:start + batch]
        aberr = sensor.telescope.random_aberrations(chunk.numel(), aberration_waves, generator)
        out.append(sensor.region_energies(chunk * sensor.wavelength_m, aberr).double().cpu())
    return torch.cat(out)


def classification_metrics(true_waves: torch.Tensor, energies: torch.Tensor) -> dict:
    """Accuracy, confusion matrix and bin-centre errors (plain and wrapped), in waves."""
    k = energies.shape[-1]
    labels = label_of(true_waves, k)
    predicted = energies.argmax(-1)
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


def evaluate(sensor: PistonSensor, config: EvalConfig | None = None) -> EvalResult:
    """Evaluate ``sensor`` on a freshly drawn test set; see the module docstring."""
    config = config or EvalConfig()
    gen = torch.Generator().manual_seed(config.seed)
    device_under_test = configure_misalignment(sensor, config)
    k = device_under_test.n_regions
    waves = draw_test_pistons(config.samples, k, gen)
    energies = region_energies_for(device_under_test, waves, config.aberration_waves, gen, config.batch)
    metrics = classification_metrics(waves, energies)
    calibration = device_under_test.calibrate()
    calibration = type(calibration)(calibration.a.cpu(), calibration.b.cpu(), calibration.c.cpu())
    phi = fit_phase(energies, calibration)
    cont_err = wrap_waves(phi / (2 * math.pi) - waves)
    metrics["continuous_rmse_waves"] = cont_err.pow(2).mean().sqrt().item()
    metrics["continuous_mae_waves"] = cont_err.abs().mean().item()
    metrics["light_on_regions_mean"] = energies.sum(-1).mean().item()
    metrics["modulation_mean"] = calibration.modulation.mean().item()
    noise = []
    for photons in config.photon_counts:
        counts = torch.poisson(energies * photons, generator=gen)
        phi_n = fit_phase(counts, calibration, poisson_weights(counts))
        err_n = wrap_waves(phi_n / (2 * math.pi) - waves)
        noise.append({
            "photons": photons,
            "accuracy": (counts.argmax(-1) == label_of(waves, k)).double().mean().item(),
            "continuous_rmse_waves": err_n.pow(2).mean().sqrt().item(),
            "cramer_rao_rms_waves": cramer_rao_rms_waves(calibration, photons),
        })
    metrics["photon_noise"] = noise
    metrics["config"] = {
        "samples": config.samples, "seed": config.seed, "aberration_waves": config.aberration_waves,
        "shift_neurons": config.shift_neurons, "shift_layer": config.shift_layer,
        "axial_shift_m": config.axial_shift_m,
    }
    return EvalResult(metrics=metrics, true_waves=waves, true_labels=label_of(waves, k), energies=energies,
                      extras={"calibration": calibration, "sensor": device_under_test})
