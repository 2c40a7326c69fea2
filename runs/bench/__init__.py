"""Benchmarks of each stage (``avalanche bench STAGE``).

A benchmark writes into the directory named by ``--out``, by default
``out/bench/NAME/`` in the current directory (outside the package). The stored
results under ``runs/bench/results/NAME/`` (quoted by the README) are updated only
on purpose: ``--out runs/bench/results/NAME --force``. An existing result in the
target directory is never overwritten without ``--force``
(:func:`add_out_arguments`, :func:`prepare_out`).
"""
from __future__ import annotations

import shlex
import sys
from pathlib import Path


#: the stored results quoted by the README, one directory per benchmark
RESULTS = Path(__file__).resolve().parent / "results"


def parts_type(parts):
    """An argparse type for ``--parts``: comma-separated names among ``parts`` (one line
    naming an unknown one and the choices, before any work)."""
    import argparse

    def check(text):
        unknown = sorted(set(text.split(",")) - set(parts))
        if unknown:
            raise argparse.ArgumentTypeError(f"no part {', '.join(unknown)} "
                                             f"(of {', '.join(parts)})")
        return text

    check.__name__ = "parts"
    return check


def default_out(name):
    """Where benchmark ``name`` writes unless told: ``out/bench/NAME`` in the current directory."""
    return Path("out") / "bench" / name


def add_out_arguments(parser, name, result):
    """Add ``--out DIR`` and ``--force`` to a benchmark's parser (``result``: its main file)."""
    parser.add_argument(
        "--out", type=Path, default=None, metavar="DIR",
        help=f"results directory (default: {default_out(name)}/ in the current directory); "
             f"the stored results the README quotes are updated only with --out "
             f"runs/bench/results/{name} --force")
    parser.add_argument("--force", action="store_true",
                        help=f"overwrite an existing result ({result}) in DIR")


def prepare_out(args, name, result):
    """The benchmark's output directory, checked before any work; nothing is created.

    ``args.out`` (None: :func:`default_out`) must be a directory that can be
    made and written; ``DIR/result`` must not exist unless ``args.force``.

    Raises
    ------
    FileExistsError
        a result is there and ``--force`` was not given.
    NotADirectoryError, PermissionError
        the directory cannot be made or written (:func:`runs.argcheck.check_out_dir`).
    """
    from runs.argcheck import check_out_dir

    out = check_out_dir(Path(args.out) if args.out is not None else default_out(name))
    if (out / result).exists() and not getattr(args, "force", False):
        raise FileExistsError(f"{out / result} exists (a result of an earlier run); pass "
                              f"--force to overwrite it, or choose another --out")
    return out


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
    name = module.__spec__.name if module.__spec__ is not None else module.__name__
    from runs.argcheck import Parser

    parser = Parser(prog=f"python -m {name}", description=module.__doc__.splitlines()[0])
    module.add_arguments(parser)
    return module.run(parser.parse_args(argv))


def provenance(module):
    """What produced a result: the command, the date (UTC), the machine and the versions.

    Stored under ``provenance`` in a result (:func:`write_result` with ``module``,
    ``bench stability``); ``docs/benchmarks.md`` (``python -m runs.docs``) shows it.
    """
    import datetime
    import os
    import platform

    from dem import versions

    try:
        import numba
        numba_version = numba.__version__
    except ImportError:  # pragma: no cover - a dependency
        numba_version = None
    return dict(command=command_line(module),
                date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                machine=dict(platform=platform.platform(), processor=platform.machine(),
                             cpus=os.cpu_count()),
                versions=dict(versions(), numba_version=numba_version))


def write_result(out_dir, name, result, module=None):
    """Write a benchmark's ``result`` (JSON-able, numpy floats allowed) as ``out_dir/name``.

    Returns its path.

    With ``module`` (the benchmark's module name) the result gets its
    :func:`provenance` unless it has one.
    """
    from runs.stages import write_json_atomic   # NaN and ±inf written as null

    if module is not None and "provenance" not in result:
        result = dict(result, provenance=provenance(module))
    return write_json_atomic(Path(out_dir) / name, result)
