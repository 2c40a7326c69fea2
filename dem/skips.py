"""Skip what an open-pile scene (heap, avalanche) does not need: frozen deep grains, sleeping piles.

Pymunk puts a whole contact-connected group to sleep at once, so while a
surface layer flows almost no grain of a pile sleeps, and the solver still
iterates over every contact of the deep static part. Two skips, each switched
in the scene's ``[skips]`` table (grain units: speeds in √(g·d), times in τ):

- **freeze** (:class:`Freezer`): a grain that has been at rest (speed
  ``|v| + |ω|·r`` below ``freeze_speed``) for ``freeze_rest_time`` and lies
  deeper than ``freeze_depth_d`` below the free surface and farther than
  ``freeze_depth_d`` from any moving grain is frozen: its body is taken out
  of the space and replaced by a static circle at the same place on one
  static body (the frozen base), so it is out of the solver. A frozen grain
  within ``release_depth_d`` of a grain faster than ``release_speed`` (0, the
  default: ``freeze_speed``) or of the free surface, if the flow eroded down
  to it, is released: its static circle goes and its own body comes back, at
  rest, with the same id. The frozen depth follows the flow. Frozen grains
  stay in the trajectory (present, at their place, velocity zero); only the
  contacts between two frozen grains are no longer computed.

  Why creeping grains keep their neighbours dynamic (measured on the
  L = 100 d scenes, seeds 1-3, ``runs/bench/dem_skips.py``): below the
  flowing layer the pile creeps (median 0.005-0.02 √(g·d) at 10-20 d
  depth), and the creep sets the slope. Counting as moving only the grains
  faster than 0.1 √(g·d) (for freezing and release alike) froze two to three
  times as many grains and ran 1.5x as fast as without skips, but steepened
  the heap by 0.8° and the avalanche's final slope by 0.6° (seed scatter
  0.3°); 0.05 √(g·d) kept the heap's angle (seeds 2, 3) and ran no faster
  than the default. Freezing every grain deeper than 10 d would make a step
  4x cheaper, but the flowing layer of the fed heap (Q = 3 d·√(g·d)) reaches
  8-12 d: only 12-20 % of its grain-frames rest for ``freeze_rest_time``
  (``runs/bench/dem_skips.py`` measures it). At the avalanche's tilt the
  freezer releases almost every frozen grain (seed 1: 1276 of 2079 frozen
  at the tilt, 613 2 τ later, 285 after 10 τ, 37 after 30 τ): the pile
  deforms slowly down to its base as gravity turns. Holding them
  (``release_speed = 0.05``, the scene's ``flow_speed``) pinned the seed-1
  pile at the tilted angle, 21.8° with no outflow, where it avalanches down
  to 16.4° without skips.

  Why not ``body.body_type = STATIC``: Chipmunk then keeps arbiters between
  static and sleeping bodies with stale contacts (overlaps of several d that
  come back when the sleepers wake), and changing the type of a sleeping
  body crashes it. Removing and adding bodies and static shapes is the path
  Chipmunk itself uses and wakes what it must.
- **sleep** (:class:`Skipper`, :func:`configure_sleep`): once the whole pile
  rests, Pymunk sleeping with the scene's idle speed and time; a sleeping
  group wakes when something touches it. Sleeping and freezing never act at
  once (see :class:`Skipper` for the Chipmunk reason).

The passes read all bodies at once with ``pymunk.batch`` (through the loop's
:class:`~dem.engine.BodyReader`); only the grains that change state are
touched one by one.
"""
from __future__ import annotations

import math

import numpy as np
import pymunk

from dem.engine import Hook

# Columns of one grain diameter resolve the free surface of a pile to a grain.
SURFACE_BIN_D = 1.0


def configure_sleep(space, skips):
    """Set Pymunk sleeping from ``[skips]``: on with its thresholds, or off."""
    if skips.sleep:
        space.idle_speed_threshold = skips.sleep_speed
        space.sleep_time_threshold = skips.sleep_time
    else:
        space.sleep_time_threshold = math.inf


def surface_depth(pos, radius, bin_d=SURFACE_BIN_D):
    """Depth (d) of each grain below the free surface of its column (NaN rows: NaN).

    The free surface of a column of width ``bin_d`` is the top of its highest
    grain (centre height + radius).
    """
    ok = ~np.isnan(pos[:, 0])
    depth = np.full(len(pos), np.nan)
    if not ok.any():
        return depth
    x, z = pos[ok, 0], pos[ok, 1]
    col = np.floor(x / bin_d).astype(np.int64)
    c0 = col.min()
    col -= c0
    top = np.full(col.max() + 1, -np.inf)
    np.maximum.at(top, col, z + radius[ok])
    depth[ok] = top[col] - z
    return depth


