"""The environment with a two-wavelength sensor: both bands read every frame, exact against brute force."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import phasing_env
from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.telescope import TelescopeConfig
from phasing_env import DisturbanceConfig, PhotodiodeConfig

from . import SENSOR

SMALL_TEL = TelescopeConfig(grid_n=100)
DUAL_NET = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20), pixels="point", subpixels=1,
                         material="fused_silica", second_wavelength_m=560e-9)
NOISE_FREE = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)
WAVE = 600e-9


@pytest.fixture(scope="module")
def dual() -> PistonSensor:
    return PistonSensor(DiffractiveNetwork(SMALL_TEL, DUAL_NET, torch.Generator().manual_seed(4)),
                        dtype=torch.complex128)


def _env(sensor: PistonSensor, **kwargs: object) -> gym.Env:
    return gym.make("Piston-v0", sensor=sensor, **{"telescope": SMALL_TEL, **kwargs})


def test_the_observation_holds_both_bands_then_the_command(dual: PistonSensor) -> None:
    env = _env(dual, scenario="coarse")
    obs, _ = env.reset(seed=0)
    plant = env.unwrapped.plant
    k = dual.n_regions
    assert obs.shape == (2 * k + 1,) == env.observation_space.shape
    assert plant.n_regions == k and plant.n_readings == 2 * k and plant.command_index == 2 * k
    first, second = plant.bands
    assert (first.wavelength_m, second.wavelength_m) == (600e-9, 560e-9)
    assert second.phase_scale == pytest.approx(600 / 560, rel=1e-15)
    assert first.light_fraction == second.light_fraction == 0.5 and second.first_reading == k
    # each band's nominal response is its own calibration, times its share of the light
    responses = dual.calibrate_bands()
    for band, response in zip(plant.bands, responses, strict=True):
        np.testing.assert_allclose(band.calibration.b, 0.5 * response.b.numpy()[0], rtol=1e-12)
    assert plant.calibration is first.calibration


@pytest.mark.parametrize(("scenario", "errors"), [
    ("coarse", None),
    # a fast line: the exposure at sub-frame nodes, each band at its own phase
    (DisturbanceConfig(static_offset_range_m=2e-6, vibration_amplitudes_m=(30e-9,), vibration_frequencies_hz=(300.0,)),
     None),
    # a bench with a shifted layer and detuned light: each band detuned alike, seen through the shift
    ("coarse", {"layer_shifts_neurons": ((0.0, 1.0), (0.0, 0.0), (0.0, 0.0)), "wavelength_offset_m": 1.5e-9}),
])
def test_both_bands_match_brute_force_propagation(dual: PistonSensor, scenario: object, errors: dict | None) -> None:
    kwargs = {"scenario": scenario, "photodiodes": NOISE_FREE, "aberration_pool_size": 2, "flux_split": 0.3,
              "sensor_errors": errors}
    fast, brute = _env(dual, **kwargs), _env(dual, brute_force=True, **kwargs)
    obs_f, info = fast.reset(seed=5)
    obs_b, _ = brute.reset(seed=5)
    assert abs(info["residual_waves"]) > 0.5  # beyond the one-band range
    actions = np.random.default_rng(1).uniform(-1, 1, (6, 1)).astype(np.float32)
    worst = np.max(np.abs(obs_f - obs_b)) / obs_b.max()
    for a in actions:
        obs_f, obs_b = fast.step(a)[0], brute.step(a)[0]
        worst = max(worst, np.max(np.abs(obs_f - obs_b)) / obs_b.max())
    assert worst < 1e-5


def test_the_flux_split_shares_the_light_and_the_bands_see_their_own_phase(dual: PistonSensor) -> None:
    quiet = {"photodiodes": NOISE_FREE, "aberration_rms_waves": 0.0, "scenario": "coarse", "observe_command": False}
    k = dual.n_regions
    env = _env(dual, flux_split=0.8, **quiet)
    obs, info = env.reset(seed=2)
    r, dark = info["residual_m"], env.unwrapped.dark_signal
    cal = dual.calibrate_bands()
    for band, fraction, wavelength in ((0, 0.8, 600e-9), (1, 0.2, 560e-9)):
        c = cal[band].numpy().row(0)
        phi = 2 * math.pi * r / wavelength  # the first frame holds the piston: no fringe loss
        expected = fraction * (c.a + c.b * math.cos(phi) + c.c * math.sin(phi))
        np.testing.assert_allclose(obs[band * k:(band + 1) * k], expected + dark, rtol=1e-5)


def test_coarse_is_a_scenario_beyond_one_wave_and_not_a_default_preset() -> None:
    coarse = phasing_env.resolve_scenario("coarse")
    assert coarse is phasing_env.COARSE and "coarse" not in phasing_env.PRESETS
    assert coarse.static_offset_range_m == 3e-6
    assert coarse.open_loop_rms_m() / WAVE > 2.8  # (3 um / sqrt 3 = 2.9 waves)


def test_bad_two_band_input_is_refused_with_the_fix(dual: PistonSensor) -> None:
    for bad in (0.0, 1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match=r"flux_split .* in \(0.0, 1.0\)"):
            _env(dual, flux_split=bad)
    with pytest.raises(ValueError, match="splits the light of a two-wavelength sensor, and this one reads one band"):
        gym.make("Piston-v0", sensor=SENSOR, flux_split=0.5)
    moving = DisturbanceConfig(image_motion={"common_rms_neurons": 0.05})
    with pytest.raises(ValueError, match="image_motion is not modelled for a two-wavelength sensor"):
        _env(dual, scenario=moving)
    env = _env(dual)
    with pytest.raises(ValueError, match="image_motion is not modelled for a two-wavelength sensor"):
        env.reset(options={"scenario": moving})


def test_the_single_environment_steps_on_floats_bit_for_bit_as_the_batched_path(dual: PistonSensor) -> None:
    from .test_determinism import run_single_and_vector

    actions = np.random.default_rng(4).uniform(-1, 1, (150, 2, 1)).astype(np.float32)
    bright = {"telescope": SMALL_TEL, "scenario": "coarse", "aberration_pool_size": 2, "photon_flux": 1e10}
    env = _env(dual, **bright)  # (the untrained test sensor's regions get 3e-5 of the light: bright light)
    env.reset(seed=0)
    assert env.unwrapped.kernel.scalar.ready  # the single environment takes the float path
    run_single_and_vector(2, 150, 80, 13, actions, sensor=dual, **bright)
