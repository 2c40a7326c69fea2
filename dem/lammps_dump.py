"""LAMMPS text dumps (``dump custom``) to and from the suite's ``trajectory.h5``.

A dump holds snapshots::

    ITEM: TIMESTEP
    1000
    ITEM: TIME                      (optional: dump_modify time yes)
    0.5
    ITEM: NUMBER OF ATOMS
    235
    ITEM: BOX BOUNDS ff ff pp
    -20 20
    -20 20
    -0.5 0.5
    ITEM: ATOMS id radius x y vx vy omegaz
    1 0.5 0.1 -3.2 0.0 0.0 0.0
    ...

:func:`import_dump` turns one into a suite trajectory. The columns it needs are
``id``, ``radius`` (or ``diameter``), ``x``, ``y``, and ``vx vy`` and ``omegaz``
when the scene records velocities and angular velocities (``run.fields``);
``mass`` is used when present (else (4/3)π r³ ρ with ``grains.density``). The
dump does not say what the grains are in: the scene file gives the geometry
(``/parameters/geometry``: the drum's centre, radius, ω, ...), the diameter d,
the density and g. The dump's units are the scene's grain units (LAMMPS ``units
lj`` with d = 1, τ = √(d/g) = 1, ρ = 1, as :mod:`dem.lammps_engine` runs) or SI.
Times are the ``ITEM: TIME`` values when present, else the step times ``dt``
(default: the LAMMPS engine's time step for the scene). Every snapshot must hold
the same atoms (a fixed set of grains: the drum); atoms are stored in the order
of their ids.
"""
from __future__ import annotations

import itertools
import math
import typing
from pathlib import Path

import numpy as np

from dem.errors import DEMError

#: columns of the dump, for each recorded field
NEEDED = {"position": ("x", "y"), "velocity": ("vx", "vy"), "angular_velocity": ("omegaz",)}
UNITS = ("grain", "si")


class DumpError(DEMError):
    """A LAMMPS dump that cannot be imported as it is."""


class Snapshot(typing.NamedTuple):
    """One snapshot of a dump: its step, its ``ITEM: TIME`` (None without), its columns
    ({name: array}, rows in the file's order), the line of its ``ITEM: TIMESTEP`` and the
    line of its first atom row (messages name the line of a bad row)."""
    step: int
    time: float | None
    columns: dict
    line: int
    first_row: int


#: bytes read to tell a text dump from a binary file (an HDF5 file, a LAMMPS binary dump)
_SNIFF = 4096


def read_snapshots(path):
    """Yield a :class:`Snapshot` for each snapshot of a dump, checked as it is read.

    Refused (:class:`DumpError`, one line naming the file and the line): a binary file,
    an item out of place, ``NUMBER OF ATOMS`` not an integer >= 1, a snapshot with fewer
    rows than it announces (at the end of the file or before the next item), a row
    without a number in each column, a non-finite value, an id that is not an integer
    or appears twice, a radius or diameter <= 0.
    """
    path = Path(path)
    try:
        f = open(path, encoding="utf-8")
        with open(path, "rb") as raw:
            head = raw.read(_SNIFF)
    except OSError as exc:
        raise DumpError(f"{path}: cannot read the dump ({exc.strerror})") from None
    if b"\0" in head or not _decodes(head):
        f.close()
        raise DumpError(f"{path}: not a LAMMPS text dump (binary data)")
    with f:
        try:
            yield from _snapshots(f, path)
        except UnicodeDecodeError:
            raise DumpError(f"{path}: not a LAMMPS text dump (binary data)") from None


def _decodes(head):
    """Whether ``head`` is UTF-8 text (a character cut at the end of the sniff is allowed)."""
    for cut in range(4):
        try:
            head[:len(head) - cut].decode("utf-8")
            return True
        except UnicodeDecodeError:
            continue
    return False


def _number(text, kind, where, what):
    try:
        value = kind(text)
    except ValueError:
        raise DumpError(f"{where}: {what} must be {'an integer' if kind is int else 'a number'}, "
                        f"got {text[:40]!r}") from None
    if kind is float and not math.isfinite(value):
        raise DumpError(f"{where}: {what} must be finite, got {text!r}")
    return value


