"""The engine loop: fixed time step, watchdogs, frames written to H5MD as they are recorded.

``simulate(scene, out)`` builds the scene, steps it through its phases (for the
drum: settle, warm-up, record; heap: settle, build until steady, warm-up,
record; avalanche: settle, then tilt and record until the flow stops), runs the
scene's hooks (insertion, removal at the open foot, freezing), checks the
watchdogs every ``watchdog.check_interval`` steps, writes one frame every
``run.record_interval`` (or the phase's own interval) while recording, and ends
with a summary. Grain units inside (d, τ, ρ·d³); SI in the file.

Piles. An avalanche of ``build = "heap"`` starts from the state of a heap at the end
of its build (:func:`dem.avalanche.pile_scene`). :func:`simulate` with ``piles`` (a
directory, the stage cache's) keeps that state of a heap run there, as
``pile-<key>.pickle`` (:func:`dem.heap.pile_key`: the hash of the heap's keys that
make it, :func:`dem.heap.pile_parameters`), when its build ends at the steady state;
an avalanche whose pile has the same key goes on from it instead of building it
(it waits while a heap of that key builds it). Without one, the avalanche builds
the pile itself, as a run of that heap, and keeps it. Either way the avalanche goes
on from the pile's pickle, restored, as a run goes on from a checkpoint: the same
pile gives the same avalanche, bit for bit, whoever built it (a restored Pymunk
space does not continue exactly as the live one). A kept pile of another key is not
taken: the log (logger ``dem.loop``) and the summary's ``pile`` name the keys that
differ from the nearest kept pile.

Scenes whose grains enter and leave (a :class:`~dem.engine.GrainSlots` in the
setup) get a variable-count trajectory whose capacity is fixed when its first
frame is written: the slots are compacted then, and the builder's
``extra_capacity`` bounds the grains still to come.
"""
from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dem import avalanche, checkpoint, drum, heap, incline
from dem.atomic import dumps_json, write_json_atomic
from dem.engine import (BEAD_MASS_FACTOR, BodyReader, ContactReader, GrainSlots, Watchdog,
                        kinetic_energy, max_overlap)
from dem.errors import CheckpointError
from dem.h5md import TrajectoryWriter, pad_rows
# the engine-neutral part (dem.result), imported back: ``from dem.loop import versions`` works
from dem.result import SimulationResult, versions
from dem.scene import Scene, load_scene

BUILDERS = {"drum": drum.build, "heap": heap.build, "avalanche": avalanche.build,
            "incline": incline.build}
#: scenes that start from another scene's pile: kind -> (the pile's scene or None, the
#: builder that goes on from the pile's Setup)
PILES = {"avalanche": (avalanche.pile_scene, avalanche.build_on_pile)}
#: the phase of a heap at whose end its state is a pile
PILE_PHASE = "build"
#: what the pile's phases are called in the run that goes on from it
PILE_PHASE_NAMES = {"settle": "pour"}

_log = logging.getLogger(__name__)


class _Loop:
    """What hooks, detectors and record intervals see of the running loop (grain units)."""

    def __init__(self, space, slots, dt):
        self.space, self.slots, self.dt = space, slots, dt
        self.reader = None      # a BodyReader, made by attach() (it does not pickle)
        self.step = 0
        self._cache_step = -1
        self._cache = None
        self._version = None
        self.phase = None
        self.phase_start_step = 0
        self.patch = None       # callable(pos, vel, ang) filling rows the space lacks (frozen)

    def __getstate__(self):
        state = self.__dict__.copy()
        state.update(reader=None, _cache=None, _cache_step=-1, _version=None)
        return state

    def attach(self):
        """Make the batch reader for the slots' bodies now (after a restore: new body ids)."""
        self.reader = BodyReader(self.space, self.slots.bodies)
        self._version = None
        self._cache_step = -1

    @property
    def t(self):
        """Simulated time (τ)."""
        return self.step * self.dt

    @property
    def phase_time(self):
        """Time since the current phase started (τ)."""
        return (self.step - self.phase_start_step) * self.dt

    def invalidate(self):
        """Bodies changed (frozen, released, added, removed): read them again."""
        self._cache_step = -1

    def read(self):
        """``(position, velocity, angular_velocity)`` per slot now, read once per step."""
        if self._version != self.slots.version:
            self.reader.set_ids(self.slots.body_ids)
            self._version = self.slots.version
            self._cache_step = -1
        if self._cache_step != self.step:
            self._cache = self.reader.read()
            if self.patch is not None:
                self.patch(*self._cache)
            self._cache_step = self.step
        return self._cache


