"""The stable-baselines3 adapter (``phasing_env.sb3``): SB3's VecEnv conventions, episodes equal
to those of single ``Piston-v0`` environments bit for bit, and SB3's algorithms and wrappers on it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

import phasing_env
from phasing_env.sb3 import PistonSB3VecEnv, make_vec_env

from . import SENSOR


def test_episodes_equal_single_envs_reset_after_each_episode() -> None:
    """Seeds from ``seed()``, same-step resets with the terminal observation in the info, and
    every environment's trajectory byte for byte that of a ``Piston-v0`` reset after each episode."""
    n, length, steps = 3, 25, 80
    venv = make_vec_env(n, max_episode_steps=length, scenario="mixed", sensor=SENSOR)
    singles = [gym.make("Piston-v0", scenario="mixed", sensor=SENSOR, max_episode_steps=length) for _ in range(n)]
    assert venv.seed(7) == [7, 8, 9]
    obs = venv.reset()
    ref = np.stack([env.reset(seed=7 + i)[0] for i, env in enumerate(singles)])
    assert obs.dtype == np.float32 and np.array_equal(obs, ref)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 1)).astype(np.float32)
    ends = 0
    for t in range(steps):
        obs, reward, done, infos = venv.step(actions[t])
        assert reward.dtype == np.float32 and done.shape == (n,) and len(infos) == n
        for i, env in enumerate(singles):
            o, r, term, trunc, info = env.step(actions[t, i])
            assert np.float32(r) == reward[i] and bool(term or trunc) == done[i], (t, i)
            assert np.float64(info["residual_m"]).tobytes() == np.float64(infos[i]["residual_m"]).tobytes()
            assert np.array_equal(info["photon_counts"], infos[i]["photon_counts"])
            if done[i]:
                assert np.array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] is True
                o, _ = env.reset()
            assert np.array_equal(obs[i], o), (t, i)
        ends += int(done.all())
    assert ends == steps // length


def test_options_and_shared_attributes() -> None:
    venv = make_vec_env(2, scenario="static", sensor=SENSOR)
    venv.set_options({"photon_flux": 2e3})
    venv.reset()
    assert np.all(venv.venv.kernel.photon_flux == 2e3)
    venv.reset()  # options apply to one reset, as SB3 documents
    assert np.all(venv.venv.kernel.photon_flux == 1e5)
    venv.set_options([{"photon_flux": 2e3}, {"photon_flux": 3e3}])
    with pytest.raises(ValueError, match="same options"):
        venv.reset()
    assert venv.get_attr("wavelength_m") == [venv.venv.wavelength_m] * 2
    assert venv.get_attr("render_mode", indices=[1]) == [None]
    assert venv.env_is_wrapped(gym.Wrapper) == [False, False]
    with pytest.raises(ValueError, match="pass indices=None"):
        venv.set_attr("max_episode_steps", 5, indices=[0])
    venv.set_attr("max_episode_steps", 5)
    assert venv.venv.max_episode_steps == 5


def test_episode_options_start_every_batch_of_episodes() -> None:
    """``episode_options`` is asked at the first reset and at each end of the episodes; options
    from ``set_options`` go on top."""
    venv = make_vec_env(2, max_episode_steps=3, scenario="static", sensor=SENSOR)
    drawn = iter(["drift", "vibration", "turbulence"])
    venv.episode_options = lambda: {"scenario": next(drawn)}
    venv.reset()
    assert venv.venv.kernel.episode_scenario(0) == phasing_env.PRESETS["drift"]
    for _ in range(3):
        venv.step(np.zeros((2, 1), dtype=np.float32))
    assert venv.venv.kernel.episode_scenario(1) == phasing_env.PRESETS["vibration"]
    venv.set_options({"scenario": "mixed"})
    venv.reset()
    assert venv.venv.kernel.episode_scenario(0) == phasing_env.PRESETS["mixed"]


def test_termination_and_a_foreign_env_are_refused() -> None:
    with pytest.raises(ValueError, match="terminate_on_loss_of_lock must be False"):
        make_vec_env(2, sensor=SENSOR, terminate_on_loss_of_lock=True)
    with pytest.raises(TypeError, match="PistonVectorEnv"):
        PistonSB3VecEnv(gym.make("Piston-v0", sensor=SENSOR))


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_sb3_algorithms_learn_on_it_through_its_wrappers(algo: str) -> None:
    from stable_baselines3 import PPO, SAC

    venv = VecNormalize(VecMonitor(make_vec_env(4, max_episode_steps=50, scenario="drift", sensor=SENSOR)))
    if algo == "ppo":
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    else:
        model = SAC("MlpPolicy", venv, learning_starts=50, batch_size=32, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps >= 256
    assert len(model.ep_info_buffer) >= 4  # VecMonitor saw the episodes end (every 50 steps)
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, 1)
