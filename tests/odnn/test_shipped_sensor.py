"""The sensors shipped with the package load and meet their recorded numbers."""

from __future__ import annotations

import math

import pytest

from odnn.evaluation import EvalConfig, evaluate
from odnn.sensor import PistonSensor
from odnn.sensor_io import (
    DEFAULT_SENSOR,
    SHIPPED_SENSORS,
    SensorFileError,
    load_sensor,
    sensor_metadata,
    shipped_sensor_path,
)
from odnn.telescope import TelescopeConfig


def _binomial_tolerance(p: float, samples: int) -> float:
    """3 sigma of the difference of two independent accuracy estimates of ``samples`` each."""
    return 3 * math.sqrt(2 * p * (1 - p) / samples) + 1e-3


@pytest.fixture(scope="module")
def robust() -> PistonSensor:
    return load_sensor(expect_telescope=TelescopeConfig())


@pytest.fixture(scope="module")
def paper_model() -> PistonSensor:
    return load_sensor("paper-model", expect_telescope=TelescopeConfig())


def test_the_default_is_the_robust_sensor_in_physical_pixels_and_the_paper_model_stays(
        robust: PistonSensor, paper_model: PistonSensor) -> None:
    assert DEFAULT_SENSOR == "robust" and set(SHIPPED_SENSORS) == {"robust", "paper-model", "dual"}
    for name, sensor in (("robust", robust), ("paper-model", paper_model)):
        assert shipped_sensor_path(name).is_file()
        net = sensor.network
        assert net.config.n_layers == 3 and net.config.phase_levels == 8
        assert net.telescope.grid_n == 400 and net.telescope.focal_pitch_m == 15e-6
        assert net.config.layer_spacing_m == 0.11
        meta = sensor_metadata(name)
        assert meta["training"]["command"].startswith("piston train-odnn")
        assert len(meta["sha256"]) == 64
    assert (robust.network.config.pixels, robust.network.config.subpixels) == ("square", 2)
    assert paper_model.network.config.pixels == "point"  # a version-1 file: the model it was trained in
    # both read the plain argmax: design gains would cost the aberrated benches the environment models (README)
    assert paper_model.network.config.regions.gains is None and robust.network.config.regions.gains is None
    assert sensor_metadata()["training"]["init_sensor"]["sha256"]  # its warm start is on record
    with pytest.raises(SensorFileError, match="no shipped sensor is named 'robustest'"):
        shipped_sensor_path("robustest")


def test_paper_model_sensor_meets_its_recorded_accuracy_in_the_point_model(paper_model: PistonSensor) -> None:
    recorded = sensor_metadata("paper-model")["metrics"]["evaluation"]
    samples = 2000
    fresh = evaluate(paper_model, EvalConfig(samples=samples, seed=2024, photon_counts=())).metrics
    assert fresh["accuracy"] >= recorded["accuracy"] - _binomial_tolerance(recorded["accuracy"], samples)
    assert fresh["accuracy"] >= 0.99
    assert fresh["continuous_rmse_waves"] <= 0.005


def test_robust_sensor_meets_its_recorded_numbers_on_a_fresh_seed(robust: PistonSensor) -> None:
    recorded = sensor_metadata()["metrics"]["evaluation"]
    samples = 2000
    fresh = evaluate(robust, EvalConfig(samples=samples, seed=2024, photon_counts=())).metrics
    assert fresh["accuracy"] >= recorded["accuracy"] - _binomial_tolerance(recorded["accuracy"], samples)
    assert fresh["light_on_regions"] == pytest.approx(recorded["light_on_regions"], rel=0.02)
    assert fresh["light_on_regions"] >= 0.10
    assert fresh["crb_ratio"] == pytest.approx(recorded["crb_ratio"], rel=0.02)
    assert fresh["continuous_rmse_waves"] <= 1e-6  # noise-free: the calibrated fit is exact


