"""Studies over a grid of conditions: ``piston sweep compare``, on Ray or serially.

A study is a grid: every combination of the swept axes (:data:`AXES`: photon flux, scenario,
disturbance scale, frame rate, sensor errors) is one *cell*, and each cell runs every controller on the same
``episodes`` seeded episodes (seeds ``seed, seed + 1, ...`` in every cell: common random numbers
across controllers and across cells, as ``piston compare`` keeps them across controllers). A cell
gives one row per controller (:data:`ROW_KEYS`): the cell's coordinates, the pooled residual RMS and
steady-state RMS of ``piston compare``, and the per-episode values with their mean and standard
error.

Where it runs (:func:`run_sweep`): ``backend="ray"`` runs each controller of each cell as a Ray
task, on a local Ray instance sized to the machine (``ray.init(num_cpus=os.cpu_count())``) or on an
existing cluster (``address="auto"`` or ``"ray://host:10001"``); ``backend="serial"`` runs the cells
one after the other in this process. A row depends on nothing but its cell and controller, so both
give the same rows (tested). All the Ray code is in :func:`ray_map`; the tasks call
:func:`run_cell`, which calls the same controllers and evaluation as ``piston compare``. Every worker
process loads the sensor once (the shipped one, or ``sensor`` at the same path on every node of a
cluster; a policy file likewise).

Output (:func:`write_outputs`): ``sweep.json`` (the settings and the rows) and ``sweep.csv`` (the
rows, the per-episode values joined by ``;``), rewritten atomically as each cell finishes, so a
killed sweep loses at most the cells in flight; with ``resume`` the cells already in the output are
not run again (their settings must match).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import phasing_env
from odnn.checks import require_int
from odnn.io import atomic_write_text

from .evaluation import metrics, rollouts
from .registry import builder, entry

#: The swept axes, in the order of a cell's coordinates.
AXES = ("scenario", "flux", "scale", "frame_rate", "sensor_errors")
#: Columns of a row.
ROW_KEYS = ("scenario", "flux", "scale", "frame_rate", "sensor_errors", "controller", "episodes", "seed",
            "residual_rms_waves", "steady_rms_waves", "episode_mean_rms_waves", "episode_stderr_rms_waves",
            "loss_of_lock_events", "fringe_jumps", "saturated_frames", "episode_rms_waves", "episode_steady_rms_waves",
            "seconds")
#: Format of ``sweep.json``.
FORMAT = "piston-sweep/1"


@dataclass(frozen=True)
class Cell:
    """One point of the grid.

    Attributes:
        scenario: A preset name (or ``randomised``).
        flux: Photons per frame entering the network.
        scale: Factor on every size of the disturbance (:meth:`~phasing_env.DisturbanceConfig.scaled`).
        frame_rate: Loop rate, hertz.
        sensor_errors: The true sensor's errors, a JSON object of
            :class:`~phasing_env.sensor_errors.SensorErrors` fields (``""``: the design's sensor);
            the controllers keep the design's calibration.
    """

    scenario: str
    flux: float
    scale: float
    frame_rate: float
    sensor_errors: str = ""

    @property
    def key(self) -> tuple[str, float, float, float, str]:
        """The cell's coordinates."""
        return (self.scenario, self.flux, self.scale, self.frame_rate, self.sensor_errors)


def _values(name: str, values: Sequence[Any], kind: type, positive: bool = False) -> tuple[Any, ...]:
    out = tuple(values)
    if not out:
        raise ValueError(f"{name} is empty: give at least one value")
    if len(set(out)) != len(out):
        repeated = sorted({v for v in out if out.count(v) > 1})
        raise ValueError(f"{name} names {repeated} more than once; list each value once")
    for v in out:
        if kind is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
                raise ValueError(f"{name} must hold finite numbers > 0, got {v!r}")
        elif not isinstance(v, kind):
            raise TypeError(f"{name} must hold {kind.__name__} values, got {v!r}")
    return tuple(float(v) for v in out) if kind is float else out


@dataclass(frozen=True)
class SweepConfig:
    """A study: the grid, the controllers and the episodes of each cell.

    Attributes:
        controllers: Names for :func:`agents.make`.
        scenarios: Preset names (or ``randomised``).
        flux: Photons per frame.
        scale: Factors on the disturbance's sizes.
        frame_rate: Loop rates, hertz.
        sensor_errors: True sensors, each a JSON object of
            :class:`~phasing_env.sensor_errors.SensorErrors` fields (``""``: the design's sensor).
        episodes: Seeded episodes per cell and controller.
        seed: Seed of the first episode of every cell.
        sensor: Sensor file or shipped name (None: the shipped default).
        policy: Policy file of a learned controller (None: the shipped policy).
        aberration_pool_size: Calibrated aberration realisations of every environment (None: the
            environment's default, 8; each worker calibrates them once).
    """

    controllers: tuple[str, ...]
    scenarios: tuple[str, ...] = ("drift",)
    flux: tuple[float, ...] = (1e5,)
    scale: tuple[float, ...] = (1.0,)
    frame_rate: tuple[float, ...] = (1000.0,)
    sensor_errors: tuple[str, ...] = ("",)
    episodes: int = 8
    seed: int = 0
    sensor: str | None = None
    policy: str | None = None
    aberration_pool_size: int | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "controllers", _values("controllers", self.controllers, str))
        for name in self.controllers:
            entry(name)  # unknown: ValueError naming the registered ones
        if self.policy is not None and not any(entry(c).learned for c in self.controllers):
            raise ValueError(f"policy {self.policy} is only read by a trained controller, which controllers "
                             f"{list(self.controllers)} leave out; add one or drop the policy")
        put(self, "scenarios", _values("scenarios", self.scenarios, str))
        for s in self.scenarios:
            phasing_env.resolve_scenario(s)
        put(self, "flux", _values("flux", self.flux, float, positive=True))
        put(self, "scale", _values("scale", self.scale, float, positive=True))
        put(self, "frame_rate", _values("frame_rate", self.frame_rate, float, positive=True))
        put(self, "sensor_errors", _values("sensor_errors", tuple(_errors_json(e) for e in self.sensor_errors), str))
        require_int("episodes", self.episodes, 1, 100_000, "pass the episodes per cell, e.g. 8")
        require_int("seed", self.seed, 0, 2**62, "pass a non-negative seed")
        if self.aberration_pool_size is not None:
            require_int("aberration_pool_size", self.aberration_pool_size, 0, 100_000,
                        "pass the calibrated realisations (0: fresh every reset)")

    def cells(self) -> list[Cell]:
        """Every cell of the grid, in the order of :data:`AXES`."""
        return [Cell(*c) for c in itertools.product(self.scenarios, self.flux, self.scale, self.frame_rate,
                                                     self.sensor_errors)]

    @property
    def swept(self) -> tuple[str, ...]:
        """The axes with more than one value."""
        return tuple(a for a in AXES if len(getattr(self, "scenarios" if a == "scenario" else a)) > 1)

    def settings(self) -> dict[str, Any]:
        """What decides a cell's rows beside its coordinates (compared on ``resume``)."""
        return {"episodes": self.episodes, "seed": self.seed, "sensor": self.sensor, "policy": self.policy,
                "aberration_pool_size": self.aberration_pool_size}

    def to_dict(self) -> dict[str, Any]:
        """Plain values for JSON."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _errors_json(text: Any) -> str:
    """A sensor-errors coordinate in one canonical form (sorted keys; ``""`` for none), checked."""
    from phasing_env.sensor_errors import SensorErrors

    if not isinstance(text, str):
        raise TypeError(f"sensor_errors entries must be JSON strings, got {text!r}")
    if not text.strip():
        return ""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"sensor_errors entry {text!r} is not JSON ({exc.msg}); pass an object of SensorErrors "
                         "fields, e.g. '{\"gap_errors_m\": [0.00125, 0.00125, 0]}'") from None
    if not isinstance(value, dict):
        raise ValueError(f"sensor_errors entry {text!r} is not a JSON object of SensorErrors fields")
    try:
        SensorErrors.coerce(value)
    except TypeError as exc:
        raise ValueError(str(exc)) from None
    return json.dumps(value, sort_keys=True)


def run_cell(cell: Cell, config: SweepConfig, controllers: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """The rows of one cell: every controller (or those of ``controllers``) on the cell's
    ``episodes`` seeded episodes (a controller's row does not depend on the others)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one task per core
    try:
        return _cell_rows(cell, config, config.controllers if controllers is None else controllers)
    finally:
        torch.set_num_threads(threads)


def _cell_rows(cell: Cell, config: SweepConfig, controllers: Sequence[str]) -> list[dict[str, Any]]:
    scenario = phasing_env.resolve_scenario(cell.scenario).scaled(cell.scale)
    pool = {} if config.aberration_pool_size is None else {"aberration_pool_size": config.aberration_pool_size}
    if cell.sensor_errors:
        from phasing_env.sensor_errors import SensorErrors

        pool["sensor_errors"] = SensorErrors.coerce(json.loads(cell.sensor_errors))
    env = gym.make(phasing_env.ENV_ID, scenario=scenario, photon_flux=cell.flux, frame_rate_hz=cell.frame_rate,
                   sensor=config.sensor, **pool)
    rows = []
    for name in controllers:
        start = time.perf_counter()
        controller = builder(name, config.policy if entry(name).learned else None)(env)
        episodes = rollouts(controller, env, config.episodes, config.seed)
        pooled = metrics(episodes)
        each = [metrics([e]) for e in episodes]
        rms = [m["residual_rms_waves"] for m in each]
        steady = [m["steady_rms_waves"] for m in each]
        rows.append({
            "scenario": cell.scenario, "flux": cell.flux, "scale": cell.scale, "frame_rate": cell.frame_rate,
            "sensor_errors": cell.sensor_errors, "controller": name, "episodes": config.episodes, "seed": config.seed,
            "residual_rms_waves": pooled["residual_rms_waves"], "steady_rms_waves": pooled["steady_rms_waves"],
            "episode_mean_rms_waves": float(np.mean(rms)),
            "episode_stderr_rms_waves": float(np.std(rms, ddof=1) / math.sqrt(len(rms))) if len(rms) > 1 else None,
            "loss_of_lock_events": pooled["loss_of_lock_events"], "fringe_jumps": pooled["fringe_jumps"],
            "saturated_frames": pooled["saturated_frames"],
            "episode_rms_waves": rms, "episode_steady_rms_waves": steady,
            "seconds": round(time.perf_counter() - start, 3),
        })
    env.close()
    return rows


@dataclass
class SweepResult:
    """What :func:`run_sweep` produced.

    Attributes:
        rows: One per cell and controller (:data:`ROW_KEYS`), in grid order.
        ran: Cells computed by this call (the others came from the output being resumed).
        seconds: Wall time of this call.
        backend: ``ray`` or ``serial``.
    """

    rows: list[dict[str, Any]]
    ran: int
    seconds: float
    backend: str


def _cell_key(row: dict[str, Any]) -> tuple[str, float, float, float, str]:
    return (row["scenario"], float(row["flux"]), float(row["scale"]), float(row["frame_rate"]),
            row.get("sensor_errors", ""))  # rows written before the axis existed: the design's sensor


def read_done(out: Path, config: SweepConfig) -> tuple[dict[tuple, list[dict[str, Any]]], str]:
    """The finished cells of an earlier run in ``out`` (for ``resume``), ``{cell key: rows}``, and
    the command recorded there.

    Raises:
        ValueError: The output is not a sweep's or was made with other settings.
    """
    path = out / "sweep.json"
    if not path.is_file():
        return {}, ""
    doc = json.loads(path.read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"{path} is not a sweep's output (format {doc.get('format')!r}); pass another --out")
    old = doc["settings"]
    if {k: old.get(k) for k in config.settings()} != config.settings():
        raise ValueError(f"{path} was made with {({k: old.get(k) for k in config.settings()})}, not "
                         f"{config.settings()}; resume with the same episodes, seed, sensor, policy and aberration "
                         "pool, or pass another --out")
    done: dict[tuple, list[dict[str, Any]]] = {}
    for row in doc["rows"]:
        done.setdefault(_cell_key(row), []).append(row)
    # a cell counts as done when every controller asked for now has its row
    finished = {k: rows for k, rows in done.items() if {r["controller"] for r in rows} >= set(config.controllers)}
    return finished, doc.get("command", "")


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(ROW_KEYS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        r = {"sensor_errors": ""} | r  # rows written before the axis existed: the design's sensor
        w.writerow({k: ";".join("" if v is None else repr(v) for v in r[k]) if isinstance(r[k], list)
                    else ("" if r[k] is None else r[k]) for k in ROW_KEYS})
    return buf.getvalue()


def write_outputs(out: Path, config: SweepConfig, rows: list[dict[str, Any]], command: str = "") -> None:
    """``sweep.json`` and ``sweep.csv`` of ``rows``, atomically."""
    doc = {"format": FORMAT, "command": command, "settings": config.settings(), "config": config.to_dict(),
           "rows": rows}
    atomic_write_text(out / "sweep.json", json.dumps(doc, indent=1))
    atomic_write_text(out / "sweep.csv", _csv_text(rows))


def check_backend(backend: str, address: str | None) -> None:
    """Refuse an unknown backend, an address without Ray, and (:func:`check_address`) an unreachable
    cluster: what both sweeps check before anything is written or started."""
    if backend not in ("ray", "serial"):
        raise ValueError(f"backend = {backend!r} is not supported: allowed 'ray' or 'serial'")
    if address is not None and backend != "ray":
        raise ValueError("address is for the Ray backend; drop it or use backend='ray'")
    if address is not None:
        check_address(address)


def check_address(address: str) -> None:
    """Raise ``ConnectionError`` at once when nothing listens at a ``ray://host:port`` or
    ``host:port`` address (Ray itself retries for tens of seconds); ``auto`` is left to Ray."""
    import socket

    if address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"address must be auto, ray://host:port or host:port, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=3).close()
    except OSError as exc:
        raise ConnectionError(f"Ray cluster at {address!r} is unreachable ({exc}); start it, pass another address, "
                              "or run without one (a local instance)") from None


def ray_map(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], address: str | None, num_cpus: int | None,
            done: Callable[[int, Any], None]) -> None:
    """Run ``fn(*calls[i])`` for every ``i`` as a Ray task of one CPU, calling ``done(i, result)`` in this
    process as each finishes: the package's only Ray code (``piston sweep compare`` and ``piston sweep
    sensors`` both run through it). A local instance (``num_cpus``, default all of this machine's) is
    started and stopped here unless Ray is already running or ``address`` names a cluster."""
    import ray

    started = not ray.is_initialized()
    if started:
        try:
            if address is None:
                ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False,
                         configure_logging=False)
            else:
                ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConnectionError(f"Ray cluster at {address!r} is unreachable ({str(exc).splitlines()[0]}); start "
                                  "it, pass another --address, or run without one (a local instance)") from None
    try:
        task = ray.remote(num_cpus=1)(fn)
        pending = {task.remote(*args): i for i, args in enumerate(calls)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            done(pending.pop(ready[0]), ray.get(ready[0]))
    finally:
        if started:
            ray.shutdown()


def _ray_cells(cells: list[Cell], config: SweepConfig, address: str | None, num_cpus: int | None,
               done: Callable[[Cell, list[dict[str, Any]]], None]) -> None:
    """Run ``cells`` on Ray (:func:`ray_map`), calling ``done`` as each finishes. A task is one
    controller of one cell (the cells' costs differ by controller; finer tasks keep the workers
    busy to the end); a cell is done when all its controllers are."""
    calls = [(cell, config, [name]) for cell in cells for name in config.controllers]
    parts: dict[tuple, dict[str, dict[str, Any]]] = {}

    def finished(i: int, rows: list[dict[str, Any]]) -> None:
        cell, _, (name,) = calls[i]
        got = parts.setdefault(cell.key, {})
        got[name] = rows[0]
        if len(got) == len(config.controllers):
            done(cell, [got[n] for n in config.controllers])

    ray_map(run_cell, calls, address, num_cpus, finished)


def run_sweep(config: SweepConfig, out: str | os.PathLike[str] | None = None, backend: str = "ray",
              address: str | None = None, num_cpus: int | None = None, resume: bool = False, command: str = "",
              log: Callable[[str], None] | None = None) -> SweepResult:
    """Run the cells of ``config`` and return (and, with ``out``, write) the rows.

    Args:
        config: The study.
        out: Directory of ``sweep.json`` and ``sweep.csv`` (None: write nothing).
        backend: ``ray`` (each cell a Ray task) or ``serial`` (this process): the same rows.
        address: An existing Ray cluster (``auto``, ``ray://host:port``); None starts a local instance.
        num_cpus: CPUs of a local instance (None: all of this machine's).
        resume: Skip the cells already in ``out`` (a cell missing one of ``controllers`` runs again;
            rows of cells outside this grid stay in the output, after the grid's).
        command: The command line recorded in ``sweep.json``.
        log: Called with a line per finished cell (default: nothing).
    """
    check_backend(backend, address)  # before anything is written or started
    out = Path(out) if out is not None else None
    if resume and out is None:
        raise ValueError("resume needs the output directory of the sweep to resume")
    start = time.perf_counter()
    cells = config.cells()
    finished, earlier = read_done(out, config) if (resume and out is not None) else ({}, "")
    if finished:  # the recorded command stays, with this one after it when it adds cells
        command = earlier if len(finished) == len(cells) else f"{earlier} && {command}"
    todo = [c for c in cells if c.key not in finished]
    order = {c.key: i for i, c in enumerate(cells)}

    def rows_now() -> list[dict[str, Any]]:
        return [r for k in sorted(finished, key=lambda k: order.get(k, len(order))) for r in finished[k]
                if r["controller"] in config.controllers]

    def done(cell: Cell, rows: list[dict[str, Any]]) -> None:
        finished[cell.key] = rows
        if out is not None:
            write_outputs(out, config, rows_now(), command)
        if log is not None:
            summary = " ".join(f"{r['controller']}={r['residual_rms_waves']:.4f}" for r in rows)
            log(f"cell {len(finished)}/{len(cells)} {cell.key}: {summary}")

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    if todo:
        if backend == "ray":
            _ray_cells(todo, config, address, num_cpus, done)
        else:
            for cell in todo:
                done(cell, run_cell(cell, config))
    rows = rows_now()
    if out is not None:
        write_outputs(out, config, rows, command)
    return SweepResult(rows, len(todo), time.perf_counter() - start, backend)


def sweep_figure(rows: Iterable[dict[str, Any]], config: SweepConfig) -> Any:
    """Steady-state residual against the first swept axis (flux, scale, frame rate, then scenario),
    per controller, with standard errors over the episodes (one panel per value of the other swept
    axes)."""
    import matplotlib.pyplot as plt

    rows = list(rows)
    swept = sorted(config.swept or ("flux",), key=("flux", "scale", "frame_rate", "scenario", "sensor_errors").index)
    x_axis, others = swept[0], tuple(swept[1:])  # a numeric axis along x when there is one
    groups = sorted({tuple(r[a] for a in others) for r in rows}, key=str)
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 3.8), layout="constrained", squeeze=False)
    for ax, group in zip(axes[0], groups, strict=True):
        for name in config.controllers:
            sel = [r for r in rows if r["controller"] == name and tuple(r[a] for a in others) == group]
            sel.sort(key=lambda r: str(r[x_axis]) if x_axis in ("scenario", "sensor_errors") else r[x_axis])
            xs = [(r[x_axis] or "design") if x_axis == "sensor_errors" else r[x_axis] for r in sel]
            ys = [float(np.mean([v for v in r["episode_steady_rms_waves"] if v is not None] or [math.nan]))
                  for r in sel]
            errs = []
            for r in sel:
                v = [x for x in r["episode_steady_rms_waves"] if x is not None]
                errs.append(float(np.std(v, ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0)
            ax.errorbar(xs, ys, yerr=errs, marker="o", capsize=3, label=name)
        if x_axis in ("flux", "scale", "frame_rate"):
            ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel({"flux": "photons per frame", "scale": "disturbance scale", "frame_rate": "frame rate (Hz)",
                       "scenario": "scenario", "sensor_errors": "true sensor's errors"}[x_axis])
        ax.set_ylabel("steady-state residual RMS (waves)")
        ax.set_title(", ".join(f"{a} {v}" for a, v in zip(others, group, strict=True)) or "")
        ax.legend(fontsize=8)
    return fig


__all__ = ["AXES", "ROW_KEYS", "Cell", "SweepConfig", "SweepResult", "check_address", "check_backend", "ray_map",
           "read_done", "run_cell", "run_sweep", "sweep_figure", "write_outputs"]
