"""Evaluation of a two-wavelength sensor: the fringe order over a range of many waves.

A sensor whose network configuration names a second band (``NetworkConfig.second_wavelength_m``)
reads the piston phase in each band (:meth:`odnn.sensor.PistonSensor.calibrate_bands`: the same
layers, their phases scaled by the material's dispersion). Each band alone knows the piston modulo its
wavelength; together they know it modulo the synthetic wavelength (:func:`odnn.readout.unwrap_two_wavelength`).

:func:`evaluate_two_wavelength` draws pistons uniform over ``+-range_waves`` waves of the first band,
reads both bands with Poisson light (``photons`` entering the telescope in each band), fits each band's
phase with its own calibration (the device's noise-free, unaberrated response: a lab calibration; or, with
``calibration="in-place"``, each realisation's own response) and unwraps. Aberrations are drawn per group
of pistons and, with the design's calibration, are unknown to it, as in :func:`odnn.evaluation.evaluate`.
It reports the fringe-order error rate with its 95 % Clopper-Pearson interval, the piston error on the
right order, and per band the photon budget and the fine accuracy
(the sensor's gains in the design band and equal gains in the second, equal gains, gains calibrated in
place on the band's own response).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from scipy.stats import beta

from .checks import require_in_range, require_int, require_non_negative, require_positive
from .data import label_of, wrap_waves
from .dispersion import synthetic_wavelength_m
from .readout import cramer_rao_rms_waves, fit_phase, fit_region_gains, poisson_weights, unwrap_two_wavelength
from .sensor import PistonSensor, SensorResponse, brightest_region

#: What the phase fits of :func:`evaluate_two_wavelength` read (:attr:`FringeEvalConfig.calibration`).
CALIBRATIONS = ("design", "in-place")


@dataclass(frozen=True)
class FringeEvalConfig:
    """What :func:`evaluate_two_wavelength` measures.

    Attributes:
        samples: Pistons, uniform over the range.
        range_waves: Half-width of the piston range, in waves of the first band.
        photons: Photons entering the telescope per reading in each band (0: noise-free).
        aberration_waves: RMS Zernike aberration per sub-aperture (waves of the first band), one
            realisation for every ``pistons_per_aberration`` pistons.
        pistons_per_aberration: Pistons sharing an aberration realisation (each costs four network
            passes: two per band).
        seed: Seed of pistons, aberrations and photon noise.
        calibration: What each band's phase fit reads: ``"design"``, the device's unaberrated response
            (a lab calibration, blind to the telescope's aberrations), or ``"in-place"``, each
            realisation's own noise-free response (a bench whose aberrations stay put between a
            calibration scan of both bands and the readings: the limit of a long scan).
    """

    samples: int = 10000
    range_waves: float = 5.0
    photons: float = 1e5
    aberration_waves: float = 0.05
    pistons_per_aberration: int = 200
    seed: int = 1
    calibration: str = "design"

    def __post_init__(self) -> None:
        require_int("samples", self.samples, minimum=10)
        require_positive("range_waves", self.range_waves, "waves", "e.g. 5 for +-5 waves")
        require_non_negative("photons", self.photons)
        require_in_range("aberration_waves", self.aberration_waves, 0.0, 0.5)
        require_int("pistons_per_aberration", self.pistons_per_aberration, minimum=1)
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"calibration = {self.calibration!r} is not one of {list(CALIBRATIONS)}; pass 'design' "
                             "(the lab's unaberrated response) or 'in-place' (each bench's own)")


def clopper_pearson(errors: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval of a rate seen ``errors`` times in ``trials``."""
    alpha = 1 - level
    low = 0.0 if errors == 0 else float(beta.ppf(alpha / 2, errors, trials - errors + 1))
    high = 1.0 if errors == trials else float(beta.ppf(1 - alpha / 2, errors + 1, trials - errors))
    return low, high


def _cpu(response: SensorResponse) -> SensorResponse:
    return SensorResponse(response.a.cpu(), response.b.cpu(), response.c.cpu())


