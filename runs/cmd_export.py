"""``avalanche export`` (extended XYZ for OVITO and ASE) and ``avalanche movie`` (MP4 or GIF).

Extended XYZ: one block per frame, the grain count then a comment line of
``key=value`` pairs (``Lattice``, ``Properties``, ``Time``, ``pbc``), then one
line per present grain (a finite position): ``X x y z vx vy vz radius id`` in SI (species X,
ASE's placeholder element; z = 0: the disks lie in the x-z plane of the fixed frame, written
as the x-y plane); ``vx vy vz`` only when the run recorded velocities (``run.fields``).
The movie colours the grains by speed, or draws them in one colour without velocities.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from runs.argcheck import check_in_file, check_out_file, int_range, positive_int
from runs.stages import publish

#: frames per second of a movie: GIF frame times are whole hundredths of a second
FPS = int_range(1, 100)


def register(subparsers):
    p = subparsers.add_parser(
        "export", help="write a trajectory as extended XYZ (OVITO, ASE)",
        description="Write the present grains of a trajectory as extended XYZ (one block per "
                    "frame: grain count, a comment line with Lattice, Properties, Time, pbc, "
                    "then 'X x y z vx vy vz radius id' per grain in SI), for OVITO and ASE.")
    p.add_argument("trajectory", type=Path, metavar="TRAJECTORY")
    p.add_argument("--format", choices=("extxyz",), default="extxyz")
    p.add_argument("-o", "--out", type=Path, help="output file (default: beside the trajectory)")
    p.add_argument("--stride", type=positive_int, default=1, help="write every STRIDE-th frame")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=run_export)

    m = subparsers.add_parser(
        "movie", help="render the grains coloured by speed as MP4 or GIF",
        description="Render the grains coloured by speed, with the free surface and the "
                    "static/rolling interface drawn over them when a fields.h5 is given.")
    m.add_argument("trajectory", type=Path, metavar="TRAJECTORY")
    m.add_argument("-o", "--out", type=Path, help="output .mp4 or .gif (default: movie.gif "
                   "beside the trajectory)")
    m.add_argument("--fields", type=Path, help="fields.h5 from coarse-graining, for the "
                   "surface and interface lines")
    m.add_argument("--stride", type=positive_int, default=1, help="render every STRIDE-th frame")
    m.add_argument("--fps", type=FPS, default=15, help="frames per second, 1 to 100 (default 15)")
    m.add_argument("--force", action="store_true", help="overwrite an existing file")
    m.set_defaults(func=run_movie)


def _target(args, default_name):
    """The output file: its directory writable, not there already unless --force."""
    if not args.trajectory.is_file():
        _missing_input(args.trajectory, "trajectory")
    return check_out_file(args.out or args.trajectory.with_name(default_name), args.force)


def _missing_input(path, what):
    check_in_file(path, what)


def check_fields_source(fields_path, trajectory):
    """Refuse a ``fields.h5`` that was not coarse-grained from ``trajectory``.

    The source path the fields record is not trusted either way (a run
    directory may move; a trajectory rerun in place is another pile). Fields
    record the identity of their trajectory (``method["trajectory_id"]``, the
    SHA-256 of its bytes: :func:`coarse_grain.io.trajectory_id`), which must be
    ``trajectory``'s. Fields written before the identity existed are checked as
    they were: the φ of the first and the last snapshot are computed again from
    ``trajectory``'s frames at those times with the recorded kernel, width and
    grid, and must match the stored ones.

    Raises
    ------
    coarse_grain.errors.CoarseGrainError
        not a fields file, or made from another trajectory.
    """
    import h5netcdf

    from coarse_grain import CoarseGrainError
    from coarse_grain import trajectory_id

    try:
        with h5netcdf.File(fields_path, "r") as f:
            method = json.loads(f.attrs["method"])
            t = np.asarray(f.variables["t"][...], dtype=np.float64)
            recorded = method.get("trajectory_id")
            snaps = {} if recorded else {
                k: np.asarray(f.variables["phi"][k], dtype=np.float64) for k in (0, -1)}
    except (OSError, KeyError, IndexError, ValueError) as exc:
        raise CoarseGrainError(f"{fields_path}: not a fields file of `avalanche coarse-grain` "
                               f"({type(exc).__name__}: {exc})") from None
    another = (f"{fields_path}: coarse-grained from another trajectory (recorded source "
               f"{method.get('trajectory')}), not from {trajectory}")
    if recorded:
        here = trajectory_id(trajectory)
        if here != recorded:
            raise CoarseGrainError(f"{another}: its trajectory_id {recorded[:19]}... is not "
                                   f"this trajectory's {here[:19]}...")
        return
    for k, stored in snaps.items():
        again = _phi_at(trajectory, method, float(t[k]))
        if again is None or again.shape != stored.shape or not np.allclose(
                again, stored, rtol=1e-5, atol=1e-6):
            raise CoarseGrainError(f"{another}: its packing fraction at t = {t[k]:.6g} s is not "
                                   "this trajectory's")


def _phi_at(trajectory, method, time):
    """φ (z, x) of ``trajectory``'s frame at ``time`` on the grid of ``method``; None if no frame."""
    from coarse_grain import CoarseGrainError
    from coarse_grain import KernelFields

    x0, x1, z0, z1 = method["grid_extent_m"]
    half = 0.5 * method["grid_spacing_m"]
    cg = KernelFields(method["kernel"], width_d=method["kernel_width_d"],
                      spacing_d=method["grid_spacing_d"], window=(time, time), n_blocks=1,
                      extent=(x0, x1 + half, z0, z1 + half), max_snapshots=1)
    try:
        return cg.compute(trajectory).fields.phi[0]
    except CoarseGrainError:       # no frame at that time: not this trajectory's record
        return None