def _fixed_slots(setup):
    """The slots of a scene with a fixed set of grains (the drum)."""
    slots = GrainSlots(setup.space, None)
    slots.bodies = list(setup.bodies)
    slots._radius = np.asarray(setup.radius, dtype=float)
    slots._id = np.arange(len(setup.bodies), dtype=np.int64)
    slots._bid = np.array([b.id for b in setup.bodies], dtype=np.int64)
    slots.inserted = slots.next_id = len(setup.bodies)
    return slots


class RunState:
    """Everything a run needs to go on, and nothing that does not pickle: a checkpoint.

    The scene's setup (its Pymunk space and the objects its phases and hooks
    use), the random generator they draw from, the loop's counters (phase,
    step in the phase, next frame, next checkpoint), the running totals and,
    once the trajectory is open, the arguments it was created with and the
    number of frames written. The batch readers are made again by
    :meth:`attach` (Pymunk gives restored bodies new ids).
    """

    def __init__(self, scene, pile=None, pile_record=None):
        self.scene = scene
        eng = scene.engine
        self.dt = eng.dt
        if pile is None:
            self.rng = np.random.default_rng(scene.scene.seed)
            self.setup = setup = BUILDERS[scene.scene.kind](scene, self.rng)
        else:    # the state of another run (a heap at the end of its build) goes on
            self.rng = pile.rng
            self.setup = setup = PILES[scene.scene.kind][1](scene, pile.setup)
        self.space = setup.space
        self.variable = setup.slots is not None
        self.slots = setup.slots if self.variable else _fixed_slots(setup)
        self.loop = _Loop(self.space, self.slots, self.dt)
        if setup.skips is not None:
            self.loop.patch = setup.skips.patch
        self.watchdog = Watchdog(max_overlap=scene.watchdog.max_overlap,
                                 max_speed=setup.max_speed, inside=setup.inside, dt=self.dt,
                                 iterations=eng.iterations)
        self.hooks = list(setup.hooks) + (setup.skips.hooks if setup.skips is not None else [])
        self.phase_steps = [int(round(p.duration / self.dt)) for p in setup.phases]
        self.total_steps = sum(self.phase_steps)
        self.phase_index = 0
        self.in_phase = False       # the current phase has started
        self.k = 0                  # steps into the current phase
        self.next_rec = 0           # phase step of the next frame
        self.last_rec = -1          # phase step of the last frame
        self.progress = 0           # steps shown by the progress bar
        self.worst_overlap = 0.0
        self.grain_steps = 0
        self.phase_log = []
        self.wall_time = 0.0        # s, spent by the sessions before the last checkpoint
        self.phase_start_wall = 0.0  # s, the run's clock when the current phase began
        self.phase_start_grain_steps = 0
        self.writer_args = None     # TrajectoryWriter arguments, once the trajectory is open
        self.n_frames = 0           # frames written at the last checkpoint
        ci = scene.run.checkpoint_interval
        self.checkpoint_steps = max(1, int(round(ci / self.dt))) if ci > 0 else None
        self.next_checkpoint = 0 if ci > 0 else None
        self.n_checkpoints = 0
        self.pile_record = pile_record   # SimulationResult.pile
        self.pile_for = None             # the scene whose pile this run builds
        if pile is not None:
            self._go_on_from(pile)
        self.attach()

    def _go_on_from(self, pile):
        """Take the pile's clock, counters and checkpoint schedule (its phases are done)."""
        self.loop = pile.loop
        self.loop.patch = self.setup.skips.patch if self.setup.skips is not None else None
        self.phase_log = [dict(p, name=PILE_PHASE_NAMES.get(p["name"], p["name"]))
                          for p in pile.phase_log]
        self.progress = pile.progress
        self.total_steps = pile.progress + sum(self.phase_steps)
        self.worst_overlap, self.grain_steps = pile.worst_overlap, pile.grain_steps
        self.n_checkpoints, self.next_checkpoint = pile.n_checkpoints, pile.next_checkpoint
        # the wall time of this run: the pile's build when it built it, else none
        self.wall_time = 0.0 if self.pile_record["reused"] else pile.wall_time
        self.setup.geometry["pile_key"] = self.pile_record["key"]

    def __getstate__(self):
        state = self.__dict__.copy()
        state["contact_reader"] = None
        return state

    def attach(self):
        """Make what does not pickle: the batch readers (restored bodies have new ids)."""
        self.slots.rebind()
        self.loop.attach()
        self.contact_reader = ContactReader(self.space) if self.scene.run.stresses else None

    def restored(self):
        """Finish a state just unpickled: readers, and the broad phase Pymunk does not pickle."""
        if self.scene.engine.spatial_index == "spatial_hash":
            self.space.use_spatial_hash(1.2, 4000)
        self.attach()
        return self

    @property
    def done(self):
        return self.phase_index == len(self.phase_steps)

    def interval_steps(self, phase):
        iv = phase.record_interval
        if iv is None:
            iv = self.scene.run.record_interval
        elif callable(iv):
            iv = iv(self.loop)
        return max(1, int(round(iv / self.dt)))

    def open_trajectory(self):
        """The trajectory writer's arguments, fixed now (variable runs: the capacity too)."""
        scene, setup, slots, dt, tau = self.scene, self.setup, self.slots, self.dt, self.scene.tau
        eng = scene.engine
        params = dict(scene_text=scene.text, scene_changes=dumps_json(scene.changes),
                      scene_file=str(scene.path), scene_name=scene.name,
                      seed=scene.scene.seed, kind=scene.scene.kind, threads=eng.threads,
                      solver=eng.solver, dt=dt * tau, dt_tau=dt, tau=tau,
                      checkpoint_interval=scene.run.checkpoint_interval, **versions(),
                      geometry=setup.geometry)
        if self.variable:
            keep = slots.compact()
            if setup.skips is not None:
                setup.skips.compacted(keep)
            extra = setup.extra_capacity
            capacity = slots.lock(extra() if callable(extra) else extra)
            # the radius is per slot and written once: the slots still empty have their
            # radii drawn in advance (GrainSlots.lock), the grains fed later take them
            radius = np.array(slots.all_radii[:capacity], dtype=float)
        else:
            capacity = slots.n_slots
            radius = np.array(slots.radius, dtype=float)
        d, rho = scene.grains.diameter, scene.grains.density
        obs_units = {"kinetic_energy": "J", "grain_count": "1", "max_overlap": "m"}
        if self.variable:
            obs_units.update(inserted="1", present="1", removed="1", frozen="1", sleeping="1")
        # a 2D packing of disks has about 3 contacts per grain (6 neighbours, each
        # counted twice) and at most 2 with the walls and base: 4 rows per slot
        self.writer_args = dict(
            radius=radius * d, mass=BEAD_MASS_FACTOR * radius**3 * rho * d**3,
            fields=scene.run.fields, observables=obs_units, parameters=params,
            creator_version=params["suite_version"], variable=self.variable,
            contacts=4 * capacity if self.contact_reader is not None else 0)
        return self.writer_args


