"""The whole chain: simulate → coarse-grain → calibrate → continuum → compare.

``run_pipeline(scene, out)`` lays its stages out as ::

    out/
     \\-- dem/          trajectory.h5, summary.json                 (avalanche simulate)
     \\-- cg/           fields.h5, fields.png                       (avalanche coarse-grain)
     |                 calibration.json, profile.png, h_R.png     (avalanche calibrate)
     \\-- continuum/    solution.h5, solution.png                   (avalanche continuum)
     \\-- report/       comparison.json, comparison.png, table.txt

Each stage is cached (:mod:`runs.stages`): rerunning with the same scene,
settings and suite version skips it. A ``calibration`` file from another run
replaces this run's own calibration for the continuum stage (calibrate on one
scene, predict another). Without one, a heap or an avalanche is predicted with the
calibration of a bundled drum chosen by :func:`calibration_scene` from the scene's
contents (its size and its grains), run beside it (``out/../<drum name>``); the
table, ``comparison.json`` (``calibration_scene``) and :class:`PipelineResult` name it.
Every input (scene, calibration file, output directories, the drum's materials) is
checked before the first stage runs and before any directory is made.

Replicas. A scene with ``run.replicas`` = R > 1 is run as R independent replicas,
the same scene with the seeds seed, seed+1, ..., seed+R−1 (replica K has seed + K − 1).
A drum or a heap::

    out/
     \\-- dem/replica-K/  trajectory.h5, summary.json               (replica K's simulation)
     \\-- cg/replica-K/   fields.h5, calibration.json, figures       (its coarse-graining, calibration)
     \\-- cg/             calibration.json: the replicas combined   (coarse_grain.combine)
     |                   fields.h5: their mean fields and profile (the comparison's DEM side)
     \\-- continuum/, report/  as above

An avalanche is a transient from each replica's own pile, so each replica is compared
on its own and the comparisons are combined (:func:`runs.compare.avalanche.combine_replicas`)::

    out/
     \\-- dem/replica-K/, cg/replica-K/       (replica K's simulation, coarse-graining)
     \\-- continuum/replica-K/               the model from replica K's pile
     \\-- report/replica-K/                  replica K's comparison
     \\-- report/                            comparison.json, table.txt, comparison.png:
                                          mean ± standard error over the replicas

Each replica (simulate, coarse-grain, calibrate) is one task, its stages cached like a
single run's: the unfinished replicas run in parallel on a process pool of ``workers``
(default min(R, os.cpu_count()), at most the replicas left) or on a Dask cluster
(``scheduler``), through :mod:`runs.executors` like a sweep's tasks; a rerun after a kill
redoes only the replicas not finished (a simulation goes on from its checkpoint). A
replica's numbers are those of a single run with its seed, bit for bit.
``comparison.json`` says which DEM profile was compared (``dem_replicas``). R = 1 is
the layout above, unchanged. The replicas of a heap or an avalanche keep and take their
piles in ``out/../piles`` as a single run does (:func:`grain_stages`).
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from runs.kinds import continuum_geometry, kind_of
from runs.stages import Stage

STAGE_NAMES = ("simulate", "coarse-grain", "calibrate", "continuum", "compare")
#: the stages of one replica, run as one task
REPLICA_STAGES = STAGE_NAMES[:3]



def _scene_settings(scene):
    """The scene's settings that make its simulation (the stage's cache key).

    ``run.replicas`` is not one of them: a replica is one run with its own seed, the
    same as a single run of that seed (and a run of R = 1 keeps the key it had). Nor are
    the tables of the other kinds (a drum's key has no ``[heap]``): a key added to one
    kind's table does not make every other kind's runs stale. A run that records its
    contacts also holds :data:`dem.engine.CONTACTS_REVISION`, so that a change of what is
    recorded makes those runs, and only those, stale.
    """
    from dem import CONTACTS_REVISION
    from dem import KINDS

    d = dataclasses.asdict(scene)
    d.pop("text", None)
    d.pop("path", None)
    for kind in KINDS:
        if kind != scene.scene.kind:
            d.pop(kind, None)
    d["run"].pop("replicas", None)
    if "replicas" in d.get("changes", {}).get("run", {}):
        d["changes"] = dict(d["changes"], run={k: v for k, v in d["changes"]["run"].items()
                                                if k != "replicas"})
        if not d["changes"]["run"]:
            del d["changes"]["run"]
    if scene.run.stresses:
        d["contacts_revision"] = CONTACTS_REVISION
    return d


@dataclasses.dataclass
class PipelineResult:
    out: Path
    comparison: dict
    ran: dict           # stage -> bool (False: skipped, current)
    wall_time: float    # s, the whole call: the calibration drum's run included
    table: str
    #: the run that calibrated this one: name, path (scene file), run (directory),
    #: ran (whether any of its stages ran), wall_time (s); None with a calibration file
    calibration_run: dict | None = None
    #: per replica (R > 1): replica (K), seed, ran ({stage: bool}); None for one run
    replicas: list | None = None




def grain_stages(scene, out, *, cg_options=None, progress=False, external=None, replica=None,
                 piles=None):
    """The stages on the grains' side of ``scene`` under ``out``: simulate, coarse-grain,
    calibrate (its own calibration; none for an avalanche), as :class:`Stage` objects.

    ``external``: the calibration file the later stages will use instead (recorded in
    the calibrate stage's settings). ``replica`` K: in ``out/dem/replica-K`` and
    ``out/cg/replica-K`` (see the module doc). ``piles``: where the simulation keeps a
    heap's pile and an avalanche takes it (:func:`dem.simulate`; default
    ``out/../piles``, beside the runs). Nothing runs yet.
    """
    import coarse_grain
    import dem

    out = Path(out)
    kind = kind_of(scene)
    # a transient is compared frame by frame: the kind keeps every frame's fields
    cg_options = dict(kind.cg_defaults, **(cg_options or {}))
    sub = f"replica-{replica}" if replica is not None else ""
    piles = Path(piles) if piles is not None else out.parent / "piles"

    # the pile a simulation takes or keeps is the same pile whoever built it: not a setting
    sim = Stage("simulate", out / "dem" / sub, _scene_settings(scene), ("trajectory.h5",),
                lambda d: dem.simulate(scene, d, force=True, resume=True, progress=progress,
                                       piles=piles).as_dict(),
                resumes=_killed_run)

    def run_cg(d):
        cg = coarse_grain.coarse_grain_trajectory(sim.directory / "trajectory.h5", d, force=True,
                                                  progress=progress, **cg_options)
        return dict(kernel_evaluations=cg.n_kernel_evaluations, seconds=cg.cg_seconds)

    cg = Stage("coarse-grain", out / "cg" / sub, dict(cg_options), ("fields.h5",), run_cg, (sim,))

    def run_cal(d):
        if kind.transient:  # no steady layer to calibrate on
            return {}
        cal = coarse_grain.calibrate_directory(d, force=True)
        return {k: v for k, v in cal.to_dict().items() if k != "method"}

    cal_settings = {"external": str(external) if external else None}
    cal_outputs = () if kind.transient else ("calibration.json",)
    cal = Stage("calibrate", out / "cg" / sub, cal_settings, cal_outputs, run_cal, (cg,))
    return sim, cg, cal


def _killed_run(directory):
    """The outputs a killed simulation in ``directory`` goes on from: its trajectory, when
    its checkpoint is there (:func:`dem.simulate` with ``resume`` takes it if it is of the
    same scene, and starts again otherwise)."""
    from dem import checkpoint

    return ("trajectory.h5",) if (Path(directory) / checkpoint.FILENAME).exists() else ()


def replica_scenes(scene):
    """The replicas of ``scene``: its ``run.replicas`` = R copies with the seeds seed,
    seed+1, ..., seed+R−1 (replica K: seed + K − 1), each one run (``replicas`` = 1).

    A seed beyond the scene's range is a :class:`~dem.errors.SceneError`.
    """
    seed = scene.scene.seed
    return [scene.replace(scene={"seed": seed + k}, run={"replicas": 1})
            for k in range(scene.run.replicas)]


def replica_cg_options(scene, cg_options=None):
    """The coarse-graining options of ``scene``'s replicas.

    A heap's grid follows its grains (each seed's pile has its own extent), but its
    replicas are averaged node by node (:func:`coarse_grain.combine.mean_fields`): they
    are coarse-grained on the kind's common box (``Kind.replica_extent``,
    :mod:`runs.kinds`), unless ``cg_options`` gives an ``extent``. The drum's box is its
    own; an avalanche's replicas are compared one by one.
    """
    cg_options = dict(cg_options or {})
    extent = kind_of(scene).replica_extent
    if extent is not None and cg_options.get("extent") is None:
        cg_options["extent"] = extent(scene)
    return cg_options


def replica_stages(scene, out, *, cg_options=None, external=None):
    """[(K, replica scene, (simulate, coarse-grain, calibrate))] of ``scene``'s replicas
    (coarse-grained with :func:`replica_cg_options`)."""
    cg_options = replica_cg_options(scene, cg_options)
    return [(k, sc, grain_stages(sc, out, cg_options=cg_options, external=external, replica=k))
            for k, sc in enumerate(replica_scenes(scene), start=1)]


def run_replica(scene, out, replica, cg_options=None, external=None, force=False):
    """Simulate, coarse-grain and calibrate one replica (a task, run in a worker).

    Its stages are those of :func:`grain_stages` (``replica`` K), cached as in one run.
    Returns {stage name: whether it ran}.
    """
    stages = grain_stages(scene, out, cg_options=cg_options, external=external, replica=replica)
    return {st.name: st.execute(force=force)[0] for st in stages}


def run_replicas(scene, out, *, cg_options=None, external=None, force=False, workers=None,
                 scheduler=None):
    """Run the unfinished replicas of ``scene`` in parallel (see the module doc).

    Returns [{replica, seed, ran: {stage: bool}}] in replica order; a replica's error
    propagates once the others have finished (they are kept for the rerun).
    """
    import concurrent.futures as cf
    import os

    from runs.executors import open_executor

    cg_options = replica_cg_options(scene, cg_options)
    reps = replica_stages(scene, out, cg_options=cg_options, external=external)
    ran = {k: dict.fromkeys(REPLICA_STAGES, False) for k, _, _ in reps}
    todo = [(k, sc) for k, sc, stages in reps
            if force or not all(st.is_current() for st in stages)]
    if todo:
        workers = workers or min(len(todo), os.cpu_count() or 1)
        with open_executor(workers, scheduler) as executor:
            futures = {executor.submit(run_replica, sc, out, k, cg_options, external, force): k
                       for k, sc in todo}
            for fut in cf.as_completed(futures):
                ran[futures[fut]] = fut.result()
    return [dict(replica=k, seed=sc.scene.seed, ran=ran[k]) for k, sc, _ in reps]


def combined_stage(scene, out, replicas, external=None):
    """The stage combining the replicas (``out/cg``): calibration.json and fields.h5.

    ``replicas``: :func:`replica_stages`. The calibration is
    :func:`coarse_grain.combine.combine_calibrations` of the replicas' (see that
    module for the rule); ``fields.h5`` is :func:`coarse_grain.combine.mean_fields` of
    theirs, the DEM side of the comparison.
    """
    import json

    from coarse_grain import read_fields, write_fields, write_json
    from coarse_grain import combine_calibrations, mean_fields

    seeds = [sc.scene.seed for _, sc, _ in replicas]

    def run(d):
        cals = [json.loads((cal.directory / "calibration.json").read_text())
                for _, _, (_, _, cal) in replicas]
        combined = combine_calibrations(cals, seeds)
        write_json(combined, d / "calibration.json")
        fields = mean_fields([read_fields(cg.directory) for _, _, (_, cg, _) in replicas],
                             labels=[str(sim.directory / "trajectory.h5")
                                     for _, _, (sim, _, _) in replicas])
        write_fields(fields, d / "fields.h5")
        return {k: v for k, v in combined.items() if k != "method"}

    settings = dict(external=str(external) if external else None, replicas=len(seeds),
                    seeds=seeds)
    return Stage("calibrate", Path(out) / "cg", settings, ("calibration.json", "fields.h5"),
                 run, tuple(cal for _, _, (_, _, cal) in replicas))


def replicas_record(scene):
    """What ``comparison.json`` says of the DEM side of a run of replicas (``dem_replicas``)."""
    seeds = [sc.scene.seed for sc in replica_scenes(scene)]
    if kind_of(scene).transient:
        return dict(replicas=len(seeds), seeds=seeds,
                    profile="each replica against the model from its own pile "
                            "(report/replica-K); the figures combined: "
                            "runs.compare.avalanche.combine_replicas")
    return dict(replicas=len(seeds), seeds=seeds,
                profile="the mean over the replicas of their time-averaged fields and layer "
                        "(R_perp, theta, z_i): coarse_grain.combine.mean_fields, in cg/fields.h5",
                calibration="the replicas combined: coarse_grain.combine.combine_calibrations")


def build_stages(scene, out, *, calibration=None, cg_options=None, continuum_options=None,
                 progress=False, calibration_scene=None):
    """The stages of ``scene`` under ``out`` (nothing runs yet).

    ``calibration_scene``: what ``comparison.json`` and the table say of where the
    calibration comes from (:func:`calibration_record`); None: a calibration file.
    """
    import continuum

    out = Path(out)
    kind = kind_of(scene)
    continuum_options = dict(continuum_options or {})
    if kind.continuum_cells is not None:  # the drum: run to its measured steady state
        continuum_options.setdefault("n_cells", kind.continuum_cells)
    replicated = scene.run.replicas > 1
    if replicated and kind.transient:
        if calibration is None:
            raise ValueError("an avalanche scene is predicted with a drum's calibration: pass one")
        return avalanche_replica_stages(scene, out, calibration, cg_options, continuum_options,
                                        calibration_scene)
    if replicated:   # the replicas run before (run_replicas); these stages read their results
        cg = cal = combined_stage(scene, out, replica_stages(scene, out, cg_options=cg_options,
                                                             external=calibration),
                                  external=calibration)
    else:
        sim, cg, cal = grain_stages(scene, out, cg_options=cg_options, progress=progress,
                                    external=calibration)
    if calibration is None and not kind.calibrates_itself:
        raise ValueError(f"a {kind.name} scene is predicted with a drum's calibration: pass one")
    cal_file = Path(calibration) if calibration else cal.directory / "calibration.json"

    geometry = continuum_geometry(scene)

    def run_cont(d):
        if kind.transient:  # started from the DEM's own pile, at the DEM's times
            from runs.compare import continuum_stage

            return continuum_stage(cg.directory, cal_file, d, scene=scene, **continuum_options)
        res = continuum.run_case(kind.name, d, calibration=cal_file, force=True,
                                 **geometry, **continuum_options)
        return dict(steps=res.steps, wall_time=res.wall_time, mass_error=res.mass_error,
                    model=res.model, scheme=res.scheme)

    cont_settings = dict(continuum_options, geometry=geometry,
                         calibration=_file_digest(calibration) if calibration else None)
    cont = Stage("continuum", out / "continuum", cont_settings, ("solution.h5",), run_cont,
                 (cal, cg) if kind.transient else (cal,))

    if calibration is None:   # a drum on its own run
        calibration_scene = calibration_record(scene, out)

    def run_compare(d):
        res = kind.compare(cg.directory, cont.directory, cal_file, d, scene=scene)
        _note_calibration_scene(d, calibration_scene)
        if replicated:
            _note_replicas(d, replicas_record(scene))
        return res

    cmp_settings = dict(calibration_scene=calibration_scene)
    if replicated:
        cmp_settings["dem_replicas"] = replicas_record(scene)
    cmp_ = Stage("compare", out / "report", cmp_settings,
                 ("comparison.json", "comparison.png"), run_compare, (cg, cal, cont))
    return [cal, cont, cmp_] if replicated else [sim, cg, cal, cont, cmp_]


def avalanche_replica_stages(scene, out, calibration, cg_options=None, continuum_options=None,
                             calibration_scene=None):
    """The stages after the replicas of an avalanche (module doc): per replica K the model
    from its pile (``continuum/replica-K``) and its comparison (``report/replica-K``), then
    the comparisons combined (``report``)."""
    from runs.compare import continuum_stage
    from runs.compare.avalanche import combine_replicas, dem_measures

    out = Path(out)
    continuum_options = dict(continuum_options or {})
    cal_file = Path(calibration)
    geometry = continuum_geometry(scene)
    compare = kind_of(scene).compare
    stages, compared = [], []
    for k, sc, (_, cg, cal) in replica_stages(scene, out, cg_options=cg_options,
                                                external=calibration):
        sub = f"replica-{k}"

        def run_cont(d, cg=cg, sc=sc):
            return continuum_stage(cg.directory, cal_file, d, scene=sc, **continuum_options)

        def run_cmp(d, cg=cg, sc=sc, sub=sub):
            return compare(cg.directory, out / "continuum" / sub, cal_file, d, scene=sc)

        cont = Stage("continuum", out / "continuum" / sub,
                     dict(continuum_options, geometry=geometry,
                          calibration=_file_digest(calibration)),
                     ("solution.h5",), run_cont, (cal, cg))
        cmp_ = Stage("compare", out / "report" / sub, {}, ("comparison.json",), run_cmp,
                     (cg, cal, cont))
        stages += [cont, cmp_]
        compared.append((sc.scene.seed, cg, cmp_))

    def run_combined(d):
        import json

        comparisons = [json.loads((c.directory / "comparison.json").read_text())
                       for _, _, c in compared]
        observables = [dem_measures(cg.directory)[1] for _, cg, _ in compared]
        res = combine_replicas(comparisons, observables, [s for s, _, _ in compared], d)
        _note_calibration_scene(d, calibration_scene)
        _note_replicas(d, replicas_record(scene))
        return res

    settings = dict(calibration_scene=calibration_scene, dem_replicas=replicas_record(scene))
    stages.append(Stage("compare", out / "report", settings, ("comparison.json", "comparison.png"),
                        run_combined, tuple(c for _, _, c in compared)))
    return stages


def _file_digest(path):
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


#: the bundled drums a heap or an avalanche is calibrated on, one per size class: the
#: class of ``drum<suffix>`` is that of the bundled ``heap<suffix>``, ``avalanche<suffix>``
CALIBRATION_DRUMS = ("drum-small", "drum")

#: what the scene and its calibration drum must share: the grains, their contacts with
#: the walls and gravity (Γ0 and θ_dyn are properties of these)
MATERIAL_KEYS = (("grains", "diameter"), ("grains", "size_min"), ("grains", "size_max"),
                 ("grains", "density"), ("grains", "friction"), ("grains", "restitution"),
                 ("walls", "friction"), ("walls", "restitution"), ("run", "g"))


def _bundled(name):
    from dem import load_scene
    from runs import SCENES

    return load_scene(SCENES / f"{name}.toml")


def size_class_drum(scene):
    """The bundled drum of the size class of ``scene`` (a heap or an avalanche).

    The class is the bundled scene of the same kind (``heap-small``, ``heap``...)
    whose ``length_d`` is nearest to the scene's in log size.
    """
    kind = scene.scene.kind
    length = getattr(scene, kind).length_d

    def distance(drum):
        ref = _bundled(kind + drum[len("drum"):])
        return abs(math.log(length / getattr(ref, kind).length_d))

    return min(CALIBRATION_DRUMS, key=distance)


def check_same_materials(scene, drum):
    """Refuse (one :class:`~dem.errors.SceneError` line) a drum of other grains than ``scene``'s."""
    from dem import SceneError

    for table, key in MATERIAL_KEYS:
        mine, its = getattr(getattr(scene, table), key), getattr(getattr(drum, table), key)
        if not math.isclose(mine, its, rel_tol=1e-12):
            raise SceneError(
                f"{scene.path or scene.name}: {table}.{key} = {mine:g} differs from the "
                f"calibration drum {drum.path} ({its:g}); no bundled drum has this scene's "
                "grains: calibrate on a drum scene of the same grains (avalanche run DRUM.toml) "
                "and pass --calibration DRUM_OUT/cg/calibration.json")