def drawable_frames(reader, stride=1):
    """The indices of every ``stride``-th committed frame, refused when there is nothing to
    draw: no committed frame, or no grain with a finite position in any of them."""
    from dem import TrajectoryError

    idx = list(range(0, reader.n_frames, stride))
    if not idx:
        raise TrajectoryError(f"{reader.path}: no committed frame (nothing to write)")
    if not any(np.isfinite(reader.frame(i).position).all(axis=1).any() for i in idx):
        raise TrajectoryError(f"{reader.path}: no present grain in any frame (no finite "
                              "position)")
    return idx


def write_extxyz(reader, path, stride=1):
    """Write the present grains of every ``stride``-th frame of ``reader`` to ``path``.

    A grain is written when its position is finite; velocities only when the run
    recorded them (``run.fields``): ``Properties`` then has no ``velo``.
    """
    path = Path(path)
    idx = drawable_frames(reader, stride)
    has_velocity = "velocity" in reader.fields
    props = "species:S:1:pos:R:3" + (":velo:R:3" if has_velocity else "") + ":radius:R:1:id:I:1"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    n_frames = 0
    try:
        with os.fdopen(fd, "w") as fh:
            for i in idx:
                fr = reader.frame(i)
                ok = np.isfinite(fr.position).all(axis=1)
                _write_block(fh, fr, ok, props, has_velocity)
                n_frames += 1
        publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return n_frames


def _write_block(fh, fr, ok, props, has_velocity):
    """One extended-XYZ block: the grains ``ok`` of frame ``fr``."""
    pos, radius, ids = fr.position[ok], fr.radius[ok], fr.id[ok]
    r_max = float(radius.max()) if len(radius) else float(fr.radius.max())
    lo = pos.min(axis=0) - r_max if len(pos) else np.zeros(2)
    size = (pos.max(axis=0) + r_max - lo) if len(pos) else np.zeros(2)
    fh.write(f"{len(pos)}\n")
    fh.write(f'Lattice="{size[0]:.9g} 0 0 0 {size[1]:.9g} 0 0 0 {2 * r_max:.9g}" '
             f'Origin="{lo[0]:.9g} {lo[1]:.9g} {-r_max:.9g}" Properties={props} '
             f'Time={fr.time:.9g} step={fr.step} units=SI pbc="F F F"\n')
    zero = np.zeros(len(pos))
    cols = [pos[:, 0], pos[:, 1], zero]
    if has_velocity:
        vel = fr.velocity[ok]
        cols += [vel[:, 0], vel[:, 1], zero]
    block = np.column_stack(cols + [radius])
    for row, gid in zip(block, ids):
        fh.write("X " + " ".join(f"{v:.9g}" for v in row) + f" {gid}\n")


def run_export(args):
    from dem import TrajectoryReader

    out = _target(args, "trajectory.extxyz")
    with TrajectoryReader(args.trajectory) as tr:
        n = write_extxyz(tr, out, stride=args.stride)
    print(f"wrote {n} frames to {out}")
    return 0


def _overlay_lines(fields_path):
    """Surface and interface lines per time from a fields.h5, or None if it has none."""
    import xarray as xr

    with xr.open_dataset(fields_path, engine="h5netcdf") as ds:
        names = {"surface": ("z_s", "z_surface", "surface"),
                 "interface": ("z_i", "z_interface", "interface")}
        found = {}
        for role, candidates in names.items():
            for c in candidates:
                if c in ds:
                    found[role] = ds[c].load()
                    break
        return found or None


