"""The Pymunk engine: the space from the scene's knobs, grain creation, batch reads, watchdogs.

Everything here works in grain units: lengths in d, times in τ = √(d/g),
masses in ρ·d³ (a bead of diameter d has mass π/6). Gravity is 1.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pymunk
import pymunk.batch as batch

from dem.errors import WatchdogError
# the engine-neutral part (dem.grains), imported back so that ``from dem.engine import ...`` works
from dem.grains import (BEAD_MASS_FACTOR, BEAD_MOMENT_FACTOR, POUR_DAMPING,  # noqa: F401
                        SlotCapacity, check_no_overlap, draw_radii, kinetic_energy)


def make_space(engine, gravity=(0.0, -1.0)) -> pymunk.Space:
    """A Pymunk space set from ``[engine]`` (grain units)."""
    space = pymunk.Space(threaded=engine.threads > 1)
    if engine.threads > 1:
        space.threads = engine.threads
    space.gravity = gravity
    space.iterations = engine.iterations
    space.collision_slop = engine.collision_slop
    space.collision_bias = engine.collision_bias
    space.collision_persistence = engine.collision_persistence
    space.damping = engine.damping
    if engine.idle_speed_threshold > 0:
        space.idle_speed_threshold = engine.idle_speed_threshold
    space.sleep_time_threshold = engine.sleep_time_threshold
    if not space.threaded:        # the threaded space has its own (baseline) solver only
        space.solver_mode = (pymunk.SolverMode.AUTO if engine.solver == "auto"
                             else pymunk.SolverMode.BASELINE)
    if engine.spatial_index == "spatial_hash":
        space.use_spatial_hash(1.2, 4000)
    return space


@dataclasses.dataclass(frozen=True)
class ShapeCoefficients:
    """Per-shape friction and elasticity that give the scene's pair coefficients.

    Pymunk combines two shapes' friction and elasticity by multiplying them, so
    grain shapes get √μ_gg and wall shapes μ_gw/√μ_gg: a grain-grain pair then
    has μ_gg and a grain-wall pair μ_gw (the same for restitution).
    """
    grain_friction: float
    grain_elasticity: float
    wall_friction: float
    wall_elasticity: float

    @classmethod
    def from_scene(cls, grains, walls):
        gf, ge = math.sqrt(grains.friction), math.sqrt(grains.restitution)
        return cls(gf, ge, walls.friction / gf if gf else 0.0,
                   walls.restitution / ge if ge else 0.0)


def add_grains(space, positions, radii, coeffs):
    """Add one dynamic bead per row of ``positions`` (d); returns the bodies in slot order.

    The caller guarantees no overlap (``check_no_overlap``).
    """
    bodies = []
    for (x, y), r in zip(positions, radii):
        m = BEAD_MASS_FACTOR * r**3
        body = pymunk.Body(m, BEAD_MOMENT_FACTOR * m * r * r)
        body.position = (float(x), float(y))
        shape = pymunk.Circle(body, float(r))
        shape.friction = coeffs.grain_friction
        shape.elasticity = coeffs.grain_elasticity
        space.add(body, shape)
        bodies.append(body)
    return bodies


class BodyReader:
    """Read positions, velocities and angular velocities of the grains with ``pymunk.batch``.

    The batch output holds every body of the space, in the space's own order
    (static and kinematic bodies included; removing a body reorders it), so
    rows are matched to slots by body id. The permutation is recomputed only
    when the id column changes.
    """

    FIELDS = (batch.BodyFields.BODY_ID | batch.BodyFields.POSITION
              | batch.BodyFields.VELOCITY | batch.BodyFields.ANGULAR_VELOCITY)

    def __init__(self, space, bodies):
        self.space = space
        self._buf = batch.Buffer()
        layout = batch.get_body_layout(self.FIELDS)
        self._stride = layout.float_stride
        self._pos = layout[batch.BodyFields.POSITION][0]
        self._vel = layout[batch.BodyFields.VELOCITY][0]
        self._ang = layout[batch.BodyFields.ANGULAR_VELOCITY][0]
        self.set_bodies(bodies)

    def set_bodies(self, bodies):
        """Declare which body sits in each slot (None for an empty slot)."""
        self.set_ids(np.array([b.id if b is not None else -1 for b in bodies], dtype=np.int64))

    def set_ids(self, ids):
        """Declare the body id of each slot (-1 for an empty slot), without touching the bodies."""
        self.capacity = len(ids)
        self._slot_ids = np.array(ids, dtype=np.int64)
        self._last_ids = None

    def read(self):
        """Return ``(position (N,2), velocity (N,2), angular_velocity (N,))`` in slot order.

        Empty slots hold NaN.
        """
        self._buf.clear()
        batch.get_space_bodies(self.space, self.FIELDS, self._buf)
        ids = np.frombuffer(self._buf.int_buf(), dtype=np.uintp).astype(np.int64)
        flt = np.frombuffer(self._buf.float_buf(), dtype=np.float64).reshape(-1, self._stride)
        if self._last_ids is None or len(ids) != len(self._last_ids) \
                or not np.array_equal(ids, self._last_ids):
            self._last_ids = ids.copy()
            if len(ids) == 0:
                self._rows = np.full(self.capacity, -1)
            else:
                order = np.argsort(ids, kind="stable")
                sorted_ids = ids[order]
                k = np.minimum(np.searchsorted(sorted_ids, self._slot_ids), len(ids) - 1)
                found = (sorted_ids[k] == self._slot_ids) & (self._slot_ids >= 0)
                self._rows = np.where(found, order[k], -1)
        rows = self._rows
        present = rows >= 0
        pos = np.full((self.capacity, 2), np.nan)
        vel = np.full((self.capacity, 2), np.nan)
        ang = np.full(self.capacity, np.nan)
        r = rows[present]
        pos[present] = flt[r, self._pos:self._pos + 2]
        vel[present] = flt[r, self._vel:self._vel + 2]
        ang[present] = flt[r, self._ang]
        return pos, vel, ang


def max_overlap(space, _buf=batch.Buffer()):
    """Largest penetration depth over all contacts (d), from the arbiters' batch data."""
    _buf.clear()
    batch.get_space_arbiters(space, batch.ArbiterFields.DISTANCE_1
                             | batch.ArbiterFields.DISTANCE_2, _buf)
    dist = np.frombuffer(_buf.float_buf(), dtype=np.float64)
    return float(max(0.0, -dist.min())) if dist.size else 0.0