def calibration_scene(scene):
    """The path of the bundled drum whose calibration predicts ``scene`` (heap, avalanche).

    Chosen from the scene's contents, never its file name: the drum of its size
    class (:func:`size_class_drum`), whose materials must be the scene's
    (:data:`MATERIAL_KEYS`, else a :class:`~dem.errors.SceneError`).
    """
    from dem import load_scene
    from runs import scene_path

    path = scene_path(size_class_drum(scene))
    check_same_materials(scene, load_scene(path))
    return path


def calibration_record(drum, drum_out):
    """What ``comparison.json`` says of the scene a calibration comes from."""
    return dict(name=drum.name, path=str(drum.path), run=str(drum_out))


def _note_calibration_scene(report, record):
    """Add ``calibration_scene`` to the comparison and a line to the table."""
    import json

    from runs.stages import write_json_atomic

    path = Path(report) / "comparison.json"
    write_json_atomic(path, dict(json.loads(path.read_text()), calibration_scene=record))
    table = Path(report) / "table.txt"
    if table.exists():
        line = (f"calibration: from the run of {record['name']} ({record['path']}) in "
                f"{record['run']}" if record else "calibration: from a calibration file")
        table.write_text(table.read_text().rstrip("\n") + "\n" + line + "\n")


def _note_replicas(report, record):
    """Add ``dem_replicas`` to the comparison and a line to the table (a run of replicas)."""
    import json

    from runs.stages import write_json_atomic

    path = Path(report) / "comparison.json"
    write_json_atomic(path, dict(json.loads(path.read_text()), dem_replicas=record))
    table = Path(report) / "table.txt"
    if table.exists():
        seeds = record["seeds"]
        line = (f"DEM: {record['replicas']} replicas (seeds {seeds[0]}..{seeds[-1]}), "
                "calibration combined, profile their mean")
        table.write_text(table.read_text().rstrip("\n") + "\n" + line + "\n")


