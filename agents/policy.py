"""Trained RL policies as controllers, and the policy shipped with the package.

A policy file is a stable-baselines3 ``.zip`` with a JSON sidecar of the same stem (``policy.zip``
and ``policy.json``) written by ``piston train-rl``: the algorithm, the feature layout
(:class:`agents.features.FeatureConfig`), the exact command and configuration of the run, and the
evaluation numbers of the saved model. :func:`load_policy` reads both;
:meth:`TrainedPolicy.controller` binds the policy to an environment as a
:class:`PolicyController`, which computes the features from the observations and its actuator
replica and asks the SB3 model for the action.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .base import Controller
from .calibration import InSituCalibration
from .features import FEATURES_VERSION, FeatureConfig, PolicyFeatures

#: The shipped policy's files inside the package.
SHIPPED_POLICY = "policy.zip"
#: Algorithms ``piston train-rl`` trains, by name.
ALGORITHMS = ("ppo", "sac")


class PolicyFileError(ValueError):
    """A policy file that is missing, unreadable or lacks its sidecar."""


def shipped_policy_path() -> Path:
    """Path of the policy shipped with the package (``agents/data/policy.zip``)."""
    return Path(str(resources.files("agents") / "data" / SHIPPED_POLICY))


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """The JSON sidecar of a policy file."""
    return Path(path).with_suffix(".json")


def algorithm_class(algo: str) -> type:
    """The stable-baselines3 class of ``algo`` (``ppo`` or ``sac``)."""
    from stable_baselines3 import PPO, SAC

    classes = {"ppo": PPO, "sac": SAC}
    if algo not in classes:
        raise ValueError(f"algo = {algo!r} is not supported: allowed {list(ALGORITHMS)}")
    return classes[algo]


@dataclass(frozen=True)
class TrainedPolicy:
    """A loaded SB3 model with its metadata.

    Attributes:
        model: The SB3 model (``predict`` on feature vectors).
        metadata: The sidecar (``algo``, ``features``, ``command``, ``config``, ``evaluation``, ...).
        path: Where it was loaded from.
    """

    model: Any
    metadata: dict
    path: Path

    @property
    def algo(self) -> str:
        """Algorithm name."""
        return self.metadata["algo"]

    @property
    def features(self) -> FeatureConfig:
        """Feature layout the policy was trained with."""
        return FeatureConfig(**self.metadata["features"])

    def controller(self, env: gym.Env, calibration: InSituCalibration | None = None) -> PolicyController:
        """The policy as a controller of ``env`` (its features read ``calibration`` when given,
        :func:`agents.calibrate`)."""
        return PolicyController(env, self.model, self.features, name=self.algo, calibration=calibration)


def policy_path(path: str | os.PathLike[str] | None = None) -> Path:
    """The policy file that :func:`load_policy` reads for ``path`` (a file, a run directory, or None
    for the shipped policy)."""
    p = Path(path) if path is not None else shipped_policy_path()
    return p / SHIPPED_POLICY if p.is_dir() else p


def load_policy(path: str | os.PathLike[str] | None = None) -> TrainedPolicy:
    """Load a policy written by ``piston train-rl`` (default: the shipped one).

    Args:
        path: A policy ``.zip`` (its ``.json`` sidecar beside it) or a run directory holding
            ``policy.zip``; None for the shipped policy.
    """
    p = policy_path(path)
    side = sidecar_path(p)
    if not p.is_file():
        raise PolicyFileError(f"policy file {p} does not exist; train one with `piston train-rl --out DIR`")
    if not side.is_file():
        raise PolicyFileError(f"policy file {p} has no sidecar {side}; it was not written by `piston train-rl`")
    try:
        metadata = json.loads(side.read_text())
        algo = metadata["algo"]
        version = metadata.get("features_version", FEATURES_VERSION)
        if version == FEATURES_VERSION:
            FeatureConfig(**metadata["features"])
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise PolicyFileError(f"policy sidecar {side} is unreadable ({exc}); rewrite it with "
                              "`piston train-rl`") from None
    if version != FEATURES_VERSION:
        raise PolicyFileError(f"policy {p} was trained on feature layout {version}, this code computes layout "
                              f"{FEATURES_VERSION}; retrain it with `piston train-rl`")
    if algo not in ALGORITHMS:
        raise PolicyFileError(f"policy sidecar {side} names algorithm {algo!r}; allowed {list(ALGORITHMS)}")
    model = algorithm_class(algo).load(p, device="cpu")
    return TrainedPolicy(model, metadata, p)


def _numpy_layers(modules: Any) -> list[tuple[str, np.ndarray | None, np.ndarray | None]] | None:
    """The Linear/Tanh/ReLU stack ``modules`` as float64 numpy layers (None for anything else)."""
    import torch

    layers: list[tuple[str, np.ndarray | None, np.ndarray | None]] = []
    for module in modules:
        if isinstance(module, torch.nn.Linear):
            layers.append(("linear", module.weight.detach().double().numpy(), module.bias.detach().double().numpy()))
        elif isinstance(module, torch.nn.Tanh):
            layers.append(("tanh", None, None))
        elif isinstance(module, torch.nn.ReLU):
            layers.append(("relu", None, None))
        else:
            return None
    return layers


def numpy_actor(model: Any) -> Any:
    """The deterministic action of a PPO or SAC ``MlpPolicy`` as a numpy function of one
    observation, or None for any other policy (they go through ``model.predict``).

    SB3's ``predict`` costs a few hundred microseconds per call in tensor conversions; the network
    itself is two small matrix products. The function computes, in float64 from the same weights,
    PPO's ``action_net(policy_net(obs))`` (SB3 then clips to the action space, as the controller
    does) or SAC's ``tanh(mu(latent_pi(obs)))`` (its actions squashed into the action space's
    ``[-1, 1]``).
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if isinstance(model, PPO):
        policy = model.policy
        if not isinstance(policy.pi_features_extractor, FlattenExtractor) or getattr(policy, "squash_output", False):
            return None
        layers = _numpy_layers([*policy.mlp_extractor.policy_net, policy.action_net])
        squash = False
    elif isinstance(model, SAC):
        actor = model.actor
        low, high = model.action_space.low, model.action_space.high
        if (not isinstance(actor.features_extractor, FlattenExtractor) or getattr(actor, "use_sde", False)
                or not (np.all(low == -1.0) and np.all(high == 1.0))):
            return None
        layers = _numpy_layers([*actor.latent_pi, actor.mu])
        squash = True
    else:
        return None
    if layers is None:
        return None

    def act(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float64)
        for kind, w, b in layers:
            if kind == "linear":
                x = w @ x + b
            elif kind == "tanh":
                x = np.tanh(x)
            else:
                x = np.maximum(x, 0.0)
        return np.tanh(x) if squash else x

    return act


