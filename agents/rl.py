"""Training stable-baselines3 agents on ``Piston-v0``: ``piston train-rl``.

The algorithm box of a run (:func:`train_rl`):

1. ``n_envs`` copies of ``Piston-v0`` in an SB3 ``DummyVecEnv``; each picks one of ``scenarios``
   at random at every reset (:class:`RandomScenario`), observes the features of
   :mod:`agents.features` (:class:`FeatureObservation`) and is rewarded with the shaped reward
   ``-log(1 + (r / 2e-3 waves)^2)`` (:func:`shaped_reward`; the environment's Strehl reward is flat near
   zero: ``1 - (pi r)^2`` differs by 1e-3 between a residual of 0.01 and 0 waves, too little
   for a policy gradient to find the last factor of ten);
2. PPO or SAC learns for ``timesteps`` environment steps;
3. every ``eval_every`` steps the policy, as a :class:`~agents.policy.PolicyController`, is
   evaluated with :func:`agents.evaluation.evaluate` on every scenario (seeds ``EVAL_SEED + i``,
   distinct from the comparison's) and the best one so far is kept (score: geometric mean of the
   residual RMS over the scenarios);
4. checkpoints every ``checkpoint_every`` steps; at the end the selected policy is evaluated on
   fresh seeds and written with its sidecar.

Files of a run directory, all written atomically (:mod:`odnn.io`): ``policy.zip`` and
``policy.json`` (the selected model, its features, command, config, evaluation), ``last.zip``,
``evaluations.json`` (the periodic evaluations), ``checkpoints/step_<N>.zip``.
"""

from __future__ import annotations

import json
import math
import platform
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import phasing_env
from odnn.checks import require_in_range, require_int, require_positive
from odnn.io import atomic_path, atomic_write_text
from phasing_env import PRESETS

from .calibration import InSituCalibration
from .evaluation import evaluate
from .features import FEATURE_LIMIT, FEATURES_VERSION, FeatureConfig, PolicyFeatures
from .plant import ActuatorReplica, PlantModel
from .policy import ALGORITHMS, PolicyController, algorithm_class, shipped_policy_path, sidecar_path

#: First seed of the periodic evaluations (the comparison uses small seeds).
EVAL_SEED = 10_000
#: First seed of the final evaluation stored in the sidecar.
FINAL_EVAL_SEED = 20_000
#: Residual scale of the shaped reward, waves (about the photon-noise limit of one frame).
REWARD_SCALE_WAVES = 2e-3


def shaped_reward(residual_waves: float, scale_waves: float = REWARD_SCALE_WAVES) -> float:
    """``-log(1 + (r / scale)^2)``: 0 when co-phased, about -5 at 0.02 waves, -12 at half a wave;
    its slope stays large at every scale, so precision keeps paying."""
    return -math.log1p((residual_waves / scale_waves) ** 2)


class RandomScenario(gym.Wrapper):  # outermost: FeatureObservation must see the options
    """Start every episode with a scenario drawn uniformly from ``scenarios``.

    Args:
        env: A ``Piston-v0`` environment.
        scenarios: Preset names.
    """

    def __init__(self, env: gym.Env, scenarios: tuple[str, ...]) -> None:
        super().__init__(env)
        for s in scenarios:
            phasing_env.resolve_scenario(s)
        self.scenarios = tuple(scenarios)
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        scenario = self.scenarios[int(self._rng.integers(len(self.scenarios)))]
        return self.env.reset(seed=seed, options={**(options or {}), "scenario": scenario})


