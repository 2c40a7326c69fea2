"""``avalanche locality``: where the grains of the drum and the heap leave the incline's local law.

Each (scene, seed) is a task on the pool or Dask (:mod:`runs.executors`): the bundled
scene at that seed with its contacts recorded (``run.stresses = true``, so freezing and
sleeping off), through the grains' stages of :func:`runs.pipeline.grain_stages`
(simulate, coarse-grain, calibrate; cached, so a rerun into the same DIR redoes only
what had not finished), then measured by :class:`coarse_grain.locality.Locality` against
the incline's law μ(I) (``rheology.json``'s ``mu_I_thick`` fit, the one the μ(I) model
takes). A heap's pile is built once per seed in ``DIR/grains/piles``.

Per scene the seeds are combined node by node along the normal: the mean, and as its
uncertainty the larger of the seed scatter's standard error and the mean block error
over √(seeds) (as :mod:`runs.rheology` combines its seeds). Units: Z and lengths in d,
speeds in √(g d), shear rates in √(g/d), stresses in ρ_g·g·d.

The products, in DIR: ``locality.json`` and ``locality.png``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

from runs.kinds import kind_of
from runs.stages import write_json_atomic

#: the scenes measured (full) and with --quick
SCENES = {"full": ("drum", "heap", "avalanche"),
          "quick": ("drum-small", "heap-small", "avalanche-small")}
SEEDS = {"full": 2, "quick": 1}
#: the incline's thick layers added to the rheology's runs to separate the thresholds'
#: forms (the non-local μ_s + (πA/2h)² and Pouliquen's tan θ_1 + A/h differ by 0.5° at
#: 48 d with the stored fits): every (H, θ) × seeds a run of :mod:`runs.rheology`'s sweep
#: (the incline scene, cached in DIR/incline); none with --quick
STOP_SWEEP = {"full": dict(thicknesses=(32.0, 48.0),
                           angles=(14.0, 14.5, 15.0, 15.5, 16.0, 16.5, 17.0, 17.5), seeds=2),
              "quick": None}
#: what ``--publish`` copies
PRODUCTS = ("locality.json", "*.png")
#: the quantities kept per node, and their unit's scale from SI (d, g, ρ_g)
SCALES = {"speed": lambda d, g, r: math.sqrt(g * d), "shear_rate": lambda d, g, r: math.sqrt(g / d),
          "P": lambda d, g, r: r * g * d, "tau": lambda d, g, r: r * g * d,
          "mu": lambda d, g, r: 1.0, "I": lambda d, g, r: 1.0, "phi": lambda d, g, r: 1.0}
UNITS = {"Z": "d", "speed": "sqrt(g d)", "shear_rate": "sqrt(g/d)", "P": "rho_g g d",
         "tau": "rho_g g d", "mu": "1", "I": "1", "phi": "1", "delta_mu": "1"}


@dataclasses.dataclass(frozen=True)
class LocalityTask:
    """One DEM run of the measurement: a bundled scene at a seed, into ``out``."""

    scene: str
    seed: int
    out: str
    law: tuple      # (mu_s, mu_2, I_0)

    @property
    def name(self):
        return f"{self.scene} seed {self.seed}"


def stress_scene(name, seed):
    """The bundled scene ``name`` at ``seed`` with its contacts recorded (and, where the
    kind has them, freezing and sleeping off: a frozen grain carries no contact impulse)."""
    from dem import load_scene, unused_table
    from runs import scene_path

    scene = load_scene(scene_path(name))
    skips = ({} if unused_table("skips", scene.scene.kind)
             else {"skips": {"freeze": False, "sleep": False}})
    return scene.replace(scene={"seed": seed}, run={"stresses": True}, **skips)


def _clean(a):
    """An array as a flat list under the suite's JSON rule (:func:`dem.json_ready`: NaN and
    ±inf as None), so that a record reads the same in memory and from locality.json."""
    import numpy as np

    from dem import json_ready

    return json_ready(np.asarray(a, float).ravel())


def measure_task(task: LocalityTask) -> dict:
    """Run (or skip, when cached) the grains' stages of ``task``; return its profiles
    (JSON-able, in the units of :data:`UNITS`). Runs in a worker process."""
    import numpy as np

    from coarse_grain import read_fields
    from coarse_grain import Locality, flowing_blocks
    from runs.pipeline import grain_stages

    scene = stress_scene(task.scene, task.seed)
    out = Path(task.out)
    stages = grain_stages(scene, out, piles=out.parents[1] / "piles")
    ran = [stage.execute()[0] for stage in stages]
    fields = read_fields(out / "cg")
    law = dict(zip(("mu_s", "mu_2", "I_0"), task.law))
    # a transient (the avalanche) is measured over its flowing blocks only
    blocks = flowing_blocks(fields) if kind_of(scene).transient else None
    loc = Locality(law=law).compute(fields, blocks=blocks)
    r = loc.results
    d, g, rho = r["d"], float(fields.geometry["g"]), r["rho_g"]
    prof = r["profiles"]
    rec = {"scene": task.scene, "seed": task.seed, "kind": scene.scene.kind,
           "dem_ran": bool(ran[0]), "summary": loc.summary(),
           "Z": _clean(np.round(r["Z"] / d, 9)), "Z_surface": float(r["Z_surface_avg"] / d),
           "phi_bulk": float(r["phi_bulk"]), "theta_deg": math.degrees(r["theta"])}
    for q, scale in SCALES.items():
        k = scale(d, g, rho)
        rec[q] = _clean(prof[q + "_avg"] / k)
        rec[q + "_err"] = _clean(prof[q + "_avg_err"] / k)
    rec["delta_mu"] = _clean(r["delta_mu"])
    rec["delta_mu_err"] = _clean(r["delta_mu_err"])
    return rec


def combine(records):
    """One scene's seeds node by node: {quantity: mean, quantity_err: error} on the Z the
    seeds share, with the creep lengths and θ combined the same way."""
    import numpy as np

    n = min(len(r["Z"]) for r in records)
    out = {"seeds": [r["seed"] for r in records], "kind": records[0]["kind"],
           "Z": records[0]["Z"][:n]}

    def arr(key):
        return np.array([[np.nan if v is None else v for v in r[key][:n]] for r in records])

    for q in list(SCALES) + ["delta_mu"]:
        m, e = _seed_mean(arr(q), arr(q + "_err"))
        out[q], out[q + "_err"] = _clean(m), _clean(e)
    for key, get in (("creep_length", lambda r: r["summary"]["creep_length_d"]),
                     ("theta_deg", lambda r: {"value": r["theta_deg"], "uncertainty": None}),
                     ("Z_surface", lambda r: {"value": r["Z_surface"], "uncertainty": None})):
        # θ and Z_s have no block error here: their error is the seeds' (none with one seed)
        v = np.array([[get(r)["value"]] for r in records], float)
        e = np.array([[np.nan if get(r)["uncertainty"] is None else get(r)["uncertainty"]]
                      for r in records], float)
        m, err = _seed_mean(v, e)
        out[key] = {"value": _clean(m)[0], "uncertainty": _clean(err)[0],
                    "per_seed": _clean(v[:, 0])}
    out["creep_length"]["unit"] = "d"
    return out


def _seed_mean(v, e):
    """Mean over seeds (axis 0) and the larger of the seeds' standard error and the mean
    error over √(seeds) (one seed: its own error)."""
    import warnings

    import numpy as np

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m = np.nanmean(v, axis=0)
        k = np.sum(np.isfinite(v), axis=0)
        within = np.nanmean(e, axis=0) / np.sqrt(np.maximum(k, 1))
        if v.shape[0] > 1:
            between = np.nanstd(v, axis=0, ddof=1) / np.sqrt(np.maximum(k, 1))
            err = np.where(k >= 2, np.fmax(between, within), within)
        else:
            err = e[0]
    return m, err


def leaves_the_law(scene, n_sigma=2.0, dense=0.5):
    """Where one scene's combined profile departs from the law, over the dense nodes
    (φ ≥ ``dense`` × φ_bulk, so the dilute top is out): the Z range (d) of the nodes whose
    |Δμ| exceeds ``n_sigma`` errors, in the layer (Z > 0) and in the bed (Z ≤ 0), and
    Δμ's extremes there."""
    import numpy as np

    Z = np.array(scene["Z"], float)
    dmu = np.array([np.nan if v is None else v for v in scene["delta_mu"]], float)
    err = np.array([np.nan if v is None else v for v in scene["delta_mu_err"]], float)
    phi = np.array([np.nan if v is None else v for v in scene["phi"]], float)
    ok = np.isfinite(dmu) & np.isfinite(phi) & (phi >= dense * np.nanmax(phi))
    out = {}
    for part, sel in (("layer", ok & (Z > 0)), ("bed", ok & (Z <= 0))):
        off = sel & (np.abs(dmu) > n_sigma * np.nan_to_num(err, nan=np.inf))
        out[part] = {"nodes": int(sel.sum()), "off_law": int(off.sum()),
                     "delta_mu_min": _clean([np.min(dmu[sel])])[0] if sel.any() else None,
                     "delta_mu_max": _clean([np.max(dmu[sel])])[0] if sel.any() else None,
                     "Z_off_law_d": ([float(Z[off].min()), float(Z[off].max())] if off.any()
                                     else None)}
    return out


