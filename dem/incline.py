"""The rough incline: a layer of grains on a base of glued grains, periodic along the slope.

Frame (docs/design.md, as the avalanche): the engine's x runs along the base,
z normal to it, and gravity is turned by the inclination θ toward −x:
``gravity = g·(sin a, −cos a)`` with ``a = gravity_angle = −θ``. Grains flow
toward −x (``flow_direction = -1``); the coarse-graining rotates by a to get
the frame where gravity is vertical, and :mod:`coarse_grain.rheology` reads the
layer in the engine's own slope-aligned frame.

The base is a row of wall grains (diameter ``walls.wall_grain_d``, centres
``incline.base_spacing``·wall_grain_d apart: touching at 1, as
:func:`dem.heap.build_base`; wider, deeper pockets), tops at z = 0, over one
period L = k·spacing·wall_grain_d, with one image grain beyond each end, so that
its pattern repeats across the seam at x = 0 ≡ L (:func:`base_grains`).

Periodicity (Pymunk has none). After every step (:class:`Seam`):

1. *Ghosts.* Each grain j within ``seam_margin_d`` of x = L is split into
   three bodies of a third of its mass each: itself, a shapeless carrier that
   cannot rotate, pinned to j's centre, and a ghost disk of j's radius pinned to
   the carrier at offset (−L, 0); a gear joint makes the ghost spin with j, and
   j and the ghost each keep half of j's moment. The ghost collides with the
   real grains only (a collision filter: not with the base, which j already
   touches, nor with other ghosts, whose grains already touch each other), so
   each pair of grains across the seam has exactly one contact, real grain i
   near x = 0 with ghost j. Chipmunk solves these contacts and the joints
   together, in the same iterations as every other contact: the seam carries
   forces as the bulk does. (A ghost set to j's velocity before each step and
   whose velocity change was given to j after it was tried first: the contact
   solver then sees the two halves of j apart within the step, and a settled
   pile on the seam overlapped by 0.06-0.16 d and never came to rest, against
   0.01 d and at rest for the pinned ghosts; measured on incline-small.)
2. *Wrap.* A grain whose centre is ``WRAP_HYSTERESIS`` beyond x = L is moved
   to x − L (one as far below x = 0 to x + L), keeping its velocity and spin
   (its ghost, if any, is removed first, its momentum kept). Grains live in
   [−¼, L + ¼) d; the ghosts of those above L − margin cover every pair across
   the seam as long as the margin exceeds a grain plus ¼ d.

Contacts with a ghost are recorded as wall contacts at their contact point
(``run.stresses``), so the coarse-grained contact stress within a grain of the
seam misses the ghost's half of the branch vector; :mod:`coarse_grain.rheology`
measures away from the seam, and compares the flow near the seam with the flow
far from it.

Schedule: the grains are poured from a loose lattice onto the base with
gravity normal to it, through a viscous medium (as the heap), for
``run.settle_time``; gravity is then turned by ``incline.start_angle_deg`` for
``incline.start_time`` (if set: a layer at rest starts flowing only above an
angle θ_start(H) higher than the θ_stop(H) at which a flow stops, Pouliquen
1999, so the h_stop of a flow is measured from a flowing layer), then by θ, and
the layer flows for up to
``incline.max_flow_time``, until its kinetic energy is steady or it has stopped
(:class:`SteadyFlow`); ``run.warmup_time`` more, then ``run.record_time``
recorded (a stopped layer records two frames and ends: it is a result, h_stop).

``/parameters/geometry`` (SI, radians): ``kind``, ``g``, ``d``, ``density``,
``flow_direction`` (−1), ``gravity_angle`` (−θ), ``incline_angle`` (θ),
``start_angle`` and ``start_duration`` (s),
``thickness`` (H asked), ``period`` (L), ``base_z`` (0), ``base_length`` (L),
``seam_x`` (L: the seam is at x = 0 ≡ L), ``seam_margin``,
``wall_grain_diameter``, ``base_spacing``, ``n_base_grains``, ``n_grains``,
``grain_mass_per_area`` (mean bead mass over mean disk area, kg/m²: the
ρ_grain of the inertial number in 2D), ``tilt_time`` (s), ``steady_reached``,
``steady_time`` (s), ``stopped``, ``stop_time`` (s), ``steady_drift`` (the
kinetic energy's trend over the window relative to its mean),
``steady_fluctuation`` (its standard deviation about the trend, relative).
"""
from __future__ import annotations

import math

import numpy as np
import pymunk

from dem.engine import (BEAD_MASS_FACTOR, BEAD_MOMENT_FACTOR, POUR_DAMPING, Hook, Phase, Setup,
                        GrainSlots, ShapeCoefficients, check_no_overlap, draw_radii, make_space)
