"""The heap of :mod:`dem.heap`, and the avalanche on its pile, on LAMMPS (:mod:`dem.lammps_engine`).

The same scene: the rough base of touching wall grains (tops at z = 0, x in
[0, L]; frozen atoms of type 2), the smooth wall at x = L (``fix wall/gran``,
a plane, with the grain-wall contact law), the wedge of the Pymunk heap (the
same draws: :func:`dem.heap.wedge_positions`, then the radii), poured through
:data:`dem.engine.POUR_DAMPING` for ``run.settle_time``, then fed at the bulk
flux Q (:func:`dem.heap.feed_rate`) until :class:`dem.heap.SteadyDetector` finds
the outflow equal to the inflow (or ``heap.max_build_time``), ``run.warmup_time``,
and ``run.record_time`` recorded, with the geometry keys of :func:`dem.heap.build`.

Feeding and removal act at every watchdog check (Pymunk's every step and every
0.5 τ): the grains due are placed as Pymunk's feeder places them (a random x of
the feed zone, ``drop_height_d`` above the highest grain slower than
``Feeder.PILE_SPEED`` or base grain that a disk swept down that column would
touch, only where nothing lies within its radius; else it waits for the next
check, its debt kept), from the gathered atoms, the same on every rank. Grains
beyond ``removal_margin_d`` past the foot (or fallen below the base) are
deleted. Slots as :class:`dem.engine.GrainSlots`: never reused, compacted and
locked with the radii of the grains still to come drawn when recording starts,
so the trajectory is a variable one (``id`` per frame, the counts
``inserted = present + removed``). Each slot keeps its LAMMPS atom id
(``atom_id``): ids are never reused either, and a frame is gathered by id.

:class:`Avalanche` is the avalanche of ``build = "heap"`` (:mod:`dem.avalanche`):
the same heap built in the same run, then its rest, tilt and flow;
:class:`PourAvalanche` that of ``build = "pour"``: Pymunk's wedge (the same draws),
poured until at rest, then the same tilt and flow.

With ``run.stresses`` the frames record the contacts by slot (``atom_rows``:
LAMMPS atom id to slot), the smooth wall's from ``fix wall/gran``'s ``contacts``
array (:meth:`dem.lammps_engine.Lammps.wall_contacts`).

Not built here: the pile kept for an avalanche (``piles``), and ``[skips]``
(Pymunk's freezing and sleeping; LAMMPS integrates every grain, the observables
``frozen`` and ``sleeping`` are 0).
"""
from __future__ import annotations

import math

import numpy as np

from dem.errors import SceneError, WatchdogError
from dem.geometry import FEED_PILE_SPEED, FEED_TRIES
from dem.grains import SlotCapacity


class Slots(SlotCapacity):
    """The heap's grains by slot: radius, unique grain id (−1: empty) and LAMMPS atom id.

    The counts and the capacity are :class:`dem.engine.SlotCapacity`'s, as the Pymunk
    slots' (``inserted``, ``removed``, ``lock``, ``next_radius``).
    """

    def __init__(self, radius, atom_id):
        self.radius = np.asarray(radius, dtype=float)
        self.atom_id = np.asarray(atom_id, dtype=np.int64)
        self.ids = np.arange(len(radius), dtype=np.int64)
        self.next_id = len(radius)
        self.inserted, self.removed = len(radius), 0
        self.capacity = None
        self.future_radii = np.zeros(0)

    @property
    def n_slots(self):
        return len(self.radius)

    def add(self, radius, atom_id):
        self._check_capacity(self.n_slots + 1)
        self.radius = np.append(self.radius, radius)
        self.atom_id = np.append(self.atom_id, atom_id)
        self.ids = np.append(self.ids, self.next_id)
        self.next_id += 1
        self.inserted += 1

    def remove(self, slots):
        slots = np.asarray(slots, dtype=int)
        slots = slots[self.ids[slots] >= 0]
        self.ids[slots] = -1
        self.removed += len(slots)
        return self.atom_id[slots]

    def lock(self, extra, draw):
        """Drop the empty slots and fix the capacity at the present ones plus ``extra``, the
        future radii drawn with ``draw(n)``."""
        keep = self.present
        self.radius, self.atom_id, self.ids = self.radius[keep], self.atom_id[keep], self.ids[keep]
        return self._lock_capacity(extra, draw)