class FeatureObservation(gym.Wrapper):
    """Observe :class:`~agents.features.PolicyFeatures`; reward :func:`shaped_reward` (or the
    environment's own with ``reward="strehl"``).

    Args:
        env: A ``Piston-v0`` environment (possibly wrapped).
        features: The feature layout.
        reward: ``"log"`` or ``"strehl"``.
    """

    def __init__(self, env: gym.Env, features: FeatureConfig | None = None, reward: str = "log",
                 calibration: InSituCalibration | None = None) -> None:
        super().__init__(env)
        if reward not in ("log", "strehl"):
            raise ValueError(f"reward = {reward!r} is not supported: allowed 'log' or 'strehl'")
        self.reward_kind = reward
        self.plant = PlantModel.from_env(env, calibration)
        self.actuator = ActuatorReplica(self.plant)
        self.features = PolicyFeatures(self.plant, self.actuator, features)
        n = self.features.config.size
        self.observation_space = gym.spaces.Box(-FEATURE_LIMIT, FEATURE_LIMIT, (n,), dtype=np.float32)
        self._k = self.plant.n_regions

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        scenario = (options or {}).get("scenario", self.plant.scenario)
        self.features.set_scenario(phasing_env.resolve_scenario(scenario))
        self.actuator.reset()
        self.features.reset()
        return self.features.observe(obs[:self._k]), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = float(np.float32(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0)))
        self.actuator.step(a)
        self.features.record_action(a)
        obs, reward, terminated, truncated, info = self.env.step(np.array([a], dtype=np.float32))
        if self.reward_kind == "log":
            reward = shaped_reward(info["residual_waves"])
        return self.features.observe(obs[:self._k]), float(reward), terminated, truncated, info


#: Most environments one training run steps together (SB3's DummyVecEnv, one process: the
#: vector env's own ceiling, PistonVectorEnv's 8192, would only cost memory here).
MAX_TRAIN_ENVS = 8192


@dataclass(frozen=True)
class TrainRLConfig:
    """One ``piston train-rl`` run.

    Attributes:
        algo: ``ppo`` or ``sac``.
        timesteps: Environment steps of training (all environments together).
        n_envs: Environments stepped together.
        seed: Seed of the run (environments, network initialisation, exploration).
        scenarios: Presets drawn at every reset.
        photon_flux: Photons per frame entering the network.
        sensor: Sensor file (None: the shipped sensor).
        history_frames: Frames of readout history in the features.
        action_frames: Past actions in the features.
        scenario_context: Give the policy the disturbance's statistics (as the Kalman filter has them).
        reward: ``log`` (shaped) or ``strehl`` (the environment's).
        learning_rate: Adam step size (linearly decayed to 0 over the run).
        gamma: Discount; an action shows in the residual two frames later, so a short horizon suffices.
        net_arch: Hidden layers of the policy and value networks.
        eval_every: Steps between periodic evaluations (0: only at the end).
        eval_episodes: Episodes per scenario in each evaluation.
        checkpoint_every: Steps between checkpoints (0: none).
        ppo_n_steps: PPO rollout length per environment.
        ppo_batch_size: PPO minibatch.
        ppo_epochs: PPO passes over each rollout.
        gae_lambda: PPO's GAE parameter.
        log_std_init: Initial log standard deviation of the Gaussian policy (PPO; -2: 0.0135 waves
            of exploration, below the bins but above the photon noise).
        sac_buffer_size: SAC replay buffer.
        sac_batch_size: SAC minibatch.
        sac_learning_starts: SAC random steps before learning.
    """

    algo: str = "ppo"
    timesteps: int = 200_000
    n_envs: int = 8
    seed: int = 0
    scenarios: tuple[str, ...] = tuple(PRESETS)
    photon_flux: float = 1e5
    sensor: str | None = None
    history_frames: int = 16
    action_frames: int = 2
    scenario_context: bool = True
    reward: str = "log"
    learning_rate: float = 3e-4
    gamma: float = 0.9
    net_arch: tuple[int, ...] = (64, 64)
    eval_every: int = 50_000
    eval_episodes: int = 1
    checkpoint_every: int = 100_000
    ppo_n_steps: int = 256
    ppo_batch_size: int = 256
    ppo_epochs: int = 10
    gae_lambda: float = 0.9
    log_std_init: float = -2.0
    sac_buffer_size: int = 200_000
    sac_batch_size: int = 256
    sac_learning_starts: int = 2_000
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo = {self.algo!r} is not supported: allowed {list(ALGORITHMS)}")
        require_int("timesteps", self.timesteps, 1)
        require_int("n_envs", self.n_envs, 1, MAX_TRAIN_ENVS)
        for name in ("eval_every", "checkpoint_every", "eval_episodes"):
            require_int(name, getattr(self, name), 0)
        if not self.scenarios:
            raise ValueError("scenarios is empty: name at least one preset, e.g. ('mixed',)")
        for s in self.scenarios:
            phasing_env.resolve_scenario(s)
        require_in_range("gamma", self.gamma, 0.0, 1.0, low_open=True)
        require_positive("learning_rate", self.learning_rate)
        self.features  # noqa: B018 (validates the layout)

    @property
    def features(self) -> FeatureConfig:
        """The feature layout."""
        return FeatureConfig(self.history_frames, self.action_frames, self.scenario_context)

    def to_dict(self) -> dict:
        """Plain values for JSON."""
        d = asdict(self)
        d["scenarios"] = list(self.scenarios)
        d["net_arch"] = list(self.net_arch)
        return d