from dem.errors import SceneError
# the engine-neutral part (dem.geometry), imported back so that ``from dem.incline import ...``
# works
from dem.geometry import SteadyFlow, base_grains, incline_geometry, layer_positions  # noqa: F401

#: collision categories: grains keep Pymunk's default filter (every category, every mask)
BASE_CATEGORY = 0b01
GHOST_CATEGORY = 0b10
#: what a ghost touches: anything in a category other than its own and the base's (the grains)
GHOST_FILTER = pymunk.ShapeFilter(categories=GHOST_CATEGORY,
                                  mask=pymunk.ShapeFilter.ALL_MASKS() ^ (BASE_CATEGORY | GHOST_CATEGORY))
BASE_FILTER = pymunk.ShapeFilter(categories=BASE_CATEGORY)
#: a grain is moved across the seam once it is this far beyond it (d): a grain
#: sitting on the seam would otherwise jump back and forth, every jump starting its
#: contacts afresh (without the warm start of Chipmunk's cached impulses)
WRAP_HYSTERESIS = 0.25


def build_periodic_base(space, coeffs, L, wall_grain_d, spacing=1.0):
    """The rough base (:func:`base_grains`) as circles of a static body; returns it and n."""
    base = pymunk.Body(body_type=pymunk.Body.STATIC)
    space.add(base)
    x, z, r, n = base_grains(L, wall_grain_d, spacing)
    for xk, zk, rk in zip(x, z, r):
        c = pymunk.Circle(base, float(rk), (float(xk), float(zk)))
        c.friction, c.elasticity = coeffs.wall_friction, coeffs.wall_elasticity
        c.filter = BASE_FILTER
        space.add(c)
    return base, n


class Seam:
    """The periodic seam at x = 0 ≡ L: ghosts tied to their grains, wrapping (module docstring)."""

    def __init__(self, space, slots, coeffs, L, margin):
        self.space, self.slots = space, slots
        self.coeffs, self.L, self.margin = coeffs, L, margin
        self.ghosts = {}        # slot -> (ghost, carrier, constraints)
        self.wraps = 0          # grains moved across the seam
        self.max_ghosts = 0

    def hook(self):
        return Hook(1, self)

    def _tie(self, j, x, z):
        """Split grain j into itself, a carrier and a ghost at (x − L, z), a third of its mass each."""
        b, r = self.slots.bodies[j], float(self.slots.radius[j])
        m = BEAD_MASS_FACTOR * r**3
        I = BEAD_MOMENT_FACTOR * m * r * r
        v, w = b.velocity, b.angular_velocity
        b.mass, b.moment = m / 3, I / 2
        ghost = pymunk.Body(m / 3, I / 2)
        carrier = pymunk.Body(m / 3, math.inf)
        ghost.position, carrier.position = (x - self.L, z), (x, z)
        for body in (ghost, carrier):
            body.velocity = v
        ghost.angular_velocity = w
        shape = pymunk.Circle(ghost, r)
        shape.friction, shape.elasticity = self.coeffs.grain_friction, self.coeffs.grain_elasticity
        shape.filter = GHOST_FILTER
        joints = (pymunk.PivotJoint(b, carrier, (0, 0), (0, 0)),
                  pymunk.PivotJoint(carrier, ghost, (-self.L, 0), (0, 0)),
                  pymunk.GearJoint(b, ghost, ghost.angle - b.angle, 1.0))
        for c in joints:
            c.collide_bodies = False
        self.space.add(ghost, shape, carrier, *joints)
        self.ghosts[j] = (ghost, carrier, joints)

    def _untie(self, j):
        ghost, carrier, joints = self.ghosts.pop(j)
        b, r = self.slots.bodies[j], float(self.slots.radius[j])
        m = BEAD_MASS_FACTOR * r**3
        # the three parts move together (to the joints' tolerance): keep the momentum
        p = b.mass * b.velocity + ghost.mass * ghost.velocity + carrier.mass * carrier.velocity
        L_ang = b.moment * b.angular_velocity + ghost.moment * ghost.angular_velocity
        self.space.remove(*joints, ghost, *ghost.shapes, carrier)
        b.mass, b.moment = m, BEAD_MOMENT_FACTOR * m * r * r
        b.velocity = p / m
        b.angular_velocity = L_ang / b.moment

    def __call__(self, loop):
        pos, _, _ = loop.read()
        x, h, L = pos[:, 0], WRAP_HYSTERESIS, self.L
        jump = np.flatnonzero((x >= L + h) | (x < -h))
        near = x > L - self.margin
        changed = False
        for j in [j for j in self.ghosts if not near[j] or j in jump]:
            self._untie(j)
            changed = True
        for j in jump:                                          # wrap
            b = self.slots.bodies[j]
            b.position = (x[j] - L if x[j] >= L + h else x[j] + L, pos[j, 1])
            # its contacts at the old place would be read (overlaps, stresses) before the
            # next step drops them: removing and adding the shape drops them now
            shapes = list(b.shapes)
            self.space.remove(*shapes)
            self.space.add(*shapes)
            self.wraps += 1
            changed = True
        for j in np.flatnonzero(near):
            if j not in self.ghosts and j not in jump:
                self._tie(j, x[j], pos[j, 1])
                changed = True
        self.max_ghosts = max(self.max_ghosts, len(self.ghosts))
        if changed:
            loop.invalidate()