def stop_tasks(level, out):
    """The incline runs of :data:`STOP_SWEEP` (``runs.sweep`` tasks under ``out``)."""
    from runs.rheology import make_sweep
    from runs.sweep import tasks_of

    spec = STOP_SWEEP[level]
    if spec is None:
        return []
    sweep = make_sweep(False, spec["seeds"], Path(out), angles=spec["angles"],
                       thicknesses=spec["thicknesses"])
    return tasks_of(sweep, Path(out) / "runs")


def run_task(task):
    """One task of the pool: a scene's locality run or an incline run (its flow.json)."""
    if isinstance(task, LocalityTask):
        return measure_task(task)
    from runs.rheology import measure_task as incline_task

    return incline_task(task)


def incline_thresholds(rheology, extra_points=()):
    """The stopping thresholds fitted to every incline run's outcome (stopped or flowing;
    :func:`coarse_grain.rheology.fit_stop_outcomes`) of the layers thicker than the
    thinnest (the rheology's "thick" rule): the non-local fluidity's μ_s + (πA/2h)² with
    μ_s free, with μ_s the dense linear law's μ_min (the fluidity's local part is
    μ = μ_s + b·I) and with μ_s the μ(I) fit's; and the thick limit of Pouliquen's law.
    {name: {parameters: {name: {value, uncertainty}}, log_likelihood, aic, runs,
    not_constrained}}."""
    import numpy as np

    from coarse_grain import CoarseGrainError
    from coarse_grain import fit_stop_outcomes

    pts = [p for p in list(rheology.get("points", [])) + list(extra_points)
           if "stopped" in p and "seeds" in p]
    if not pts:
        return {}
    thin = min(p["thickness_d"] for p in pts)
    pts = [p for p in pts if p["thickness_d"] > thin]
    h = np.array([p["thickness_d"] for p in pts], float)
    th = np.radians([p["theta_deg"] for p in pts])
    k = np.array([p["stopped"] for p in pts], float)
    n = np.array([p["seeds"] for p in pts], float)
    fits = rheology.get("fits", {})
    cases = {"nonlocal": ("nonlocal", None)}
    for name, fit, key in (("nonlocal_mu_s_dense_linear", "mu_linear_dense", "mu_min"),
                           ("nonlocal_mu_s_mu_I", "mu_I_thick", "mu_s")):
        if fits.get(fit, {}).get(key, {}).get("value") is not None:
            cases[name] = ("nonlocal", float(fits[fit][key]["value"]))
    cases["pouliquen_thick"] = ("pouliquen_thick", None)
    out = {}
    for name, (law, mu_s) in cases.items():
        try:
            f, info = fit_stop_outcomes(h, th, k, n, law=law, mu_s=mu_s)
        except CoarseGrainError as exc:  # too few thicknesses: reported, not raised
            out[name] = {"error": str(exc)}
            continue
        out[name] = {"law": law, "mu_s_given": mu_s,
                     "parameters": {p: {"value": v, "uncertainty": e if np.isfinite(e) else None}
                                    for p, (v, e) in f.items()},
                     "not_constrained": f.not_constrained, **info,
                     "thicknesses_d": sorted(set(h.tolist()))}
    return out


