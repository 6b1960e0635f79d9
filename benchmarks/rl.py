"""RL training throughput: stable-baselines3 PPO on the batched kernel through
:func:`phasing_env.sb3.make_vec_env`, against the same training on SB3's ``DummyVecEnv`` over
single ``Piston-v0`` environments (what an SB3 user has without the adapter).

Where each run's time goes is measured alongside: the share spent stepping the environments (the
vec env's ``step_wait``) and in PPO's gradient updates (``train``). Whatever the adapter does, it can
only remove the first, so ``1 / (1 - share)`` of the ``DummyVecEnv`` run bounds its speed-up (Amdahl's
law): the rest is SB3's own work per step and per update.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym

import phasing_env
from phasing_env.sb3 import make_vec_env

from .timing import Record, median_spread, paired


def _ppo(venv: object) -> object:
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", venv, n_steps=256, batch_size=512, n_epochs=10, gamma=0.9, seed=0, device="cpu",
               policy_kwargs={"net_arch": [64, 64]})


class _Clock:
    """Seconds spent inside the wrapped bound methods of one object, reset by :meth:`take`."""

    def __init__(self, owner: Any, *names: str) -> None:
        self.seconds = dict.fromkeys(names, 0.0)
        for name in names:
            setattr(owner, name, self._timed(name, getattr(owner, name)))

    def _timed(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - t0
        return wrapper

    def take(self) -> dict[str, float]:
        """The seconds accumulated since the last call."""
        out, self.seconds = self.seconds, dict.fromkeys(self.seconds, 0.0)
        return out


def _learn(model: Any, clocks: list[_Clock], timesteps: int, shares: list[dict[str, float]]) -> None:
    """``timesteps`` more steps of ``model``; appends the shares of its time in each clocked method."""
    for clock in clocks:
        clock.take()
    t0 = time.perf_counter()
    model.learn(timesteps, reset_num_timesteps=False)
    total = time.perf_counter() - t0
    shares.append({k: v / total for clock in clocks for k, v in clock.take().items()})


def run(sensor: Path | None, env_counts: tuple[int, ...], timesteps: int, repeats: int,
        log: Callable[[Record], None]) -> list[Record]:
    """Seconds of ``timesteps`` PPO steps on each side (rounded up to whole rollouts, as SB3 runs them),
    in alternating blocks (torch on one thread), at each number of environments (``piston train-rl``'s
    PPO settings otherwise)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        records = []
        for n in env_counts:
            records.append(_compare(sensor, n, timesteps, repeats))
            log(records[-1])
        return records
    finally:
        torch.set_num_threads(threads)


def _compare(sensor: Path | None, n: int, timesteps: int, repeats: int) -> Record:
    """The record of ``n`` environments: both sides' rates, their ratio and where their time goes."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    adapter = _ppo(make_vec_env(n, scenario="mixed", sensor=sensor))
    dummy = _ppo(DummyVecEnv([lambda: gym.make(phasing_env.ENV_ID, scenario="mixed", sensor=sensor)] * n))
    # SB3's learn runs whole rollouts of n_steps per env: time (and count) exactly that many steps
    per_rollout = adapter.n_steps * n
    steps = -(-timesteps // per_rollout) * per_rollout
    sides = [(model, [_Clock(model.env, "step_wait"), _Clock(model, "train")], []) for model in (adapter, dummy)]
    a, b, ratios = paired(*(lambda side=side: _learn(side[0], side[1], steps, side[2]) for side in sides),
                          1, 1, repeats)
    # the timed blocks only (round_robin runs a warm-up block of each side first)
    adapter_share, dummy_share = (_median_shares(side[2][-repeats:]) for side in sides)
    med, spread = median_spread([steps / t for t in a], 1e-3)
    rmed, rspread = median_spread([1 / r for r in ratios])
    return Record("rl", "SB3 PPO training, phasing_env.sb3 adapter", med, "k steps/s", spread,
                  baseline=f"DummyVecEnv over {n} Piston-v0",
                  baseline_value=median_spread([steps / t for t in b], 1e-3)[0], ratio=rmed,
                  ratio_spread=rspread, ratio_meaning="DummyVecEnv's time / the adapter's (speed-up)",
                  params={"envs": n, "timesteps": steps},
                  extra={"DummyVecEnv run: share in the envs' step_wait": dummy_share["step_wait"],
                         "DummyVecEnv run: share in PPO's train()": dummy_share["train"],
                         "adapter run: share in step_wait": adapter_share["step_wait"],
                         "adapter run: share in train()": adapter_share["train"],
                         "speed-up bound of an environment that costs nothing, 1 / (1 - DummyVecEnv's "
                         "step_wait share)": 1 / (1 - dummy_share["step_wait"])})


def _median_shares(shares: list[dict[str, float]]) -> dict[str, float]:
    """The median of each share over the runs."""
    return {k: statistics.median(s[k] for s in shares) for k in shares[0]}
