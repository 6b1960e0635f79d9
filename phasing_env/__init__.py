"""phasing_env: the ``Piston-v0`` Gymnasium environment and its native vector twin.

Importing the package registers ``Piston-v0`` (``gymnasium.make("Piston-v0")``; without the
import, ``gymnasium.make("phasing_env:Piston-v0")``), with a vector entry point, so that
``gymnasium.make_vec("Piston-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds
:class:`PistonVectorEnv`, and episodes of 1000 steps.

Modules, one concept each: :mod:`~phasing_env.config` (:class:`EnvConfig`, every argument once),
:mod:`~phasing_env.disturbances` (configuration and presets; one state object per kind),
:mod:`~phasing_env.actuator`, :mod:`~phasing_env.exposure`, :mod:`~phasing_env.photodiodes`
(noise drawn ahead, readout), :mod:`~phasing_env.sensor_model` (the only one using torch),
:mod:`~phasing_env.kernel` (the batched transition shared by both environments, an orchestrator
of those), :mod:`~phasing_env.scalar_step` (the single environment's step on floats),
:mod:`~phasing_env.piston_env`, :mod:`~phasing_env.vector_env`, :mod:`~phasing_env.rendering`.
Controllers read :class:`PlantSpec` (``env.unwrapped.plant``).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from ._setup import BandSpec, PlantSpec
from .actuator import ActuatorConfig
from .config import MAX_EPISODE_STEPS, EnvConfig
from .disturbances import COARSE, PRESETS, RANDOMISED, DisturbanceConfig, resolve_scenario
from .photodiodes import PhotodiodeConfig
from .piston_env import PistonEnv
from .sensor_model import clear_cache
from .vector_env import PistonVectorEnv

ENV_ID = "Piston-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="phasing_env.piston_env:PistonEnv",
        vector_entry_point="phasing_env.vector_env:PistonVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

__all__ = [
    "COARSE",
    "ENV_ID",
    "MAX_EPISODE_STEPS",
    "PRESETS",
    "RANDOMISED",
    "ActuatorConfig",
    "BandSpec",
    "DisturbanceConfig",
    "EnvConfig",
    "PhotodiodeConfig",
    "PistonEnv",
    "PistonVectorEnv",
    "PlantSpec",
    "clear_cache",
    "resolve_scenario",
]
