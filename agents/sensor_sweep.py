"""Sensor design studies: ``piston sweep sensors --grid FILE``, on Ray or serially.

A grid file (TOML, or YAML with ``.yaml`` / ``.yml``) names the ``piston train-odnn`` flags that every
design shares and the ones it sweeps::

    [base]                       # flags of every design (names as on the command line, - or _)
    grid = 64
    epochs = 2
    pixels = "square"
    subpixels = 1

    [grid]                       # each a list of values; the designs are every combination
    efficiency_weight = [0.1, 0.3]
    shift_neurons = [0.0, 1.5]

    [evaluate]                   # optional: the evaluation of every design
    samples = 1000
    aberrated_samples = 400
    seed = 11

Every design is one ``piston train-odnn`` run (the same command line, the same function) into
``OUT/designs/NAME/sensor.pt`` with its checkpoint beside it, then one evaluation with physical pixels
(square, m = 2, where the model is converged) on fresh pistons: clean, with 0.05 waves of aberration,
layer 2 shifted one neuron across the baseline and all gaps 1.25 mm long (each with the plain argmax and
with the photodiode gains calibrated in place), light on the regions, modulation, crb_ratio and the
training time. A design whose sensor file exists is not trained again and one whose checkpoint
exists resumes from it (``--resume`` of ``train-odnn``), so a killed study loses at most the epochs in
flight. Every design is checked against ``train-odnn``'s own parser before any task starts.

Output: ``designs.json`` (the grid, one row per design, the best design and its command) and
``designs.csv``, rewritten atomically as each design finishes. The best design has the highest mean
of its four plain accuracies (clean, aberrated, shifted, long gaps). On Ray each design is a task of
:func:`agents.sweep.ray_map` (the only Ray code); ``--no-ray`` runs them here, with the same numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import itertools
import json
import os
import re
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from odnn.io import atomic_write_text

#: Format of ``designs.json``.
FORMAT = "piston-sensor-sweep/1"
#: Flags a grid may not set: the study owns where each design is written, what it prints and the device
#: (``piston sweep sensors --device``).
RESERVED = ("out", "checkpoint", "resume", "no_progress", "eval_samples", "eval_aberrated_samples", "device")
#: Columns of a row after the swept values.
METRIC_KEYS = ("accuracy_clean", "accuracy_clean_in_place", "accuracy_aberrated", "accuracy_shift",
               "accuracy_shift_in_place", "accuracy_gaps", "accuracy_gaps_in_place", "light_on_regions",
               "modulation_mean", "crb_ratio", "training_seconds", "score")
#: The misaligned benches of the evaluation (layer 2 one neuron across the baseline; all gaps 1.25 mm long).
SHIFT_BENCH = {"shift_neurons": 1.0, "shift_layer": 1, "shift_axis": "y"}
GAPS_BENCH = {"axial_shift_m": 1.25e-3, "axial_gap": "all"}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _key(name: str) -> str:
    return str(name).replace("-", "_")


def _arguments(values: dict[str, Any]) -> list[str]:
    """Command-line words of ``{flag: value}`` (True: the bare flag; False: nothing; a list: its values)."""
    words: list[str] = []
    for name, value in values.items():
        if value is True:
            words.append(_flag(name))
        elif value is False or value is None:
            continue
        elif isinstance(value, (list, tuple)):
            words += [_flag(name), *(str(v) for v in value)]
        else:
            words += [_flag(name), str(value)]
    return words


@dataclass(frozen=True)
class Design:
    """One training configuration of the grid.

    Attributes:
        name: Directory name under ``designs/`` (the swept values).
        values: The swept flags and their values.
        words: The ``train-odnn`` words of the design, after ``--out`` and ``--checkpoint``.
    """

    name: str
    values: dict[str, Any]
    words: tuple[str, ...]

    def argv(self, out: Path) -> list[str]:
        """The ``piston`` arguments that train this design into ``out / designs / name``."""
        where = out / "designs" / self.name
        return ["train-odnn", "--out", str(where / "sensor.pt"), "--checkpoint", str(where / "sensor.ckpt"),
                "--no-progress", "--eval-samples", "0", "--eval-aberrated-samples", "0", *self.words]

    def command(self, out: Path) -> str:
        """The design's training command as a user would type it."""
        return "piston " + shlex.join(self.argv(out))