class Freezer:
    """Freeze deep grains at rest into the static base and release them when the flow comes.

    Called by the :class:`Skipper` every ``freeze_interval``; :meth:`patch`
    fills the frozen grains' rows of every batch read.
    """

    def __init__(self, skips, slots, dt):
        self.skips = skips
        self.slots = slots
        self.dt = dt
        self.space = slots.space
        self.every = max(1, int(round(skips.freeze_interval / dt)))
        self.frozen = np.zeros(0, dtype=bool)
        self.rest = np.zeros(0)
        self.where = np.zeros((0, 2))         # position of each frozen grain (d)
        # slot -> (its static circle, the grain's own shape): a body out of the space
        # does not pickle its shapes, so the frozen grain's shape is kept here
        self.static = {}
        self.base = pymunk.Body(body_type=pymunk.Body.STATIC)
        self.space.add(self.base)
        self.n_freezes = 0
        self.n_releases = 0

    @property
    def n_frozen(self):
        return len(self.static)

    def _grow(self):
        n = self.slots.n_slots
        if len(self.frozen) < n:
            k = n - len(self.frozen)
            self.frozen = np.concatenate([self.frozen, np.zeros(k, dtype=bool)])
            self.rest = np.concatenate([self.rest, np.zeros(k)])
            self.where = np.concatenate([self.where, np.full((k, 2), np.nan)])

    def compacted(self, keep):
        """The slots were compacted (``GrainSlots.compact``): keep the state of the kept ones."""
        self._grow()
        new_of_old = {int(o): i for i, o in enumerate(keep)}
        self.static = {new_of_old[s]: c for s, c in self.static.items()}
        self.frozen = self.frozen[keep]
        self.rest = self.rest[keep]
        self.where = self.where[keep]

    def patch(self, pos, vel, ang):
        """Fill the rows of the frozen grains (absent from the space) in a batch read."""
        self._grow()
        f = self.frozen[: len(pos)]
        if f.any():
            pos[f] = self.where[: len(pos)][f]
            vel[f] = 0.0
            ang[f] = 0.0

    def freeze(self, s, x, z):
        self._grow()
        body = self.slots.bodies[s]
        body.activate()                   # wake its group: it loses a support
        shape = next(iter(body.shapes))
        self.space.remove(body, shape)
        c = pymunk.Circle(self.base, shape.radius, (float(x), float(z)))
        c.friction, c.elasticity = shape.friction, shape.elasticity
        self.space.add(c)
        self.static[s] = (c, shape)
        self.frozen[s] = True
        self.where[s] = (x, z)

    def release(self, s):
        c, shape = self.static.pop(s)
        self.space.remove(c)              # wakes the sleeping grains it held
        body = self.slots.bodies[s]
        x, z = self.where[s]
        body.position = (float(x), float(z))
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0
        self.space.add(body, shape)
        self.frozen[s] = False
        self.rest[s] = 0.0
        self.where[s] = np.nan

    def release_all(self):
        """Bring every frozen grain back (at rest)."""
        for s in list(self.static):
            self.release(s)
            self.n_releases += 1

    @staticmethod
    def _distance(pos, source, which, reach):
        """Distance (d) of the ``which`` grains to the nearest ``source`` grain (inf beyond ``reach``)."""
        dist = np.full(len(pos), np.inf)
        idx = np.flatnonzero(which)
        if idx.size and source.any():
            from scipy.spatial import cKDTree

            dist[idx] = cKDTree(pos[source]).query(pos[idx], k=1, distance_upper_bound=reach)[0]
        return dist

    def __call__(self, loop):
        self._grow()
        sk = self.skips
        pos, vel, ang = loop.read()
        n = len(pos)
        radius = self.slots.radius
        present = ~np.isnan(pos[:, 0])
        frozen = self.frozen[:n]
        dyn = present & ~frozen
        with np.errstate(invalid="ignore"):
            speed = np.hypot(vel[:, 0], vel[:, 1]) + np.abs(ang) * radius
            still = dyn & (speed < sk.freeze_speed)
            flowing = dyn & (speed > (sk.release_speed or sk.freeze_speed))
        moving = dyn & ~still
        rest = self.rest[:n]
        rest[still] += self.every * self.dt
        rest[~still] = 0.0
        depth = surface_depth(pos, radius)
        with np.errstate(invalid="ignore"):
            candidate = still & (rest >= sk.freeze_rest_time) & (depth > sk.freeze_depth_d)
            eroded = frozen & (depth < sk.release_depth_d)
        # distances to what moves, only for the grains that may change state
        near_moving = self._distance(pos, moving, candidate, sk.freeze_depth_d)
        near_flow = self._distance(pos, flowing, frozen, sk.release_depth_d)
        freeze = candidate & (near_moving > sk.freeze_depth_d)
        release = eroded | (frozen & (near_flow < sk.release_depth_d))
        if not (freeze.any() or release.any()):
            return
        for s in np.flatnonzero(release):
            self.release(s)
        for s in np.flatnonzero(freeze):
            self.freeze(s, pos[s, 0], pos[s, 1])
        self.n_releases += int(release.sum())
        self.n_freezes += int(freeze.sum())
        loop.invalidate()


