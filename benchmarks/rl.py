"""RL training throughput: stable-baselines3 PPO on the batched kernel through
:func:`phasing_env.sb3.make_vec_env`, against the same training on SB3's ``DummyVecEnv`` over
single ``Piston-v0`` environments (what an SB3 user has without the adapter)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

import phasing_env
from phasing_env.sb3 import make_vec_env

from .timing import Record, median_spread, paired

#: Environments of the benchmark (``piston train-rl``'s PPO settings otherwise).
N_ENVS = 8


def _ppo(venv: object) -> object:
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", venv, n_steps=256, batch_size=512, n_epochs=10, gamma=0.9, seed=0, device="cpu",
               policy_kwargs={"net_arch": [64, 64]})


def run(sensor: Path | None, timesteps: int, repeats: int, log: Callable[[Record], None]) -> list[Record]:
    """Seconds of ``timesteps`` PPO steps on each side, in alternating blocks (torch on one thread)."""
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        adapter = _ppo(make_vec_env(N_ENVS, scenario="mixed", sensor=sensor))
        dummy = _ppo(DummyVecEnv([lambda: gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=sensor)] * N_ENVS))
        a, b, ratios = paired(lambda: adapter.learn(timesteps, reset_num_timesteps=False),
                              lambda: dummy.learn(timesteps, reset_num_timesteps=False), 1, 1, repeats)
        med, spread = median_spread([timesteps / t for t in a], 1e-3)
        rmed, rspread = median_spread([1 / r for r in ratios])
        rec = Record("rl", "SB3 PPO training, phasing_env.sb3 adapter", med, "k steps/s", spread,
                     baseline=f"DummyVecEnv over {N_ENVS} Piston-v0", baseline_value=median_spread(
                         [timesteps / t for t in b], 1e-3)[0], ratio=rmed, ratio_spread=rspread,
                     ratio_meaning="DummyVecEnv's time / the adapter's (speed-up)",
                     params={"envs": N_ENVS, "timesteps": timesteps})
        log(rec)
        return [rec]
    finally:
        torch.set_num_threads(threads)
