"""Training stable-baselines3 agents on ``Piston-v0``: ``piston train-rl``.

The algorithm box of a run (:func:`train_rl`):

1. ``n_envs`` loops in one batched kernel (:func:`phasing_env.sb3.make_vec_env`, SB3's ``VecEnv``
   interface), observed through :class:`FeatureVecEnv`: the features of :mod:`agents.features`
   (the calibrated readout's history and the policy's own actions; nothing of the simulator's
   settings), rewarded with the shaped ``-log(1 + (r / 2e-3 waves)^2)`` (:func:`shaped_reward`).
   The reward reads the simulator's true residual: a privileged training signal, which the
   deployed policy never sees (its inputs are the features only). The environment's Strehl
   reward is flat near zero: ``1 - (pi r)^2`` differs by 1e-3 between a residual of 0.01 and 0
   waves, too little for a policy gradient to find the last factor of ten.
2. Domain randomisation: by default every episode draws its disturbance from
   :data:`phasing_env.RANDOMISED` (static offset, drift, two vibration lines anywhere in 5-200 Hz, atmospheric
   piston of any strength and time scale, each part's size from zero up) and its photon flux
   log-uniformly in ``photon_flux_range`` (1e3-1e7 photons per frame), so one policy meets every
   preset without being told which it faces. ``scenarios`` may instead list presets (one drawn
   for all the loops at each new batch of episodes).
3. PPO or SAC learns for ``timesteps`` environment steps; their losses go to
   ``progress.csv`` in the run directory (and to TensorBoard with ``tensorboard``).
4. Every ``eval_every`` steps the policy, as a :class:`~agents.policy.PolicyController`, is
   evaluated with :func:`agents.evaluation.evaluate` on every ``eval_scenarios`` preset at
   ``eval_flux`` (seeds ``EVAL_SEED + i``, distinct from the comparison's) and the best one so far
   is kept (score: geometric mean of the residual RMS over the presets);
5. checkpoints every ``checkpoint_every`` steps; at the end the selected policy is evaluated on
   fresh seeds and written with its sidecar.

Files of a run directory, all written atomically (:mod:`odnn.io`), every model with its JSON
sidecar so that ``piston compare --policy FILE`` loads any of them: ``run.json`` (command and
configuration, what ``--resume`` continues), ``policy.zip`` (the selected model), ``best.zip``,
``last.zip``, ``checkpoints/step_<N>.zip``, ``evaluations.json`` (the periodic evaluations),
``progress.csv`` (the algorithm's losses; ``progress_from_<N>.csv`` after a resume at step N),
``reward_normalization.pkl`` (the reward scale's running statistics) and, for SAC,
``replay_buffer.pkl`` (both saved with each checkpoint, so a resumed run keeps its memory).
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

import phasing_env
from odnn.checks import require_in_range, require_int, require_positive
from odnn.io import atomic_path, atomic_write_text
from phasing_env import PRESETS, DisturbanceConfig
from phasing_env.config import photon_flux_range_value
from phasing_env.disturbances import RANDOMISED_NAME
from phasing_env.sb3 import PistonSB3VecEnv, make_vec_env

from .evaluation import evaluate
from .features import FEATURE_LIMIT, FEATURES_VERSION, FeatureConfig, PolicyFeatures
from .plant import ActuatorBatch, PlantModel
from .policy import ALGORITHMS, PolicyController, algorithm_class, shipped_policy_path, sidecar_path

#: First seed of the periodic evaluations (the comparison uses small seeds).
EVAL_SEED = 10_000
#: First seed of the final evaluation stored in the sidecar.
FINAL_EVAL_SEED = 20_000
#: Residual scale of the shaped reward, waves (about the photon-noise limit of one frame).
REWARD_SCALE_WAVES = 2e-3
#: Most environments one training run steps together.
MAX_TRAIN_ENVS = 8192


def training_scenario(name: str) -> DisturbanceConfig:
    """A preset, or :data:`phasing_env.RANDOMISED` for ``"randomised"``."""
    if name != RANDOMISED_NAME and name not in PRESETS:
        raise ValueError(f"scenario {name!r} is neither a preset nor {RANDOMISED_NAME!r}: allowed "
                         f"{[RANDOMISED_NAME, *PRESETS]}")
    return phasing_env.resolve_scenario(name)


def shaped_reward(residual_waves: float | np.ndarray, scale_waves: float = REWARD_SCALE_WAVES) -> float | np.ndarray:
    """``-log(1 + (r / scale)^2)``: 0 when co-phased, about -5 at 0.02 waves, -12 at half a wave;
    its slope stays large at every scale, so precision keeps paying."""
    return -np.log1p((np.asarray(residual_waves) / scale_waves) ** 2)


class FeatureVecEnv(VecEnvWrapper):
    """Observe :class:`~agents.features.PolicyFeatures` of every loop of a
    :class:`~phasing_env.sb3.PistonSB3VecEnv`; reward :func:`shaped_reward` of the true residual
    (or the environment's own with ``reward="strehl"``).

    The features come from the readings, the policy's own actions (an
    :class:`~agents.plant.ActuatorBatch` replica) and the plant's data sheet, exactly as the
    deployed :class:`~agents.policy.PolicyController` computes them (tested).

    Args:
        venv: The batched environment.
        features: The feature layout.
        reward: ``"log"`` or ``"strehl"``.
        scenarios: Disturbances, one drawn (from ``seed``) for all the loops at every new batch
            of episodes; None keeps the environment's.
        seed: Seed of that draw.
    """

    def __init__(self, venv: PistonSB3VecEnv, features: FeatureConfig | None = None, reward: str = "log",
                 scenarios: tuple[DisturbanceConfig, ...] | None = None, seed: int | None = None) -> None:
        if reward not in ("log", "strehl"):
            raise ValueError(f"reward = {reward!r} is not supported: allowed 'log' or 'strehl'")
        if not isinstance(venv, PistonSB3VecEnv):
            raise TypeError(f"venv must be a phasing_env.sb3.PistonSB3VecEnv, got {type(venv).__name__}")
        plant = PlantModel.from_spec(venv.venv.plant)
        self.features = PolicyFeatures(plant, features, venv.num_envs)
        self.actuator = ActuatorBatch(plant, venv.num_envs)
        self.reward_kind = reward
        self._k = plant.n_regions
        n = self.features.config.size
        space = gym.spaces.Box(-FEATURE_LIMIT, FEATURE_LIMIT, (n,), dtype=np.float32)
        super().__init__(venv, observation_space=space)
        self.scenarios = scenarios
        self._rng = np.random.default_rng(seed)
        if scenarios:
            venv.episode_options = self._draw_scenario

    def _draw_scenario(self) -> dict[str, Any]:
        return {"scenario": self.scenarios[int(self._rng.integers(len(self.scenarios)))]}

    def _first(self, obs: np.ndarray) -> np.ndarray:
        self.actuator.reset()
        self.features.reset()
        return self._observe(obs)

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        a = self.actuator
        return self.features.observe(obs[:, :self._k], a.mirror_mid_waves, a.command_waves)

    def reset(self) -> np.ndarray:
        return self._first(self.venv.reset())

    def step_async(self, actions: np.ndarray) -> None:
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs), -1.0, 1.0).astype(np.float32)
        self.actuator.step(a.astype(np.float64))
        self.features.record_action(a)
        self.venv.step_async(a[:, None])

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, reward, done, infos = self.venv.step_wait()
        if self.reward_kind == "log":
            reward = shaped_reward(np.array([d["residual_waves"] for d in infos])).astype(np.float32)
        if done.any():  # the adapter ends every loop's episode together and has reset them
            last = self._observe(np.stack([d["terminal_observation"] for d in infos]))
            for d, f in zip(infos, last, strict=True):
                d["terminal_observation"] = f
            return self._first(obs), reward, done, infos
        return self._observe(obs), reward, done, infos


@dataclass(frozen=True)
class TrainRLConfig:
    """One ``piston train-rl`` run.

    Attributes:
        algo: ``ppo`` or ``sac``.
        timesteps: Environment steps of training (all environments together).
        n_envs: Environments stepped together (one batched kernel).
        seed: Seed of the run (environments, network initialisation, exploration).
        scenarios: Disturbances of the training episodes: ``("randomised",)`` (:data:`phasing_env.RANDOMISED`)
            or preset names (one drawn per batch of episodes).
        photon_flux: Photons per frame of every training episode (None: drawn from
            ``photon_flux_range``).
        photon_flux_range: ``(low, high)`` photons per frame, each episode's drawn log-uniformly.
        eval_scenarios: Presets of the periodic and final evaluations.
        eval_flux: Photons per frame of the evaluations.
        sensor: Sensor file (None: the shipped sensor).
        history_frames: Frames of readout history in the features.
        action_frames: Past actions in the features.
        telemetry_frames: Time constant of the features' telemetry statistics (0: none).
        predictor_order: Order of the features' autoregressive predictor of the piston (0: none).
        predictor_frames: The predictor's forgetting time constant, frames.
        reward: ``log`` (shaped) or ``strehl`` (the environment's).
        normalize_reward: Scale the reward by the running spread of the discounted return (SB3's
            ``VecNormalize``, rewards only: the policy's inputs stay the features), so the value
            function's targets are of order one whatever the light and the disturbance.
        learning_rate: Adam step size (PPO: decayed linearly to 0 over the run; SAC: constant).
        gamma: Discount; an action shows in the residual two frames later, so a short horizon suffices.
        net_arch: Hidden layers of the policy and value networks.
        eval_every: Steps between periodic evaluations (0: only at the end).
        eval_episodes: Episodes per preset in each evaluation.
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
        sac_gradient_steps: SAC gradient steps per batch step (-1: one per transition collected).
        extra: Further keyword arguments of the SB3 algorithm (override the above).
    """

    algo: str = "ppo"
    timesteps: int = 1_000_000
    n_envs: int = 16
    seed: int = 0
    scenarios: tuple[str, ...] = (RANDOMISED_NAME,)
    photon_flux: float | None = None
    photon_flux_range: tuple[float, float] | None = (1e3, 1e7)
    eval_scenarios: tuple[str, ...] = tuple(PRESETS)
    eval_flux: float = 1e5
    sensor: str | None = None
    history_frames: int = 16
    action_frames: int = 2
    telemetry_frames: int = 200
    predictor_order: int = 0
    predictor_frames: int = 200
    reward: str = "log"
    normalize_reward: bool = True
    learning_rate: float = 3e-4
    gamma: float = 0.9
    net_arch: tuple[int, ...] = (64, 64)
    eval_every: int = 100_000
    eval_episodes: int = 1
    checkpoint_every: int = 200_000
    ppo_n_steps: int = 256
    ppo_batch_size: int = 512
    ppo_epochs: int = 10
    gae_lambda: float = 0.9
    log_std_init: float = -2.0
    sac_buffer_size: int = 200_000
    sac_batch_size: int = 256
    sac_learning_starts: int = 1_000
    sac_gradient_steps: int = 1
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        put = object.__setattr__
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo = {self.algo!r} is not supported: allowed {list(ALGORITHMS)}")
        require_int("timesteps", self.timesteps, 1)
        require_int("n_envs", self.n_envs, 1, MAX_TRAIN_ENVS)
        for name in ("eval_every", "checkpoint_every", "eval_episodes", "ppo_n_steps", "ppo_batch_size",
                     "ppo_epochs", "sac_buffer_size", "sac_batch_size", "sac_learning_starts"):
            low = 0 if name in ("eval_every", "checkpoint_every", "eval_episodes", "sac_learning_starts") else 1
            require_int(name, getattr(self, name), low)
        require_int("sac_gradient_steps", self.sac_gradient_steps, -1)
        for name in ("scenarios", "eval_scenarios", "net_arch"):
            put(self, name, tuple(getattr(self, name)))
        for name, example in (("scenarios", "('randomised',)"), ("eval_scenarios", "('drift',)")):
            if not getattr(self, name):
                raise ValueError(f"{name} is empty: name at least one scenario, e.g. {example}")
        for s in self.scenarios:
            training_scenario(s)
        for s in self.eval_scenarios:
            phasing_env.resolve_scenario(s)
        if (self.photon_flux is None) == (self.photon_flux_range is None):
            raise ValueError(f"give one of photon_flux and photon_flux_range, got {self.photon_flux!r} and "
                             f"{self.photon_flux_range!r}; e.g. photon_flux_range=(1e3, 1e7) for domain randomisation")
        if self.photon_flux_range is not None:
            put(self, "photon_flux_range", photon_flux_range_value(self.photon_flux_range))
        else:
            require_positive("photon_flux", self.photon_flux, "photons per frame")
        require_positive("eval_flux", self.eval_flux, "photons per frame")
        require_in_range("gamma", self.gamma, 0.0, 1.0, low_open=True)
        require_positive("learning_rate", self.learning_rate)
        if not isinstance(self.extra, dict):
            raise TypeError(f"extra must be a dict of the SB3 algorithm's keyword arguments, got {self.extra!r}")
        self.features  # noqa: B018 (validates the layout)

    @property
    def features(self) -> FeatureConfig:
        """The feature layout."""
        return FeatureConfig(self.history_frames, self.action_frames, self.telemetry_frames, self.predictor_order,
                             self.predictor_frames)

    def to_dict(self) -> dict:
        """Plain values for JSON."""
        d = asdict(self)
        for name in ("scenarios", "eval_scenarios", "net_arch"):
            d[name] = list(d[name])
        if d["photon_flux_range"] is not None:
            d["photon_flux_range"] = list(d["photon_flux_range"])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainRLConfig:
        """The configuration of :meth:`to_dict` (or of a config file); unknown keys raise
        ``ValueError`` naming the fields."""
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown train-rl settings {unknown}: the fields are "
                             f"{[f.name for f in dataclasses.fields(cls)]}")
        d = dict(d)
        if d.get("photon_flux_range") is not None:
            d["photon_flux_range"] = tuple(d["photon_flux_range"])
        return cls(**d)


def make_training_env(config: TrainRLConfig) -> Any:
    """The training environments of ``config``: ``n_envs`` loops in one batched kernel, their
    features and shaped reward (:class:`FeatureVecEnv`), episode statistics (SB3's ``VecMonitor``,
    of the shaped reward) and, with ``normalize_reward``, SB3's ``VecNormalize`` on the rewards."""
    from stable_baselines3.common.vec_env import VecMonitor

    scenarios = tuple(training_scenario(s) for s in config.scenarios)
    flux = ({"photon_flux": config.photon_flux} if config.photon_flux is not None
            else {"photon_flux_range": config.photon_flux_range})
    venv = make_vec_env(config.n_envs, scenario=scenarios[0], sensor=config.sensor, **flux)
    env = FeatureVecEnv(venv, config.features, config.reward, scenarios if len(scenarios) > 1 else None,
                        seed=config.seed)
    env.seed(config.seed)
    monitored = VecMonitor(env)
    if not config.normalize_reward:
        return monitored
    return VecNormalize(monitored, norm_obs=False, norm_reward=True, gamma=config.gamma)


def _build_model(config: TrainRLConfig, vec_env: Any) -> Any:
    cls = algorithm_class(config.algo)
    common = {"gamma": config.gamma, "seed": config.seed, "device": "cpu", "verbose": 0}
    if config.algo == "ppo":
        def schedule(progress_remaining: float) -> float:
            return config.learning_rate * progress_remaining

        kwargs = {"learning_rate": schedule, "n_steps": config.ppo_n_steps, "batch_size": config.ppo_batch_size,
                  "n_epochs": config.ppo_epochs, "gae_lambda": config.gae_lambda,
                  "policy_kwargs": {"net_arch": list(config.net_arch), "log_std_init": config.log_std_init}}
    else:
        kwargs = {"learning_rate": config.learning_rate, "buffer_size": config.sac_buffer_size,
                  "batch_size": config.sac_batch_size, "learning_starts": config.sac_learning_starts,
                  "gradient_steps": config.sac_gradient_steps, "policy_kwargs": {"net_arch": list(config.net_arch)}}
    return cls("MlpPolicy", vec_env, **common, **(kwargs | config.extra))


def save_model(model: Any, path: Path, metadata: dict) -> None:
    """Save an SB3 model and its sidecar atomically (the sidecar last: a model without one is
    refused by :func:`~agents.policy.load_policy`, never read half-written)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        model.save(fh)
    atomic_write_text(sidecar_path(path), json.dumps(metadata, indent=1))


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


def _logger(out: Path, start_step: int, tensorboard: str | Path | None, verbose: bool) -> Any:
    """SB3's logger of a run: the losses to ``progress.csv``, TensorBoard and stdout as asked."""
    from stable_baselines3.common.logger import CSVOutputFormat, HumanOutputFormat, Logger, TensorBoardOutputFormat

    name = "progress.csv" if start_step == 0 else f"progress_from_{start_step}.csv"
    formats: list[Any] = [CSVOutputFormat(str(out / name))]
    if tensorboard is not None:
        formats.append(TensorBoardOutputFormat(str(Path(tensorboard) / out.resolve().name)))
    if verbose:
        formats.append(HumanOutputFormat(sys.stdout))
    return Logger(str(out), formats)


def check_tensorboard() -> None:
    """Raise ``ImportError`` with the fix when TensorBoard is not installed."""
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        raise ImportError("TensorBoard logging needs the tensorboard package: pip install tensorboard "
                          "(or pip install 'odnn-phasing[rl]')") from None


def latest_checkpoint(out: Path) -> tuple[int, Path] | None:
    """The step and file of the newest model of a run directory (checkpoints and ``last.zip``)."""
    found = []
    for p in (out / "checkpoints").glob("step_*.zip"):
        try:
            found.append((int(p.stem.removeprefix("step_")), p))
        except ValueError:
            continue
    last = out / "last.zip"
    if last.is_file() and sidecar_path(last).is_file():
        found.append((int(json.loads(sidecar_path(last).read_text())["step"]), last))
    found = [(s, p) for s, p in found if sidecar_path(p).is_file()]
    return max(found) if found else None


def check_resume(out: Path, config: TrainRLConfig) -> tuple[dict, tuple[int, Path]]:
    """The recorded run and the newest checkpoint that ``--resume`` continues in ``out``.

    Raises:
        ValueError: No run there, settings other than ``timesteps`` that differ from the recorded
            ones, no checkpoint, or a run already at ``timesteps``.
    """
    run_file = Path(out) / "run.json"
    if not run_file.is_file():
        raise ValueError(f"--resume: {run_file} does not exist; --out must be the directory of an earlier train-rl "
                         "run")
    recorded = json.loads(run_file.read_text())
    old = {**recorded["config"], "timesteps": config.timesteps}
    if TrainRLConfig.from_dict(old) != config:
        diff = sorted(k for k, v in config.to_dict().items() if old.get(k) != v)
        raise ValueError(f"--resume continues the run in {out} with its own settings; these differ: {diff}. "
                         "Drop them (only --timesteps may change) or start a new --out")
    found = latest_checkpoint(Path(out))
    if found is None:
        raise ValueError(f"--resume: {out} holds no checkpoint with a sidecar; start the run without --resume")
    if found[0] >= config.timesteps:
        raise ValueError(f"--resume: the run in {out} is at step {found[0]} already, not below --timesteps "
                         f"{config.timesteps}; pass a larger --timesteps to train on")
    return recorded, found


def train_rl(config: TrainRLConfig, out: str | Path, command: str = "agents.rl.train_rl (called from Python)",
             progress: bool = True, ship: bool = False, resume: bool = False,
             tensorboard: str | Path | None = None, verbose: bool = False) -> TrainResult:
    """Train, evaluate periodically, checkpoint, and write the selected policy (see the module docstring).

    Args:
        config: The run.
        out: Run directory.
        command: The command line recorded in the sidecars.
        progress: Show a progress bar.
        ship: Also install the selected policy as the package's shipped policy.
        resume: Continue the run in ``out`` from its newest checkpoint (its ``run.json`` must hold
            ``config``, ``timesteps`` excepted); the learning-rate schedule, the periodic
            evaluations and the best model so far carry on.
        tensorboard: Also log to TensorBoard under this directory (``tensorboard --logdir DIR``).
        verbose: Print the algorithm's loss tables.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small networks: one thread is fastest and leaves the other core to the envs
    try:
        return _train_rl(config, Path(out), command, progress, ship, resume, tensorboard, verbose)
    finally:
        torch.set_num_threads(threads)


def _train_rl(config: TrainRLConfig, out: Path, command: str, progress: bool, ship: bool, resume: bool,
              tensorboard: str | Path | None, verbose: bool) -> TrainResult:
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    if tensorboard is not None:
        check_tensorboard()
    cls = algorithm_class(config.algo)
    history: list[dict] = []
    best = {"score": math.inf, "step": 0}
    start_step, start_seconds = 0, 0.0
    if resume:
        recorded, found = check_resume(out, config)
        history = json.loads((out / "evaluations.json").read_text()) if (out / "evaluations.json").is_file() else []
        for h in history:
            if h["step"] <= found[0] and h["score_rms_waves"] < best["score"]:
                best.update(score=h["score_rms_waves"], step=h["step"])
        history = [h for h in history if h["step"] <= found[0]]
        start_step = found[0]
        start_seconds = float(history[-1]["seconds"]) if history else 0.0
        command = recorded["command"] + f" && {command}"
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter() - start_seconds
    seed = config.seed + start_step  # a resumed run meets new episodes
    vec_env = make_training_env(dataclasses.replace(config, seed=seed) if resume else config)
    if resume:
        model = cls.load(found[1], env=vec_env, device="cpu")
        buffer = out / "replay_buffer.pkl"
        if config.algo == "sac" and buffer.is_file():
            model.load_replay_buffer(buffer)
        stats = out / "reward_normalization.pkl"
        if isinstance(vec_env, VecNormalize) and stats.is_file():
            vec_env.ret_rms = VecNormalize.load(str(stats), vec_env.venv).ret_rms
    else:
        model = _build_model(config, vec_env)
        atomic_write_text(out / "run.json", json.dumps({"command": command, "config": config.to_dict()}, indent=1))
    model.set_logger(_logger(out, start_step, tensorboard, verbose))
    eval_envs = {s: gym.make(phasing_env.ENV_ID, scenario=s, photon_flux=config.eval_flux, sensor=config.sensor)
                 for s in config.eval_scenarios}
    best_path = out / "best.zip"

    def metadata(step: int, **more: Any) -> dict:
        return {"format": "agents-policy", "format_version": 1, "algo": config.algo,
                "features": config.features.to_dict(), "features_version": FEATURES_VERSION, "command": command,
                "config": config.to_dict(), "step": int(step), "machine": machine(), **more}

    def periodic(step: int) -> None:
        results = evaluate_policy_controller(model, config, eval_envs, max(config.eval_episodes, 1), EVAL_SEED)
        score = _score(results)
        history.append({"step": step, "seconds": time.perf_counter() - start, "score_rms_waves": score,
                        "results": results})
        model.logger.record("eval/score_rms_waves", score)
        for s, r in results.items():
            model.logger.record(f"eval/{s}_rms_waves", r["residual_rms_waves"])
        if score < best["score"]:
            best.update(score=score, step=step)
            save_model(model, best_path, metadata(step, score_rms_waves=score))
        atomic_write_text(out / "evaluations.json", json.dumps(history, indent=1))
        summary = " ".join(f"{s}={r['residual_rms_waves']:.4f}" for s, r in results.items())
        tqdm.write(f"step {step}: residual RMS (waves) {summary}; score {score:.4f} (best {best['score']:.4f} "
                   f"at {best['step']})")

    def save_buffer() -> None:
        if config.algo == "sac":
            with atomic_path(out / "replay_buffer.pkl") as tmp, open(tmp, "wb") as fh:
                model.save_replay_buffer(fh)
        if isinstance(vec_env, VecNormalize):
            with atomic_path(out / "reward_normalization.pkl") as tmp:
                vec_env.save(tmp)

    def checkpoint(step: int) -> None:
        save_buffer()
        save_model(model, out / "checkpoints" / f"step_{step}.zip", metadata(step))

    class Loop(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar = tqdm(total=config.timesteps, initial=start_step, unit="step", disable=not progress,
                            smoothing=0.05)
            every = config.eval_every or math.inf
            self.next_eval = (start_step // every + 1) * every if every != math.inf else math.inf
            every_ckpt = config.checkpoint_every or math.inf
            self.next_ckpt = (start_step // every_ckpt + 1) * every_ckpt if every_ckpt != math.inf else math.inf

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            n = self.num_timesteps
            if n >= self.next_ckpt:
                checkpoint(n)
                self.next_ckpt += config.checkpoint_every
            if n >= self.next_eval:
                periodic(n)
                self.next_eval += config.eval_every
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    try:
        model.learn(total_timesteps=config.timesteps - start_step, callback=Loop(), progress_bar=False,
                    reset_num_timesteps=not resume)
    finally:
        model.logger.close()  # the CSV and TensorBoard files
    save_buffer()
    save_model(model, out / "last.zip", metadata(model.num_timesteps))
    if not history or history[-1]["step"] != model.num_timesteps:
        periodic(model.num_timesteps)
    selected = cls.load(best_path, device="cpu")
    final = evaluate_policy_controller(selected, config, eval_envs, max(config.eval_episodes, 1) * 2, FINAL_EVAL_SEED)
    seconds = time.perf_counter() - start
    meta = metadata(
        best["step"], selected_step=best["step"], timesteps=int(model.num_timesteps), seconds=round(seconds, 1),
        evaluation={"seed": FINAL_EVAL_SEED, "episodes_per_scenario": max(config.eval_episodes, 1) * 2,
                    "photon_flux": config.eval_flux, "results": final},
        periodic_evaluation=[{k: h[k] for k in ("step", "seconds", "score_rms_waves")} for h in history])
    policy_path = out / "policy.zip"
    with atomic_path(policy_path) as tmp:
        shutil.copyfile(best_path, tmp)
    atomic_write_text(sidecar_path(policy_path), json.dumps(meta, indent=1))
    if ship:
        target = shipped_policy_path()
        with atomic_path(target) as tmp:
            shutil.copyfile(policy_path, tmp)
        atomic_write_text(sidecar_path(target), json.dumps(meta, indent=1))
    vec_env.close()
    return TrainResult(policy_path, meta, seconds)
