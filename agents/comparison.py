"""The comparison harness behind ``piston compare``: controllers x scenarios x seeded episodes.

Every controller meets the same episodes (seeds ``seed .. seed + episodes - 1`` of one environment
per scenario), so the table compares controllers on identical disturbances and noise. The JSON
written by :func:`write_json` is ``{"results": {controller: {scenario: {metric: value}}},
"settings": {...}}`` with the metrics of :data:`agents.evaluation.METRIC_KEYS`.

The true sensor of every environment may carry hardware errors (``sensor_errors``, a
:class:`~phasing_env.sensor_errors.SensorErrors`); the controllers then read the design's
calibration, or, with ``calibration="in-situ"``, a response measured on the bench by
:func:`agents.calibrate` before the runs (one scan for the whole comparison, seeded
``seed + CALIBRATION_SEED_OFFSET``, so a rerun measures the same response).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

import phasing_env
from odnn.checks import MAX_SEED, out_of_range, require_int
from phasing_env.disturbances import ImageMotionConfig
from phasing_env.sensor_errors import SensorErrors

from .calibration import SCAN_FRAMES, SCAN_WAVES, InSituCalibration, calibrate
from .evaluation import METRIC_KEYS, Episode, metrics, rollouts
from .policy import policy_path
from .registry import CONTROLLER_NAMES, builder, check_arguments, entry

#: Episodes per controller and scenario of a plain ``piston compare`` (about 57 s on two cores, with two workers).
DEFAULT_EPISODES = 8
#: How the controllers get the sensor's response: the design's, or measured on the bench (:func:`agents.calibrate`).
CALIBRATIONS = ("design", "in-situ")
#: The in-situ scan's episode is seeded ``seed + CALIBRATION_SEED_OFFSET`` (modulo 2**63): far from
#: the episodes' seeds ``seed, seed + 1, ...``, so the scan meets none of their noise draws.
CALIBRATION_SEED_OFFSET = 1_000_003


@dataclass
class CompareResult:
    """Results of :func:`compare`.

    Attributes:
        results: ``{controller: {scenario: metrics}}``.
        traces: ``{controller: {scenario: first episode}}`` when traces were kept.
        settings: Episodes, seed, flux, sensor, sensor errors, calibration, aberration pool,
            policy, wavelength.
        seconds: Wall time of the comparison.
    """

    results: dict[str, dict[str, dict[str, Any]]]
    traces: dict[str, dict[str, Episode]] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    def to_json(self) -> dict:
        """The JSON document of ``--json``."""
        return {"results": self.results, "settings": self.settings}


def available_cpus() -> int:
    """CPUs this process may run on (its affinity where the system reports one, else the machine's count):
    the command line's default ``workers``."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this system (macOS, Windows)
        return os.cpu_count() or 1


@dataclass(frozen=True)
class _Plan:
    """What every cell of a comparison shares (picklable: worker processes get a copy)."""

    env_kwargs: dict[str, Any]
    configs: dict[str, Any]  # scenario name -> its DisturbanceConfig
    policy: str | os.PathLike[str] | None
    extra: dict[str, Any]  # arguments every controller gets (the in-situ calibration)
    options: dict[str, dict[str, Any]]  # per controller
    episodes: int
    seed: int
    keep_traces: bool


class _CellRunner:
    """Runs cells (one controller on one scenario's seeded episodes), keeping one environment per
    scenario and one prepared controller factory per name, as a plain comparison does."""

    def __init__(self, plan: _Plan) -> None:
        self.plan = plan
        self._envs: dict[str, gym.Env] = {}
        self._factories: dict[str, Any] = {}

    def env(self, scenario: str) -> gym.Env:
        if scenario not in self._envs:
            self._envs[scenario] = gym.make(phasing_env.ENV_ID, scenario=self.plan.configs[scenario],
                                            **self.plan.env_kwargs)
        return self._envs[scenario]

    def run(self, scenario: str, name: str, recorder: Any = None, image_every: int = 0
            ) -> tuple[dict[str, Any], Episode | None]:
        p = self.plan
        if name not in self._factories:
            self._factories[name] = builder(name, p.policy if entry(name).learned else None, **p.extra,
                                            **p.options.get(name, {}))
        env = self.env(scenario)
        controller = self._factories[name](env)
        eps = rollouts(controller, env, p.episodes, p.seed)
        if recorder is not None:
            recorder.record(f"{name}/{scenario}", controller, env, p.seed, image_every=image_every)
        return metrics(eps), (eps[0] if p.keep_traces else None)

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


_WORKER_RUNNER: _CellRunner | None = None


def _start_worker(plan: _Plan) -> None:
    """Initialiser of a worker process: one torch thread (the workers share the cores), its runner."""
    global _WORKER_RUNNER
    import torch

    torch.set_num_threads(1)
    _WORKER_RUNNER = _CellRunner(plan)


def _worker_cell(scenario: str, name: str) -> tuple[dict[str, Any], Episode | None]:
    assert _WORKER_RUNNER is not None, "a worker runs cells only after _start_worker"
    return _WORKER_RUNNER.run(scenario, name)


def _run_in_processes(plan: _Plan, cells: list[tuple[str, str]], workers: int, runner: _CellRunner,
                      finished: Callable[[tuple[str, str], tuple[dict[str, Any], Episode | None]], None]) -> None:
    """Run ``cells`` (at least two) on ``workers`` (at least two) processes: this one (with ``runner``) and
    ``workers - 1`` spawned ones.

    Every process takes the next cell of one shared queue when it is free, so this process, whose
    imports and controllers are ready, starts at once while the spawned ones import. Each spawned
    process is fed by a thread of this one that submits a cell and waits for it; ``finished(cell,
    result)`` is called here, in this thread. This process runs its cells on one torch thread, as the
    spawned ones do (the processes share the cores). A cell that fails stops the cells not started.
    """
    import multiprocessing
    import queue
    import threading
    from collections import deque
    from concurrent.futures import ProcessPoolExecutor

    import torch

    pending = deque(cells)
    lock = threading.Lock()
    outcomes: queue.SimpleQueue = queue.SimpleQueue()  # (cell, result, exception)

    def take() -> tuple[str, str] | None:
        with lock:
            return pending.popleft() if pending else None

    def stop() -> None:
        with lock:
            pending.clear()

    spawned = min(workers - 1, len(cells) - 1)  # >= 1: compare runs one worker or one cell here
    pool = ProcessPoolExecutor(max_workers=spawned, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_start_worker, initargs=(plan,))

    def feed(cell: tuple[str, str] | None) -> None:  # one spawned process's cells, one at a time
        while cell is not None:
            try:
                outcomes.put((cell, pool.submit(_worker_cell, *cell).result(), None))
            except BaseException as error:  # reported (and raised) by the main thread
                stop()
                outcomes.put((cell, None, error))
                return
            cell = take()

    def drain() -> None:  # the spawned processes' results so far, here
        while True:
            try:
                cell, result, error = outcomes.get_nowait()
            except queue.Empty:
                return
            if error is not None:
                raise error
            finished(cell, result)

    # Each feeder holds its first cell before this process takes any, so every spawned process works.
    feeders = [threading.Thread(target=feed, args=(take(),), daemon=True) for _ in range(spawned)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for feeder in feeders:
            feeder.start()
        while (cell := take()) is not None:
            finished(cell, runner.run(*cell))
            drain()
        for feeder in feeders:
            while feeder.is_alive():
                feeder.join(timeout=0.1)
                drain()
        drain()
    except BaseException:
        stop()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        torch.set_num_threads(threads)
    pool.shutdown()


def compare(
    controllers: Sequence[str] = CONTROLLER_NAMES,
    scenarios: Sequence[str] = tuple(phasing_env.PRESETS),
    episodes: int = DEFAULT_EPISODES,
    seed: int = 0,
    photon_flux: float | None = None,
    sensor: str | os.PathLike[str] | None = None,
    policy: str | os.PathLike[str] | None = None,
    rerun_path: str | os.PathLike[str] | None = None,
    rerun_image_every: int = 250,
    keep_traces: bool = False,
    progress: bool = False,
    sensor_errors: SensorErrors | Mapping[str, Any] | None = None,
    calibration: str = "design",
    aberration_pool_size: int | None = None,
    frame_rate_hz: float | None = None,
    photon_rate_per_s: float | None = None,
    image_motion: ImageMotionConfig | Mapping[str, Any] | None = None,
    flux_split: float | None = None,
    controller_options: Mapping[str, Mapping[str, Any]] | None = None,
    workers: int = 1,
) -> CompareResult:
    """Evaluate every controller on every scenario.

    Args:
        controllers: Names for :func:`agents.make`.
        scenarios: Preset names.
        episodes: Episodes per controller and scenario.
        seed: Seed of the first episode.
        photon_flux: Photons per frame (None: the environment's default).
        sensor: Sensor file (None: the shipped sensor).
        policy: Policy file for ``ppo`` (None: the shipped policy).
        rerun_path: Write a rerun recording of every run's first episode to this ``.rrd``.
        rerun_image_every: Output-plane image every K steps in the recording (0: never).
        keep_traces: Keep the first episode of every run (for :func:`write_plot`).
        progress: Print a line per run to stderr.
        sensor_errors: The true sensor of every environment
            (:class:`~phasing_env.sensor_errors.SensorErrors` or a dict of its fields; None: the
            design's sensor).
        calibration: ``"design"``: the controllers read the design's calibration (a sensor with
            errors is then miscalibrated); ``"in-situ"``: before the runs, :func:`agents.calibrate`
            scans an environment of the same configuration (the default scan, on the static
            scenario, seeded ``seed + CALIBRATION_SEED_OFFSET``) and every controller is built
            with that ``calibration=``. The scan's response belongs to one aberration realisation
            (and one draw of ranged sensor errors); ``aberration_pool_size=1`` is a bench with
            fixed aberrations, where it is exact.
        aberration_pool_size: Aberration realisations the episodes draw from (None: the
            environment's default, 8; 1: fixed aberrations; 0: a fresh one at every reset).
        frame_rate_hz: Loop rate (None: the environment's 1 kHz); episodes stay 1000 frames.
        photon_rate_per_s: Photons per second instead of ``photon_flux`` per frame, so that a
            faster loop gets fewer photons per frame.
        image_motion: Image motion added to every scenario (and to the in-situ scan)
            (:class:`~phasing_env.disturbances.ImageMotionConfig` or a dict of its fields; None: still
            images).
        flux_split: For a two-wavelength sensor, the design band's share of the light (None: half).
        controller_options: ``{controller: {argument: value}}``, arguments of the named controllers'
            classes (e.g. ``{"integrator": {"readout": "fit"}}``); recorded in the settings.
        workers: Processes that run the cells (one controller on one scenario each): 1 runs them here;
            more run them here and in ``workers - 1`` spawned processes (``spawn``: a script that calls
            this needs the usual ``if __name__ == "__main__":`` guard), each on one torch thread. The results are the
            same either way except the measured compute times (``tests/agents/test_compare_cli.py``);
            ``rerun_path`` needs ``workers=1`` (the recording is written by this process).
    """
    import sys

    for name in controllers:
        entry(name)  # unknown names: ValueError listing the registered ones
    options = {name: dict(kw) for name, kw in (controller_options or {}).items()}
    for name, kw in options.items():
        if name not in controllers:
            raise ValueError(f"controller_options names {name!r}, which is not among the controllers "
                             f"{list(controllers)}; add it or drop its options")
        check_arguments(name, kw)
    configs = {s: phasing_env.resolve_scenario(s) for s in scenarios}
    if image_motion is not None:
        motion = image_motion if isinstance(image_motion, ImageMotionConfig) else ImageMotionConfig(**image_motion)
        configs = {s: dataclasses.replace(c, image_motion=motion) for s, c in configs.items()}
    if calibration not in CALIBRATIONS:
        raise out_of_range("calibration", calibration, f"one of {list(CALIBRATIONS)}",
                           "pass 'design' (the design's response) or 'in-situ' (measured by agents.calibrate)")
    workers = require_int("workers", workers, 1, 4096, "pass the number of worker processes (1: this process)")
    if rerun_path is not None and workers > 1:
        raise ValueError(f"rerun_path needs workers=1, got workers={workers}: the recording is written by this "
                         "process; drop rerun_path or run with one worker")
    errors = SensorErrors.coerce(sensor_errors)
    start = time.perf_counter()
    env_kwargs: dict[str, Any] = {"sensor": None if sensor is None else str(sensor)}
    if photon_flux is not None:
        env_kwargs["photon_flux"] = float(photon_flux)
    if errors is not None:
        env_kwargs["sensor_errors"] = errors
    if aberration_pool_size is not None:
        env_kwargs["aberration_pool_size"] = aberration_pool_size  # checked by the environment's EnvConfig
    if frame_rate_hz is not None:
        env_kwargs["frame_rate_hz"] = float(frame_rate_hz)
    if photon_rate_per_s is not None:
        env_kwargs["photon_rate_per_s"] = float(photon_rate_per_s)
    if flux_split is not None:
        env_kwargs["flux_split"] = float(flux_split)  # checked by the environment's EnvConfig
    measured: InSituCalibration | None = None
    calibration_seed = None
    if calibration == "in-situ":
        # One bench, one scan: the scenario is a reset option of the scan (static), so the
        # response is the same for every scenario's environment.
        calibration_seed = (int(seed) + CALIBRATION_SEED_OFFSET) % (MAX_SEED + 1)
        quiet = phasing_env.resolve_scenario("static")
        if image_motion is not None:
            quiet = dataclasses.replace(quiet, image_motion=motion)
        scan_env = gym.make(phasing_env.ENV_ID, scenario=quiet, **env_kwargs)
        measured = calibrate(scan_env, SCAN_WAVES, SCAN_FRAMES, seed=calibration_seed, scenario=quiet)
        scan_env.close()
    extra = {} if measured is None else {"calibration": measured}
    plan = _Plan(env_kwargs, {s: configs[s] for s in scenarios}, policy, extra, options, int(episodes), int(seed),
                 keep_traces)
    cells = [(scenario, name) for scenario in scenarios for name in controllers]
    results: dict[str, dict[str, dict[str, Any]]] = {c: {} for c in controllers}
    traces: dict[str, dict[str, Episode]] = {c: {} for c in controllers}
    done: dict[tuple[str, str], tuple[dict[str, Any], Episode | None]] = {}

    def finished(cell: tuple[str, str], out: tuple[dict[str, Any], Episode | None]) -> None:
        done[cell] = out
        if progress:
            scenario, name = cell
            print(f"  {name:<11} {scenario:<11} residual RMS {out[0]['residual_rms_waves']:.4f} waves "
                  f"({time.perf_counter() - start:.0f} s)", file=sys.stderr)

    runner = _CellRunner(plan)
    recorder = None
    try:
        if workers == 1 or len(cells) == 1:  # one cell: nothing to share, no process to spawn
            if rerun_path is not None:
                from .rerun_logger import RerunRecorder

                recorder = RerunRecorder(path=rerun_path, runs=[f"{c}/{s}" for c in controllers for s in scenarios])
            for cell in cells:
                finished(cell, runner.run(*cell, recorder=recorder, image_every=rerun_image_every))
        else:
            _run_in_processes(plan, cells, workers, runner, finished)
        env = runner.env(scenarios[-1])  # what reached the environments, for the settings
        wavelength, flux, config = env.unwrapped.wavelength_m, env.unwrapped.photon_flux, env.unwrapped.config
        bands = [b.wavelength_m for b in env.unwrapped.plant.bands]
    finally:
        runner.close()
        if recorder is not None:
            recorder.close()
    for scenario, name in cells:
        results[name][scenario], trace = done[(scenario, name)]
        if trace is not None:
            traces[name][scenario] = trace
    settings = {
        "episodes": int(episodes), "seed": int(seed), "photon_flux": flux, "wavelength_m": wavelength,
        "sensor": "shipped" if sensor is None else str(sensor),
        # what reached the environments (their EnvConfig), not what was asked
        "sensor_errors": None if config is None or config.sensor_errors is None else config.sensor_errors.as_dict(),
        "calibration": calibration,
        "calibration_scan": None if measured is None else {
            "seed": calibration_seed, "scan_waves": measured.scan_waves, "frames": measured.frames,
            "scenario": "static", "piston_zero_waves": measured.piston_zero_waves},
        "aberration_rms_waves": None if config is None else config.aberration_rms_waves,
        "aberration_pool_size": None if config is None else config.aberration_pool_size,
        "frame_rate_hz": None if config is None else config.frame_rate_hz,
        "photon_rate_per_s": None if config is None else config.photon_rate_per_s,
        "bands_m": bands,
        "flux_split": None if config is None else config.flux_split,
        "image_motion": None if image_motion is None else dataclasses.asdict(motion),
        "policy": str(policy_path(policy)) if any(entry(c).learned for c in controllers) else None,
        "controller_options": options or None,
        "workers": workers,
        "lock_threshold_waves": 0.05, "loss_of_lock_threshold_waves": 0.5,
    }
    return CompareResult(results, traces if keep_traces else {}, settings, time.perf_counter() - start)


def format_table(result: CompareResult) -> str:
    """The results as a plain-text table, one block per scenario."""
    header = (f"{'controller':<11} {'RMS waves':>10} {'RMS nm':>8} {'steady':>8} {'Strehl':>7} {'acq ms':>7} "
              f"{'locked':>7} {'jumps':>5} {'on 0':>5} {'LoL':>4} {'sat':>5} {'stroke':>6} {'us/step':>8}")
    lines = []
    scenarios = list(next(iter(result.results.values())).keys()) if result.results else []
    for scenario in scenarios:
        lines.append(f"scenario {scenario}")
        lines.append(header)
        for name, per in result.results.items():
            m = per[scenario]
            steady = "-" if m["steady_rms_waves"] is None else f"{m['steady_rms_waves']:.4f}"
            lines.append(f"{name:<11} {m['residual_rms_waves']:>10.4f} {m['residual_rms_nm']:>8.2f} {steady:>8} "
                         f"{m['strehl_mean']:>7.4f} {m['acquisition_s'] * 1e3:>7.1f} "
                         f"{m['locked_fraction']:>7.3f} {m['fringe_jumps']:>5d} {m['order_zero_fraction']:>5.3f} "
                         f"{m['loss_of_lock_events']:>4d} "
                         f"{m['saturated_frames']:>5d} {m['stroke_limited_frames']:>6d} "
                         f"{m['compute_us_per_step']:>8.1f}")
        lines.append("")
    s = result.settings
    bench = "" if not s.get("sensor_errors") else ", with sensor errors"
    lines.append(f"{s.get('episodes')} episodes per cell from seed {s.get('seed')}, photon flux "
                 f"{s.get('photon_flux'):.3g}/frame, sensor {s.get('sensor')}{bench}, "
                 f"{s.get('calibration', 'design')} calibration; {result.seconds:.0f} s")
    return "\n".join(lines)


def write_json(result: CompareResult, path: str | os.PathLike[str], command: str | None = None) -> None:
    """Write the results atomically as JSON."""
    from odnn.io import atomic_write_text

    doc = result.to_json()
    if command is not None:
        doc["settings"] = {**doc["settings"], "command": command}
    atomic_write_text(path, json.dumps(doc, indent=2))


def write_plot(result: CompareResult, path: str | os.PathLike[str]) -> None:
    """Write the residual traces and the RMS table (needs ``keep_traces``)."""
    from odnn.plotting import save_figure

    from .plotting import comparison_figure

    if not result.traces:
        raise ValueError("the comparison kept no traces: call compare(..., keep_traces=True)")
    save_figure(comparison_figure(result.results, result.traces), Path(path))


__all__ = ["CALIBRATIONS", "CALIBRATION_SEED_OFFSET", "DEFAULT_EPISODES", "METRIC_KEYS", "CompareResult",
           "available_cpus", "compare", "format_table", "write_json", "write_plot"]