class _Driver:
    """Steps a :class:`RunState` to its end, writing frames and checkpoints into ``out``.

    At each checkpoint the state is pickled, written, and the run goes on from
    an unpickled copy of it, not from the live objects: Pymunk 7.4 does not
    continue a restored space exactly as the original (measured: velocities
    differ after one step), but two restores of one pickle continue bit for
    bit, so a run resumed from its last checkpoint retraces what the killed
    run did.
    """

    def __init__(self, state, out, progress, pile=None):
        self.st = state
        self.out = Path(out)
        self.traj_path = self.out / "trajectory.h5"
        self.checkpoint_path = self.out / checkpoint.FILENAME
        self.progress = progress
        self.writer = None
        self.stop = []
        #: a heap's: where to keep its pile (a path, its lock held) or None
        self.pile = pile
        self.pile_payload = None

    # -- trajectory ---------------------------------------------------------------
    def open_writer(self):
        st = self.st
        if st.writer_args is None:
            st.open_trajectory()
        self.writer = TrajectoryWriter(self.traj_path, **st.writer_args)

    def write_frame(self):
        st = self.st
        if self.writer is None:
            self.open_writer()
        w, loop, slots, scene = self.writer, st.loop, st.slots, st.scene
        d, tau = scene.grains.diameter, scene.tau
        V = math.sqrt(scene.run.g * d)
        M = scene.grains.density * d**3
        pos, vel, ang = loop.read()
        ov = max_overlap(st.space)
        st.worst_overlap = max(st.worst_overlap, ov)
        st.watchdog.check(pos, vel, ov, loop.t)
        cap = w.capacity
        fields = dict(position=pos * d, velocity=vel * V, angular_velocity=ang / tau)
        fields = {f: pad_rows(fields[f], cap, np.nan) for f in scene.run.fields}
        obs = dict(kinetic_energy=kinetic_energy(vel, ang, slots.mass, slots.radius) * M * V * V,
                   grain_count=float(np.count_nonzero(~np.isnan(pos[:, 0]))),
                   max_overlap=ov * d)
        kw = {}
        skips = st.setup.skips
        if st.variable:
            obs.update(inserted=float(slots.inserted), present=float(slots.n_present),
                       removed=float(slots.removed),
                       frozen=float(skips.n_frozen if skips else 0),
                       sleeping=float(skips.n_sleeping() if skips else 0))
            kw["id"] = pad_rows(slots.ids, cap, -1)
        if st.contact_reader is not None:
            a, b, fc, pt = st.contact_reader.read(slots.bodies, st.dt, step=loop.step)
            kw["contacts"] = (a, b, fc * M * scene.run.g, pt * d)   # force unit ρ·d³·g
        w.write_frame(loop.step, loop.t * tau, **fields, observables=obs, **kw)
        el = self.wall()
        self.bar.set_postfix_str(f"t={loop.t:.0f}τ frames={w.n_frames} "
                                 f"{st.grain_steps / max(el, 1e-9):.3g} grain-steps/s",
                                 refresh=False)

    # -- checkpoints ----------------------------------------------------------------
    def wall(self):
        """Wall time of the whole run so far (s), earlier sessions included."""
        return self.st.wall_time + time.perf_counter() - self.t_session

    def checkpoint(self):
        st = self.st
        st.wall_time = self.wall()
        self.t_session = time.perf_counter()
        st.n_frames = self.writer.n_frames if self.writer is not None else 0
        if self.writer is not None:
            self.writer.flush()         # the frames the checkpoint counts are on disk
        st.next_checkpoint = st.loop.step + st.checkpoint_steps
        st.n_checkpoints += 1
        t0 = time.perf_counter()
        payload = checkpoint.dumps(st)
        checkpoint.save(self.checkpoint_path, payload, versions=versions(),
                        scene_name=st.scene.name, step=st.loop.step, time_tau=st.loop.t,
                        frames=st.n_frames)
        self.st = checkpoint.loads(payload).restored()
        self.checkpoint_seconds += time.perf_counter() - t0

    def keep_pile(self, steady):
        """The pickled state at the end of a heap's build; kept in ``self.pile`` if steady."""
        st = self.st
        st.wall_time = self.wall()
        self.t_session = time.perf_counter()
        payload = checkpoint.dumps(st)
        if self.pile is not None:
            path, lock = self.pile
            if steady and not path.exists():
                build = st.phase_log[-1]
                checkpoint.save(path, payload, versions=versions(), kind="pile",
                                key=heap.pile_key(st.scene),
                                parameters=heap.pile_parameters(st.scene),
                                build_steps=build["steps"], step=st.loop.step,
                                time_tau=st.loop.t, max_overlap_d=st.worst_overlap,
                                wall_time_s=st.wall_time, scene_name=st.scene.name)
                if st.pile_record is not None:
                    st.pile_record["kept"] = str(path)
            lock.release()
            self.pile = None
        return payload

    # -- the loop -------------------------------------------------------------------
    def run(self, until_pile=False):
        """Step the run to its end (``until_pile``: to the end of a heap's build; returns
        the pickled state then, and writes no summary)."""
        from tqdm import tqdm

        st = self.st
        self.bar = tqdm(total=st.total_steps, initial=st.progress, unit="step",
                        desc=st.scene.name, dynamic_ncols=True, mininterval=0.5,
                        disable=(not sys.stderr.isatty()) if self.progress is None
                        else not self.progress)
        self.t_session = time.perf_counter()
        self.checkpoint_seconds = 0.0
        interrupted = False
        # Ctrl-C only raises a flag; the loop stops between two steps. A KeyboardInterrupt
        # raised inside Pymunk's or HDF5's C code can be swallowed there ("exception
        # ignored") and the run would go on.
        old_handler = None
        if threading.current_thread() is threading.main_thread():
            old_handler = signal.signal(signal.SIGINT,
                                        lambda signum, frame: self.stop.append(signum))
        try:
            if st.writer_args is not None:      # resumed with the trajectory open
                self.writer = TrajectoryWriter.continue_from(self.traj_path, st.n_frames,
                                                             **st.writer_args)
            elif not st.variable:
                self.open_writer()
            while not self.st.done:
                self.run_phase()
                if until_pile and self.pile_payload is not None:
                    break
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            if old_handler is not None:
                signal.signal(signal.SIGINT, old_handler)
            self.bar.close()
            if self.pile is not None:
                self.pile[1].release()
            self.finish(interrupted)
        if until_pile:
            return self.pile_payload
        return self.result()

    def run_phase(self):
        st = self.st
        phase = st.setup.phases[st.phase_index]
        if not st.in_phase:
            st.loop.phase, st.loop.phase_start_step = phase.name, st.loop.step
            if phase.start is not None:
                phase.start()
            st.k, st.next_rec, st.last_rec, st.in_phase = 0, 0, -1, True
            # on the run's clock (summed over resumed sessions): kept by a checkpoint
            st.phase_start_wall, st.phase_start_grain_steps = self.wall(), st.grain_steps
        self.bar.set_description(f"{st.scene.name}: {phase.name}")
        ended_early = self.step_phase()
        st = self.st                            # a checkpoint replaced the state
        if ended_early:
            self.bar.update(st.phase_steps[st.phase_index] - st.k)
            st.progress += st.phase_steps[st.phase_index] - st.k
        st.phase_log.append(dict(name=phase.name, steps=st.k, time_tau=st.k * st.dt,
                                 ended_early=ended_early,
                                 wall_time_s=self.wall() - st.phase_start_wall,
                                 grain_steps=st.grain_steps - st.phase_start_grain_steps))
        st.phase_index += 1
        st.in_phase = False
        if phase.name == PILE_PHASE and st.scene.scene.kind == "heap" and (
                self.pile is not None or st.pile_for is not None):
            self.pile_payload = self.keep_pile(ended_early)

    def _frame_ahead(self, phase, check_every):
        """Whether a frame may be written 2 to ``collision_persistence`` steps from now: the
        contacts' impulses are remembered then (:class:`dem.engine.ContactReader`)."""
        st = self.st
        ahead = st.contact_reader.steps_to_remember()
        if not len(ahead):
            return False
        later = st.setup.phases[st.phase_index + 1:]
        if phase.record and st.next_rec - st.k in ahead:
            return True                 # the next frame of this phase
        if not (phase.record or any(p.record for p in later)):
            return False
        if phase.until is not None and check_every - st.loop.step % check_every in ahead:
            return True                 # a check that may end the phase and write a frame
        # the end of this phase: the next recording phase writes its first frame at once
        return not phase.record and st.phase_steps[st.phase_index] - st.k in ahead

    def step_phase(self):
        """Step the current phase to its end; True if its ``until`` ended it early."""
        check_every = self.st.scene.watchdog.check_interval
        while True:
            st = self.st
            cr = st.contact_reader
            if st.next_checkpoint is not None and st.loop.step >= st.next_checkpoint and not (
                    cr is not None and cr.pending(st.loop.step)):
                self.checkpoint()        # not while the contacts of a frame are remembered
                st = self.st
            phase, loop = st.setup.phases[st.phase_index], st.loop
            if phase.record and st.k == st.next_rec:
                self.write_frame()
                st.last_rec, st.next_rec = st.k, st.k + st.interval_steps(phase)
            if st.k == st.phase_steps[st.phase_index]:
                return False
            st.space.step(st.dt)
            if self.stop:
                raise KeyboardInterrupt
            loop.step += 1
            st.k += 1
            st.grain_steps += st.slots.n_present
            for hook in st.hooks:
                if loop.step % hook.every == 0:
                    hook.func(loop)
            if st.contact_reader is not None and self._frame_ahead(phase, check_every):
                st.contact_reader.remember(loop.step)
            if loop.step % check_every == 0:
                pos, vel, _ = loop.read()
                ov = max_overlap(st.space)
                st.worst_overlap = max(st.worst_overlap, ov)
                st.watchdog.check(pos, vel, ov, loop.t)
                self.bar.update(check_every)
                st.progress += check_every
                if phase.until is not None and phase.until(loop):
                    if phase.record and st.last_rec != st.k:
                        self.write_frame()   # the frame that ends the phase
                    return True

    def finish(self, interrupted):
        st = self.st
        self.wall_time = self.wall()
        if self.writer is None:
            return
        summary = dict(n_grains=st.slots.n_present, steps=st.loop.step,
                       frames=self.writer.n_frames, wall_time_s=self.wall_time,
                       simulated_time_s=st.loop.t * st.scene.tau, interrupted=interrupted,
                       completed=st.done, max_overlap_d=st.worst_overlap,
                       grain_steps_per_s=st.grain_steps / max(self.wall_time, 1e-9),
                       checkpoints=st.n_checkpoints)
        if st.variable:
            summary.update(inserted=st.slots.inserted, removed=st.slots.removed,
                           phases=dumps_json(st.phase_log))
        self.writer.close(summary)

    def result(self):
        st = self.st
        step, tau, wall = st.loop.step, st.scene.tau, self.wall_time
        res = SimulationResult(
            trajectory=self.traj_path, n_grains=st.slots.n_present, steps=step,
            frames=self.writer.n_frames if self.writer is not None else 0,
            simulated_time=step * st.dt * tau, simulated_time_tau=step * st.dt, wall_time=wall,
            grain_steps_per_second=st.grain_steps / max(wall, 1e-9),
            wall_time_per_simulated_second=wall / max(step * st.dt * tau, 1e-300),
            max_overlap_d=st.worst_overlap, phases=tuple(st.phase_log),
            inserted=st.slots.inserted, removed=st.slots.removed,
            checkpoints=st.n_checkpoints, checkpoint_seconds=self.checkpoint_seconds,
            pile=st.pile_record)
        write_json_atomic(self.out / "summary.json", res.as_dict())
        # the run is complete: its checkpoint has nothing left to resume
        self.checkpoint_path.unlink(missing_ok=True)
        return res