class Skipper:
    """The skips of one run: the freezer while anything moves, Pymunk sleeping once all rests.

    Chipmunk keeps the arbiters of sleeping grains outside its cache; removing or
    adding bodies and static shapes next to them (what freezing, releasing and
    removal at the foot do) can leave those arbiters dangling, and they come back
    as contacts of many d between grains far apart when the sleepers wake. So the
    two skips never act at once: sleeping is switched on only once no grain has
    moved faster than ``sleep_speed`` for ``sleep_time`` (the pile is at rest;
    the freezer is then paused), and off again, every grain woken, as soon as one
    moves faster than ``freeze_speed`` (something hit the pile, gravity turned).
    """

    def __init__(self, skips, space, slots, dt):
        self.skips = skips
        self.space = space
        self.slots = slots
        self.dt = dt
        space.sleep_time_threshold = math.inf
        self.freezer = Freezer(skips, slots, dt) if skips.freeze else None
        self.asleep = False             # sleeping switched on (the pile rests)
        self.rest = 0.0
        self.every = max(1, int(round(skips.freeze_interval / dt)))
        self.n_sleep_periods = 0
        self.feeder = None              # the scene's feeder, if any (skips.freeze_while_fed)

    @property
    def hooks(self):
        return [Hook(self.every, self)] if (self.freezer is not None or self.skips.sleep) else []

    def __call__(self, loop):
        sk = self.skips
        if sk.sleep:
            _, vel, ang = loop.read()
            speed = np.hypot(vel[:, 0], vel[:, 1]) + np.abs(ang) * self.slots.radius
            vmax = float(np.nanmax(speed, initial=0.0))
            if self.asleep:
                if vmax > sk.freeze_speed:
                    self.wake()
            else:
                self.rest = self.rest + self.every * self.dt if vmax < sk.sleep_speed else 0.0
                if self.rest >= sk.sleep_time:
                    self.asleep = True
                    self.n_sleep_periods += 1
                    configure_sleep(self.space, sk)
        fed = self.feeder is not None and self.feeder.enabled
        if self.freezer is not None and not self.asleep and (sk.freeze_while_fed or not fed):
            self.freezer(loop)

    def wake(self):
        """Switch sleeping off and wake every grain (then the freezer may act again)."""
        self.space.sleep_time_threshold = math.inf
        self.wake_all()
        self.asleep = False
        self.rest = 0.0

    def compacted(self, keep):
        if self.freezer is not None:
            self.freezer.compacted(keep)

    @property
    def n_frozen(self):
        return self.freezer.n_frozen if self.freezer is not None else 0

    def patch(self, pos, vel, ang):
        if self.freezer is not None:
            self.freezer.patch(pos, vel, ang)

    def _awake_candidates(self):
        frozen = self.freezer.static if self.freezer is not None else {}
        return (b for s, b in enumerate(self.slots.bodies) if b is not None and s not in frozen)

    def n_sleeping(self):
        """Grains whose body sleeps now (a Python pass over the grains: only per frame)."""
        if not self.asleep:
            return 0
        return sum(1 for b in self._awake_candidates() if b.is_sleeping)

    def wake_all(self):
        """Wake every sleeping grain (gravity changed: Pymunk does not wake sleepers for that)."""
        for b in self._awake_candidates():
            b.activate()
