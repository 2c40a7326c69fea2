"""The suite's files written whole or not at all: a temporary file, then a rename.

The one home of the file policy of every stage: dem writes with it, and coarse_grain
and continuum import this module and nothing else of dem for it (``coarse_grain.io``,
``continuum.io``: their ``write_json`` and HDF5 writers are :func:`write_json_atomic`
and :func:`atomic_file`; ``runs.stages.write_json_atomic`` is this one). It imports
only the standard library.

JSON policy: the JSON standard has no
NaN or Infinity, so a non-finite number is written as ``null``, meaning *not
measured / undefined* (a fit that could not be made, an empty window, a ratio
with nothing below it). Readers take ``null`` as "no value", never as zero.
numpy scalars and arrays are written as plain numbers and lists.
"""
from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import stat
import tempfile
from pathlib import Path


def check_replaceable(path):
    """Refuse to replace ``path`` when it is there and not a regular file.

    Every atomic writer renames its temporary file over ``path``: over a device
    node (``/dev/full``), a FIFO or a socket that rename would swap the special
    file for a regular one (as root, a device node of the system), so none is
    ever replaced. A directory is left to the rename, which refuses it itself.
    A symbolic link is judged by what it points to.

    Raises
    ------
    OSError
        ``path`` is a device, a FIFO or a socket (``filename`` is ``path``).
    """
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise OSError(errno.EINVAL, "not a regular file (never replaced)", os.fspath(path))


def replace(tmp, path):
    """``os.replace(tmp, path)`` unless ``path`` is a special file (:func:`check_replaceable`).

    The one rename of every atomic writer of the suite.
    """
    check_replaceable(path)
    os.replace(tmp, path)


def write_atomic(path, write, *, binary=False, sync=False):
    """Write ``path`` with ``write(fh)`` into a temporary file beside it, then rename it.

    The file gets the usual permissions (``0o666`` less the umask). With
    ``sync`` the data and the rename are also pushed to the disk (fsync of the
    file and of its directory), so a power cut leaves the old file or the new one.
    On an error the temporary file is removed and ``path`` is left as it was.
    """
    with atomic_file(path, sync=sync, parents=False) as tmp, \
            open(tmp, "wb" if binary else "w") as fh:
        write(fh)


@contextlib.contextmanager
def atomic_file(path, suffix=".tmp", *, sync=True, parents=True):
    """Yield a temporary file name beside ``path``; once the block has written (and
    closed) it, fsync it and rename it to ``path`` (:func:`replace`), then fsync the
    folder (without ``sync``: no fsync).

    For writers that open the file themselves (HDF5, a figure); :func:`write_atomic`
    and :func:`write_json_atomic` are built on it. With ``parents`` the folder is made
    if missing. The file gets the usual permissions (``0o666`` less the umask). On an
    error the temporary file is removed and an existing ``path`` is left as it was.
    """
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    check_replaceable(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        if sync:
            _fsync(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if sync:
        with contextlib.suppress(OSError):
            _fsync(path.parent)


def _fsync(path):
    """Push a file (or a folder's entries) to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def json_ready(obj):
    """``obj`` with non-finite numbers as ``None`` and numpy values as Python ones (module doc).

    Dict keys become strings; tuples and arrays become lists. Other objects are
    returned as they are (``json`` then refuses what it cannot write).
    """
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy arrays and scalars
        return json_ready(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def dumps_json(obj, **kwargs) -> str:
    """JSON text of ``obj`` under the module's policy (NaN and ±inf as ``null``)."""
    return json.dumps(json_ready(obj), allow_nan=False, **kwargs)


def write_json_atomic(path, data):
    """Write ``data`` as JSON to ``path``: all or nothing, synced to the disk.

    A temporary file beside ``path`` (the folder is made if missing), fsync,
    rename, fsync of the folder; on an error the temporary file is removed and
    an existing ``path`` is untouched. NaN and ±inf are written as ``null``
    ("not measured / undefined"); numpy values as plain numbers (module doc).
    Returns the path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ready = json_ready(data)

    def write(fh):
        json.dump(ready, fh, indent=2, allow_nan=False)
        fh.write("\n")

    write_atomic(path, write, sync=True)
    return path
