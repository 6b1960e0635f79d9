"""The true sensor's hardware errors in the loop (``sensor_errors=``): the fast path is exact for a
misaligned, detuned sensor, controllers keep the design's calibration, and bad errors fail at
construction."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from phasing_env import EnvConfig, PhotodiodeConfig
from phasing_env.sensor_errors import SensorErrors

from . import SENSOR

#: Layer 2 one neuron across the baseline, both gaps between layers 1.25 mm long, the light 2 nm red.
BENCH = {"layer_shifts_neurons": ((0, 0), (0, 1), (0, 0)), "gap_errors_m": (1.25e-3, 1.25e-3, 0.0),
         "wavelength_offset_m": 2e-9}


def _quiet(**kwargs: object) -> gym.Env:
    noise_free = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)
    return gym.make("Piston-v0", sensor=SENSOR, photodiodes=noise_free, observe_command=False,
                    aberration_pool_size=1, **kwargs)


@pytest.mark.slow
def test_misaligned_detuned_sensor_fast_path_agrees_with_brute_force() -> None:
    fast = _quiet(scenario="mixed", sensor_errors=BENCH)
    brute = _quiet(scenario="mixed", sensor_errors=BENCH, brute_force=True)
    design = _quiet(scenario="mixed")
    obs = [e.reset(seed=5)[0] for e in (fast, brute, design)]
    worst, moved = np.max(np.abs(obs[0] - obs[1])) / obs[1].max(), np.max(np.abs(obs[0] - obs[2])) / obs[2].max()
    for a in (1.0, -1.0):  # the piston moves up to 0.1 waves within a frame
        obs = [e.step(np.array([a], dtype=np.float32))[0] for e in (fast, brute, design)]
        worst = max(worst, np.max(np.abs(obs[0] - obs[1])) / obs[1].max())
    assert worst < 1e-5  # exact: the perturbed calibration and the detuned phase
    assert moved > 0.05  # and the errors matter


def test_controllers_read_the_design_calibration_while_the_readings_change() -> None:
    true = gym.make("Piston-v0", sensor=SENSOR, scenario="static", aberration_rms_waves=0.0,
                    sensor_errors={"layer_shifts_neurons": ((0, 0), (0, 1), (0, 0))})
    design = gym.make("Piston-v0", sensor=SENSOR, scenario="static", aberration_rms_waves=0.0,
                      sensor_errors=SensorErrors())  # all zero: the design itself
    assert design.unwrapped.config.sensor_errors is None
    for name in ("a", "b", "c"):
        assert np.array_equal(getattr(true.unwrapped.plant.calibration, name),
                              getattr(design.unwrapped.plant.calibration, name))
    o_true, _ = true.reset(seed=3)
    o_design, _ = design.reset(seed=3)
    assert not np.allclose(o_true, o_design, rtol=0.02)
    bench = true.unwrapped.kernel.episode_bench(0)
    assert bench.layer_shifts_neurons[1] == (1.0, 0.0)  # (dx, dy) given, odnn's (dy, dx) stored


def test_random_errors_are_drawn_per_realisation_from_the_pool_seed() -> None:
    errors = {"layer_shifts_neurons": ((0, 0), ((-0.5, 0.5), 0), (0, 0)), "phase_error_rms_rad": (0.0, 0.1)}
    cfg = EnvConfig(sensor=SENSOR, scenario="static", aberration_rms_waves=0.0, aberration_pool_size=2,
                    sensor_errors=errors)
    assert cfg.sensor_errors.is_random
    env = gym.make("Piston-v0", config=cfg)
    pool = env.unwrapped.kernel.pool
    assert pool.size == 2 and pool.perturbations[0] != pool.perturbations[1]
    for p in pool.perturbations:
        assert abs(p.layer_shifts_neurons[1][0]) <= 0.5 and 0 <= p.phase_noise_rad <= 0.1
    again = gym.make("Piston-v0", config=cfg.replace(aberration_pool_seed=0)).unwrapped.kernel.pool
    assert again.perturbations == pool.perturbations


@pytest.mark.parametrize(("errors", "message"), [
    ({"gap_errors_m": ((1e-3, -1e-3), 0, 0)}, r"gap_errors_m\[0\] must be a \(low, high\) range with low <= high"),
    ({"phase_error_rms_rad": -0.1}, "phase_error_rms_rad must be >= 0"),
    ({"layer_shifts_neurons": ((0, 0), (0, (0, 900)), (0, 0))}, "leaves the 400-neuron grid"),
    ({"layer_shifts_neurons": ((0, 1),)}, "layer_shifts_neurons has 1 entries but the network has 3 layers"),
    ({"wavelength_offset_m": -7e-7}, "wavelength_offset_m must be > -6e-07"),
    ({"layer_shifts_neurons": ((0, 0, 1),)}, r"layer_shifts_neurons\[0\] must be a \(dx, dy\) pair"),
])
def test_bad_sensor_errors_fail_at_construction(errors: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        gym.make("Piston-v0", sensor=SENSOR, sensor_errors=errors)


def test_unknown_sensor_error_field_names_the_fields() -> None:
    with pytest.raises(TypeError, match="the fields are"):
        EnvConfig(sensor_errors={"layer_shift": 1})


def test_ranges_are_checked_at_their_worst_slip_and_a_fixed_etch_keeps_its_plate() -> None:
    # Each plate within +-60 neurons fits the robust sensor's 800-neuron window alone, but two neighbours at
    # opposite ends slip by 120, more than the window leaves beside the steepest light.
    with pytest.raises(ValueError, match=r"sensor_errors: .*would wrap"):
        gym.make("Piston-v0", sensor=SENSOR, aberration_rms_waves=0.0,
                 sensor_errors={"layer_shifts_neurons": (((-60, 60), 0), ((-60, 60), 0), (0, 0))})
    errors = SensorErrors(layer_shifts_neurons=((0, 0), ((-0.5, 0.5), 0), (0, 0)), phase_error_rms_rad=0.05,
                          phase_error_seed=7)
    rng = np.random.default_rng(0)
    draws = [errors.perturbation(600e-9, rng) for _ in range(3)]
    assert {p.phase_noise_seed for p in draws} == {7} and len({p.layer_shifts_neurons for p in draws}) == 3
    assert errors.perturbation(600e-9, np.random.default_rng(0), shift_step=0.5).layer_shifts_neurons[1][1] in (
        -0.5, 0.0, 0.5)  # rounded to what a block model represents
