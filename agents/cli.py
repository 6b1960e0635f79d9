"""``piston``: the project's command line.

Sub-commands are registered by the layer that owns them (``odnn`` for optics and the sensor,
``agents`` for controllers, training and benchmarks). User errors print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from odnn import __version__
from odnn.cli import UserError, add_psf_command, add_reproduce_command, add_sensor_commands

from .benchmarks.cli import add_bench_command
from .commands import add_compare_command, add_train_rl_command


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
    add_bench_command(sub)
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
