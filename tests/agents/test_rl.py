"""RL: the training environment computes exactly the features the deployed controller computes,
``piston train-rl`` writes, resumes and names what it trains, every model it writes loads in the
comparison, and the shipped policy (inputs: readings and its own actions only) beats bang-bang on
every preset."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import agents
import phasing_env
from agents.features import FEATURES_VERSION, FeatureConfig
from agents.policy import PolicyController, PolicyFileError, load_policy, shipped_policy_path
from agents.rl import FeatureVecEnv, TrainRLConfig, make_training_env, shaped_reward, train_rl
from phasing_env import RANDOMISED
from phasing_env.sb3 import make_vec_env

SENSOR = os.environ.get("PISTON_TEST_SENSOR") or None  # None: the shipped sensor (CI)


class Scripted:
    """A stand-in for an SB3 model: plays given actions and records the observations it is shown
    (what :class:`PolicyController` feeds a policy)."""

    def __init__(self, actions: np.ndarray, size: int) -> None:
        self.actions, self.seen = list(actions), []
        self.observation_space = gym.spaces.Box(-10, 10, (size,))

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        self.seen.append(np.array(obs))
        return np.array([self.actions[len(self.seen) - 1]], dtype=np.float32), None


@pytest.mark.parametrize("layout", [FeatureConfig(history_frames=5, action_frames=2),
                                    FeatureConfig(history_frames=5, action_frames=2, predictor_order=3,
                                                  predictor_frames=50)], ids=["history", "predictor"])
def test_training_features_equal_the_deployed_controllers(layout: FeatureConfig) -> None:
    """Loop i of the training batch and a PolicyController on a single env seeded alike see the
    same features, frame for frame, across an episode boundary (the batch's terminal observation
    included); with the predictor, which fits from the seventh frame of each episode, too."""
    n, length, steps = 2, 20, 45
    train = FeatureVecEnv(make_vec_env(n, max_episode_steps=length, scenario="mixed", sensor=SENSOR), layout)
    train.seed(3)
    actions = np.random.default_rng(2).uniform(-1, 1, (steps, n)).astype(np.float32)
    first = train.reset()
    seen = [[first[i]] for i in range(n)]
    terminal = [[] for _ in range(n)]
    for t in range(steps):
        obs, reward, done, infos = train.step(actions[t][:, None])
        assert np.array_equal(reward, shaped_reward(np.array([d["residual_waves"] for d in infos])).astype(np.float32))
        for i in range(n):
            if done[i]:
                terminal[i].append(infos[i]["terminal_observation"])
            seen[i].append(obs[i])
    for i in range(n):
        env = gym.make("Piston-v0", scenario="mixed", sensor=SENSOR, max_episode_steps=length)
        # the controller's actions: the batch's, plus a discarded one on each terminal frame and the last frame
        played = []
        for t in range(steps):
            played.append(actions[t, i])
            if t % length == length - 1:
                played.append(0.0)
        model = Scripted(np.array([*played, 0.0]), layout.size)
        controller = PolicyController(env, model, layout)
        obs, _ = env.reset(seed=3 + i)
        start = True
        for _ in range(steps):
            action, _ = controller.predict(obs, episode_start=np.array([start]))
            obs, _, term, trunc, _ = env.step(action)
            start = False
            if term or trunc:
                controller.predict(obs)  # the terminal frame
                obs, _ = env.reset()
                start = True
        controller.predict(obs, episode_start=np.array([start]))
        # the batch's features in the controller's order: each episode's frames, then its terminal frame
        expected = []
        for t, features in enumerate(seen[i]):
            if t and t % length == 0:
                expected.append(terminal[i][t // length - 1])
            expected.append(features)
        assert len(model.seen) == len(expected) == steps + 1 + steps // length
        for k, (got, want) in enumerate(zip(model.seen, expected, strict=True)):
            np.testing.assert_array_equal(got, want, err_msg=f"loop {i}, observation {k}")


def test_the_randomised_training_draws_every_part_and_the_light() -> None:
    venv = make_training_env(TrainRLConfig(n_envs=64, sensor=SENSOR))
    venv.reset()
    kernel = venv.unwrapped.venv.kernel
    drawn = [kernel.episode_scenario(i) for i in range(64)]
    freqs = np.array([c.vibration_frequencies_hz for c in drawn])
    assert freqs.min() >= 5.0 and freqs.max() <= 200.0 and freqs[:, 1].max() > 150 and freqs[:, 0].min() < 10
    assert len({c.turbulence_rms_m for c in drawn}) == 64 and len({c.static_offset_range_m for c in drawn}) == 64
    flux = kernel.photon_flux
    assert flux.min() >= 1e3 and flux.max() <= 1e7 and flux.max() / flux.min() > 100
    assert RANDOMISED.ranges and venv.observation_space.shape == (TrainRLConfig().features.size,)


def test_config_checks_and_round_trip() -> None:
    c = TrainRLConfig(sensor=SENSOR, scenarios=("drift", "static"), photon_flux=1e4, photon_flux_range=None)
    assert TrainRLConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    with pytest.raises(ValueError, match="give one of photon_flux and photon_flux_range"):
        TrainRLConfig(photon_flux=1e4)
    with pytest.raises(ValueError, match="neither a preset nor 'randomised'"):
        TrainRLConfig(scenarios=("calm",))
    with pytest.raises(ValueError, match=r"unknown train-rl settings \['scenario_context'\]"):
        TrainRLConfig.from_dict({"scenario_context": True})


def _train(args: list[str], capsys: pytest.CaptureFixture[str]) -> subprocess.CompletedProcess:
    """``piston train-rl ARGS`` in this process (the sensor's calibration is cached across calls)."""
    from agents.cli import main

    argv = ["train-rl", *args, "--no-progress", *(["--sensor", SENSOR] if SENSOR else [])]
    capsys.readouterr()
    code = main(argv)
    out = capsys.readouterr()
    return subprocess.CompletedProcess(argv, code, out.out, out.err)


@pytest.mark.slow
def test_train_rl_writes_loadable_models_logs_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    settings = tmp_path / "ppo.toml"
    settings.write_text('n_envs = 2\nppo_n_steps = 64\nppo_batch_size = 64\neval_scenarios = ["static"]\n'
                        'scenarios = ["drift"]\n[extra]\nclip_range = 0.1\n')
    args = ["--algo", "ppo", "--timesteps", "256", "--config", str(settings), "--eval-every", "0",
            "--checkpoint-every", "128", "--out", str(out), "--tensorboard", str(tmp_path / "tb")]
    done = _train(args, capsys)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(summary["residual_rms_waves"]) == {"static"}
    for name in ("run.json", "policy.zip", "policy.json", "last.zip", "last.json", "best.zip", "best.json",
                 "evaluations.json", "progress.csv", "checkpoints/step_128.zip", "checkpoints/step_128.json"):
        assert (out / name).is_file(), name
    assert not list(out.rglob(".*.tmp"))  # atomic writes leave no temporaries
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    assert "train/value_loss" in (out / "progress.csv").read_text().splitlines()[0]
    meta = json.loads((out / "policy.json").read_text())
    assert meta["command"].startswith("piston train-rl --algo ppo --timesteps 256")
    assert meta["config"]["n_envs"] == 2 and meta["config"]["extra"] == {"clip_range": 0.1}
    assert meta["features_version"] == FEATURES_VERSION and meta["algo"] == "ppo"
    # every model it wrote is a policy the comparison loads
    env = gym.make(phasing_env.ENV_ID, scenario="static", sensor=SENSOR)
    for name in ("checkpoints/step_128.zip", "last.zip", "best.zip", "policy.zip"):
        controller = agents.make("ppo", env, policy=out / name)
        assert np.isfinite(agents.evaluate(controller, env, episodes=1, seed=0)["residual_rms_waves"])
    # resume: on from the newest checkpoint to a larger budget, with the recorded settings
    done = _train(["--timesteps", "512", "--out", str(out), "--resume"], capsys)
    assert done.returncode == 0, done.stderr[-2000:]
    meta = json.loads((out / "policy.json").read_text())
    assert meta["timesteps"] >= 512 and (out / "progress_from_256.csv").is_file()
    assert meta["command"].endswith("--timesteps 512 --out " + str(out) + " --resume --no-progress"
                                    + (f" --sensor {SENSOR}" if SENSOR else ""))
    bad = _train(["--timesteps", "1024", "--out", str(out), "--resume", "--gamma", "0.5"], capsys)
    assert bad.returncode == 2 and "these differ: ['gamma']" in bad.stderr


@pytest.mark.parametrize(("args", "message"), [
    (["--algo", "a2c"], "argument --algo: invalid choice: 'a2c'"),
    (["--scenarios", "calm"], "neither a preset nor 'randomised'"),
    (["--flux-range", "1e5", "1e3"], "photon_flux_range must have low <= high"),
    (["--resume", "--out", "/nonexistent/run"], "run.json does not exist"),
])
def test_train_rl_bad_input_exits_2_before_any_work(args: list[str], message: str, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--out", str(tmp_path / "r"), *args] if "--out" not in args else args
    if "--algo" in args:  # a choice: argparse exits
        with pytest.raises(SystemExit) as info:
            _train(argv, capsys)
        assert info.value.code == 2 and message in capsys.readouterr().err
        return
    done = _train(argv, capsys)
    assert done.returncode == 2 and message in done.stderr, done.stderr[-1000:]
    assert not (tmp_path / "r").exists()


def test_train_rl_bad_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("n_envs = [")
    done = _train(["--config", str(bad), "--out", str(tmp_path / "r")], capsys)
    assert done.returncode == 2 and "does not parse" in done.stderr
    bad.write_text("scenario_context = true\n")
    done = _train(["--config", str(bad), "--out", str(tmp_path / "r")], capsys)
    assert done.returncode == 2 and "unknown train-rl settings ['scenario_context']" in done.stderr


@pytest.mark.slow
def test_a_sac_policy_is_named_sac(tmp_path: Path) -> None:
    config = TrainRLConfig(algo="sac", timesteps=200, n_envs=2, sensor=SENSOR, scenarios=("static",),
                           eval_scenarios=("static",), eval_every=0, checkpoint_every=0, sac_learning_starts=100,
                           sac_batch_size=32)
    result = train_rl(config, tmp_path / "sac", progress=False)
    assert (tmp_path / "sac" / "replay_buffer.pkl").is_file()
    env = gym.make(phasing_env.ENV_ID, scenario="static", sensor=SENSOR)
    assert agents.make("sac", env, policy=result.policy_path).name == "sac"
    with pytest.raises(ValueError, match="was trained with sac, not ppo; name it as controller 'sac'"):
        agents.make("ppo", env, policy=result.policy_path)
    with pytest.raises(ValueError, match="controller 'sac' needs policy="):
        agents.make("sac", env)
    table = agents.compare(["sac"], ["static"], episodes=1, sensor=SENSOR, policy=result.policy_path)
    assert set(table.results) == {"sac"}
    from agents.policy import numpy_actor  # SAC's squashed actor in numpy, as SB3 predicts it

    model = load_policy(result.policy_path).model
    obs = np.random.default_rng(1).uniform(-3, 3, (32, config.features.size)).astype(np.float32)
    ours = np.array([numpy_actor(model)(x)[0] for x in obs])
    np.testing.assert_allclose(ours, [model.predict(x, deterministic=True)[0][0] for x in obs], atol=1e-6)


def test_load_policy_errors_name_the_fix(tmp_path: Path) -> None:
    with pytest.raises(PolicyFileError, match="train-rl"):
        load_policy(tmp_path / "missing.zip")
    (tmp_path / "p.zip").write_bytes(b"not a zip")
    with pytest.raises(PolicyFileError, match="sidecar"):
        load_policy(tmp_path / "p.zip")
    old = {"algo": "ppo", "features": {"history_frames": 16, "action_frames": 2, "scenario_context": True},
           "features_version": 2}
    (tmp_path / "p.json").write_text(json.dumps(old))
    with pytest.raises(PolicyFileError, match="feature layout 2, this code computes layout 3; retrain it"):
        load_policy(tmp_path / "p.zip")


def test_shipped_policy_loads_with_its_provenance_and_honest_inputs() -> None:
    assert shipped_policy_path().is_file()
    trained = load_policy()
    meta = trained.metadata
    assert meta["command"].startswith("piston train-rl")
    assert set(meta["evaluation"]["results"]) == set(meta["config"]["eval_scenarios"]) == set(phasing_env.PRESETS)
    # trained on the randomised disturbances and light; its inputs are the readout and its actions only
    assert meta["config"]["scenarios"] == ["randomised"] and meta["config"]["photon_flux_range"] == [1e3, 1e7]
    assert trained.features == FeatureConfig(**meta["features"]) and meta["features_version"] == FEATURES_VERSION
    assert trained.model.observation_space.shape == (trained.features.size,)


def test_shipped_policy_beats_bang_bang_on_every_preset() -> None:
    """The shipped policy's target: below bang-bang's residual with no loss of lock on every
    preset a 1 kHz loop can follow (seeded, default flux; it was told none of them); on ``seeing``
    (a 4 ms time scale, beyond a 1 kHz loop with a frame of latency, where every controller stays
    near the open loop's 0.082 waves) no loss of lock and no worse than the open loop."""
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


def test_shipped_policy_beats_the_integrator_on_held_out_randomised_episodes() -> None:
    """Episodes of the training distribution on seeds that training and its evaluations never used
    (its generators start at 0..n_envs-1, its evaluations at 10000 and 20000)."""
    env = gym.make(phasing_env.ENV_ID, scenario="randomised", sensor=SENSOR)
    rl = agents.evaluate(load_policy().controller(env), env, episodes=4, seed=50_000)
    integrator = agents.evaluate(agents.make("integrator", env), env, episodes=4, seed=50_000)
    assert rl["loss_of_lock_events"] == 0
    assert rl["residual_rms_waves"] < integrator["residual_rms_waves"]


def test_numpy_actor_equals_sb3_predict() -> None:
    from agents.policy import numpy_actor

    trained = load_policy()
    act = numpy_actor(trained.model)
    assert act is not None
    obs = np.random.default_rng(0).uniform(-3, 3, (64, trained.features.size)).astype(np.float32)
    ours = np.clip([act(x)[0] for x in obs], -1, 1)
    ref = np.array([trained.model.predict(x, deterministic=True)[0][0] for x in obs])
    np.testing.assert_allclose(ours, ref, atol=1e-6)


@pytest.mark.parametrize("scenario", ["vibration", "space", "seeing"])
def test_shipped_policy_is_within_1_5x_of_the_honest_ekf(scenario: str) -> None:
    """The issue's target for the policy, with no oracle input: within 1.5x of the EKF that identifies
    its model from telemetry, on the presets where the gap was widest (vibration: 2.04x before the
    features' predictor; space 1.53x), and better than it on ``seeing`` (seeded, default flux, 2 episodes;
    `piston compare` measures 1.36x, 1.09x and 0.93x on 8)."""
    env = gym.make(phasing_env.ENV_ID, scenario=scenario, sensor=SENSOR)
    rl = agents.evaluate(load_policy().controller(env), env, episodes=2, seed=0)
    ekf = agents.evaluate(agents.make("ekf", env), env, episodes=2, seed=0)
    bound = 1.0 if scenario == "seeing" else 1.5
    assert rl["residual_rms_waves"] < bound * ekf["residual_rms_waves"], (rl["residual_rms_waves"],
                                                                           ekf["residual_rms_waves"])
