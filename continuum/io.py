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

from pathlib import Path

import numpy as np

# the suite's file policy (its one home, the only module of dem a continuum module imports)
from dem.atomic import atomic_file, dumps_json, json_ready, write_json_atomic  # noqa: F401

VARIABLES = {
    "h": ("m", "static height"),
    "R": ("m", "vertical rolling thickness"),
    "theta": ("rad", "slope angle of the static phase (from the downhill side)"),
    "h_exact": ("m", "exact static height"),
    "R_exact": ("m", "exact vertical rolling thickness"),
}


def _dumps(obj):
    """JSON text under :func:`write_json`'s policy (for the solution's attributes)."""
    return dumps_json(obj)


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
    with atomic_file(path) as tmp:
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

    The suite's policy (:func:`dem.atomic.write_json_atomic`): NaN and ±inf as ``null``,
    meaning "not measured / undefined"; numpy values as plain numbers and lists.
    """
    return write_json_atomic(path, obj)


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure atomically as PNG."""
    path = Path(path)
    with atomic_file(path, ".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return path
