"""Benchmarks of each stage (``avalanche bench STAGE``); results go under ``runs/bench/results/``."""
from __future__ import annotations

import shlex
import sys
from pathlib import Path


def command_line(module):
    """The command that ran this benchmark, to store with its results.

    ``avalanche bench NAME ...`` when it came through the suite's CLI, else
    ``python -m MODULE ...`` (the module's own ``main``).
    """
    args = shlex.join(sys.argv[1:])
    if Path(sys.argv[0]).name == "avalanche":
        return f"avalanche {args}".strip()
    return f"python -m {module} {args}".strip()
