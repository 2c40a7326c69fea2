"""``avalanche validate``: every model of the review, calibrated from the grains, against every scene.

The bundled drum, heap and avalanche (the ``-small`` ones with ``quick``) run for
several seeds as independent tasks on a process pool or a Dask cluster
(:func:`runs.executors.run_tasks`, the sweeps' path); each task is the grains' side of
the pipeline (:func:`runs.pipeline.grain_stages`: simulate, coarse-grain, calibrate),
cached, so a rerun after a kill redoes only what had not finished. The heaps are
submitted first: an avalanche goes on from the pile the heap of its seed kept in
``DIR/grains/piles`` when their builds are the same (:mod:`dem.loop`; the ``-small``
ones are), waiting for it while that heap builds it. From them:

1. **Parameters, from the grains only** (:func:`source_parameters`), for three
   calibration sources: ``drum`` (Γ0 and θ_dyn of its flowing layer; v_d from its
   steady flux, q(X) = −ω·(L² − X²)/2 = −v_d·R), ``heap`` (its own Γ0 and θ_dyn;
   v_d from its rolling flux against its thickness, :func:`coarse_grain.model_fits.fit_directory`)
   and ``joint`` (the two combined by inverse-variance weights); γ of BCRE from the
   growth of the avalanche's rolling layer, with θ_n of the source. Each value is the
   mean over seeds, with the seed scatter and the fit's own uncertainty; the fits'
   data, window and residual are in ``calibrations/SOURCE.json`` (calibration.json's
   format, so ``avalanche continuum --calibration`` takes it). The depth-averaged μ(I)
   model has one source of its own, ``incline``: the law of ``rheology.json``
   (``rheology``, default the suite's; fit :data:`~runs.validate.common.RHEOLOGY_FIT`),
   copied into ``calibrations/rheology.json``; it is fitted on none of these scenes.
2. **Predictions**: every model (BCRE, saturated BCRE, Saint-Venant, modified BCRE,
   μ(I)) with each of its sources solves every scene: the drum to its measured steady state, the
   heap fed at the DEM's flux to its steady layer, the avalanche from each seed's own
   pile at the tilt, at the DEM's frames. A model that cannot do it (BCRE from R = 0, a
   drum that does not settle) is a cell of the matrix with its reason, not an error.
3. **Verdicts** (:func:`verdict`): each observable against the DEM's own seed scatter.
   A value (the largest 𝓡, the bend, θ, the free surfaces' slopes, R_max, the onset
   and stop fronts, the final slope, the outflow) gets z = (model − DEM mean)/DEM seed
   standard deviation, within the scatter when |z| <= :data:`Z_WITHIN`. A profile (𝓡(X)
   of the drum, R(x, t) and h(x, t) of the avalanche) gets r = the model's mean L1
   relative distance to the seeds over the seeds' mean distance to each other, within
   when r <= 1. A verdict carries its evidence, and a cell without it is not scored:
   the model converged (``convergence`` of the cell; ``not steady`` otherwise), the
   observable is a measurement (:func:`~runs.validate.common.seed_agreement`; ``not
   measured`` otherwise), and each row says whether it is a prediction or a fit of the
   scene to itself (:func:`~runs.validate.common.is_prediction`). The headline counts
   predictions only.

Writes into DIR: ``validation.json`` (parameters, DEM statistics, the matrix),
``validation.md`` (the tables and the findings with their numbers), ``matrix.png``,
``drum.png``, ``observables.png``, ``timings.json`` (wall time of each phase; apart, so
that ``validation.json`` depends only on the inputs).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from runs.kinds import PREDICTED
from runs.validate.common import (DRUM_CELLS, ENGINE_NAMES, HEAP_CELLS, HEAP_STEADY_TOL,
                                  MEASURES_VERSION, OBSERVABLES, RHEOLOGY_FIT, SCENES, Z_WITHIN, ValidationError,
                                  all_sources, model_names, reads_rheology, source_options,
                                  sources_of)
from runs.validate.grains import GrainTask, _measure_file, grain_task, task_scene
from runs.validate.models import (ModelTask, build_matrix, calibration_file, dem_statistics,
                                  fit_gamma_per_source, front_statistics, model_task,
                                  source_parameters, verdict)

__all__ = ["OBSERVABLES", "SCENES", "Z_WITHIN", "ValidationError", "all_sources", "model_names",
           "GrainTask", "ModelTask", "build_matrix", "calibration_file", "dem_statistics",
           "default_out", "grain_task", "model_task", "run_validation", "source_parameters", "sources_of",
           "verdict"]


# --------------------------------------------------------------------------- the run
def _law_parameters(law, path):
    """The μ(I) model's parameters (source incline), as the other sources' entries."""
    fits = json.loads(Path(path).read_text()).get("fits", {})
    phi_fit = "phi_I" + RHEOLOGY_FIT[len("mu_I"):]
    out = {}
    for name, fit, unit, what in (("mu_s", RHEOLOGY_FIT, "1", "friction as I -> 0"),
                                  ("mu_2", RHEOLOGY_FIT, "1", "friction as I -> infinity"),
                                  ("I_0", RHEOLOGY_FIT, "1", "inertial number of the law"),
                                  ("phi_max", phi_fit, "1", "packing as I -> 0"),
                                  ("a", phi_fit, "1", "phi = phi_max - a I")):
        entry = fits.get(fit, {}).get(name, {})
        unc = entry.get("uncertainty") if isinstance(entry, dict) else None
        out[name] = dict(value=getattr(law, name), uncertainty=unc, seed_sd=None,
                         fit_uncertainty=unc, n=fits.get(fit, {}).get("points"), per_seed=None,
                         unit=unit, origin=f"incline (rheology.json, fit {fit}): {what}")
    return out


def _executor_map(fn, tasks, workers, scheduler, desc, progress, store):
    """Run ``fn`` over ``tasks`` on the pool or cluster; (results by task name, the names
    of those computed by this call).

    ``store(task)``: the JSON file of a finished task (a rerun reads it instead).
    """
    from dem import write_json_atomic
    from runs.executors import failure_line, run_tasks

    results, todo = {}, []
    for t in tasks:
        f = store(t)
        if f.is_file():
            results[t.name] = json.loads(f.read_text())
        else:
            todo.append(t)
    runs = run_tasks(fn, todo, workers=workers, scheduler=scheduler, desc=desc,
                     progress=progress, done=len(tasks) - len(todo))
    try:
        for t, res, exc in runs:
            if exc is not None:
                raise ValidationError(f"{t.name} failed: {failure_line(exc)}") from exc
            write_json_atomic(store(t), res)
            results[t.name] = res
    finally:
        runs.close()   # the pool shut down, its pending tasks cancelled
    return results, {t.name for t in todo}


def run_validation(out=None, *, quick=False, seeds=None, workers=2, scheduler=None,
                   progress=None, rheology=None, models=None, engine="pymunk") -> dict:
    """Run the validation (module doc) into ``out``; returns validation.json's content.

    ``rheology``: the ``rheology.json`` of the models that read the grains' law (default
    the suite's measured one, :data:`continuum.DEFAULT_RHEOLOGY`); read and checked
    before any run starts. ``models``: the rows, names of registered models (default every
    one, :func:`~runs.validate.common.model_names`). ``engine``: the DEM engine of the
    grains (:data:`~runs.validate.common.ENGINE_NAMES`; the scenes' files are Pymunk's,
    ``"lammps"`` runs the same scenes, seeds and piles on LAMMPS), with its own default
    directory, ``out/validation-lammps[-quick]``.
    """
    import shutil
    import sys

    import continuum
    from continuum import ContinuumError

    from dem import write_json_atomic
    from runs import __version__
    from runs.stages import digest

    n_seeds = (2 if quick else 3) if seeds is None else seeds
    if isinstance(n_seeds, bool) or not isinstance(n_seeds, int) or not 1 <= n_seeds <= 50:
        raise ValidationError(f"--seeds must be an integer in 1..50, got {n_seeds!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValidationError(f"--workers must be an integer >= 1, got {workers!r}")
    if engine not in ENGINE_NAMES:
        raise ValidationError(f"--engine must be one of {', '.join(ENGINE_NAMES)}, got "
                              f"{engine!r}")
    scenes = SCENES["quick" if quick else "full"]
    models = model_names(models)
    out = Path(out) if out is not None else default_out(quick, engine)
    if out.exists() and not out.is_dir():
        raise ValidationError(f"{out}: exists and is not a directory")
    rheology = Path(continuum.DEFAULT_RHEOLOGY if rheology is None else rheology)
    try:  # checked before any run; read again from the copy the model cells use
        continuum.load_rheology(rheology, fit=RHEOLOGY_FIT)
    except ContinuumError as exc:
        raise ValidationError(f"--rheology: {exc}") from None
    show = sys.stderr.isatty() if progress is None else progress
    timings, t0 = {}, time.perf_counter()

    # 1. the grains; the heaps first: an avalanche of a heap's seed waits for the heap's
    # pile (dem.loop), so the heaps must be under way before it starts
    order = sorted(scenes, key=lambda s: ("heap" not in s, "avalanche" in s))
    tasks = [GrainTask(s, k, str(out / "grains" / s / f"seed-{k}"), engine) for s in order
             for k in range(1, n_seeds + 1)]
    if engine == "lammps":   # refused before any run: LAMMPS missing, a scene it cannot build
        from dem import SceneError, lammps_engine

        try:
            lammps_engine.require_lammps("--engine lammps")
            for t in tasks:
                lammps_engine.check_scene(task_scene(t))
        except SceneError as exc:
            raise ValidationError(str(exc)) from None
    measures, computed = _executor_map(
        grain_task, tasks, workers, scheduler, "validate: grains", show, _measure_file)
    timings["grain_tasks_computed"] = len(computed)
    # a task whose DEM stages were cached computed its measures only: it is no run from
    # nothing; the DEM runs' own wall times (their summaries') say what those cost
    timings["dem_runs_computed"] = sum(bool(measures[n].get("dem_ran")) for n in computed)
    timings["dem_wall_s"] = sum(measures[t.name].get("dem_wall_time_s") or 0.0 for t in tasks)
    timings["grains_s"] = time.perf_counter() - t0
    by_kind = {}
    for t in tasks:   # what the DEM run cost is no measure: the model cells' keys leave it out
        m = {k: v for k, v in measures[t.name].items() if k not in ("dem_ran", "dem_wall_time_s")}
        by_kind.setdefault(m["kind"], []).append(m)

    # 2. the parameters
    t1 = time.perf_counter()
    d, g = by_kind["drum"][0]["d"], by_kind["drum"][0]["g"]
    params = source_parameters(by_kind["drum"] + by_kind["heap"])
    aval_dirs = [Path(t.out) / "cg" for t in tasks if measures[t.name]["kind"] == "avalanche"]
    params = fit_gamma_per_source(aval_dirs, params)
    cal_dir = out / "calibrations"
    for src, p in params.items():
        write_json_atomic(cal_dir / f"{src}.json", calibration_file(p, d, g))
    # the μ(I) model's law, beside the calibrations (its d and g are the heap's file's)
    cal_dir.mkdir(parents=True, exist_ok=True)
    if not (cal_dir / "rheology.json").is_file() or \
            (cal_dir / "rheology.json").read_bytes() != rheology.read_bytes():
        shutil.copyfile(rheology, cal_dir / "rheology.json")
    law = continuum.load_rheology(cal_dir / "rheology.json", fit=RHEOLOGY_FIT)   # the cells' own
    timings["fits_s"] = time.perf_counter() - t1

    # 3. the models
    t2 = time.perf_counter()
    def calibration(model, src):   # a model of the grains' law takes d and g from the heap's
        return cal_dir / ("heap.json" if reads_rheology(model) else f"{src}.json")

    mtasks = [ModelTask(kind, model, src, str(calibration(model, src)),
                        tuple(json.dumps(m, sort_keys=True) for m in by_kind[kind]),
                        rheology=str(cal_dir / "rheology.json") if reads_rheology(model)
                        else None, options=json.dumps(source_options(model, src),
                                                      sort_keys=True))
              for kind in PREDICTED for model in models
              for src in sources_of(model)]

    def store(t):
        law_text = (cal_dir / "rheology.json").read_text() if t.rheology else None
        k = digest(dict(cal=Path(t.calibration).read_text(), law=law_text, m=t.measures,
                        version=__version__, measures_version=MEASURES_VERSION,
                        numerics=dict(drum_cells=DRUM_CELLS, heap_cells=HEAP_CELLS,
                                      heap_steady_tol=HEAP_STEADY_TOL)))
        return out / "models" / t.kind / t.model / t.source / f"cell-{k}.json"

    results, computed = _executor_map(
        model_task, mtasks, workers, scheduler, "validate: models", show, store)
    timings["model_cells_computed"] = len(computed)
    cells = {(t.kind, t.model, t.source): results[t.name] for t in mtasks}
    timings["models_s"] = time.perf_counter() - t2

    # 4. the matrix, its files
    t3 = time.perf_counter()
    dem = dem_statistics(by_kind)
    matrix = build_matrix(dem, cells)
    result = dict(
        provenance=dict(command="avalanche validate" + (" --quick" if quick else "")
                        + ("" if seeds is None else f" --seeds {n_seeds}")
                        + ("" if engine == "pymunk" else f" --engine {engine}"),
                        engine=engine,
                        suite_version=__version__, scenes=list(scenes),
                        seeds=list(range(1, n_seeds + 1)), models=list(models),
                        sources=list(all_sources(models)), z_within=Z_WITHIN,
                        rheology=dict(file=str(rheology), fit=RHEOLOGY_FIT)),
        parameters=dict({s: {k: {kk: vv for kk, vv in v.items() if kk != "fits"}
                             for k, v in p.items()} for s, p in params.items()},
                        incline=_law_parameters(law, cal_dir / "rheology.json")),
        scene_geometry=dict(
            drum=dict(L=by_kind["drum"][0]["L"], omega=by_kind["drum"][0]["omega"],
                      q=0.5 * by_kind["drum"][0]["omega"] * by_kind["drum"][0]["L"] ** 2,
                      unit="m, rad s-1, m2 s-1",
                      q_is="the steady flux through the middle of the chord, omega L^2/2"),
            heap=dict(L=by_kind["heap"][0]["L"], Q=by_kind["heap"][0]["Q"],
                      q=by_kind["heap"][0]["Q"], unit="m, m2 s-1, m2 s-1",
                      q_is="the feed flux Q")),
        dem=dem, matrix=matrix, fronts=front_statistics(by_kind, cells),
        cells={f"{k[0]}/{k[1]}/{k[2]}": dict(status=c["status"], message=c.get("message"),
                                             convergence=c.get("convergence"))
               for k, c in cells.items()})
    write_json_atomic(out / "validation.json", result)
    from runs.validate import report

    report.write_all(out, result, by_kind, cells)
    timings["report_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0
    timings["fits_share"] = timings["fits_s"] / timings["total_s"]
    timings.update(grain_tasks=len(tasks), model_cells=len(mtasks))
    write_timings(out / "timings.json", timings)
    return result


def default_out(quick=False, engine="pymunk"):
    """A validation's default directory: ``out/validation[-lammps][-quick]``."""
    return Path("out") / ("validation" + ("" if engine == "pymunk" else f"-{engine}")
                          + ("-quick" if quick else ""))


def write_timings(path, timings):
    """timings.json: the phases' wall times of the run that last computed something, and under
    ``from_scratch`` those of the latest run that computed every grain task (its DEM run
    included) and model cell (kept from the file when this run computed less). A rerun that computed nothing (it only
    made the tables again) leaves the file as it is."""
    import json

    from dem import write_json_atomic

    old = json.loads(path.read_text()) if path.is_file() else None
    if old is not None and not (timings["grain_tasks_computed"]
                                or timings["model_cells_computed"]):
        return
    complete = (timings.get("dem_runs_computed", timings["grain_tasks_computed"])
                == timings["grain_tasks"]
                and timings["model_cells_computed"] == timings["model_cells"])
    latest = {k: v for k, v in timings.items() if k != "from_scratch"}
    scratch = latest if complete else (old or {}).get("from_scratch")
    write_json_atomic(path, dict(latest, from_scratch=scratch))
