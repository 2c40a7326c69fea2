"""The ``avalanche`` command line.

Each sub-command lives in its own module under ``runs/`` that defines
``register(subparsers)``; this module only assembles them and turns the stages'
user-facing errors (and every OSError: a file that is missing, in the way, or
not writable) into one line on stderr and exit status 2.
"""
from __future__ import annotations

import contextlib
import errno
import importlib
import os
import sys
from pathlib import Path

from runs.argcheck import NAME_MAX, Parser, missing_dirs, remove_if_empty

#: Modules that add a sub-command (each defines ``register(subparsers)``).
COMMANDS = [
    "runs.cmd_simulate",
    "runs.cmd_import",
    "runs.cmd_coarse_grain",
    "runs.cmd_continuum",
    "runs.cmd_export",
    "runs.cmd_run",
    "runs.report",
    "runs.cmd_sweep",
    "runs.cmd_validate",
    "runs.cmd_engines",
    "runs.cmd_signatures",
    "runs.cmd_bench",
    "runs.cmd_rheology",
    "runs.cmd_locality",
]

EXIT_USAGE = 2


def _user_errors():
    from coarse_grain import CoarseGrainError
    from continuum import ContinuumError
    from dem import DEMError
    from runs.sweep import SweepError
    from runs.report import ReportError
    from runs.validate import ValidationError

    return (DEMError, CoarseGrainError, ContinuumError, SweepError, ValidationError, ReportError)


def build_parser() -> Parser:
    from runs import __version__

    parser = Parser(
        prog="avalanche",
        description="DEM reference suite for granular surface flows: simulate bead piles "
        "with Pymunk, coarse-grain them, calibrate and run the continuum models.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a stage that has not landed yet
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def os_error_message(exc):
    """One line for an OSError: the file it concerns and the reason, in plain words.

    ``[Errno 17] File exists: 'afile'`` from making a directory where a regular
    file is becomes ``afile: exists and is not a directory``; a path under a
    regular file names that file; a reason given by the suite (``strerror``) is kept.
    """
    name = exc.filename
    if name is None:
        text = str(exc).strip()
        return text.splitlines()[0] if text else type(exc).__name__
    name = os.fsdecode(name)
    reason = exc.strerror or type(exc).__name__
    if exc.errno == errno.ENAMETOOLONG:
        name = _shortened(name)
    standard = exc.errno is not None and reason == os.strerror(exc.errno)
    if exc.errno == errno.ENOTDIR and standard:
        name, reason = _blocking_file(name), "exists and is not a directory"
    elif exc.errno == errno.EEXIST and standard:
        reason = "exists and is not a directory" if (os.path.lexists(name) and not
                                                      os.path.isdir(name)) else "already exists"
    if reason[:1].isupper() and not reason[1:2].isupper():   # "No such file" -> "no such file"
        reason = reason[:1].lower() + reason[1:]
    return f"{name}: {reason}"


def _shortened(name, keep=40):
    """``name`` with each component longer than NAME_MAX cut to ``keep`` characters and "…"."""
    parts = [p if len(os.fsencode(p)) <= NAME_MAX else p[:keep] + "…" for p in name.split("/")]
    return "/".join(parts)


def _blocking_file(name):
    """The first component of ``name`` that exists and is not a directory (else ``name``)."""
    for q in reversed((Path(name), *Path(name).parents)):
        if q.exists() and not q.is_dir():
            return str(q)
    return name


def _message(exc):
    if isinstance(exc, OSError):
        return os_error_message(exc)
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def _command_name(argv):
    """The sub-command named by ``argv`` (before it is parsed: for an interrupt then)."""
    argv = sys.argv[1:] if argv is None else argv
    return next((str(a) for a in argv if not str(a).startswith("-")), "")


@contextlib.contextmanager
def _start_up_interrupts(name):
    """Ctrl-C while the sub-commands are imported: one line and exit status 130 at once.

    Python's own KeyboardInterrupt raised inside an extension's import (numpy, numba run
    code through the C API) marks the interpreter as interrupted for good, so that it
    kills itself with SIGINT at exit even when the command caught the interrupt; nothing
    is written yet, so the handler ends the process itself. Left alone when SIGINT is
    ignored (a job started with nohup) or handled by someone else.
    """
    import signal

    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return

    def interrupted(signum, frame):
        os.write(2, f"avalanche {name}: interrupted\n".replace("avalanche :", "avalanche:")
                 .encode())
        os._exit(130)

    signal.signal(signal.SIGINT, interrupted)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv=None) -> int:
    # Ctrl-C is answered in one line from the first moment: the sub-commands' imports
    # (numba, h5py, matplotlib...) take a second or two before anything else runs
    name, created = _command_name(argv), []
    try:
        with _start_up_interrupts(name):
            parser = build_parser()
            args = parser.parse_args(argv)
        name = " ".join(str(v) for v in (args.command, getattr(args, "stage", None)) if v)
        created = missing_dirs(getattr(args, "out", None))   # a name too long: an OSError
        return int(args.func(args) or 0)
    except KeyboardInterrupt:       # first: the clauses below import the stages' errors
        remove_if_empty(created)
        print(f"avalanche {name}: interrupted".replace("avalanche :", "avalanche:"),
              file=sys.stderr)
        return 130
    except (*_user_errors(), OSError) as exc:
        remove_if_empty(created)   # a failed command leaves no empty output directory
        print(f"avalanche {name}: error: {_message(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError as exc:      # a size asked for that this machine cannot hold
        remove_if_empty(created)
        print(f"avalanche {name}: error: out of memory ({_message(exc)})",
              file=sys.stderr)
        return EXIT_USAGE


def console():
    """The ``avalanche`` command: :func:`main`, and on an interrupt (status 130) the process
    ended at once. CPython marks the interpreter as interrupted when Ctrl-C lands inside an
    extension's code (an import of numba or pymunk that a command makes when it starts its
    work), and kills itself with SIGINT at exit (status −2, measured at 0.8 s into
    ``avalanche simulate``) even though the command caught the interrupt and said so.
    Everything is written and closed by then; :func:`main` itself returns, for callers in
    Python."""
    rc = main()
    if rc == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return rc


if __name__ == "__main__":
    sys.exit(console())