class _Schedule:
    """What the incline's phases do (picklable, for checkpoints)."""

    def __init__(self, space, damping, theta, start_theta, L, top, steady, geometry, tau):
        self.space, self.damping, self.theta, self.start_theta = space, damping, theta, start_theta
        self.L, self.top, self.steady, self.geometry, self.tau = L, top, steady, geometry, tau
        self.t = 0.0

    def pour(self):
        self.space.damping = min(self.damping, POUR_DAMPING)

    def _turn(self, theta):
        self.space.damping = self.damping
        self.space.gravity = (math.sin(-theta), -math.cos(-theta))

    def start(self):
        self._turn(self.start_theta)

    def tilt(self):
        self._turn(self.theta)
        self.geometry.update(tilt_time=self.t * self.tau)

    def clock(self, loop):
        self.t = loop.t

    def record_done(self, loop):
        """A layer that stopped before recording ends the record at once (two frames)."""
        return self.steady.stopped

    def inside(self, p):
        """Which grains are within the domain (the watchdog's test)."""
        return (p[:, 0] > -2.0) & (p[:, 0] < self.L + 2.0) & (p[:, 1] > -2.0) & (p[:, 1] < self.top)


def build(scene, rng) -> Setup:
    """Build the incline scene (grain units): pour the layer, tilt, flow to steady, record."""
    from dem.scene import estimate_grain_count

    g, inc, w, r_run = scene.grains, scene.incline, scene.walls, scene.run
    L, H = inc.length_d, inc.thickness_d
    theta = math.radians(inc.angle_deg)
    coeffs = ShapeCoefficients.from_scene(g, w)
    space = make_space(scene.engine)
    base, n_base = build_periodic_base(space, coeffs, L, w.wall_grain_d, inc.base_spacing)
    n = estimate_grain_count(scene)
    pos = layer_positions(rng, L, n, g.size_max)
    if pos is None:
        raise SceneError(f"{scene.path}: incline.length_d = {L:g} holds no grain of "
                         f"{g.size_max:g} d")
    radius = draw_radii(rng, n, g.size_min, g.size_max)
    check_no_overlap(pos, radius)
    # grain slots (a fixed set) so that the trajectory opens at its first frame, once the
    # phases have completed the geometry (tilt, steady or stopped)
    slots = GrainSlots(space, coeffs)
    slots.add(pos, radius)
    bodies = slots.bodies
    mass = BEAD_MASS_FACTOR * radius**3
    top = float(pos[:, 1].max()) + 10.0 + 2 * H

    tau = scene.tau
    geometry = incline_geometry(scene, radius, n_base)
    seam = Seam(space, slots, coeffs, L, inc.seam_margin_d)
    steady = SteadyFlow(mass, radius, inc.steady_window, inc.steady_tolerance, inc.flow_speed,
                        inc.stop_time, geometry, tau)
    schedule = _Schedule(space, scene.engine.damping, theta, math.radians(inc.start_angle_deg),
                         L, top, steady, geometry, tau)
    phases = [Phase("settle", r_run.settle_time, start=schedule.pour),
              Phase("start", inc.start_time, start=schedule.start),
              Phase("flow", inc.max_flow_time, start=schedule.tilt, until=steady),
              Phase("warm-up", r_run.warmup_time),
              Phase("record", r_run.record_time, record=True, until=schedule.record_done)]
    if r_run.settle_time == 0:
        schedule.pour()
    return Setup(space=space, bodies=bodies, radius=radius, mass=mass, phases=phases,
                 slots=slots, extra_capacity=0, inside=schedule.inside,
                 max_speed=scene.watchdog.speed_factor * math.sqrt(2 * top),
                 geometry=geometry, hooks=[seam.hook(), Hook(1, schedule.clock)],
                 wall_bodies=(base, space.static_body))