class Heap:
    """The heap in LAMMPS (module docstring); the interface of the engine's setups.

    Plain data but for the LAMMPS instance (:meth:`state`); :meth:`configure`
    gives the commands a restart file does not keep. ``phases``: (name, duration
    τ, records, the method that starts it, the method that ends it early).
    """

    OPENS_AT_FIRST_FRAME = True
    VARIABLE = True
    #: τ between two calls of :meth:`after_steps` (and watchdog checks): Pymunk's feeder
    #: tries every step, so one try per watchdog check (1 τ) would fall behind the rate
    HOOK_INTERVAL = 0.1

    def __init__(self, scene, rng, dt, lammps, wall_mass_factor, wedge=None, wall_height=None):
        """``wedge``, ``wall_height``: the surface z(x) of the wedge drawn and the wall's height
        (d), for the avalanche of ``build = "pour"`` (:class:`PourAvalanche`); the heap's by
        default (``heap.initial_angle_deg``, ``heap.wall_height_d``)."""
        from dem import geometry
        from dem.grains import BEAD_MASS_FACTOR, POUR_DAMPING, draw_radii

        g, h, w, r_run = scene.grains, scene.heap, scene.walls, scene.run
        L = h.length_d
        H = wall_height or h.wall_height_d or L * math.tan(math.radians(45.0))
        rw = w.wall_grain_d / 2
        n_base = int(math.floor(L / w.wall_grain_d))
        if n_base < 2:
            raise SceneError(f"{scene.path}: heap.length_d = {L:g} holds no rough base")
        base = np.column_stack([rw + np.arange(n_base) * w.wall_grain_d, np.full(n_base, -rw)])
        slope = math.tan(math.radians(h.initial_angle_deg))
        pos = np.zeros((0, 2))
        if wedge is not None or slope > 0:
            pos = geometry.wedge_positions(rng, L, wedge or (lambda x: slope * x), g.size_max,
                                           height_factor=geometry.SETTLED_PACKING / 0.45)
        radius = draw_radii(rng, len(pos), g.size_min, g.size_max) if len(pos) else np.zeros(0)
        self.scene, self.dt, self.rng, self.t, self.period = scene, dt, rng, 0.0, None
        self.mass_factor = BEAD_MASS_FACTOR
        n0 = len(radius)
        self.slots = Slots(radius, np.arange(1, n0 + 1))
        self.base_radius = np.full(n_base, rw)
        self.base_ids = np.arange(n0 + 1, n0 + n_base + 1)
        self.base_pos = base
        self.next_atom = n0 + n_base + 1
        self.rate = geometry.feed_rate(scene)
        self.x_max = L - h.feed_gap_d
        self.x_min = self.x_max - h.feed_width_d
        self.top = H + 2.0 + h.drop_height_d
        self.drop, self.margin, self.L = h.drop_height_d, h.removal_margin_d, L
        self.feeding, self.due, self.min_gap, self.n_waits = False, 0.0, math.inf, 0
        self.last_t = None
        self._next_r = None         # the radius of the grain waiting to be placed
        self.damping, self.pour_damping = scene.engine.damping, POUR_DAMPING
        self.keep = min(self.damping, POUR_DAMPING)
        self.max_speed = scene.watchdog.speed_factor * math.sqrt(2 * self.top)
        d, tau = g.diameter, scene.tau
        self.tau = tau
        self.geometry = dict(
            kind="heap", g=r_run.g, d=d, density=g.density, flow_direction=-1,
            gravity_angle=0.0, base_z=0.0, base_length=L * d, wall_x=L * d, foot_x=0.0,
            removal_x=-h.removal_margin_d * d, wall_height=H * d,
            feed_flux=h.flux * d * math.sqrt(r_run.g * d), feed_rate=self.rate / tau,
            feed_x_min=self.x_min * d, feed_x_max=self.x_max * d,
            packing_fraction=h.packing_fraction, wall_grain_diameter=w.wall_grain_d * d,
            n_base_grains=n_base, steady_reached=False, steady_time=math.nan,
            steady_window=h.steady_window * tau, steady_tolerance=h.steady_tolerance)
        self.steady = geometry.SteadyDetector(self.slots, None, h.steady_window,
                                              h.steady_tolerance, self.geometry, tau)
        self.record_feed = self.rate * r_run.record_time
        self.phases = [("settle", r_run.settle_time, False, "pour", None),
                       ("build", h.max_build_time, False, "start_feed", "build_done"),
                       ("warm-up", r_run.warmup_time, False,
                        "start_feed" if h.max_build_time == 0 else None, None),
                       ("record", r_run.record_time, True, None, None)]
        self._lammps = lammps
        m = self.margin + 10.0
        self.lmp = lammps(scene, dt, box=((-m - 3.0, L + 4.0), (-m - 3.0, self.top + 12.0)))
        if n0:
            self.lmp.create(pos, radius, self.mass_factor * radius**3, 1)
        # as the drum's wall grains: wall_mass_factor times the largest grain's mass
        self.lmp.create(base, self.base_radius,
                        np.full(n_base, wall_mass_factor * self.mass_factor * (g.size_max / 2)**3),
                        2)
        self._fixes = set()
        self.configure()

    # -- the engine's interface ---------------------------------------------------
    @property
    def radius(self):
        return self.slots.radius

    @property
    def mass(self):
        return self.mass_factor * self.slots.radius**3

    @property
    def all_radius(self):
        return np.concatenate([self.slots.radius, self.base_radius])

    @property
    def present(self):
        return self.slots.present

    @property
    def n_present(self):
        return self.slots.n_present

    @property
    def atom_rows(self):
        """The row of :meth:`read`'s positions of each LAMMPS atom id (−1: none): the slots
        of the grains present, then the base grains."""
        rows = np.full(self.next_atom, -1, dtype=np.int64)
        present = self.slots.present
        rows[self.slots.atom_id[present]] = np.flatnonzero(present)
        rows[self.base_ids] = self.slots.n_slots + np.arange(len(self.base_ids))
        return rows

    def state(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("lmp", "_fixes")}

    @classmethod
    def restored(cls, state, restart):
        self = cls.__new__(cls)
        self.__dict__.update(state)
        self.lmp = self._lammps(self.scene, self.dt, restart=restart)
        self._fixes = set()
        self.configure()
        return self

    def configure(self):
        self.lmp.contacts()
        # a grain lost through LAMMPS' box is the watchdog's one line (read), not LAMMPS' error
        self.lmp.commands("thermo_modify lost ignore",
                          "fix gravity grains gravity 1.0 vector 0.0 -1.0 0.0")
        self.lmp.plane_wall(self.L)
        self._damping()

    def _damping(self):
        if self.keep < 1.0:
            lam = -math.log(self.keep)
            self.lmp.commands(f"variable damp_x atom -{lam!r}*mass*vx",
                              f"variable damp_y atom -{lam!r}*mass*vy")
            if "damping" in self._fixes:
                self.lmp.commands("unfix damping")
            self.lmp.commands("fix damping grains addforce v_damp_x v_damp_y 0.0")
            self._fixes.add("damping")
        elif "damping" in self._fixes:
            self.lmp.commands("unfix damping")
            self._fixes.discard("damping")

    def read(self):
        """``(x (slots + base, 2), v (slots, 2), ω (slots,))`` gathered by atom id; NaN when empty."""
        from mpi4py import MPI

        lmp = self.lmp.lmp
        nl = lmp.extract_global("nlocal")
        mine = np.column_stack([np.asarray(lmp.numpy.extract_atom("id")[:nl], dtype=float),
                                lmp.numpy.extract_atom("x")[:nl, :2],
                                lmp.numpy.extract_atom("v")[:nl, :2],
                                lmp.numpy.extract_atom("omega")[:nl, 2]])
        rows = np.concatenate(MPI.COMM_WORLD.allgather(mine))
        ids = np.rint(rows[:, 0]).astype(np.int64)
        where = np.full(self.next_atom, -1, dtype=np.int64)
        where[ids] = np.arange(len(ids))
        n, nb = self.slots.n_slots, len(self.base_radius)
        atom = np.concatenate([np.where(self.slots.present, self.slots.atom_id, 0),
                               self.base_ids])
        k = np.where(atom > 0, where[np.maximum(atom, 0)], -1)
        if np.any(k[:n][self.slots.present] < 0) or np.any(k[n:] < 0):
            raise WatchdogError(f"t = {self.t:.4g} τ: grains left LAMMPS' box: grains "
                                "tunnel through the wall or the base; raise engine.stiffness "
                                "or engine.contact_steps")
        out = np.full((n + nb, 5), np.nan)
        ok = k >= 0
        out[ok] = rows[k[ok], 1:]
        return out[:, :2], out[:n, 2:4], out[:n, 4]

    # -- the phases (the run sets ``t`` before it calls them) -------------------------
    def pour(self):
        self.keep = min(self.damping, self.pour_damping)
        self._damping()

    def start_feed(self):
        self.keep, self.feeding = self.damping, True
        self.last_t = self.t
        self._damping()

    def build_done(self, view):
        return self.steady(view)

    def after_steps(self, view):
        """Remove the grains past the foot and feed those due (every ``HOOK_INTERVAL``).

        ``view`` (:class:`dem.lammps_engine.View`) holds the grain slots' state; every
        rank takes the same decisions (the same gathered atoms, the same generator).
        """
        pos, vel, _ = view.read()          # the grain slots
        n = self.slots.n_slots
        with np.errstate(invalid="ignore"):
            out = ((pos[:n, 0] < -self.margin) | (pos[:n, 1] < -self.margin - 1.0)) \
                & self.slots.present
        if out.any():
            self.remove(np.flatnonzero(out))
        if not self.feeding:
            return
        self.due += self.rate * (view.t - self.last_t)
        self.last_t = view.t
        if self.due < 1.0:
            return
        from dem.grains import draw_radii

        g = self.scene.grains
        pos = np.vstack([pos, self.base_pos])
        keep = np.isfinite(pos[:, 0])
        keep[:n] &= ~out
        x_all, r_all = pos[keep], self.all_radius[keep]
        speed = np.hypot(vel[:, 0], vel[:, 1])
        slow = np.concatenate([speed < FEED_PILE_SPEED, np.ones(len(self.base_radius), bool)])[keep]
        while self.due >= 1.0:
            r = self.slots.next_radius()            # drawn when recording started
            if r is None:
                if self._next_r is None:
                    self._next_r = float(draw_radii(self.rng, 1, g.size_min, g.size_max)[0])
                r = self._next_r
            p = self._place(r, x_all, r_all, slow)
            if p is None:
                self.n_waits += 1
                break
            atom = self.next_atom
            # every rank asks, the rank whose subdomain holds the point makes it; it is in
            # group all only: the grains' fixes act on the group grains
            self.lmp.lmp.create_atoms(1, [atom], [1], [p[0], p[1], 0.0])
            self.lmp.commands(f"set atom {atom} diameter {2 * r!r}",
                              f"set atom {atom} mass {self.mass_factor * r**3!r}",
                              f"group grains id {atom}")
            self.next_atom += 1
            self.slots.add(r, atom)
            self._next_r = None
            self.due -= 1.0
            x_all = np.vstack([x_all, p])
            r_all = np.append(r_all, r)
            slow = np.append(slow, False)

    def remove(self, slots):
        """Delete the grains of ``slots`` (their slots emptied, their atoms deleted)."""
        gone = self.slots.remove(slots)
        if len(gone):
            self.lmp.commands(f"group gone id {' '.join(map(str, gone))}",
                              "delete_atoms group gone compress no", "group gone delete")

    def _place(self, r, x_all, r_all, slow):
        """A free position for a grain of radius ``r`` in the feed zone, or None (Pymunk's rule)."""
        for _ in range(FEED_TRIES):
            x = float(self.rng.uniform(self.x_min + r, self.x_max - r))
            dx = np.abs(x_all[:, 0] - x)
            reach = r + r_all
            under = slow & (dx < reach)
            z_touch = (float(np.max(x_all[under, 1] + np.sqrt(reach[under]**2 - dx[under]**2)))
                       if under.any() else r)
            z = z_touch + self.drop
            if z > self.top:
                continue
            gap = float(np.min(np.hypot(x_all[:, 0] - x, x_all[:, 1] - z) - r_all)) - r
            if gap < 0:
                continue
            self.min_gap = min(self.min_gap, gap)
            return x, z
        return None

    def open_trajectory(self):
        """Compact and lock the slots when recording starts; the capacity's radii."""
        from dem.grains import draw_radii

        g = self.scene.grains
        extra = int(math.ceil(self.record_feed + self.due)) + 8
        self.slots.lock(extra, lambda k: draw_radii(self.rng, k, g.size_min, g.size_max))
        return self.slots.all_radii

    def inside(self, p):
        """Which grains are within the domain (the watchdog's test, Pymunk's)."""
        m = self.margin + 10.0
        return ((p[:, 0] > -m) & (p[:, 0] < self.L + 2.0)
                & (p[:, 1] > -m) & (p[:, 1] < self.top + 10.0))