@dataclass(frozen=True)
class SensorGrid:
    """A sensor study: shared flags, swept flags and the evaluation.

    Attributes:
        base: ``train-odnn`` flags of every design.
        axes: Swept flags, each with its values (every combination is a design).
        samples: Clean pistons of each evaluation (also the misaligned benches').
        aberrated_samples: Pistons with 0.05 waves of aberration (one realisation per 20).
        seed: Seed of the evaluations' pistons (keep it apart from the training seeds).
        device: ``auto``, ``cpu`` or ``cuda`` for training and evaluation.
    """

    base: dict[str, Any]
    axes: dict[str, tuple[Any, ...]]
    samples: int = 1000
    aberrated_samples: int = 400
    seed: int = 11
    device: str = "auto"
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        from odnn.checks import require_int

        put = object.__setattr__
        put(self, "base", {_key(k): v for k, v in self.base.items()})
        axes = {}
        for name, values in self.axes.items():
            values = tuple(values) if isinstance(values, (list, tuple)) else (values,)
            if not values:
                raise ValueError(f"grid axis {name} is empty: give it at least one value")
            if len({json.dumps(v) for v in values}) != len(values):
                raise ValueError(f"grid axis {name} lists a value more than once; list each value once")
            axes[_key(name)] = values
        if not axes:
            raise ValueError("the grid is empty: give at least one axis under [grid], e.g. "
                             "efficiency_weight = [0.1, 0.3]")
        put(self, "axes", axes)
        for name in set(self.base) | set(axes):
            if name in RESERVED:
                raise ValueError(f"{name} is set by the study for each design; remove it from the grid file")
        both = sorted(set(self.base) & set(axes))
        if both:
            raise ValueError(f"{both} are both in [base] and in [grid]; keep each flag in one of them")
        require_int("samples", self.samples, 10, 10**6, "pass the clean pistons of each evaluation, e.g. 1000")
        require_int("aberrated_samples", self.aberrated_samples, 0, 10**6, "pass 0 or the aberrated pistons")
        require_int("seed", self.seed, 0, 2**62, "pass a non-negative seed")

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], device: str = "auto") -> SensorGrid:
        """Read a grid file (TOML, or YAML for ``.yaml`` / ``.yml``); ``ValueError`` in one line when
        it does not parse or holds something else than ``base``, ``grid`` and ``evaluate``."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"grid file {path} does not exist; write one (see `piston sweep sensors --help`)")
        text = path.read_text()
        try:
            if path.suffix in (".yaml", ".yml"):
                import yaml

                doc = yaml.safe_load(text) or {}
            else:
                doc = tomllib.loads(text)
        except Exception as exc:  # tomllib and yaml raise their own types
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(f"grid file {path} does not parse ({first}); fix its syntax") from None
        if not isinstance(doc, dict):
            raise ValueError(f"grid file {path} must hold tables base, grid and evaluate, got {type(doc).__name__}")
        unknown = sorted(set(doc) - {"base", "grid", "evaluate"})
        if unknown:
            raise ValueError(f"grid file {path} has unknown sections {unknown}; use base, grid and evaluate")
        evaluate = dict(doc.get("evaluate") or {})
        extra = sorted(set(evaluate) - {"samples", "aberrated_samples", "seed"})
        if extra:
            raise ValueError(f"grid file {path}: [evaluate] has unknown keys {extra}; use samples, "
                             "aberrated_samples and seed")
        for section in ("base", "grid"):
            if not isinstance(doc.get(section, {}), dict):
                raise ValueError(f"grid file {path}: [{section}] must be a table of flags")
        return cls(dict(doc.get("base") or {}), dict(doc.get("grid") or {}), device=device, source=str(path),
                   **evaluate)

    def designs(self) -> list[Design]:
        """Every combination of the axes, in file order."""
        names = list(self.axes)
        out = []
        for combo in itertools.product(*(self.axes[n] for n in names)):
            values = dict(zip(names, combo, strict=True))
            label = "_".join(f"{n}={_label(v)}" for n, v in values.items())
            words = _arguments(self.base) + _arguments(values) + ["--device", self.device]
            out.append(Design(label, values, tuple(words)))
        return out

    def check(self, parser: argparse.ArgumentParser, out: Path) -> None:
        """Parse every design's command with ``piston``'s own parser: an unknown flag or a bad value is
        a ``ValueError`` naming the design, before anything runs."""
        for design in self.designs():
            stderr = io.StringIO()
            try:
                with contextlib.redirect_stderr(stderr):
                    parser.parse_args(design.argv(out))
            except SystemExit:
                message = stderr.getvalue().strip().splitlines()[-1] if stderr.getvalue().strip() else "rejected"
                message = re.sub(r"^piston[^:]*: error: ", "", message)
                raise ValueError(f"design {design.name}: train-odnn {message}; fix the grid file") from None

    def settings(self) -> dict[str, Any]:
        """What decides a design's row beside its values (compared on a resumed study)."""
        return {"base": self.base, "samples": self.samples, "aberrated_samples": self.aberrated_samples,
                "seed": self.seed}