@pytest.mark.slow
@pytest.mark.parametrize(("bench", "at_least"), [
    ({"shift_neurons": 1.0, "shift_layer": 1, "shift_axis": "y"}, "shift"),
    ({"shift_neurons": 1.0, "shift_layer": 2, "shift_axis": "x"}, "shift"),
    ({"axial_shift_m": 1.25e-3}, "gap"),
], ids=["layer 2 across", "layer 3 along", "gaps +1.25 mm"])
def test_robust_sensor_keeps_its_accuracy_on_a_misaligned_bench(robust: PistonSensor, bench: dict,
                                                                 at_least: str) -> None:
    """Where the paper-model sensor falls to 20-60 % (docs/reproduction), the vaccinated one holds, and its
    photodiode gains set again on the misaligned bench's response recover most of the rest."""
    clean = sensor_metadata()["metrics"]["evaluation"]["accuracy"]
    fresh = evaluate(robust, EvalConfig(samples=1000, seed=2025, photon_counts=(), **bench)).metrics
    assert fresh["accuracy"] >= clean - ROBUST_LOSS[at_least]
    assert fresh["accuracy_in_place"] >= IN_PLACE_ACCURACY


#: Largest accuracy lost to one bench error of the test above, measured plus 3 binomial sigma.
ROBUST_LOSS = {"shift": 0.10, "gap": 0.10}
#: The same benches with the gains calibrated in place: 98.9 % on the worst one-neuron shift or 1.25 mm gap
#: error (docs/reproduction, 2000 pistons on seed 11; README).
IN_PLACE_ACCURACY = 0.95


@pytest.mark.slow
def test_shipped_sensors_with_aberration(robust: PistonSensor, paper_model: PistonSensor) -> None:
    for name, sensor in (("paper-model", paper_model), ("robust", robust)):
        recorded = sensor_metadata(name)["metrics"]["evaluation_aberrated_0.05"]["accuracy"]
        # 400 pistons, one realisation for every 20 (the physical-pixel passes cost seconds each)
        fresh = evaluate(sensor, EvalConfig(samples=400, seed=7, aberration_waves=0.05, photon_counts=(),
                                            pistons_per_aberration=20)).metrics
        assert fresh["accuracy"] >= recorded - _binomial_tolerance(recorded, 400)


@pytest.mark.slow
def test_dual_sensor_reads_two_bands_and_the_fringe_order_on_a_fresh_seed() -> None:
    """The two-wavelength sensor: the first robust layers fine-tuned for 560 nm beside 600 nm (fused silica)."""
    from odnn.two_wavelength import FringeEvalConfig, evaluate_two_wavelength

    dual = load_sensor("dual", expect_telescope=TelescopeConfig())
    assert dual.wavelengths_m == (600e-9, 560e-9) and dual.network.config.material == "fused_silica"
    assert (dual.network.config.pixels, dual.network.config.subpixels) == ("square", 2)
    meta = sensor_metadata("dual")
    assert "--second-wavelength-m 560e-9" in meta["training"]["command"]
    # its warm start is an earlier robust sensor (README: V2); the shipped robust one is a chain of its own from
    # flat layers, of which its file keeps the last warm start (README: B, four epochs at m = 1)
    warm_start = meta["training"]["init_sensor"]
    assert warm_start["command"].startswith("piston train-odnn --out /tmp/robust/V2.pt ")
    robust_start = sensor_metadata("robust")["training"]["init_sensor"]["command"]
    assert robust_start.startswith("piston train-odnn --out /tmp/short/B.pt ") and "--subpixels 1 " in robust_start
    # +-5 waves at 1e5 photons per band: photon noise alone never slips an order (0 of 100 000 in the README) ...
    clean = evaluate_two_wavelength(dual, FringeEvalConfig(samples=2000, aberration_waves=0, seed=2026))
    assert clean["fringe_order_errors"] == 0 and clean["piston_rmse_waves"] <= 0.003
    # ... while 0.05 waves of aberration unknown to the calibration slip 2.7 % (README; here 2 realisations)
    dirty = evaluate_two_wavelength(dual, FringeEvalConfig(samples=1000, pistons_per_aberration=500, seed=2026))
    assert dirty["fringe_order_error_rate"] <= 0.08
    first, second = dirty["bands"]
    assert first["light_on_regions"] >= 0.2 and second["light_on_regions"] >= 0.1
    assert first["accuracy"] >= 0.75 and second["accuracy"] >= 0.3
