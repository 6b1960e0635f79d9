"""In-situ calibration (:func:`agents.calibrate`): the fitted response agrees with the true sensor's
within photon noise, and an EKF built on it recovers the aligned sensor's residual on a
misaligned bench where the design's calibration does not."""

from __future__ import annotations

import dataclasses
import os

import gymnasium as gym
import numpy as np
import pytest

import agents
import phasing_env  # noqa: F401  (registers Piston-v0)
from agents.plant import PlantModel
from agents.readout import bin_index
from odnn.readout import gain_accuracy
from odnn.sensor_io import load_sensor

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)
#: Layer 2 one neuron across the baseline, both gaps between the layers 1.25 mm long.
MISALIGNED = {"layer_shifts_neurons": ((0, 0), (0, 1), (0, 0)), "gap_errors_m": (1.25e-3, 1.25e-3, 0.0)}
#: Layer 1 a fifth of a neuron along the baseline: the fringes move as a 0.05-wave piston does.
BIASED = {"layer_shifts_neurons": ((0.2, 0), (0, 0), (0, 0))}


def _bench(scenario: str, errors: dict | None) -> gym.Env:
    """A telescope with fixed aberrations (one realisation) and the given true sensor."""
    return gym.make("Piston-v0", sensor=SENSOR, scenario=scenario, aberration_pool_size=1, sensor_errors=errors)


def test_scan_recovers_the_true_response_within_photon_noise() -> None:
    env = _bench("static", MISALIGNED)
    cal = agents.calibrate(env, seed=1)
    kernel = env.unwrapped.kernel
    true = kernel.pool.response.row(0)
    assert cal.piston_zero_waves == pytest.approx(kernel.disturbance_m[0] / env.unwrapped.wavelength_m, abs=1e-3)
    z = np.concatenate([(getattr(cal.response, k) - getattr(true, k)) / getattr(cal.standard_error, k)
                        for k in ("a", "b", "c")])
    assert np.all(np.abs(z) < 4.5), z  # 30 coefficients, each within its standard error's few sigma
    assert 0.3 < np.sqrt(np.mean(z**2)) < 2.0  # and the standard errors are the noise's, not loose bounds
    design = env.unwrapped.plant.calibration
    assert np.max(np.abs(design.b - true.b) / cal.standard_error.b) > 20  # the design is far off this bench
    # the photodiode gains set again on the measured response read this bench's pistons better
    designed, measured = PlantModel.from_env(env), PlantModel.from_env(env, calibration=cal)
    np.testing.assert_array_equal(designed.region_gains, load_sensor(SENSOR).region_gains.numpy())
    on_design, in_place = gain_accuracy(true, designed.region_gains), gain_accuracy(true, measured.region_gains)
    assert in_place > on_design + 0.02 and in_place > 0.95, (on_design, in_place)


#: How much worse the design's calibration must leave each bench: the vaccinated sensor absorbs most of
#: MISALIGNED (its design calibration 1.22x the in-situ one on vibration, measured), while no sensor can
#: absorb BIASED, which reads as a 0.05-wave piston.
@pytest.mark.parametrize(("scenario", "errors", "design_worse"), [
    ("vibration", MISALIGNED, 1.15), ("drift", BIASED, 3.0), ("vibration", BIASED, 3.0)])
def test_in_situ_calibrated_ekf_matches_the_aligned_sensor(scenario: str, errors: dict, design_worse: float) -> None:
    def residual(env: gym.Env, calibration: agents.InSituCalibration | None) -> float:
        # the oracle's disturbance model, so that only the calibration differs between the runs
        controller = agents.make("ekf-oracle", env, calibration=calibration)
        return agents.evaluate(controller, env, episodes=3, seed=0)["steady_rms_waves"]

    aligned_env, bench_env = _bench(scenario, None), _bench(scenario, errors)
    aligned = residual(aligned_env, None)
    in_situ = residual(bench_env, agents.calibrate(bench_env, seed=7))
    design = residual(bench_env, None)
    assert in_situ < 1.5 * aligned, (in_situ, aligned)
    assert design > design_worse * in_situ, (design, in_situ)


def test_a_calibration_from_another_sensor_or_of_the_wrong_length_is_refused() -> None:
    env = _bench("static", None)
    cal = agents.calibrate(env, scan_waves=1.0, frames=100, seed=2)
    other = dataclasses.replace(cal, design="0123456789abcdef")
    with pytest.raises(ValueError, match="calibration must be one measured on this environment's sensor"):
        agents.make("ekf", env, calibration=other)
    short = dataclasses.replace(cal, response=agents.calibration.SensorResponse(
        *(getattr(cal.response, k)[:9] for k in ("a", "b", "c"))))
    with pytest.raises(ValueError, match="calibration must be 10 photodiodes"):
        agents.make("integrator", env, calibration=short, readout="fit")
    with pytest.raises(TypeError, match="calibration must be an agents InSituCalibration"):
        agents.make("ekf", env, calibration=env.unwrapped.plant.calibration)
    with pytest.raises(ValueError, match="scan_waves must lie in"):
        agents.calibrate(env, scan_waves=0.5)
    with pytest.raises(ValueError, match="waves per frame"):
        agents.calibrate(env, scan_waves=10.0, frames=50)


def test_the_brightest_region_is_read_through_the_gains_above_the_dark_signal() -> None:
    readings = np.array([[1.02, 1.0, 0.5], [0.2, 0.25, 0.24]])
    assert list(bin_index(readings)) == [0, 1]
    gains = np.array([1.0, 1.03, 1.0])
    assert list(bin_index(readings, gains)) == [1, 1]
    # above a dark signal of 0.2 the third channel wins the second row once its gain lifts it
    assert list(bin_index(readings, np.array([1.0, 1.0, 1.3]), dark=0.2)) == [0, 2]
