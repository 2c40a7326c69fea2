"""The rough incline of :mod:`dem.incline` on LAMMPS (:mod:`dem.lammps_engine`).

LAMMPS is periodic along x itself (``boundary p f p``): the box is one period
0 ≤ x < L, so there are no ghosts and no wrapping of Pymunk's seam, and every
pair across x = 0 ≡ L is an ordinary contact. The grains are the Pymunk
scene's: the same draws in the same order (:func:`dem.incline.layer_positions`,
then :func:`dem.engine.draw_radii`); the base is the n wall grains of one period
of :func:`dem.incline.base_grains` (its images beyond the ends are LAMMPS' own
periodic images), frozen atoms of type 2 as the drum's wall grains. The
schedule is Pymunk's: the pour with gravity normal to the base through
:data:`dem.engine.POUR_DAMPING`, gravity turned by ``incline.start_angle_deg`` for
``incline.start_time``, then by θ for up to ``incline.max_flow_time`` until
:class:`dem.incline.SteadyFlow` says the flow is steady or stopped (sampled at
every watchdog check, as in Pymunk), ``run.warmup_time``, and
``run.record_time`` recorded (a stopped layer ends the record at once). Gravity
g·(sin a, −cos a), a = −θ, is ``fix gravity`` along that vector. The trajectory
opens at its first frame, once the phases have completed ``/parameters/geometry``
(the keys of :func:`dem.incline.build`, so that :class:`coarse_grain.rheology.InclineFlow`
reads it unchanged).

The LAMMPS instance is made by the engine's class, given as ``lammps``
(:class:`dem.lammps_engine.Lammps`): this module knows the scene, the engine
module the run.
"""
from __future__ import annotations

import math

import numpy as np

from dem.errors import SceneError