class _locked:
    """An exclusive advisory lock on ``path`` (POSIX ``flock``) for a ``with`` block."""

    def __init__(self, path):
        self.path = path

    def __enter__(self):
        import fcntl

        self._fh = open(self.path, "w")
        fcntl.flock(self._fh, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        import fcntl

        fcntl.flock(self._fh, fcntl.LOCK_UN)
        self._fh.close()


def check_inputs(scene, out, calibration=None, calibrate_on=None):
    """Check every input of :func:`run_pipeline`; nothing is created.

    The scene (a path is loaded), the calibration file (parsed and checked,
    :func:`continuum.load_calibration`), the output directory and, for a heap or
    an avalanche without a file, the calibration drum (its materials) and its
    output directory. Returns (scene, out, drum scene or None, drum's directory or None).
    """
    from dem import SceneError
    from dem import Scene, load_scene
    from runs.argcheck import check_out_dir

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    continuum_geometry(scene)     # a kind without a continuum counterpart
    if scene.run.replicas > 1:
        replica_scenes(scene)      # every replica's seed in range
    out = Path(out) if out is not None else Path("out") / scene.name
    if calibration is not None:
        import continuum

        if not Path(calibration).is_file():
            raise FileNotFoundError(2, "no such calibration file", str(calibration))
        continuum.load_calibration(calibration)
    check_out_dir(out)
    if calibration is not None or kind_of(scene).calibrates_itself:
        return scene, out, None, None
    if calibrate_on is None:
        drum = load_scene(calibration_scene(scene))
    else:
        drum = calibrate_on if isinstance(calibrate_on, Scene) else load_scene(calibrate_on)
        if not kind_of(drum).calibrates_itself:
            raise SceneError(f"{drum.path}: a {scene.scene.kind} is calibrated on a drum scene, "
                             f"not a {drum.scene.kind}")
        check_same_materials(scene, drum)
    drum_out = out.parent / drum.name
    if drum_out.resolve() == out.resolve():
        raise FileExistsError(17, f"is where the calibration drum {drum.name} runs; choose "
                                  "another output directory", str(out))
    check_out_dir(drum_out)
    return scene, out, drum, drum_out


def run_pipeline(scene, out=None, *, calibration=None, force=False, progress=None,
                 cg_options=None, continuum_options=None, calibrate_on=None, workers=None,
                 scheduler=None) -> PipelineResult:
    """Run (or skip, when current) every stage of ``scene``; return the comparison.

    ``calibrate_on``: the drum scene (path or Scene) that calibrates a heap or an
    avalanche instead of :func:`calibration_scene`'s choice (a sweep keeps one for
    all its tasks). Every input is checked first (:func:`check_inputs`).
    ``scene.run.replicas`` = R > 1 (a drum): R replicas, seeds seed, seed+1, ...,
    seed+R−1, run in parallel on ``workers`` local processes (default min(R, CPUs)) or
    the Dask ``scheduler`` (an address or a Client), then combined (module doc).
    """
    import json
    import sys

    from tqdm import tqdm

    scene, out, drum, drum_out = check_inputs(scene, out, calibration, calibrate_on)
    show = sys.stderr.isatty() if progress is None else progress
    t0 = time.perf_counter()
    record = calibration_record(drum, drum_out) if drum is not None else None
    calibration_run = None
    if drum is not None:
        # calibrate on the drum, predict this scene (docs/design.md): the drum's own run,
        # beside this one and cached like any run
        drum_out.parent.mkdir(parents=True, exist_ok=True)
        # tasks of a sweep share it: the first runs it, the others wait and skip it
        with _locked(drum_out.parent / f".{drum.name}.lock"):
            drum_run = run_pipeline(drum, drum_out, force=False, progress=progress,
                                    workers=workers, scheduler=scheduler)
        calibration = drum_run.out / "cg" / "calibration.json"
        calibration_run = dict(record, ran=any(drum_run.ran.values()),
                               wall_time=drum_run.wall_time)
    stages = build_stages(scene, out, calibration=calibration, cg_options=cg_options,
                          continuum_options=continuum_options, progress=show,
                          calibration_scene=record)
    ran, replicas = {}, None
    if scene.run.replicas > 1:
        replicas = run_replicas(scene, out, cg_options=cg_options, external=calibration,
                                force=force, workers=workers, scheduler=scheduler)
        ran = {name: any(r["ran"][name] for r in replicas) for name in REPLICA_STAGES}
    with tqdm(total=len(stages), unit="stage", disable=not show, desc=scene.name,
              position=0) as bar:
        for st in stages:
            bar.set_description(f"{scene.name}: {st.name}")
            ran_now, _ = st.execute(force=force)
            ran[st.name] = ran.get(st.name, False) or ran_now
            bar.update(1)
    comparison = json.loads((out / "report" / "comparison.json").read_text())
    table = (out / "report" / "table.txt").read_text().rstrip("\n")
    if calibration_run:
        state = "ran" if calibration_run["ran"] else "skipped (up to date)"
        table += (f"\ncalibration drum run: {state}, {calibration_run['wall_time']:.1f} s "
                  "(in the total)")
    return PipelineResult(out=out, comparison=comparison, ran=ran,
                          wall_time=time.perf_counter() - t0, table=table,
                          calibration_run=calibration_run, replicas=replicas)

