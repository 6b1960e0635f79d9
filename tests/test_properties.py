"""Property tests (hypothesis): invariants over random fields, networks, pistons and env configs."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import phasing_env
from odnn.network import DiffractiveNetwork, NetworkConfig, quantize_phase
from odnn.propagation import angular_spectrum, minimum_pad_factor
from odnn.regions import RegionLayout
from odnn.sensor import PistonSensor
from odnn.telescope import TelescopeConfig

from .phasing_env.test_determinism import run_single_and_vector

DX, WAVE = 15e-6, 600e-9
FAST = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _compact_field(n: int, seed: int) -> torch.Tensor:
    """A random smooth field well inside an ``n`` grid (so no light leaves a padded window)."""
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randn(n, n, dtype=torch.complex128, generator=gen)
    c = (torch.arange(n, dtype=torch.float64) - n // 2) / (n / 8)
    envelope = torch.exp(-(c[:, None] ** 2 + c[None, :] ** 2))
    # Low-pass: keep the central eighth of the spectrum.
    spectrum = torch.fft.fftshift(torch.fft.fft2(noise))
    mask = torch.zeros(n, n)
    mask[n // 2 - n // 16:n // 2 + n // 16, n // 2 - n // 16:n // 2 + n // 16] = 1
    smooth = torch.fft.ifft2(torch.fft.ifftshift(spectrum * mask))
    return smooth * envelope


@FAST
@given(seed=st.integers(0, 2**31 - 1), distance_m=st.floats(0.005, 0.05), alpha=st.complex_numbers(max_magnitude=3))
def test_propagation_is_linear_and_conserves_energy(seed: int, distance_m: float, alpha: complex) -> None:
    n = 64
    f, g = _compact_field(n, seed), _compact_field(n, seed + 1)
    pad = minimum_pad_factor(n, DX, WAVE, distance_m)
    prop = lambda u: angular_spectrum(u, DX, WAVE, distance_m, pad_factor=pad)  # noqa: E731
    combined = prop(f + alpha * g)
    separate = prop(f) + alpha * prop(g)
    assert (combined - separate).norm() <= 1e-10 * max(combined.norm().item(), 1e-300)
    energy_in = (f.abs() ** 2).sum()
    energy_out = (prop(f).abs() ** 2).sum()
    assert abs(energy_out / energy_in - 1).item() < 1e-4


@FAST
@given(levels=st.integers(2, 32), phases=st.lists(st.floats(-100, 100), min_size=1, max_size=50))
def test_quantisation_always_yields_the_stated_levels(levels: int, phases: list[float]) -> None:
    q = quantize_phase(torch.tensor(phases, dtype=torch.float64), levels)
    index = q / (2 * math.pi / levels)
    assert torch.allclose(index, index.round(), atol=1e-9)
    assert ((index.round() >= 0) & (index.round() < levels)).all()
    # Nearest level: never more than half a step away (modulo 2 pi).
    err = torch.remainder(torch.tensor(phases, dtype=torch.float64) - q + math.pi, 2 * math.pi) - math.pi
    assert (err.abs() <= math.pi / levels + 1e-9).all()


_SMALL_SENSORS: dict[int, PistonSensor] = {}


def _small_sensor(seed: int) -> PistonSensor:
    if seed not in _SMALL_SENSORS:
        net = DiffractiveNetwork(TelescopeConfig(grid_n=64),
                                 NetworkConfig(pad_factor=minimum_pad_factor(64, DX, WAVE, 0.11),
                                               regions=RegionLayout(size_px=4, radius_px=13),
                                               pixels="square", subpixels=1),
                                 torch.Generator().manual_seed(seed))
        _SMALL_SENSORS[seed] = PistonSensor(net, dtype=torch.complex128)
    return _SMALL_SENSORS[seed]


@FAST
@given(net_seed=st.integers(0, 3), aberr_seed=st.integers(0, 2**31 - 1),
       pistons=st.lists(st.floats(-2.0, 2.0), min_size=1, max_size=6), rms=st.floats(0.0, 0.2))
def test_fast_sensor_path_equals_brute_force(net_seed: int, aberr_seed: int, pistons: list[float], rms: float) -> None:
    sensor = _small_sensor(net_seed)
    aberr = sensor.telescope.random_aberrations(1, rms, torch.Generator().manual_seed(aberr_seed))
    waves = torch.tensor(pistons, dtype=torch.float64)
    fast = sensor.calibrate(aberr).energies(2 * math.pi * waves)
    slow = sensor.region_energies(waves * sensor.wavelength_m, aberr.expand(len(pistons), -1, -1))
    assert ((fast - slow).norm() / slow.norm()).item() < 1e-5


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=st.sampled_from(sorted(phasing_env.PRESETS)), seed=st.integers(0, 2**31 - 1),
       flux=st.one_of(st.just(0.0), st.floats(1.0, 1e9)), observe_command=st.booleans(),
       actions=st.lists(st.floats(-5, 5), min_size=30, max_size=30))
def test_observations_stay_in_the_space_and_rewards_in_unit_interval(
        scenario: str, seed: int, flux: float, observe_command: bool, actions: list[float]) -> None:
    env = gym.make("Piston-v0", scenario=scenario, photon_flux=flux, observe_command=observe_command)
    obs, _ = env.reset(seed=seed)
    assert env.observation_space.contains(obs)
    for a in actions:  # out-of-range actions are clipped to the space (documented)
        obs, reward, terminated, truncated, info = env.step(np.array([a], dtype=np.float32))
        assert env.observation_space.contains(obs)
        assert 0.0 <= reward <= 1.0
        assert np.isfinite(info["residual_m"])
        if terminated or truncated:
            obs, _ = env.reset()


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4), scenario=st.sampled_from(sorted(phasing_env.PRESETS)))
def test_single_and_vector_envs_agree_for_random_seeds(seed: int, n: int, scenario: str) -> None:
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(40, n, 1)).astype(np.float32)
    run_single_and_vector(n, 40, 15, seed, actions, scenario=scenario)
