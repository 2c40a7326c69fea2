"""The LAMMPS engine: the suite's scenes on soft spheres (LAMMPS' GRANULAR package).

A second DEM engine beside Pymunk's rigid contacts, selected by ``[engine] name =
"lammps"`` and installed with the extra ``pip install -e '.[lammps]'`` (the
``lammps``, ``mpi4py`` and ``mpich`` wheels). The scene builds the same grains as
the Pymunk scene (the same random draws: positions, then radii), steps them in
LAMMPS through its Python module and writes the same ``trajectory.h5`` through
:class:`dem.h5md.TrajectoryWriter` (same groups, same ``/parameters/geometry``),
so the coarse-graining, calibration, continuum and comparison stages read it
unchanged. Only the drum is built so far; the other kinds are refused with a
one-line error.

The model, in grain units (``units lj`` with d = 1, τ = √(d/g) = 1, ρ = 1, g = 1):

* beads of mass (4/3)π r³ and moment of inertia (2/5)·m·r² (``fix nve/sphere``,
  as :data:`dem.engine.BEAD_MASS_FACTOR` and :data:`~dem.engine.BEAD_MOMENT_FACTOR`),
  kept in the plane by ``fix enforce2d`` (``dimension 2``);
* ``pair_style granular`` with a Hooke normal spring k_n = ``engine.stiffness``
  (ρ·d²·g), a dashpot set per pair by ``damping coeff_restitution`` to give the
  scene's restitution e exactly for a head-on collision (damping ratio
  ζ = −ln e / √(π² + ln² e) of the damped oscillator of reduced mass m_eff), and
  a tangential spring with history, k_t = (2/7)·k_n, tangential dashpot half the
  normal one, capped at the Coulomb limit μ·|F_n|; grain-grain pairs get
  ``grains.friction`` and ``grains.restitution``, grain-wall pairs
  ``walls.friction`` and ``walls.restitution`` as given (not multiplied as in
  Pymunk);
* the contact time of a pair is t_c = π / (ω₀ √(1 − ζ²)), ω₀ = √(k_n/m_eff); the
  time step is t_c / ``engine.contact_steps`` for the lightest pair (two grains of
  ``grains.size_min``);
* the drum's wall is the Pymunk drum's ring of wall grains (type 2), held still
  while the bed is poured and turned at ω with ``fix move rotate`` from the
  spin-up on; they are given a mass 10¹² times a grain's, so that a grain-wall
  pair has the grain's own mass as its reduced mass (to 1e-12);
* the pour's damping (:data:`dem.engine.POUR_DAMPING`) and ``engine.damping``
  remove the same fraction of each grain's velocity per τ as Pymunk's space
  damping, as a force −λ·m·v (λ = −ln damping; spins are not damped).

The watchdogs check every ``watchdog.check_interval`` × 0.02 τ of simulated time
(the interval of a Pymunk run at its default step) and at every frame.
"""
from __future__ import annotations

import ctypes
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from dem.errors import SceneError, WatchdogError

#: the wall grains' mass over a grain's: a grain-wall pair's reduced mass is the grain's
WALL_MASS_FACTOR = 1e12
#: k_t / k_n of the tangential spring (the ratio of a sphere's tangential and normal
#: frequencies, 2/7, for no-slip rolling)
KT_OVER_KN = 2.0 / 7.0
#: tangential dashpot / normal dashpot (the default ratio of LAMMPS' gran/hooke/history)
XGAMMA_T = 0.5
#: simulated time between two watchdog checks, per watchdog.check_interval (τ)
CHECK_DT = 0.02
#: neighbour-list skin (d)
SKIN = 0.1
KINDS = ("drum",)


def require_lammps(where="<scene>"):
    """Import LAMMPS (MPI first, so that its MPI library is found); one line if it is missing."""
    try:
        from mpi4py import MPI  # noqa: F401  (loads libmpi before liblammps)
        import lammps
    except ImportError as exc:
        raise SceneError(f"{where}: engine.name = 'lammps' needs LAMMPS, which is not installed "
                         f"({exc}); install the extra: pip install -e '.[lammps]'") from None
    return lammps


