"""``piston``: the project's command line.

The whole command line: ``piston compare`` (the main job) and ``piston train-rl`` are defined
here, the optics and sensor commands in :mod:`odnn.cli` (``odnn`` imports nothing above it), and
``piston bench`` by the ``benchmarks`` package of a source checkout (not installed with the
library). User errors, and the ``ValueError`` of any configuration check (:mod:`odnn.checks`),
print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from odnn import __version__
from odnn.checks import UserError, check_finite, check_output, check_seed
from odnn.cli import add_psf_command, add_reproduce_command, add_sensor_commands
from odnn.sensor_io import resolve_sensor

if TYPE_CHECKING:
    from phasing_env.disturbances import ImageMotionConfig
    from phasing_env.sensor_errors import SensorErrors

#: Plot formats ``piston compare --plot`` writes (from the file's suffix).
PLOT_SUFFIXES = (".png", ".pdf", ".svg")
#: stable-baselines3 seeds numpy's legacy generator, which takes 32-bit seeds.
MAX_RL_SEED = 2**32 - 1
#: An example of ``piston compare --sensor-errors`` (layer 2 one neuron across the baseline, the
#: gaps between the layers 1.25 mm long).
SENSOR_ERRORS_EXAMPLE = '{"layer_shifts_neurons": [[0, 0], [0, 1], [0, 0]], "gap_errors_m": [0.00125, 0.00125, 0]}'
#: An example of ``piston compare --image-motion`` (an upstream tip/tilt loop's residual).
IMAGE_MOTION_EXAMPLE = '{"common_rms_neurons": 0.1, "differential_rms_neurons": 0.05, "time_s": 0.01}'


def _command_line(args: argparse.Namespace) -> str:
    """The command as typed (``agents.cli.main`` records it on ``args``)."""
    return "piston " + shlex.join(args.argv)


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _boolean(flag: str, text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"{flag} takes true or false, got {text!r}")


def _no_repeats(flag: str, names: list[str]) -> None:
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise UserError(f"{flag} names {repeated} more than once; list each name once")


def _json_fields(flag: str, text: str, kind: type, example: str) -> dict:
    """A JSON object whose keys are fields of the dataclass ``kind``, or a one-line UserError."""
    fix = f"pass a JSON object of {kind.__name__} fields, e.g. '{example}'"
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{flag} must be valid JSON, got {text!r} ({exc}); {fix}") from None
    if not isinstance(value, dict):
        raise UserError(f"{flag} must be a JSON object, got {text!r}; {fix}")
    fields = list(kind.__dataclass_fields__)
    unknown = sorted(set(value) - set(fields))
    if unknown:
        raise UserError(f"{flag} fields must be among {fields}, got {unknown}; check the spelling")
    return value


def _sensor_errors(text: str | None) -> SensorErrors | None:
    """``--sensor-errors``: a JSON object of :class:`~phasing_env.sensor_errors.SensorErrors`
    fields (JSON lists for its pairs and ranges), validated; None when not given or all zero."""
    if text is None:
        return None
    from phasing_env.sensor_errors import SensorErrors

    value = _json_fields("--sensor-errors", text, SensorErrors, SENSOR_ERRORS_EXAMPLE)
    try:
        return SensorErrors.coerce(value)
    except (TypeError, ValueError) as exc:
        raise UserError(f"--sensor-errors: {exc}") from None


def _controller_options(text: str | None, controllers: list[str]) -> dict[str, dict] | None:
    """``--controller-options``: ``{controller: {argument: value}}`` for controllers among ``controllers``
    whose classes take those arguments, or a one-line UserError."""
    if text is None:
        return None
    from .registry import check_arguments

    example = '{"integrator": {"readout": "fit"}}'
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"--controller-options must be valid JSON, got {text!r} ({exc}); e.g. '{example}'") from None
    if not isinstance(value, dict) or not all(isinstance(v, dict) for v in value.values()):
        raise UserError(f"--controller-options must be a JSON object of objects, got {text!r}; e.g. '{example}'")
    for name, kwargs in value.items():
        if name not in controllers:
            raise UserError(f"--controller-options names {name!r}, which --controllers {','.join(controllers)} leaves "
                            "out; add it or drop its options")
        try:
            check_arguments(name, kwargs)
        except ValueError as exc:
            raise UserError(f"--controller-options: {exc}") from None
    return value


def _image_motion(text: str | None) -> ImageMotionConfig | None:
    """``--image-motion``: a JSON object of :class:`~phasing_env.disturbances.ImageMotionConfig`
    fields, validated; None when not given."""
    if text is None:
        return None
    from phasing_env.disturbances import ImageMotionConfig

    value = _json_fields("--image-motion", text, ImageMotionConfig, IMAGE_MOTION_EXAMPLE)
    try:
        return ImageMotionConfig(**value)
    except (TypeError, ValueError) as exc:
        raise UserError(f"--image-motion: {exc}") from None


def add_compare_command(sub: argparse._SubParsersAction) -> None:
    """Register ``piston compare``."""
    from phasing_env import PRESETS
    from phasing_env.config import EnvConfig

    from .comparison import CALIBRATION_SEED_OFFSET, CALIBRATIONS, DEFAULT_EPISODES
    from .registry import CONTROLLER_NAMES, controller_names

    p = sub.add_parser(
        "compare", help="compare controllers over disturbance scenarios (the main job)",
        description="Run controllers over scenarios and seeded episodes of Piston-v0 and report, per controller "
                    "and scenario, residual RMS (waves and nm), mean Strehl proxy, time to lock (|r| < lambda/20), "
                    "fraction of time locked, loss-of-lock events and compute time per step.")
    p.add_argument("--controllers", type=_csv, default=list(CONTROLLER_NAMES),
                   help=f"comma-separated names of {','.join(controller_names())} (default: "
                        f"{','.join(CONTROLLER_NAMES)}; sac needs --policy)")
    p.add_argument("--scenarios", type=_csv, default=list(PRESETS),
                   help=f"comma-separated presets, randomised (the domain-randomised episodes of train-rl) or "
                        f"coarse (+-3 um of static piston, for --sensor dual) "
                        f"(default: all presets: {','.join(PRESETS)})")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per controller and scenario")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (episodes use seed, seed+1, ...)")
    p.add_argument("--flux", type=float, default=None, help="photons per frame entering the network (default 1e5)")
    p.add_argument("--photon-rate", type=float, default=None,
                   help="photons per second entering the network instead of --flux (a faster loop gets fewer per "
                        "frame)")
    p.add_argument("--frame-rate", type=float, default=None, help="loop rate in Hz (default 1000); episodes stay "
                                                                       "1000 frames")
    p.add_argument("--sensor", type=Path, default=None,
                   help="sensor file or shipped name (robust, paper-model, dual: two wavelengths, for the unwrap "
                        "controller); default: robust")
    p.add_argument("--flux-split", type=float, default=None,
                   help="with a two-wavelength sensor, the design band's share of the light (default 0.5)")
    p.add_argument("--policy", type=Path, default=None,
                   help="policy file or run directory for 'ppo' or 'sac' (default: the shipped PPO policy)")
    p.add_argument("--controller-options", metavar="JSON", default=None,
                   help="arguments of the controllers' classes, a JSON object per controller, e.g. "
                        "'{\"integrator\": {\"readout\": \"fit\", \"ki\": 0.3}}' (default: none)")
    p.add_argument("--sensor-errors", metavar="JSON", default=None,
                   help="hardware errors of the true sensor of every environment, a JSON object of SensorErrors "
                        "fields (layer_shifts_neurons, gap_errors_m, phase_error_rms_rad, wavelength_offset_m, "
                        "phase_error_seed; a [low, high] list for a range), e.g. "
                        f"'{SENSOR_ERRORS_EXAMPLE}' (default: none)")
    p.add_argument("--image-motion", metavar="JSON", default=None,
                   help="common and differential tip/tilt of the sub-apertures' images added to every scenario, a "
                        "JSON object of ImageMotionConfig fields (common_rms_neurons, differential_rms_neurons, "
                        f"time_s, radius_neurons), e.g. '{IMAGE_MOTION_EXAMPLE}' (default: still images)")
    p.add_argument("--calibration", choices=CALIBRATIONS, default=CALIBRATIONS[0],
                   help="the response the controllers read: the design's, or measured by an open-loop actuator "
                        f"scan (agents.calibrate, seeded --seed + {CALIBRATION_SEED_OFFSET}) before the runs "
                        "(default: design)")
    p.add_argument("--aberration-pool-size", type=int, default=None, metavar="N",
                   help="aberration realisations the episodes draw from (1: a bench with fixed aberrations, "
                        "where an in-situ calibration is exact; 0: a fresh one at every reset; default "
                        f"{EnvConfig.aberration_pool_size})")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes that run the cells (one controller on one scenario each): this one and N - 1 "
                        "spawned ones (the same results; only the measured compute times differ); default, every "
                        "CPU this process may use, or 1 with --rerun (the recording is written by this process)")
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--plot", type=Path, default=None, help="write residual traces and the RMS table (PNG/PDF/SVG)")
    p.add_argument("--rerun", type=Path, default=None, help="write a rerun recording of every run (.rrd)")
    p.add_argument("--rerun-image-every", type=int, default=250,
                   help="log the output-plane image every K steps in the recording (0: never)")
    p.set_defaults(func=run_compare)


def run_compare(args: argparse.Namespace) -> None:
    """``piston compare``."""
    from .comparison import available_cpus, compare, format_table, write_json, write_plot
    from .registry import controller_names, entry

    unknown = [c for c in args.controllers if c not in controller_names()]
    if unknown:
        raise UserError(f"--controllers: unknown {unknown}; allowed {list(controller_names())}")
    if not args.controllers or not args.scenarios:
        raise UserError("--controllers and --scenarios need at least one name each")
    _no_repeats("--controllers", args.controllers)
    _no_repeats("--scenarios", args.scenarios)
    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    check_seed("--seed", args.seed)
    sensor_errors = _sensor_errors(args.sensor_errors)
    image_motion = _image_motion(args.image_motion)
    controller_options = _controller_options(args.controller_options, args.controllers)
    if args.aberration_pool_size is not None and args.aberration_pool_size < 0:
        raise UserError(f"--aberration-pool-size must be >= 0, got {args.aberration_pool_size}; pass 1 for fixed "
                        "aberrations")
    if args.flux is not None and args.photon_rate is not None:
        raise UserError(f"--flux and --photon-rate must not both be given, got {args.flux} and {args.photon_rate}; "
                        "give photons per frame or per second")
    if args.policy is not None and not any(entry(c).learned for c in args.controllers):
        learned = [n for n in controller_names() if entry(n).learned]
        raise UserError(f"--policy {args.policy} is only used by a trained controller ({', '.join(learned)}), which "
                        f"--controllers {','.join(args.controllers)} leaves out; add one or drop --policy")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}; pass 1 to run in this process")
    if args.workers is not None and args.workers > 1 and args.rerun is not None:
        raise UserError(f"--rerun needs --workers 1 (the recording is written by this process), got --workers "
                        f"{args.workers}; drop one of them")
    workers = args.workers or (1 if args.rerun is not None else available_cpus())
    if args.rerun is not None and args.rerun.suffix != ".rrd":
        raise UserError(f"--rerun must name a .rrd file, got {args.rerun}")
    if args.rerun_image_every < 0:
        raise UserError(f"--rerun-image-every must be >= 0, got {args.rerun_image_every}")
    if args.plot is not None and args.plot.suffix.lower() not in PLOT_SUFFIXES:
        allowed = f"{', '.join(PLOT_SUFFIXES[:-1])} or {PLOT_SUFFIXES[-1]}"
        raise UserError(f"--plot must name a {allowed} file, got {args.plot}")
    for flag, path, example in (("--json", args.json, "compare.json"), ("--plot", args.plot, "compare.png"),
                                ("--rerun", args.rerun, "compare.rrd")):
        if path is not None:
            check_output(flag, path, example=example)
    result = compare(args.controllers, args.scenarios, episodes=args.episodes, seed=args.seed,
                     photon_flux=args.flux, sensor=args.sensor, policy=args.policy, rerun_path=args.rerun,
                     rerun_image_every=args.rerun_image_every, keep_traces=args.plot is not None,
                     progress=sys.stderr.isatty(), sensor_errors=sensor_errors, calibration=args.calibration,
                     aberration_pool_size=args.aberration_pool_size, frame_rate_hz=args.frame_rate,
                     photon_rate_per_s=args.photon_rate, image_motion=image_motion, flux_split=args.flux_split,
                     controller_options=controller_options, workers=workers)
    print(format_table(result))
    if args.json is not None:
        write_json(result, args.json, command=_command_line(args))
        print(f"wrote {args.json}")
    if args.plot is not None:
        write_plot(result, args.plot)
        print(f"wrote {args.plot}")
    if args.rerun is not None:
        print(f"wrote {args.rerun}")


#: ``piston train-rl`` flags that set a field of :class:`agents.rl.TrainRLConfig`: flag, field, type, help.
_TRAIN_FLAGS: tuple[tuple[str, str, Any, str], ...] = (
    ("--algo", "algo", str, "the algorithm"),
    ("--timesteps", "timesteps", int, "environment steps of training (all environments together)"),
    ("--n-envs", "n_envs", int, "environments stepped together in one batched kernel"),
    ("--seed", "seed", int, "seed of the run"),
    ("--scenarios", "scenarios", _csv, "training disturbances: randomised (domain randomisation) or presets"),
    ("--flux", "photon_flux", float, "photons per frame of every training episode (instead of --flux-range)"),
    ("--eval-scenarios", "eval_scenarios", _csv, "presets of the periodic and final evaluations"),
    ("--eval-flux", "eval_flux", float, "photons per frame of the evaluations"),
    ("--history-frames", "history_frames", int, "frames of readout history in the features"),
    ("--action-frames", "action_frames", int, "past actions in the features"),
    ("--telemetry-frames", "telemetry_frames", int, "time constant of the features' telemetry statistics (0: none)"),
    ("--predictor-order", "predictor_order", int,
     "order of the features' autoregressive piston predictor, fitted online (0: none)"),
    ("--predictor-frames", "predictor_frames", int, "forgetting time constant of that predictor, frames"),
    ("--reward", "reward", str, "log (shaped) or strehl (the environment's)"),
    ("--normalize-reward", "normalize_reward", lambda t: _boolean("--normalize-reward", t),
     "scale the reward by the running spread of the return: true or false"),
    ("--lr", "learning_rate", float, "learning rate (PPO: decays linearly)"),
    ("--gamma", "gamma", float, "discount"),
    ("--net-arch", "net_arch", lambda t: [int(x) for x in _csv(t)], "hidden layers, e.g. 64,64"),
    ("--eval-every", "eval_every", int, "steps between evaluations (0: end only)"),
    ("--eval-episodes", "eval_episodes", int, "episodes per preset and evaluation"),
    ("--checkpoint-every", "checkpoint_every", int, "steps between checkpoints (0: none)"),
    ("--ppo-n-steps", "ppo_n_steps", int, "PPO rollout length per environment"),
    ("--ppo-batch-size", "ppo_batch_size", int, "PPO minibatch"),
    ("--ppo-epochs", "ppo_epochs", int, "PPO passes over each rollout"),
    ("--gae-lambda", "gae_lambda", float, "PPO's GAE parameter"),
    ("--log-std-init", "log_std_init", float, "PPO's initial log standard deviation"),
    ("--sac-buffer-size", "sac_buffer_size", int, "SAC replay buffer"),
    ("--sac-batch-size", "sac_batch_size", int, "SAC minibatch"),
    ("--sac-learning-starts", "sac_learning_starts", int, "SAC random steps before learning"),
    ("--sac-gradient-steps", "sac_gradient_steps", int, "SAC gradient steps per batch step (-1: one per transition)"),
)


def add_train_rl_command(sub: argparse._SubParsersAction) -> None:
    """Register ``piston train-rl``."""
    from .policy import ALGORITHMS
    from .rl import TrainRLConfig

    d = TrainRLConfig()
    p = sub.add_parser(
        "train-rl", help="train a PPO or SAC agent on Piston-v0",
        description="Train a stable-baselines3 agent on batched Piston-v0 loops (domain-randomised disturbances "
                    "and light by default) with periodic evaluation and checkpoints; writes policy.zip and "
                    "policy.json (config and evaluation), and a sidecar beside every checkpoint, atomically into "
                    "--out. Settings come from the defaults, then --config FILE, then the flags.")
    choices = {"algo": ALGORITHMS, "reward": ("log", "strehl")}
    for flag, name, kind, text in _TRAIN_FLAGS:
        default = getattr(d, name)
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        if default is None:
            shown = "none: each episode's drawn from --flux-range"
        p.add_argument(flag, dest=name, type=kind, default=argparse.SUPPRESS, choices=choices.get(name),
                       help=f"{text} (default: {shown})")
    p.add_argument("--flux-range", dest="photon_flux_range", type=float, nargs=2, metavar=("LOW", "HIGH"),
                   default=argparse.SUPPRESS, help="photons per frame, each training episode's drawn log-uniformly "
                                                   f"(default: {d.photon_flux_range[0]:g} {d.photon_flux_range[1]:g})")
    p.add_argument("--sensor", type=Path, default=None,
                   help="sensor file or shipped name (robust, paper-model); default: robust")
    p.add_argument("--config", type=Path, default=None,
                   help="JSON or TOML file of settings (the fields of agents.rl.TrainRLConfig; 'extra' holds further "
                        "keyword arguments of the SB3 algorithm)")
    p.add_argument("--out", type=Path, default=Path("runs/rl"), help="run directory")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its newest checkpoint (its recorded settings; only "
                        "--timesteps may change)")
    p.add_argument("--tensorboard", type=Path, default=None, help="also log to TensorBoard under this directory")
    p.add_argument("--verbose", action="store_true", help="print the algorithm's loss tables")
    p.add_argument("--ship", action="store_true",
                   help="also install the selected policy as the package's shipped policy (agents/data)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_train_rl)


def _settings_file(path: Path) -> dict:
    """The settings of ``--config FILE`` (JSON or TOML)."""
    import tomllib

    if not path.is_file():
        raise UserError(f"--config {path} does not exist; pass a JSON or TOML file of train-rl settings")
    text = path.read_text()
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"--config {path} does not parse ({exc}); fix the file (JSON, or TOML for a .toml name)") \
            from None
    if not isinstance(data, dict):
        raise UserError(f"--config {path} must hold a table of settings, got {type(data).__name__}")
    return data


def run_train_rl(args: argparse.Namespace) -> None:
    """``piston train-rl``."""
    from .rl import TrainRLConfig, check_resume, check_tensorboard, make_training_env, train_rl

    flags = {name: getattr(args, name) for _, name, _, _ in _TRAIN_FLAGS if hasattr(args, name)}
    if hasattr(args, "photon_flux_range"):
        flags["photon_flux_range"] = tuple(args.photon_flux_range)
        flags.setdefault("photon_flux", None)
    elif "photon_flux" in flags:
        flags["photon_flux_range"] = None
    if args.sensor is not None:
        args.sensor = resolve_sensor(args.sensor)
        if not args.sensor.exists():
            raise UserError(f"--sensor {args.sensor} does not exist; pass a sensor file or a shipped name "
                            "(robust, paper-model)")
        flags["sensor"] = str(args.sensor)
    if "seed" in flags:
        check_seed("--seed", flags["seed"], MAX_RL_SEED)
    if "learning_rate" in flags:
        check_finite("--lr", flags["learning_rate"], 0.0, low_open=True,
                     fix="pass the initial learning rate, e.g. 3e-4")
    for flag, name in (("--scenarios", "scenarios"), ("--eval-scenarios", "eval_scenarios")):
        if name in flags:
            _no_repeats(flag, flags[name])
    check_output("--out", args.out, directory=True)
    if args.tensorboard is not None:
        check_output("--tensorboard", args.tensorboard, directory=True)
        try:
            check_tensorboard()
        except ImportError as exc:
            raise UserError(str(exc)) from None
    if args.resume:
        if args.config is not None:
            raise UserError("--resume continues with the run's recorded settings; drop --config")
        run_file = args.out / "run.json"
        if not run_file.is_file():
            raise UserError(f"--resume: {run_file} does not exist; --out must be the directory of an earlier "
                            "train-rl run")
        base = json.loads(run_file.read_text())["config"]
    else:
        base = _settings_file(args.config) if args.config is not None else {}
    config = TrainRLConfig.from_dict({**base, **flags})
    if args.resume:
        check_resume(args.out, config)  # before the sensor loads
    # A bad flux or sensor file fails here, before the run directory is created (the sensor stays cached).
    make_training_env(dataclasses.replace(config, n_envs=1)).close()
    result = train_rl(config, args.out, command=_command_line(args), progress=not args.no_progress,
                      ship=args.ship, resume=args.resume, tensorboard=args.tensorboard, verbose=args.verbose)
    summary = {"policy": str(result.policy_path), "seconds": round(result.seconds, 1),
               "selected_step": result.metadata["selected_step"],
               "residual_rms_waves": {s: round(r["residual_rms_waves"], 5)
                                      for s, r in result.metadata["evaluation"]["results"].items()}}
    print(json.dumps(summary))


def add_sweep_command(sub: argparse._SubParsersAction) -> None:
    """Register ``piston sweep compare`` and ``piston sweep sensors``."""
    from .registry import CONTROLLER_NAMES, controller_names

    p = sub.add_parser("sweep", help="studies over a grid of conditions, on Ray or serially",
                       description="Run a study over a grid: every combination of the swept values is a cell, a "
                                   "Ray task by default.")
    kinds = p.add_subparsers(dest="sweep", required=True, metavar="{compare,sensors}")
    c = kinds.add_parser(
        "compare", help="the comparison over a grid of flux, scenario, disturbance scale, frame rate and sensor errors",
        description="piston compare over every cell of a grid (each a Ray task, or serially with --no-ray: the same "
                    "numbers), the same seeded episodes in every cell and for every controller; writes sweep.json "
                    "and sweep.csv (one row per cell and controller: pooled and per-episode residuals, mean and "
                    "standard error) into --out as each cell finishes; --resume skips the cells already there.")
    c.add_argument("--controllers", type=_csv, default=list(CONTROLLER_NAMES),
                   help=f"comma-separated names of {','.join(controller_names())} (default: "
                        f"{','.join(CONTROLLER_NAMES)})")
    c.add_argument("--scenarios", type=_csv, default=["drift"], help="comma-separated presets (or randomised)")
    c.add_argument("--flux", type=float, nargs="+", default=[1e5], help="photons per frame (several: swept)")
    c.add_argument("--scale", type=float, nargs="+", default=[1.0], help="factors on the disturbance's sizes")
    c.add_argument("--frame-rate", type=float, nargs="+", default=[1000.0], help="loop rates, Hz")
    c.add_argument("--sensor-errors", nargs="+", default=["none"], metavar="JSON",
                   help="true sensors: JSON objects of SensorErrors fields as for piston compare, or none (the "
                        f"design's sensor; default), e.g. none '{SENSOR_ERRORS_EXAMPLE}'")
    c.add_argument("--episodes", type=int, default=8, help="seeded episodes per cell and controller")
    c.add_argument("--seed", type=int, default=0, help="seed of the first episode of every cell")
    c.add_argument("--sensor", type=Path, default=None, help="sensor file or shipped name; default: robust")
    c.add_argument("--policy", type=Path, default=None, help="policy file for 'ppo' or 'sac'")
    c.add_argument("--aberration-pool-size", type=int, default=None,
                   help="calibrated aberration realisations per environment (default 8; each worker calibrates them)")
    _add_study_arguments(c, "runs/sweep", "skip the cells already in --out", "cells")
    c.add_argument("--plot", action="store_true", help="also draw sweep.png (steady-state residual against the "
                                                       "first swept axis, per controller, with standard errors)")
    c.set_defaults(func=run_sweep_compare)
    s = kinds.add_parser(
        "sensors", help="train and evaluate a grid of sensor designs (each a Ray task)",
        description="Every combination of the [grid] flags of a grid file (TOML, or YAML) with its [base] flags is "
                    "one piston train-odnn run into OUT/designs/NAME (checkpointed; a killed study resumes), then an "
                    "evaluation with physical pixels (square, m = 2): accuracy clean, aberrated, with layer 2 shifted "
                    "and with all gaps 1.25 mm long (plain and with the photodiode gains calibrated in place), light, "
                    "crb_ratio, training time. Writes designs.json (with the best design's command) and designs.csv.")
    s.add_argument("--grid", type=Path, required=True, help="grid file: [base], [grid] and optional [evaluate] tables")
    _add_study_arguments(s, "runs/sensors", "keep the designs already in --out; resume their training", "designs")
    s.add_argument("--device", default="auto", help="auto, cpu or cuda for every design's training and evaluation")
    s.set_defaults(func=run_sweep_sensors)


def _add_study_arguments(p: argparse.ArgumentParser, out: str, resume: str, units: str) -> None:
    """Where a study writes and runs: ``--out``, ``--resume``, ``--no-ray``, ``--address``, ``--num-cpus``."""
    p.add_argument("--out", type=Path, default=Path(out), help="output directory")
    p.add_argument("--resume", action="store_true", help=resume)
    p.add_argument("--no-ray", action="store_true", help=f"run the {units} in this process, one after the other")
    p.add_argument("--address", default=None, help="an existing Ray cluster: auto or ray://host:port (default: a "
                                                   "local instance with this machine's cores)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray instance (default: all)")


def _check_study_arguments(args: argparse.Namespace) -> None:
    """The checks of :func:`_add_study_arguments`' flags, before anything runs."""
    if args.no_ray and (args.address is not None or args.num_cpus is not None):
        raise UserError("--address and --num-cpus are for Ray; drop them or drop --no-ray")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise UserError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    check_output("--out", args.out, directory=True)