def _label(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", text).strip("-") or "x"


def run_design(design: Design, grid: SensorGrid, out: Path) -> dict[str, Any]:
    """Train (or resume, or reuse) one design and evaluate it with physical pixels: its row."""
    import torch

    from odnn.checks import UserError
    from odnn.evaluation import EvalConfig, evaluate
    from odnn.sensor_io import load_sensor, sensor_metadata

    from .cli import build_parser

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one task per core; the same numbers serially and on Ray
    try:
        where = out / "designs" / design.name
        sensor_path, checkpoint = where / "sensor.pt", where / "sensor.ckpt"
        if sensor_path.is_file():  # trained by an earlier run of this study: the same command, or refused
            recorded = sensor_metadata(sensor_path)["training"].get("command", "").removesuffix(" --resume")
            words = shlex.split(recorded)
            if words[len(words) - len(design.words):] != list(design.words) or "train-odnn" not in words:
                raise ValueError(f"design {design.name}: {sensor_path} was trained by `{recorded}`, not by this "
                                 "grid's command; remove it or pass another --out")
        else:
            where.mkdir(parents=True, exist_ok=True)
            argv = design.argv(out) + (["--resume"] if checkpoint.is_file() else [])
            args = build_parser().parse_args(argv)
            args.argv = argv  # recorded in the sensor file, as `piston train-odnn` records it
            try:
                with contextlib.redirect_stdout(io.StringIO()):  # train-odnn's summary line
                    args.func(args)
            except (UserError, ValueError) as exc:  # train-odnn's own checks
                raise ValueError(f"design {design.name}: {exc}") from None
        sensor = load_sensor(sensor_path, pixels="square", subpixels=2)

        def run(**kw: Any) -> dict[str, Any]:
            return evaluate(sensor, EvalConfig(samples=grid.samples, seed=grid.seed, photon_counts=(), **kw)).metrics

        clean, shift, gaps = run(), run(**SHIFT_BENCH), run(**GAPS_BENCH)
        aberrated = (evaluate(sensor, EvalConfig(samples=grid.aberrated_samples, seed=grid.seed + 1, photon_counts=(),
                                                 aberration_waves=0.05, pistons_per_aberration=20)).metrics
                     if grid.aberrated_samples else None)
        plain = [clean["accuracy"], shift["accuracy"], gaps["accuracy"]]
        plain += [aberrated["accuracy"]] if aberrated else []
        row = {"design": design.name, **design.values,
               "accuracy_clean": clean["accuracy"], "accuracy_clean_in_place": clean["accuracy_in_place"],
               "accuracy_aberrated": None if aberrated is None else aberrated["accuracy"],
               "accuracy_shift": shift["accuracy"], "accuracy_shift_in_place": shift["accuracy_in_place"],
               "accuracy_gaps": gaps["accuracy"], "accuracy_gaps_in_place": gaps["accuracy_in_place"],
               "light_on_regions": clean["light_on_regions"], "modulation_mean": clean["modulation_mean"],
               "crb_ratio": clean["crb_ratio"],
               "training_seconds": sensor_metadata(sensor_path)["training"].get("seconds"),
               "score": sum(plain) / len(plain), "command": design.command(out)}
        return row
    finally:
        torch.set_num_threads(threads)


@dataclass
class SensorSweepResult:
    """What :func:`run_sensor_sweep` produced: the rows (in grid order), the best row, the designs run
    by this call, its wall time and backend."""

    rows: list[dict[str, Any]]
    best: dict[str, Any] | None
    ran: int
    seconds: float
    backend: str


def _csv_text(rows: list[dict[str, Any]], axes: Sequence[str]) -> str:
    buf = io.StringIO()
    keys = ["design", *axes, *METRIC_KEYS, "command"]
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else (json.dumps(r[k]) if isinstance(r[k], list) else r[k])
                    for k in keys})
    return buf.getvalue()