def simulate(scene, out, *, force=False, progress=None, resume=False,
             piles=None) -> SimulationResult:
    """Run a scene and write ``out/trajectory.h5`` and ``out/summary.json``.

    Parameters
    ----------
    scene : Scene or path-like
        A scene or a scene file.
    out : path-like
        Output directory, created once the scene is built (a scene that cannot be
        built leaves none). An existing trajectory or checkpoint is an error
        unless ``force`` (start again) or ``resume``.
    progress : bool or None
        Show a progress bar (None: only on a terminal).
    resume : bool
        If ``out`` holds the checkpoint of an unfinished run of this same scene,
        go on from it (:func:`resume`); otherwise start (``force`` still decides
        whether existing files may be replaced).
    piles : path-like or None
        Where piles are kept (module doc): a heap keeps its pile there, an
        avalanche of ``build = "heap"`` takes the one of its key or keeps its own.
    """
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    if scene.engine.name == "lammps":       # the second engine (dem.lammps_engine)
        from dem import lammps_engine
        return lammps_engine.simulate(scene, out, force=force, progress=progress, resume=resume,
                                      versions=versions(), result=SimulationResult)
    out = Path(out)
    traj_path, ck_path = out / "trajectory.h5", out / checkpoint.FILENAME
    pile_scene = PILES[scene.scene.kind][0](scene) if scene.scene.kind in PILES else None
    if resume and ck_path.exists():
        try:
            head, payload = checkpoint.load(ck_path, versions())
            state = checkpoint.loads(payload)
        except CheckpointError:
            state = None
        if state is not None and head.get("frames") and not traj_path.exists():
            state = None    # its frames are gone: nothing to go on from (force starts again)
        if state is not None and state.scene == scene:
            return _Driver(state.restored(), out, progress, _heap_pile(state, piles)).run()
        if state is not None and pile_scene is not None and state.pile_for == scene:
            state = _on_pile(scene, pile_scene, out, piles, progress, building=state.restored())
            return _Driver(state, out, progress).run()
    if not force:
        for path, what in ((traj_path, "a trajectory"), (ck_path, "the checkpoint of a run")):
            if path.exists():
                raise FileExistsError(
                    f"{path} exists ({what}); pass --force to start again"
                    + (f", or --resume {out} to continue it" if path == ck_path else ""))
    if pile_scene is not None:
        state = _on_pile(scene, pile_scene, out, piles, progress)
        return _Driver(state, out, progress).run()
    state = RunState(scene)   # builds the scene: a scene that cannot be built leaves no directory
    out.mkdir(parents=True, exist_ok=True)
    ck_path.unlink(missing_ok=True)
    return _Driver(state, out, progress, _heap_pile(state, piles)).run()


