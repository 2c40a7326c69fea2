"""The LAMMPS engine: the suite's scenes on soft spheres (LAMMPS' GRANULAR package).

A second DEM engine beside Pymunk's rigid contacts, selected by ``[engine] name =
"lammps"`` and installed with the extra ``pip install -e '.[lammps]'`` (the
``lammps``, ``mpi4py`` and ``mpich`` wheels). The scene builds the same grains as
the Pymunk scene (the same random draws: positions, then radii), steps them in
LAMMPS through its Python module and writes the same ``trajectory.h5`` through
:class:`dem.h5md.TrajectoryWriter` (same groups, same ``/parameters/geometry``),
so the coarse-graining, calibration, continuum and comparison stages read it
unchanged. The drum (:mod:`dem.lammps_drum`), the rough incline (:mod:`dem.lammps_incline`:
periodic along x in LAMMPS itself, no ghosts), the heap and the avalanches of
``build = "heap"`` and ``"pour"`` (:mod:`dem.lammps_heap`: fed at the wall, open at
the foot, a variable trajectory; the heap avalanche builds its own heap pile in the
same run, the poured one Pymunk's wedge) are built.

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
* the incline's base is the n wall grains of one period (type 2, frozen, of the
  same mass as the drum's wall grains), gravity turned by θ is ``fix gravity``
  along g·(sin a, −cos a), a = −θ, and a phase may end early (``until``: the
  incline's :class:`dem.incline.SteadyFlow`, the heap's
  :class:`dem.heap.SteadyDetector`, the avalanche's rest and stop, checked at
  every watchdog check), a setup may act between chunks of steps
  (``after_steps``: the heap's feed and removal, every ``HOOK_INTERVAL``) and set
  the time to its next frame (``frame_interval``: the avalanche's, shorter while
  grains flow; frames fall on whole steps);
* the pour's damping (:data:`dem.engine.POUR_DAMPING`) and ``engine.damping``
  remove the same fraction of each grain's velocity per τ as Pymunk's space
  damping, as a force −λ·m·v (λ = −ln damping; spins are not damped).

With ``run.stresses = true`` every frame records the contacts as the Pymunk
engine does (``/contacts`` of :mod:`dem.h5md`): LAMMPS' ``compute pair/local``
(the normal and tangential force on atom I, and x_I − x_J) and ``compute
property/local`` (the two atom ids) over the touching pairs, gathered on rank 0
(:meth:`Lammps.contact_forces`, :func:`suite_contacts`). Grain a is the grain,
a wall grain is b = −1 with the contact point (the middle of the two surface
points). The force is the contact law at the frame's positions and velocities:
a grain's recorded contacts, its weight and its drag are LAMMPS' force on it
exactly (to 1e-14); the dashpot sees the full-step velocity where the step's
force saw the half-step one (nothing for a bed at rest). The heap's smooth wall
(``fix wall/gran``) gives no pairs: its contacts are the fix's own (its
``contacts`` array, :meth:`Lammps.wall_contacts`), b = −1 with the point midway
between the wall and the grain's surface beyond it; they are the fix's last
evaluation, the step's force (half-step velocity) unless LAMMPS was just set up.
The heap's atoms are mapped to the frame's slots by their ids (``atom_rows``).

The watchdogs check every ``watchdog.check_interval`` × 0.02 τ of simulated time
(the interval of a Pymunk run at its default step) and at every frame.

The incline's trajectory opens at its first frame, once the phases before the
record have completed ``/parameters/geometry`` (its tilt, steady or stopped); the
drum's when the run starts, as with Pymunk.

Checkpoints (``run.checkpoint_interval``) are a LAMMPS restart file
``checkpoint-STEP.lammps`` (atoms, contact histories, the state of ``fix
move``) and ``checkpoint.pickle`` (:mod:`dem.checkpoint`: the loop's counters,
the setup's data, the trajectory's arguments; it names the restart file). The run
goes on from the restored restart at every checkpoint, so a killed run resumed
from its last checkpoint is bit-identical to the run that was not killed.
"""
from __future__ import annotations

import ctypes
import math
import sys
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


def require_lammps(where="<scene>"):
    """Import LAMMPS (MPI first, so that its MPI library is found); one line if it is missing."""
    try:
        from mpi4py import MPI  # noqa: F401  (loads libmpi before liblammps)
        import lammps
    except ImportError as exc:
        raise SceneError(f"{where}: engine.name = 'lammps' needs LAMMPS, which is not installed "
                         f"({exc}); install the extra: pip install -e '.[lammps]'") from None
    return lammps


