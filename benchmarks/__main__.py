"""``python -m benchmarks [SECTION ...] [options of piston bench]``: the named sections (default:
all), e.g. ``python -m benchmarks env --quick``."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from agents.cli import main


def bench_argv(args: Sequence[str]) -> list[str]:
    """The ``piston bench`` arguments of ``python -m benchmarks`` arguments."""
    args = list(args)
    sections = []
    while args and not args[0].startswith("-"):
        sections.append(args.pop(0))
    return ["bench", *(["--sections", ",".join(sections)] if sections else []), *args]


if __name__ == "__main__":
    sys.exit(main(bench_argv(sys.argv[1:])))