def _heap_pile(state, piles):
    """A heap run's (path, lock) to keep its pile at, or None (none asked, its build over,
    the pile kept or being built by another run). Notes the pile in ``state.pile_record``."""
    scene = state.scene
    if scene.scene.kind != "heap" or piles is None:
        return None
    if state.pile_record is None:
        state.pile_record = dict(key=heap.pile_key(scene), kept=None)
    names = [p.name for p in state.setup.phases]
    if state.phase_index > names.index(PILE_PHASE):
        return None
    path = checkpoint.pile_path(piles, state.pile_record["key"])
    if path.exists():
        return None
    lock = checkpoint.PileLock(path)
    if not lock.acquire(blocking=False):     # another run builds it: never wait
        return None
    if path.exists():
        lock.release()
        return None
    return path, lock


def _differences(mine, theirs):
    """``key = theirs (here mine)`` for each key that differs, compared as the header
    holds them (JSON: inf is null)."""
    import json

    mine = json.loads(dumps_json(mine))
    keys = sorted(set(mine) | set(theirs))
    return [f"{k} = {theirs.get(k)!r} (here {mine.get(k)!r})" for k in keys
            if mine.get(k) != theirs.get(k)]


def _kept_pile(path, scene, pile_scene):
    """The payload of the pile kept at ``path`` if ``scene`` may go on from it, and why (not)."""
    params = heap.pile_parameters(pile_scene)
    if not path.exists():
        near = []
        for other in sorted(path.parent.glob("pile-*.pickle")):
            try:
                head = checkpoint.read_header(other)
            except CheckpointError:
                continue
            diff = _differences(params, head.get("parameters") or {})
            near.append((len(diff), other.name, diff))
        if not near:
            return None, None
        n, name, diff = min(near)
        return None, f"{name} not reused: " + ", ".join(diff)
    try:
        head, payload = checkpoint.load(path, versions())
    except CheckpointError as e:
        return None, f"{path.name} not reused: {e}"
    diff = _differences(params, head.get("parameters") or {})
    if diff:
        return None, f"{path.name} not reused: " + ", ".join(diff)
    limit = int(round(pile_scene.heap.max_build_time / pile_scene.engine.dt))
    if head["build_steps"] > limit:
        return None, (f"{path.name} not reused: its build took {head['build_steps']} steps, "
                      f"more than this one's limit of {limit} (avalanche.build_time)")
    if head["max_overlap_d"] > scene.watchdog.max_overlap:
        return None, (f"{path.name} not reused: its largest overlap {head['max_overlap_d']:.3g} d "
                      f"is above this scene's watchdog.max_overlap = {scene.watchdog.max_overlap:g}")
    return payload, None


