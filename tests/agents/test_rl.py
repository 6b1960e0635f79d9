"""RL: the training environment passes both env checkers, ``piston train-rl`` on a tiny budget
writes a loadable policy, and the shipped policy loads and beats bang-bang on every preset."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import agents
import phasing_env
from agents.features import FeatureConfig
from agents.policy import PolicyFileError, load_policy, shipped_policy_path
from agents.rl import TrainRLConfig, make_training_env
from odnn.sensor_io import sensor_metadata

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)


def test_training_env_passes_gymnasium_and_sb3_checks() -> None:
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    config = TrainRLConfig(sensor=SENSOR, scenario_context=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = make_training_env(config)
        gym_check(env.unwrapped, skip_render_check=True)
        sb3_check(env, warn=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (config.features.size,) and np.all(np.abs(obs) <= 10)


def test_features_see_the_residual_in_actuator_steps() -> None:
    """With the mirror at rest the first feature is the residual in units of max_step; on a static
    offset the increments are photon noise only."""
    env = make_training_env(TrainRLConfig(sensor=SENSOR, history_frames=4), scenario="static")
    obs, info = env.reset(seed=4)
    step_waves = env.unwrapped.max_step_m / env.unwrapped.wavelength_m
    # The readout uses the nominal calibration; the episode's aberration biases it by the sensor's
    # recorded aberrated continuous-readout RMS (4 sigma allowed).
    readout_rms = sensor_metadata(SENSOR)["metrics"]["evaluation_aberrated_0.05"]["continuous_rmse_waves"]
    assert obs[0] == pytest.approx(info["residual_waves"] / step_waves, abs=4 * readout_rms / step_waves)
    np.testing.assert_array_equal(obs[1:4], 0.0)  # the first frame is held: no motion yet
    for _ in range(10):
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    assert np.all(np.abs(obs[1:4]) < 1.0)  # < 0.01 waves per frame


@pytest.mark.slow
def test_train_rl_tiny_budget_writes_a_loadable_policy(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "agents.cli", "train-rl", "--algo", "ppo", "--timesteps", "512", "--n-envs", "2",
           "--scenarios", "static,drift", "--eval-every", "0", "--checkpoint-every", "512", "--out", str(out),
           "--no-progress", *(["--sensor", SENSOR] if SENSOR else [])]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(summary["residual_rms_waves"]) == {"static", "drift"}
    for name in ("policy.zip", "policy.json", "last.zip", "best.zip", "evaluations.json", "checkpoints/step_512.zip"):
        assert (out / name).is_file(), name
    assert not list(out.rglob(".*.tmp"))  # atomic writes leave no temporaries
    meta = json.loads((out / "policy.json").read_text())
    assert meta["command"].startswith("piston train-rl --algo ppo --timesteps 512")
    assert meta["config"]["timesteps"] == 512 and meta["algo"] == "ppo"
    trained = load_policy(out)
    env = gym.make(phasing_env.ENV_ID, scenario="static", sensor=SENSOR)
    result = agents.evaluate(trained.controller(env), env, episodes=1, seed=0)
    assert np.isfinite(result["residual_rms_waves"])


def test_load_policy_errors_name_the_fix(tmp_path: Path) -> None:
    with pytest.raises(PolicyFileError, match="train-rl"):
        load_policy(tmp_path / "missing.zip")
    (tmp_path / "p.zip").write_bytes(b"not a zip")
    with pytest.raises(PolicyFileError, match="sidecar"):
        load_policy(tmp_path / "p.zip")


def test_shipped_policy_loads_with_its_provenance() -> None:
    assert shipped_policy_path().is_file()
    trained = load_policy()
    meta = trained.metadata
    assert meta["command"].startswith("piston train-rl")
    # evaluated on the presets it was trained on (the presets of its time; seeing and space came later)
    assert set(meta["evaluation"]["results"]) == set(meta["config"]["scenarios"]) <= set(phasing_env.PRESETS)
    assert trained.model.observation_space.shape == (trained.features.size,)
    assert isinstance(trained.features, FeatureConfig)


def test_shipped_policy_beats_bang_bang_on_every_preset() -> None:
    """The shipped policy's target: below bang-bang's residual with no loss of lock on every
    preset a 1 kHz loop can follow (seeded, default flux), the ``space`` preset it never saw
    included; on ``seeing`` (a 4 ms time scale, beyond a 1 kHz loop with a frame of latency, where
    every controller stays near the open loop's 0.082 waves) no loss of lock and no worse than the
    open loop."""
    trained = load_policy()
    for scenario in phasing_env.PRESETS:
        env = gym.make(phasing_env.ENV_ID, scenario=scenario, sensor=SENSOR)
        rl = agents.evaluate(trained.controller(env), env, episodes=2, seed=0)
        assert rl["loss_of_lock_events"] == 0, scenario
        if scenario == "seeing":
            open_loop = phasing_env.PRESETS[scenario].open_loop_rms_m() / env.unwrapped.wavelength_m
            assert rl["residual_rms_waves"] < open_loop, scenario
            continue
        bb = agents.evaluate(agents.make("bang-bang", env), env, episodes=2, seed=0)
        assert rl["residual_rms_waves"] < bb["residual_rms_waves"], scenario


def test_numpy_actor_equals_sb3_predict() -> None:
    from agents.policy import numpy_actor

    trained = load_policy()
    act = numpy_actor(trained.model)
    assert act is not None
    obs = np.random.default_rng(0).uniform(-3, 3, (64, trained.features.size)).astype(np.float32)
    ours = np.clip([act(x)[0] for x in obs], -1, 1)
    ref = np.array([trained.model.predict(x, deterministic=True)[0][0] for x in obs])
    np.testing.assert_allclose(ours, ref, atol=1e-6)
