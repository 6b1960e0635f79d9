"""Same seed, same trajectory; one vector env of N equals N single envs; no global random state."""

from __future__ import annotations

import random

import gymnasium as gym
import numpy as np
import pytest
import torch

import phasing_env  # noqa: F401  (registers Piston-v0)
from phasing_env import DisturbanceConfig, PistonVectorEnv
from phasing_env.kernel import PRECOMPUTE_MAX_ENVS

from . import SENSOR


def rollout(env: gym.Env, seed: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    """Observations, rewards and residuals of one seeded episode under fixed actions."""
    obs, info = env.reset(seed=seed)
    out = {"obs": [obs], "reward": [], "residual": [info["residual_m"]], "counts": [info["photon_counts"]]}
    for a in actions:
        obs, reward, term, trunc, info = env.step(a)
        out["obs"].append(obs)
        out["reward"].append(reward)
        out["residual"].append(info["residual_m"])
        out["counts"].append(info["photon_counts"])
        assert not term and not trunc
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("scenario", ["mixed", "turbulence"])
def test_same_seed_gives_identical_1000_step_rollouts(scenario: str) -> None:
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, (999, 1)).astype(np.float32)
    a = rollout(gym.make("Piston-v0", scenario=scenario, sensor=SENSOR), 42, actions)
    b = rollout(gym.make("Piston-v0", scenario=scenario, sensor=SENSOR), 42, actions)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    c = rollout(gym.make("Piston-v0", scenario=scenario, sensor=SENSOR), 43, actions)
    assert not np.array_equal(a["obs"], c["obs"])


def test_a_seeded_reset_restarts_the_same_episode() -> None:
    env = gym.make("Piston-v0", sensor=SENSOR)
    actions = np.full((50, 1), 0.2, dtype=np.float32)
    first = rollout(env, 7, actions)
    rollout(env, 8, actions)
    again = rollout(env, 7, actions)
    assert np.array_equal(first["obs"], again["obs"]) and np.array_equal(first["residual"], again["residual"])


def test_environment_leaves_global_random_state_untouched() -> None:
    gym.make("Piston-v0", sensor=SENSOR)  # load (and cache) the sensor first
    np_state = np.random.get_state()  # noqa: NPY002  (the legacy global state is what must stay untouched)
    py_state, torch_state = random.getstate(), torch.random.get_rng_state()
    env = gym.make("Piston-v0", sensor=SENSOR, aberration_pool_seed=123)  # a new pool is calibrated
    env.reset()
    env.reset(seed=1)
    for _ in range(200):
        env.step(env.action_space.sample())
    venv = PistonVectorEnv(num_envs=4, sensor=SENSOR, photon_flux=30.0)  # exact Poisson draws too
    venv.reset(seed=2)
    for _ in range(100):
        venv.step(np.zeros((4, 1), dtype=np.float32))
    assert np.array_equal(np.random.get_state()[1], np_state[1])  # noqa: NPY002
    assert random.getstate() == py_state
    assert torch.equal(torch.random.get_rng_state(), torch_state)


def run_single_and_vector(n: int, steps: int, max_steps: int, seed: int, actions: np.ndarray,
                          reset_options: dict | None = None, sensor: object = SENSOR, **kwargs: object) -> None:
    """Step ``n`` single envs and one vector env of ``n`` side by side and compare everything."""
    singles = [gym.make("Piston-v0", sensor=sensor, max_episode_steps=max_steps, **kwargs) for _ in range(n)]
    venv = gym.make_vec("Piston-v0", num_envs=n, vectorization_mode="vector_entry_point", sensor=sensor,
                        max_episode_steps=max_steps, **kwargs)
    v_obs, v_info = venv.reset(seed=seed, options=reset_options)
    for i, env in enumerate(singles):
        obs, info = env.reset(seed=seed + i, options=reset_options)
        assert np.array_equal(obs, v_obs[i])
        assert info["residual_m"] == v_info["residual_m"][i]
    done = [False] * n
    for t in range(steps):
        v_obs, v_reward, v_term, v_trunc, v_info = venv.step(actions[t])
        for i, env in enumerate(singles):
            if done[i]:  # the vector env autoresets this sub-environment now (NEXT_STEP)
                obs, info = env.reset()
                reward, term, trunc = 0.0, False, False
            else:
                obs, reward, term, trunc, info = env.step(actions[t, i])
            done[i] = term or trunc
            assert np.array_equal(obs, v_obs[i]), (t, i)
            assert (reward, term, trunc) == (v_reward[i], v_term[i], v_trunc[i]), (t, i)
            for key in ("residual_m", "disturbance_m", "actuator_m", "command_m"):  # bytes: the sign of zero too
                assert np.float64(info[key]).tobytes() == np.float64(v_info[key][i]).tobytes(), (t, i, key)
            for key in ("loss_of_lock", "aberration_index", "saturated", "stroke_limited", "fringe_order"):
                assert info[key] == v_info[key][i], (t, i, key)
            assert np.array_equal(info["photon_counts"], v_info["photon_counts"][i]), (t, i)