def _snapshots(f, path):
    lineno = 0
    where = lambda: f"{path}:{lineno}"   # noqa: E731

    def line(context=""):
        nonlocal lineno
        lineno += 1
        text = f.readline()
        if not text:
            raise DumpError(f"{where()}: the dump ends in the middle of a snapshot{context}")
        return text.strip()

    while True:
        first = f.readline()
        lineno += 1
        if not first:
            return
        if not first.strip():
            continue
        if first.strip() != "ITEM: TIMESTEP":
            raise DumpError(f"{where()}: expected 'ITEM: TIMESTEP', got "
                            f"{first.strip()[:40]!r}: not a LAMMPS text dump")
        at = lineno
        step = _number(line(), int, where(), "TIMESTEP")
        item = line()
        t = None
        if item == "ITEM: TIME":
            t = _number(line(), float, where(), "TIME")
            item = line()
        if item != "ITEM: NUMBER OF ATOMS":
            raise DumpError(f"{where()}: expected 'ITEM: NUMBER OF ATOMS', got {item[:40]!r}")
        n = _number(line(), int, where(), "NUMBER OF ATOMS")
        if n < 1:
            raise DumpError(f"{where()}: NUMBER OF ATOMS must be >= 1, got {n}")
        item = line()
        if item.startswith("ITEM: BOX BOUNDS"):
            for _ in range(3):
                line()
            item = line()
        if not item.startswith("ITEM: ATOMS"):
            raise DumpError(f"{where()}: expected 'ITEM: ATOMS ...', got {item[:40]!r}")
        names = item.split()[2:]
        first_row = lineno + 1
        rows = []
        for k in range(n):
            text = line(f" (step {step}: {n} atoms announced, {k} rows)")
            if text.startswith("ITEM:"):
                raise DumpError(f"{where()}: step {step}: {n} atoms announced, {k} rows before "
                                f"{text[:40]!r}")
            rows.append(text.split())
        bad = next((k for k, r in enumerate(rows) if len(r) != len(names)), None)
        if bad is not None:
            raise DumpError(f"{path}:{first_row + bad}: step {step}: a row has not the "
                            f"{len(names)} columns {' '.join(names)}")
        yield Snapshot(step, t, _columns(rows, names, path, step, first_row), at, first_row)


def _columns(rows, names, path, step, first_row):
    """The snapshot's columns as float arrays, every value checked (see read_snapshots)."""
    try:
        table = np.array(rows, dtype=float).reshape(len(rows), len(names))
    except ValueError:
        for k, r in enumerate(rows):
            for name, v in zip(names, r):
                try:
                    float(v)
                except ValueError:
                    raise DumpError(f"{path}:{first_row + k}: step {step}: {name} = {v[:40]!r} "
                                    "is not a number") from None
        raise
    cols = {name: table[:, k] for k, name in enumerate(names)}

    def refuse(mask, name, what):
        k = int(np.flatnonzero(mask)[0])
        raise DumpError(f"{path}:{first_row + k}: step {step}: {name} = {rows[k][names.index(name)]}"
                        f" {what}")

    finite = np.isfinite(table)
    if not finite.all():
        k, c = np.argwhere(~finite)[0]
        refuse(~finite[:, c], names[c], "is not finite")
    if "id" in cols:
        ids = cols["id"]
        if (ids != np.round(ids)).any():
            refuse(ids != np.round(ids), "id", "is not an integer")
        _, first, counts = np.unique(ids, return_index=True, return_counts=True)
        if (counts > 1).any():
            dup = ids[first[counts > 1][0]]
            k = int(np.flatnonzero(ids == dup)[1])
            raise DumpError(f"{path}:{first_row + k}: step {step}: atom id {int(dup)} appears "
                            "twice")
    for name in ("radius", "diameter"):
        if name in cols and (cols[name] <= 0).any():
            refuse(cols[name] <= 0, name, "must be > 0")
    return cols


def import_dump(dump, scene, out, *, units="grain", dt=None, force=False):
    """Write ``out/trajectory.h5`` from a LAMMPS text dump of ``scene`` (see the module's doc).

    Written whole or not at all: into a temporary file beside it, renamed to
    ``trajectory.h5`` once every snapshot is read and checked, so a dump refused half-way
    (:class:`DumpError`) leaves no trajectory, and an existing one (``force``) as it was.
    Besides :func:`read_snapshots`' checks, refused: snapshots whose times do not
    increase (a repeated snapshot), atoms not those of the first snapshot, a radius
    outside the scene's grain sizes or changing, and a grain outside the scene's
    container (another scene's dump, or other ``units``).
    """
    from dem.atomic import replace

    dump, out = Path(dump), Path(out)
    if units not in UNITS:
        raise DumpError(f"units = {units!r}; allowed: {', '.join(UNITS)}")
    if scene.scene.kind != "drum":
        raise DumpError(f"{scene.path}: scene.kind = {scene.scene.kind!r}: only drum scenes are "
                        "imported yet (their geometry does not depend on the run)")
    traj = out / "trajectory.h5"
    if traj.exists() and not force:
        raise FileExistsError(f"{traj} exists (a trajectory); pass --force to replace it")
    snaps = read_snapshots(dump)
    try:
        first = next(snaps)
    except StopIteration:
        raise DumpError(f"{dump}: no snapshot in the dump") from None
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".{traj.name}.import.tmp"
    try:
        n, n_grains = _write(dump, scene, tmp, first, snaps, units, dt)
        replace(tmp, traj)
    finally:
        if tmp.exists():
            tmp.unlink()
    return traj, n