def mpi_world():
    """``(rank, size)`` of this process in MPI_COMM_WORLD (``(0, 1)`` outside ``mpiexec``)."""
    from mpi4py import MPI

    return MPI.COMM_WORLD.Get_rank(), MPI.COMM_WORLD.Get_size()


def _barrier():
    from mpi4py import MPI

    MPI.COMM_WORLD.Barrier()


class _NoWriter:
    """What the ranks other than 0 have instead of the trajectory writer: a frame counter."""

    def __init__(self, n_frames=0):
        self.n_frames = n_frames

    def write_frame(self, *args, **kwargs):
        self.n_frames += 1

    def flush(self):
        pass

    def close(self, summary=None):
        pass


class View:
    """What a phase's end test (:class:`dem.incline.SteadyFlow`) reads of the run: the grains
    (``read()``: positions, velocities, spins), the time ``t`` and the phase's ``phase_time`` (τ)."""

    def __init__(self, pos, vel, ang, t, phase_time):
        self._state = (pos, vel, ang)
        self.t, self.phase_time = t, phase_time

    def read(self):
        return self._state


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
    from dem.grains import BEAD_MASS_FACTOR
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
    if scene.scene.kind not in BUILDERS:
        raise SceneError(f"{where}: scene.kind = {scene.scene.kind!r} is not built by "
                         f"engine.name = 'lammps' yet; allowed: {', '.join(map(repr, BUILDERS))} "
                         "(or engine.name = 'pymunk')")
    for key, e in (("grains.restitution", scene.grains.restitution),
                   ("walls.restitution", scene.walls.restitution)):
        if e <= 0.0:
            raise SceneError(f"{where}: {key} = {e:g} with engine.name = 'lammps'; allowed: > 0 "
                             "(the dashpot of a restitution of 0 is infinite)")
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


def suite_contacts(id_i, id_j, force, branch, pos, radius, n_grains, period=None, rows=None,
                   wall=None):
    """LAMMPS' touching pairs as the Pymunk engine records them: ``(slot_a, slot_b, force, point)``.

    ``id_i``, ``id_j``, ``force`` (on i by j) and ``branch`` (x_i − x_j, the
    image LAMMPS used) are :meth:`Lammps.contact_forces`' rows; ``pos`` (N, 2)
    and ``radius`` (N,) every atom's by row, the grains first (``n_grains``),
    then the wall grains; ``rows`` maps an atom id to its row (−1: none; None:
    row = id − 1, the drum's and the incline's fixed atoms). Grain a is always
    a grain: a pair whose atom i is a wall grain is turned round (force and
    branch negated), and a wall grain is b = −1, as Pymunk's walls and base. The
    point is the middle of the two surface points, x_a − ½(r_a + |x_a − x_b| −
    r_b)·n̂ with n̂ along x_a − x_b, as Pymunk's. The rows of the two LAMMPS
    computes are checked to be the same pairs: the branch from the ids'
    positions (the nearest image along x with a ``period``) must be LAMMPS' own.

    ``wall``: :meth:`Lammps.wall_contacts`' ``(id, force on the grain, point on the
    wall)`` of a smooth wall (``fix wall/gran``), appended with b = −1 and the point
    the middle of the wall's point and the grain's surface point facing it.
    """
    def row(ids):
        ids = np.asarray(ids, dtype=np.int64)
        return ids - 1 if rows is None else np.asarray(rows)[ids]

    a, b = row(id_i), row(id_j)
    if np.any(a < 0) or np.any(b < 0):
        raise RuntimeError("LAMMPS gave a contact of an atom that is no grain or wall grain")
    force, branch = np.array(force, dtype=float), np.array(branch, dtype=float)
    mine = pos[a] - pos[b]
    if period is not None:
        mine[:, 0] -= period * np.round(mine[:, 0] / period)
    if len(a) and not np.allclose(mine, branch, rtol=0.0, atol=1e-9):
        raise RuntimeError("LAMMPS' contact forces and contact pairs are not in the same order")
    swap = a >= n_grains
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    force[swap] *= -1.0
    branch[swap] *= -1.0
    if np.any(a >= n_grains):
        raise RuntimeError("LAMMPS gave a contact between two wall grains")
    dist = np.sqrt((branch * branch).sum(axis=1))
    n_hat = branch / np.maximum(dist, 1e-300)[:, None]
    point = pos[a] - 0.5 * (radius[a] + dist - radius[b])[:, None] * n_hat
    b = np.where(b >= n_grains, -1, b)
    if wall is not None:
        wa = row(wall[0])
        if np.any(wa < 0) or np.any(wa >= n_grains):
            raise RuntimeError("LAMMPS gave a wall contact of an atom that is no grain")
        to_wall = np.asarray(wall[2], dtype=float) - pos[wa]
        gap = np.sqrt((to_wall * to_wall).sum(axis=1))
        surface = pos[wa] + (radius[wa] / np.maximum(gap, 1e-300))[:, None] * to_wall
        a, b = np.concatenate([a, wa]), np.concatenate([b, np.full(len(wa), -1)])
        force = np.vstack([force, np.asarray(wall[1], dtype=float).reshape(-1, 2)])
        point = np.vstack([point, 0.5 * (surface + np.asarray(wall[2], dtype=float))])
    return a, b, force, point