@torch.no_grad()
def evaluate_two_wavelength(sensor: PistonSensor, config: FringeEvalConfig | None = None) -> dict:
    """The fringe order and the fine readout of a two-wavelength sensor; see the module docstring."""
    config = config or FringeEvalConfig()
    bands = sensor.wavelengths_m
    if len(bands) != 2:
        raise ValueError(f"this sensor reads {len(bands)} band(s); the fringe-order evaluation needs a two-wavelength "
                         "sensor (trained with --second-wavelength-m, e.g. odnn.load_sensor('dual'))")
    first = bands[0]
    gen = torch.Generator().manual_seed(config.seed)
    piston_m = (2 * torch.rand(config.samples, generator=gen, dtype=torch.float64) - 1) * config.range_waves * first
    calibrations = [_cpu(r) for r in sensor.calibrate_bands()]  # what the readout knows: no aberration
    responses = calibrations  # the light's, unless aberrations are drawn
    if config.aberration_waves:
        owner = torch.randperm(config.samples, generator=gen) // config.pistons_per_aberration
        aberr = sensor.telescope.random_aberrations(int(owner.max()) + 1, config.aberration_waves, gen)
        responses = [sensor.calibrate_realisations(aberr, sensor.band_perturbation(band)).rows(owner)
                     for band in range(2)]
    phases, per_band = [], []
    k = sensor.n_regions
    for band, (response, calibration) in enumerate(zip(responses, calibrations, strict=True)):
        wavelength = bands[band]
        phi_true = 2 * math.pi * piston_m / wavelength
        energies = response.energies(phi_true)  # (S, K): fractions of the band's entering light
        counts = torch.poisson(energies * config.photons, generator=gen) if config.photons else energies
        weights = poisson_weights(counts) if config.photons else None
        phi = fit_phase(counts, response if config.calibration == "in-place" else calibration, weights)
        phases.append(phi)
        waves = piston_m / wavelength
        labels = label_of(waves, k)
        in_place = torch.tensor(fit_region_gains(calibration), dtype=torch.float64)
        error = wrap_waves(phi / (2 * math.pi) - waves)
        per_band.append({
            "wavelength_m": wavelength,
            "light_on_regions": float(energies.sum(-1).mean()),
            "modulation_mean": float(calibration.modulation.mean()),
            "crb_ratio": cramer_rao_rms_waves(calibration, 1.0) * 2 * math.pi,
            # the file's gains are the design band's photodiodes'; the second band's own read equal
            "accuracy": float((brightest_region(counts, sensor.region_gains if band == 0 else None) == labels)
                              .double().mean()),
            "accuracy_equal_gains": float((counts.argmax(-1) == labels).double().mean()),
            "accuracy_in_place": float((brightest_region(counts, in_place) == labels).double().mean()),
            "phase_rmse_waves": float(error.pow(2).mean().sqrt()),
            "cramer_rao_rms_waves": cramer_rao_rms_waves(calibration, config.photons) if config.photons else 0.0,
        })
    estimate_m, _, coarse_m = unwrap_two_wavelength(phases[0], phases[1], first, bands[1])
    # A fringe-order error puts the estimate whole waves off; a piston within noise of a half-wave boundary
    # read on the other side of it is not one.
    slip = torch.round((estimate_m - piston_m) / first)
    wrong = slip != 0
    errors = int(wrong.sum())
    low, high = clopper_pearson(errors, config.samples)
    right = ~wrong
    piston_error = (estimate_m - piston_m)[right] / first
    synthetic = synthetic_wavelength_m(first, bands[1])
    return {
        "config": asdict(config),
        "wavelengths_m": list(bands),
        "material": sensor.network.config.material,
        "synthetic_wavelength_m": synthetic,
        "unambiguous_range_waves": synthetic / (2 * first),
        "fringe_order_errors": errors,
        "fringe_order_error_rate": errors / config.samples,
        "fringe_order_error_rate_95": [low, high],
        "fringe_order_slips": sorted({int(v) for v in slip[wrong].tolist()}),
        "coarse_rmse_waves": float(((coarse_m - piston_m) / first).pow(2).mean().sqrt()),
        "piston_rmse_waves": float(piston_error.pow(2).mean().sqrt()) if right.any() else float("nan"),
        "bands": per_band,
    }


__all__ = ["CALIBRATIONS", "FringeEvalConfig", "clopper_pearson", "evaluate_two_wavelength"]