def damping_ratio(e):
    """Damping ratio ζ of the linear spring-dashpot whose head-on restitution is ``e``."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le * le)


def contact_time(kn, meff, e):
    """Duration of a head-on collision of the damped linear spring (τ): π / (ω₀ √(1 − ζ²))."""
    zeta = damping_ratio(e)
    return math.pi / (math.sqrt(kn / meff) * math.sqrt(1.0 - zeta * zeta))


def bead_mass(radius):
    from dem.engine import BEAD_MASS_FACTOR
    return BEAD_MASS_FACTOR * np.asarray(radius, dtype=float) ** 3


def time_step(scene):
    """The time step (τ): the contact time of the lightest pair over ``engine.contact_steps``.

    The lightest pair is two grains of ``grains.size_min`` (reduced mass m/2); a
    grain against the wall has the grain's own mass, hence a longer contact. The
    less damped of the two restitutions gives the shorter contact. The step is
    then shortened (by less than one step per ``run.record_interval``) so that the
    record interval is a whole number of steps, as in a Pymunk run: the frames
    fall on the same times.
    """
    g, w = scene.grains, scene.walls
    m = float(bead_mass(0.5 * g.size_min))
    tc = min(contact_time(scene.engine.stiffness, m / 2, g.restitution),
             contact_time(scene.engine.stiffness, m, w.restitution))
    dt = tc / scene.engine.contact_steps
    interval = scene.run.record_interval
    return interval / math.ceil(interval / dt * (1 - 1e-12))


def check_scene(scene):
    """Refuse what this engine cannot run, in one line, before any work."""
    where = scene.path or "<scene>"
    if scene.scene.kind not in KINDS:
        raise SceneError(f"{where}: scene.kind = {scene.scene.kind!r} is not built by "
                         f"engine.name = 'lammps' yet; allowed: {', '.join(map(repr, KINDS))} "
                         "(or engine.name = 'pymunk')")
    for key, e in (("grains.restitution", scene.grains.restitution),
                   ("walls.restitution", scene.walls.restitution)):
        if e <= 0.0:
            raise SceneError(f"{where}: {key} = {e:g} with engine.name = 'lammps'; allowed: > 0 "
                             "(the dashpot of a restitution of 0 is infinite)")
    if scene.run.stresses:
        raise SceneError(f"{where}: run.stresses = true is not recorded by engine.name = "
                         "'lammps' yet; set it to false (or engine.name = 'pymunk')")
    return time_step(scene)


def pair_coeff(kn, e, mu):
    """The ``pair_coeff`` model of one pair of types (grain units)."""
    return (f"hooke {kn!r} {e!r} tangential linear_history {KT_OVER_KN * kn!r} {XGAMMA_T!r} "
            f"{mu!r} damping coeff_restitution")


def grain_overlaps(pos, radius, n_grains):
    """Overlaps (d) of the touching pairs of disks, wall-wall pairs left out.

    ``pos`` (N, 2) and ``radius`` (N,) hold the grains first (``n_grains`` rows)
    and then the wall grains; rows of NaN are skipped.
    """
    from scipy.spatial import cKDTree

    ok = np.isfinite(pos[:, 0])
    idx = np.flatnonzero(ok)
    if len(idx) < 2:
        return np.empty(0)
    tree = cKDTree(pos[idx])
    pairs = tree.query_pairs(2.0 * float(np.max(radius[idx])), output_type="ndarray")
    if not len(pairs):
        return np.empty(0)
    a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
    keep = (a < n_grains) | (b < n_grains)
    a, b = a[keep], b[keep]
    ov = radius[a] + radius[b] - np.linalg.norm(pos[a] - pos[b], axis=1)
    return ov[ov > 0]


class Lammps:
    """One LAMMPS instance in grain units, 2D, spheres of two types: grains (1) and wall grains (2).

    Atom ids are 1..N: the grains first (slot i has id i + 1), then the wall grains.
    """

    def __init__(self, scene, dt, box, cmdargs=()):
        lammps = require_lammps(scene.path or "<scene>")
        self.lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite",
                                          *cmdargs])
        self.scene, self.dt = scene, dt
        self.n_grains = self.n_wall = 0
        self._fresh = True          # the next run must do its setup (something changed)
        (xlo, xhi), (ylo, yhi) = box
        self.commands(
            "units lj", "dimension 2", "boundary f f p", "atom_style sphere",
            "atom_modify map array", "comm_modify vel yes",
            f"neighbor {SKIN!r} bin", "neigh_modify delay 0 every 1 check yes",
            f"region box block {xlo!r} {xhi!r} {ylo!r} {yhi!r} -0.5 0.5 units box",
            "create_box 2 box")

    def contacts(self):
        """The contact model of the scene, the grains' integrator and the plane (grain units)."""
        g, w, kn = self.scene.grains, self.scene.walls, self.scene.engine.stiffness
        self.commands(
            "pair_style granular",
            f"pair_coeff 1 1 {pair_coeff(kn, g.restitution, g.friction)}",
            f"pair_coeff 1 2 {pair_coeff(kn, w.restitution, w.friction)}",
            f"pair_coeff 2 2 {pair_coeff(kn, w.restitution, w.friction)}",
            "neigh_modify exclude type 2 2",
            "group grains type 1", "group wall type 2",
            "fix integrate grains nve/sphere",
            "fix plane all enforce2d",
            f"timestep {self.dt!r}")

    def commands(self, *lines):
        for line in lines:
            self.lmp.command(line)
        self._fresh = True

    def create(self, pos, radius, mass, kind):
        """Add atoms of type ``kind`` (1 grains, 2 wall grains) at rest; grains must come first."""
        n0 = self.n_grains + self.n_wall
        n = len(radius)
        ids = list(range(n0 + 1, n0 + n + 1))
        x = np.zeros((n, 3))
        x[:, :2] = pos
        made = self.lmp.create_atoms(n, ids, [kind] * n, x.ravel().tolist())
        if made != n:
            raise RuntimeError(f"LAMMPS created {made} of {n} atoms")
        if kind == 1:
            self.n_grains += n
        else:
            self.n_wall += n
        self._radius = np.concatenate([getattr(self, "_radius", np.empty(0)), radius])
        self._mass = np.concatenate([getattr(self, "_mass", np.empty(0)), mass])
        N = len(self._radius)
        self.lmp.scatter_atoms("radius", 1, 1, (ctypes.c_double * N)(*self._radius))
        self.lmp.scatter_atoms("rmass", 1, 1, (ctypes.c_double * N)(*self._mass))
        self._fresh = True

    def gather(self, name, count):
        N = self.n_grains + self.n_wall
        data = self.lmp.gather_atoms(name, 1, count)
        return np.ctypeslib.as_array(data).reshape(N, count) if count > 1 else \
            np.ctypeslib.as_array(data).copy()

    def state(self):
        """``(position (N, 2), velocity (N, 2), omega_z (N,))`` of every atom, by id."""
        x = self.gather("x", 3)[:, :2].copy()
        v = self.gather("v", 3)[:, :2].copy()
        w = self.gather("omega", 3)[:, 2].copy()
        return x, v, w

    def run(self, steps):
        if steps <= 0:
            return
        pre = "yes" if self._fresh else "no"
        self.lmp.command(f"run {int(steps)} pre {pre} post no")
        self._fresh = False

    @property
    def step(self):
        return int(self.lmp.get_thermo("step"))

    def close(self):
        self.lmp.close()