class Lammps:
    """One LAMMPS instance in grain units, 2D, spheres of two types: grains (1) and wall grains (2).

    Atom ids are 1..N: the grains first (slot i has id i + 1), then the wall grains.
    ``periodic_x``: the box is periodic along x (the incline), else walled.
    Made from a box (a new run) or from a LAMMPS restart file (``restart``: the
    atoms, their contact histories, the groups and the state of ``fix move``);
    the commands that a restart file does not keep are given again by the caller.
    """

    def __init__(self, scene, dt, box=None, restart=None, cmdargs=(), periodic_x=False):
        lammps = require_lammps(scene.path or "<scene>")
        self.lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite",
                                          *cmdargs])
        self.scene, self.dt = scene, dt
        self.n_grains = self.n_wall = 0
        self.wall_fix = None        # the fix of a smooth wall (plane_wall)
        self._fresh = True          # the next run must do its setup (something changed)
        if restart is not None:
            self.commands(f'read_restart "{restart}"')
        else:
            (xlo, xhi), (ylo, yhi) = box
            self.commands(
                "units lj", "dimension 2", f"boundary {'p' if periodic_x else 'f'} f p",
                "atom_style sphere",
                "atom_modify map array",
                f"region box block {xlo!r} {xhi!r} {ylo!r} {yhi!r} -0.5 0.5 units box",
                "create_box 2 box")
        self.commands("comm_modify vel yes", f"neighbor {SKIN!r} bin",
                      "neigh_modify delay 0 every 1 check yes")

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
        if self.scene.run.stresses:
            # the touching pairs (sum of radii): the force on I (normal fx fy, tangential
            # p1 p2), the branch x_I - x_J (p10 p11), and the atom ids of the same rows
            self.commands("compute contact_force all pair/local fx fy p1 p2 p10 p11 cutoff radius",
                          "compute contact_ids all property/local patom1 patom2 cutoff radius")

    def plane_wall(self, x):
        """A smooth wall: the plane at ``x`` (d) below which the grains stay, with the
        grain-wall contact law (``fix wall/gran``, its tangential histories in restarts).

        With ``run.stresses`` the fix keeps its contacts (``contacts``: a per-atom
        array of 8 columns, the flag of a contact, the force on the grain, the point
        of the wall, the radius), read by :meth:`wall_contacts`.
        """
        w, kn = self.scene.walls, self.scene.engine.stiffness
        self.commands(f"fix wall grains wall/gran granular "
                      f"{pair_coeff(kn, w.restitution, w.friction)} xplane NULL {x!r}"
                      + (" contacts" if self.scene.run.stresses else ""))
        self.wall_fix = "wall"

    def wall_contacts(self):
        """The grains touching the smooth wall on every rank, gathered on rank 0 (None on the
        others): ``(id, force on the grain (n, 2), point of the wall (n, 2))``, grain units.

        The fix's contacts of its last evaluation: the step's force (the dashpot saw the
        half-step velocity), or the setup's after :meth:`contact_forces` set LAMMPS up.
        """
        from lammps import LMP_STYLE_ATOM, LMP_TYPE_ARRAY
        from mpi4py import MPI

        nl = self.lmp.extract_global("nlocal")
        got = self.lmp.numpy.extract_fix(self.wall_fix, LMP_STYLE_ATOM, LMP_TYPE_ARRAY)
        arr = np.zeros((0, 8)) if got is None or nl == 0 else np.array(got[:nl], dtype=float)
        ids = np.asarray(self.lmp.numpy.extract_atom("id")[:nl], dtype=float)
        touch = arr[:, 0] > 0.0
        mine = np.column_stack([ids[touch], arr[touch, 1:3], arr[touch, 4:6]])
        parts = MPI.COMM_WORLD.gather(mine, root=0)
        if parts is None:
            return None
        rows = np.concatenate(parts)
        return np.rint(rows[:, 0]).astype(np.int64), rows[:, 1:3], rows[:, 3:5]

    def contact_forces(self):
        """The touching pairs of every rank, gathered on rank 0 (None on the others).

        Returns ``(id_i, id_j, force on i by j (n, 2), x_i − x_j (n, 2))`` in grain
        units, each pair once. The force is the pair style's ``single()``: the
        contact law at the current positions, velocities and tangential histories
        (at the end of a step its dashpot sees the full-step velocities, where
        the step's force saw the half-step ones: a difference of one step's
        velocity change times the dashpot, nothing for a bed at rest).
        """
        from lammps import LMP_STYLE_LOCAL, LMP_TYPE_ARRAY
        from mpi4py import MPI

        if self._fresh:             # the computes need the run's setup (neighbour lists)
            self.lmp.command("run 0 pre yes post no")
            self._fresh = False
        rows = []
        for name, width in (("contact_force", 6), ("contact_ids", 2)):
            a = self.lmp.numpy.extract_compute(name, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY)
            a = np.zeros((0, width)) if a is None else np.array(a, dtype=float).reshape(-1, width)
            rows.append(a)
        if len(rows[0]) != len(rows[1]):
            raise RuntimeError(f"LAMMPS gave {len(rows[0])} contact forces and "
                               f"{len(rows[1])} contact pairs")
        parts = MPI.COMM_WORLD.gather(np.hstack([rows[1], rows[0]]), root=0)
        if parts is None:
            return None
        allrows = np.concatenate(parts)
        ids = np.rint(allrows[:, :2]).astype(np.int64)
        force = allrows[:, 2:4] + allrows[:, 4:6]
        return ids[:, 0], ids[:, 1], force, allrows[:, 6:8]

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
        data = np.ctypeslib.as_array(self.lmp.gather_atoms(name, 1, count))
        return data.reshape(N, count) if count > 1 else data.copy()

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

    def write_restart(self, path):
        self.lmp.command(f'write_restart "{path}"')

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




