"""The rotating drum of :mod:`dem.drum` on LAMMPS (:mod:`dem.lammps_engine`).

The same grains as the Pymunk drum: its random draws in the same order
(:func:`dem.drum.fill_positions`, then :func:`dem.engine.draw_radii`) and its
ring of touching wall grains of ``walls.wall_grain_d`` just outside the radius
(atoms of type 2, given ``wall_mass_factor`` times the heaviest grain's mass, so
that a grain-wall pair has the grain's own mass as its reduced mass). The
schedule is Pymunk's: the bed poured through :data:`dem.engine.POUR_DAMPING`
with the ring held still for ``run.settle_time``, then the spin-up (the ring
turned at ω, :func:`dem.drum.omega`, by ``fix move rotate``; ``engine.damping``
from then on) for ``run.warmup_time``, and ``run.record_time`` recorded. The
``/parameters/geometry`` keys are :func:`dem.drum.build`'s, and the trajectory
opens when the run starts (the geometry is complete when built).

The LAMMPS instance is made by the engine's class, given as ``lammps``
(:class:`dem.lammps_engine.Lammps`): this module knows the scene, the engine
module the run.
"""
from __future__ import annotations

import math

import numpy as np


class Drum:
    """The drum of :mod:`dem.drum` in LAMMPS: the same grains, the same ring of wall grains.

    Everything but the LAMMPS instance is plain data (:meth:`state`), kept by a
    checkpoint beside the LAMMPS restart file; :meth:`configure` gives the
    commands a restart file does not keep, for the phase the run is in.
    """

    #: the geometry is complete when built: the trajectory opens when the run starts
    OPENS_AT_FIRST_FRAME = False
    #: (name, duration key of [run], records, what starts it, what ends it early)
    PHASES = (("settle", "settle_time", False, None, None),
              ("warm-up", "warmup_time", False, "spin_up", None),
              ("record", "record_time", True, None, None))

    def __init__(self, scene, rng, dt, lammps, wall_mass_factor):
        from dem import geometry
        from dem.grains import BEAD_MASS_FACTOR, POUR_DAMPING, check_no_overlap, draw_radii
        from dem.scene import check_drum_holds, estimate_grain_count

        g, dr, w, r_run = scene.grains, scene.drum, scene.walls, scene.run
        R = dr.diameter_d / 2
        rw = w.wall_grain_d / 2
        n_wall = int(math.floor(2 * math.pi * (R + rw) / (2 * rw)))
        a = 2 * math.pi * np.arange(n_wall) / n_wall
        wall_pos = (R + rw) * np.column_stack([np.cos(a), np.sin(a)])
        check_drum_holds(scene, scene.path)
        n = estimate_grain_count(scene)
        pos = geometry.fill_positions(rng, R, n, g.size_max)       # the Pymunk drum's draws
        radius = draw_radii(rng, n, g.size_min, g.size_max)
        check_no_overlap(pos, radius)
        self.scene, self.dt = scene, dt
        self.radius, self.mass = radius, BEAD_MASS_FACTOR * radius**3
        self.all_radius = np.concatenate([radius, np.full(n_wall, rw)])
        self.omega = geometry.omega(scene)
        self.limit = R + 2 * rw
        self.damping = scene.engine.damping
        self.keep = min(self.damping, POUR_DAMPING)   # the pour's damping until the spin-up
        self.spinning = False
        self.phases = [(name, getattr(r_run, key), rec, start, until)
                       for name, key, rec, start, until in self.PHASES]
        if r_run.warmup_time == 0:
            self.phases[2] = ("record", r_run.record_time, True, "spin_up", None)
        self.period = None
        d, tau = g.diameter, scene.tau
        self.geometry = dict(kind="drum", g=r_run.g, d=d, density=g.density, flow_direction=-1,
                             center_x=0.0, center_y=0.0, radius=R * d, omega=self.omega / tau,
                             froude=dr.froude, fill_fraction=dr.fill_fraction,
                             wall_grain_diameter=w.wall_grain_d * d, n_wall_grains=n_wall)
        self.max_speed = scene.watchdog.speed_factor * math.sqrt(2 * 2 * R)
        half = R + 2 * w.wall_grain_d + 1.0
        self._lammps = lammps
        self.lmp = lammps(scene, dt, box=((-half, half), (-half, half)))
        self.lmp.create(pos, radius, self.mass, 1)
        self.lmp.create(wall_pos, np.full(n_wall, rw),
                        np.full(n_wall, wall_mass_factor * float(self.mass.max())), 2)
        self.configure()

    def state(self):
        return {k: v for k, v in self.__dict__.items() if k != "lmp"}

    def read(self):
        """``(x (grains + wall grains, 2), v (grains, 2), ω (grains,))``, by slot."""
        x, v, w = self.lmp.state()
        n = len(self.radius)
        return x, v[:n], w[:n]

    @classmethod
    def restored(cls, state, restart):
        self = cls.__new__(cls)
        self.__dict__.update(state)
        self.lmp = self._lammps(self.scene, self.dt, restart=restart)
        self.lmp.n_grains, self.lmp.n_wall = len(self.radius), len(self.all_radius) - len(self.radius)
        self.configure()
        return self

    def configure(self):
        self.lmp.contacts()
        self.lmp.commands("fix gravity grains gravity 1.0 vector 0.0 -1.0 0.0")
        self._motion()

    def spin_up(self):
        if self.keep < 1.0:
            self.lmp.commands("unfix damping")
        self.keep, self.spinning = self.damping, True
        self._motion()

    def _motion(self):
        """The damping of the phase, and the wall's rotation once the drum turns."""
        lmp = self.lmp
        if self.keep < 1.0:
            # remove the fraction 1 - keep of each grain's velocity per τ: a force -λ·m·v
            lam = -math.log(self.keep)
            lmp.commands(f"variable damp_x atom -{lam!r}*mass*vx",
                         f"variable damp_y atom -{lam!r}*mass*vy",
                         "fix damping grains addforce v_damp_x v_damp_y 0.0")
        if self.spinning:
            period = 2 * math.pi / self.omega
            lmp.commands(f"fix turn wall move rotate 0.0 0.0 0.0 0.0 0.0 1.0 {period!r} "
                         "units box")

    def inside(self, p):
        return p[:, 0] ** 2 + p[:, 1] ** 2 < self.limit * self.limit