class _Watchdog:
    """The Pymunk engine's watchdogs with the knobs of this one (one line each)."""

    def __init__(self, scene, max_speed, inside, dt):
        self.max_overlap, self.max_speed, self.inside = scene.watchdog.max_overlap, max_speed, inside
        self.knobs = (f"raise engine.contact_steps (now {scene.engine.contact_steps}; "
                      f"dt = {dt:.3g} τ)")
        self.stiff = f"raise engine.stiffness (now {scene.engine.stiffness:g} ρ·d²·g)"

    def check(self, pos, vel, overlap, t):
        if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(vel)):
            raise WatchdogError(f"t = {t:.4g} τ: grain positions are not finite: the integration "
                                f"blew up; {self.knobs}")
        vmax = float(np.sqrt((vel * vel).sum(axis=1)).max()) if len(vel) else 0.0
        if vmax > self.max_speed:
            raise WatchdogError(f"t = {t:.4g} τ: a grain moves at {vmax:.3g} √(gd), faster than "
                                f"free fall allows ({self.max_speed:.3g}): the kinetic energy "
                                f"exploded; {self.knobs}")
        if overlap > self.max_overlap:
            raise WatchdogError(f"t = {t:.4g} τ: grains overlap by {overlap:.3g} d (> "
                                f"watchdog.max_overlap = {self.max_overlap:g} d): the contacts "
                                f"are too soft; {self.stiff}")
        out = ~self.inside(pos)
        if out.any():
            raise WatchdogError(f"t = {t:.4g} τ: {int(out.sum())} grain(s) left the container: "
                                f"grains tunnel through the wall; {self.knobs} or {self.stiff}")


@dataclasses.dataclass
class _Phase:
    name: str
    duration: float            # τ
    record: bool = False
    start: object = None       # callable() or None


