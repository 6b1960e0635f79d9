"""``PistonVectorEnv`` as a stable-baselines3 ``VecEnv``: :func:`make_vec_env`.

Stable-baselines3 refuses Gymnasium's vector environments (it has its own ``VecEnv`` interface),
so without this adapter an SB3 user steps ``Piston-v0`` one environment at a time in a
``DummyVecEnv``. :class:`PistonSB3VecEnv` presents the batched kernel instead::

    from stable_baselines3 import PPO
    from phasing_env.sb3 import make_vec_env

    venv = make_vec_env(64, scenario="drift", photon_flux_range=(1e3, 1e7))
    model = PPO("MlpPolicy", venv).learn(100_000)

SB3's conventions hold: ``reset()`` returns the observations only, ``step`` returns
``(obs, rewards float32, dones, infos)`` with one ``info`` dict per environment, and an
environment whose episode ends is reset in the same step (its last observation is
``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]`` says whether the episode
was cut by its length). Seeds given to ``seed()`` and options given to ``set_options()`` reach the
next ``reset()`` as SB3 documents.

Every episode lasts ``max_episode_steps``, so all the environments end together and the adapter
starts the next episodes with one ``reset`` of the vector env: each environment's episodes are
then exactly those of a ``Piston-v0`` reset after each episode (tested bit for bit). Episodes that
terminate early (``terminate_on_loss_of_lock=True``) would end apart, which the shared kernel
cannot reset one by one in SB3's convention: the adapter refuses that setting.

The environments share one :class:`~phasing_env.PistonVectorEnv`: ``get_attr`` returns its
attribute for every index, and ``set_attr`` / ``env_method`` act on it, so they take all the
indices (a subset raises ``ValueError``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from .config import MAX_EPISODE_STEPS
from .vector_env import PistonVectorEnv

#: Keys of the vector env's ``info`` copied into each environment's ``info`` dict.
INFO_KEYS = ("residual_m", "residual_waves", "fringe_order", "disturbance_m", "actuator_m", "command_m",
             "photon_counts", "loss_of_lock", "saturated", "aberration_index")


class PistonSB3VecEnv(VecEnv):
    """A :class:`~phasing_env.PistonVectorEnv` behind stable-baselines3's ``VecEnv`` interface.

    Args:
        venv: The vector environment (its ``terminate_on_loss_of_lock`` must be False).

    Attributes:
        venv: The vector environment.
        episode_options: None, or a function called before every reset (the first, and each one
            that starts the next episodes) that returns reset options for all the environments
            (e.g. a scenario drawn per batch of episodes); options from ``set_options`` go on top.
        last_info: The vector env's batched ``info`` of the last step or reset (arrays over the
            environments; a wrapper that needs a column reads it here instead of the dicts).
    """

    def __init__(self, venv: PistonVectorEnv) -> None:
        if not isinstance(venv, PistonVectorEnv):
            raise TypeError(f"venv must be a phasing_env.PistonVectorEnv, got {type(venv).__name__}; build one with "
                            "phasing_env.sb3.make_vec_env(num_envs, **fields)")
        if venv.config.terminate_on_loss_of_lock:
            raise ValueError("terminate_on_loss_of_lock must be False for the SB3 adapter, got True: its episodes end "
                             "apart and the shared kernel resets them together; train on truncated episodes (the "
                             "reward already punishes a lost lock), or wrap single gymnasium.make('Piston-v0') envs "
                             "in SB3's DummyVecEnv")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        self.episode_options: Callable[[], dict[str, Any]] | None = None
        self.last_info: dict[str, Any] = {}

    # -------------------------------------------------------------- stepping
    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, info = self.venv.reset(seed=seeds, options=self._merged_options())
        self._reset_seeds()
        self._reset_options()
        self.last_info = info
        self.reset_infos = self._infos(info)
        return obs

    def _merged_options(self) -> dict[str, Any] | None:
        """The one options dict of the vector env's reset (SB3 keeps one per environment)."""
        opts = [o or {} for o in self._options]
        if any(o != opts[0] for o in opts[1:]):
            raise ValueError("set_options must give every environment the same options, got different ones: the "
                             "environments share one kernel and reset together; pass one dict")
        merged = {**(self.episode_options() if self.episode_options is not None else {}), **opts[0]}
        return merged or None

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(): call step(actions)")
        actions, self._actions = self._actions, None
        obs, reward, terminated, truncated, info = self.venv.step(actions)
        done = terminated | truncated
        self.last_info = info
        infos = self._infos(info)
        if done.any():
            if not done.all():  # cannot happen: equal episode lengths and no termination
                raise RuntimeError(f"environments {np.flatnonzero(~done)[:10].tolist()} did not end with the others")
            for i, d in enumerate(infos):
                d["terminal_observation"] = obs[i]
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            obs = self.reset()
        return obs, reward.astype(np.float32), done, infos

    def _infos(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        columns = [info[k].tolist() if info[k].ndim == 1 else list(info[k]) for k in INFO_KEYS]
        return [dict(zip(INFO_KEYS, row, strict=True)) for row in zip(*columns, strict=True)]

    def close(self) -> None:
        self.venv.close()

    # -------------------------------------------------------------- the shared vector env
    def _all(self, indices: VecEnvIndices, what: str) -> None:
        idx = list(self._get_indices(indices))
        if sorted(idx) != list(range(self.num_envs)):
            raise ValueError(f"{what} acts on the one vector env that all {self.num_envs} environments share; got "
                             f"indices {idx[:10]}: pass indices=None")

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._all(indices, "set_attr")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        self._all(indices, "env_method")
        return [getattr(self.venv, method_name)(*method_args, **method_kwargs)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)


def make_vec_env(num_envs: int = 1, max_episode_steps: int = MAX_EPISODE_STEPS, render_mode: str | None = None,
                 **env_kwargs: Any) -> PistonSB3VecEnv:
    """``num_envs`` ``Piston-v0`` loops in one batch, as a stable-baselines3 ``VecEnv``.

    Args:
        num_envs: Number of environments.
        max_episode_steps: Length of every episode (1000 as registered).
        render_mode: None or ``"rgb_array"``.
        **env_kwargs: Fields of :class:`~phasing_env.config.EnvConfig` (``scenario``,
            ``photon_flux`` or ``photon_flux_range``, ``sensor``, ...), or ``config=``.
    """
    return PistonSB3VecEnv(PistonVectorEnv(num_envs, max_episode_steps, render_mode, **env_kwargs))