def _drum_class(scene):
    from dem.lammps_drum import Drum

    return Drum


def _heap_class(scene):
    """The heap's, the heap-pile avalanche's or the poured avalanche's class."""
    from dem.lammps_heap import Avalanche, Heap, PourAvalanche

    if scene.scene.kind == "heap":
        return Heap
    return Avalanche if scene.avalanche.build == "heap" else PourAvalanche


def _incline_class(scene):
    from dem.lammps_incline import Incline

    return Incline


#: the scene kinds this engine builds, each with the class of its setup (scene -> class)
BUILDERS = {"drum": _drum_class, "heap": _heap_class, "avalanche": _heap_class,
            "incline": _incline_class}


def build_setup(scene, dt):
    """The scene's grains and walls in a new LAMMPS instance (the kind's class)."""
    rng = np.random.default_rng(scene.scene.seed)
    return BUILDERS[scene.scene.kind](scene)(scene, rng, dt, Lammps, WALL_MASS_FACTOR)


def restore_setup(state, restart):
    """The setup of a checkpoint (its plain ``state``) in LAMMPS restored from ``restart``."""
    return BUILDERS[state["scene"].scene.kind](state["scene"]).restored(state, restart)


def _parameters(scene, dt, geometry, versions, lmp):
    from dem.atomic import dumps_json

    eng = scene.engine
    return dict(scene_text=scene.text, scene_changes=dumps_json(scene.changes),
                scene_file=str(scene.path), scene_name=scene.name, seed=scene.scene.seed,
                kind=scene.scene.kind, engine="lammps", lammps_version=str(lmp.lmp.version()),
                stiffness=eng.stiffness, contact_steps=eng.contact_steps, threads=1,
                ranks=mpi_world()[1],
                solver="lammps", dt=dt * scene.tau, dt_tau=dt, tau=scene.tau,
                checkpoint_interval=scene.run.checkpoint_interval, **versions,
                geometry=geometry)