@dataclasses.dataclass
class Watchdog:
    """Stops a run whose energy explodes, whose grains overlap too much or escape.

    Each check raises :class:`WatchdogError` whose message names the likely cause
    and the knob to change.
    """
    max_overlap: float          # d
    max_speed: float            # √(g·d)
    inside: object              # callable(positions) -> bool mask
    dt: float
    iterations: int

    def check(self, pos, vel, overlap, t):
        if not np.all(np.isfinite(pos[~np.isnan(pos[:, 0])])):
            raise WatchdogError(
                f"t = {t:.4g} τ: grain positions are not finite: the integration blew up; "
                f"lower engine.dt (now {self.dt:g} τ) or raise engine.iterations "
                f"(now {self.iterations})")
        speed = np.sqrt(np.nansum(vel * vel, axis=1))
        vmax = float(np.nanmax(speed)) if speed.size else 0.0
        if vmax > self.max_speed:
            raise WatchdogError(
                f"t = {t:.4g} τ: a grain moves at {vmax:.3g} √(gd), faster than free fall "
                f"allows ({self.max_speed:.3g}): the kinetic energy exploded; lower engine.dt "
                f"(now {self.dt:g} τ) or raise engine.iterations (now {self.iterations})")
        if overlap > self.max_overlap:
            raise WatchdogError(
                f"t = {t:.4g} τ: grains overlap by {overlap:.3g} d (> watchdog.max_overlap = "
                f"{self.max_overlap:g} d): the contacts are too soft; lower engine.dt "
                f"(now {self.dt:g} τ), engine.collision_slop or raise engine.iterations "
                f"(now {self.iterations})")
        present = ~np.isnan(pos[:, 0])
        out = present & ~self.inside(pos)
        if out.any():
            raise WatchdogError(
                f"t = {t:.4g} τ: {int(out.sum())} grain(s) left the container: grains tunnel "
                f"through the wall; lower engine.dt (now {self.dt:g} τ) or raise "
                f"engine.iterations (now {self.iterations})")


