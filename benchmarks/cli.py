"""``piston bench``: run the benchmarks, write JSON and ``docs/PERFORMANCE.md``."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from odnn.checks import UserError, check_output
from odnn.cli import parse_device
from odnn.sensor_io import resolve_sensor

from . import SECTIONS


def _sections(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [n for n in names if n not in SECTIONS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown or no sections {unknown or names}; allowed {','.join(SECTIONS)}")
    return names


def add_bench_command(sub: argparse._SubParsersAction) -> None:
    """Register ``piston bench``."""
    p = sub.add_parser(
        "bench", help="run the benchmarks (env, optics, training, controllers, rl, sweep) against baselines",
        description="Time the environment against Gymnasium's CartPole, the paper's network against a per-sample "
                    "implementation and torchoptics (with their agreement to a float64 reference), training with "
                    "the linearity theorem against per-sample propagation, every controller's compute time, SB3 "
                    "training on the adapter against DummyVecEnv and a sweep on Ray against its serial run; "
                    "print each figure as it is measured and optionally write JSON and Markdown "
                    "(docs/PERFORMANCE.md is `piston bench --json docs/performance.json --markdown "
                    "docs/PERFORMANCE.md`).")
    p.add_argument("--quick", action="store_true", help="the same figures at the smallest sizes (under two minutes)")
    p.add_argument("--sections", type=_sections, default=list(SECTIONS),
                   help=f"comma-separated subset of {','.join(SECTIONS)} (default: all)")
    p.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    p.add_argument("--markdown", type=Path, default=None, help="write the report as Markdown")
    p.add_argument("--from-json", type=Path, default=None,
                   help="regenerate --markdown from a report written earlier instead of running")
    p.add_argument("--sensor", type=Path, default=None,
                   help="sensor file or shipped name (robust, paper-model); default: robust")
    p.add_argument("--device", default="auto", help="torch device of the optics and training figures (auto, cpu, "
                                                    "cuda, cuda:1, ...)")
    p.set_defaults(func=run_bench)


def _check_output(path: Path | None, suffix: str, flag: str) -> None:
    """Fail now, not after minutes of timing, when an output cannot be written."""
    if path is None:
        return
    if path.suffix != suffix:
        raise UserError(f"{flag} must name a {suffix} file, got {path}")
    check_output(flag, path, example=f"performance{suffix}")


def run_bench(args: argparse.Namespace) -> None:
    """``piston bench``."""
    from . import run
    from .report import read_json, write_json, write_markdown

    _check_output(args.json, ".json", "--json")
    _check_output(args.markdown, ".md", "--markdown")
    if args.from_json is not None:
        if args.markdown is None:
            raise UserError("--from-json needs --markdown (the file to regenerate)")
        if args.json is not None:
            raise UserError("--from-json regenerates --markdown only; drop --json (the report exists already)")
        if not args.from_json.is_file():
            raise UserError(f"--from-json {args.from_json} does not exist")
        write_markdown(read_json(args.from_json), args.markdown)
        print(f"wrote {args.markdown}")
        return
    if args.sensor is not None:
        args.sensor = resolve_sensor(args.sensor)
        if not args.sensor.is_file():
            raise UserError(f"--sensor {args.sensor} does not exist; pass a sensor file or a shipped name "
                            "(robust, paper-model)")
    device = parse_device(args.device)
    report = run(args.sections, quick=args.quick, sensor=args.sensor, device=device,
                 command="piston " + shlex.join(args.argv))
    print(f"{len(report['records'])} figures in {report['duration_s']:.0f} s")
    if args.json is not None:
        write_json(report, args.json)
        print(f"wrote {args.json}")
    if args.markdown is not None:
        write_markdown(report, args.markdown)
        print(f"wrote {args.markdown}")