def run_sweep_compare(args: argparse.Namespace) -> None:
    """``piston sweep compare``."""
    from .sweep import SweepConfig, run_sweep, sweep_figure

    _check_study_arguments(args)
    check_seed("--seed", args.seed)
    sensor = None
    if args.sensor is not None:
        sensor = resolve_sensor(args.sensor)
        if not sensor.exists():
            raise UserError(f"--sensor {args.sensor} does not exist; pass a sensor file or a shipped name")
    errors = tuple("" if text == "none" else text for text in args.sensor_errors)
    for text in errors:
        if text:
            _sensor_errors(text)  # a one-line message for a bad object, before any task
    config = SweepConfig(controllers=tuple(args.controllers), scenarios=tuple(args.scenarios), flux=tuple(args.flux),
                         scale=tuple(args.scale), frame_rate=tuple(args.frame_rate), sensor_errors=errors,
                         episodes=args.episodes,
                         seed=args.seed, sensor=None if sensor is None else str(sensor),
                         policy=None if args.policy is None else str(args.policy),
                         aberration_pool_size=args.aberration_pool_size)
    result = run_sweep(config, args.out, backend="serial" if args.no_ray else "ray", address=args.address,
                       num_cpus=args.num_cpus, resume=args.resume, command=_command_line(args),
                       log=lambda line: print(line, file=sys.stderr, flush=True))
    if args.plot:
        from odnn.plotting import save_figure

        save_figure(sweep_figure(result.rows, config), args.out / "sweep.png")
    print(json.dumps({"out": str(args.out), "cells_run": result.ran, "rows": len(result.rows),
                      "seconds": round(result.seconds, 1), "backend": result.backend}))