@dataclasses.dataclass
class Phase:
    """A stretch of the schedule: ``start()`` is called when it begins.

    ``duration`` is the longest the phase lasts; ``until(loop)``, checked at
    every watchdog check, ends it early (a steady state reached, a flow
    stopped). ``record_interval`` overrides ``run.record_interval`` while the
    phase records: a number (τ) or ``callable(loop) -> τ`` asked after each
    frame (a finer interval while grains flow).
    """
    name: str
    duration: float             # τ
    record: bool = False
    start: object = None        # callable() or None
    until: object = None        # callable(loop) -> bool, or None
    record_interval: object = None  # τ, callable(loop) -> τ, or None


@dataclasses.dataclass
class Hook:
    """A per-step action of a scene: ``func(loop)`` after every ``every`` steps."""
    every: int
    func: object


@dataclasses.dataclass
class Setup:
    """What a scene builder hands to the engine loop (grain units).

    Scenes with a fixed set of grains give ``bodies``, ``radius`` and ``mass``;
    scenes where grains enter and leave give ``slots`` (a :class:`GrainSlots`,
    whose arrays then replace the three) and ``extra_capacity``, the most
    grains that can still be added once recording starts (the trajectory's
    capacity is fixed when its first frame is written). ``geometry`` may be
    completed by the phases until then (a steady-state time, a tilt time).
    """
    space: pymunk.Space
    bodies: list                # grain bodies in slot order
    radius: np.ndarray          # (N,) d
    mass: np.ndarray            # (N,) ρ·d³
    phases: list                # [Phase]
    inside: object              # callable(positions (N,2)) -> bool mask (N,)
    max_speed: float            # √(g·d), for the watchdog
    geometry: dict              # SI numbers for the file's /parameters/geometry
    slots: object = None        # GrainSlots or None (fixed grains)
    hooks: list = dataclasses.field(default_factory=list)   # [Hook]
    extra_capacity: object = 0  # int, or callable() -> int asked when recording starts
    skips: object = None        # a dem.skips.Skipper, or None
    wall_bodies: tuple = ()     # static bodies of the container (contacts: index -1)