class Avalanche(Heap):
    """The avalanche of ``build = "heap"`` (:mod:`dem.avalanche`) in LAMMPS, in one run.

    The pile is :func:`dem.avalanche.pile_scene`'s heap, built here as :class:`Heap`
    builds it (its 20 τ pour, then the feed until the outflow matches the inflow or
    ``avalanche.build_time``): no pile is kept or taken (``piles``), each avalanche
    builds its own. Then as Pymunk's: the feed stops and the pile rests until no grain
    has moved faster than ``avalanche.flow_speed`` for ``avalanche.stop_time`` (at most
    ``run.settle_time``), its surface angle α is measured
    (:func:`dem.diagnostics.pile_surface_angle`) and gravity is turned by
    θ_r + Δ − α, and the run records until the flow stops (or ``run.record_time``), a
    frame every ``avalanche.flow_record_interval`` while grains flow, every
    ``run.record_interval`` otherwise. ``/parameters/geometry``: the keys of
    :func:`dem.avalanche.build_on_pile` (and ``pile_key``, :func:`dem.heap.pile_key`
    of the pile's heap, as the Pymunk run names its pile).
    """

    def __init__(self, scene, rng, dt, lammps, wall_mass_factor):
        from dem import geometry

        pile = geometry.pile_scene(scene)
        super().__init__(pile, rng, dt, lammps, wall_mass_factor)
        a, r_run = scene.avalanche, scene.run
        self.pile_geometry, self.pile_key = self.geometry, geometry.pile_key(pile)
        L, H = a.length_d, self.pile_geometry["wall_height"] / self.pile_geometry["d"]
        self._avalanche(scene, L, H, a.depth_d, self.pile_geometry["n_base_grains"])
        self.geometry["pile_key"] = self.pile_key
        self.phases = [("pour", pile.run.settle_time, False, "pour", None),
                       ("build", pile.heap.max_build_time, False, "start_feed", "build_done"),
                       ("settle", r_run.settle_time, False, "rest", "at_rest"),
                       ("avalanche", r_run.record_time, True, "tilt", "stopped")]

    def _avalanche(self, scene, L, H, D, n_base):
        """What both builds share once their pile is made: the avalanche's geometry
        (:func:`dem.geometry.avalanche_geometry`), its tilt, record intervals, monitors and speed cap."""
        from dem import geometry

        a = scene.avalanche
        self.scene, self.L, self.H, self.D = scene, L, H, D
        self.geometry = geometry.avalanche_geometry(scene, L, H, n_base)
        self.repose, self.delta = math.radians(a.repose_angle_deg), math.radians(a.delta_deg)
        self.flow_record_interval, self.record_interval = (a.flow_record_interval,
                                                           scene.run.record_interval)
        self.settle_monitor = geometry.FlowMonitor(a.flow_speed, a.stop_time)
        self.monitor = geometry.FlowMonitor(a.flow_speed, a.stop_time)
        self.record_feed = 0.0
        self.max_speed = scene.watchdog.speed_factor * math.sqrt(2 * (H + L))

    def rest(self):
        """The feed stops; the pile's build numbers are the avalanche's."""
        self.keep, self.feeding = self.damping, False
        self._damping()
        self.geometry.update({k: self.pile_geometry[k] for k in (
            "feed_flux", "feed_rate", "steady_reached", "steady_time", "steady_outflow_ratio")
            if k in self.pile_geometry})

    def at_rest(self, view):
        return self.settle_monitor.stopped(view)

    def tilt(self):
        from dem.diagnostics import pile_surface_angle

        x, _, _ = self.read()
        n = self.slots.n_slots
        alpha = pile_surface_angle(x[:n], self.slots.radius, 0.15 * self.L, 0.85 * self.L,
                                   bin_d=1.0)
        if not math.isfinite(alpha):          # as Pymunk's: the asked wedge's angle
            alpha = math.atan2(self.D, self.L)
        theta_r = self.repose if self.repose > 0 else alpha
        tilt_angle = theta_r + self.delta - alpha
        ga = -tilt_angle
        self.lmp.commands(f"fix gravity grains gravity 1.0 vector {math.sin(ga)!r} "
                          f"{-math.cos(ga)!r} 0.0")
        self.gravity_angle = ga
        self.geometry.update(gravity_angle=ga, tilt_angle=tilt_angle, pile_angle=alpha,
                             repose_angle=theta_r, effective_angle=alpha - ga,
                             tilt_time=self.t * self.tau)
        self.monitor.flowing, self.monitor.last_flow = True, self.t

    def stopped(self, view):
        return self.monitor.stopped(view)

    def frame_interval(self):
        return self.flow_record_interval if self.monitor.flowing else self.record_interval

    def configure(self):
        super().configure()
        ga = getattr(self, "gravity_angle", None)
        if ga is not None:          # restored after the tilt
            self.lmp.commands(f"fix gravity grains gravity 1.0 vector {math.sin(ga)!r} "
                              f"{-math.cos(ga)!r} 0.0")

    def inside(self, p):
        """Which grains are within the domain (the watchdog's test, Pymunk's avalanche's)."""
        m = self.margin + 10.0
        return ((p[:, 0] > -m) & (p[:, 0] < self.L + 2.0)
                & (p[:, 1] > -m) & (p[:, 1] < self.H + 10.0))