def fluidity_parameters(rheology, thresholds):
    """The non-local fluidity's parameters from the incline alone: μ_s and b of the dense
    linear law μ = μ_s + b·I (its local part; ``mu_linear_dense``), A of the stopping
    threshold fitted with that μ_s (``nonlocal_mu_s_dense_linear``); None when missing."""
    lin = rheology.get("fits", {}).get("mu_linear_dense", {})
    th = thresholds.get("nonlocal_mu_s_dense_linear", {})
    if "mu_min" not in lin or "parameters" not in th:
        return None
    A = th["parameters"]["A"]
    return {"mu_s": lin["mu_min"]["value"], "mu_s_err": lin["mu_min"]["uncertainty"],
            "b": lin["b"]["value"], "b_err": lin["b"]["uncertainty"],
            "A": A["value"], "A_err": A["uncertainty"],
            "source": "mu_s, b: rheology.json mu_linear_dense; A: the stopping threshold "
                      "mu_s + (pi A/2h)^2 fitted to the incline's stop/flow outcomes with "
                      "that mu_s"}


def predict_profile(scene, params, dense=0.5):
    """The fluidity model's I(Z) under one scene's measured stresses, and the local law's.

    The column: the dense nodes (φ ≥ ``dense`` × the profile's largest, P > 0) from the
    deepest to the surface, each node a cell of the steady column of
    :func:`continuum.steady_fluidity` (g = 0 below the deepest, ∂g/∂Z = 0 above the top)
    with the measured μ(Z) and P(Z); I = μ·g·d/√(P/ρ_g). The local law (A = 0):
    I = (μ − μ_s)/b where μ > μ_s, else 0. Returns {Z, I_nonlocal, I_local, I_measured,
    and the median log10 ratio of each prediction to the measurement in the layer and the
    bed (nodes where both are > 0)} or None (fewer than 3 nodes)."""
    import numpy as np

    from continuum import steady_fluidity

    Z, mu, P, I, phi = (np.array([np.nan if v is None else v for v in scene[k]], float)
                        for k in ("Z", "mu", "P", "I", "phi"))
    ok = np.isfinite(mu) & np.isfinite(P) & (P > 0) & np.isfinite(phi) & \
        (phi >= dense * np.nanmax(phi))
    idx = np.nonzero(ok)[0]
    if idx.size < 3:
        return None
    lo, hi = idx[0], idx[-1]
    sel = np.arange(lo, hi + 1)
    if not ok[sel].all():      # a gap: fill μ and P linearly (a node lost to noise)
        good = ok[sel]
        for arr in (mu, P):
            arr[sel] = np.interp(Z[sel], Z[sel][good], arr[sel][good])
    dz = Z[1] - Z[0]
    H = dz * sel.size
    # units of d, ρ_g and g: P in ρ_g·g·d, so g comes out in √(g/d) and I = μ·g/√P
    g, info = steady_fluidity(mu[sel], P[sel], H, mu_s=params["mu_s"], b=params["b"],
                              A=params["A"], d=1.0, rho_g=1.0)
    I_nl = mu[sel] * g / np.sqrt(P[sel])
    I_loc = np.where(mu[sel] > params["mu_s"], (mu[sel] - params["mu_s"]) / params["b"], 0.0)
    I_m = I[sel]
    out = {"Z": Z[sel].tolist(), "I_nonlocal": _clean(I_nl), "I_local": _clean(I_loc),
           "I_measured": _clean(I_m), "converged": bool(info["converged"])}
    for part, mask in (("layer", Z[sel] > 0), ("bed", Z[sel] <= 0)):
        for name, pred in (("nonlocal", I_nl), ("local", I_loc)):
            both = mask & (pred > 0) & (I_m > 0)
            out[f"log10_ratio_{name}_{part}"] = (
                float(np.median(np.log10(pred[both] / I_m[both]))) if both.any() else None)
            out[f"zero_{name}_{part}"] = int(np.sum(mask & (pred <= 0) & (I_m > 0)))
        out[f"nodes_{part}"] = int(np.sum(mask & (I_m > 0)))
    return out


