"""The heap: an open pile against a wall, fed near the wall at a steady bulk flux Q.

Frame (docs/design.md): x horizontal, z up. A rough base of fixed wall grains
(diameter ``walls.wall_grain_d``, touching, their tops at z = 0) runs from the
open foot at x = 0 to a smooth vertical wall at x = L. The pile rises toward
the wall, so grains flow toward −x (``flow_direction = -1``) and leave at the
foot, where they are removed from the simulation once ``removal_margin_d``
beyond it (the outflow).

Schedule: the base first carries a wedge at ``initial_angle_deg`` (grains from a
loose jittered lattice, poured through a viscous medium as in the drum so that
nothing overlaps on impact) that settles for ``run.settle_time``; then grains
are fed at the bulk flux Q (area of pile per unit time, voids included:
``rate = Q·φ/⟨π d²/4⟩`` grains per τ with φ = ``packing_fraction``), each
released ``drop_height_d`` above the pile at a random x of the feed zone
``[L − feed_gap − feed_width, L − feed_gap]`` and size from the scene's seed,
placed by sweeping the grain down the column (a Pymunk shape cast) so that it
never overlaps. The build ends when the outflow over the last
``steady_window`` matches the inflow within ``steady_tolerance`` (or after
``max_build_time``); ``run.warmup_time`` more, then ``run.record_time`` recorded.

``/parameters/geometry`` (SI): ``kind``, ``g``, ``d``, ``density``,
``flow_direction`` (−1), ``gravity_angle`` (0: gravity = g·(sin a, −cos a)),
``base_z`` (0, top of the base), ``base_length`` = ``wall_x`` = L, ``foot_x``
(0), ``removal_x`` (where grains leave), ``wall_height``, ``feed_flux`` Q
(m²/s), ``feed_rate`` (grains/s), ``feed_x_min``, ``feed_x_max``,
``packing_fraction``, ``wall_grain_diameter``, ``steady_reached``,
``steady_time`` (s, when the steady state was detected; recording starts
``run.warmup_time`` later: the first frame's time).

The pile. The run's state at the end of the build (the steady state detected) is
also the start of an avalanche of ``avalanche.build = "heap"``
(:func:`dem.avalanche.pile_scene`): :func:`pile_parameters` are the keys it depends
on, :func:`pile_key` their hash, under which :func:`dem.loop.simulate` keeps the
state (``piles``) for an avalanche to go on from.
"""
from __future__ import annotations

import functools
import math

import numpy as np
import pymunk

from dem.engine import POUR_DAMPING, GrainSlots, Hook, Phase, Setup, ShapeCoefficients, draw_radii, make_space
from dem.errors import SceneError
# the engine-neutral part (dem.geometry), imported back so that ``from dem.heap import ...`` works
from dem.geometry import (FEED_PILE_SPEED, FEED_TRIES, LATTICE_SPACING,  # noqa: F401
                          PILE_IGNORED, SETTLED_PACKING, SteadyDetector, feed_rate, pile_key,
                          pile_parameters, wedge_positions)
from dem.skips import Skipper

ALL = pymunk.ShapeFilter()


def build_base(space, coeffs, L, wall_height, wall_grain_d):
    """The rough base (grains on a static body, tops at z = 0, x in [0, L]) and the wall at x = L.

    Returns the static body and the number of base grains.
    """
    base = pymunk.Body(body_type=pymunk.Body.STATIC)
    space.add(base)
    rw = wall_grain_d / 2
    n = int(math.floor(L / wall_grain_d))
    for k in range(n):
        c = pymunk.Circle(base, rw, (rw + k * wall_grain_d, -rw))
        c.friction, c.elasticity = coeffs.wall_friction, coeffs.wall_elasticity
        space.add(c)
    t = 0.25   # the wall is a segment of radius t whose face is at x = L
    wall = pymunk.Segment(base, (L + t, -2 * rw), (L + t, wall_height + 2.0), t)
    wall.friction, wall.elasticity = coeffs.wall_friction, coeffs.wall_elasticity
    space.add(wall)
    return base, n


class Remover:
    """Remove the grains that left at the open foot (x < −margin, or fallen below the base)."""

    def __init__(self, slots, margin, every):
        self.slots, self.margin, self.every = slots, margin, every

    def hook(self):
        return Hook(self.every, self)

    def __call__(self, loop):
        pos, _, _ = loop.read()
        with np.errstate(invalid="ignore"):
            out = (pos[:, 0] < -self.margin) | (pos[:, 1] < -self.margin - 1.0)
        if out.any():
            self.slots.remove(np.flatnonzero(out))
            loop.invalidate()