def _speed_max(tr, idx):
    """The 99th percentile of the grains' speed over about 20 of the frames ``idx`` (m/s)."""
    vmax = 0.0
    for i in idx[:: max(1, len(idx) // 20)]:
        v = np.hypot(*tr.frame(i).velocity.T)
        v = v[np.isfinite(v)]
        if v.size:
            vmax = max(vmax, float(np.percentile(v, 99)))
    return vmax


def run_movie(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation
    from matplotlib.collections import EllipseCollection
    from tqdm import tqdm

    from dem import TrajectoryReader

    out = _target(args, "movie.gif")
    if args.fields is not None and not args.fields.is_file():
        _missing_input(args.fields, "fields")
    if out.suffix not in (".mp4", ".gif"):
        from dem import TrajectoryError

        raise TrajectoryError(f"{out}: the movie must end in .mp4 or .gif")
    if out.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise FileNotFoundError("ffmpeg is needed for MP4 (apt-get install ffmpeg); "
                                "or ask for a .gif")
    if args.fields:
        check_fields_source(args.fields, args.trajectory)
    overlay = _overlay_lines(args.fields) if args.fields else None
    with TrajectoryReader(args.trajectory) as tr:
        idx = drawable_frames(tr, args.stride)
        speed = "velocity" in tr.fields
        if not speed:
            print(f"{args.trajectory}: no velocities recorded (run.fields): the grains are "
                  "drawn in one colour", file=sys.stderr)
        first = tr.frame(idx[0])
        allpos = tr.read("position", stride=args.stride)
        lo = np.nanmin(allpos, axis=(0, 1)) - 2 * tr.radius.max()
        hi = np.nanmax(allpos, axis=(0, 1)) + 2 * tr.radius.max()
        fig, ax = plt.subplots(figsize=(6.5, 5.5))
        coll = EllipseCollection(2 * first.radius, 2 * first.radius, 0, units="xy",
                                 offsets=first.position, offset_transform=ax.transData,
                                 **(dict(cmap="viridis", clim=(0, _speed_max(tr, idx) or 1.0))
                                    if speed else dict(facecolors="C0")))
        ax.add_collection(coll)
        geo = tr.geometry
        if geo.get("kind") == "drum":
            wall = plt.Circle((geo["center_x"], geo["center_y"]), geo["radius"], fill=False,
                              color="0.4", lw=2)
            ax.add_patch(wall)
            lo = np.minimum(lo, [geo["center_x"] - 1.05 * geo["radius"],
                                 geo["center_y"] - 1.05 * geo["radius"]])
            hi = np.maximum(hi, [geo["center_x"] + 1.05 * geo["radius"],
                                 geo["center_y"] + 1.05 * geo["radius"]])
        (l_s,) = ax.plot([], [], "k-", lw=1.2, label="free surface")
        (l_i,) = ax.plot([], [], "r--", lw=1.5, label="static/rolling interface")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        if speed:
            fig.colorbar(coll, ax=ax, label="speed (m/s)", shrink=0.8)
        title = ax.set_title("")
        if overlay:
            ax.legend(loc="upper left", fontsize=7)

        def draw(k):
            fr = tr.frame(idx[k])
            coll.set_offsets(fr.position)
            if speed:
                coll.set_array(np.hypot(*fr.velocity.T))
            if len(fr.radius) != len(coll.get_offsets()):
                coll.set_widths(2 * fr.radius)
            title.set_text(f"t = {fr.time:.3f} s")
            if overlay:
                for line, role in ((l_s, "surface"), (l_i, "interface")):
                    if role in overlay:
                        da = overlay[role]
                        if "t" in da.dims:
                            da = da.sel(t=fr.time, method="nearest")
                        line.set_data(da["x"].values, da.values)
            return coll, l_s, l_i, title

        fig.tight_layout()
        anim = animation.FuncAnimation(fig, draw, frames=len(idx), blit=False)
        writer = (animation.FFMpegWriter(fps=args.fps) if out.suffix == ".mp4"
                  else animation.PillowWriter(fps=args.fps))
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=out.suffix)
        os.close(fd)
        try:
            with tqdm(total=len(idx), unit="frame", desc="movie",
                      disable=None) as bar:
                anim.save(tmp, writer=writer, dpi=80,
                          progress_callback=lambda i, n: bar.update(1))
            publish(tmp, out)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        plt.close(fig)
    print(f"wrote {len(idx)} frames to {out}")
    return 0