def run_locality(out=None, *, quick=False, seeds=None, workers=2, scheduler=None, progress=None,
                 rheology=None):
    """Run every (scene, seed), measure it, combine the seeds; write locality.json and
    locality.png into ``out`` (default out/locality, out/locality-quick)."""
    import sys

    from continuum import DEFAULT_RHEOLOGY, get_rheology
    from runs.executors import failure_line, run_tasks, write_failure

    level = "quick" if quick else "full"
    out = Path(out) if out is not None else Path("out") / ("locality-quick" if quick else "locality")
    n_seeds = SEEDS[level] if seeds is None else int(seeds)
    rheology = Path(rheology) if rheology is not None else Path(DEFAULT_RHEOLOGY)
    r = get_rheology(rheology, "mu_I_thick")      # a clear error for a file that is not one
    law = (float(r.mu_s), float(r.mu_2), float(r.I_0))
    rheology_data = json.loads(rheology.read_text())
    out.mkdir(parents=True, exist_ok=True)
    show = sys.stderr.isatty() if progress is None else progress
    t0 = time.perf_counter()
    tasks = [LocalityTask(s, k, str(out / "grains" / s / f"seed-{k}"), law)
             for s in SCENES[level] for k in range(1, n_seeds + 1)]
    incline = stop_tasks(level, out / "incline")
    records, stops, failures = [], [], {}
    # the incline's runs first: the heaps' long builds then fill the pool's end
    for t, rec, exc in run_tasks(run_task, incline + tasks, workers=workers,
                                 scheduler=scheduler, desc="locality", unit="run",
                                 progress=show):
        if exc is not None:
            failures[t.name] = failure_line(exc)
            write_failure(t.out, exc)
        elif isinstance(t, LocalityTask):
            records.append(rec)
        else:
            stops.append(rec)
    from runs.rheology import points as incline_points

    extra = incline_points(stops) if stops else []
    thresholds = incline_thresholds(rheology_data, extra)
    fluidity = fluidity_parameters(rheology_data, thresholds)
    # the records in the order of the tasks, not of their completion (a product that does
    # not depend on the pool's timing)
    order = {(t.scene, t.seed): k for k, t in enumerate(tasks)}
    records.sort(key=lambda r: order[(r["scene"], r["seed"])])
    scenes = {}
    for s in SCENES[level]:
        got = sorted((r for r in records if r["scene"] == s), key=lambda r: r["seed"])
        if got:
            scenes[s] = combine(got)
            scenes[s]["leaves_the_law"] = leaves_the_law(scenes[s])
            if fluidity is not None:
                scenes[s]["fluidity"] = predict_profile(scenes[s], fluidity)
    result = {"method": {
        "command": "avalanche locality" + (" --quick" if quick else ""),
        "measure": "coarse_grain.locality.Locality: profiles along the normals of the fitted "
                   "interface at the calibration's 5 positions, averaged over them, per time "
                   "block; Z = 0 on the interface, Z < 0 the static bed",
        "law": {"fit": "mu_I_thick", "file": rheology.name,
                **dict(zip(("mu_s", "mu_2", "I_0"), law))},
        "combination": "per node: mean over seeds; error the larger of the seeds' standard "
                       "error and the mean block error over sqrt(seeds)",
        "leaves_the_law": "the nodes whose phi is at least half the profile's largest and whose "
                          "|delta_mu| exceeds 2 errors",
        "units": UNITS, "seeds": n_seeds, "workers": workers,
        "incline_runs_added": {"spec": STOP_SWEEP[level], "runs": len(stops),
                               "points": [{k: p[k] for k in ("thickness_d", "theta_deg", "seeds",
                                                             "stopped")} for p in extra]},
        "wall_time_s": time.perf_counter() - t0,
        "runs_computed": sum(r["dem_ran"] for r in records)},
        "scenes": scenes, "incline_thresholds": thresholds, "fluidity_parameters": fluidity,
        "runs": records,
        "failures": failures}
    write_json_atomic(out / "locality.json", result)
    if scenes:
        figure(result, out / "locality.png", rheology)
    return result


