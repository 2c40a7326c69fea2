"""Checks of the command line's arguments, made before any work.

* argparse ``type=`` functions for numbers (:func:`positive_int`, :func:`positive_float`,
  :func:`int_range`, :func:`float_range`...): a bad value is an argparse error (usage,
  exit status 2), never a traceback half-way through a run;
* :func:`check_out_dir` and :func:`check_out_file`: an output path that cannot be
  written (a regular file in the way, a read-only or unwritable directory) is refused
  with the real reason before anything is computed or created;
* :func:`plain`: help texts without reStructuredText markup (the descriptions are
  taken from module docstrings).
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import re
from pathlib import Path

# -- numbers -------------------------------------------------------------------------------


def _number(text, kind):
    try:
        value = kind(text)
    except (TypeError, ValueError):
        name = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {name}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _ranged(kind, lo=None, hi=None, *, lo_open=False, what=None):
    """An argparse type: a ``kind`` number in [lo, hi] (``(lo, hi]`` with ``lo_open``)."""
    if what is None:
        left = "(" if lo_open else "["
        what = f"in {left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"

    def check(text):
        value = _number(text, kind)
        low = lo is not None and (value <= lo if lo_open else value < lo)
        if low or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return value

    check.__name__ = kind.__name__  # argparse names the type in its messages
    return check


def int_range(lo, hi=None):
    """An argparse type: an integer in [lo, hi] (no upper bound for hi=None)."""
    return _ranged(int, lo, hi, what=f">= {lo}" if hi is None else f"in {lo}..{hi}")


def float_range(lo=None, hi=None, *, lo_open=False):
    """An argparse type: a finite float in [lo, hi], or (lo, hi] with ``lo_open``."""
    return _ranged(float, lo, hi, lo_open=lo_open)


#: an integer >= 1 (counts, strides, repeats)
positive_int = int_range(1)
#: an integer >= 0 (seeds)
nonnegative_int = int_range(0)
#: a finite float > 0 (times, widths, spacings)
positive_float = _ranged(float, 0.0, lo_open=True, what="a finite number > 0")
#: any finite float (times of a window)
finite_float = _ranged(float, what="a finite number")
#: a fraction in [0, 1]
fraction = float_range(0.0, 1.0)

def scheduler_address(text):
    """An argparse type: the address of a dask.distributed scheduler, refused when Dask is
    not installed (one line with the install hint, before any work)."""
    import importlib.util

    if importlib.util.find_spec("dask") is None or importlib.util.find_spec("distributed") is None:
        raise argparse.ArgumentTypeError("needs Dask: pip install -e '.[sweep]'")
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty address; e.g. tcp://host:8786")
    return text


scheduler_address.__name__ = "address"


def add_pool_arguments(parser, *, what="results", example="docs/NAME"):
    """``--workers``, ``--scheduler``, ``--publish DIR`` (copy the ``what`` there) and
    ``--no-progress``: the options of a command that runs tasks on the pool or Dask."""
    from pathlib import Path

    parser.add_argument("--workers", type=positive_int, default=2,
                        help="local worker processes (default 2)")
    parser.add_argument("--scheduler", metavar="ADDRESS", type=scheduler_address,
                        help="address of a dask.distributed scheduler, e.g. tcp://host:8786 "
                             "(needs Dask: pip install -e '.[sweep]')")
    parser.add_argument("--publish", type=Path, metavar="DIR", default=None,
                        help=f"also copy the {what} into DIR (e.g. {example})")
    parser.add_argument("--no-progress", action="store_true")


def pool_run_options(args) -> dict:
    """The keyword arguments of a pool command's run (``--quick``, ``--seeds`` and
    :func:`add_pool_arguments`' options), after ``--out`` and ``--publish`` are checked
    (:func:`check_out_dir`) before any work."""
    check_out_dir(args.out)
    if args.publish is not None:
        check_out_dir(args.publish)
    return dict(quick=args.quick, seeds=args.seeds, workers=args.workers,
                scheduler=args.scheduler, progress=False if args.no_progress else None)


def finish_pool_run(result, out, publish, products, what):
    """The end of a pool command: each failed run on a line, the wall time and where
    ``what`` went, the ``products`` copied to ``publish`` when asked; the exit status
    (1 when a run failed)."""
    for name, err in result["failures"].items():
        print(f"run {name} failed: {err}")
    print(f"\n{result['method']['wall_time_s']:.0f} s; {what} in {out}")
    if publish is not None:
        from runs import copy_products

        copy_products(out, publish, products)
        print(f"copied to {publish}")
    return 1 if result["failures"] else 0


# -- output paths --------------------------------------------------------------------------


def _not_a_directory(path):
    return NotADirectoryError(errno.ENOTDIR, "exists and is not a directory", str(path))


#: bytes of one file or directory name the file systems take (NAME_MAX)
NAME_MAX = 255


def check_name_lengths(path):
    """Refuse a path with a component longer than NAME_MAX bytes (it could never be made:
    found now, not when the results are written)."""
    for part in Path(path).parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise OSError(errno.ENAMETOOLONG, os.strerror(errno.ENAMETOOLONG), str(path))


def _nearest_existing(path):
    """The path itself or its nearest ancestor that exists (every one is checked on the way)."""
    check_name_lengths(path)
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            return q
        if q.is_symlink():              # a dangling link: writing would fail there
            raise FileNotFoundError(errno.ENOENT, "is a dangling symbolic link", str(q))
    return Path(".")


def _writable(directory):
    if not os.access(directory, os.W_OK | os.X_OK):
        reason = ("read-only file system" if _read_only_fs(directory) else "permission denied")
        code = errno.EROFS if reason.startswith("read-only") else errno.EACCES
        raise PermissionError(code, reason, str(directory))


def _read_only_fs(directory):
    try:
        return bool(os.statvfs(directory).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def check_out_dir(path):
    """Refuse an output directory that cannot be made or written, before any work.

    ``path`` itself, or the nearest of its ancestors that exists, must be a
    writable directory. Nothing is created.

    Raises
    ------
    NotADirectoryError
        ``path`` or one of its ancestors is a regular file (its name in ``filename``).
    PermissionError
        the directory that would receive the outputs is not writable.
    """
    if path is None:
        return None
    existing = _nearest_existing(path)
    if not existing.is_dir():
        raise _not_a_directory(existing)
    _writable(existing)
    return Path(path)


def check_out_file(path, force=False):
    """Refuse an output file that cannot be written (or is there without ``force``).

    Its directory must exist and be writable; a directory in the file's place
    is refused, so is an existing file without ``force``.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not a file", str(path))
    parent = path.parent
    existing = _nearest_existing(parent)
    if not existing.is_dir():
        raise _not_a_directory(existing)
    if existing != parent:
        raise FileNotFoundError(errno.ENOENT, "no such directory", str(parent))
    _writable(parent)
    from dem import check_replaceable

    check_replaceable(path)         # a device or a FIFO is never renamed over, --force or not
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; pass --force to overwrite it")
    return path


