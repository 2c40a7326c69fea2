"""The suite's trajectory file: H5MD 1.1, written frame by frame, read frame by frame.

This module is the only one that writes or reads ``trajectory.h5``. The tree::

    trajectory.h5
     \\-- h5md                         +-- version = [1, 1]
     |    \\-- author                  +-- name
     |    \\-- creator                 +-- name = "granular-surface-flows", version
     |    \\-- modules/units           +-- version = [1, 0], system = "SI"
     \\-- particles
     |    \\-- grains
     |         \\-- box                +-- dimension = 2, boundary = ["none", "none"]
     |         |    \\-- edges: Float[2]             (placeholders: the box is open)
     |         \\-- position
     |         |    \\-- step: Integer[T]
     |         |    \\-- time: Float[T]              +-- unit = "s"
     |         |    \\-- value: Float[T][N][2]       +-- unit = "m"
     |         \\-- velocity            step, time hard-linked to position's; value [T][N][2] "m s-1"
     |         \\-- angular_velocity    step, time hard-linked;   value [T][N] "rad s-1"
     |         \\-- id                  step, time hard-linked;   value Integer[T][N], fill -1
     |         \\-- radius: Float[N]    "m"   (a grain keeps its slot, so its radius too; slots
     |         |                             are never reused; slots filled later have their
     |         |                             radii drawn when the file is created)
     |         \\-- mass: Float[N]      "kg"
     \\-- observables
     |    \\-- <name>                   step, time (shared by all observables), value [T] (+unit)
     |                                  variable runs: inserted, present, removed (grains; they add
     |                                  up in every frame), frozen, sleeping
     \\-- contacts                      (only when the scene asks for stresses: run.stresses)
     |    \\-- count                    step, time hard-linked to position's; value Integer[T]
     |    \\-- index                    step, time hard-linked; value Integer[T][C][2], fill -2:
     |    |                             slots of grains a and b, b = -1 for a wall or the base
     |    \\-- force                    step, time hard-linked; value Float[T][C][2] "N", fill NaN:
     |    |                             the force on a by b (contact impulse over the time step)
     |    \\-- point                    step, time hard-linked; value Float[T][C][2] "m", fill NaN
     \\-- parameters                    +-- scene_text, scene_file, seed, suite_version,
          \\-- geometry                     pymunk_version, numpy_version, threads, kind
                                        +-- kind-specific numbers (drum: center_x, center_y,
                                            radius, omega; all scenes: g, d, density,
                                            flow_direction; heap and avalanche: see
                                            dem/heap.py and dem/avalanche.py)

``N`` is the capacity: the number of slots. A slot whose ``id`` is the fill
value -1 holds no grain in that frame (its position and velocity are NaN, never
stale values), so scenes where grains enter and leave keep a fixed layout; the
reader returns only the grains that are present.
Rows of ``/contacts`` beyond a frame's ``count`` hold the fill values; the
reader's :meth:`TrajectoryReader.contacts` returns the frame's rows with the
slots turned into indices of :meth:`TrajectoryReader.frame`'s arrays.

A frame is committed when its ``step`` and ``time`` are written: values are
written first, the shared ``step``/``time`` last, then the file is flushed. The
reader counts only committed frames, so a file left by a run killed at any
moment reads up to its last committed frame. The file is written in HDF5's
single-writer/multiple-reader mode, whose metadata stays consistent on disk
between flushes.
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
from pathlib import Path

import h5py
import numpy as np

from dem.atomic import dumps_json, replace
from dem.errors import TrajectoryError

H5MD_VERSION = (1, 1)
FILL_ID = -1
CONTACT_FILL = -2
GROUP = "grains"

#: Per-grain time-dependent fields: name -> (trailing shape, unit)
FIELDS = {
    "position": ((2,), "m"),
    "velocity": ((2,), "m s-1"),
    "angular_velocity": ((), "rad s-1"),
}


@dataclasses.dataclass(frozen=True)
class Frame:
    """One recorded frame, with only the grains present in it.

    Attributes
    ----------
    index, step : int
        Frame index in the file and engine step number.
    time : float
        Simulated time (s).
    id : ndarray, int64, shape (n,)
        Grain identifiers, unique over the run.
    position, velocity : ndarray, shape (n, 2)
        Grain centres (m) and velocities (m/s), fixed frame (x, z).
    angular_velocity : ndarray, shape (n,) or None
        Counter-clockwise angular velocity (rad/s).
    radius, mass : ndarray, shape (n,)
        Radii (m) and masses (kg).
    """

    index: int
    step: int
    time: float
    id: np.ndarray
    position: np.ndarray | None
    velocity: np.ndarray | None
    angular_velocity: np.ndarray | None
    radius: np.ndarray
    mass: np.ndarray


class TrajectoryWriter:
    """Write a trajectory frame by frame.

    Parameters
    ----------
    path : path-like
        File to create (an existing file is replaced: the caller decides).
    radius, mass : array_like, shape (N,)
        Radius (m) and mass (kg) of each slot.
    fields : sequence of str
        Which of :data:`FIELDS` to record.
    observables : dict[str, str]
        Observable name -> unit, each a scalar time series.
    parameters : dict
        Written as attributes of ``/parameters``; nested dicts become subgroups.
    variable : bool
        Whether grains enter and leave (writes the ``id`` element every frame).
    contacts : int
        Capacity C of the ``/contacts`` group (rows per frame); 0 writes none.
    """

    def __init__(self, path, radius, mass, *, fields=tuple(FIELDS), observables=None,
                 parameters=None, variable=False, creator_version="0", author="unknown",
                 contacts=0):
        unknown = set(fields) - set(FIELDS)
        if unknown:
            raise ValueError(f"unknown trajectory fields {sorted(unknown)}; known: {list(FIELDS)}")
        radius = np.asarray(radius, dtype=np.float64)
        self.capacity = len(radius)
        self.fields = tuple(fields)
        self.observables = dict(observables or {})
        self.variable = variable
        self.n_frames = 0
        self.path = Path(path)
        self._f = h5py.File(path, "w", libver="latest")
        f = self._f
        h5md = f.create_group("h5md")
        h5md.attrs["version"] = np.array(H5MD_VERSION, dtype=np.int32)
        h5md.create_group("author").attrs["name"] = author
        creator = h5md.create_group("creator")
        creator.attrs["name"] = "granular-surface-flows"
        creator.attrs["version"] = str(creator_version)
        units = h5md.create_group("modules").create_group("units")
        units.attrs["version"] = np.array([1, 0], dtype=np.int32)
        units.attrs["system"] = "SI"

        g = f.create_group(f"particles/{GROUP}")
        box = g.create_group("box")
        box.attrs["dimension"] = np.int32(2)
        box.attrs["boundary"] = np.array([b"none", b"none"], dtype="S8")
        box.create_dataset("edges", data=np.zeros(2))  # placeholders for open boundaries
        g.create_dataset("radius", data=radius).attrs["unit"] = "m"
        g.create_dataset("mass", data=np.asarray(mass, dtype=np.float64)).attrs["unit"] = "kg"

        n = self.capacity
        chunk_t = max(1, min(64, 2**20 // max(1, 16 * n)))
        self._values = {}
        step = time = None
        names = list(self.fields) + (["id"] if variable else [])
        for name in names:
            el = g.create_group(name)
            if name == "id":
                shape, unit, dtype, fill = (), None, np.int64, FILL_ID
            else:
                (shape, unit), dtype, fill = FIELDS[name], np.float64, np.nan
            v = el.create_dataset("value", shape=(0, n) + shape, maxshape=(None, n) + shape,
                                  dtype=dtype, chunks=(chunk_t, n) + shape, fillvalue=fill)
            if unit:
                v.attrs["unit"] = unit
            self._values[name] = v
            if step is None:
                step = el.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64,
                                         chunks=(1024,))
                time = el.create_dataset("time", shape=(0,), maxshape=(None,),
                                         dtype=np.float64, chunks=(1024,))
                time.attrs["unit"] = "s"
            else:
                el["step"] = step  # hard links: all elements are sampled together
                el["time"] = time
        self._step, self._time = step, time

        self.contact_capacity = int(contacts)
        self._contacts = {}
        if self.contact_capacity:
            c = self.contact_capacity
            cg = f.create_group("contacts")
            chunk_c = max(1, min(64, 2**20 // max(1, 32 * c)))
            for name, shape, dtype, fill, unit in (
                    ("count", (), np.int64, 0, None),
                    ("index", (c, 2), np.int64, CONTACT_FILL, None),
                    ("force", (c, 2), np.float64, np.nan, "N"),
                    ("point", (c, 2), np.float64, np.nan, "m")):
                el = cg.create_group(name)
                el["step"] = step
                el["time"] = time
                v = el.create_dataset("value", shape=(0,) + shape, maxshape=(None,) + shape,
                                      dtype=dtype, chunks=(chunk_c,) + shape, fillvalue=fill)
                if unit:
                    v.attrs["unit"] = unit
                self._contacts[name] = v

        obs = f.create_group("observables")
        self._obs = {}
        ostep = otime = None
        for name, unit in self.observables.items():
            el = obs.create_group(name)
            v = el.create_dataset("value", shape=(0,), maxshape=(None,), dtype=np.float64,
                                  chunks=(1024,), fillvalue=np.nan)
            v.attrs["unit"] = unit
            self._obs[name] = v
            if ostep is None:
                ostep = el.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64,
                                          chunks=(1024,))
                otime = el.create_dataset("time", shape=(0,), maxshape=(None,),
                                          dtype=np.float64, chunks=(1024,))
                otime.attrs["unit"] = "s"
            else:
                el["step"] = ostep
                el["time"] = otime
        self._ostep, self._otime = ostep, otime

        _write_attrs(f.create_group("parameters"), parameters or {})
        f.swmr_mode = True
        f.flush()

    def write_frame(self, step, time, *, id=None, observables=None, contacts=None, **fields):
        """Append one frame and flush it to disk.

        ``fields`` holds one array per recorded field, of shape (N, ...) in slot
        order; ``id`` (variable runs) is the grain id per slot, -1 for an empty
        slot. Observables are written with the frame. ``contacts`` (when the
        writer has a contact capacity) is ``(slot_a, slot_b, force (n,2) N,
        point (n,2) m)``.
        """
        i = self.n_frames
        if self.contact_capacity:
            if contacts is None:
                raise ValueError("this trajectory records contacts: write_frame needs contacts")
            a, b, force, point = (np.asarray(x) for x in contacts)
            n = len(a)
            if n > self.contact_capacity:
                raise ValueError(f"{n} contacts, more than the capacity of "
                                 f"{self.contact_capacity} rows")
            idx = np.full((self.contact_capacity, 2), CONTACT_FILL, dtype=np.int64)
            idx[:n, 0], idx[:n, 1] = a, b
            rows = {"count": n, "index": idx}
            for name, val in (("force", force), ("point", point)):
                arr = np.full((self.contact_capacity, 2), np.nan)
                arr[:n] = np.asarray(val, dtype=np.float64).reshape(n, 2)
                rows[name] = arr
            for name, v in self._contacts.items():
                v.resize(i + 1, axis=0)
                v[i] = rows[name]
        missing = set(self.fields) - set(fields)
        if missing:
            raise ValueError(f"write_frame is missing fields {sorted(missing)}")
        if self.variable:
            if id is None:
                raise ValueError("a variable-count trajectory needs id per frame")
            id = np.asarray(id, dtype=np.int64)
            absent = id == FILL_ID
        for name in self.fields:
            a = np.array(fields[name], dtype=np.float64)
            if self.variable and absent.any():
                a[absent] = np.nan
            v = self._values[name]
            v.resize(i + 1, axis=0)
            v[i] = a
        if self.variable:
            v = self._values["id"]
            v.resize(i + 1, axis=0)
            v[i] = id
        if self._obs:
            observables = observables or {}
            for name, v in self._obs.items():
                v.resize(i + 1, axis=0)
                v[i] = observables.get(name, np.nan)
            for d, val in ((self._otime, time), (self._ostep, step)):
                d.resize(i + 1, axis=0)
                d[i] = val
        # step and time last: they commit the frame
        self._time.resize(i + 1, axis=0)
        self._time[i] = time
        self._step.resize(i + 1, axis=0)
        self._step[i] = step
        self.n_frames = i + 1
        self._f.flush()

    @classmethod
    def continue_from(cls, path, n_frames, **kwargs):
        """A writer going on after the first ``n_frames`` committed frames of ``path``.

        Resuming a run: the new file, made with the arguments of
        :class:`TrajectoryWriter`, gets those frames copied from the old one and
        then replaces it, so a run killed while it resumes still has its old
        file. Frames of ``path`` beyond ``n_frames`` (written after the
        checkpoint) are dropped: the resumed run writes them again.
        """
        path = Path(path)
        if n_frames and not path.exists():
            raise TrajectoryError(f"{path}: missing; the checkpoint needs its first {n_frames} "
                                  "frames to go on")
        tmp = path.with_name(f".{path.name}.resume.tmp")
        w = cls(tmp, **kwargs)
        try:
            if n_frames:
                w._copy_frames(path, n_frames)
        except BaseException:
            w._f.close()
            tmp.unlink()
            raise
        replace(tmp, path)          # HDF5 keeps writing through its open descriptor
        w.path = path
        return w

    def _copy_frames(self, path, n, block=256):
        with TrajectoryReader(path) as old:
            if old.n_frames < n:
                raise TrajectoryError(f"{path}: {old.n_frames} committed frames, fewer than the "
                                      f"{n} the checkpoint counts: the file is not this run's")
            if old.capacity != self.capacity:
                raise TrajectoryError(f"{path}: {old.capacity} grain slots, the checkpoint has "
                                      f"{self.capacity}: the file is not this run's")
            f = old._f
            pairs = [(v, old._g[f"{name}/value"]) for name, v in self._values.items()]
            pairs += [(v, f[f"contacts/{name}/value"]) for name, v in self._contacts.items()]
            pairs += [(v, f[f"observables/{name}/value"]) for name, v in self._obs.items()]
            if self._obs:
                first = next(iter(self._obs))
                pairs += [(self._otime, f[f"observables/{first}/time"]),
                          (self._ostep, f[f"observables/{first}/step"])]
            # step and time last: they commit the frames
            pairs += [(self._time, old._g["position/time"]), (self._step, old._g["position/step"])]
            for new, src in pairs:
                new.resize(n, axis=0)
                for i in range(0, n, block):
                    new[i:min(n, i + block)] = src[i:min(n, i + block)]
        self.n_frames = n
        self._f.flush()

    def flush(self):
        """Push everything written to disk (frames are flushed as they are written)."""
        self._f.flush()

    def close(self, summary=None):
        """Close the file; ``summary`` (dict) is added to ``/parameters/summary``."""
        if self._f is None:
            return
        path = self.path
        self._f.close()
        self._f = None
        if summary:
            with h5py.File(path, "r+") as f:
                g = f["parameters"].require_group("summary")
                _write_attrs(g, summary)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _write_attrs(group, params):
    for key, val in params.items():
        if isinstance(val, dict):
            _write_attrs(group.require_group(key), val)
        elif val is None:
            continue
        elif isinstance(val, (list, tuple)):
            group.attrs[key] = dumps_json(list(val))   # NaN and ±inf as null
        else:
            group.attrs[key] = val


def _read_attrs(group):
    out = {}
    for key, val in group.attrs.items():
        if isinstance(val, bytes):
            val = val.decode()
        elif isinstance(val, np.generic):
            val = val.item()
        out[key] = val
    for key, sub in group.items():
        if isinstance(sub, h5py.Group):
            out[key] = _read_attrs(sub)
    return out


class TrajectoryReader:
    """Read a suite trajectory; arrays come back as numpy, frames only when asked.

    >>> with TrajectoryReader("trajectory.h5") as tr:      # doctest: +SKIP
    ...     fr = tr.frame(-1)
    ...     fr.position.shape, tr.times[:3]

    Raises :class:`~dem.errors.TrajectoryError` with one line for a missing
    file, a file that is not HDF5, not H5MD, or not in the suite's layout.
    """

    def __init__(self, path):
        self.path = Path(path)
        if self.path.is_dir():
            raise TrajectoryError(f"{self.path}: is a directory, not a trajectory file")
        if not self.path.exists():
            raise TrajectoryError(f"{self.path}: no such trajectory file")
        if self.path.stat().st_size == 0:
            raise TrajectoryError(f"{self.path}: empty file, not an HDF5 trajectory")
        # A file closed by its writer is opened plainly. Two things of the SWMR mode make
        # it a poor first choice: a SWMR reader does not compare the file's size with the
        # end of file its superblock records, so reading past the end of a truncated file
        # (an interrupted copy) retries without end; and it retries a metadata block whose
        # checksum fails for up to an hour, so a damaged file hangs. The SWMR mode is kept
        # for a file that a live or killed SWMR writer left flagged as open for writing,
        # which a plain open refuses (a damaged file of a killed run can still hang it).
        try:
            self._f = h5py.File(self.path, "r", locking=False)
        except OSError as exc:
            if "truncated file" in str(exc):
                raise TrajectoryError(f"{self.path}: truncated HDF5 file "
                                      f"({self.path.stat().st_size} bytes; the file was cut "
                                      "short, e.g. by an interrupted copy)") from None
            if "already open for write" not in str(exc):
                why = str(exc).splitlines()[0]
                raise TrajectoryError(f"{self.path}: not a readable HDF5 file ({why})") from None
            try:
                self._f = h5py.File(self.path, "r", libver="latest", swmr=True)
            except OSError as exc2:
                why = str(exc2).splitlines()[0]
                raise TrajectoryError(f"{self.path}: not a readable HDF5 file ({why})") from None
        try:
            self._check_layout()
        except TrajectoryError:
            self.close()
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OSError) as exc:
            self.close()
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise TrajectoryError(f"{self.path}: not a trajectory in the suite's layout or "
                                  f"damaged ({why})") from None

    def _check_layout(self):
        """Check the groups, shapes and types the reader relies on (a damaged file: one error)."""
        f = self._f
        try:
            version = tuple(int(v) for v in f["h5md"].attrs["version"])
        except (KeyError, TypeError, ValueError):
            raise TrajectoryError(f"{self.path}: not an H5MD file (no /h5md version)") from None
        if not version or version[0] != 1:
            raise TrajectoryError(f"{self.path}: H5MD version {version} is not supported (1.x)")
        if f"particles/{GROUP}/position/value" not in f:
            raise TrajectoryError(f"{self.path}: no /particles/{GROUP}/position: "
                                  "not a trajectory in the suite's layout")
        self._g = g = f[f"particles/{GROUP}"]

        def dataset(path, ndim, trailing=(), kind="f"):
            d = f[path] if path.startswith("/") else g[path]
            if (not isinstance(d, h5py.Dataset) or d.ndim != ndim or d.dtype.kind not in kind
                    or tuple(d.shape[ndim - len(trailing):]) != trailing):
                raise TrajectoryError(f"{self.path}: {d.name} has shape {getattr(d, 'shape', '?')}"
                                      f" and type {getattr(d, 'dtype', '?')}: not the suite's "
                                      "layout")
            return d

        pos = dataset("position/value", 3, (2,))
        self.capacity = n_slots = pos.shape[1]
        self.fields = tuple(k for k in FIELDS if k in g)
        self.variable = "id" in g
        lengths = [len(dataset("position/step", 1, kind="iu")),
                   len(dataset("position/time", 1))]
        for name in self.fields:
            shape, _ = FIELDS[name]
            lengths.append(len(dataset(f"{name}/value", 2 + len(shape), (n_slots,) + shape)))
        if self.variable:
            lengths.append(len(dataset("id/value", 2, (n_slots,), kind="iu")))
        self.has_contacts = "contacts/index/value" in f
        if self.has_contacts:
            for name, ndim, trailing, kind in (("count", 1, (), "iu"), ("index", 3, (2,), "iu"),
                                               ("force", 3, (2,), "f"), ("point", 3, (2,), "f")):
                lengths.append(len(dataset(f"/contacts/{name}/value", ndim, trailing, kind)))
        self.n_frames = min(lengths)
        self._radius = dataset("radius", 1, (n_slots,))[()]
        self._mass = (dataset("mass", 1, (n_slots,))[()] if "mass" in g
                      else np.full_like(self._radius, np.nan))
        for name in self.observable_names:
            for part in ("value", "step", "time"):
                dataset(f"/observables/{name}/{part}", 1, kind="iuf")
        self.parameters          # noqa: B018  (attributes that do not decode: an error now)

    # -- metadata -------------------------------------------------------------
    @contextlib.contextmanager
    def _reading(self, what):
        """Turn HDF5's errors on damaged data into one clear error."""
        try:
            yield
        except OSError as exc:
            why = str(exc).splitlines()[0] if str(exc) else "unreadable data"
            raise TrajectoryError(f"{self.path}: {what} cannot be read, the file is damaged "
                                  f"({why})") from None

    @property
    def times(self):
        """Time of each committed frame (s), shape (T,)."""
        with self._reading("the frame times"):
            return self._g["position/time"][: self.n_frames]

    @property
    def steps(self):
        """Engine step of each committed frame, shape (T,)."""
        with self._reading("the frame steps"):
            return self._g["position/step"][: self.n_frames]

    @property
    def radius(self):
        """Radius per slot (m), shape (N,)."""
        return self._radius

    @property
    def mass(self):
        """Mass per slot (kg), shape (N,)."""
        return self._mass

    @property
    def parameters(self):
        """``/parameters`` as a dict (scene text, seed, versions, ``geometry``...)."""
        return _read_attrs(self._f["parameters"]) if "parameters" in self._f else {}

    @property
    def geometry(self):
        """The scene's geometry numbers (kind, g, d, density, drum centre, omega...)."""
        return self.parameters.get("geometry", {})

    def require_geometry(self):
        """The geometry, refused when it cannot say where the grains are (one line).

        The analyses take d, g and the frame from ``/parameters/geometry`` (a drum's centre
        and ω: the rotating wall's velocity is subtracted); without them they would guess d
        from the radii and drop the rotation, giving other numbers with no warning.
        """
        geo = self.geometry
        if not geo:
            raise TrajectoryError(f"{self.path}: no /parameters/geometry: d, g and the "
                                  "container (a drum's centre and ω) are unknown; write the "
                                  "trajectory with its parameters (avalanche import makes "
                                  "them from a scene)")
        need = ("kind", "d", "g") + (("center_x", "center_y", "omega")
                                     if geo.get("kind") == "drum" else ())
        missing = [k for k in need if k not in geo]
        if missing:
            raise TrajectoryError(f"{self.path}: /parameters/geometry has no "
                                  f"{', '.join(missing)}: the "
                                  f"{'drum' if geo.get('kind') == 'drum' else 'scene'} is "
                                  "not known well enough to coarse-grain")
        return geo

    @property
    def observable_names(self):
        return tuple(self._f["observables"].keys()) if "observables" in self._f else ()

    def observable(self, name):
        """Return ``(time, value)`` of a scalar observable over the committed frames."""
        if name not in self.observable_names:
            raise TrajectoryError(f"{self.path}: no observable {name!r}; "
                                  f"present: {list(self.observable_names)}")
        el = self._f["observables"][name]
        n = min(len(el["step"]), len(el["time"]), el["value"].shape[0])
        with self._reading(f"observable {name!r}"):
            return el["time"][:n], el["value"][:n]

    # -- frames ---------------------------------------------------------------
    def _index(self, i):
        i = int(i)
        if i < 0:
            i += self.n_frames
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range: {self.path} has {self.n_frames} frames")
        return i

    def frame(self, i):
        """Return :class:`Frame` ``i`` (negative counts from the end), present grains only."""
        i = self._index(i)
        with self._reading(f"frame {i}"):
            return self._frame(i)

    def _frame(self, i):
        if self.variable:
            ids = self._g["id/value"][i]
            present = ids != FILL_ID
            ids = ids[present]
        else:
            present = slice(None)
            ids = np.arange(self.capacity, dtype=np.int64)
        vals = {name: (self._g[name]["value"][i][present] if name in self.fields else None)
                for name in FIELDS}
        return Frame(index=i, step=int(self._g["position/step"][i]),
                     time=float(self._g["position/time"][i]), id=ids,
                     radius=self._radius[present], mass=self._mass[present], **vals)

    def contacts(self, i):
        """Contacts of frame ``i``: ``(index_a, index_b, force, point)``.

        ``index_a`` and ``index_b`` (int64, shape (n,)) index the arrays of
        :meth:`frame` ``(i)`` (present grains only); ``index_b`` is -1 for a
        contact with a wall or the base. ``force`` (n, 2) is the force on grain
        a by b (N), ``point`` (n, 2) the contact point (m). Raises
        :class:`TrajectoryError` if the run did not record contacts
        (``run.stresses = false``).
        """
        if not self.has_contacts:
            raise TrajectoryError(f"{self.path}: no contacts recorded (the scene did not ask "
                                  "for stresses: run.stresses = false)")
        i = self._index(i)
        with self._reading(f"the contacts of frame {i}"):
            return self._contacts_of(i)

    def _contacts_of(self, i):
        c = self._f["contacts"]
        n = int(c["count/value"][i])
        idx = c["index/value"][i, :n]
        force = c["force/value"][i, :n]
        point = c["point/value"][i, :n]
        if self.variable:
            present = self._g["id/value"][i] != FILL_ID
        else:
            present = np.ones(self.capacity, dtype=bool)
        where = np.cumsum(present) - 1
        a = where[idx[:, 0]]
        b = np.where(idx[:, 1] >= 0, where[np.maximum(idx[:, 1], 0)], -1)
        return a.astype(np.int64), b.astype(np.int64), force, point

    def frames(self, start=None, stop=None, stride=1):
        """Iterate over frames ``start:stop:stride``, reading one at a time."""
        for i in range(*slice(start, stop, stride).indices(self.n_frames)):
            yield self.frame(i)

    def window(self, t0, t1):
        """Indices of the committed frames with ``t0 <= time <= t1``.

        Raises :class:`TrajectoryError` if the window is empty or outside the record.
        """
        t = self.times
        if self.n_frames == 0:
            raise TrajectoryError(f"{self.path}: no committed frame")
        idx = np.flatnonzero((t >= t0) & (t <= t1))
        if idx.size == 0:
            raise TrajectoryError(f"time window [{t0:g}, {t1:g}] s is outside the recorded "
                                  f"times [{t[0]:g}, {t[-1]:g}] s of {self.path}")
        return idx

    def read(self, name, start=None, stop=None, stride=1):
        """Raw slot-ordered values of a field over frames ``start:stop:stride``.

        Shape (frames, N, ...); absent slots hold NaN (or -1 for ``id``).
        """
        if name not in self.fields and not (name == "id" and self.variable):
            raise TrajectoryError(f"{self.path}: no field {name!r}; recorded: {list(self.fields)}")
        sl = slice(*slice(start, stop, stride).indices(self.n_frames))
        with self._reading(f"{name} of frames {sl.start}:{sl.stop}"):
            return self._g[name]["value"][sl]

    def close(self):
        if getattr(self, "_f", None) is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __len__(self):
        return self.n_frames


def pad_rows(a, capacity, fill):
    """``a`` with rows of ``fill`` added up to ``capacity`` rows (a frame of a fixed-capacity
    trajectory: the slots not yet used); ``a`` itself when it is full."""
    if len(a) == capacity:
        return a
    full = np.full((capacity,) + a.shape[1:], fill, dtype=a.dtype)
    full[: len(a)] = a
    return full