class PourAvalanche(Avalanche):
    """The avalanche of ``build = "pour"`` (:func:`dem.avalanche.build`) in LAMMPS.

    Pymunk's wedge: the same draws (:func:`dem.heap.wedge_positions` under
    z = ``depth_d``·x/L, then the radii), the same base and a wall of height
    2·``depth_d`` + 5 d, poured through :data:`dem.engine.POUR_DAMPING` until no
    grain has moved faster than ``avalanche.flow_speed`` for ``avalanche.stop_time``
    (at most ``run.settle_time``); then the tilt (``engine.damping`` from then on,
    the fallback angle that of the asked wedge) and the record as
    :class:`Avalanche`'s. No feed; grains past the foot are removed as the heap's.
    ``/parameters/geometry``: :func:`dem.avalanche.build`'s keys (``depth``, no
    ``pile_key`` nor feed keys).
    """

    def __init__(self, scene, rng, dt, lammps, wall_mass_factor):
        import dataclasses

        from dem.geometry import SETTLED_PACKING
        from dem.scene import Heap as HeapKeys

        a, r_run = scene.avalanche, scene.run
        L, D = a.length_d, a.depth_d
        H = 2 * D + 5.0
        # the heap's machinery without its feed: its length and removal are the avalanche's
        keys = HeapKeys(length_d=L, removal_margin_d=a.removal_margin_d,
                        packing_fraction=SETTLED_PACKING)
        Heap.__init__(self, dataclasses.replace(scene, heap=keys), rng, dt, lammps,
                      wall_mass_factor, wedge=lambda x: D * x / L, wall_height=H)
        if self.slots.n_slots == 0:
            raise SceneError(f"{scene.path}: avalanche.depth_d = {D:g} is too shallow to hold "
                             "a grain")
        self._avalanche(scene, L, H, D, self.geometry["n_base_grains"])
        self.geometry["depth"] = D * scene.grains.diameter
        self.phases = [("settle", r_run.settle_time, False, "pour", "at_rest"),
                       ("avalanche", r_run.record_time, True, "tilt", "stopped")]

    def tilt(self):
        """The pour's damping ends (Pymunk's ``rest``), then :meth:`Avalanche.tilt`."""
        self.keep, self.feeding = self.damping, False
        self._damping()
        super().tilt()