class _Drum:
    """The drum of :mod:`dem.drum` in LAMMPS: the same grains, the same ring of wall grains."""

    def __init__(self, scene, rng, dt):
        from dem import drum as pdrum
        from dem.engine import POUR_DAMPING, check_no_overlap, draw_radii
        from dem.scene import check_drum_holds, estimate_grain_count

        g, dr, w, r_run = scene.grains, scene.drum, scene.walls, scene.run
        R = dr.diameter_d / 2
        rw = w.wall_grain_d / 2
        n_wall = int(math.floor(2 * math.pi * (R + rw) / (2 * rw)))
        a = 2 * math.pi * np.arange(n_wall) / n_wall
        wall_pos = (R + rw) * np.column_stack([np.cos(a), np.sin(a)])
        check_drum_holds(scene, scene.path)
        n = estimate_grain_count(scene)
        pos = pdrum.fill_positions(rng, R, n, g.size_max)       # the Pymunk drum's draws
        radius = draw_radii(rng, n, g.size_min, g.size_max)
        check_no_overlap(pos, radius)
        self.radius, self.mass = radius, bead_mass(radius)
        self.omega = pdrum.omega(scene)
        self.limit = R + 2 * rw
        half = R + 2 * w.wall_grain_d + 1.0
        lmp = self.lmp = Lammps(scene, dt, ((-half, half), (-half, half)))
        lmp.create(pos, radius, self.mass, 1)
        wall_r = np.full(n_wall, rw)
        lmp.create(wall_pos, wall_r, WALL_MASS_FACTOR * float(self.mass.max()) * np.ones(n_wall), 2)
        self.all_radius = np.concatenate([radius, wall_r])
        lmp.contacts()
        lmp.commands("fix gravity grains gravity 1.0 vector 0.0 -1.0 0.0")
        self.damping = scene.engine.damping
        self.pour_damping = min(self.damping, POUR_DAMPING)
        self._set_damping(self.pour_damping)
        phases = [_Phase("settle", r_run.settle_time),
                  _Phase("warm-up", r_run.warmup_time, start=self.spin_up),
                  _Phase("record", r_run.record_time, record=True)]
        if r_run.warmup_time == 0:
            phases[2].start = self.spin_up
        self.phases = phases
        d, tau = g.diameter, scene.tau
        self.geometry = dict(kind="drum", g=r_run.g, d=d, density=g.density, flow_direction=-1,
                             center_x=0.0, center_y=0.0, radius=R * d, omega=self.omega / tau,
                             froude=dr.froude, fill_fraction=dr.fill_fraction,
                             wall_grain_diameter=w.wall_grain_d * d, n_wall_grains=n_wall)
        self.max_speed = scene.watchdog.speed_factor * math.sqrt(2 * 2 * R)

    def _set_damping(self, keep):
        """Remove the fraction 1 − ``keep`` of each grain's velocity per τ (a force −λ·m·v)."""
        lmp = self.lmp
        if getattr(self, "_damped", False):
            lmp.commands("unfix damping")
            self._damped = False
        if keep < 1.0:
            lam = -math.log(keep)
            lmp.commands(f"variable damp_x atom -{lam!r}*mass*vx",
                         f"variable damp_y atom -{lam!r}*mass*vy",
                         "fix damping grains addforce v_damp_x v_damp_y 0.0")
            self._damped = True

    def spin_up(self):
        self._set_damping(self.damping)
        period = 2 * math.pi / self.omega
        self.lmp.commands(f"fix turn wall move rotate 0.0 0.0 0.0 0.0 0.0 1.0 {period!r} "
                          "units box")

    def inside(self, p):
        return p[:, 0] ** 2 + p[:, 1] ** 2 < self.limit * self.limit


def _parameters(scene, dt, geometry, versions, lmp):
    from dem.atomic import dumps_json

    eng = scene.engine
    return dict(scene_text=scene.text, scene_changes=dumps_json(scene.changes),
                scene_file=str(scene.path), scene_name=scene.name, seed=scene.scene.seed,
                kind=scene.scene.kind, engine="lammps", lammps_version=str(lmp.lmp.version()),
                stiffness=eng.stiffness, contact_steps=eng.contact_steps, threads=1,
                solver="lammps", dt=dt * scene.tau, dt_tau=dt, tau=scene.tau,
                checkpoint_interval=scene.run.checkpoint_interval, **versions,
                geometry=geometry)


