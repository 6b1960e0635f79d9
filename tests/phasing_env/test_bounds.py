"""Observations stay in the space and rewards in [0, 1] for every preset and extreme settings; the
exact fast path agrees with brute-force propagation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import phasing_env
from phasing_env import ActuatorConfig, PhotodiodeConfig, PistonVectorEnv

from . import SENSOR

EXTREMES = {
    "no light": {"photon_flux": 0.0},
    "one photon": {"photon_flux": 1.0},
    "huge flux": {"photon_flux": 1e13},
    "stroke saturation": {"scenario": "static", "actuator": ActuatorConfig(stroke_limit_m=20e-9)},
    "bright dark current": {"photodiodes": PhotodiodeConfig(dark_current_e_per_s=1e9)},
    "huge read noise": {"photodiodes": PhotodiodeConfig(read_noise_e=1e5), "photon_flux": 10.0},
    "coarse adc": {"photodiodes": PhotodiodeConfig(adc_bits=1, gain_e_per_dn=100.0)},
    "no lag, no latency, ideal dac": {"actuator": ActuatorConfig(lag_time_constant_s=0.0, latency_frames=0,
                                                                 dac_bits=None, max_step_m=1e-6)},
}
CASES = {name: {"scenario": name} for name in phasing_env.PRESETS} | EXTREMES


@pytest.mark.parametrize("case", list(CASES))
def test_observations_in_space_and_rewards_in_unit_interval(case: str) -> None:
    n, steps = 16, 300
    venv = PistonVectorEnv(num_envs=n, max_episode_steps=120, sensor=SENSOR, terminate_on_loss_of_lock=True,
                           **CASES[case])
    obs, _ = venv.reset(seed=3)
    assert obs in venv.observation_space
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(-3, 3, (n, 1)).astype(np.float32)  # out of range: clipped
        obs, reward, _, _, info = venv.step(actions)
        assert obs in venv.observation_space, case
        assert np.all((reward >= 0) & (reward <= 1)), case
        assert np.all(np.isfinite(info["residual_m"])) and np.all(info["photon_counts"] >= 0)
    single = gym.make("Piston-v0", sensor=SENSOR, **CASES[case])
    obs, _ = single.reset(seed=1)
    for _ in range(50):
        obs, reward, *_ = single.step(single.action_space.sample())
        assert obs in single.observation_space and 0.0 <= reward <= 1.0


def test_extremes_do_what_they_say() -> None:
    def run(**kwargs: object) -> tuple[np.ndarray, dict]:
        env = gym.make("Piston-v0", sensor=SENSOR, **kwargs)
        env.reset(seed=0)
        for _ in range(20):
            obs, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
        return obs, info

    obs, info = run(photon_flux=0.0, photodiodes=PhotodiodeConfig(read_noise_e=0.0))
    assert np.all(obs[:10] == 0) and np.all(info["photon_counts"] == 0)  # darkness
    obs, _ = run(photon_flux=1e13)
    full_scale = 65535 / (0.8 * 1e13)
    assert np.all(obs[:10] <= np.float32(full_scale) * (1 + 1e-6))  # the ADC saturates
    _, info = run(scenario="static", actuator=ActuatorConfig(stroke_limit_m=20e-9))
    assert info["command_m"] == pytest.approx(20e-9)  # the stroke saturates


def test_out_of_range_actions_are_clipped() -> None:
    a, b = (gym.make("Piston-v0", sensor=SENSOR) for _ in range(2))
    a.reset(seed=9)
    b.reset(seed=9)
    for big, unit in ((5.0, 1.0), (-7.5, -1.0)):
        oa, ra, _, _, ia = a.step(np.array([big], dtype=np.float32))
        ob, rb, _, _, ib = b.step(np.array([unit], dtype=np.float32))
        assert ia["command_m"] == ib["command_m"]
        assert np.array_equal(oa[:10], ob[:10]) and ra == rb
        assert oa[10] == unit


@pytest.mark.slow
def test_fast_path_agrees_with_brute_force_propagation() -> None:
    noise_free = PhotodiodeConfig(photon_noise=False, read_noise_e=0.0, adc_bits=32, gain_e_per_dn=1e-6)
    kwargs = {"sensor": SENSOR, "photodiodes": noise_free, "scenario": "mixed", "observe_command": False}
    fast = gym.make("Piston-v0", **kwargs)
    brute = gym.make("Piston-v0", brute_force=True, **kwargs)
    obs_f, info_f = fast.reset(seed=5)
    obs_b, info_b = brute.reset(seed=5)
    assert info_f["aberration_index"] == info_b["aberration_index"]
    worst = np.max(np.abs(obs_f - obs_b)) / obs_b.max()
    for a in (1.0, -0.6, 0.3, 1.0, -1.0):  # the piston moves up to 0.1 waves within a frame
        obs_f, _, _, _, info_f = fast.step(np.array([a], dtype=np.float32))
        obs_b, _, _, _, info_b = brute.step(np.array([a], dtype=np.float32))
        assert info_f["residual_m"] == info_b["residual_m"]
        worst = max(worst, np.max(np.abs(obs_f - obs_b)) / obs_b.max())
    assert worst < 1e-5