def check_in_file(path, what):
    """Refuse an input file that is not there, or a directory in its place (one line naming
    it and the kind of file expected, e.g. ``cg: is a directory, not a calibration file``)."""
    if path is None:
        return None
    path = Path(path)
    check_name_lengths(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, f"is a directory, not a {what} file", str(path))
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, f"no such {what} file", str(path))
    return path


def missing_dirs(path):
    """The directories among ``path`` and its ancestors that do not exist yet (deepest first)."""
    if path is None:
        return []
    check_name_lengths(path)
    out = []
    for q in (Path(path), *Path(path).parents):
        if q.exists() or q.is_symlink():
            break
        out.append(q)
    return out


def remove_if_empty(dirs):
    """Remove those of ``dirs`` (deepest first) that exist now and are empty directories."""
    for q in dirs:
        try:
            q.rmdir()
        except OSError:        # not there, not empty, or not a directory: left alone
            pass

# -- help texts ----------------------------------------------------------------------------


_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`~?([^`<]*?)(?:\s*<[^>]*>)?`")
_LITERAL = re.compile(r"``(.+?)``", re.S)
_EMPH = re.compile(r"(?<![\w`])`([^`]+)`(?![\w`])")


def plain(text):
    """``text`` without reStructuredText markup: roles, ````literals````, `emphasis`, ``\\\\``."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(1).strip(), text)
    text = _LITERAL.sub(r"\1", text)
    text = _EMPH.sub(r"\1", text)
    return text.replace("\\\\", "\\")


class PlainHelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, with the markup of descriptions and help strings removed."""

    def _format_text(self, text):
        return super()._format_text(plain(text))

    def _expand_help(self, action):
        return plain(super()._expand_help(action))


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose help has no reStructuredText markup (sub-parsers too)."""

    def __init__(self, *args, formatter_class=PlainHelpFormatter, **kwargs):
        super().__init__(*args, formatter_class=formatter_class, **kwargs)
