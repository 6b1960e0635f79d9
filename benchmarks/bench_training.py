"""The ``training`` section of ``piston bench`` (see :mod:`agents.benchmarks.training`).

Usage: ``python benchmarks/bench_training.py [--quick] [--json PATH] [--sensor PATH] [--device DEV]``
(any option of ``piston bench`` except ``--sections``). Prints each figure with its baseline,
measured in the same run.
"""

import sys

from agents.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--sections", "training", *sys.argv[1:]]))