class Feeder:
    """Insert grains at ``rate`` per τ in the feed zone, never overlapping (a shape cast down).

    A grain of the next radius is swept down the column at a random x from
    above everything; it is placed ``drop`` above where it would first touch
    the pile (grains still falling are passed through: stacking on them would
    build a tower of falling grains), after a point query has confirmed that
    nothing lies within its radius. If no
    place is found in a few tries the insertion waits a few steps (the debt
    is kept, so the mean rate is exact as long as the zone is not clogged:
    ``n_waits`` counts the waits).
    """

    TRIES = FEED_TRIES
    PILE_SPEED = FEED_PILE_SPEED    # √(g·d): slower grains are the pile's, faster ones fall
    BACKOFF = 5         # steps to wait after a failed insertion (the falling grain moves on)

    def __init__(self, space, slots, rng, scene, rate, x_min, x_max, top, drop):
        self.space, self.slots, self.rng = space, slots, rng
        self.size_min, self.size_max = scene.grains.size_min, scene.grains.size_max
        self.rate, self.x_min, self.x_max, self.top, self.drop = rate, x_min, x_max, top, drop
        self.dt = scene.engine.dt
        self.enabled = False
        self.due = 0.0
        self.min_gap = math.inf     # smallest gap to a neighbour at insertion (d)
        self._next_r = None
        self._wait = 0
        self.n_waits = 0
        self.z_surf = None

    def hook(self):
        return Hook(1, self)

    def _touch(self, x, r, z_from, z_to):
        """Height of the centre where a grain swept down at ``x`` first touches the pile, or None."""
        alpha = None
        for hit in self.space.segment_query((x, z_from), (x, z_to), r, ALL):
            b = hit.shape.body
            if (alpha is None or hit.alpha < alpha) and (
                    b.body_type != pymunk.Body.DYNAMIC or b.velocity.length < self.PILE_SPEED):
                alpha = hit.alpha
        return None if alpha is None else z_from + alpha * (z_to - z_from)

    def place(self, r):
        """A free position (d) for a grain of radius ``r``, or None."""
        for _ in range(self.TRIES):
            x = float(self.rng.uniform(self.x_min + r, self.x_max - r))
            z_touch = None
            if self.z_surf is not None:   # a short sweep about the last surface seen
                z_touch = self._touch(x, r, min(self.top, self.z_surf + self.drop + 4.0),
                                      self.z_surf - 4.0)
            if z_touch is None:
                z_touch = self._touch(x, r, self.top, -1.0)
            if z_touch is None:
                z_touch = r
            z = z_touch + self.drop
            if z > self.top:
                continue
            near = self.space.point_query_nearest((x, z), r + self.drop + 1.0, ALL)
            gap = near.distance - r if near is not None else math.inf
            if gap < 0:
                continue
            self.z_surf = z_touch
            self.min_gap = min(self.min_gap, gap)
            return x, z
        return None

    def __call__(self, loop):
        if not self.enabled:
            return
        self.due += self.rate * self.dt
        if self._wait > 0:
            self._wait -= 1
            return
        added = False
        while self.due >= 1.0:
            locked = self.slots.next_radius()     # drawn when recording started, or None
            if locked is not None:
                self._next_r = locked
            if self._next_r is None:
                self._next_r = float(draw_radii(self.rng, 1, self.size_min, self.size_max)[0])
            p = self.place(self._next_r)
            if p is None:
                self._wait = self.BACKOFF
                self.n_waits += 1
                break
            self.slots.add([p], [self._next_r])
            self._next_r = None
            self.due -= 1.0
            added = True
        if added:
            loop.invalidate()


class _Schedule:
    """What the heap's phases do: pour the wedge, then feed (picklable, for checkpoints)."""

    def __init__(self, space, feeder, damping, L, top, margin, record_feed):
        self.space, self.feeder, self.damping = space, feeder, damping
        self.L, self.top, self.margin, self.record_feed = L, top, margin, record_feed

    def pour(self):
        self.space.damping = min(self.damping, POUR_DAMPING)

    def start_feed(self):
        self.space.damping = self.damping
        self.feeder.enabled = True

    def inside(self, p):
        """Which grains are within the domain (the watchdog's test)."""
        m = self.margin + 10.0
        return ((p[:, 0] > -m) & (p[:, 0] < self.L + 2.0)
                & (p[:, 1] > -m) & (p[:, 1] < self.top + 10.0))

    def extra(self):
        """Slots still needed once recording starts: the feed to come, its backlog included."""
        return int(math.ceil(self.record_feed + self.feeder.due)) + 8