def _write(dump, scene, path, first, snaps, units, dt):
    """Write the checked snapshots to ``path``; (frames, grains)."""
    from dem import drum
    from dem.atomic import dumps_json
    from dem.grains import BEAD_MASS_FACTOR
    from dem.h5md import TrajectoryWriter
    from dem.result import versions

    fields = scene.run.fields
    d, rho, tau = scene.grains.diameter, scene.grains.density, scene.tau
    L, T, M = (d, tau, rho * d**3) if units == "grain" else (1.0, 1.0, 1.0)
    if dt is None:
        from dem.lammps_engine import time_step
        dt = time_step(scene) * (tau if units == "si" else 1.0)
    _check_columns(dump, first, fields)
    cols = first.columns
    order = np.argsort(cols["id"], kind="stable")
    ids = cols["id"][order].astype(np.int64)
    radius = (cols["radius"] if "radius" in cols else 0.5 * cols["diameter"])[order] * L
    mass = (cols["mass"][order] * M if "mass" in cols
            else BEAD_MASS_FACTOR * (radius / d) ** 3 * rho * d**3)
    geometry = drum.build(scene, np.random.default_rng(scene.scene.seed)).geometry
    params = dict(scene_text=scene.text, scene_changes=dumps_json(scene.changes),
                  scene_file=str(scene.path), scene_name=scene.name, seed=scene.scene.seed,
                  kind=scene.scene.kind, engine="lammps-dump", source=str(dump),
                  dump_units=units, **versions(), geometry=geometry)
    V, W = L / T, 1.0 / T
    n, last = 0, None
    with TrajectoryWriter(path, radius=radius, mass=mass, fields=fields,
                          observables={"grain_count": "1"}, parameters=params,
                          creator_version=params["suite_version"]) as writer:
        for snap in itertools.chain([first], snaps):
            if n:
                _check_columns(dump, snap, fields)
            cols = snap.columns
            order = np.argsort(cols["id"], kind="stable")
            if not np.array_equal(cols["id"][order], ids):
                raise DumpError(f"{dump}:{snap.line}: step {snap.step}: not the atoms of the "
                                "first snapshot (grains entering or leaving are not imported "
                                "yet)")
            pos = np.column_stack([cols["x"][order], cols["y"][order]]) * L
            r = (cols["radius"] if "radius" in cols else 0.5 * cols["diameter"])[order] * L
            _check_inside(dump, snap, pos, r, ids, order, geometry, d)
            if not n:
                _check_sizes(dump, snap, r, ids, order, scene)
            changed = np.flatnonzero(~np.isclose(r, radius, rtol=1e-6, atol=0.0))
            if changed.size:         # the trajectory keeps one radius per grain
                k = int(changed[0])
                raise DumpError(f"{dump}:{snap.first_row + int(order[k])}: step {snap.step}: "
                                f"atom id {ids[k]} has radius {r[k] / d:.6g} d, "
                                f"{radius[k] / d:.6g} d in the first snapshot; a grain keeps "
                                "its radius")
            time = snap.time * T if snap.time is not None else snap.step * dt * T
            if last is not None and not time > last[0]:
                raise DumpError(f"{dump}:{snap.line}: step {snap.step}: time {time:.9g} s is not "
                                f"after that of step {last[1]} ({last[0]:.9g} s); allowed: "
                                "snapshots in increasing time, each once")
            frame = {"position": pos}
            if "velocity" in fields:
                frame["velocity"] = np.column_stack([cols["vx"][order], cols["vy"][order]]) * V
            if "angular_velocity" in fields:
                frame["angular_velocity"] = cols["omegaz"][order] * W
            writer.write_frame(snap.step, time, **frame,
                               observables={"grain_count": float(len(ids))})
            n, last = n + 1, (time, snap.step)
        writer.close(dict(n_grains=len(ids), frames=n, completed=True, imported_from=str(dump)))
    return n, len(ids)


