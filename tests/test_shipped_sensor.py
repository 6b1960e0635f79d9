"""The trained sensor shipped with the package loads and meets its recorded numbers."""

from __future__ import annotations

import math

import pytest

from odnn.evaluation import EvalConfig, evaluate
from odnn.sensor import PistonSensor
from odnn.sensor_io import load_sensor, sensor_metadata, shipped_sensor_path
from odnn.telescope import TelescopeConfig


@pytest.fixture(scope="module")
def shipped() -> PistonSensor:
    return load_sensor(expect_telescope=TelescopeConfig())


def test_shipped_sensor_is_the_paper_geometry_with_8_levels(shipped: PistonSensor) -> None:
    assert shipped_sensor_path().is_file()
    net = shipped.network
    assert net.config.n_layers == 3 and net.config.phase_levels == 8
    assert net.telescope.grid_n == 400 and net.telescope.focal_pitch_m == 15e-6
    assert net.config.layer_spacing_m == 0.11
    meta = sensor_metadata()
    assert meta["training"]["command"].startswith("piston train-odnn")
    assert len(meta["sha256"]) == 64


def test_shipped_sensor_meets_its_recorded_accuracy_on_a_fresh_seed(shipped: PistonSensor) -> None:
    recorded = sensor_metadata()["metrics"]["evaluation"]
    samples = 2000
    fresh = evaluate(shipped, EvalConfig(samples=samples, seed=2024, photon_counts=())).metrics
    # Binomial spread of an accuracy estimate: 3 sigma of the two samples' difference.
    p = recorded["accuracy"]
    tolerance = 3 * math.sqrt(2 * p * (1 - p) / samples) + 1e-3
    assert fresh["accuracy"] >= recorded["accuracy"] - tolerance
    assert fresh["accuracy"] >= 0.99  # issue 3 target
    assert fresh["continuous_rmse_waves"] <= 0.005


@pytest.mark.slow
def test_shipped_sensor_is_robust_to_aberration(shipped: PistonSensor) -> None:
    fresh = evaluate(shipped, EvalConfig(samples=300, seed=7, aberration_waves=0.05, photon_counts=())).metrics
    assert fresh["accuracy"] >= 0.95  # 300 samples: the 97 % target minus ~2 sigma