def run_sweep_sensors(args: argparse.Namespace) -> None:
    """``piston sweep sensors``."""
    from .sensor_sweep import SensorGrid, run_sensor_sweep

    _check_study_arguments(args)
    grid = SensorGrid.from_file(args.grid, device=args.device)
    result = run_sensor_sweep(grid, args.out, build_parser(), backend="serial" if args.no_ray else "ray",
                              address=args.address, num_cpus=args.num_cpus, resume=args.resume,
                              command=_command_line(args), log=lambda line: print(line, file=sys.stderr, flush=True))
    print(json.dumps({"out": str(args.out), "designs_run": result.ran, "rows": len(result.rows),
                      "best": None if result.best is None else result.best["design"],
                      "seconds": round(result.seconds, 1), "backend": result.backend}))


def _add_bench_command(sub: argparse._SubParsersAction) -> None:
    """``piston bench`` from the checkout's ``benchmarks`` package (next to ``agents``), or a
    command that says where to find it."""
    root = Path(__file__).resolve().parents[1]
    if (root / "benchmarks" / "__init__.py").is_file() and str(root) not in sys.path:
        sys.path.append(str(root))  # an editable install maps only the library's packages
    try:
        from benchmarks.cli import add_bench_command
    except ModuleNotFoundError as exc:
        if exc.name != "benchmarks":
            raise
        p = sub.add_parser("bench", help="run the benchmarks (needs a source checkout)")
        p.add_argument("rest", nargs=argparse.REMAINDER)

        def unavailable(args: argparse.Namespace) -> None:
            raise UserError("piston bench runs from a source checkout: the benchmarks package is not installed with "
                            "the library; clone the repository, `pip install -e .` there and run `piston bench` "
                            "(or `python -m benchmarks`)")

        p.set_defaults(func=unavailable)
        return
    add_bench_command(sub)


def build_parser() -> argparse.ArgumentParser:
    """The full ``piston`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="piston",
        description="All-optical ODNN piston sensing and closed-loop co-phasing of a two-aperture telescope.",
    )
    parser.add_argument("--version", action="version", version=f"piston {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    add_psf_command(sub)
    add_sensor_commands(sub)
    add_reproduce_command(sub)
    add_compare_command(sub)
    add_train_rl_command(sub)
    add_sweep_command(sub)
    _add_bench_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv  # the command as typed, recorded beside what it writes
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        args.func(args)
    except (UserError, ValueError, TypeError, OSError) as exc:  # OSError: missing files, full disk, ...
        print(f"piston {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"piston {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