def best_row(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The row with the highest score (the mean of its plain accuracies); the first on a tie."""
    return max(rows, key=lambda r: (r["score"], -rows.index(r))) if rows else None


def write_outputs(out: Path, grid: SensorGrid, rows: list[dict[str, Any]], command: str = "") -> None:
    """``designs.json`` and ``designs.csv`` of ``rows``, atomically."""
    best = best_row(rows)
    doc = {"format": FORMAT, "command": command, "settings": grid.settings(),
           "axes": {k: list(v) for k, v in grid.axes.items()}, "rows": rows,
           "best": None if best is None else {"design": best["design"], "score": best["score"],
                                               "command": best["command"]}}
    atomic_write_text(out / "designs.json", json.dumps(doc, indent=1))
    atomic_write_text(out / "designs.csv", _csv_text(rows, list(grid.axes)))


def read_done(out: Path, grid: SensorGrid) -> dict[str, dict[str, Any]]:
    """The designs already evaluated in ``out`` (by name), when its settings are this grid's."""
    path = out / "designs.json"
    if not path.is_file():
        return {}
    doc = json.loads(path.read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"{path} is not a sensor study's output (format {doc.get('format')!r}); pass another --out")
    if doc.get("settings") != json.loads(json.dumps(grid.settings())):
        raise ValueError(f"{path} was made with other shared flags or evaluation ({doc.get('settings')}); resume "
                         "with the same grid file, or pass another --out")
    return {r["design"]: r for r in doc["rows"]}


def run_sensor_sweep(grid: SensorGrid, out: str | os.PathLike[str], parser: argparse.ArgumentParser,
                     backend: str = "ray", address: str | None = None, num_cpus: int | None = None,
                     resume: bool = False, command: str = "",
                     log: Callable[[str], None] | None = None) -> SensorSweepResult:
    """Train and evaluate every design of ``grid`` into ``out`` (see the module docstring).

    Args:
        grid: The study.
        out: Output directory (``designs/``, ``designs.json``, ``designs.csv``).
        parser: ``piston``'s argument parser, to check every design before anything runs.
        backend: ``ray`` (each design a task) or ``serial``: the same rows.
        address: An existing Ray cluster (``auto``, ``ray://host:port``); None: a local instance.
        num_cpus: CPUs of a local instance (None: all of this machine's).
        resume: Keep the rows already in ``out`` (without it an existing ``designs.json`` is refused).
        command: The command line recorded in ``designs.json``.
        log: Called with a line per finished design.
    """
    from .sweep import check_backend, ray_map

    out = Path(out)
    grid.check(parser, out)
    check_backend(backend, address)
    if not resume and (out / "designs.json").is_file():
        raise ValueError(f"{out / 'designs.json'} exists; pass --resume to continue that study or another --out")
    start = time.perf_counter()
    designs = grid.designs()
    done = read_done(out, grid) if resume else {}
    todo = [d for d in designs if d.name not in done]
    out.mkdir(parents=True, exist_ok=True)

    def rows_now() -> list[dict[str, Any]]:
        return [done[d.name] for d in designs if d.name in done]

    def finished(design: Design, row: dict[str, Any]) -> None:
        done[design.name] = row
        write_outputs(out, grid, rows_now(), command)
        if log is not None:
            log(f"design {len(done)}/{len(designs)} {design.name}: clean {row['accuracy_clean']:.4f} "
                f"(in place {row['accuracy_clean_in_place']:.4f}), shift {row['accuracy_shift']:.4f}, gaps "
                f"{row['accuracy_gaps']:.4f}, light {row['light_on_regions']:.4f}, crb_ratio {row['crb_ratio']:.2f}")

    if todo:
        if backend == "ray":
            ray_map(run_design, [(d, grid, out) for d in todo], address, num_cpus,
                    lambda i, row: finished(todo[i], row))
        else:
            for d in todo:
                finished(d, run_design(d, grid, out))
    rows = rows_now()
    write_outputs(out, grid, rows, command)
    return SensorSweepResult(rows, best_row(rows), len(todo), time.perf_counter() - start, backend)


__all__ = ["FORMAT", "METRIC_KEYS", "Design", "SensorGrid", "SensorSweepResult", "best_row", "read_done",
           "run_design", "run_sensor_sweep", "write_outputs"]
