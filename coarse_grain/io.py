"""``fields.h5``: the coarse-grained fields, netCDF-4 compatible (written with h5netcdf).

This module is the only one that writes or reads it. The tree::

    fields.h5                              +-- title, conventions = "CF-1.8"
     |                                     +-- geometry (JSON), method (JSON),
     |                                         trajectory_id (the source's, trajectory_id())
     \\-- t: Float[t]                       "s"    times of the frames used
     \\-- z: Float[z], x: Float[x]           "m"    fixed frame (docs/design.md)
     \\-- block: Integer[block]                    time blocks (uncertainties)
     \\-- phi, u_rel_x, u_rel_z: Float32[t][z][x]   per frame ("1", "m s-1")
     \\-- phi_mean, rho_mean, u_x_mean, u_z_mean, u_rel_x_mean, u_rel_z_mean,
     |    phi_std, u_rel_x_std, u_rel_z_std: Float[z][x]
     \\-- phi_block, u_rel_x_block, u_rel_z_block: Float[block][z][x]
     \\-- sigma_xx, sigma_xz, sigma_zx, sigma_zz: Float[z][x]   "Pa m"   (when recorded)
     \\-- sigma_*_block: Float[block][z][x]
     \\-- z_s, z_i, h, R, R_perp, theta: Float[t][x] per frame, and *_mean: Float[x]

Every variable carries ``units`` (CF) and ``unit`` (the suite's convention).
The (t or block, z, x) fields are stored one frame (block) per chunk, the
(t, x) series and the 2-D means in one chunk each, all deflated
(``COMPRESSION``); the 1-D variables are stored plain.
``xarray.open_dataset(path, engine="h5netcdf")`` opens it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from coarse_grain.errors import CoarseGrainError
# the suite's file policy (its one home): all or nothing, never over a device or a FIFO
from dem.atomic import atomic_file, dumps_json, write_json_atomic
from coarse_grain.fields import FieldSet, trajectory_id  # noqa: F401  (trajectory_id re-exported)

_MEANS = {
    "phi_mean": ("1", "packing fraction, time average"),
    "rho_mean": ("kg m-2", "mass density (2D), time average"),
    "u_x_mean": ("m s-1", "velocity x, laboratory, mass-weighted time average"),
    "u_z_mean": ("m s-1", "velocity z, laboratory, mass-weighted time average"),
    "u_rel_x_mean": ("m s-1", "velocity x relative to the static phase, time average"),
    "u_rel_z_mean": ("m s-1", "velocity z relative to the static phase, time average"),
    "phi_std": ("1", "packing fraction, standard deviation over frames"),
    "u_rel_x_std": ("m s-1", "relative velocity x, standard deviation over frames"),
    "u_rel_z_std": ("m s-1", "relative velocity z, standard deviation over frames"),
}
_FRAMES = {"phi": ("1", "packing fraction"),
           "u_rel_x": ("m s-1", "velocity x relative to the static phase"),
           "u_rel_z": ("m s-1", "velocity z relative to the static phase")}
_BLOCKS = {"phi_block": "1", "u_rel_x_block": "m s-1", "u_rel_z_block": "m s-1"}
_LAYER = {"z_s": ("m", "free surface height (half bulk packing fraction)"),
          "z_i": ("m", "static/rolling interface height"),
          "h": ("m", "static height above the base"),
          "R": ("m", "rolling thickness, vertical"),
          "R_perp": ("m", "rolling thickness, normal to the flow"),
          "theta": ("rad", "local interface slope angle")}


#: HDF5 filter of every variable with a time or block axis and of the 2-D means:
#: deflate (gzip) with byte shuffling, which every netCDF-4 reader has (lzf is
#: h5py's own). On drum-small (151 frames of 109 x 109 nodes, medians of 3) level 4
#: cut fields.h5 from 24.4 MB to 8.8 MB, its write from 0.12 s to 0.48 s and its
#: read from 0.05 s to 0.20 s; level 1 gave 9.0 MB, level 9 8.6 MB for a 2.3 s
#: write (the velocities' float32 noise does not deflate further, losslessly).
COMPRESSION = dict(compression="gzip", compression_opts=4, shuffle=True)


def _storage(dims, shape):
    """Chunking and compression of a variable: one chunk per frame (or block) of a field."""
    if len(dims) < 2 or 0 in shape:
        return {}
    if len(dims) == 3:                 # (t or block, z, x): one frame per chunk
        return dict(COMPRESSION, chunks=(1, *shape[1:]))
    return dict(COMPRESSION, chunks=tuple(shape))   # (t, x) series and (z, x) means: small


def write_fields(fields: FieldSet, path):
    """Write ``fields`` to ``path``: all or nothing (:func:`dem.atomic.atomic_file`), compressed; the path.

    Per-frame and per-block fields are stored one frame per chunk, deflated
    (``COMPRESSION``), so a reader of one frame inflates one frame. JSON
    attributes (geometry, method) follow :func:`write_json`'s policy.
    """
    import h5netcdf

    path = Path(path)
    with atomic_file(path) as tmp, h5netcdf.File(tmp, "w") as f:
        f.attrs["title"] = "coarse-grained granular fields (granular-surface-flows)"
        f.attrs["Conventions"] = "CF-1.8"
        f.attrs["geometry"] = dumps_json(fields.geometry)
        f.attrs["method"] = dumps_json(fields.method)
        if fields.method.get("trajectory_id"):
            f.attrs["trajectory_id"] = fields.method["trajectory_id"]
        nb = fields.n_blocks
        f.dimensions = {"t": len(fields.t), "z": len(fields.z), "x": len(fields.x),
                        "block": nb}

        def var(name, dims, data, unit, long_name=None, dtype=None):
            data = np.asarray(data, dtype=dtype)
            v = f.create_variable(name, dims, data=data, **_storage(dims, data.shape))
            v.attrs["units"] = unit
            v.attrs["unit"] = unit
            if long_name:
                v.attrs["long_name"] = long_name
            return v

        var("t", ("t",), fields.t, "s", "time", np.float64)
        var("z", ("z",), fields.z, "m", "height, fixed frame", np.float64)
        var("x", ("x",), fields.x, "m", "horizontal position, fixed frame (uphill +x)",
            np.float64)
        f.create_variable("block", ("block",), data=np.arange(nb, dtype=np.int32))
        for name, (unit, ln) in _FRAMES.items():
            var(name, ("t", "z", "x"), getattr(fields, name), unit, ln, np.float32)
        for name, (unit, ln) in _MEANS.items():
            var(name, ("z", "x"), getattr(fields, name), unit, ln, np.float64)
        for name, unit in _BLOCKS.items():
            var(name, ("block", "z", "x"), getattr(fields, name), unit,
                "mean over a time block", np.float64)
        if fields.stress is not None:
            for k, v in fields.stress.items():
                var(f"sigma_{k}", ("z", "x"), v, "Pa m",
                    f"stress {k} (kinetic + contact), tension positive", np.float64)
                var(f"sigma_{k}_block", ("block", "z", "x"), fields.stress_block[k],
                    "Pa m", "mean over a time block", np.float64)
        if fields.layer:
            for name, (unit, ln) in _LAYER.items():
                if name in fields.layer:
                    var(name, ("t", "x"), fields.layer[name], unit, ln, np.float64)
                if name + "_mean" in fields.layer:
                    var(name + "_mean", ("x",), fields.layer[name + "_mean"], unit,
                        ln + ", from the time-averaged fields", np.float64)
    return path


def read_fields(path) -> FieldSet:
    """Read ``fields.h5`` back into a :class:`FieldSet`.

    ``path`` may be the file or the directory holding ``fields.h5``.
    """
    import h5netcdf

    path = Path(path)
    if path.is_dir():
        path = path / "fields.h5"
    if not path.exists():
        raise CoarseGrainError(f"{path}: no fields file (run `avalanche coarse-grain` first)")
    try:
        f = h5netcdf.File(path, "r")
    except OSError as exc:
        raise CoarseGrainError(f"{path}: not a readable fields file ({exc})") from None
    with f:
        missing = [k for k in ["x", "z", "t", *_MEANS, *_BLOCKS] if k not in f.variables]
        if missing or "geometry" not in f.attrs:
            raise CoarseGrainError(f"{path}: not a coarse-grained fields file "
                                   f"(missing {', '.join(missing) or 'geometry'})")
        v = {k: f.variables[k][...] for k in f.variables}
        geometry = json.loads(f.attrs["geometry"])
        method = json.loads(f.attrs["method"])
    stress = stress_block = None
    if "sigma_xx" in v:
        stress = {k: v[f"sigma_{k}"] for k in ("xx", "xz", "zx", "zz")}
        stress_block = {k: v[f"sigma_{k}_block"] for k in ("xx", "xz", "zx", "zz")}
    layer = {}
    for name in _LAYER:
        for key in (name, name + "_mean"):
            if key in v:
                layer[key] = v[key]
    return FieldSet(x=v["x"], z=v["z"], t=v["t"], phi=v["phi"], u_rel_x=v["u_rel_x"],
                    u_rel_z=v["u_rel_z"], geometry=geometry, method=method, stress=stress,
                    stress_block=stress_block, layer=layer or None,
                    **{k: v[k] for k in [*_MEANS, *_BLOCKS]})


def write_json(obj, path):
    """Write ``obj`` as JSON to ``path``: all or nothing, synced to the disk; the path.

    The suite's policy (:func:`dem.atomic.write_json_atomic`): NaN and ±inf as ``null``,
    meaning "not measured / undefined"; numpy values as plain numbers and lists.
    """
    return write_json_atomic(path, obj)