def make_training_env(config: TrainRLConfig, scenario: str | None = None) -> gym.Env:
    """One training environment (``scenario`` fixes the preset; None draws them)."""
    env = gym.make(phasing_env.ENV_ID, scenario=scenario or config.scenarios[0], photon_flux=config.photon_flux,
                   sensor=config.sensor)
    env = FeatureObservation(env, config.features, config.reward)
    return RandomScenario(env, config.scenarios) if scenario is None else env


def _build_model(config: TrainRLConfig, vec_env: Any) -> Any:
    cls = algorithm_class(config.algo)

    def schedule(progress_remaining: float) -> float:
        return config.learning_rate * progress_remaining

    common = {"learning_rate": schedule, "gamma": config.gamma, "seed": config.seed, "device": "cpu", "verbose": 0}
    if config.algo == "ppo":
        kwargs = {"n_steps": config.ppo_n_steps, "batch_size": config.ppo_batch_size, "n_epochs": config.ppo_epochs,
                  "gae_lambda": config.gae_lambda,
                  "policy_kwargs": {"net_arch": list(config.net_arch), "log_std_init": config.log_std_init}}
    else:
        kwargs = {"buffer_size": config.sac_buffer_size, "batch_size": config.sac_batch_size,
                  "learning_starts": config.sac_learning_starts, "policy_kwargs": {"net_arch": list(config.net_arch)}}
    return cls("MlpPolicy", vec_env, **common, **(kwargs | config.extra))


def save_model(model: Any, path: Path) -> None:
    """Save an SB3 model atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        model.save(fh)


def evaluate_policy_controller(model: Any, config: TrainRLConfig, envs: dict[str, gym.Env], episodes: int,
                               seed: int) -> dict[str, dict]:
    """Metrics of ``model`` as a :class:`PolicyController` on each scenario's environment."""
    out = {}
    for name, env in envs.items():
        controller = PolicyController(env, model, config.features, name=config.algo)
        out[name] = evaluate(controller, env, episodes=episodes, seed=seed)
    return out


def _score(results: dict[str, dict]) -> float:
    """Geometric mean of the residual RMS over scenarios (lower is better)."""
    return float(math.exp(np.mean([math.log(max(r["residual_rms_waves"], 1e-12)) for r in results.values()])))


def machine() -> dict:
    """Where the run ran."""
    import stable_baselines3

    return {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "torch_threads": torch.get_num_threads()}


@dataclass
class TrainResult:
    """What :func:`train_rl` wrote and measured."""

    policy_path: Path
    metadata: dict
    seconds: float


