"""``avalanche rheology``: the grains' μ(I), φ(I) and h_stop(θ) from a sweep of rough inclines.

Every (θ, H, seed) of the grid is a task of :mod:`runs.sweep` (stages
``"simulate"``: the incline scene with ``incline.angle_deg`` and
``incline.thickness_d`` changed) run on the pool or Dask
(:mod:`runs.executors`); each task then measures its run with
:class:`coarse_grain.rheology.InclineFlow` into ``flow.json`` beside it. A rerun
skips the tasks already done (their ``task.json`` and ``flow.json``).

The products, in DIR: ``rheology.json`` (every value ``{value, uncertainty,
unit}``, and ``method``), ``mu_I.png``, ``phi_I.png``, ``h_stop.png``,
``profiles.png``. Per grid point the seeds are combined: the mean, and as its
uncertainty the larger of the seed scatter's standard error and the mean
block uncertainty over √(seeds). Points whose flow never became steady (it
accelerated to ``incline.max_flow_time``) are kept in the table and left out
of the fits, and so are those whose kinetic energy drifted over the record by
more than ``MAX_RECORD_DRIFT`` of its mean (the drift adds to I's uncertainty).
θ_stop(H) is bracketed by the steepest angle at which every seed of a layer
of thickness H stopped and the gentlest steeper one at which every seed went
on flowing to the end of its record without decelerating by more than
``MAX_RECORD_DRIFT`` (the midpoint, half the gap as its uncertainty). After
the grid, the bracket of each thickness is refined in rounds
(:func:`stop_angles`): angles ``STOP_STEP`` apart fill a bracket, and a
thickness that stopped (or flowed) at every angle of the grid gets an angle
``STOP_EXTEND`` gentler (or steeper), at most ``STOP_ROUNDS`` rounds.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

from runs.stages import digest, write_json_atomic

#: the grids: angles (degrees) and thicknesses (d); full uses incline.toml, quick incline-small
GRIDS = {
    "full": dict(scene="incline", angles=(16.0, 18.0, 20.0, 22.0, 24.0, 26.0, 28.0, 30.0),
                 thicknesses=(4.0, 8.0, 12.0, 16.0, 24.0), seeds=2),
    "quick": dict(scene="incline-small", angles=(18.0, 20.0, 22.0, 23.0, 24.0),
                  thicknesses=(4.0, 6.0, 8.0), seeds=1),
}
#: θ_stop's refinement after the grid (degrees): the step that fills a bracket, the step
#: beyond the grid for a thickness without one, the angles allowed, and the rounds
STOP_STEP = {"full": 0.5, "quick": 1.0}
STOP_EXTEND = 2.0
STOP_RANGE = (10.0, 34.0)
STOP_ROUNDS = {"full": 3, "quick": 0}
FLOW_FILE = "flow.json"
#: a point enters the fits when its kinetic energy's trend over the whole record changes it
#: by less than this fraction of its mean: the mean speed then changes by less than about a
#: quarter over the record, an acceleration of 1-2 % of g·sin θ for these flows, so that
#: μ = tan θ holds to that; I's record mean then differs from its values along the record
#: by up to a quarter of the drift, added to its uncertainty (:func:`_drift_error`)
MAX_RECORD_DRIFT = 0.5
#: what ``--publish`` copies
PRODUCTS = ("rheology.json", "*.png")

#: Published laws of 2D frictional disks, to set beside ours (docs/rheology.md). da Cruz et
#: al. define I = γ̇·√(m/P) with m the grain's mass and P the 2D pressure (their eq. 16,
#: S = μ*_min·P + b·√(m·P)·γ̇); ours is γ̇·d/√(P/ρ_g) with ρ_g the mass per disk area, so
#: that m = ρ_g·π·d²/4 and their I = √(π/4)·ours: their b and a, per their I, are
#: √(π/4)·b and √(π/4)·a per ours (``per_our_I``).
PUBLISHED_2D = (
    dict(source="da Cruz, Emam, Prochnow, Roux & Chevoir, Phys. Rev. E 72, 021309 (2005), "
                "eq. 14 (arXiv:cond-mat/0503682)",
         conditions="plane shear of 2D disks under an imposed pressure, no gravity; any "
                    "inter-particle friction μ_p ≠ 0 (0.4 in most runs); μ* saturates for "
                    "I ≥ 0.2",
         fit="mu_linear_dense", parameters=dict(mu_min=0.22, b=1.0), per_our_I=("b",)),
    dict(source="da Cruz et al. 2005, eq. 13 and sec. V (ibid.)",
         conditions="the same flows at μ_p = 0.4 (various restitutions and stiffnesses); "
                    "a = 0.38 at μ_p = 0 and 0.37 at 0.8; thin layers: φ_max = 0.78",
         fit="phi_I_dense", parameters=dict(phi_max=0.81, a=0.31), per_our_I=("a",)),
)
#: the dense range of the linear laws of 2D disks (da Cruz et al. 2005, sec. VIII:
#: 1e-2 <= I <= 0.2; μ* saturates above), fitted alone as the ``*_dense`` fits
DENSE_I_MAX = 0.2
#: their I over ours (:data:`PUBLISHED_2D`)
I_2D_FACTOR = math.sqrt(math.pi / 4.0)


def make_sweep(quick=False, seeds=None, out=Path("out/rheology"), angles=None, thicknesses=None):
    """The :class:`runs.sweep.Sweep` of the grid (checked as every sweep is); ``angles`` and
    ``thicknesses`` replace the grid's (a round of θ_stop's refinement)."""
    from runs import scene_path
    from runs.sweep import Sweep, check_sweep

    grid = GRIDS["quick" if quick else "full"]
    n = grid["seeds"] if seeds is None else int(seeds)
    sweep = Sweep(name="rheology-quick" if quick else "rheology", path=Path(out) / "sweep",
                  base=scene_path(grid["scene"]), stages="simulate", seeds=list(range(1, n + 1)),
                  fixed={}, grid={"incline.angle_deg": list(angles or grid["angles"]),
                                  "incline.thickness_d": list(thicknesses or grid["thicknesses"])},
                  collect={}, fit=None)
    check_sweep(sweep)
    return sweep


def measure_task(task):
    """Simulate one task (:func:`runs.sweep.run_task`) and measure its flow; returns flow.json's dict."""
    from coarse_grain import InclineFlow
    from runs.sweep import run_task

    out = Path(task.out)
    key = digest(dict(scene=task.scene_text, changes=task.changes, measure="incline-flow-4"))
    done = out / FLOW_FILE
    if done.exists():
        try:
            rec = json.loads(done.read_text())
        except (ValueError, UnicodeDecodeError):     # not this suite's record: measured again
            rec = None
        if isinstance(rec, dict) and rec.get("key") == key:
            return dict(rec, cached=True)
    t0 = time.perf_counter()
    run_task(task)
    t1 = time.perf_counter()
    flow = InclineFlow().compute(out / "dem" / "trajectory.h5")
    geo = flow.results["geometry"]
    rec = dict(key=key, task=task.name, changes=task.changes, summary=flow.summary(),
               d=float(geo["d"]), g=float(geo["g"]),
               profiles=flow_profiles(flow.results),
               seconds=dict(simulate=t1 - t0, measure=time.perf_counter() - t1))
    write_json_atomic(done, rec)
    return dict(rec, cached=False)


