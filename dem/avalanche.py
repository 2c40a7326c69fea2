"""The avalanche: a pile at rest below its repose angle, then gravity turned by Δ above it.

Frame (docs/design.md): x horizontal, z up, the same rough base and wall as the
heap (:mod:`dem.heap`): open foot at x = 0, wall at x = L, the pile rising
toward the wall so that grains flow toward −x (``flow_direction = -1``) and are
removed once past the foot.

Schedule: the pile is made either as a heap (``build = "heap"``, the default:
the heap of :func:`pile_scene`, built by :mod:`dem.heap` itself until its outflow
matches the inflow, then the feed stops) or as a wedge rising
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
(grains/s), ``steady_reached``, ``steady_time`` (s), ``pile_key`` (the kept pile's
name, :func:`dem.heap.pile_key`).

The heap build is the heap scene's. :func:`pile_scene` is the heap it builds: the
avalanche's grains, walls, engine, seed, ``flux``, ``length_d``, ``steady_window``,
``steady_tolerance``, ``removal_margin_d``, ``build_time`` (as ``max_build_time``), a
20 τ pour (``run.settle_time``), the heap's feed zone [L − 5, L − 1] d, 1 d drop, 20°
wedge, φ = 0.82 and wall of height L, and the avalanche's ``[skips]`` with freezing
off: a fed heap is built without freezing (``heap.toml``: freezing it biased its
outflow and did not pay), the avalanche's freezer starts when the feed stops. The
engine loop (:func:`dem.loop.simulate`) runs that heap to the end of its build, or
takes the same pile kept by a heap run (the same :func:`dem.heap.pile_key`), and
:func:`build_on_pile` goes on from it: the feed stops, the pile rests, tilts, flows.
"""
from __future__ import annotations

import math

import numpy as np

from dem.diagnostics import pile_surface_angle
from dem.engine import GrainSlots, Hook, Phase, Setup, ShapeCoefficients, draw_radii, make_space
from dem.errors import SceneError
# the engine-neutral part (dem.geometry), imported back so that ``from dem.avalanche import ...``
# works
from dem.geometry import POUR_TIME, FlowMonitor, pile_scene  # noqa: F401
from dem.geometry import avalanche_geometry as _geometry
from dem.heap import POUR_DAMPING, SETTLED_PACKING, Remover, build_base, pile_parts, wedge_positions
from dem.skips import Skipper, configure_sleep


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
    """Build the avalanche scene of ``build = "pour"`` (grain units): pour, rest, tilt, record.

    A ``build = "heap"`` avalanche starts from its pile (:func:`build_on_pile`).
    """
    g, a, w, r_run = scene.grains, scene.avalanche, scene.walls, scene.run
    if a.build == "heap":
        raise ValueError("an avalanche of build = 'heap' goes on from its pile: "
                         "dem.loop.simulate builds it (avalanche.pile_scene, build_on_pile)")
    L, D = a.length_d, a.depth_d
    coeffs = ShapeCoefficients.from_scene(g, w)
    space = make_space(scene.engine)
    H = 2 * D + 5.0
    base, n_base = build_base(space, coeffs, L, H, w.wall_grain_d)
    if n_base < 2:
        raise SceneError(f"{scene.path}: avalanche.length_d = {L:g} holds no rough base")
    slots = GrainSlots(space, coeffs)
    pos = wedge_positions(rng, L, lambda x: D * x / L, g.size_max,
                          height_factor=SETTLED_PACKING / 0.45)
    if len(pos) == 0:
        raise SceneError(f"{scene.path}: avalanche.depth_d = {D:g} is too shallow to hold a grain")
    slots.add(pos, draw_radii(rng, len(pos), g.size_min, g.size_max))

    dt = scene.engine.dt
    remover = Remover(slots, a.removal_margin_d, max(1, int(round(0.5 / dt))))
    skipper = Skipper(scene.skips, space, slots, dt)
    geometry = _geometry(scene, L, H, n_base)
    geometry["depth"] = D * g.diameter
    schedule = _Schedule(scene, space, slots, skipper, FlowMonitor(a.flow_speed, a.stop_time),
                         geometry, L, H)
    phases = [Phase("settle", r_run.settle_time, start=schedule.pour, until=schedule.at_rest)]
    return _setup(scene, schedule, phases, [remover.hook()], (base, space.static_body))


def _setup(scene, schedule, phases, hooks, wall_bodies):
    """The Setup of the phases after the pile is made: ``phases``, then the tilt and record."""
    hooks = list(hooks) + [Hook(1, schedule.clock)]
    phases = list(phases) + [Phase("avalanche", scene.run.record_time, record=True,
                                   start=schedule.tilt, until=schedule.stopped,
                                   record_interval=schedule.interval)]
    H, L, slots = schedule.H, schedule.L, schedule.slots
    return Setup(space=schedule.space, bodies=slots.bodies, radius=slots.radius, mass=slots.mass,
                 phases=phases, inside=schedule.inside,
                 max_speed=scene.watchdog.speed_factor * math.sqrt(2 * (H + L)),
                 geometry=schedule.geometry, slots=slots, hooks=hooks, extra_capacity=0,
                 skips=schedule.skipper, wall_bodies=wall_bodies)


def build_on_pile(scene, pile) -> Setup:
    """The avalanche ``scene`` going on from ``pile``, the Setup of its heap at the end of the build.

    ``pile`` is :func:`pile_scene`'s heap as :func:`dem.heap.build` made it and the
    loop stepped it (restored from a pickle). Its space, grains, feeder and remover go
    on; the skipper is the avalanche's own (``[skips]``), with the pile's sleeping
    state. Phases: the feed stops and the pile rests (``settle``), then the tilt.
    """
    a = scene.avalanche
    feeder, remover, pile_skipper = pile_parts(pile)
    space, slots, geo = pile.space, pile.slots, pile.geometry
    L, H = a.length_d, geo["wall_height"] / geo["d"]
    skipper = Skipper(scene.skips, space, slots, scene.engine.dt)
    skipper.feeder = feeder
    if pile_skipper is not None:
        skipper.rest, skipper.n_sleep_periods = pile_skipper.rest, pile_skipper.n_sleep_periods
        if pile_skipper.asleep:
            skipper.asleep = True
            configure_sleep(space, scene.skips)
    geometry = _geometry(scene, L, H, geo["n_base_grains"])
    # the pile's grains, g and flux are the avalanche's (dem.heap.pile_parameters): its SI
    # numbers are the avalanche's
    geometry.update({k: geo[k] for k in ("feed_flux", "feed_rate", "steady_reached",
                                         "steady_time", "steady_outflow_ratio") if k in geo})
    schedule = _Schedule(scene, space, slots, skipper, FlowMonitor(a.flow_speed, a.stop_time),
                         geometry, L, H)
    schedule.feeder = feeder
    phases = [Phase("settle", scene.run.settle_time, start=schedule.rest, until=schedule.at_rest)]
    return _setup(scene, schedule, phases, pile.hooks, pile.wall_bodies)

