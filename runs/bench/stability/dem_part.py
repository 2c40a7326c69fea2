"""The DEM part of the stability map: time step and iterations to the watchdog stop.

Runs ``drum-small`` and ``avalanche-small`` (shortened records) along a
:class:`Plan`, measures the free-surface angle, Γ0·√(d/g) and the grain overlap of
every run that finishes (:func:`measure`), marks each against the converged values
(:func:`converged`, :func:`deviation`) and finds the limits (:func:`_limits`, with
the robust limit re-run on more seeds in :func:`scan_scene`); the full-size scenes
are then checked at those limits (:func:`full_size_check`). See
:mod:`runs.bench.stability` for the definitions.
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runs.bench.stability.report import N_SIGMA, OBSERVABLES, TOL

@dataclass(frozen=True)
class Plan:
    """The settings of a DEM scan: (dt in τ, iterations) points and the schedule."""

    scene: str
    reference: tuple = (0.005, 20)
    dt_scan: tuple = (0.01, 0.02, 0.03, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2)
    it_scan: tuple = (20, 10, 5, 3, 2, 1)
    # (0.0025, 20) checks that the reference itself is converged; (0.005, 10) splits the
    # reference's two knobs
    combined: tuple = ((0.0025, 20), (0.005, 10), (0.04, 5), (0.04, 20), (0.06, 20), (0.01, 2))
    seeds: tuple = (1, 2, 3)          # reference seeds (the avalanche's scatter)
    confirm_seeds: tuple = (2, 3)     # seeds re-running the last stable dt
    run: dict = field(default_factory=dict)
    calibrate: bool = True


def plans(quick):
    """The drum and avalanche plans of the full map or of ``--quick``."""
    if quick:
        common = dict(reference=(0.01, 20), dt_scan=(0.02, 0.04, 0.08, 0.15),
                      it_scan=(10, 3, 1), combined=((0.04, 3),), confirm_seeds=())
        return [Plan("drum-small", seeds=(1, 2), run={"settle_time": 20.0, "warmup_time": 60.0,
                                                    "record_time": 120.0}, **common),
                Plan("avalanche-small", seeds=(1, 2), **common)]
    return [Plan("drum-small", run={"warmup_time": 100.0, "record_time": 500.0}),
            Plan("avalanche-small", seeds=(1, 2, 3, 4, 5))]


def _gamma0(trajectory, work):
    """(Γ0·√(d/g), its uncertainty, note) from coarse-graining ``trajectory``."""
    import coarse_grain
    from coarse_grain import CoarseGrainError

    cg_dir = Path(work) / "cg"
    try:
        coarse_grain.coarse_grain_trajectory(trajectory, cg_dir, force=True, figures=False)
        cal = coarse_grain.calibrate_directory(cg_dir, force=True, figures=False).to_dict()
        g = cal["gamma0_dimensionless"]
        return float(g["value"]), float(g["uncertainty"]), ""
    except CoarseGrainError as exc:
        return math.nan, math.nan, f"no value: {exc}"


def _measure_avalanche(scene, work):
    import dem
    from dem import pile_surface_angle
    from dem import WatchdogError
    from dem import TrajectoryReader

    try:
        res = dem.simulate(scene, work, progress=False, force=True)
    except WatchdogError as exc:
        return dict(stopped=str(exc))
    with TrajectoryReader(res.trajectory) as tr:
        geo = tr.geometry
        L = geo["base_length"]
        fr = tr.frame(-1)
        angle = math.degrees(pile_surface_angle(fr.position, fr.radius, 0.15 * L, 0.85 * L)
                             - geo["gravity_angle"])
        _, overlap = tr.observable("max_overlap")
        overlap = overlap / geo["d"]
    return dict(wall_time=res.wall_time, n_grains=res.n_grains, angle=np.array([angle]),
                overlap=overlap, trajectory=res.trajectory)


def measure(scene, tmp, *, calibrate=True):
    """Run ``scene`` once; a row: ``status`` ("stable" or "stopped"), the watchdog's
    message, or each observable's value and statistical error (``<name>_err``)."""
    from dem import block_stats
    from runs.bench import dem as bench_dem

    work = Path(tempfile.mkdtemp(dir=tmp))
    if scene.scene.kind == "drum":
        m = bench_dem._measure(scene, work)
    else:
        m = _measure_avalanche(scene, work)
    if "stopped" in m:
        return dict(status="stopped", message=m["stopped"])
    row = dict(status="stable", wall_time=float(m["wall_time"]), n_grains=int(m["n_grains"]))
    if len(m["angle"]) > 1:
        row["angle"], row["angle_err"] = block_stats(m["angle"], 5)
    else:  # one final angle: its error is the seed scatter (see :func:`converged`)
        row["angle"], row["angle_err"] = float(m["angle"][0]), math.nan
    row["overlap"], row["overlap_err"] = block_stats(m["overlap"], 5)
    row["overlap_max"] = float(np.max(m["overlap"]))
    if calibrate:
        row["gamma0"], row["gamma0_err"], note = _gamma0(m["trajectory"], work)
        if note:
            row["gamma0_note"] = note
    return row


