"""Engine-neutral scene parts: initial positions, bases, rates, geometry keys, phase detectors.

What the Pymunk scenes (:mod:`dem.drum`, :mod:`dem.heap`, :mod:`dem.avalanche`,
:mod:`dem.incline`) and the LAMMPS ones (:mod:`dem.lammps_drum`,
:mod:`dem.lammps_heap`, :mod:`dem.lammps_incline`) share: the random draws of the
initial grains (:func:`fill_positions`, :func:`wedge_positions`,
:func:`layer_positions`), the incline's base (:func:`base_grains`), the heap's feed
rate and pile key, the ``/parameters/geometry`` of the incline and the avalanche,
and the tests that end a phase early on the grains' state alone
(:class:`SteadyDetector`, :class:`SteadyFlow`, :class:`FlowMonitor`). Pure numpy and
math on the scene's keys; it imports no Pymunk. The scene modules import these names
back (``from dem.heap import wedge_positions`` still works).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections import deque

import numpy as np

from dem.grains import BEAD_MASS_FACTOR, kinetic_energy
from dem.scene import drum_lattice, mean_disk_area


# --------------------------------------------------------------------------- drum
def omega(scene):
    """Rotation rate in grain units (1/τ), from the Froude number."""
    return math.sqrt(scene.drum.froude / (scene.drum.diameter_d / 2))


def fill_positions(rng, R, n, size_max):
    """``n`` lattice sites inside a disk of radius ``R`` (d), lowest first, jittered.

    A triangular lattice of spacing 1.05·size_max leaves a gap of at least
    0.05·size_max between any two grains, so the jitter (a quarter of the gap)
    cannot create an overlap.
    """
    gap = 1.05 * size_max - size_max  # as the lattice computes it (the jitter's bits)
    pts = drum_lattice(R, size_max)
    if len(pts) < n:
        return None
    pts = pts[np.lexsort((pts[:, 0], pts[:, 1]))][:n]
    return pts + rng.uniform(-gap / 4, gap / 4, size=pts.shape)



# --------------------------------------------------------------------------- heap
#: loose lattice spacing in grain sizes: φ ≈ 0.45, jitter ±0.15 d, so the pour is disordered
LATTICE_SPACING = 1.3
#: bulk packing fraction of a settled pile of slightly polydisperse frictional disks
SETTLED_PACKING = 0.82
#: the heap's feeder (:class:`dem.heap.Feeder`, :class:`dem.lammps_heap.Heap`): tries per
#: grain at random x before the insertion waits, and the speed (√(g·d)) below which a
#: grain belongs to the pile (faster ones are falling)
FEED_TRIES = 8
FEED_PILE_SPEED = 0.5


def wedge_positions(rng, L, top, size_max, height_factor=1.0):
    """Jittered loose-lattice sites under the surface ``z = height_factor·top(x)``, 0 < x < L.

    The lattice of spacing ``LATTICE_SPACING·size_max`` leaves a gap of at least
    0.3·size_max between grains; the jitter (a quarter of the gap each way)
    cannot create an overlap. Poured at φ ≈ 0.45, the wedge settles to
    φ ≈ 0.82: ``height_factor`` = 0.82/0.45 makes the settled pile about
    ``top(x)`` high.
    """
    s = LATTICE_SPACING * size_max
    gap = s - size_max
    hmax = height_factor * float(np.max(top(np.array([0.0, L]))))
    rows = np.arange(0.5 * s, hmax + s, s * math.sqrt(3) / 2)
    pts = []
    for k, z in enumerate(rows):
        xs = np.arange(0.5 * s, L - 0.5 * s, s) + (s / 2 if k % 2 else 0.0)
        xs = xs[xs < L - 0.5 * s]
        zz = np.full_like(xs, z)
        keep = zz + 0.5 * s <= height_factor * top(xs)
        pts.append(np.column_stack([xs[keep], zz[keep]]))
    pts = np.concatenate(pts) if pts else np.zeros((0, 2))
    return pts + rng.uniform(-gap / 4, gap / 4, size=pts.shape)


class SteadyDetector:
    """The build ends when the outflow over the last ``window`` τ matches the inflow."""

    def __init__(self, slots, feeder, window, tolerance, geometry, tau):
        self.slots, self.feeder = slots, feeder
        self.window, self.tolerance = window, tolerance
        self.geometry, self.tau = geometry, tau
        self.history = deque()
        self.ratio = math.nan

    def __call__(self, loop):
        t = loop.t
        self.history.append((t, self.slots.inserted, self.slots.removed))
        while len(self.history) > 1 and self.history[1][0] <= t - self.window:
            self.history.popleft()
        t0, ins0, rem0 = self.history[0]
        if t - t0 < self.window - 1e-9:
            return False
        inflow = self.slots.inserted - ins0
        outflow = self.slots.removed - rem0
        self.ratio = outflow / inflow if inflow else math.nan
        if inflow > 0 and abs(self.ratio - 1.0) <= self.tolerance:
            self.geometry.update(steady_reached=True, steady_time=t * self.tau,
                                 steady_outflow_ratio=self.ratio)
            return True
        return False


def feed_rate(scene):
    """Grains per τ for the bulk flux Q = ``heap.flux`` (d²/τ)."""
    return scene.heap.flux * scene.heap.packing_fraction / mean_disk_area(scene.grains)


#: what the state at the end of the build does not depend on, and why: it acts after
#: the build (warm-up, recording, its frames and contacts, the replicas), only bounds
#: the build (``max_build_time``: a kept pile says how long its build took, and a run
#: with a shorter limit does not take it) or only stops a run that blew up (the
#: watchdog's limits: a pile is kept by a run that did not blow up, and it records its
#: largest overlap). The name, text and path of the file are not physics.
PILE_IGNORED = {"run": ("warmup_time", "record_time", "record_interval", "fields", "stresses",
                        "replicas"),
                "heap": ("max_build_time",), "watchdog": ("max_overlap", "speed_factor")}


def pile_parameters(scene) -> dict:
    """The keys of a heap ``scene`` that make its state at the end of the build.

    A flat ``{"table.key": value}``: the seed, every key of ``[grains]``, ``[walls]``
    and ``[engine]`` (the contact physics and the solver's order of work), of
    ``[heap]`` but ``max_build_time`` (the wall height as built: ``wall_height_d`` = 0
    is L), ``run.g``, ``run.settle_time`` (the pour), ``run.checkpoint_interval`` (a
    run goes on from its restored checkpoints: they are part of the trajectory),
    ``watchdog.check_interval`` (the steady state is detected at the checks) and the
    ``[skips]`` that act while it builds: all of them when it freezes, else only
    ``sleep`` with its thresholds and the pass that sleeps (``freeze_speed`` wakes a
    sleeping pile, ``freeze_interval`` times the pass). ``grains.diameter``,
    ``density`` and ``run.g`` do not enter the integration (grain units) but make
    another physical pile. Everything else (:data:`PILE_IGNORED`) acts after the build.
    """
    out = {"scene.seed": scene.scene.seed}
    for table in ("grains", "walls", "engine", "heap"):
        for k, v in dataclasses.asdict(getattr(scene, table)).items():
            if k not in PILE_IGNORED.get(table, ()):
                out[f"{table}.{k}"] = v
    h = scene.heap
    out["heap.wall_height_d"] = h.wall_height_d or h.length_d * math.tan(math.radians(45.0))
    sk = scene.skips
    if sk.freeze:
        skips = dataclasses.asdict(sk)
    else:
        skips = dict(freeze=False, sleep=sk.sleep)
        if sk.sleep:
            skips.update(sleep_speed=sk.sleep_speed, sleep_time=sk.sleep_time,
                         freeze_speed=sk.freeze_speed, freeze_interval=sk.freeze_interval)
    out.update({f"skips.{k}": v for k, v in skips.items()})
    out.update({"run.g": scene.run.g, "run.settle_time": scene.run.settle_time,
                "run.checkpoint_interval": scene.run.checkpoint_interval,
                "watchdog.check_interval": scene.watchdog.check_interval})
    return out


def pile_key(scene) -> str:
    """The hash of :func:`pile_parameters` (16 hex digits): the name of the kept pile."""
    text = json.dumps(pile_parameters(scene), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]



# --------------------------------------------------------------------------- avalanche
#: τ of pouring the 20° wedge through the viscous medium before the feed starts
POUR_TIME = 20.0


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


def pile_scene(scene):
    """The heap scene whose build makes the pile of avalanche ``scene`` (None: ``build = "pour"``).

    See :mod:`dem.avalanche` for what it takes from the avalanche; the other heap keys are
    the heap's defaults, the ``[run]`` keys after the build do not act.
    """
    from dem.scene import Heap, SceneInfo

    a = scene.avalanche
    if a.build != "heap":
        return None
    heap = Heap(length_d=a.length_d, flux=a.flux, steady_window=a.steady_window,
                steady_tolerance=a.steady_tolerance, max_build_time=a.build_time,
                removal_margin_d=a.removal_margin_d, packing_fraction=SETTLED_PACKING,
                initial_angle_deg=20.0)
    return dataclasses.replace(
        scene, scene=SceneInfo(kind="heap", name=f"{scene.name}-pile", seed=scene.scene.seed),
        heap=heap, avalanche=type(a)(), run=dataclasses.replace(scene.run, settle_time=POUR_TIME),
        skips=dataclasses.replace(scene.skips, freeze=False), text="", changes={})


def avalanche_geometry(scene, L, H, n_base):
    """``/parameters/geometry`` of an avalanche on a base of ``n_base`` grains, L long, its
    wall H high (d; SI in the dict); the tilt and the build fill in the rest."""
    g, a, d = scene.grains, scene.avalanche, scene.grains.diameter
    return dict(kind="avalanche", g=scene.run.g, d=d, density=g.density, flow_direction=-1,
                build=a.build, delta=math.radians(a.delta_deg), base_z=0.0, base_length=L * d,
                wall_x=L * d, foot_x=0.0, removal_x=-a.removal_margin_d * d,
                wall_height=H * d, wall_grain_diameter=scene.walls.wall_grain_d * d,
                n_base_grains=n_base)



# --------------------------------------------------------------------------- incline
def base_grains(L, wall_grain_d, spacing=1.0):
    """The base's wall grains over one period, and one image beyond each end: ``(x, z, r, n)``.

    Grain k of the n = L/(spacing·d_w) in a period sits at x = (k + ½)·spacing·d_w
    with its top at z = 0; the images of the last grain at x < 0 and of the first
    at x > L continue the pattern across the seam (every engine builds this base).
    """
    pitch = spacing * wall_grain_d
    n = int(round(L / pitch))
    x = (np.arange(-1, n + 1) + 0.5) * pitch
    rw = wall_grain_d / 2
    return x, np.full_like(x, -rw), np.full_like(x, rw), n


def layer_positions(rng, L, n, size_max):
    """``n`` sites of a jittered loose lattice over 0 < x < L, lowest rows first (d).

    Rows ``LATTICE_SPACING·size_max·√3/2`` apart, sites at least
    ``LATTICE_SPACING·size_max`` apart along a row (and across the seam), the rows
    shifted by a quarter of a site spacing: neighbours in adjacent rows are at
    least 0.90·``LATTICE_SPACING``·size_max = 1.17·size_max apart before a jitter of
    up to 0.075·size_max per coordinate, so two grains of the largest size can
    overlap by at most 0.04·size_max in the worst jitter; ``check_no_overlap``
    refuses that (it has not happened in the runs made so far).
    """
    s = LATTICE_SPACING * size_max
    gap = s - size_max
    per_row = int(math.floor(L / s))
    if per_row < 1:
        return None
    n_rows = int(math.ceil(n / per_row))
    pts = []
    for k in range(n_rows):
        xs = (np.arange(per_row) + (0.5 if k % 2 else 0.25)) * (L / per_row)
        pts.append(np.column_stack([xs, np.full(per_row, 0.5 * s + 0.1 + k * s * math.sqrt(3) / 2)]))
    pts = np.concatenate(pts)[:n]
    return pts + rng.uniform(-gap / 4, gap / 4, size=pts.shape)


class SteadyFlow:
    """Whether the tilted layer flows steadily, or has stopped (the flow phase's ``until``).

    The kinetic energy E(t) is sampled at every watchdog check. Once the layer
    has flowed for ``window`` τ, a straight line is fitted to E over the last
    ``window``: the flow is steady when the line's change over the window is
    below ``tolerance`` × the mean of E and below twice E's standard deviation
    about the line (flat within its own fluctuations). The layer has stopped
    when no grain has been faster than ``flow_speed`` for ``stop_time``.
    """

    def __init__(self, mass, radius, window, tolerance, flow_speed, stop_time, geometry, tau):
        self.mass, self.radius = mass, radius
        self.window, self.tolerance = window, tolerance
        self.flow_speed, self.stop_time = flow_speed, stop_time
        self.geometry, self.tau = geometry, tau
        self.history = deque()
        self.last_flow = None
        self.stopped = False

    def _sample(self, loop):
        _, vel, ang = loop.read()
        t = loop.t
        if self.last_flow is None:
            self.last_flow = t
        if float(np.nanmax(np.hypot(vel[:, 0], vel[:, 1]), initial=0.0)) > self.flow_speed:
            self.last_flow = t
        self.history.append((t, kinetic_energy(vel, ang, self.mass, self.radius)))
        while self.history and self.history[0][0] < t - self.window - 1e-9:
            self.history.popleft()
        return t

    def __call__(self, loop):
        t = self._sample(loop)
        if t - self.last_flow >= self.stop_time and loop.phase_time >= self.stop_time:
            self.stopped = True
            self.geometry.update(stopped=True, stop_time=t * self.tau)
            return True
        if loop.phase_time < self.window or len(self.history) < 8:
            return False
        tt, E = np.array(self.history).T
        slope, icpt = np.polyfit(tt - tt.mean(), E, 1)
        drift = abs(slope) * self.window
        mean = float(E.mean())
        fluct = float(np.std(E - (icpt + slope * (tt - tt.mean()))))
        if mean > 0 and drift <= self.tolerance * mean and drift <= 2.0 * fluct:
            self.geometry.update(steady_reached=True, steady_time=t * self.tau,
                                 steady_drift=drift / mean, steady_fluctuation=fluct / mean)
            return True
        return False


def incline_geometry(scene, radius, n_base):
    """``/parameters/geometry`` of an incline of grains of ``radius`` (d) on ``n_base`` base
    grains per period (SI, radians; every engine's): the phases fill in the tilt, steady
    and stop entries as the run goes."""
    from dem.scene import mean_disk_area

    g, inc, w, r_run = scene.grains, scene.incline, scene.walls, scene.run
    L, H, theta = inc.length_d, inc.thickness_d, math.radians(inc.angle_deg)
    d, tau = g.diameter, scene.tau
    return dict(kind="incline", g=r_run.g, d=d, density=g.density, flow_direction=-1,
                gravity_angle=-theta, incline_angle=theta, thickness=H * d, period=L * d,
                base_z=0.0, base_length=L * d, seam_x=L * d, seam_margin=inc.seam_margin_d * d,
                wall_grain_diameter=w.wall_grain_d * d, base_spacing=inc.base_spacing,
                n_base_grains=n_base, n_grains=len(radius),
                grain_mass_per_area=float(g.density * d * BEAD_MASS_FACTOR * np.mean(radius**3)
                                          / (math.pi * np.mean(radius**2))),
                packing_fraction=inc.packing_fraction, mean_disk_area=mean_disk_area(g) * d * d,
                start_angle=math.radians(inc.start_angle_deg), start_duration=inc.start_time * tau,
                tilt_time=math.nan, steady_reached=False, steady_time=math.nan,
                stopped=False, stop_time=math.nan, steady_drift=math.nan,
                steady_fluctuation=math.nan, steady_window=inc.steady_window * tau,
                steady_tolerance=inc.steady_tolerance)