def test_n_single_envs_equal_one_vector_env_step_for_step_across_autoresets() -> None:
    n, steps = 5, 400
    actions = np.random.default_rng(1).uniform(-1.5, 1.5, (steps, n, 1)).astype(np.float32)
    # Episodes of 90 steps: several autoresets, falling at every position of the 64-frame noise blocks.
    run_single_and_vector(n, steps, 90, 100, actions)


def test_single_envs_equal_a_vector_env_large_enough_to_prepare_its_noise_per_frame() -> None:
    n, steps = PRECOMPUTE_MAX_ENVS + 4, 150  # the batch takes the per-frame branch, single envs the per-block one
    actions = np.random.default_rng(4).uniform(-1.5, 1.5, (steps, n, 1)).astype(np.float32)
    run_single_and_vector(n, steps, 70, 300, actions, reset_options={"photon_flux": 300.0})


def test_single_and_vector_agree_with_exact_poisson_draws_and_options() -> None:
    n, steps = 3, 150
    actions = np.random.default_rng(2).uniform(-1, 1, (steps, n, 1)).astype(np.float32)
    # Dim light (160 photoelectrons in all): means below 50 draw exactly from each env's generator; the options
    # hold for the first episode only, so later episodes of the vector env mix two scenarios.
    run_single_and_vector(n, steps, 40, 7, actions, reset_options={"scenario": "vibration", "photon_flux": 200.0},
                          terminate_on_loss_of_lock=True)


@pytest.mark.parametrize("scenario", ["seeing", "space", pytest.param(
    DisturbanceConfig(vibration_amplitudes_m=(6e-9, 3e-9), vibration_frequencies_hz=(450.0, 30.0)), id="fast-line")])
def test_single_and_vector_agree_with_seeing_or_space_and_a_switch_of_scenario(scenario: object) -> None:
    n, steps = 4, 160
    actions = np.random.default_rng(6).uniform(-1, 1, (steps, n, 1)).astype(np.float32)
    # The first episodes have seeing (or wandering lines), later ones the default mix: the vector env steps
    # both at once.
    # Actions large enough to lose lock: terminations at different steps leave the vector env stepping envs of
    # both scenarios at once (their counts must not depend on each other).
    run_single_and_vector(n, steps, 50, 17, actions * 3, reset_options={"scenario": scenario},
                          terminate_on_loss_of_lock=True)


