"""The ``controllers`` section of ``piston bench`` (see :mod:`agents.benchmarks.controllers`).

Usage: ``python benchmarks/bench_controllers.py [--quick] [--json PATH] [--sensor PATH] [--device DEV]``
(any option of ``piston bench`` except ``--sections``). Prints each figure with its baseline,
measured in the same run.
"""

import sys

from agents.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--sections", "controllers", *sys.argv[1:]]))
