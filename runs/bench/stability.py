"""Stability map: DEM time step and iterations to the watchdog stop; continuum CFL, grids, extremes.

DEM (``drum-small`` and ``avalanche-small``, shortened records): the time step is
raised at the default iterations, and the iterations lowered at the default time
step, each scan stopping at the first run the watchdog stops
(:class:`dem.errors.WatchdogError`); a few combined points follow, among them
dt = 0.0025 τ to check that the reference is itself converged. Near the limit a
stop is a rare event (one overlap spike in a long run), so the last stable time
step is re-run with two more seeds, stepping down until every seed runs through:
the robust limit. The full-size ``drum`` and ``avalanche`` are then run (shortened)
at the small scenes' limits, watchdog only. Every run that finishes gives three
observables:

* the free-surface angle (°): the drum's per-frame
  :func:`dem.diagnostics.free_surface_angle`, mean and block error
  (:func:`dem.diagnostics.block_stats`, 5 blocks); the avalanche's final surface
  angle with its tilted gravity (:func:`dem.diagnostics.pile_surface_angle` on
  0.15-0.85 L of the last frame);
* Γ0·√(d/g) from :func:`coarse_grain.coarse_grain_trajectory` and
  :func:`coarse_grain.calibrate_directory` (its uncertainty from time blocks);
  a :class:`coarse_grain.errors.CoarseGrainError` is recorded as "no value";
* the grain overlap: the mean of the ``max_overlap`` observable (d), block error.

The converged value of each is the finest setting (dt = 0.005 τ, 20 iterations),
averaged over seeds (three for the drum, five for the avalanche, a single
transient); the statistical error of one run is the larger of its block error
and the seed scatter (a block error misses the slow drift between seeds). A
setting leaves the converged value when |value − converged| > 5 % of the
converged value; the mark says whether that difference is also larger than twice
the combined statistical error (``*``: a real departure) or not (``~``: within
the scatter of a finite run).

Continuum (the Saint-Venant avalanche on 200 cells, small slopes, against the
exact solution of :mod:`continuum.analytic`), for each scheme: the CFL number from
0.1 to beyond the scheme's limit (the solver refuses it; a probe then runs past
the check to show what the limit protects against), grids of 25 to 6400 cells,
and parameter extremes (Γ0 ×0.1 and ×10, θ_dyn 5° and 60°, very thin and very
thick R, a heap fed much faster than the default). Stable: it finishes, finite,
R ≥ 0, mass h + R conserved to 1e-9; accurate: L1 error of R ≤ 5 % of ‖R_exact‖₁.

Writes ``stability.json``, ``stability.txt``, ``stability.png`` and
``README-section.md`` under ``--out`` (default ``out/bench/stability/``; the stored
results, ``runs/bench/results/stability/``, only with ``--out runs/bench/results/stability
--force``).
The full map takes about 20 minutes on 2 cores, ``--quick`` about 4.
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runs.bench import add_out_arguments, prepare_out

NAME = "stability"
RESULT = "stability.json"
#: relative departure from the converged value that leaves the accurate region
TOL = 0.05
#: a departure is "real" when it exceeds this many combined standard errors
N_SIGMA = 2.0
OBSERVABLES = (("angle", "angle °", "{:.2f}"), ("gamma0", "Γ0√(d/g)", "{:.3f}"),
               ("overlap", "overlap/d", "{:.4f}"))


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


# --------------------------------------------------------------------------- DEM runs
def _gamma0(trajectory, work):
    """(Γ0·√(d/g), its uncertainty, note) from coarse-graining ``trajectory``."""
    import coarse_grain
    from coarse_grain.errors import CoarseGrainError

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
    from dem.diagnostics import pile_surface_angle
    from dem.errors import WatchdogError
    from dem.h5md import TrajectoryReader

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
    from dem.diagnostics import block_stats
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
    from dem.scene import load_scene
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
    from dem.scene import load_scene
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


def obs_limits(part, name):
    """(largest dt within TOL, largest dt without a real departure, smallest scanned dt) of
    one observable along the dt scan at the default iterations, from the smallest dt up."""
    dts = sorted((r for r in part["rows"] if r["scan"] == "dt"), key=lambda r: r["dt"])
    within = nosig = None
    for r in dts:
        if r["status"] != "stable" or r.get(name + "_mark") != "":
            break
        within = r["dt"]
    for r in dts:
        if r["status"] != "stable" or r.get(name + "_mark") in ("*", "?"):
            break
        nosig = r["dt"]
    return within, nosig, dts[0]["dt"] if dts else math.nan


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


# --------------------------------------------------------------------------- continuum
CFLS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 2 / 3, 0.8, 0.9, 1.0, 1.2, 1.5, 2.0)
#: (case, model) of the CFL maps: the avalanche, and smooth waves in both directions
CFL_CASES = (("avalanche", "saint_venant"), ("waves", "bcre_saturated"))
GRIDS = (25, 50, 100, 200, 400, 800, 1600, 3200, 6400)
QUICK_CFLS = (0.1, 0.3, 0.5, 2 / 3, 0.9, 1.0, 1.5)
QUICK_GRIDS = (25, 100, 400, 1600)


def extremes():
    """(label, case, model, parameter changes, case keywords) of the parameter extremes."""
    from continuum.params import Parameters

    import continuum

    p = Parameters()
    d = p.d
    q0 = 0.5 * p.Gamma * (5 * d) ** 2

    def heap(Q):  # the front half-way down (a shock): its end state is held to round-off
        c = continuum.build_case("heap", model="saint_venant", n_cells=8, small_slope=True, Q=Q)
        return dict(Q=Q, t_end=0.5 * c.info["L"] / c.info["front_speed"])

    return [
        ("defaults (avalanche)", "avalanche", "saint_venant", {}, {}),
        ("Γ0 ×0.1", "avalanche", "saint_venant", dict(gamma0=0.1 * p.gamma0), {}),
        ("Γ0 ×10", "avalanche", "saint_venant", dict(gamma0=10 * p.gamma0), {}),
        ("θ_dyn 5°", "avalanche", "saint_venant", dict(theta_dyn=math.radians(5.0)), {}),
        ("θ_dyn 60°", "avalanche", "saint_venant", dict(theta_dyn=math.radians(60.0)), {}),
        ("thin R: R0 = 0.01 d (BCRE)", "homogeneous", "bcre", {}, dict(R0=0.01 * d)),
        ("thick R: R0 = 100 d (BCRE)", "homogeneous", "bcre", {}, dict(R0=100 * d)),
        ("heap fed ×1 (R 5 d)", "heap", "saint_venant", {}, heap(q0)),
        ("heap fed ×0.01 (R 0.5 d)", "heap", "saint_venant", {}, heap(0.01 * q0)),
        ("heap fed ×100 (R 50 d)", "heap", "saint_venant", {}, heap(100 * q0)),
    ]


def continuum_point(case, scheme, *, cfl=None, n_cells=200, model="saint_venant",
                    params=None, bypass=False, **geometry):
    """One continuum run classified: status ("stable", "unstable", "refused"), the
    relative L1 error of R at the end against the exact solution, R_min, mass error.

    ``bypass``: a CFL above the scheme's limit is not refused but run (a probe)."""
    import continuum
    from continuum import ContinuumError, Solver

    from continuum.params import Parameters
    pars = Parameters(**params) if params else None
    built = continuum.build_case(case, pars, model=model, n_cells=n_cells, small_slope=True,
                                 n_out=2, **geometry)
    row = dict(case=case, scheme=scheme, cfl=cfl, n_cells=n_cells, model=model)
    t0 = time.perf_counter()
    try:
        if bypass:
            sch = continuum.get_scheme(scheme)
            solver = Solver(built.model, built.params, built.boundary, scheme=sch,
                            cfl=sch.cfl_max, small_slope=True, source=built.source)
            solver.cfl = float(cfl)          # past the check: the probe
        else:
            solver = Solver(built.model, built.params, built.boundary, scheme=scheme, cfl=cfl,
                            small_slope=True, source=built.source)
    except ContinuumError as exc:
        return dict(row, status="refused", message=str(exc))
    row["cfl"] = solver.cfl
    try:
        state = solver.advance(built.initial, built.t_end, max_steps=2_000_000)
    except ContinuumError as exc:
        return dict(row, status="unstable", message=str(exc), wall_time=time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    h, R = state.h, state.R
    scale = max(float(np.nanmax(np.abs(R))) if R.size else 0.0, built.params.d)
    mass = abs(solver.mass_budget(built.initial, state)) / max(abs(built.initial.mass),
                                                              abs(state.mass), 1e-300)
    finite = bool(np.all(np.isfinite(h)) and np.all(np.isfinite(R)))
    r_min = float(np.min(R)) if finite else math.nan
    reasons = []
    if state.t < built.t_end * (1 - 1e-12):
        reasons.append("did not reach t_end")
    if not finite:
        reasons.append("not finite")
    elif r_min < -1e-12 * scale:
        reasons.append(f"R < 0 (min {r_min / built.params.d:.2g} d)")
    if not (mass <= 1e-9):
        reasons.append(f"mass error {mass:.1e}")
    err = math.nan
    if built.exact is not None and finite:
        _, R_ex = built.exact(built.grid.x, float(state.t))
        norm = float(np.sum(np.abs(R_ex)))
        err = float(np.sum(np.abs(R - R_ex)) / norm) if norm > 0 else math.nan
    return dict(row, status="unstable" if reasons else "stable", message="; ".join(reasons),
                error=err, r_min_d=r_min / built.params.d if finite else math.nan,
                mass_error=mass, steps=int(state.steps), wall_time=wall,
                accurate=bool(not reasons and math.isfinite(err) and err <= TOL))


def continuum_map(quick=False, log=print):
    """The continuum part: CFL, grid and parameter-extreme maps for every scheme."""
    import continuum

    continuum.solve("avalanche", n_cells=8, n_out=2)     # compile / load the numba cache
    cfls = QUICK_CFLS if quick else CFLS
    grids = QUICK_GRIDS if quick else GRIDS
    out = dict(case="avalanche", model="saint_venant", small_slope=True, cfl=[], grids=[],
               extremes=[], tolerance=TOL)
    for scheme, sch in continuum.SCHEMES.items():
        for case, model in CFL_CASES:
            rows = []
            for nu in cfls:
                r = continuum_point(case, scheme, cfl=nu, model=model)
                if r["status"] == "refused":
                    r["probe"] = continuum_point(case, scheme, cfl=nu, model=model, bypass=True)
                rows.append(dict(r, cfl=nu, cfl_max=sch.cfl_max))
            base_err = rows[0].get("error", math.nan)
            for r in rows:
                e = r.get("error", r.get("probe", {}).get("error", math.nan))
                r["error_ratio"] = e / base_err if base_err else math.nan
            out["cfl"] += rows
        for n in grids:
            out["grids"].append(continuum_point("avalanche", scheme, n_cells=n))
        for label, case, model, params, kw in extremes():
            r = continuum_point(case, scheme, model=model, params=params, **kw)
            out["extremes"].append(dict(r, label=label))
        log(f"  continuum {scheme}: CFL, grids and extremes done")
    return out


# --------------------------------------------------------------------------- report
def _fmt(v, spec="{:.3g}"):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


def dem_lines(part):
    conv, lim = part["converged"], part["limits"]
    ref = part["reference"]
    head = (f"{part['scene']} ({part['n_grains']} grains at the end; "
            + ", ".join(f"{k} {v:g} τ" for k, v in part["run"].items())
            + f"; converged = dt {ref['dt']:g} τ, {ref['iterations']} it., "
            f"seed{'s' if len(ref['seeds']) > 1 else ''} {','.join(map(str, ref['seeds']))})")
    conv_txt = "; ".join(
        f"{label} {fmt.format(conv[n]['value'])} ± {_fmt(conv[n]['run_error'], fmt)} (one run)"
        for n, label, fmt in OBSERVABLES)
    lines = [head, "  converged: " + conv_txt,
             f"  {'scan':>10} {'dt/τ':>6} {'it':>3} {'status':>8} "
             + " ".join(f"{label:>10} {'Δ':>8}" for _, label, _ in OBSERVABLES)
             + f" {'wall s':>7}"]
    for r in part["rows"]:
        pre = f"  {r['scan']:>10} {r['dt']:>6g} {r['iterations']:>3} {r['status']:>8} "
        if r["status"] == "stopped":
            lines.append(pre + "watchdog: " + r["message"][:96])
            continue
        cells = []
        for n, _, fmt in OBSERVABLES:
            dev, mark = r.get(n + "_dev", math.nan), r.get(n + "_mark", "?")
            cells.append(f"{_fmt(r.get(n), fmt):>10} "
                         + (f"{_fmt(100 * dev, '{:+.1f}') + '%' + mark:>8}"
                            if r["scan"] != "reference" else " " * 8))
        dflt = (r["dt"], r["iterations"]) == (part["default"]["dt"], part["default"]["iterations"])
        lines.append(pre + " ".join(cells) + f" {r['wall_time']:>7.1f}"
                     + ("  (default)" if dflt else ""))
    dt0 = part["default"]["dt"]
    lines.append(f"  stable dt limit at {part['default']['iterations']} it.: last stable "
                 f"{_fmt(lim['dt_last_stable'], '{:g}')} τ, first stopped "
                 f"{_fmt(lim['dt_first_stopped'], '{:g}')} τ; default dt {dt0:g} τ: margin "
                 f"×{_fmt(lim['margin_last_stable'], '{:.3g}')} (to the first stop "
                 f"×{_fmt(lim['margin_first_stopped'], '{:.3g}')})")
    lines.append(f"  accurate (angle and Γ0 within {TOL:.0%}) up to dt "
                 f"{_fmt(lim['dt_accurate'], '{:g}')} τ "
                 f"(×{_fmt(lim['margin_accurate'], '{:.3g}')}"
                 f" the default); no real departure (beyond {TOL:.0%} and {N_SIGMA:g}σ) up to "
                 f"{_fmt(lim.get('dt_no_real_departure'), '{:g}')} τ")
    lines.append(f"  iterations at dt {dt0:g} τ: lowest stable "
                 f"{_fmt(lim['it_lowest_stable'], '{}')}, first stopped "
                 f"{_fmt(lim['it_first_stopped'], '{}')}")
    if lim.get("confirm"):
        lines.append(f"  robust dt limit (every seed runs through): "
                     f"{_fmt(lim.get('dt_robust'), '{:g}')} τ, margin "
                     f"×{_fmt(lim.get('margin_robust'), '{:.3g}')} the default; angle seed "
                     f"scatter there {_fmt(lim.get('angle_seed_scatter_robust'), '{:.2f}')}° "
                     f"(converged: {_fmt(conv['angle'].get('seed_scatter'), '{:.2f}')}°)")
    for c in lim.get("confirm", []):
        lines.append(f"  confirm dt {c.get('dt', lim['dt_last_stable']):g} τ, seed {c['seed']}: "
                     f"{c['status']}"
                     + (f", angle {c['angle']:.2f}°" if math.isfinite(c.get("angle", math.nan))
                        else "")
                     + (f" ({c['message'][:80]})" if c["message"] else
                        f" (overlap {c['overlap']:.4f} d)"))
    return lines


def _pct(e):
    if not math.isfinite(e):
        return "—"
    return f"{100 * e:.2f}%" if e < 1 else f"{100 * e:.3g}%" if e < 100 else f"{e:.0e}x"


def full_size_lines(rows):
    lines = ["Full-size scenes at the small scenes' limits (shortened schedules; watchdog only)",
             f"  {'scene':10s} {'dt/τ':>6} {'it':>3} {'status':>8} {'overlap/d':>10} "
             f"{'max/d':>7} {'limit/d':>7}  schedule"]
    for r in rows:
        sched = ", ".join(f"{k} {v:g} τ" for k, v in r["schedule"].items())
        if r["status"] == "stopped":
            lines.append(f"  {r['scene']:10s} {r['dt']:>6g} {r['iterations']:>3} {'stopped':>8} "
                         f"watchdog: {r['message'][:80]}")
        else:
            lines.append(f"  {r['scene']:10s} {r['dt']:>6g} {r['iterations']:>3} {'stable':>8} "
                         f"{r['overlap']:>10.4f} {r['overlap_max']:>7.4f} "
                         f"{r['watchdog_max_overlap']:>7g}  {sched}")
    return lines


def continuum_lines(cm):
    lines = [f"Continuum: Saint-Venant avalanche, small slopes, against the exact solution; "
             f"stable = finite, R ≥ 0, mass to 1e-9; accurate = L1(R) error ≤ {TOL:.0%}"]
    schemes = list(dict.fromkeys(r["scheme"] for r in cm["cfl"]))
    cfls = list(dict.fromkeys(r["cfl"] for r in cm["cfl"]))
    cm = dict(cm)
    for case, model in dict.fromkeys((r["case"], r["model"]) for r in cm["cfl"]):
        lines.append(f"  CFL, {case} ({model}, 200 cells): relative L1 error of R; "
                     f"'R' = refused, with the error of a probe run past the check")
        lines.append(f"  {'scheme':14s} {'limit':>5s} " + " ".join(f"{c:>8.3g}" for c in cfls))
        for s in schemes:
            rs = [r for r in cm["cfl"] if r["scheme"] == s and r["case"] == case]
            cells = []
            for r in rs:
                if r["status"] == "refused":
                    p = r.get("probe", {})
                    cells.append("R " + (_pct(p["error"]) if p.get("status") == "stable"
                                         else "blew"))
                elif r["status"] == "unstable":
                    cells.append("unstable")
                else:
                    cells.append(_pct(r["error"]))
            lines.append(f"  {s:14s} {rs[0]['cfl_max']:>5.3g} "
                         + " ".join(f"{c:>8s}" for c in cells))
    grids = list(dict.fromkeys(r["n_cells"] for r in cm["grids"]))
    lines.append("  grids (default CFL = 0.9 × limit): relative L1 error of R")
    lines.append(f"  {'scheme':14s} " + " ".join(f"{n:>8d}" for n in grids))
    for s in schemes:
        rs = [r for r in cm["grids"] if r["scheme"] == s]
        lines.append(f"  {s:14s} " + " ".join(
            f"{100 * r['error']:>7.2f}%" if r["status"] == "stable" else f"{'unstable':>8}"
            for r in rs))
    lines.append("  parameter extremes (200 cells, default CFL): relative L1 error of R; "
                 "stable/accurate")
    labels = list(dict.fromkeys(r["label"] for r in cm["extremes"]))
    lines.append(f"  {'case':28s} " + " ".join(f"{s:>16s}" for s in schemes))
    for lab in labels:
        cells = []
        for s in schemes:
            r = next(r for r in cm["extremes"] if r["label"] == lab and r["scheme"] == s)
            if r["status"] == "stable":
                verdict = "ok" if r["accurate"] else "INACC"
                cells.append(f"{_fmt(100 * r['error'], '{:.2f}')}% {verdict:>5}")
            else:
                cells.append(f"{r['status'] + ': ' + r['message'][:8]:>16}")
        lines.append(f"  {lab:28s} " + " ".join(f"{c:>16s}" for c in cells))
    return lines


def readme_section(report):
    """The README's section (Markdown): the region table and two or three sentences."""
    out = ["## The stable and accurate region of the knobs", "",
           "`avalanche bench stability` raises the time step and lowers the solver "
           "iterations of the small drum and avalanche until the watchdog stops the run, "
           "and marks where the free-surface angle, Γ0 and the grain overlap leave their "
           f"converged values (dt = 0.005 τ, 20 iterations) by more than {TOL:.0%}; it maps "
           "the continuum solver's CFL number, grid size and parameter extremes the same way "
           "(results in `runs/bench/results/stability/`).", "",
           "| scene | default dt, it. | last stable dt (seed 1) | first stopped dt | "
           "robust dt (seeds 1-3), margin | angle within 5 % (no real departure) up to | "
           "Γ0 within 5 % (no real departure) up to | lowest stable it. (of 20…1) | "
           "mean overlap, converged → default |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for part in report["dem"]:
        lim, dft = part["limits"], part["default"]
        dflt = next((r for r in part["rows"] if r["status"] == "stable"
                     and r["dt"] == dft["dt"] and r["iterations"] == dft["iterations"]), None)
        obs = []
        for n in ("angle", "gamma0"):
            within, nosig, first = obs_limits(part, n)
            cell = (lambda v: f"{v:g} τ" if v is not None else f"< {first:g} τ")
            obs.append(f"{cell(within)} ({cell(nosig)})")
        out.append(
            f"| `{part['scene']}` | {dft['dt']:g} τ, {dft['iterations']} | "
            f"{_fmt(lim['dt_last_stable'], '{:g} τ')} | "
            f"{_fmt(lim['dt_first_stopped'], '{:g} τ')} | "
            f"{_fmt(lim.get('dt_robust'), '{:g} τ')}, "
            f"×{_fmt(lim.get('margin_robust'), '{:.3g}')} | {obs[0]} | {obs[1]} | "
            f"{_fmt(lim['it_lowest_stable'], '{}')} | "
            f"{_fmt(part['converged']['overlap']['value'], '{:.4f}')} → "
            f"{_fmt(dflt['overlap'] if dflt else None, '{:.4f} d')} |")
    if report.get("full_size"):
        out += ["", "Full-size scenes at those time steps (shortened runs, watchdog only):", "",
                "| scene | dt, it. | run | result | mean / max overlap | watchdog limit |",
                "| --- | --- | --- | --- | --- | --- |"]
        for r in report["full_size"]:
            sched = ", ".join(f"{k} {v:g} τ" for k, v in r["schedule"].items())
            res = ("stable" if r["status"] == "stable" else
                   "stopped: " + r["message"].split(":")[0] + ": " +
                   r["message"].split(":")[1].split("(")[0].strip())
            out.append(f"| `{r['scene']}` | {r['dt']:g} τ, {r['iterations']} | {sched} | {res} | "
                       f"{_fmt(r['overlap'], '{:.4f}')} / {_fmt(r['overlap_max'], '{:.4f}')} d | "
                       f"{r['watchdog_max_overlap']:g} d |")
    cm = report.get("continuum")
    if cm:
        out += ["", "| continuum scheme | CFL limit (refused above) | "
                "accurate grids (L1 ≤ 5 %) | extremes stable / accurate |",
                "| --- | --- | --- | --- |"]
        for s in dict.fromkeys(r["scheme"] for r in cm["cfl"]):
            rs = [r for r in cm["cfl"] if r["scheme"] == s]
            g_ok = [r["n_cells"] for r in cm["grids"] if r["scheme"] == s and r.get("accurate")]
            ex = [r for r in cm["extremes"] if r["scheme"] == s]
            out.append(f"| `{s}` | {rs[0]['cfl_max']:.3g} | "
                       f"{'≥ ' + str(min(g_ok)) + ' cells' if g_ok else 'none'} | "
                       f"{sum(r['status'] == 'stable' for r in ex)}/{len(ex)} stable, "
                       f"{sum(bool(r.get('accurate')) for r in ex)}/{len(ex)} accurate |")
    out += ["", report.get("summary", "")]
    if cm:
        out += ["", _continuum_summary(cm)]
    return "\n".join(out).rstrip() + "\n"


def _continuum_summary(cm):
    """One sentence per finding of the continuum map, from its rows."""
    bits = []
    for s in dict.fromkeys(r["scheme"] for r in cm["cfl"]):
        rs = [r for r in cm["cfl"] if r["scheme"] == s and r["case"] == "avalanche"]
        ok = [r for r in rs if r["status"] == "stable"]
        spread = max((abs(r["error_ratio"] - 1) for r in ok
                      if math.isfinite(r.get("error_ratio", math.nan))), default=math.nan)
        bad = [r["cfl"] for r in cm["cfl"] if r["scheme"] == s and r["status"] == "refused"
               and (r.get("probe", {}).get("status") != "stable"
                    or r["probe"].get("error", 0.0) > TOL)]
        bits.append(f"{s} (limit {rs[0]['cfl_max']:.3g}): the error changes by ≤ "
                    f"{_fmt(100 * spread, '{:.0f}')} % from CFL 0.1 to the limit; past the "
                    f"check it fails from CFL {_fmt(min(bad) if bad else None, '{:.3g}')}")
    ex = cm["extremes"]
    inacc = sorted({f"{r['label']} ({r['scheme']})" for r in ex if not r.get("accurate")})
    unst = [r for r in ex + cm["grids"] if r["status"] != "stable"]
    return ("Continuum: the solver refuses a CFL above each scheme's limit; " + "; ".join(bits)
            + f" (a probe fails when its error of R exceeds {TOL:.0%} or it blows up). "
            + ("Every grid and every parameter extreme ran stably (finite, R ≥ 0, mass to 1e-9)"
               if not unst else f"{len(unst)} grid/extreme runs were unstable")
            + ("; all extremes are accurate to 5 %." if not inacc else
               "; not accurate to 5 % at 200 cells: " + ", ".join(inacc) + "."))


def _plot(report, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    parts = report["dem"]
    fig, axes = plt.subplots(1, len(parts) + (1 if report.get("continuum") else 0),
                             figsize=(5.0 * (len(parts) + 1), 4.2), squeeze=False)
    for ax, part in zip(axes[0], parts):
        rows = sorted([r for r in part["rows"] if r["scan"] in ("dt", "reference")
                       and r["iterations"] in (part["default"]["iterations"],
                                               part["reference"]["iterations"])],
                      key=lambda r: r["dt"])
        for k, (n, label, _) in enumerate(OBSERVABLES):
            pts = [(r["dt"], abs(r[n + "_dev"]) * 100) for r in rows
                   if r["status"] == "stable" and r["scan"] == "dt"
                   and math.isfinite(r.get(n + "_dev", math.nan))]
            if pts:
                ax.plot(*zip(*pts), "o-", color=f"C{k}", label=label)
            c = part["converged"][n]
            noise = []
            for r in rows:
                if r["status"] != "stable" or r["scan"] != "dt" or not c["value"]:
                    continue
                own = r.get(n + "_err", math.nan)
                own = own if math.isfinite(own) else c["run_error"]
                sig = math.hypot(*(v if math.isfinite(v) else 0.0 for v in (own, c["error"])))
                noise.append((r["dt"], 100 * N_SIGMA * sig / abs(c["value"])))
            if noise:
                ax.plot(*zip(*noise), ":", color=f"C{k}", lw=1,
                        label=f"{N_SIGMA:g}σ statistical ({label})")
        for r in rows:
            if r["status"] == "stopped":
                ax.axvspan(r["dt"], r["dt"] * 1.5, color="0.85")
                ax.annotate("watchdog", (r["dt"], TOL * 100), fontsize=8, rotation=90)
        ax.axhline(TOL * 100, color="k", lw=0.8, ls="--")
        ax.axvline(part["default"]["dt"], color="0.4", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"dt (τ), {part['default']['iterations']} iterations")
        ax.set_ylabel("|departure from converged| (%)")
        ax.set_title(part["scene"])
        ax.legend(fontsize=7)
    cm = report.get("continuum")
    if cm:
        ax = axes[0][-1]
        for k, s in enumerate(dict.fromkeys(r["scheme"] for r in cm["cfl"])):
            rs = [r for r in cm["cfl"] if r["scheme"] == s and r["case"] == "avalanche"
                  and r["status"] == "stable"]
            ax.plot([r["cfl"] for r in rs], [100 * r["error"] for r in rs], "o-", color=f"C{k}",
                    label=s)
            ax.axvline(rs[0]["cfl_max"], color=f"C{k}", ls=":", lw=0.8)
        ax.set_xlabel("CFL number (dotted: the limit; refused above)")
        ax.set_ylabel("L1 error of R (% of exact)")
        ax.set_title("continuum avalanche, 200 cells")
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def _obs_phrase(part, name, label):
    within, nosig, first = obs_limits(part, name)
    last = part["limits"]["dt_last_stable"]
    if within is not None and within == last:
        return f"{label} stays within 5 % wherever it runs"
    head = (f"{label} stays within 5 % up to {within:g} τ" if within is not None
            else f"{label} leaves 5 % already at {first:g} τ")
    if nosig is None:
        return head + ", beyond its statistical error"
    if nosig == last:
        return head + ", but within 2σ of its statistical error wherever it runs"
    return head + f", beyond 2σ of its statistical error above {nosig:g} τ"


def _summary(report):
    bits = []
    for part in report["dem"]:
        lim, dft = part["limits"], part["default"]
        robust = lim.get("dt_robust")
        bits.append(
            f"`{part['scene']}` is stopped by the watchdog from dt = "
            f"{_fmt(lim['dt_first_stopped'], '{:g}')} τ and runs through with every seed up to "
            f"{_fmt(robust, '{:g}')} τ, so its default {dft['dt']:g} τ sits "
            f"×{_fmt(lim.get('margin_robust'), '{:.3g}')} inside; its "
            + _obs_phrase(part, "angle", "free-surface angle") + "; "
            + _obs_phrase(part, "gamma0", "Γ0"))
        spread = lim.get("angle_seed_scatter_robust")
        ref_spread = part["converged"]["angle"].get("seed_scatter")
        if spread is not None and math.isfinite(spread) and math.isfinite(ref_spread or math.nan):
            resolved = 100 * 2 * spread / part["converged"]["angle"]["value"]
            bits[-1] += (f" (its angle scatters by {spread:.1f}° between seeds at dt = "
                         f"{robust:g} τ against {ref_spread:.1f}° at the reference: one seed per "
                         f"setting resolves departures of about {resolved:.0f} % only)")
    return (". ".join(bits) + ". The overlap grows with dt and is never within 5 % of its "
            "converged value: it is a numerical quantity, shown in d against the watchdog's "
            "limit.")


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true",
                        help="fewer points and shorter records (about 4 minutes)")
    add_out_arguments(parser, NAME, RESULT)
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite the tables, figure and README section from --out's "
                             "stability.json without running anything (it rewrites DIR: "
                             "needs --force)")
    parser.add_argument("--parts", default=",".join(PARTS), type=_parts,
                        help="comma-separated parts to run (drum, avalanche, full-size: the "
                             "full drum and avalanche at the small scenes' limits, continuum)")


#: the parts of the map (--parts)
PARTS = ("drum", "avalanche", "full-size", "continuum")


def _parts(text):
    """argparse type of --parts: comma-separated names of :data:`PARTS`."""
    import argparse

    unknown = sorted(set(text.split(",")) - set(PARTS))
    if unknown:
        raise argparse.ArgumentTypeError(f"no part {', '.join(unknown)} (of {', '.join(PARTS)})")
    return text


def run(args):
    out = prepare_out(args, NAME, RESULT)
    if args.report_only:
        import json
        report = json.loads((out / RESULT).read_text(), parse_constant=lambda c: math.nan)
        return _publish(report, out)
    parts = set(args.parts.split(","))
    t0 = time.perf_counter()
    report = dict(quick=bool(args.quick), tolerance=TOL, n_sigma=N_SIGMA, dem=[])
    with tempfile.TemporaryDirectory(prefix="bench-stability-") as tmp:
        for plan in plans(args.quick):
            if plan.scene.split("-")[0] not in parts:
                continue
            print(f"{plan.scene}:", flush=True)
            report["dem"].append(scan_scene(plan, tmp, log=lambda s: print(s, flush=True)))
        if not args.quick and "full-size" in parts:
            report["full_size"] = []
            for name, small, changes in FULL_SIZE:
                part = next((p for p in report["dem"] if p["scene"] == small), None)
                if part is None:
                    continue
                lim = part["limits"]
                dts = [part["default"]["dt"]] + [v for v in (lim["dt_last_stable"],
                                                             lim["dt_first_stopped"]) if v]
                print(f"{name} (full size, watchdog only):", flush=True)
                report["full_size"] += full_size_check(name, list(dict.fromkeys(dts)), changes,
                                                       tmp, log=lambda s: print(s, flush=True))
    if "continuum" in parts:
        print("continuum:", flush=True)
        report["continuum"] = continuum_map(args.quick, log=lambda s: print(s, flush=True))
    report["total_wall_time"] = time.perf_counter() - t0
    return _publish(report, out)


def _nan(v):
    """JSON nulls back to NaN (write_json_atomic writes NaN as null)."""
    if isinstance(v, dict):
        return {k: _nan(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nan(x) for x in v]
    return math.nan if v is None else v


def _publish(report, out):
    from dem.atomic import write_atomic
    from runs.stages import write_json_atomic

    report = _nan(report)
    report["summary"] = _summary(report) if report["dem"] else ""
    lines = [f"Stability map ({'quick' if report['quick'] else 'full'}; departure Δ from the "
             f"converged value: '*' beyond {TOL:.0%} and {N_SIGMA:g}σ, '~' beyond {TOL:.0%} but "
             f"within {N_SIGMA:g}σ of the statistical error, '?' no value)", ""]
    for part in report["dem"]:
        lines += dem_lines(part) + [""]
    if report.get("full_size"):
        lines += full_size_lines(report["full_size"]) + [""]
    if "continuum" in report:
        lines += continuum_lines(report["continuum"])
    text = "\n".join(lines)
    print()
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    _plot(report, out / "stability.png")
    write_atomic(out / "stability.txt", lambda fh: fh.write(text + "\n"))
    if report["dem"]:
        write_atomic(out / "README-section.md", lambda fh: fh.write(readme_section(report)))
    write_json_atomic(out / RESULT, report)     # last: the result that --force guards
    print(f"\nwrote {out}/stability.{{json,txt,png}}, README-section.md in "
          f"{report['total_wall_time']:.0f} s")
    return 0