def _on_pile(scene, pile_scene, out, piles, progress, building=None):
    """The :class:`RunState` of ``scene`` at the end of its pile's build (module doc).

    The pile kept in ``piles`` under its key, else built here (``building``: a pile's
    build resumed from its checkpoint), kept in ``piles`` when it reached its steady
    state, and restored from its pickle either way.
    """
    key = heap.pile_key(pile_scene)
    path = checkpoint.pile_path(piles, key) if piles is not None else None
    record = dict(key=key, reused=False, path=str(path) if path else None,
                  build_wall_time_s=None, not_reused=None)
    lock = checkpoint.PileLock(path) if path is not None else None
    if lock is not None:
        lock.acquire()          # a heap building this pile holds it until it is kept
    try:
        payload = None
        if path is not None and building is None:
            payload, why = _kept_pile(path, scene, pile_scene)
            record["not_reused"] = why
            if why:
                _log.info("%s: %s", scene.name, why)
        if payload is not None:
            record["reused"] = True
        else:
            st = building if building is not None else RunState(pile_scene)
            st.pile_for = scene
            out.mkdir(parents=True, exist_ok=True)
            if building is None:
                (out / checkpoint.FILENAME).unlink(missing_ok=True)
            payload = _Driver(st, out, progress, (path, lock) if path else None).run(
                until_pile=True)
            lock = None          # the driver released it
    finally:
        if lock is not None:
            lock.release()
    pile = checkpoint.loads(payload).restored()
    record["build_wall_time_s"] = pile.wall_time
    state = RunState(scene, pile=pile, pile_record=record)
    out.mkdir(parents=True, exist_ok=True)
    return state


