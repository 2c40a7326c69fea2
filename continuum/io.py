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


@contextlib.contextmanager
def _atomic(path, suffix):
    """Yield a temporary file name beside ``path``; rename it to ``path`` once written.

    The file gets the usual permissions (``tempfile.mkstemp`` makes it readable
    by its owner only); on an error it is removed and ``path`` is left alone.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _version():
    try:
        from runs import __version__
        return __version__
    except Exception:  # continuum must not need runs/
        return "unknown"


def write_solution(path, result) -> Path:
    """Write a :class:`continuum.runner.Result` to ``path`` atomically; return the path."""
    import h5netcdf

    path = Path(path)
    with _atomic(path, ".h5.tmp") as tmp:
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
                parameters=json.dumps(result.params.as_dict()),
                info=json.dumps(result.info, default=float), description=result.description,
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
    """Write JSON atomically (temp file, then os.replace)."""
    path = Path(path)
    with _atomic(path, ".json.tmp") as tmp, open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, default=float)
        fh.write("\n")
    return path


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure atomically as PNG."""
    path = Path(path)
    with _atomic(path, ".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return path
