"""The avalanche: a pile at rest below its repose angle, then gravity turned by Δ above it.

Frame (docs/design.md): x horizontal, z up, the same rough base and wall as the
heap (:mod:`dem.heap`): open foot at x = 0, wall at x = L, the pile rising
toward the wall so that grains flow toward −x (``flow_direction = -1``) and are
removed once past the foot.

Schedule: the pile is made either as a heap (``build = "heap"``, the default:
a 20° wedge fed near the wall at ``avalanche.flux`` until its outflow matches
the inflow, as in :mod:`dem.heap`, then the feed stops) or as a wedge rising
from the foot to ``depth_d`` at the wall, poured from a loose lattice through a
viscous medium (``"pour"``). It then rests until no grain has moved faster
than ``avalanche.flow_speed`` for ``avalanche.stop_time`` (at most
``run.settle_time``). Its free-surface
angle α is then measured (least squares on the column tops between 0.15·L and
0.85·L) and gravity is turned by ``tilt = θ_r + Δ − α`` toward the foot, which
tilts the pile without moving a grain: the surface then makes θ_r + Δ with the
new horizontal. θ_r is ``repose_angle_deg``, or α itself when that is 0 (a
heap whose feed stopped rests at its repose angle). A stopped heap has a loose
surface layer and flows a few degrees above its rest angle; a poured wedge is
compacted and holds up to its maximum angle of stability (about 28–30° for
these disks), so it needs a large Δ and then empties most of the wedge. The
run records from the tilt until no grain has moved faster than
``avalanche.flow_speed`` for ``avalanche.stop_time`` (or ``run.record_time``),
one frame every ``avalanche.flow_record_interval`` while grains flow and every
``run.record_interval`` otherwise.

Gravity convention: ``gravity = g·(sin a, −cos a)`` in the fixed frame, with
``a = gravity_angle`` (rad). Here a = −tilt < 0: gravity leans toward −x, the
open foot, so the slope steepens. The coarse-graining stage rotates by a to
get the frame in which gravity is vertical.

``/parameters/geometry`` (SI, radians): ``kind``, ``g``, ``d``, ``density``,
``flow_direction`` (−1), ``build``, ``gravity_angle`` (a), ``tilt_angle``
(−a), ``repose_angle`` (θ_r used), ``delta`` (Δ), ``pile_angle`` (α measured
before the tilt), ``effective_angle`` (α − a = θ_r + Δ), ``tilt_time`` (s),
``base_z`` (0), ``base_length`` = ``wall_x`` = L, ``foot_x`` (0),
``removal_x``, ``wall_height``, ``wall_grain_diameter``; pour: ``depth``
(wedge height at the wall asked); heap: ``feed_flux`` (m²/s), ``feed_rate``
(grains/s), ``steady_reached``, ``steady_time`` (s).
"""
from __future__ import annotations

import math

import numpy as np

from dem.diagnostics import pile_surface_angle
from dem.engine import GrainSlots, Hook, Phase, Setup, ShapeCoefficients, draw_radii, make_space
from dem.errors import SceneError
from dem.heap import (POUR_DAMPING, SETTLED_PACKING, Feeder, Remover, SteadyDetector, build_base,
                      wedge_positions)
from dem.scene import mean_disk_area
from dem.skips import Skipper


class FlowMonitor:
    """Whether grains flow now, and whether the flow has stopped for ``stop_time``."""

    def __init__(self, flow_speed, stop_time):
        self.flow_speed, self.stop_time = flow_speed, stop_time
        self.flowing = True
        self.last_flow = 0.0

    def update(self, loop):
        _, vel, _ = loop.read()
        speed = np.hypot(vel[:, 0], vel[:, 1])
        with np.errstate(invalid="ignore"):
            self.flowing = bool(np.nanmax(speed, initial=0.0) > self.flow_speed)
        if self.flowing:
            self.last_flow = loop.t
        return self.flowing

    def stopped(self, loop):
        self.update(loop)
        return loop.phase_time >= self.stop_time and loop.t - self.last_flow >= self.stop_time


