"""Checkpoints: the whole state of a run in one file, so that a killed run can go on.

A checkpoint holds a pickled :class:`dem.loop.RunState`: the scene, the Pymunk
space (bodies, shapes, cached contacts), the scene's own objects (feeder,
freezer, monitors), the random generator, the loop's counters and how many
trajectory frames were written. The file is::

    granular-surface-flows checkpoint\\n      (magic line)
    {"format": 1, "versions": {...}, ...}\\n   (one JSON line: the header)
    <pickle protocol 5>                       (the state)

The header is read without unpickling anything, so a checkpoint from another
Pymunk (a pickled space does not restore in another version), Python, NumPy or
suite version is refused with a message before any of its bytes are trusted; it
also holds the SHA-256 and size of the pickle, so a damaged file is refused
too. A checkpoint is a pickle: load only the ones you made (as with any pickle).

Files are written to a temporary name, synced and renamed, so a kill at any
moment leaves the previous checkpoint or the new one, never half of one.

A kept pile (:mod:`dem.loop`, ``pile-<key>.pickle``) is a checkpoint of a heap at the
end of its build, its header holding ``kind = "pile"``, the ``key`` and the
``parameters`` it was made with (:func:`dem.heap.pile_parameters`); :class:`PileLock`
lets one run at a time build or take a pile of a key.

Pymunk 7.4 pickles a space in O(N²): for each cached contact it rebuilds maps
of all the space's bodies and shapes (``pymunk.arbiter._arbiter_to_dict``).
:func:`dumps` hands that function a view holding just the contact's two shapes,
which gives the same bytes (tested) in linear time: 36 s → 0.95 s at 8000 grains
on this machine (``avalanche bench dem --parts size,checkpoint``).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import pickle
import sys
from pathlib import Path

from dem.atomic import dumps_json, write_atomic
from dem.errors import CheckpointError

MAGIC = b"granular-surface-flows checkpoint\n"
#: raised when the pickled state changes shape within one suite version
#: (2: the loop's per-phase clock, the skipper's feeder; 3: the run's pile record and
#: the scene whose pile it builds)
FORMAT = 3
FILENAME = "checkpoint.pickle"


class _TwoShapes:
    """What ``_arbiter_to_dict`` reads of a space, restricted to one contact's two shapes."""

    __slots__ = ("bodies", "shapes")

    def __init__(self, shapes):
        self.bodies = ()
        self.shapes = shapes


@contextlib.contextmanager
def _linear_space_pickling():
    """Make Pymunk's ``Space.__getstate__`` linear in the number of contacts (see the module).

    Without Pymunk imported there is no space to pickle (a LAMMPS run's state): nothing is
    patched, and Pymunk is not imported for it."""
    if "pymunk" not in sys.modules:
        yield
        return
    import pymunk.space as pspace

    original = getattr(pspace, "_arbiter_to_dict", None)
    if original is None:    # another Pymunk layout: keep its own (slow but right) path
        yield
        return
    by_space = {}

    def arbiter_to_dict(arbiter, space):
        shapes = by_space.get(id(space))
        if shapes is None:
            shapes = by_space[id(space)] = {s._shape: s for s in space.shapes}
        return original(arbiter, _TwoShapes((shapes[arbiter.a], shapes[arbiter.b])))

    pspace._arbiter_to_dict = arbiter_to_dict
    try:
        yield
    finally:
        pspace._arbiter_to_dict = original


def dumps(state) -> bytes:
    """Pickle a run state (linear-time space pickling)."""
    with _linear_space_pickling():
        return pickle.dumps(state, protocol=5)


def loads(payload: bytes):
    """Unpickle a run state (the caller calls its ``restored()``)."""
    return pickle.loads(payload)


def save(path, payload: bytes, **header):
    """Write a checkpoint atomically: temporary file, fsync, rename, fsync of the directory."""
    path = Path(path)
    head = dict(format=FORMAT, sha256=hashlib.sha256(payload).hexdigest(), size=len(payload),
                **header)

    def write(fh):
        fh.write(MAGIC)
        fh.write(dumps_json(head, sort_keys=True).encode() + b"\n")
        fh.write(payload)

    write_atomic(path, write, binary=True, sync=True)


def _split(path):
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no checkpoint there") from None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {e.strerror}") from None
    if not data.startswith(MAGIC):
        raise CheckpointError(f"{path}: not a checkpoint of this suite")
    end = data.find(b"\n", len(MAGIC))
    try:
        head = json.loads(data[len(MAGIC):end])
        if not isinstance(head, dict):
            raise ValueError
    except ValueError:
        raise CheckpointError(f"{path}: damaged checkpoint (its header does not parse)") from None
    return head, data[end + 1:]


def read_header(path) -> dict:
    """The header of a checkpoint (nothing unpickled)."""
    return _split(path)[0]


def load(path, versions: dict):
    """Read and check a checkpoint; return ``(header, payload)``.

    ``versions`` are this installation's (:func:`dem.loop.versions`); any
    difference from the recorded ones is refused, naming each.
    """
    head, payload = _split(path)
    if head.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {head.get('format')!r}; this suite "
                              f"reads format {FORMAT}")
    recorded = head.get("versions", {})
    diff = [f"{k.removesuffix('_version')} {recorded.get(k)} (here {v})"
            for k, v in versions.items() if recorded.get(k) != v]
    if diff:
        raise CheckpointError(
            f"{path}: written with " + ", ".join(diff) + ": a Pymunk space pickled by one "
            "version does not restore in another, and the run would not continue bit for "
            "bit; resume with the versions it was made with, or start the run again "
            "(avalanche simulate ... --force)")
    if len(payload) != head.get("size") or hashlib.sha256(payload).hexdigest() != head.get(
            "sha256"):
        raise CheckpointError(f"{path}: damaged checkpoint (its contents do not match the "
                              "checksum in its header)")
    return head, payload


def pile_path(piles, key) -> Path:
    """Where the pile of ``key`` is kept in the directory ``piles``."""
    return Path(piles) / f"pile-{key}.pickle"


class PileLock:
    """An exclusive advisory lock (POSIX ``flock``) beside the pile at ``path``.

    A heap that builds a pile holds it until the pile is kept; an avalanche that needs
    the pile waits for it (``blocking``), so that the same pile is not built twice at
    once. The lock goes with the process that held it (a killed run frees it).
    """

    def __init__(self, path):
        self.path = Path(path).with_suffix(".lock")
        self._fh = None

    def acquire(self, blocking=True) -> bool:
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            fh.close()
            return False
        self._fh = fh
        return True

    def release(self):
        import fcntl

        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()
