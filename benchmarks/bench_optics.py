"""The ``optics`` section of ``piston bench`` (see :mod:`agents.benchmarks.optics`).

Usage: ``python benchmarks/bench_optics.py [--quick] [--json PATH] [--sensor PATH] [--device DEV]``
(any option of ``piston bench`` except ``--sections``). Prints each figure with its baseline,
measured in the same run.
"""

import sys

from agents.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--sections", "optics", *sys.argv[1:]]))