def resume(out, *, progress=None) -> SimulationResult:
    """Continue the run killed or interrupted in ``out`` from its last checkpoint.

    The trajectory keeps the frames written up to the checkpoint and the run
    goes on from there; on one thread the result is the same, bit for bit, as
    if it had never stopped. Raises :class:`~dem.errors.CheckpointError` if
    there is nothing to resume or the checkpoint was written by other versions.
    """
    out = Path(out)
    ck_path = out / checkpoint.FILENAME
    if not ck_path.exists():
        if (out / "summary.json").exists() and (out / "trajectory.h5").exists():
            raise CheckpointError(f"{out}: the run there is complete; nothing to resume")
        raise CheckpointError(f"{ck_path}: no checkpoint there (the scene has "
                              "run.checkpoint_interval = 0, or no run was started in it)")
    head, payload = checkpoint.load(ck_path, versions())
    if head.get("engine") == "lammps":      # a run of the second engine (dem.lammps_engine)
        from dem import lammps_engine
        return lammps_engine.resume(out, payload, versions=versions(), result=SimulationResult,
                                    progress=progress)
    state = checkpoint.loads(payload).restored()
    if state.pile_for is not None:      # killed while it built its pile
        scene = state.pile_for
        state = _on_pile(scene, PILES[scene.scene.kind][0](scene), out, None, progress,
                         building=state)
    return _Driver(state, out, progress).run()
