"""Controllers on a two-wavelength sensor: the unwrapped readout, the fringe tracker, the loop beyond one wave."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import phasing_env  # noqa: F401  (registers Piston-v0)
from agents.plant import PlantModel
from agents.readout import FringeTracker, TwoWavelengthReadout
from odnn.network import DiffractiveNetwork, NetworkConfig
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.telescope import TelescopeConfig
from phasing_env import PhotodiodeConfig

from ..phasing_env import SENSOR

SMALL_TEL = TelescopeConfig(grid_n=100)
DUAL_NET = NetworkConfig(pad_factor=4.0, regions=RegionLayout(size_px=6, radius_px=20), pixels="point", subpixels=1,
                         material="fused_silica", second_wavelength_m=560e-9)
NOISE_FREE = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)


@pytest.fixture(scope="module")
def dual() -> PistonSensor:
    return PistonSensor(DiffractiveNetwork(SMALL_TEL, DUAL_NET, torch.Generator().manual_seed(4)),
                        dtype=torch.complex128)


def _env(sensor: PistonSensor, **kwargs: object) -> gym.Env:
    return gym.make("Piston-v0", sensor=sensor, telescope=SMALL_TEL, **kwargs)


def _readings(plant: PlantModel, piston_waves: float) -> np.ndarray:
    """Noise-free readings of both bands at a held piston (the plant's own model)."""
    parts = []
    for band in plant.bands:
        cal, phi = band.calibration, 2 * math.pi * piston_waves * band.phase_scale
        parts.append(cal.a + cal.b * math.cos(phi) + cal.c * math.sin(phi) + plant.dark_signal)
    return np.concatenate(parts)


def test_one_frame_of_both_bands_reads_the_piston_over_many_waves(dual: PistonSensor) -> None:
    env = _env(dual, photodiodes=NOISE_FREE, aberration_rms_waves=0.0, scenario="coarse")
    readout = TwoWavelengthReadout(PlantModel.from_env(env))
    assert readout.synthetic_waves == pytest.approx(560 / 40)  # Lambda = 8.4 um = 14 waves of 600 nm
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        piston, order, coarse = readout.piston_waves(obs[:-1])
        assert piston == pytest.approx(info["residual_waves"], abs=1e-6)
        assert order == round(info["residual_waves"]) and coarse == pytest.approx(piston, abs=1e-4)
    # beyond half the synthetic wavelength it aliases by 14 waves
    plant = PlantModel.from_env(env)
    assert readout.piston_waves(_readings(plant, 7.2))[0] == pytest.approx(7.2 - 14, abs=1e-6)


def test_the_tracker_follows_the_mirror_and_the_vote_corrects_a_wrong_order(dual: PistonSensor) -> None:
    plant = PlantModel.from_env(_env(dual, aberration_rms_waves=0.0))
    tracker = FringeTracker(TwoWavelengthReadout(plant), vote_frames=8)
    assert tracker.start(_readings(plant, 3.3)) == pytest.approx(3.3, abs=1e-6)
    residual = 3.3
    for _ in range(60):  # the mirror slews 0.1 waves per frame: 6 waves, across fringes
        residual -= 0.1
        estimate = tracker.update(_readings(plant, residual), 0.1)
        assert estimate == pytest.approx(residual, abs=1e-6)
    assert tracker.corrections == 0
    tracker.start(_readings(plant, 0.3))
    tracker.piston_waves += 2.0  # a wrong first order (as a biased first frame would give)
    for frame in range(FringeTracker.FIRST_VOTE_FRAMES):  # the first, short vote catches it
        estimate = tracker.update(_readings(plant, 0.3), 0.0)
        assert estimate == pytest.approx(0.3 + (2.0 if frame < FringeTracker.FIRST_VOTE_FRAMES - 1 else 0.0), abs=1e-6)
    assert tracker.corrections == 2


def test_the_unwrapping_loop_closes_on_fringe_zero_where_one_band_cannot(dual: PistonSensor) -> None:
    # (the untrained test sensor puts 3e-5 of the light on its regions: 1e9 photons give it a coarse reading
    # good to 0.07 waves, as 1e5 do the shipped one)
    env = _env(dual, scenario="coarse", aberration_rms_waves=0.0, photon_flux=1e9)
    unwrap = agents.evaluate(agents.make("unwrap", env), env, episodes=4, seed=20)
    one_band = agents.evaluate(agents.make("integrator", env, readout="fit"), env, episodes=4, seed=20)
    assert unwrap["order_zero_fraction"] == 1.0 and unwrap["fringe_jumps"] == 0
    assert one_band["order_zero_fraction"] <= 0.5  # it locks on the nearest fringe
    assert unwrap["steady_rms_waves"] < 1.5 * one_band["steady_rms_waves"]
    ekf = agents.make("ekf-unwrap", env)
    many = agents.evaluate(ekf, env, episodes=4, seed=20)
    assert many["order_zero_fraction"] == 1.0 and many["fringe_jumps"] == 0
    assert many["steady_rms_waves"] < 1.5 * one_band["steady_rms_waves"]
    assert abs(ekf.telemetry_waves[0]) > 0.5  # its telemetry spans the waves it started from


def test_one_scan_calibrates_both_bands_in_place(dual: PistonSensor) -> None:
    # a strongly aberrated bench with fixed aberrations: the design's calibration is far off both bands
    bench = _env(dual, scenario="static", aberration_rms_waves=0.3, aberration_pool_size=1, photon_flux=1e9)
    cal = agents.calibrate(bench, seed=2)
    kernel, k = bench.unwrapped.kernel, dual.n_regions
    true = kernel.pool.response.row(0)
    for band, (fit, error) in enumerate(((cal.response, cal.standard_error), (cal.second_band, cal.second_band_error))):
        part = slice(band * k, (band + 1) * k)
        z = np.concatenate([(getattr(fit, x) - 0.5 * getattr(true, x)[part]) / getattr(error, x) for x in "abc"])
        assert np.all(np.abs(z) < 4.5), (band, z)
        design = bench.unwrapped.plant.bands[band].calibration
        assert np.max(np.abs(design.b - 0.5 * true.b[part]) / error.b) > 20
    # the readout built on the scan reads this bench's piston over many waves
    measured = TwoWavelengthReadout(PlantModel.from_env(bench, calibration=cal))
    designed = TwoWavelengthReadout(PlantModel.from_env(bench))
    errors = {"measured": [], "designed": []}
    for seed in range(8):
        obs, info = bench.reset(seed=seed, options={"scenario": "coarse"})
        for name, readout in (("measured", measured), ("designed", designed)):
            errors[name].append(abs(readout.piston_waves(obs[:-1])[0] - info["residual_waves"]))
    assert max(errors["measured"]) < 0.02 < max(errors["designed"])


def test_two_wavelength_controllers_refuse_what_they_cannot_read(dual: PistonSensor) -> None:
    one_band = gym.make("Piston-v0", sensor=SENSOR)
    for name in ("unwrap", "ekf-unwrap"):
        with pytest.raises(ValueError, match=r"needs a sensor that reads two bands.*sensor='dual'"):
            agents.make(name, one_band)
    env = _env(dual)
    one_band_scan = dataclasses.replace(agents.calibrate(_env(dual), seed=0), second_band=None, second_band_error=None)
    with pytest.raises(ValueError, match="calibration must be one of this environment's 2 band"):
        agents.make("unwrap", env, calibration=one_band_scan)
    with pytest.raises(ValueError, match="vote_threshold_waves"):
        FringeTracker(TwoWavelengthReadout(PlantModel.from_env(env)), vote_threshold_waves=0.4)