def flow_profiles(res):
    """The depth profiles (SI) of a flowing run, as lists (None for NaN)."""
    if res.get("stopped"):
        return None
    names = ("z", "phi", "phi_err", "v", "v_err", "gamma_dot", "gamma_dot_err", "P", "P_err",
             "P_exact", "tau", "tau_exact", "mu", "mu_err", "I", "I_err")
    return {n: [None if not math.isfinite(float(v)) else float(v) for v in res[n]]
            for n in names if n in res}


def run_rheology(out=None, *, quick=False, seeds=None, workers=2, scheduler=None,
                 progress=None):
    """Run the sweep, measure every run, fit the laws; write rheology.json and the figures."""
    import sys

    from runs.executors import failure_line, run_tasks, write_failure
    from runs.sweep import tasks_of

    out = Path(out) if out is not None else Path("out") / ("rheology-quick" if quick else "rheology")
    level = "quick" if quick else "full"
    sweep = make_sweep(quick, seeds, out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    records, failures, n_tasks = [], {}, 0
    show = sys.stderr.isatty() if progress is None else progress

    def run(tasks, desc, refinement=False):
        nonlocal n_tasks
        n_tasks += len(tasks)
        for t, record, exc in run_tasks(measure_task, tasks, workers=workers,
                                        scheduler=scheduler, desc=desc, unit="run",
                                        progress=show):
            if exc is None:
                records.append(dict(record, refinement=refinement))
            else:  # reported by name; the others are kept
                failures[t.name] = failure_line(exc)
                write_failure(t.out, exc)

    run(tasks_of(sweep, out / "runs"), sweep.name)
    # θ_stop's refinement: rounds of angles inside (or beyond) each thickness's bracket
    refined = {}
    for k in range(STOP_ROUNDS[level]):
        new = stop_angles(points(records), STOP_STEP[level])
        if not new:
            break
        tasks = [t for H, angles in new.items()
                 for t in tasks_of(make_sweep(quick, seeds, out, angles=angles, thicknesses=[H]),
                                   out / "runs")]
        for H, angles in new.items():
            refined.setdefault(H, []).extend(angles)
        run(tasks, f"{sweep.name} θ_stop round {k + 1}", refinement=True)
    records.sort(key=lambda r: (r["changes"]["incline.thickness_d"],
                                r["changes"]["incline.angle_deg"], r["changes"].get("scene.seed", 0)))
    result = analyse(records)
    result["method"].update(sweep=sweep.name, base_scene=sweep.base.stem, seeds=sweep.seeds,
                            angles_deg=sweep.grid["incline.angle_deg"],
                            thicknesses_d=sweep.grid["incline.thickness_d"],
                            stop_refinement=dict(
                                step_deg=STOP_STEP[level], extend_deg=STOP_EXTEND,
                                rounds=STOP_ROUNDS[level],
                                angles_added_deg={f"{H:g}": a for H, a in sorted(refined.items())}),
                            wall_time_s=time.perf_counter() - t0, workers=workers,
                            runs=n_tasks,
                            runs_computed=sum(not r.get("cached", False) for r in records))
    result["failures"] = failures
    write_json_atomic(out / "rheology.json", result)
    figures(result, records, out)
    return result


def _v(value, unc, unit):
    ok = value is not None and math.isfinite(value)
    return dict(value=float(value) if ok else None,
                uncertainty=float(unc) if ok and unc is not None and math.isfinite(unc) else None,
                unit=unit)


def _combine(vals, errs):
    """Mean over seeds; uncertainty: the larger of the seed standard error and the mean block one."""
    import numpy as np

    v = np.array([x for x in vals if x is not None], dtype=float)
    e = np.array([x for x in errs if x is not None], dtype=float)
    if len(v) == 0:
        return math.nan, math.nan
    seed = float(np.std(v, ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0
    block = float(np.mean(e) / math.sqrt(len(v))) if len(e) else math.nan
    return float(v.mean()), max(seed, block)


def points(records):
    """One row per (θ, H): the seeds combined."""
    rows = {}
    for r in records:
        c = r["changes"]
        rows.setdefault((c["incline.angle_deg"], c["incline.thickness_d"]), []).append(r)
    out = []
    for (theta, H), recs in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        sums = [r["summary"] for r in recs]
        row = dict(theta_deg=theta, thickness_d=H, seeds=len(sums),
                   refinement=all(r.get("refinement", False) for r in recs),
                   stopped=sum(bool(s["stopped"]) for s in sums),
                   steady=sum(bool(s["steady"]) and _flat(s) for s in sums),
                   flowing=sum(_flowing(s) for s in sums),
                   ke_drift_record=[s.get("ke_drift_record", {}).get("value") for s in sums])
        flowing = [dict(s, I_bulk=_drift_error(s)) if "I_bulk" in s else s
                   for s in sums if not s["stopped"]]
        for k in ("I_bulk", "mu_bulk", "phi_bulk", "h_d", "v_surface", "P_ratio_bulk",
                  "tau_ratio_bulk", "seam_dv_relative", "seam_dphi", "seam_P_ratio",
                  "bagnold_rms_relative", "linear_rms_relative", "v_base_relative"):
            have = [s[k] for s in flowing if k in s and s[k]["value"] is not None]
            if have:
                m, e = _combine([h["value"] for h in have], [h["uncertainty"] for h in have])
                row[k] = _v(m, e, have[0]["unit"])
        out.append(row)
    return out


def _drift_error(summary):
    """The inertial number's uncertainty with the record's drift: I·|drift|/4 in quadrature."""
    I = summary["I_bulk"]
    drift = summary.get("ke_drift_record", {}).get("value") or 0.0
    e = math.hypot(I["uncertainty"] or 0.0, 0.25 * abs(drift) * I["value"])
    return dict(I, uncertainty=e)


def _flat(summary):
    drift = summary.get("ke_drift_record", {}).get("value")
    return drift is not None and abs(drift) <= MAX_RECORD_DRIFT


def _flowing(summary):
    """The layer still flows at the end of its record and did not slow down over it by more
    than ``MAX_RECORD_DRIFT`` of its kinetic energy (steady or accelerating): it has not
    stopped and is not stopping."""
    drift = summary.get("ke_drift_record", {}).get("value")
    return not summary["stopped"] and drift is not None and drift >= -MAX_RECORD_DRIFT


def _bracket(at):
    """(steepest angle where every seed stopped, gentlest steeper one where every seed flowed),
    either None, of one thickness's rows ``at``."""
    stop = [r["theta_deg"] for r in at if r["stopped"] == r["seeds"]]
    lo = max(stop) if stop else None
    above = [r["theta_deg"] for r in at if r["flowing"] == r["seeds"]
             and (lo is None or r["theta_deg"] > lo)]
    return lo, (min(above) if above else None)


def theta_stop(rows):
    """θ_stop(H) brackets: [(H, θ_stop, half gap, angles that flowed below)].

    At each thickness, the steepest angle where every seed stopped and the gentlest
    steeper one where every seed flowed to the end of its record without slowing down
    (:func:`_flowing`; a flow still decelerating is neither); flows at gentler angles
    than the bracket (a non-monotonic θ_stop(H): thin layers sliding on the base) are
    listed.
    """
    out = []
    for H in sorted({r["thickness_d"] for r in rows}):
        at = [r for r in rows if r["thickness_d"] == H]
        lo, hi = _bracket(at)
        if lo is not None and hi is not None:
            below = sorted(r["theta_deg"] for r in at
                           if r["flowing"] == r["seeds"] and r["theta_deg"] < lo)
            out.append((H, 0.5 * (lo + hi), 0.5 * (hi - lo), below))
    return out


def stop_angles(rows, step, extend=STOP_EXTEND, limits=STOP_RANGE):
    """The angles of the next round of θ_stop's refinement: {H: [θ, ...]} (degrees).

    A thickness with a bracket wider than ``step`` gets the angles ``step`` apart inside
    it that it has not run; one that stopped at no angle gets an angle ``extend`` below
    its gentlest, one that flowed at no angle above its steepest stop an angle ``extend``
    above that, within ``limits``. An empty dict: nothing left to refine.
    """
    out = {}
    for H in sorted({r["thickness_d"] for r in rows}):
        at = [r for r in rows if r["thickness_d"] == H]
        have = {round(r["theta_deg"], 6) for r in at}
        lo, hi = _bracket(at)
        if lo is None:
            new = [min(have) - extend]
        elif hi is None:
            new = [max(have) + extend]
        else:
            n = int(round((hi - lo) / step))
            new = [lo + k * step for k in range(1, n)]
        new = [round(a, 6) for a in new
               if limits[0] <= a <= limits[1] and round(a, 6) not in have]
        if new:
            out[H] = new
    return out


def analyse(records):
    """The fits and checks of rheology.json from the tasks' flow.json records."""
    import numpy as np

    from coarse_grain import CoarseGrainError
    from coarse_grain import (fit_h_stop, fit_h_stop_thick, fit_linear_mu, fit_mu_I,
                                       fit_phi_I)

    rows = points(records)
    # the fits: the grid's steady points (the refinement's, near θ_stop, only bracket it)
    use = [r for r in rows if r["stopped"] == 0 and r["steady"] == r["seeds"] and "I_bulk" in r
           and not r["refinement"]]
    fits = {}

    def record(name, fn, units, *args):
        try:
            p, chi2 = fn(*args)
        except CoarseGrainError as exc:
            fits[name] = dict(error=str(exc))
            return
        values = {k: _v(v, e, units[k]) for k, (v, e) in p.items()}
        if getattr(p, "not_constrained", None):     # not a law: kept out of the laws
            fits[name] = not_constrained_entry(values, p.not_constrained, chi2, len(args[0]))
            return
        fits[name] = dict(values, chi2_reduced=chi2, points=len(args[0]))

    thin = min((r["thickness_d"] for r in use), default=None)
    thick = [r for r in use if r["thickness_d"] > thin]
    # every steady point, the thicker layers only (the thinnest slide on the base), and those
    # of the dense range I <= DENSE_I_MAX where the published laws of 2D disks hold
    for suffix, sel in (("", use), ("_thick", thick),
                        ("_dense", [r for r in thick if r["I_bulk"]["value"] <= DENSE_I_MAX])):
        I = np.array([r["I_bulk"]["value"] for r in sel])
        I_e = np.array([r["I_bulk"]["uncertainty"] or 0.0 for r in sel])
        mu = np.tan(np.radians([r["theta_deg"] for r in sel]))
        phi = np.array([r["phi_bulk"]["value"] for r in sel])
        phi_e = np.array([r["phi_bulk"]["uncertainty"] or 0.0 for r in sel])
        if suffix != "_dense":      # the dense range is the linear laws' (μ(I) bends above it)
            record("mu_I" + suffix, fit_mu_I, dict(mu_s="1", mu_2="1", I_0="1"), I, mu, I_e)
        record("mu_linear" + suffix, fit_linear_mu, dict(mu_min="1", b="1"), I, mu, I_e)
        record("phi_I" + suffix, fit_phi_I, dict(phi_max="1", a="1"), I, phi, phi_e)
    stops = theta_stop(rows)
    if stops:
        H, th, e = (np.array(v, dtype=float) for v in list(zip(*stops))[:3])
        record("h_stop", fit_h_stop, dict(theta_1="rad", theta_2="rad", ell="d"), H,
               np.radians(th), np.radians(e))
        record("h_stop_thick", fit_h_stop_thick, dict(theta_1="rad", A="d"), H,
               np.radians(th), np.radians(e))
        for name, keys in (("h_stop", ("theta_1", "theta_2")), ("h_stop_thick", ("theta_1",))):
            if "theta_1" in fits[name]:
                for k in keys:
                    v = fits[name][k]
                    fits[name][k + "_deg"] = _v(math.degrees(v["value"]),
                                                math.degrees(v["uncertainty"] or math.nan), "deg")
    fits["theta_stop"] = [dict(thickness_d=h, theta_stop=_v(t, e, "deg"), flowed_below_deg=below)
                          for h, t, e, below in stops]

    def mean_of(key):
        vals = [r[key]["value"] for r in use if key in r and r[key]["value"] is not None]
        if not vals:
            return _v(math.nan, None, "1")
        return _v(float(np.mean(vals)), float(np.std(vals, ddof=1) / math.sqrt(len(vals)))
                  if len(vals) > 1 else None, "1")

    checks = dict(
        mu_fields_over_tan_theta=_v(*_ratio([r for r in use if "mu_bulk" in r]), "1"),
        P_over_exact=mean_of("P_ratio_bulk"), tau_over_exact=mean_of("tau_ratio_bulk"),
        seam_dv_relative=mean_of("seam_dv_relative"), seam_dphi=mean_of("seam_dphi"),
        seam_P_ratio=mean_of("seam_P_ratio"),
        bagnold_rms_relative=mean_of("bagnold_rms_relative"),
        linear_rms_relative=mean_of("linear_rms_relative"),
        v_base_relative=mean_of("v_base_relative"))
    method = dict(
        measure="coarse_grain.rheology.InclineFlow: Gaussian kernel w = 0.5 d on a 0.25 d grid, "
                "4 time blocks, columns more than 5 d from the seam; bulk = 0.25-0.75 h",
        mu="tan θ (exact for a steady uniform flow); I = γ̇ d / sqrt(P/ρ_g), P = -σ_zz, averaged "
           "over the bulk",
        fits="scipy.optimize.least_squares, errors in I by effective variance, covariance "
             "(JᵀJ)⁻¹·max(1, χ²_red)",
        h_stop="θ_stop(H) bracketed by the steepest angle where every seed stopped and the "
               "gentlest steeper one where every seed flowed to the end of its record without "
               f"its kinetic energy falling by more than {MAX_RECORD_DRIFT} of its mean; the "
               "brackets refined after the grid (stop_refinement)",
        steady=f"steady_reached by the scene and |kinetic energy trend over the record| <= "
               f"{MAX_RECORD_DRIFT} of its mean; I's uncertainty includes I·|trend|/4",
        points_used_in_fits=len(use),
        thick="fits named *_thick leave out the thinnest layers (H > the smallest H of the "
              "steady points)",
        dense=f"fits named *_dense: the thick layers' points with I <= {DENSE_I_MAX} (the "
              "range of da Cruz et al. 2005's linear laws)")
    return dict(method=method, points=rows, fits=fits, checks=checks)


def not_constrained_entry(values, reasons, chi2, points):
    """rheology.json's entry of a fit its data do not constrain
    (:func:`coarse_grain.rheology.not_constrained`): an ``error`` line saying so, its
    numbers under ``estimate`` only, so that no reader takes them for the law (a reader
    of ``fits.NAME.mu_s`` finds none: the μ(I) model refuses the file, the figures draw
    no curve)."""
    why = "; ".join(f"{k} = {_fmt_estimate(values[k])}: {r}" for k, r in reasons.items())
    return dict(error=f"not constrained by its points ({why})", constrained=False,
                not_constrained=dict(reasons), estimate=values, chi2_reduced=chi2,
                points=points)


def _fmt_estimate(v):
    unc = v["uncertainty"]
    return f"{v['value']:.3g} ± {unc:.2g}" if unc is not None else f"{v['value']:.3g}"


def law_inertial_number(mu, mu_s, mu_2, I_0):
    """I at which μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I) equals ``mu``; 0 at or below μ_s, None
    at or above μ_2 (no steady flow)."""
    if mu <= mu_s:
        return 0.0
    if mu >= mu_2:
        return None
    return I_0 * (mu - mu_s) / (mu_2 - mu)


def law_gamma0(theta_deg, R_d, fit, phi):
    """Γ0·√(d/g) of a linear-profile layer of thickness R (d) on slope θ whose depth-averaged
    I = 2·Γ0·d/√(φ·g·cos θ·R) (:func:`runs.validate.report.layer_inertial_number`) is the
    one at which the law ``fit`` (μ_s, μ_2, I_0 entries) gives μ = tan θ; None without one."""
    th = math.radians(theta_deg)
    I = law_inertial_number(math.tan(th), *(fit[k]["value"] for k in ("mu_s", "mu_2", "I_0")))
    if I is None:
        return None
    return 0.5 * I * math.sqrt(phi * math.cos(th) * R_d)


def _ratio(rows):
    """Mean of μ_fields/tan θ over the points and its standard error."""
    import numpy as np

    if not rows:
        return math.nan, None
    r = np.array([row["mu_bulk"]["value"] / math.tan(math.radians(row["theta_deg"]))
                  for row in rows])
    return float(r.mean()), (float(r.std(ddof=1) / math.sqrt(len(r))) if len(r) > 1 else None)


# ------------------------------------------------------------------------------ figures


def figures(result, records, out):
    """mu_I.png, phi_I.png, h_stop.png and profiles.png into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from coarse_grain import mu_I, tan_theta_stop
    from runs.figures import save_figure_atomic

    rows = [r for r in result["points"] if r["stopped"] == 0 and "I_bulk" in r]
    fits = result["fits"]
    for name, ykey, label in (("mu_I", None, "μ = tan θ"), ("phi_I", "phi_bulk", "φ (bulk)")):
        fig, ax = plt.subplots(figsize=(5.5, 4))
        for H in sorted({r["thickness_d"] for r in rows}):
            at = [r for r in rows if r["thickness_d"] == H]
            x = [r["I_bulk"]["value"] for r in at]
            xe = [r["I_bulk"]["uncertainty"] or 0.0 for r in at]
            y = [math.tan(math.radians(r["theta_deg"])) if ykey is None else r[ykey]["value"]
                 for r in at]
            ye = None if ykey is None else [r[ykey]["uncertainty"] or 0.0 for r in at]
            mk = "o" if all(r["steady"] == r["seeds"] for r in at) else "s"
            ax.errorbar(x, y, xerr=xe, yerr=ye, fmt=mk, label=f"H = {H:g} d", capsize=2)
        xs = np.linspace(1e-3, max([r["I_bulk"]["value"] for r in rows] + [0.1]) * 1.2, 200)
        if name == "mu_I":
            f = fits.get("mu_I", {})
            if "mu_s" in f:
                ax.plot(xs, mu_I(xs, f["mu_s"]["value"], f["mu_2"]["value"], f["I_0"]["value"]),
                        "k-", label=f"μ_s + (μ_2 − μ_s)/(1 + I_0/I): μ_s = {f['mu_s']['value']:.3f}")
            f = fits.get("mu_I_thick", {})
            if "mu_s" in f:
                ax.plot(xs, mu_I(xs, f["mu_s"]["value"], f["mu_2"]["value"], f["I_0"]["value"]),
                        "k:", label=f"the same, thick layers only: μ_s = {f['mu_s']['value']:.3f}")
            f = fits.get("mu_linear", {})
            if "mu_min" in f:
                ax.plot(xs, f["mu_min"]["value"] + f["b"]["value"] * xs, "k--",
                        label=f"μ_min + b I: b = {f['b']['value']:.2f}")
        else:
            f = fits.get("phi_I", {})
            if "phi_max" in f:
                ax.plot(xs, f["phi_max"]["value"] - f["a"]["value"] * xs, "k-",
                        label=f"φ_max − a I: φ_max = {f['phi_max']['value']:.3f}")
        ax.set_xlabel("inertial number I (bulk)")
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
        fig.tight_layout()
        save_figure_atomic(fig, out / f"{name}.png")
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for r in result["points"]:
        ax.plot(r["thickness_d"], r["theta_deg"], "x" if r["stopped"] else "o",
                color="C3" if r["stopped"] else "C0")
    st = fits.get("theta_stop", [])
    if st:
        ax.errorbar([s["thickness_d"] for s in st], [s["theta_stop"]["value"] for s in st],
                    yerr=[s["theta_stop"]["uncertainty"] for s in st], fmt="k_", capsize=3,
                    label="θ_stop(H) bracket")
    f = fits.get("h_stop", {})
    if "theta_1" in f:
        hs = np.linspace(0.5, max(r["thickness_d"] for r in result["points"]) * 1.2, 200)
        t = tan_theta_stop(hs, math.tan(f["theta_1"]["value"]), math.tan(f["theta_2"]["value"]),
                           f["ell"]["value"])
        ax.plot(hs, np.degrees(np.arctan(t)), "k-", label="Pouliquen's law")
    ax.set_xlabel("layer thickness H (d)")
    ax.set_ylabel("θ (deg): o flows, x stops")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, out / "h_stop.png")
    plt.close(fig)

    fig, axes = plt.subplots(1, 4, figsize=(13, 4), sharey=True)
    for rec in records:
        p = rec.get("profiles")
        if not p or not rec["summary"].get("steady"):
            continue
        g = rec["changes"]
        d = rec["d"]
        z = np.array(p["z"], dtype=float) / d
        V = math.sqrt(rec["g"] * d)
        lab = f"{g['incline.angle_deg']:g}°, H={g['incline.thickness_d']:g}"
        axes[0].plot(np.array(p["phi"], dtype=float), z, label=lab)
        axes[1].plot(np.array(p["v"], dtype=float) / V, z)
        if "P" in p:
            P = np.array(p["P"], dtype=float)
            Pe = np.array(p["P_exact"], dtype=float)
            line, = axes[2].plot(P / P.max(), z)
            axes[2].plot(Pe / P.max(), z, ":", color=line.get_color())
            axes[3].plot(np.array(p["I"], dtype=float), z)
    axes[0].set_xlabel("φ")
    axes[1].set_xlabel("v / sqrt(g d)")
    axes[2].set_xlabel("P (—) and g cos θ ∫ρ dz (⋯), scaled")
    axes[3].set_xlabel("I")
    axes[3].set_xlim(0, 1)
    axes[0].set_ylabel("z / d")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    save_figure_atomic(fig, out / "profiles.png")
    plt.close(fig)