def converged(ref_rows):
    """Converged value and the statistical error of *one* run, per observable.

    One reference run: its own (block) errors. Several seeds: their mean, and the
    larger of the seed scatter (standard deviation) and the mean block error.
    """
    out = {}
    ok = [r for r in ref_rows if r["status"] == "stable"]
    for name, _, _ in OBSERVABLES:
        vals = np.array([r.get(name, math.nan) for r in ok], float)
        errs = np.array([r.get(name + "_err", math.nan) for r in ok], float)
        vals_ok = vals[np.isfinite(vals)]
        value = float(np.mean(vals_ok)) if vals_ok.size else math.nan
        own = float(np.nanmean(errs)) if np.any(np.isfinite(errs)) else math.nan
        scatter = float(np.std(vals_ok, ddof=1)) if vals_ok.size > 1 else math.nan
        run_err = float(np.nanmax([own, scatter])) if np.any(np.isfinite([own, scatter])) \
            else math.nan
        n = max(vals_ok.size, 1)
        out[name] = dict(value=value, run_error=run_err, seed_scatter=scatter, n_seeds=n,
                         error=run_err / math.sqrt(n) if vals_ok.size > 1 else own)
    return out


def deviation(value, value_err, conv):
    """(relative departure, mark): mark '' within TOL, '*' beyond TOL and N_SIGMA, '~'
    beyond TOL but within N_SIGMA combined errors, '?' no value."""
    ref = conv["value"]
    if not (math.isfinite(value) and math.isfinite(ref)) or ref == 0:
        return math.nan, "?"
    rel = (value - ref) / abs(ref)
    if abs(rel) <= TOL:
        return rel, ""
    # one run's error: its own (block) error, or the seed scatter of the reference when larger
    # (a block error misses the slow drift between seeds: drum-small's Γ0 did)
    own = float(np.nanmax([value_err, conv["run_error"]])) \
        if np.any(np.isfinite([value_err, conv["run_error"]])) else math.nan
    sig = math.hypot(own if math.isfinite(own) else 0.0,
                     conv["error"] if math.isfinite(conv["error"]) else 0.0)
    return rel, ("*" if abs(value - ref) > N_SIGMA * sig else "~")


def scan_scene(plan, tmp, log=print):
    """Run one plan; the scene's part of the report (rows, converged values, limits)."""
    from dem import load_scene
    from runs import SCENES

    base = load_scene(SCENES / f"{plan.scene}.toml")
    if plan.run:
        base = base.replace(run=plan.run)
    dt0, it0 = base.engine.dt, base.engine.iterations
    cache = {}

    def point(dt, it, seed=None, calibrate=plan.calibrate):
        key = (dt, it, seed, calibrate)
        if key not in cache:
            changes = dict(engine={"dt": dt, "iterations": it})
            if seed is not None and seed != base.scene.seed:
                changes["scene"] = {"seed": seed}
            t0 = time.perf_counter()
            r = measure(base.replace(**changes), tmp, calibrate=calibrate)
            r.update(dt=dt, iterations=it, seed=seed or base.scene.seed,
                     cost=time.perf_counter() - t0)
            cache[key] = r
            log(f"  {plan.scene:16s} dt {dt:<6g} it {it:<3d} seed {r['seed']}: {r['status']}"
                + (f" ({r['message'][:70]})" if r["status"] == "stopped" else
                   f" angle {r.get('angle', math.nan):.2f}° Γ0√(d/g) "
                   f"{r.get('gamma0', math.nan):.3f} overlap {r['overlap']:.4f} d"
                   f" [{r['cost']:.0f} s]"))
        return cache[key]

    refs = [point(*plan.reference, seed=s) for s in plan.seeds]
    conv = converged(refs)
    rows = [dict(refs[0], scan="reference")]
    for dt in plan.dt_scan:
        rows.append(dict(point(dt, it0), scan="dt"))
        if rows[-1]["status"] == "stopped":
            break
    for it in plan.it_scan:
        rows.append(dict(point(dt0, it), scan="iterations"))
        if rows[-1]["status"] == "stopped":
            break
    for dt, it in plan.combined:
        rows.append(dict(point(dt, it), scan="combined"))
    for r in rows:
        for name, _, _ in OBSERVABLES:
            if r["status"] == "stable":
                r[name + "_dev"], r[name + "_mark"] = deviation(
                    r.get(name, math.nan), r.get(name + "_err", math.nan), conv[name])

    limits = _limits(rows, dt0, it0)
    # the stop is a rare event near the limit: re-run the last stable dt with other seeds,
    # stepping down until every seed runs through (the robust limit)
    confirm = []
    robust = None
    if plan.confirm_seeds:
        for dt in sorted((r["dt"] for r in rows if r["scan"] == "dt" and r["status"] == "stable"),
                         reverse=True):
            runs = [point(dt, it0, seed=s, calibrate=False) for s in plan.confirm_seeds]
            confirm += [dict(dt=dt, seed=r["seed"], status=r["status"],
                             message=r.get("message", ""), overlap=r.get("overlap", math.nan),
                             angle=r.get("angle", math.nan))
                        for r in runs]
            if all(r["status"] == "stable" for r in runs):
                robust = dt
                break
    limits["confirm"] = confirm
    limits["dt_robust"] = robust
    if robust is not None:  # the angle's seed scatter there, against the reference's
        angles = [r.get("angle", math.nan) for r in
                  [point(robust, it0)] + [point(robust, it0, seed=s, calibrate=False)
                                          for s in plan.confirm_seeds]]
        angles = [a for a in angles if math.isfinite(a)]
        limits["angle_seed_scatter_robust"] = (float(np.std(angles, ddof=1))
                                               if len(angles) > 1 else None)
    limits["margin_robust"] = robust / dt0 if robust else None
    n_grains = next((r["n_grains"] for r in rows if r["status"] == "stable"), 0)
    return dict(scene=plan.scene, n_grains=n_grains, default=dict(dt=dt0, iterations=it0),
                reference=dict(dt=plan.reference[0], iterations=plan.reference[1],
                               seeds=list(plan.seeds)),
                run=_schedule(base),
                watchdog_max_overlap=base.watchdog.max_overlap,
                converged=conv, rows=rows, limits=limits)