class GrainSlots(SlotCapacity):
    """The grains of a run, by slot: body, radius, mass and a grain id unique over the run.

    Grains enter (:meth:`add`) and leave (:meth:`remove`); an empty slot holds
    ``None`` and id -1. New grains take new slots: a slot is never reused, so
    the trajectory's per-slot radius stays time-independent and the sizes of
    inserted grains are not biased by which grains left (large grains roll
    farther on a heap). :meth:`compact` drops the empty slots before the
    trajectory's capacity is fixed (:meth:`lock`); the counts ``inserted =
    present + removed`` hold at every step (grains of the initial fill count
    as inserted at t = 0).
    """

    def __init__(self, space, coeffs):
        self.space, self.coeffs = space, coeffs
        self.bodies = []
        self._radius = np.empty(0)
        self._id = np.empty(0, dtype=np.int64)
        self._bid = np.empty(0, dtype=np.int64)     # pymunk body id per slot, -1 if empty
        self.next_id = 0
        self.inserted = 0
        self.removed = 0
        self.capacity = None
        self.version = 0            # bumps whenever the set of bodies changes

    @property
    def n_slots(self):
        return len(self.bodies)

    @property
    def radius(self):
        return self._radius[: self.n_slots]

    @property
    def mass(self):
        return BEAD_MASS_FACTOR * self.radius**3

    @property
    def ids(self):
        return self._id[: self.n_slots]

    @property
    def body_ids(self):
        return self._bid[: self.n_slots]

    def add(self, positions, radii, velocities=None):
        """Add one bead per row of ``positions`` (d); returns their slots."""
        positions = np.asarray(positions, dtype=float).reshape(-1, 2)
        radii = np.asarray(radii, dtype=float).reshape(-1)
        k = len(radii)
        n0 = self.n_slots
        self._check_capacity(n0 + k)
        bodies = add_grains(self.space, positions, radii, self.coeffs)
        if velocities is not None:
            for b, v in zip(bodies, np.asarray(velocities, dtype=float).reshape(-1, 2)):
                b.velocity = (float(v[0]), float(v[1]))
        need = n0 + k
        if need > len(self._radius):
            size = max(need, 2 * len(self._radius), 64)
            self._radius = np.concatenate([self._radius, np.zeros(size - len(self._radius))])
            self._id = np.concatenate([self._id, np.full(size - len(self._id), -1, np.int64)])
            self._bid = np.concatenate([self._bid, np.full(size - len(self._bid), -1, np.int64)])
        self._radius[n0:need] = radii
        self._bid[n0:need] = [b.id for b in bodies]
        self._id[n0:need] = np.arange(self.next_id, self.next_id + k)
        self.next_id += k
        self.inserted += k
        self.bodies.extend(bodies)
        self.version += 1
        return np.arange(n0, need)

    def remove(self, slots):
        """Remove the grains in ``slots`` from the space (their slots stay, empty)."""
        for s in np.asarray(slots, dtype=int).reshape(-1):
            body = self.bodies[s]
            if body is None:
                continue
            self.space.remove(body, *body.shapes)
            self.bodies[s] = None
            self._id[s] = -1
            self._bid[s] = -1
            self.removed += 1
        self.version += 1

    def rebind(self):
        """Read the body ids again (Pymunk gives a restored body a new id)."""
        n = self.n_slots
        self._bid[:n] = [b.id if b is not None and i >= 0 else -1
                         for b, i in zip(self.bodies, self._id[:n])]
        self.version += 1

    def compact(self):
        """Drop the empty slots (before :meth:`lock`); returns the old slot of each new one."""
        if self.capacity is not None:
            raise RuntimeError("slots cannot be compacted once the capacity is locked")
        keep = np.flatnonzero(self.present)
        self.bodies = [self.bodies[i] for i in keep]
        self._radius = self._radius[keep].copy()
        self._id = self._id[keep].copy()
        self._bid = self._bid[keep].copy()
        self.version += 1
        return keep

    def lock(self, extra):
        """Fix the capacity at the present slots plus ``extra`` (:meth:`_lock_capacity`), the
        future radii drawn with ``draw_radii(n)``, set by the builder of a scene that
        inserts grains."""
        return self._lock_capacity(extra, getattr(self, "draw_radii", None))


#: the revision of what :class:`ContactReader` records for the same run: a simulation
#: that records contacts is cached under it (:func:`runs.pipeline._scene_settings`), so
#: that a change of the recorded forces makes those runs stale. 2: the impulse the solver
#: applied (a re-formed contact's seed subtracted), was Chipmunk's total impulse.
CONTACTS_REVISION = 2