def simulate(scene, out, *, versions, result, force=False, progress=None, resume=False):
    """Run ``scene`` on LAMMPS and write ``out/trajectory.h5`` and ``out/summary.json``.

    Called by :func:`dem.loop.simulate` for ``engine.name = "lammps"``, with its
    arguments, the run's ``versions`` (:func:`dem.loop.versions`) and the
    ``result`` class to return (:class:`dem.loop.SimulationResult`); ``resume``
    starts again (no checkpoint is written yet by this engine).
    """
    from dem.atomic import write_json_atomic
    from dem.h5md import TrajectoryWriter
    from dem.scene import Scene, load_scene

    SimulationResult = result

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    dt = check_scene(scene)
    require_lammps(scene.path or "<scene>")
    out = Path(out)
    traj_path = out / "trajectory.h5"
    if traj_path.exists() and not (force or resume):
        raise FileExistsError(f"{traj_path} exists (a trajectory); pass --force (force=True) "
                              "to start again")
    rng = np.random.default_rng(scene.scene.seed)
    setup = _Drum(scene, rng, dt)
    lmp = setup.lmp
    out.mkdir(parents=True, exist_ok=True)
    watchdog = _Watchdog(scene, setup.max_speed, setup.inside, dt)
    n = lmp.n_grains
    d, tau, rho = scene.grains.diameter, scene.tau, scene.grains.density
    V, M = math.sqrt(scene.run.g * d), rho * d**3
    params = _parameters(scene, dt, setup.geometry, versions, lmp)
    writer = TrajectoryWriter(
        traj_path, radius=setup.radius * d, mass=setup.mass * M, fields=scene.run.fields,
        observables={"kinetic_energy": "J", "grain_count": "1", "max_overlap": "m",
                     "mean_overlap": "m"},
        parameters=params, creator_version=params["suite_version"])
    inertia_factor = 0.4
    check_steps = max(1, int(round(scene.watchdog.check_interval * CHECK_DT / dt)))
    worst = [0.0]
    overlap_sum = [0.0, 0]

    def look():
        x, v, w = lmp.state()
        ov = grain_overlaps(x, setup.all_radius, n)
        big = float(ov.max()) if ov.size else 0.0
        worst[0] = max(worst[0], big)
        watchdog.check(x[:n], v[:n], big, step * dt)
        return x[:n], v[:n], w[:n], big, float(ov.mean()) if ov.size else 0.0

    t0 = time.perf_counter()
    step = 0
    phase_log = []
    interrupted = False
    try:
        for phase in setup.phases:
            if phase.start is not None:
                phase.start()
            n_steps = int(round(phase.duration / dt))
            rec = max(1, int(round(scene.run.record_interval / dt))) if phase.record else None
            tp, k = time.perf_counter(), 0
            while True:
                if rec is not None and k % rec == 0:
                    pos, vel, ang, big, mean = look()
                    overlap_sum[0] += mean
                    overlap_sum[1] += 1
                    ke = 0.5 * float(np.sum(setup.mass * np.sum(vel * vel, axis=1))
                                     + np.sum(inertia_factor * setup.mass * setup.radius**2
                                              * ang * ang))
                    fields = dict(position=pos * d, velocity=vel * V, angular_velocity=ang / tau)
                    writer.write_frame(step, step * dt * tau,
                                       **{f: fields[f] for f in scene.run.fields},
                                       observables=dict(kinetic_energy=ke * M * V * V,
                                                        grain_count=float(n),
                                                        max_overlap=big * d,
                                                        mean_overlap=mean * d))
                if k == n_steps:
                    break
                nxt = min(n_steps, k + check_steps)
                if rec is not None:
                    nxt = min(nxt, (k // rec + 1) * rec)
                lmp.run(nxt - k)
                step += nxt - k
                k = nxt
                if rec is None or k % rec != 0:
                    look()
            phase_log.append(dict(name=phase.name, steps=n_steps, time_tau=n_steps * dt,
                                  ended_early=False, wall_time_s=time.perf_counter() - tp,
                                  grain_steps=n_steps * n))
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        wall = time.perf_counter() - t0
        mean_ov = overlap_sum[0] / overlap_sum[1] if overlap_sum[1] else 0.0
        writer.close(dict(n_grains=n, steps=step, frames=writer.n_frames, wall_time_s=wall,
                          simulated_time_s=step * dt * tau, interrupted=interrupted,
                          completed=len(phase_log) == len(setup.phases), max_overlap_d=worst[0],
                          mean_overlap_d=mean_ov, grain_steps_per_s=step * n / max(wall, 1e-9),
                          checkpoints=0, engine="lammps"))
        lmp.close()
    res = SimulationResult(
        trajectory=traj_path, n_grains=n, steps=step, frames=writer.n_frames,
        simulated_time=step * dt * tau, simulated_time_tau=step * dt, wall_time=wall,
        grain_steps_per_second=step * n / max(wall, 1e-9),
        wall_time_per_simulated_second=wall / max(step * dt * tau, 1e-300),
        max_overlap_d=worst[0], phases=tuple(phase_log), inserted=n, removed=0)
    write_json_atomic(out / "summary.json", dict(res.as_dict(), mean_overlap_d=mean_ov,
                                                 engine="lammps"))
    return res
