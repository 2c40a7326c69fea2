"""The one module that writes and reads ``solution.h5`` (netCDF-4 compatible HDF5).

File tree (written with h5netcdf; ``xarray.open_dataset(path, engine="h5netcdf")``
opens it)::

    solution.h5
    ├── dimensions: t (n_times), x (n_cells)
    ├── t        (t)     float64  time, unit "s"
    ├── x        (x)     float64  cell centre, unit "m" (uphill is +x)
    ├── h        (t, x)  float64  static height, unit "m"
    ├── R        (t, x)  float64  vertical rolling thickness, unit "m"
    ├── theta    (t, x)  float64  slope angle of the static phase, unit "rad"
    ├── h_exact, R_exact (t, x)   the exact solution, when the case has one
    └── attributes: case, model, scheme, cfl, small_slope, n_cells, steps,
        parameters (JSON, SI with units), info (JSON), description, code_version

Every variable has both ``unit`` (the suite's convention) and ``units`` (CF).
The file is written to a temporary name in the same folder, then renamed.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

VARIABLES = {
    "h": ("m", "static height"),
    "R": ("m", "vertical rolling thickness"),
    "theta": ("rad", "slope angle of the static phase (from the downhill side)"),
    "h_exact": ("m", "exact static height"),
    "R_exact": ("m", "exact vertical rolling thickness"),
}


def _check_replaceable(path):
    """Refuse to rename over ``path`` when it is a device, a FIFO or a socket: the same
    rule as ``dem.atomic.check_replaceable`` (a stage does not import another; one test,
    tests/test_defects_25.py::test_S5_continuum_writer_never_replaces_a_fifo, covers this
    copy). OSError with ``filename`` set, as the rename's own errors."""
    import errno
    import stat

    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise OSError(errno.EINVAL, "not a regular file (never replaced)", os.fspath(path))


@contextlib.contextmanager
def _atomic(path, suffix=".tmp"):
    """Yield a temporary file name beside ``path``; once written, fsync it and rename it to ``path``.

    The folder is made if missing; the file gets the usual permissions
    (``tempfile.mkstemp`` makes it readable by its owner only); after the
    rename the folder is synced too. On an error the temporary file is removed
    and an existing ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _check_replaceable(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        _fsync(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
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
    """``obj`` with NaN and ±inf as ``None`` and numpy values as Python ones.

    ``None`` stands for "not measured / undefined" (the JSON standard has no
    NaN); dict keys become strings, tuples and arrays lists.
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


def _dumps(obj):
    """JSON text under :func:`write_json`'s policy (for the solution's attributes)."""
    return json.dumps(json_ready(obj), allow_nan=False)


def _version():
    """The suite's version, from the installed package's metadata (never from ``runs``).

    A source tree that is not installed gives "0.0.0+unknown", as in
    :func:`dem.loop.versions` and ``runs.__version__``.
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("granular-surface-flows")
    except PackageNotFoundError:
        return "0.0.0+unknown"


def write_solution(path, result) -> Path:
    """Write a :class:`continuum.runner.Result` to ``path`` atomically; return the path."""
    import h5netcdf

    path = Path(path)
    with _atomic(path) as tmp:
        with h5netcdf.File(tmp, "w") as f:
            f.dimensions = {"t": len(result.t), "x": len(result.x)}
            for name, data, unit, long in (("t", result.t, "s", "time"),
                                           ("x", result.x, "m", "cell centre, uphill is +x")):
                v = f.create_variable(name, (name,), data=np.asarray(data, dtype=float))
                v.attrs.update(unit=unit, units=unit, long_name=long)
            fields = {"h": result.h, "R": result.R, "theta": result.theta}
            if result.h_exact is not None:
                fields.update(h_exact=result.h_exact, R_exact=result.R_exact)
            for name, data in fields.items():
                unit, long = VARIABLES[name]
                v = f.create_variable(name, ("t", "x"), data=np.asarray(data, dtype=float))
                v.attrs.update(unit=unit, units=unit, long_name=long)
            f.attrs.update(
                title=f"continuum solution: {result.case}", case=result.case, model=result.model,
                scheme=result.scheme, cfl=float(result.cfl), small_slope=int(result.small_slope),
                n_cells=int(len(result.x)), steps=int(result.steps),
                wall_time_s=float(result.wall_time),
                parameters=_dumps(result.params.as_dict()),
                info=_dumps(result.info), description=result.description,
                code_version=_version(), Conventions="CF-1.8")
    return path


def read_solution(path) -> dict:
    """Read ``solution.h5`` back: a dict of numpy arrays and the attributes under ``attrs``."""
    import h5netcdf

    out = {}
    with h5netcdf.File(path, "r") as f:
        for name in f.variables:
            out[name] = np.asarray(f.variables[name][...])
        out["attrs"] = dict(f.attrs)
    return out


def write_json(path, obj) -> Path:
    """Write ``obj`` as JSON to ``path``: all or nothing, synced to the disk; the path.

    A temporary file beside ``path``, fsync, rename (``_atomic``). NaN and
    ±inf are written as ``null``, meaning "not measured / undefined" (the JSON
    standard has no NaN); numpy values as plain numbers and lists. The same
    policy as ``dem.atomic.write_json_atomic`` and ``coarse_grain.io.write_json``.
    """
    path = Path(path)
    ready = json_ready(obj)
    with _atomic(path) as tmp, open(tmp, "w") as fh:
        json.dump(ready, fh, indent=2, allow_nan=False)
        fh.write("\n")
    return path


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure atomically as PNG."""
    path = Path(path)
    with _atomic(path, ".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return path
