"""Piston-v0 follows the Gymnasium and Stable-Baselines3 APIs, with zero checker warnings."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import phasing_env
from phasing_env import PistonEnv, PistonVectorEnv

from . import SENSOR


@pytest.fixture(scope="module")
def env() -> PistonEnv:
    return gym.make("Piston-v0", sensor=SENSOR).unwrapped


def test_import_registers_piston_v0_with_vector_entry_point_and_episode_length() -> None:
    spec = gym.spec("Piston-v0")
    assert spec.entry_point == "phasing_env.piston_env:PistonEnv"
    assert spec.vector_entry_point == "phasing_env.vector_env:PistonVectorEnv"
    assert spec.max_episode_steps == phasing_env.MAX_EPISODE_STEPS == 1000


def test_make_passes_keyword_arguments_and_wraps_in_a_time_limit() -> None:
    env = gym.make("Piston-v0", scenario="drift", photon_flux=3e3, sensor=SENSOR)
    assert env.spec.max_episode_steps == 1000
    assert env.unwrapped.photon_flux == 3e3
    assert env.unwrapped.scenario == phasing_env.PRESETS["drift"]


@pytest.mark.slow
def test_module_prefixed_id_works_without_importing_the_package() -> None:
    code = ("import gymnasium as gym, sys; e = gym.make('phasing_env:Piston-v0', sensor=sys.argv[1] or None); "
            "o, _ = e.reset(seed=0); print(type(e.unwrapped).__name__, o.shape)")
    out = subprocess.run([sys.executable, "-c", code, SENSOR or ""], capture_output=True, text=True, check=True,
                         timeout=300)
    assert out.stdout.split() == ["PistonEnv", "(11,)"]


def test_gymnasium_check_env_passes_with_zero_warnings(env: PistonEnv) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert [str(w.message) for w in caught] == []


def test_stable_baselines3_check_env_passes_with_zero_warnings(env: PistonEnv) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    assert [str(w.message) for w in caught] == []


def test_spaces_and_observation_layout(env: PistonEnv) -> None:
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    space = env.observation_space
    assert space.shape == (11,) and space.dtype == np.float32
    assert np.all(space.low[:10] == 0) and np.all(space.high[:10] == 2)
    assert space.low[10] == -1 and space.high[10] == 1
    assert env.n_regions == 10 and env.command_index == 10
    obs, _ = env.reset(seed=1)
    assert obs[env.command_index] == 0.0
    obs, *_ = env.step(np.array([0.25], dtype=np.float32))
    assert obs[env.command_index] == np.float32(0.25)
    plain = gym.make("Piston-v0", sensor=SENSOR, observe_command=False).unwrapped
    assert plain.observation_space.shape == (10,) and plain.command_index is None
    assert plain.reset(seed=1)[0].shape == (10,)


def test_controller_attributes(env: PistonEnv) -> None:
    assert env.wavelength_m == pytest.approx(600e-9)
    assert env.max_step_m == 60e-9 and env.frame_rate_hz == 1000.0 and env.frame_period_s == 1e-3
    assert env.latency_frames == 1 and env.photon_flux == 1e5 and env.dark_signal == 0.0
    cal = env.calibration
    for arr in (cal.a, cal.b, cal.c):
        assert isinstance(arr, np.ndarray) and arr.shape == (10,) and arr.dtype == np.float64
    assert np.all(cal.modulation <= 1 + 1e-9)
    # Without aberrations the readings follow the nominal calibration at the true residual.
    plain = gym.make("Piston-v0", sensor=SENSOR, aberration_rms_waves=0.0, scenario="static")
    plain.reset(seed=3)
    readings, expected = [], []
    for _ in range(200):
        obs, _, _, _, info = plain.step(np.zeros(1, dtype=np.float32))
        readings.append(obs[:10])
        expected.append(cal.energies(2 * np.pi * info["residual_waves"]))
    assert np.allclose(np.mean(readings, axis=0), np.mean(expected, axis=0), rtol=0.05, atol=2e-4)
    var = env.observation_variance(cal.a)
    assert var.shape == (10,) and np.all(var > 0)


def test_info_keys_and_reward_is_the_strehl_proxy(env: PistonEnv) -> None:
    _, info = env.reset(seed=4)
    keys = {"residual_m", "residual_waves", "fringe_order", "disturbance_m", "actuator_m", "command_m",
            "photon_counts", "loss_of_lock", "saturated", "stroke_limited", "aberration_index"}
    assert set(info) == keys
    for _ in range(30):
        _, reward, _, _, info = env.step(np.array([0.3], dtype=np.float32))
        assert set(info) == keys
        assert reward == pytest.approx(np.cos(np.pi * info["residual_waves"]) ** 2, abs=1e-12)
        assert info["residual_m"] == pytest.approx(info["disturbance_m"] - info["actuator_m"], abs=1e-18)
        assert info["residual_waves"] == pytest.approx(info["residual_m"] / env.wavelength_m)
        assert info["photon_counts"].shape == (10,) and isinstance(info["loss_of_lock"], bool)
        assert info["fringe_order"] == round(info["residual_waves"]) and isinstance(info["fringe_order"], int)
        assert info["saturated"] is False and info["stroke_limited"] is False  # the default flux and stroke


def test_info_says_when_the_adc_saturates_and_the_stroke_clips() -> None:
    bright = gym.make("Piston-v0", sensor=SENSOR, photon_flux=1e7, scenario="static").unwrapped  # > 65535 e-
    _, info = bright.reset(seed=2)
    full_scale = bright.photodiodes.full_scale_e
    assert info["saturated"] is True and info["photon_counts"].max() > full_scale
    env = gym.make("Piston-v0", sensor=SENSOR, scenario="static", actuator={"stroke_limit_m": 1.5e-7}).unwrapped
    env.reset(seed=2)
    limited = [env.step(np.array([1.0], dtype=np.float32))[4]["stroke_limited"] for _ in range(4)]
    assert limited == [False, False, True, True]  # 60 nm per step against a 150 nm stroke
    venv = PistonVectorEnv(num_envs=2, sensor=SENSOR, photon_flux=1e7, scenario="static")
    _, vinfo = venv.reset(seed=2)
    assert vinfo["saturated"].dtype == bool and vinfo["saturated"].all() and vinfo["_saturated"].all()


def test_reset_options_override_scenario_and_flux_for_one_episode(env: PistonEnv) -> None:
    env.reset(seed=0, options={"scenario": "static", "photon_flux": 0.0})
    # No light, no dark current: read noise alone, a few electrons normalised by 1.
    assert env.kernel.photon_flux[0] == 0.0
    d0 = env.step(np.zeros(1, dtype=np.float32))[4]["disturbance_m"]
    for _ in range(5):
        assert env.step(np.zeros(1, dtype=np.float32))[4]["disturbance_m"] == d0  # static
    env.reset()
    assert env.kernel.photon_flux[0] == env.photon_flux == 1e5


def test_render_rgb_array_shows_plane_readings_and_trace() -> None:
    env = gym.make("Piston-v0", sensor=SENSOR, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.array([0.1], dtype=np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (256, 912, 3)
    assert frame[:, :256].std() > 0 and frame[:, 520:].std() > 0


def test_make_vec_builds_the_native_vector_env() -> None:
    venv = gym.make_vec("Piston-v0", num_envs=3, vectorization_mode="vector_entry_point", sensor=SENSOR)
    assert isinstance(venv, PistonVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.max_episode_steps == 1000
    assert venv.single_action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (3, 11) and obs in venv.observation_space
    assert venv.seeds == [0, 1, 2]
    obs, reward, term, trunc, info = venv.step(np.zeros((3, 1), dtype=np.float32))
    assert reward.shape == term.shape == trunc.shape == (3,)
    assert info["photon_counts"].shape == (3, 10) and info["_residual_m"].all()
    assert np.array_equal(venv.episode_steps, [1, 1, 1])
    frames = gym.make_vec("Piston-v0", num_envs=2, vectorization_mode="vector_entry_point", sensor=SENSOR,
                          render_mode="rgb_array")
    frames.reset(seed=0)
    assert [f.shape for f in frames.render()] == [(256, 912, 3)] * 2


def test_vector_env_autoresets_on_the_next_step() -> None:
    venv = PistonVectorEnv(num_envs=2, max_episode_steps=3, sensor=SENSOR)
    venv.reset(seed=5)
    zeros = np.zeros((2, 1), dtype=np.float32)
    for _ in range(2):
        assert not venv.step(zeros)[3].any()
    _, _, _, trunc, _ = venv.step(zeros)
    assert trunc.all()
    _, reward, term, trunc, _ = venv.step(zeros)  # the reset step
    assert np.all(reward == 0) and not term.any() and not trunc.any()
    assert np.array_equal(venv.episode_steps, [0, 0])


def test_spec_sheet_docstring_has_every_section() -> None:
    doc = PistonEnv.__doc__
    for section in ("## Description", "## Action Space", "## Observation Space", "## Rewards", "## Starting State",
                    "## Episode End", "## Arguments", "## Version History"):
        assert section in doc