class _Run:
    """Steps a LAMMPS scene through its phases, writing frames and checkpoints into ``out``.

    ``st`` is the run's plain state (counters, totals, the trajectory's
    arguments, the setup's data): with the LAMMPS restart file it names, it is
    the checkpoint. The trajectory opens when the run starts, or at its first
    frame for a setup whose phases complete the geometry
    (``OPENS_AT_FIRST_FRAME``: the incline's tilt, steady or stopped). At each
    checkpoint the run goes on from LAMMPS restored from the restart file just
    written, not from the live instance, as the Pymunk engine does: a run
    resumed from its last checkpoint then retraces what the killed run did.
    """

    def __init__(self, out, setup, st, versions, result):
        self.out, self.setup, self.st = Path(out), setup, st
        self.root = mpi_world()[0] == 0     # under mpiexec, rank 0 alone writes files
        self.versions, self.result = versions, result
        self.traj_path = self.out / "trajectory.h5"

    @classmethod
    def new(cls, scene, out, setup, versions, result):
        from dem.h5md import TrajectoryWriter  # noqa: F401  (fail early if h5py is missing)

        d, rho, dt = scene.grains.diameter, scene.grains.density, setup.dt
        params = _parameters(scene, dt, setup.geometry, versions, setup.lmp)
        writer_args = dict(
            radius=setup.radius * d, mass=setup.mass * rho * d**3, fields=scene.run.fields,
            observables={"kinetic_energy": "J", "grain_count": "1", "max_overlap": "m",
                         "mean_overlap": "m"},
            parameters=params, creator_version=params["suite_version"],
            # as the Pymunk engine: about 3 contacts per grain, at most 2 with the walls
            contacts=4 * len(setup.radius) if scene.run.stresses else 0)
        if getattr(setup, "VARIABLE", False):
            writer_args = None                  # when recording starts (variable_writer_args)
        ci = scene.run.checkpoint_interval
        st = dict(scene=scene, dt=dt, phase_index=0, in_phase=False, k=0, step=0, n_frames=0,
                  last_rec=-1, worst=0.0, ov_sum=0.0, ov_n=0, wall_time=0.0, phase_log=[],
                  phase_start_wall=0.0, writer_args=writer_args, params=params, n_checkpoints=0,
                  grain_steps=0,
                  checkpoint_steps=max(1, int(round(ci / dt))) if ci > 0 else None,
                  next_checkpoint=0 if ci > 0 else None, restart=None, resumed=False)
        return cls(out, setup, st, versions, result)

    @classmethod
    def restored(cls, out, st, versions, result):
        from dem.errors import CheckpointError

        restart = Path(out) / st["restart"]
        if not restart.exists():
            raise CheckpointError(f"{restart}: missing; the checkpoint of {out} needs this "
                                  "LAMMPS restart file to go on")
        st = dict(st, resumed=True)
        return cls(out, restore_setup(st["setup"], restart), st, versions, result)

    def wall(self):
        return self.st["wall_time"] + time.perf_counter() - self.t_session

    def look(self):
        st, setup = self.st, self.setup
        n = len(setup.radius)
        x, v, w = setup.read()
        self.x_all = x
        ov = grain_overlaps(x, setup.all_radius, n)
        big = float(ov.max()) if ov.size else 0.0
        st["worst"] = max(st["worst"], big)
        present = getattr(setup, "present", None)
        here = slice(None) if present is None else present
        self.watchdog.check(x[:n][here], v[here], big, st["step"] * st["dt"])
        return x[:n], v, w, big, float(ov.mean()) if ov.size else 0.0

    def write_frame(self):
        st, setup = self.st, self.setup
        scene = st["scene"]
        d, tau, rho = scene.grains.diameter, scene.tau, scene.grains.density
        V, M = math.sqrt(scene.run.g * d), rho * d**3
        # the contacts first: their first reading after a restore sets LAMMPS up, which
        # may move atoms across a periodic boundary
        got = setup.lmp.contact_forces() if scene.run.stresses else None
        # every rank gathers (a collective call); rank 0 alone gets the rows
        wall = setup.lmp.wall_contacts() if scene.run.stresses and setup.lmp.wall_fix else None
        pos, vel, ang, big, mean = self.look()
        kw = {}
        st["ov_sum"] += mean
        st["ov_n"] += 1
        inertia = 0.4 * setup.mass * setup.radius**2          # (2/5)·m·r², as nve/sphere
        ke = 0.5 * float(np.nansum(setup.mass * np.sum(vel * vel, axis=1))
                         + np.nansum(inertia * ang * ang))
        fields = dict(position=pos * d, velocity=vel * V, angular_velocity=ang / tau)
        obs = dict(kinetic_energy=ke * M * V * V, grain_count=float(self.n_present()),
                   max_overlap=big * d, mean_overlap=mean * d)
        if getattr(setup, "VARIABLE", False):
            from dem.h5md import pad_rows

            if st["writer_args"] is None:       # the capacity is fixed when recording starts
                st["writer_args"] = self.variable_writer_args(setup.open_trajectory())
                pos, vel, ang, _, _ = self.look()      # the slots compacted
                fields = dict(position=pos * d, velocity=vel * V, angular_velocity=ang / tau)
            cap = setup.slots.capacity
            fields = {f: pad_rows(a, cap, np.nan) for f, a in fields.items()}
            kw["id"] = pad_rows(setup.slots.ids, cap, -1)
            obs.update(inserted=float(setup.slots.inserted), present=float(setup.n_present),
                       removed=float(setup.slots.removed), frozen=0.0, sleeping=0.0)
        if got is not None:         # by the slots of the frame (locked above when it opens)
            a, b, force, point = suite_contacts(*got, self.x_all, setup.all_radius,
                                                len(setup.radius), getattr(setup, "period", None),
                                                getattr(setup, "atom_rows", None), wall)
            kw["contacts"] = (a, b, force * M * scene.run.g, point * d)   # force unit ρ·d³·g
        if self.writer is None:
            from dem.h5md import TrajectoryWriter

            self.writer = TrajectoryWriter(self.traj_path, **st["writer_args"])
        self.writer.write_frame(st["step"], st["step"] * st["dt"] * tau,
                                **{f: fields[f] for f in scene.run.fields},
                                observables=obs, **kw)

    def record_steps(self, rec):
        """Steps to the next frame: ``rec``, or the setup's ``frame_interval()`` (τ; the
        avalanche records faster while grains flow)."""
        interval = getattr(self.setup, "frame_interval", None)
        if interval is None:
            return rec
        return max(1, int(round(interval() / self.st["dt"])))

    def n_present(self):
        return getattr(self.setup, "n_present", len(self.setup.radius))

    def variable_writer_args(self, radius):
        """The writer's arguments of a run whose grains come and go, ``radius`` per slot (d)."""
        from dem.grains import BEAD_MASS_FACTOR

        scene = self.st["scene"]
        d, rho = scene.grains.diameter, scene.grains.density
        params = self.st["params"]
        return dict(radius=radius * d, mass=BEAD_MASS_FACTOR * radius**3 * rho * d**3,
                    fields=scene.run.fields,
                    observables={"kinetic_energy": "J", "grain_count": "1", "max_overlap": "m",
                                 "mean_overlap": "m", "inserted": "1", "present": "1",
                                 "removed": "1", "frozen": "1", "sleeping": "1"},
                    parameters=params, creator_version=params["suite_version"], variable=True,
                    # as the Pymunk engine: about 3 contacts per grain, at most 2 with the walls
                    contacts=4 * len(radius) if scene.run.stresses else 0)

    def checkpoint(self):
        import os

        from dem import checkpoint

        st = self.st
        st["wall_time"] = self.wall()
        self.t_session = time.perf_counter()
        if self.writer is not None:
            st["n_frames"] = self.writer.n_frames
            self.writer.flush()
        st["next_checkpoint"] = st["step"] + st["checkpoint_steps"]
        st["n_checkpoints"] += 1
        t0 = time.perf_counter()
        # a new name for each restart: the checkpoint on disk always names a complete one
        st["restart"] = f"checkpoint-{st['step']}.lammps"
        tmp = self.out / f".{st['restart']}.tmp"
        self.setup.lmp.write_restart(tmp)       # every rank: LAMMPS' rank 0 writes the file
        st["setup"] = self.setup.state()
        if self.root:
            os.replace(tmp, self.out / st["restart"])
            payload = checkpoint.dumps(st)
            checkpoint.save(self.out / checkpoint.FILENAME, payload, versions=self.versions,
                            engine="lammps", lammps_version=str(self.setup.lmp.lmp.version()),
                            scene_name=st["scene"].name, step=st["step"],
                            time_tau=st["step"] * st["dt"], frames=st["n_frames"],
                            restart=st["restart"])
            # the older restarts (a run killed between the save and this cleanup leaves one)
            for path in self.out.glob("checkpoint-*.lammps"):
                if path.name != st["restart"]:
                    path.unlink(missing_ok=True)
        self.setup.lmp.close()
        _barrier()                              # the restart is in place for every rank
        self.setup = restore_setup(st["setup"], self.out / st["restart"])
        self.checkpoint_seconds += time.perf_counter() - t0

    def run(self, progress=None):
        from tqdm import tqdm

        from dem import checkpoint
        from dem.atomic import write_json_atomic
        from dem.h5md import TrajectoryWriter

        st, scene = self.st, self.st["scene"]
        dt = st["dt"]
        self.watchdog = _Watchdog(scene, self.setup.max_speed, self.setup.inside, dt)
        check_steps = max(1, int(round(scene.watchdog.check_interval * CHECK_DT / dt)))
        # a setup that acts between steps (the heap's feed) may ask for shorter chunks
        hook_steps = max(1, int(round(getattr(self.setup, "HOOK_INTERVAL", math.inf) / dt))
                         if hasattr(self.setup, "HOOK_INTERVAL") else check_steps)
        rec = max(1, int(round(scene.run.record_interval / dt)))
        self.t_session = time.perf_counter()
        self.checkpoint_seconds = 0.0
        if not self.root:
            self.writer = _NoWriter(st["n_frames"])
        elif st["resumed"] and (st["n_frames"] or not self.setup.OPENS_AT_FIRST_FRAME):
            self.writer = TrajectoryWriter.continue_from(self.traj_path, st["n_frames"],
                                                         **st["writer_args"])
        elif not self.setup.OPENS_AT_FIRST_FRAME:
            self.writer = TrajectoryWriter(self.traj_path, **st["writer_args"])
        else:
            self.writer = None          # opened at the first frame (write_frame)
        durations = [duration for _, duration, _, _, _ in self.setup.phases]
        total = sum(int(round(t / dt)) for t in durations)
        done_before = sum(int(round(t / dt)) for t in durations[:st["phase_index"]]) + st["k"]
        bar = tqdm(total=total, initial=done_before, unit="step", desc=scene.name,
                   dynamic_ncols=True, mininterval=0.5,
                   disable=not self.root or ((not sys.stderr.isatty()) if progress is None
                                             else not progress))
        interrupted = False
        try:
            while st["phase_index"] < len(self.setup.phases):
                name, duration, record, start, until = self.setup.phases[st["phase_index"]]
                if not st["in_phase"]:
                    if start is not None:
                        self.setup.t = st["step"] * dt
                        getattr(self.setup, start)()
                    st.update(in_phase=True, k=0, last_rec=-1, next_rec=0,
                              phase_start_wall=self.wall(),
                              phase_start_step=st["step"],
                              phase_start_grain_steps=st["grain_steps"])
                n_steps = int(round(duration / dt))
                ended_early = False
                while True:
                    nc = st["next_checkpoint"]
                    if nc is not None and st["step"] >= nc:
                        self.checkpoint()
                    k = st["k"]
                    if record and k == st["next_rec"] and st["last_rec"] != k:
                        self.write_frame()
                        st["last_rec"], st["next_rec"] = k, k + self.record_steps(rec)
                    if k == n_steps:
                        break
                    nxt = min(n_steps, k + min(check_steps, hook_steps))
                    if record:
                        nxt = min(nxt, st["next_rec"])
                    if nc is not None:
                        nxt = min(nxt, k + max(1, st["next_checkpoint"] - st["step"]))
                    self.setup.lmp.run(nxt - k)
                    st["grain_steps"] = st["grain_steps"] + (nxt - k) * self.n_present()
                    bar.update(nxt - k)
                    st["step"] += nxt - k
                    st["k"] = nxt
                    hook = getattr(self.setup, "after_steps", None)
                    if until is None and hook is None:
                        if not (record and nxt == st["next_rec"]):
                            self.look()
                        continue
                    pos, vel, ang, _, _ = self.look()
                    self.setup.t = st["step"] * dt
                    view = View(pos, vel, ang, st["step"] * dt,
                                (st["step"] - st["phase_start_step"]) * dt)
                    if hook is not None:
                        hook(view)              # grains fed and removed
                    if until is not None and getattr(self.setup, until)(view):
                        if record and st["last_rec"] != st["k"]:
                            self.write_frame()      # the frame that ends the phase
                            st["last_rec"] = st["k"]
                            st["next_rec"] = st["k"] + self.record_steps(rec)
                        ended_early = True
                        break
                steps = st["step"] - st["phase_start_step"]
                st["phase_log"].append(dict(
                    name=name, steps=steps, time_tau=steps * dt, ended_early=ended_early,
                    wall_time_s=self.wall() - st["phase_start_wall"],
                    grain_steps=st["grain_steps"] - st["phase_start_grain_steps"]))
                st["phase_index"] += 1
                st["in_phase"] = False
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            bar.close()
            wall = self.wall()
            n = self.n_present()
            gsteps = st["grain_steps"]
            mean_ov = st["ov_sum"] / st["ov_n"] if st["ov_n"] else 0.0
            done = st["phase_index"] == len(self.setup.phases)
            n_frames = self.writer.n_frames if self.writer is not None else 0
            if self.writer is not None:
                self.writer.close(dict(
                    n_grains=n, steps=st["step"], frames=n_frames, wall_time_s=wall,
                    simulated_time_s=st["step"] * dt * scene.tau, interrupted=interrupted,
                    completed=done, max_overlap_d=st["worst"], mean_overlap_d=mean_ov,
                    grain_steps_per_s=gsteps / max(wall, 1e-9),
                    checkpoints=st["n_checkpoints"], engine="lammps"))
            self.setup.lmp.close()
        res = self.result(
            trajectory=self.traj_path, n_grains=n, steps=st["step"], frames=n_frames,
            simulated_time=st["step"] * dt * scene.tau, simulated_time_tau=st["step"] * dt,
            wall_time=wall, grain_steps_per_second=gsteps / max(wall, 1e-9),
            wall_time_per_simulated_second=wall / max(st["step"] * dt * scene.tau, 1e-300),
            max_overlap_d=st["worst"], phases=tuple(st["phase_log"]),
            inserted=self.setup.slots.inserted if hasattr(self.setup, "slots") else n,
            removed=self.setup.slots.removed if hasattr(self.setup, "slots") else 0,
            checkpoints=st["n_checkpoints"], checkpoint_seconds=self.checkpoint_seconds)
        if self.root:
            write_json_atomic(self.out / "summary.json",
                              dict(res.as_dict(), mean_overlap_d=mean_ov, engine="lammps"))
            # the run is complete: its checkpoint has nothing left to resume
            (self.out / checkpoint.FILENAME).unlink(missing_ok=True)
            for path in self.out.glob("checkpoint-*.lammps"):
                path.unlink(missing_ok=True)
        _barrier()
        return res