def build(scene, rng) -> Setup:
    """Build the heap scene (grain units): settle the wedge, build to steady state, record."""
    g, h, w, r_run = scene.grains, scene.heap, scene.walls, scene.run
    L = h.length_d
    H = h.wall_height_d or L * math.tan(math.radians(45.0))
    coeffs = ShapeCoefficients.from_scene(g, w)
    space = make_space(scene.engine)
    base, n_base = build_base(space, coeffs, L, H, w.wall_grain_d)
    slots = GrainSlots(space, coeffs)
    slots.draw_radii = functools.partial(draw_radii, rng, size_min=g.size_min,
                                         size_max=g.size_max)

    slope = math.tan(math.radians(h.initial_angle_deg))
    if slope > 0:
        pos = wedge_positions(rng, L, lambda x: slope * x, g.size_max,
                              height_factor=SETTLED_PACKING / 0.45)
        if len(pos):
            slots.add(pos, draw_radii(rng, len(pos), g.size_min, g.size_max))

    dt = scene.engine.dt
    rate = feed_rate(scene)
    x_max = L - h.feed_gap_d
    x_min = x_max - h.feed_width_d
    top = H + 2.0 + h.drop_height_d
    feeder = Feeder(space, slots, rng, scene, rate, x_min, x_max, top, h.drop_height_d)
    every = max(1, int(round(0.5 / dt)))
    remover = Remover(slots, h.removal_margin_d, every)
    skipper = Skipper(scene.skips, space, slots, dt)
    skipper.feeder = feeder

    d, tau = g.diameter, scene.tau
    geometry = dict(kind="heap", g=r_run.g, d=d, density=g.density, flow_direction=-1,
                    gravity_angle=0.0, base_z=0.0, base_length=L * d, wall_x=L * d, foot_x=0.0,
                    removal_x=-h.removal_margin_d * d, wall_height=H * d,
                    feed_flux=h.flux * d * math.sqrt(r_run.g * d), feed_rate=rate / tau,
                    feed_x_min=x_min * d, feed_x_max=x_max * d,
                    packing_fraction=h.packing_fraction, wall_grain_diameter=w.wall_grain_d * d,
                    n_base_grains=n_base, steady_reached=False, steady_time=math.nan,
                    steady_window=h.steady_window * tau, steady_tolerance=h.steady_tolerance)
    steady = SteadyDetector(slots, feeder, h.steady_window, h.steady_tolerance, geometry, tau)
    schedule = _Schedule(space, feeder, scene.engine.damping, L, top, h.removal_margin_d,
                         rate * r_run.record_time)
    phases = [Phase("settle", r_run.settle_time, start=schedule.pour),
              Phase("build", h.max_build_time, start=schedule.start_feed, until=steady),
              Phase("warm-up", r_run.warmup_time),
              Phase("record", r_run.record_time, record=True)]
    if r_run.settle_time == 0:
        schedule.pour()
    if h.max_build_time == 0:
        phases[2].start = schedule.start_feed
    if n_base < 2:
        raise SceneError(f"{scene.path}: heap.length_d = {L:g} holds no rough base")
    return Setup(space=space, bodies=slots.bodies, radius=slots.radius, mass=slots.mass,
                 phases=phases, inside=schedule.inside,
                 max_speed=scene.watchdog.speed_factor * math.sqrt(2 * top),
                 geometry=geometry, slots=slots, hooks=[feeder.hook(), remover.hook()],
                 extra_capacity=schedule.extra, skips=skipper,
                 wall_bodies=(base, space.static_body))


def pile_parts(setup):
    """The feeder, the remover and the skipper of a heap's :class:`~dem.engine.Setup`."""
    funcs = [h.func for h in setup.hooks]
    feeder = next(f for f in funcs if isinstance(f, Feeder))
    remover = next(f for f in funcs if isinstance(f, Remover))
    return feeder, remover, setup.skips