class _Schedule:
    """What the avalanche's phases do: make the pile, let it rest, tilt, watch the flow stop.

    Plain methods on one object rather than closures, so that a run pickles
    (checkpoints).
    """

    def __init__(self, scene, space, slots, skipper, monitor, geometry, L, H):
        a = scene.avalanche
        self.space, self.slots, self.skipper, self.monitor = space, slots, skipper, monitor
        self.geometry, self.L, self.H = geometry, L, H
        self.D, self.margin = a.depth_d, a.removal_margin_d
        self.repose = math.radians(a.repose_angle_deg)
        self.delta = math.radians(a.delta_deg)
        self.damping = scene.engine.damping
        self.tau = scene.tau
        self.flow_record_interval = a.flow_record_interval
        self.record_interval = scene.run.record_interval
        # the settle phase ends early once nothing has flowed for stop_time (the pile is
        # at rest: the tilt must not catch a pile still relaxing), at the latest after
        # settle_time
        self.settle_monitor = FlowMonitor(a.flow_speed, a.stop_time)
        self.feeder = None
        self.t = 0.0                     # loop time (τ), for the tilt

    def pour(self):
        self.space.damping = min(self.damping, POUR_DAMPING)

    def start_feed(self):
        self.space.damping = self.damping
        self.feeder.enabled = True

    def rest(self):
        self.space.damping = self.damping
        if self.feeder is not None:
            self.feeder.enabled = False

    def at_rest(self, loop):
        return self.settle_monitor.stopped(loop)

    def tilt(self):
        self.rest()
        slots, L = self.slots, self.L
        p = np.array([b.position if b is not None else (np.nan, np.nan) for b in slots.bodies])
        alpha = pile_surface_angle(p, slots.radius, 0.15 * L, 0.85 * L, bin_d=1.0)
        if not math.isfinite(alpha):
            alpha = math.atan2(self.D, L)
        theta_r = self.repose if self.repose > 0 else alpha
        tilt_angle = theta_r + self.delta - alpha
        ga = -tilt_angle
        self.space.gravity = (math.sin(ga), -math.cos(ga))
        self.skipper.wake()          # Pymunk does not wake sleeping grains when gravity turns
        self.geometry.update(gravity_angle=ga, tilt_angle=tilt_angle, pile_angle=alpha,
                             repose_angle=theta_r, effective_angle=alpha - ga,
                             tilt_time=self.t * self.tau)
        self.monitor.flowing, self.monitor.last_flow = True, self.t

    def stopped(self, loop):
        return self.monitor.stopped(loop)

    def clock(self, loop):           # remembers the loop time for the tilt
        self.t = loop.t

    def interval(self, loop):
        return self.flow_record_interval if self.monitor.flowing else self.record_interval

    def inside(self, p):
        """Which grains are within the domain (the watchdog's test)."""
        m = self.margin + 10.0
        return ((p[:, 0] > -m) & (p[:, 0] < self.L + 2.0)
                & (p[:, 1] > -m) & (p[:, 1] < self.H + 10.0))


def build(scene, rng) -> Setup:
    """Build the avalanche scene (grain units): make the pile, let it rest, tilt, record."""
    g, a, w, r_run = scene.grains, scene.avalanche, scene.walls, scene.run
    L, D = a.length_d, a.depth_d
    coeffs = ShapeCoefficients.from_scene(g, w)
    space = make_space(scene.engine)
    if a.build == "heap":
        H = L * math.tan(math.radians(40.0))
        top_line = (lambda x: math.tan(math.radians(20.0)) * x)
    else:
        H = 2 * D + 5.0
        top_line = (lambda x: D * x / L)
    base, n_base = build_base(space, coeffs, L, H, w.wall_grain_d)
    if n_base < 2:
        raise SceneError(f"{scene.path}: avalanche.length_d = {L:g} holds no rough base")
    slots = GrainSlots(space, coeffs)
    pos = wedge_positions(rng, L, top_line, g.size_max, height_factor=SETTLED_PACKING / 0.45)
    if len(pos) == 0:
        raise SceneError(f"{scene.path}: avalanche.depth_d = {D:g} is too shallow to hold a grain")
    slots.add(pos, draw_radii(rng, len(pos), g.size_min, g.size_max))

    dt = scene.engine.dt
    d, tau = g.diameter, scene.tau
    remover = Remover(slots, a.removal_margin_d, max(1, int(round(0.5 / dt))))
    skipper = Skipper(scene.skips, space, slots, dt)
    monitor = FlowMonitor(a.flow_speed, a.stop_time)
    delta = math.radians(a.delta_deg)
    geometry = dict(kind="avalanche", g=r_run.g, d=d, density=g.density, flow_direction=-1,
                    build=a.build, delta=delta, base_z=0.0, base_length=L * d,
                    wall_x=L * d, foot_x=0.0, removal_x=-a.removal_margin_d * d,
                    wall_height=H * d, wall_grain_diameter=w.wall_grain_d * d,
                    n_base_grains=n_base)
    if a.build == "pour":
        geometry["depth"] = D * d
    schedule = _Schedule(scene, space, slots, skipper, monitor, geometry, L, H)
    hooks = [remover.hook()]
    phases = []
    if a.build == "heap":
        rate = a.flux * SETTLED_PACKING / mean_disk_area(g)
        x_max = L - 1.0
        schedule.feeder = Feeder(space, slots, rng, scene, rate, x_max - 4.0, x_max, H + 3.0, 1.0)
        skipper.feeder = schedule.feeder
        steady = SteadyDetector(slots, schedule.feeder, a.steady_window, a.steady_tolerance,
                                geometry, tau)
        hooks.append(schedule.feeder.hook())
        geometry.update(feed_flux=a.flux * d * math.sqrt(r_run.g * d), feed_rate=rate / tau,
                        steady_reached=False, steady_time=math.nan)
        phases += [Phase("pour", 20.0, start=schedule.pour),
                   Phase("build", a.build_time, start=schedule.start_feed, until=steady),
                   Phase("settle", r_run.settle_time, start=schedule.rest,
                         until=schedule.at_rest)]
    else:
        phases += [Phase("settle", r_run.settle_time, start=schedule.pour,
                         until=schedule.at_rest)]
    hooks.append(Hook(1, schedule.clock))
    phases.append(Phase("avalanche", r_run.record_time, record=True, start=schedule.tilt,
                        until=schedule.stopped, record_interval=schedule.interval))

    return Setup(space=space, bodies=slots.bodies, radius=slots.radius, mass=slots.mass,
                 phases=phases, inside=schedule.inside,
                 max_speed=scene.watchdog.speed_factor * math.sqrt(2 * (H + L)),
                 geometry=geometry, slots=slots, hooks=hooks, extra_capacity=0,
                 skips=skipper, wall_bodies=(base, space.static_body))
