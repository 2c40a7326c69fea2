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


def run_module(module, argv=None):
    """``python -m runs.bench.NAME``: the benchmark's own arguments and run, as ``avalanche bench`` has them."""
    import argparse

    name = module.__spec__.name if module.__spec__ is not None else module.__name__
    parser = argparse.ArgumentParser(prog=f"python -m {name}",
                                     description=module.__doc__.splitlines()[0])
    module.add_arguments(parser)
    return module.run(parser.parse_args(argv))


def write_result(out_dir, name, result):
    """Write a benchmark's ``result`` (JSON-able, numpy floats allowed) as ``out_dir/name``; its path."""
    from runs.stages import write_json_atomic   # NaN and ±inf written as null

    return write_json_atomic(Path(out_dir) / name, result)