def figure(result, path, rheology):
    """locality.png: (a) μ against I, each scene's nodes beside the incline's points and
    law; (b) Δμ = μ − μ_law(I) against Z; (c) the speed against Z (log), with the creep
    length's slope."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from coarse_grain import mu_law
    from runs.figures import save_figure_atomic

    law = {k: result["method"]["law"][k] for k in ("mu_s", "mu_2", "I_0")}
    data = json.loads(Path(rheology).read_text())
    fig, axes = plt.subplots(2, 2, figsize=(13, 9.5))
    axes = axes.ravel()
    ax = axes[0]
    pts = [p for p in data["points"] if p.get("stopped") == 0 and "I_bulk" in p]
    ax.errorbar([p["I_bulk"]["value"] for p in pts],
                [math.tan(math.radians(p["theta_deg"])) for p in pts],
                xerr=[p["I_bulk"]["uncertainty"] or 0 for p in pts], fmt="o", color="0.6",
                ms=4, capsize=2, label="incline, steady layers (μ = tan θ)")
    Is = np.logspace(-4, 0.3, 200)
    ax.plot(Is, mu_law(Is, **law), "k-", label="incline's law (mu_I_thick)")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    def col(key, sc):
        return np.array([np.nan if v is None else v for v in sc[key]], float)

    for k, (name, sc) in enumerate(result["scenes"].items()):
        c = colors[k % len(colors)]
        Z, mu, I, phi = col("Z", sc), col("mu", sc), col("I", sc), col("phi", sc)
        dense = np.isfinite(phi) & (phi >= 0.5 * np.nanmax(phi)) & (I > 0)
        lay, bed = dense & (Z > 0), dense & (Z <= 0)
        ax.plot(I[lay], mu[lay], "-", color=c, marker="o", ms=4, label=f"{name}: layer (Z > 0)")
        ax.plot(I[bed], mu[bed], ":", color=c, marker="o", mfc="none", ms=4,
                label=f"{name}: bed (Z ≤ 0)")
        axes[1].errorbar(Z[dense], col("delta_mu", sc)[dense], yerr=col("delta_mu_err", sc)[dense],
                         fmt="o-", ms=3, color=c, capsize=2, label=name)
        s, se = col("speed", sc), col("speed_err", sc)
        ok = np.isfinite(s) & (s > 0)
        axes[2].errorbar(Z[ok], s[ok], yerr=se[ok], fmt="o", ms=3, color=c, capsize=1,
                         label=f"{name}: ℓ_c = {_pm(sc['creep_length'])} d")
        lc = sc["creep_length"]["value"]
        if lc:
            zz = np.linspace(np.nanmin(Z[ok]), 0.0, 20)
            s0 = np.interp(0.0, Z[ok], s[ok])
            axes[2].plot(zz, s0 * np.exp(zz / lc), "--", color=c, lw=1)
        fl = sc.get("fluidity")
        if fl:
            zf = np.array(fl["Z"])
            for key, style, lab in (("I_measured", "o", "grains"), ("I_nonlocal", "-", "fluidity"),
                                    ("I_local", ":", "local law")):
                v = np.array([np.nan if x is None else x for x in fl[key]], float)
                v = np.where(v > 0, v, np.nan)
                axes[3].plot(zf, v, style, color=c, ms=3, lw=1.3, label=f"{name}: {lab}")
    ax.set_xscale("log")
    ax.set_xlim(1e-4, 2.0)
    ax.set_xlabel("I")
    ax.set_ylabel("μ = τ/P")
    ax.set_title("(a) the scenes' nodes on the incline's law")
    ax.legend(fontsize=7)
    ax = axes[1]
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axvspan(ax.get_xlim()[0], 0.0, color="0.92", zorder=0)
    ax.set_xlabel("Z (d), 0 at the interface, < 0 in the static bed")
    ax.set_ylabel("Δμ = μ − μ_law(I)")
    ax.set_title("(b) friction above the law, depth by depth")
    ax.legend(fontsize=8)
    ax = axes[2]
    ax.set_yscale("log")
    ax.set_xlabel("Z (d)")
    ax.set_ylabel("downhill speed (√(g d)) relative to the static phase")
    ax.set_title("(c) the creep tail, s ∝ exp(Z/ℓ_c)")
    ax.legend(fontsize=8)
    ax = axes[3]
    ax.set_yscale("log")
    ax.set_xlabel("Z (d)")
    ax.set_ylabel("I")
    fp = result.get("fluidity_parameters")
    ax.set_title("(d) I under the measured stresses: non-local fluidity and local law"
                 + (f"\n(μ_s = {fp['mu_s']:.3f}, b = {fp['b']:.3f}, A = {fp['A']:.2f}, all from "
                    "the incline)" if fp else ""), fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)


def _pm(v):
    if v.get("value") is None:
        return "not measured"
    e = v.get("uncertainty")
    return f"{v['value']:.2f}" + (f" ± {e:.2f}" if e is not None else "")
