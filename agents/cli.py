"""``piston``: the project's command line.

Sub-commands are registered by the layer that owns them (``odnn`` for optics and the sensor,
``agents`` for controllers and their training; ``piston bench`` by the ``benchmarks`` package of a
source checkout, which is not installed with the library). User errors print one line and exit
with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from odnn import __version__
from odnn.cli import UserError, add_psf_command, add_reproduce_command, add_sensor_commands

from .commands import add_compare_command, add_train_rl_command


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