def simulate(scene, out, *, versions, result, force=False, progress=None, resume=False):
    """Run ``scene`` on LAMMPS and write ``out/trajectory.h5`` and ``out/summary.json``.

    Called by :func:`dem.simulate` (and :func:`dem.loop.simulate`) for ``engine.name =
    "lammps"``, with its arguments, the run's ``versions`` (:func:`dem.result.versions`)
    and the ``result`` class to return (:class:`dem.result.SimulationResult`). With
    ``resume``, a checkpoint of this same scene in ``out`` is gone on from.
    ``progress``: a progress bar (None: only on a terminal).
    """
    from dem import checkpoint
    from dem.errors import CheckpointError
    from dem.scene import Scene, load_scene

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    dt = check_scene(scene)
    require_lammps(scene.path or "<scene>")
    out = Path(out)
    traj_path, ck_path = out / "trajectory.h5", out / checkpoint.FILENAME
    if resume and ck_path.exists():
        try:
            head, payload = checkpoint.load(ck_path, versions)
            state = checkpoint.loads(payload) if head.get("engine") == "lammps" else None
        except CheckpointError:
            state = None
        if state is not None and head.get("frames") and not traj_path.exists():
            state = None    # its frames are gone: nothing to go on from (force starts again)
        if state is not None and state["scene"] == scene:
            return _Run.restored(out, state, versions, result).run(progress)
    if not force:
        for path, what in ((traj_path, "a trajectory"), (ck_path, "the checkpoint of a run")):
            if path.exists():
                raise FileExistsError(
                    f"{path} exists ({what}); pass --force to start again"
                    + (f", or --resume {out} to continue it" if path == ck_path else ""))
    _barrier()                  # every rank has looked before rank 0 writes anything
    setup = build_setup(scene, dt)
    if mpi_world()[0] == 0:
        out.mkdir(parents=True, exist_ok=True)
        ck_path.unlink(missing_ok=True)
        for path in out.glob("checkpoint-*.lammps"):     # of the run started again
            path.unlink()
    _barrier()
    return _Run.new(scene, out, setup, versions, result).run(progress)


def resume(out, payload, *, versions, result, progress=None):
    """Go on with the LAMMPS run whose checkpoint (already read and checked) is ``payload``."""
    from dem import checkpoint

    return _Run.restored(out, checkpoint.loads(payload), versions, result).run(progress)