def _check_columns(dump, snap, fields):
    """The columns the scene's recorded fields need (``NEEDED``), in every snapshot."""
    cols = snap.columns
    need = ["id"] + [c for f in fields for c in NEEDED[f]]
    missing = [c for c in need if c not in cols]
    if "radius" not in cols and "diameter" not in cols:
        missing.insert(1, "radius")
    if missing:
        raise DumpError(f"{dump}:{snap.line}: step {snap.step}: the dump has no column "
                        f"{', '.join(missing)} (it has {' '.join(cols)}); needed: id radius x y"
                        + (" vx vy" if "velocity" in fields else "")
                        + (" omegaz" if "angular_velocity" in fields else "")
                        + " (dump custom ... id radius x y vx vy omegaz)")


#: how far a grain may reach past the drum's wall (d): soft grains overlap it a little
WALL_SLACK_D = 1.0


#: relative slack on the scene's grain sizes (a dump's radii are printed rounded)
SIZE_SLACK = 0.02


def _check_sizes(dump, snap, radius, ids, order, scene):
    """Refuse radii outside the scene's grain sizes (``grains.size_min``, ``size_max``)."""
    g = scene.grains
    d = g.diameter
    lo, hi = 0.5 * g.size_min * d * (1 - SIZE_SLACK), 0.5 * g.size_max * d * (1 + SIZE_SLACK)
    bad = np.flatnonzero((radius < lo) | (radius > hi))
    if bad.size:
        k = int(bad[0])
        raise DumpError(f"{dump}:{snap.first_row + int(order[k])}: step {snap.step}: atom id "
                        f"{ids[k]} has radius {radius[k] / d:.4g} d; the scene's grains have "
                        f"{0.5 * g.size_min:g}-{0.5 * g.size_max:g} d (grains.size_min, "
                        "size_max): a dump of another scene, or in other --units?")


def _check_inside(dump, snap, pos, radius, ids, order, geometry, d):
    """Refuse a grain that reaches more than ``WALL_SLACK_D`` past the drum's inner wall."""
    reach = np.hypot(pos[:, 0] - geometry["center_x"], pos[:, 1] - geometry["center_y"]) + radius
    out = reach > geometry["radius"] + WALL_SLACK_D * d
    if out.any():
        k = int(np.flatnonzero(out)[0])
        row = snap.first_row + int(order[k])
        raise DumpError(f"{dump}:{row}: step {snap.step}: atom id {ids[k]} (radius "
                        f"{radius[k] / d:.4g} d) reaches {reach[k] / d:.4g} d from the drum's "
                        f"centre, outside its wall at {geometry['radius'] / d:.4g} d; a dump of "
                        "another scene, or in other --units?")


def _g(x):
    return repr(float(x))


def write_dump(trajectory, path, *, units="si"):
    """Write a trajectory's frames as a LAMMPS text dump (``id radius mass x y vx vy omegaz``).

    ``units = "si"`` writes the file's own numbers (the round trip is exact);
    ``"grain"`` divides them by d, τ and ρ·d³ (the units of :mod:`dem.lammps_engine`).
    Only the recorded fields are written: a run without velocities (``run.fields``) has
    no ``vx vy`` columns, rather than columns of zeros that read as grains at rest.
    """
    from dem.h5md import TrajectoryReader

    with TrajectoryReader(trajectory) as tr, open(path, "w", encoding="utf-8") as f:
        geo = tr.geometry
        d, g, rho = geo["d"], geo["g"], geo["density"]
        tau = math.sqrt(d / g)
        L, T, M = (d, tau, rho * d**3) if units == "grain" else (1.0, 1.0, 1.0)
        names = ["id", "radius", "mass"] + [c for fd in NEEDED if fd in tr.fields
                                              for c in NEEDED[fd]]
        scale = dict(radius=L, mass=M, x=L, y=L, vx=L / T, vy=L / T, omegaz=1.0 / T)
        for i in range(len(tr)):
            fr = tr.frame(i)
            cols = dict(id=fr.id + 1, radius=fr.radius, mass=fr.mass)
            if fr.position is not None:
                cols.update(x=fr.position[:, 0], y=fr.position[:, 1])
            if fr.velocity is not None:
                cols.update(vx=fr.velocity[:, 0], vy=fr.velocity[:, 1])
            if fr.angular_velocity is not None:
                cols["omegaz"] = fr.angular_velocity
            f.write(f"ITEM: TIMESTEP\n{fr.step}\nITEM: TIME\n{_g(fr.time / T)}\n"
                    f"ITEM: NUMBER OF ATOMS\n{len(fr.id)}\nITEM: BOX BOUNDS ff ff pp\n"
                    f"-1 1\n-1 1\n-0.5 0.5\nITEM: ATOMS {' '.join(names)}\n")
            for k in range(len(fr.id)):
                f.write(" ".join(str(cols[c][k]) if c == "id" else _g(cols[c][k] / scale[c])
                                 for c in names) + "\n")