class Incline:
    """The incline in LAMMPS: a layer of grains (type 1) on a frozen base of wall grains (type 2).

    Everything but the LAMMPS instance is plain data (:meth:`state`), kept by a
    checkpoint beside the LAMMPS restart file; :meth:`configure` gives the
    commands a restart file does not keep (contacts, gravity, damping) for the
    phase the run is in. ``phases``: (name, duration τ, records, the method that
    starts it, the method that ends it early), as the engine's run steps them;
    the run sets ``t`` (τ) before it calls them.
    """

    #: the phases complete the geometry (tilt, steady or stopped): the trajectory opens
    #: at its first frame
    OPENS_AT_FIRST_FRAME = True

    def __init__(self, scene, rng, dt, lammps, wall_mass_factor):
        from dem.geometry import SteadyFlow, base_grains, incline_geometry, layer_positions
        from dem.grains import BEAD_MASS_FACTOR, POUR_DAMPING, check_no_overlap, draw_radii
        from dem.scene import estimate_grain_count

        g, inc, w, r_run = scene.grains, scene.incline, scene.walls, scene.run
        L, H = inc.length_d, inc.thickness_d
        theta = math.radians(inc.angle_deg)
        n = estimate_grain_count(scene)
        pos = layer_positions(rng, L, n, g.size_max)          # the Pymunk incline's draws
        if pos is None:
            raise SceneError(f"{scene.path}: incline.length_d = {L:g} holds no grain of "
                             f"{g.size_max:g} d")
        radius = draw_radii(rng, n, g.size_min, g.size_max)
        check_no_overlap(pos, radius)
        bx, bz, br, n_base = base_grains(L, w.wall_grain_d, inc.base_spacing)
        base = np.column_stack([bx, bz])[1:n_base + 1]        # one period: no images
        self.scene, self.dt, self.period, self.t = scene, dt, L, 0.0
        self.radius, self.mass = radius, BEAD_MASS_FACTOR * radius**3
        self.all_radius = np.concatenate([radius, br[1:n_base + 1]])
        self.top = float(pos[:, 1].max()) + 10.0 + 2 * H
        self.theta, self.start_theta = theta, math.radians(inc.start_angle_deg)
        self.damping, self.pour_damping = scene.engine.damping, POUR_DAMPING
        self.angle = 0.0                       # gravity's angle from the base's normal now
        self.keep = min(self.damping, POUR_DAMPING)
        self.max_speed = scene.watchdog.speed_factor * math.sqrt(2 * self.top)
        tau = self.tau = scene.tau
        self.geometry = incline_geometry(scene, radius, n_base)
        self.steady = SteadyFlow(self.mass, radius, inc.steady_window, inc.steady_tolerance,
                                 inc.flow_speed, inc.stop_time, self.geometry, tau)
        self.phases = [("settle", r_run.settle_time, False, "pour", None),
                       ("start", inc.start_time, False, "start", None),
                       ("flow", inc.max_flow_time, False, "tilt", "flow_done"),
                       ("warm-up", r_run.warmup_time, False, None, None),
                       ("record", r_run.record_time, True, None, "record_done")]
        self._lammps = lammps
        self.lmp = lammps(scene, dt, box=((0.0, L), (-w.wall_grain_d - 1.0, self.top + 2.0)),
                          periodic_x=True)
        inside = pos.copy()
        inside[:, 0] = np.mod(inside[:, 0], L)                # into the periodic box
        self.lmp.create(inside, radius, self.mass, 1)
        self.lmp.create(base, self.all_radius[n:],
                        np.full(n_base, wall_mass_factor * float(self.mass.max())), 2)
        self._fixes = set()
        self.configure()

    def state(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("lmp", "_fixes")}

    def read(self):
        """``(x (grains + base grains, 2), v (grains, 2), ω (grains,))``, by slot."""
        x, v, w = self.lmp.state()
        n = len(self.radius)
        return x, v[:n], w[:n]

    @classmethod
    def restored(cls, state, restart):
        self = cls.__new__(cls)
        self.__dict__.update(state)
        self.lmp = self._lammps(self.scene, self.dt, restart=restart)
        self.lmp.n_grains = len(self.radius)
        self.lmp.n_wall = len(self.all_radius) - len(self.radius)
        self._fixes = set()
        self.configure()
        return self

    def configure(self):
        self.lmp.contacts()
        self._forces()

    def _forces(self):
        """Gravity at the phase's angle, and the phase's damping (a force −λ·m·v)."""
        a = -self.angle
        self._fix("gravity", f"fix gravity grains gravity 1.0 vector {math.sin(a)!r} "
                             f"{-math.cos(a)!r} 0.0")
        if self.keep < 1.0:
            lam = -math.log(self.keep)
            self.lmp.commands(f"variable damp_x atom -{lam!r}*mass*vx",
                              f"variable damp_y atom -{lam!r}*mass*vy")
            self._fix("damping", "fix damping grains addforce v_damp_x v_damp_y 0.0")
        elif "damping" in self._fixes:
            self.lmp.commands("unfix damping")
            self._fixes.discard("damping")

    def _fix(self, name, command):
        if name in self._fixes:
            self.lmp.commands(f"unfix {name}")
        self.lmp.commands(command)
        self._fixes.add(name)

    # -- the phases' starts and ends (called by the run, ``t`` set) ----------------
    def pour(self):
        self.angle, self.keep = 0.0, min(self.damping, self.pour_damping)
        self._forces()

    def start(self):
        self.angle, self.keep = self.start_theta, self.damping
        self._forces()

    def tilt(self):
        self.angle, self.keep = self.theta, self.damping
        self._forces()
        self.geometry.update(tilt_time=self.t * self.tau)

    def flow_done(self, view):
        """The flow is steady or has stopped (``view``: :class:`dem.lammps_engine.View`)."""
        return self.steady(view)

    def record_done(self, view):
        """A layer that stopped before recording ends the record at once (two frames)."""
        return self.steady.stopped

    def inside(self, p):
        """Which grains are within the domain (the watchdog's test; x is periodic)."""
        return (p[:, 1] > -2.0) & (p[:, 1] < self.top)
