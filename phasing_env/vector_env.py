"""The native batched twin of ``Piston-v0``: ``num_envs`` loops stepped with array operations."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import logger
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from odnn.checks import require_int

from ._setup import PlantAttributes, episode_flux, load, make_kernel, plant_spec, reset_overrides, single_spaces
from .config import MAX_EPISODE_STEPS, EnvConfig
from .rendering import TRACE_FRAMES, compose_frame

_INFO_KEYS = ("residual_m", "residual_waves", "fringe_order", "disturbance_m", "actuator_m", "command_m",
              "photon_counts", "loss_of_lock", "saturated", "stroke_limited", "aberration_index")


class PistonVectorEnv(PlantAttributes, VectorEnv):
    """``num_envs`` independent ``Piston-v0`` loops in one batch (same physics, same kernel).

    Built by ``gymnasium.make_vec("Piston-v0", num_envs=N, vectorization_mode="vector_entry_point")``
    or directly. Sub-environment ``i`` behaves exactly as a :class:`~phasing_env.piston_env.PistonEnv`
    reset with seed ``seed + i`` (or ``seed[i]``) and given the same actions, with autoreset in
    ``NEXT_STEP`` mode: the step after an episode ends resets that sub-environment, returning its
    first observation with reward 0 and ``terminated = truncated = False``; its action is ignored.

    Spaces: ``single_action_space`` ``Box(-1, 1, (1,))``, actions ``(num_envs, 1)`` (clipped;
    NaN, inf or another shape raise ``ValueError``); ``single_observation_space`` as
    ``Piston-v0``'s, observations ``(num_envs, 11)`` float32.

    ``info`` holds ``(num_envs,)`` arrays (``photon_counts``: ``(num_envs, 10)``, 20 with two bands) under
    the keys of ``Piston-v0`` plus the boolean masks ``"_" + key`` (all True) of Gymnasium's vector
    convention.

    Args:
        num_envs: Number of sub-environments.
        max_episode_steps: Truncation length of every episode (1000 as registered).
        render_mode: None or ``"rgb_array"``: ``render()`` returns one frame per sub-environment
            (one full propagation each).
        config: An :class:`~phasing_env.config.EnvConfig` (default: its defaults).
        **kwargs: Fields of the configuration to replace (those of ``Piston-v0``).

    Attributes:
        episode_steps: ``(num_envs,)`` steps of each sub-environment's current episode.
        seeds: The seed of each sub-environment at the last seeded reset (None before).
        Plus ``plant``, ``config`` and the controller attributes of ``Piston-v0``.

    Reset options (``scenario``, ``photon_flux``) apply to the episodes the explicit reset starts;
    autoresets use the constructor's values, as Gymnasium's ``SyncVectorEnv`` would.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"], "render_fps": 50, "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        render_mode: str | None = None,
        config: EnvConfig | None = None,
        **kwargs: Any,
    ) -> None:
        self.num_envs = require_int("num_envs", num_envs, 1, 10**7, "pass the number of sub-environments")
        self.max_episode_steps = require_int("max_episode_steps", max_episode_steps, 1, 2**62,
                                             "pass the episode length in steps (registered: 1000)")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r} is not supported: allowed None or 'rgb_array'")
        self.render_mode = render_mode
        self._setup = load(EnvConfig.from_kwargs(config, kwargs))
        self.plant = plant_spec(self._setup)
        spaces = single_spaces(self.n_readings, self.config.observe_command)
        self.single_observation_space, self.single_action_space = spaces
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.kernel = make_kernel(self._setup, self.num_envs)
        self.seeds: list[int | None] = [None] * self.num_envs
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        self._ready = False
        self._seeded_once = False
        self._wave_per_m = 1.0 / self.wavelength_m
        self._trace = np.zeros((self.num_envs, 0))
        self._last_obs: np.ndarray | None = None
        every = np.ones(self.num_envs, dtype=bool)
        every.setflags(write=False)  # shared by every step's info, so read-only
        self._info_masks = {"_" + key: every for key in _INFO_KEYS}

    @property
    def episode_steps(self) -> np.ndarray:
        """Steps of each sub-environment's current episode (a new array)."""
        return self.kernel.steps

    def _seed(self, seed: int | Sequence[int] | None) -> None:
        if seed is None:
            if self._seeded_once:
                return
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        elif (isinstance(seed, (Sequence, np.ndarray)) and not isinstance(seed, (str, bytes, bytearray))
              and np.ndim(seed) == 1):
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed lists need one seed per sub-environment ({self.num_envs}), got {len(seeds)}")
            for i, s in enumerate(seeds):
                if s is not None and (isinstance(s, bool) or not isinstance(s, (int, np.integer))):
                    raise TypeError(f"seed[{i}] must be an integer >= 0 or None, got {s!r} of type {type(s).__name__}")
                if s is not None and s < 0:
                    raise ValueError(f"seed[{i}] must be an integer >= 0 or None, got {s}; pass a non-negative seed")
            seeds = [None if s is None else int(s) for s in seeds]
        else:
            raise TypeError(f"seed must be None, an integer >= 0 or a list of {self.num_envs} of them (one per "
                            f"sub-environment), got {seed!r} of type {type(seed).__name__}")
        self.kernel.set_generators([seeding.np_random(s)[0] for s in seeds])
        self.seeds = seeds
        self._seeded_once = True

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        is_int = isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)
        super().reset(seed=int(seed) if is_int else None)  # gymnasium takes Python ints only
        scenario, flux = reset_overrides(self._setup, options)
        self._seed(seed)
        obs = self.kernel.reset(None, scenario, flux)
        self._prev_done[:] = False
        self._ready = True
        if self.render_mode is not None:
            self._trace = np.zeros((self.num_envs, 0))
        return obs, self._info(obs)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._ready:
            raise ResetNeeded("PistonVectorEnv: call reset() before step()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 1):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 1) (one increment per sub-environment), got "
                f"shape {a.shape}"
            )
        if a.dtype.kind not in "biuf":
            raise TypeError(f"actions must be numeric, got dtype {a.dtype}")
        a = a[:, 0].astype(np.float64)
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a))
            raise ValueError(f"actions must be finite; sub-environments {bad[:10].tolist()} got NaN or inf")
        np.clip(a, -1.0, 1.0, out=a)
        reset_idx = np.flatnonzero(self._prev_done) if self._prev_done.any() else None
        cfg = self.config
        obs, reward, terminated = self.kernel.step(a, reset_idx, cfg.scenario, episode_flux(cfg))
        truncated = self.kernel.steps >= self.max_episode_steps
        self._prev_done = terminated | truncated
        if self.render_mode is not None and reset_idx is not None:
            self._trace[reset_idx] = np.nan  # a new episode starts a new trace
        return obs, reward, terminated, truncated, self._info(obs)

    def _info(self, obs: np.ndarray) -> dict[str, Any]:
        k = self.kernel
        residual = k.residual_m.copy()
        waves = residual * self._wave_per_m
        info = {
            "residual_m": residual,
            "residual_waves": waves,
            "fringe_order": np.rint(waves).astype(np.int64),
            "disturbance_m": k.disturbance_m.copy(),
            "actuator_m": k.mirror_m.copy(),
            "command_m": k.command_m.copy(),
            "photon_counts": k.counts_e.copy(),
            "loss_of_lock": k.loss_of_lock.copy(),
            "saturated": k.saturated.copy(),
            "stroke_limited": k.stroke_limited,
            "aberration_index": k.aberration_index.copy(),
        }
        info.update(self._info_masks)
        if self.render_mode is not None:
            self._trace = np.concatenate([self._trace, info["residual_waves"][:, None]], axis=1)[:, -TRACE_FRAMES:]
            self._last_obs = obs
        return info

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            logger.warn("PistonVectorEnv: render() without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._last_obs is None:
            raise ResetNeeded("PistonVectorEnv: call reset() before render()")
        model = self.sensor_model
        boxes = model.region_boxes()
        frames = []
        for i in range(self.num_envs):
            intensity = model.output_intensity(float(self.kernel.residual_m[i]), self.kernel.episode_aberrations(i),
                                                 self.kernel.frame_bench(i))
            frames.append(compose_frame(intensity, boxes, self._last_obs[i, :self.n_regions], self._trace[i]))
        return tuple(frames)