def train_rl(config: TrainRLConfig, out: str | Path, command: str = "agents.rl.train_rl (called from Python)",
             progress: bool = True, ship: bool = False) -> TrainResult:
    """Train, evaluate periodically, checkpoint, and write the selected policy (see the module docstring).

    Args:
        config: The run.
        out: Run directory.
        command: The command line recorded in the sidecar.
        progress: Show a progress bar.
        ship: Also install the selected policy as the package's shipped policy.
    """
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor
    from tqdm.auto import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # small networks: one thread is fastest and leaves the other core to the envs
    start = time.perf_counter()
    vec_env = VecMonitor(DummyVecEnv([lambda: make_training_env(config) for _ in range(config.n_envs)]))
    vec_env.seed(config.seed)
    model = _build_model(config, vec_env)
    eval_envs = {s: gym.make(phasing_env.ENV_ID, scenario=s, photon_flux=config.photon_flux, sensor=config.sensor)
                 for s in config.scenarios}
    history: list[dict] = []
    best = {"score": math.inf, "step": 0}
    best_path = out / "best.zip"

    def periodic(step: int) -> None:
        results = evaluate_policy_controller(model, config, eval_envs, max(config.eval_episodes, 1), EVAL_SEED)
        score = _score(results)
        history.append({"step": step, "seconds": time.perf_counter() - start, "score_rms_waves": score,
                        "results": results})
        if score < best["score"]:
            best.update(score=score, step=step)
            save_model(model, best_path)
        atomic_write_text(out / "evaluations.json", json.dumps(history, indent=1))
        summary = " ".join(f"{s}={r['residual_rms_waves']:.4f}" for s, r in results.items())
        tqdm.write(f"step {step}: residual RMS (waves) {summary}; score {score:.4f} (best {best['score']:.4f} "
                   f"at {best['step']})")

    class Loop(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar = tqdm(total=config.timesteps, unit="step", disable=not progress, smoothing=0.05)
            self.next_eval = config.eval_every or math.inf
            self.next_ckpt = config.checkpoint_every or math.inf

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            n = self.num_timesteps
            if n >= self.next_ckpt:
                save_model(self.model, out / "checkpoints" / f"step_{n}.zip")
                self.next_ckpt += config.checkpoint_every
            if n >= self.next_eval:
                periodic(n)
                self.next_eval += config.eval_every
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    loop = Loop()
    model.learn(total_timesteps=config.timesteps, callback=loop, progress_bar=False)
    save_model(model, out / "last.zip")
    if not history or history[-1]["step"] != model.num_timesteps:
        periodic(model.num_timesteps)
    cls = algorithm_class(config.algo)
    selected = cls.load(best_path, device="cpu")
    final = evaluate_policy_controller(selected, config, eval_envs, max(config.eval_episodes, 1) * 2, FINAL_EVAL_SEED)
    seconds = time.perf_counter() - start
    metadata = {
        "format": "agents-policy", "format_version": 1,
        "algo": config.algo, "features": config.features.to_dict(), "features_version": FEATURES_VERSION,
        "command": command,
        "config": config.to_dict(), "selected_step": best["step"], "timesteps": int(model.num_timesteps),
        "seconds": round(seconds, 1), "machine": machine(),
        "evaluation": {"seed": FINAL_EVAL_SEED, "episodes_per_scenario": max(config.eval_episodes, 1) * 2,
                       "photon_flux": config.photon_flux, "results": final},
        "periodic_evaluation": [{k: h[k] for k in ("step", "seconds", "score_rms_waves")} for h in history],
    }
    policy_path = out / "policy.zip"
    with atomic_path(policy_path) as tmp:
        shutil.copyfile(best_path, tmp)
    atomic_write_text(sidecar_path(policy_path), json.dumps(metadata, indent=1))
    if ship:
        target = shipped_policy_path()
        with atomic_path(target) as tmp:
            shutil.copyfile(policy_path, tmp)
        atomic_write_text(sidecar_path(target), json.dumps(metadata, indent=1))
    vec_env.close()
    return TrainResult(policy_path, metadata, seconds)