class ContactReader:
    """Contacts of the grains, from ``pymunk.batch.get_space_arbiters`` (no Python callbacks).

    Each touching arbiter gives one contact: the slots a and b of the two
    grains (b = -1 for a wall or the base; a is always a grain), the force on a
    by b (the impulse the solver applied to it over the step divided by dt,
    grain units ρ·d³·g) and the contact point (d, the middle of the two surface
    points, averaged over the arbiter's contact points). Arbiters kept in
    Pymunk's cache after the shapes separated (``collision_persistence``) have
    no contact point and are skipped. Sleeping grains have no active arbiter,
    so a scene asking for contacts must not sleep (checked by the scene).

    The impulse applied is not always the arbiter's total impulse. A contact
    that separated at step s and touches again at step s + k, 2 ≤ k ≤
    ``collision_persistence``, finds its arbiter still in Chipmunk's cache: the
    arbiter is marked as a first contact and starts its accumulated impulses
    (jn, jt) from their values at step s (``cpArbiterUpdate``), but a first
    contact gets no warm start (``cpArbiterApplyCachedImpulse`` returns), so
    the solver applies only the final accumulated impulse minus those values,
    while ``cpArbiterTotalImpulse`` reports the whole of it (Munk2D
    ``src/cpArbiter.c``, ``src/cpSpaceStep.c``, as Chipmunk2D). In a flow, where
    contacts break and re-form within a few steps, that counted the contact
    forces 13 % too high against the weight they carry (incline-small at 22°);
    at rest no contact re-forms and the two agree. :meth:`remember` keeps the
    arbiters' (jn, jt) after the steps that can seed a re-formed contact (the
    ``collision_persistence`` − 1 steps before the one read, less the last);
    :meth:`read` subtracts them, along the contact's present normal, from the
    first contacts that match a remembered one (the same two bodies, the closest
    remembered normal within ``MATCH_ANGLE``). The engine loop remembers those
    steps before every frame (:mod:`dem.loop`).
    """

    F = batch.ArbiterFields
    FIELDS = (F.BODY_A_ID | F.BODY_B_ID | F.TOTAL_IMPULSE | F.IS_FIRST_CONTACT | F.NORMAL
              | F.CONTACT_COUNT | F.POINT_A_1 | F.POINT_B_1 | F.POINT_A_2 | F.POINT_B_2)
    #: a first contact is the re-formed remembered one if their normals are this close (°)
    MATCH_ANGLE = 30.0

    def __init__(self, space):
        self.space = space
        self.persistence = int(space.collision_persistence)
        self._buf = batch.Buffer()
        lay = batch.get_arbiter_layout(self.FIELDS)
        self._fs, self._is = lay.float_stride, lay.int_stride
        self._ia, self._ib = lay[self.F.BODY_A_ID][0], lay[self.F.BODY_B_ID][0]
        self._ic = lay[self.F.CONTACT_COUNT][0]
        self._if = lay[self.F.IS_FIRST_CONTACT][0]
        self._imp = lay[self.F.TOTAL_IMPULSE][0]
        self._nrm = lay[self.F.NORMAL][0]
        self._pts = [lay[f][0] for f in (self.F.POINT_A_1, self.F.POINT_B_1,
                                         self.F.POINT_A_2, self.F.POINT_B_2)]
        self._memory = []       # [(step, sorted body ids (n,2), normal (n,2), jn (n,), jt (n,))]

    def steps_to_remember(self):
        """The steps before a read, counted back from it, whose arbiters :meth:`remember` keeps."""
        return range(2, self.persistence + 1)

    def pending(self, step):
        """Whether the arbiters remembered by ``step`` may still seed a later read's contacts."""
        return any(m[0] > step - self.persistence for m in self._memory)

    def _arbiters(self):
        """Touching arbiters now: body ids (n,2), first flag, impulse, normal, point (n,2)."""
        self._buf.clear()
        batch.get_space_arbiters(self.space, self.FIELDS, self._buf)
        ints = np.frombuffer(self._buf.int_buf(), dtype=np.uintp).astype(np.int64)
        flt = np.frombuffer(self._buf.float_buf(), dtype=np.float64)
        ints = ints.reshape(-1, self._is)
        flt = flt.reshape(-1, self._fs)
        count = ints[:, self._ic]
        ok = count > 0
        ints, flt, count = ints[ok], flt[ok], count[ok]
        p = [flt[:, o:o + 2] for o in self._pts]
        two = (count >= 2)[:, None]
        point = np.where(two, 0.25 * (p[0] + p[1] + p[2] + p[3]), 0.5 * (p[0] + p[1]))
        ids = np.stack([ints[:, self._ia], ints[:, self._ib]], axis=1)
        return (ids, ints[:, self._if] != 0, flt[:, self._imp:self._imp + 2].copy(),
                flt[:, self._nrm:self._nrm + 2].copy(), point)

    @staticmethod
    def _components(imp, nrm):
        """(jn, jt) of impulses along the normal and its perpendicular (swap-invariant)."""
        return (imp * nrm).sum(axis=1), imp[:, 1] * nrm[:, 0] - imp[:, 0] * nrm[:, 1]

    def remember(self, step):
        """Keep the arbiters' accumulated impulses after ``step`` (the loop's step count)."""
        ids, _, imp, nrm, _ = self._arbiters()
        jn, jt = self._components(imp, nrm)
        self._memory = [m for m in self._memory if m[0] > step - self.persistence]
        self._memory.append((step, np.sort(ids, axis=1), nrm, jn, jt))

    def _seeds(self, step, ids, first, nrm):
        """(jn, jt) each first contact started from (0 for a new arbiter), shape (n,) each.

        A first contact's seed is the remembered arbiter of the same two bodies, from the
        steps ``step − collision_persistence`` to ``step − 2``, whose normal is within
        ``MATCH_ANGLE`` of its own (the latest such, then the closest): one grain's
        arbiters with two base grains have normals 60° or more apart, a re-formed
        contact's turns by a few degrees.
        """
        n = len(ids)
        jn0, jt0 = np.zeros(n), np.zeros(n)
        todo = np.flatnonzero(first)
        mem = [m for m in self._memory if step - self.persistence <= m[0] <= step - 2]
        if todo.size == 0 or not mem:
            return jn0, jt0
        mkey = np.concatenate([m[1] for m in mem])
        mnrm = np.concatenate([m[2] for m in mem])
        mjn, mjt = np.concatenate([m[3] for m in mem]), np.concatenate([m[4] for m in mem])
        mstep = np.concatenate([np.full(len(m[1]), m[0]) for m in mem])
        order = np.lexsort((mkey[:, 1], mkey[:, 0]))
        sk = mkey[order]
        q = np.sort(ids[todo], axis=1)
        left, right = _search_pairs(sk, q, "left"), _search_pairs(sk, q, "right")
        cos_min = math.cos(math.radians(self.MATCH_ANGLE))
        for j in np.flatnonzero(right > left):
            cand = order[left[j]:right[j]]
            # |cos|: the order of the two bodies, and so the normal's sign, may change
            c = np.abs(mnrm[cand] @ nrm[todo[j]])
            # the latest step the contact was there (it can be remembered at two), then the
            # closest normal
            k = int(np.argmax(np.where(c >= cos_min, 4.0 * mstep[cand] + c, -np.inf)))
            if c[k] >= cos_min:
                jn0[todo[j]], jt0[todo[j]] = mjn[cand[k]], mjt[cand[k]]
        return jn0, jt0

    def read(self, bodies, dt, step=None):
        """Return ``(slot_a, slot_b, force (n,2), point (n,2))`` for the grains in ``bodies``.

        ``step`` (the loop's step count) finds the remembered seeds of the re-formed
        contacts; without it, the arbiters' total impulses are returned as they are.
        """
        ids, first, imp, nrm, point = self._arbiters()
        if step is not None and self.persistence >= 2:
            jn0, jt0 = self._seeds(step, ids, first, nrm)
            # the seed's impulse along the present normal, in TOTAL_IMPULSE's own sign
            imp -= jn0[:, None] * nrm + jt0[:, None] * np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
        slot_ids = np.array([b.id if b is not None else -1 for b in bodies], dtype=np.int64)
        order = np.argsort(slot_ids, kind="stable")
        sorted_ids = slot_ids[order]

        def to_slot(ids):
            if len(sorted_ids) == 0:
                return np.full(len(ids), -1)
            k = np.minimum(np.searchsorted(sorted_ids, ids), len(sorted_ids) - 1)
            return np.where((sorted_ids[k] == ids) & (ids >= 0), order[k], -1)

        a, b = to_slot(ids[:, 0]), to_slot(ids[:, 1])
        force = imp / dt
        swap = a < 0                     # a wall as body A: make the grain a
        a, b = np.where(swap, b, a), np.where(swap, a, b)
        force = np.where(swap[:, None], -force, force)
        keep = a >= 0                    # wall-wall pairs cannot occur; be safe
        return a[keep], b[keep], force[keep], point[keep]


def _search_pairs(sorted_keys, q, side):
    """searchsorted of rows ``q`` (m,2) in the lexicographically sorted rows (n,2)."""
    lo = np.searchsorted(sorted_keys[:, 0], q[:, 0], side="left")
    hi = np.searchsorted(sorted_keys[:, 0], q[:, 0], side="right")
    out = np.empty(len(q), dtype=np.int64)
    for j in range(len(q)):
        out[j] = lo[j] + np.searchsorted(sorted_keys[lo[j]:hi[j], 1], q[j, 1], side=side)
    return out