class PolicyController(Controller):
    """An SB3 model acting on :class:`~agents.features.PolicyFeatures` of the observations (a PPO
    or SAC ``MlpPolicy`` through :func:`numpy_actor`, others through ``model.predict``).

    Args:
        env: The environment.
        model: The SB3 model.
        features: Its feature layout.
        name: Name shown in comparisons.
    """

    name = "policy"

    def __init__(self, env: gym.Env, model: Any, features: FeatureConfig | None = None, name: str = "policy",
                 calibration: InSituCalibration | None = None) -> None:
        self.model = model
        self.feature_config = features or FeatureConfig()
        self.name = name
        super().__init__(env, calibration)

    def _setup(self) -> None:
        self.features = PolicyFeatures(self.plant, self.feature_config)
        self._actor = numpy_actor(self.model)
        expected = self.model.observation_space.shape
        if expected != (self.feature_config.size,):
            raise ValueError(
                f"the policy expects observations of shape {expected} but its feature layout "
                f"{self.feature_config} gives ({self.feature_config.size},); the sidecar does not match the model"
            )

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "features"):
            self.features.reset()

    def _act(self, readings: np.ndarray) -> float:
        a = self.actuator
        obs = self.features.observe(readings[None], np.array([0.5 * (a.previous_mirror_waves + a.mirror_waves)]),
                                    np.array([a.command_waves]))[0]
        self.estimate_waves = float(self.features.phase_waves[0])
        if self._actor is not None:
            action = self._actor(obs)
        else:
            action, _ = self.model.predict(obs, deterministic=True)
        action = float(np.clip(np.asarray(action).reshape(-1)[0], -1.0, 1.0))
        self.features.record_action(np.array([np.float32(action)]))
        return action

    def __repr__(self) -> str:
        return f"PolicyController({type(self.model).__name__}, {self.feature_config})"