def test_gymnasium_sync_vector_env_of_piston_v0_equals_the_native_vector_env() -> None:
    n, steps = 3, 150
    kwargs = {"sensor": SENSOR, "max_episode_steps": 40}
    sync = gym.make_vec("Piston-v0", num_envs=n, vectorization_mode="sync", **kwargs)
    native = gym.make_vec("Piston-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    assert np.array_equal(sync.reset(seed=21)[0], native.reset(seed=21)[0])
    actions = np.random.default_rng(3).uniform(-1, 1, (steps, n, 1)).astype(np.float32)
    for t in range(steps):
        a, b = sync.step(actions[t]), native.step(actions[t])
        for x, y in zip(a[:4], b[:4], strict=True):
            assert np.array_equal(x, y), t
        assert np.array_equal(a[4]["residual_m"], b[4]["residual_m"]), t


@pytest.mark.parametrize(
    ("actuator", "photodiodes", "extra"),
    [
        # No DAC, no lag, no latency, stroke saturation within a few frames.
        ({"dac_bits": None, "lag_time_constant_s": 0.0, "latency_frames": 0, "stroke_limit_m": 2e-7}, {}, {}),
        # A DAC so coarse that small commands round to (signed) zero, no lag.
        ({"dac_bits": 4, "lag_time_constant_s": 0.0, "stroke_limit_m": 1e-6}, {}, {}),
        # Coarse DAC, long latency, gain and a small ADC that saturates.
        ({"dac_bits": 8, "latency_frames": 3, "lag_time_constant_s": 1e-3}, {"gain_e_per_dn": 2.5, "adc_bits": 9}, {}),
        # The default gain with an ADC small enough that the brightest photodiode saturates (the default clip).
        ({}, {"adc_bits": 11}, {}),
        # No photon noise, no read noise, dark current; no command in the observation.
        ({}, {"photon_noise": False, "read_noise_e": 0.0, "dark_current_e_per_s": 2e4}, {"observe_command": False}),
        # Photon noise without read noise, and an episode-by-episode switch between dim light (the batched path of
        # the single env) and bright light (its scalar path).
        ({}, {"read_noise_e": 0.0}, {"terminate_on_loss_of_lock": True}),
    ],
)
def test_single_env_scalar_path_equals_the_batched_path(actuator: dict, photodiodes: dict, extra: dict) -> None:
    n, steps = 2, 300
    actions = np.random.default_rng(5).uniform(-1.5, 1.5, (steps, n, 1)).astype(np.float32)
    options = {"photon_flux": 150.0} if extra.get("terminate_on_loss_of_lock") else None
    run_single_and_vector(n, steps, 45, 11, actions, reset_options=options, actuator=actuator,
                          photodiodes=photodiodes, **extra)


def test_single_env_takes_the_scalar_path_in_bright_light_and_the_batched_path_in_dim_light() -> None:
    env = gym.make("Piston-v0", sensor=SENSOR).unwrapped
    env.reset(seed=0)
    assert env.kernel.scalar.ready
    env.reset(seed=0, options={"photon_flux": 150.0})
    assert not env.kernel.scalar.ready


def test_single_env_takes_the_batched_path_where_libm_and_numpy_differ(monkeypatch: pytest.MonkeyPatch) -> None:
    import phasing_env.scalar_step as scalar_step

    assert scalar_step.libm_matches_numpy() in (True, False)
    monkeypatch.setattr(scalar_step, "libm_matches_numpy", lambda: False)
    n, steps = 2, 60
    actions = np.random.default_rng(8).uniform(-1, 1, (steps, n, 1)).astype(np.float32)
    run_single_and_vector(n, steps, 50, 21, actions)
    env = gym.make("Piston-v0", sensor=SENSOR).unwrapped
    env.reset(seed=0)
    assert not env.kernel.scalar.ready


def test_a_seeded_episode_does_not_depend_on_the_episode_before() -> None:
    # Wandering lines and events draw per block while their episode runs; a seeded reset must not
    # draw the ending episode's share from the new generator.
    cfg = DisturbanceConfig(vibration_amplitudes_m=(1e-8,), vibration_frequencies_hz=(40.0,),
                            vibration_wander_fraction=(0.02,), dropout_rate_hz=20.0, step_rate_hz=20.0,
                            step_rms_m=2e-8)
    actions = np.random.default_rng(3).uniform(-1, 1, (130, 1)).astype(np.float32)

    def episode(env: gym.Env) -> list[bytes]:
        obs, _ = env.reset(seed=0)
        return [obs.tobytes()] + [env.step(a)[0].tobytes() for a in actions]

    fresh = episode(gym.make("Piston-v0", sensor=SENSOR, scenario=cfg, aberration_rms_waves=0.0))
    for before in ("static", cfg):  # the episode before: without, then with, wandering lines and events
        env = gym.make("Piston-v0", sensor=SENSOR, scenario=cfg, aberration_rms_waves=0.0)
        env.reset(seed=9, options={"scenario": before})
        for a in actions[:70]:  # past a block boundary
            env.step(a)
        assert episode(env) == fresh