def _schedule(scene):
    """The phases that matter for the scene's cost (τ)."""
    if scene.scene.kind == "avalanche":
        return dict(build=scene.avalanche.build_time, settle=scene.run.settle_time,
                    record=scene.run.record_time)
    return dict(settle=scene.run.settle_time, warmup=scene.run.warmup_time,
                record=scene.run.record_time)


def full_size_check(name, dts, changes, tmp, log=print):
    """The full-size scene at the time steps ``dts`` (shortened schedule): watchdog only."""
    from dem import load_scene
    from runs import SCENES

    base = load_scene(SCENES / f"{name}.toml").replace(**changes)
    out = []
    for dt in dts:
        t0 = time.perf_counter()
        r = measure(base.replace(engine={"dt": dt}), tmp, calibrate=False)
        row = dict(scene=name, dt=dt, iterations=base.engine.iterations, status=r["status"],
                   message=r.get("message", ""), overlap=r.get("overlap", math.nan),
                   overlap_max=r.get("overlap_max", math.nan), n_grains=r.get("n_grains", 0),
                   cost=time.perf_counter() - t0, schedule=_schedule(base),
                   watchdog_max_overlap=base.watchdog.max_overlap)
        log(f"  {name:16s} dt {dt:<6g}: {row['status']}" + (f" ({row['message'][:70]})"
            if row["message"] else f" overlap mean {row['overlap']:.4f} d, max "
            f"{row['overlap_max']:.4f} d [{row['cost']:.0f} s]"))
        out.append(row)
    return out


#: full-size scenes checked at the small scenes' limits, with their shortened schedules
FULL_SIZE = (("drum", "drum-small", dict(run={"settle_time": 30.0, "warmup_time": 100.0,
                                              "record_time": 100.0})),
             ("avalanche", "avalanche-small", dict(avalanche={"build_time": 300.0},
                                                   run={"settle_time": 100.0,
                                                        "record_time": 150.0})))


def _accurate(r):
    """Angle and Γ0 within TOL (the overlap is a numerical quantity; reported apart)."""
    return r["status"] == "stable" and all(
        r.get(n + "_mark", "?") in ("",) for n in ("angle", "gamma0"))


def _limits(rows, dt0, it0):
    """Last stable / first stopped dt and iterations; largest accurate dt; margins."""
    dts = [r for r in rows if r["scan"] == "dt"]
    its = [r for r in rows if r["scan"] == "iterations"]
    stable_dt = [r["dt"] for r in dts if r["status"] == "stable"]
    stopped_dt = [r["dt"] for r in dts if r["status"] == "stopped"]
    stable_it = [r["iterations"] for r in its if r["status"] == "stable"]
    stopped_it = [r["iterations"] for r in its if r["status"] == "stopped"]
    acc = sig = None
    for r in sorted(dts, key=lambda r: r["dt"]):
        if not _accurate(r):
            break
        acc = r["dt"]
    for r in sorted(dts, key=lambda r: r["dt"]):
        if r["status"] != "stable" or any(r.get(n + "_mark") == "*" for n in ("angle", "gamma0")):
            break
        sig = r["dt"]
    last = max(stable_dt) if stable_dt else None
    first = min(stopped_dt) if stopped_dt else None
    return dict(dt_last_stable=last, dt_first_stopped=first, dt_accurate=acc,
                dt_no_real_departure=sig,
                it_lowest_stable=min(stable_it) if stable_it else None,
                it_first_stopped=max(stopped_it) if stopped_it else None,
                margin_last_stable=last / dt0 if last else None,
                margin_first_stopped=first / dt0 if first else None,
                margin_accurate=acc / dt0 if acc else None)
