"""The models' side of the validation: parameters from the grains, predictions, verdicts."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from runs.validate.common import (DRUM_CELLS, HEAP_CELLS, HEAP_STEADY_TOL, OBSERVABLES, Z_WITHIN,
                                  drum_asymmetry, is_prediction, seed_agreement)
from runs.kinds import kind_of
from runs.validate.grains import _smooth, avalanche_observables

# --------------------------------------------------------------------------- parameters
def _stats(values):
    """mean, seed standard deviation (None for one value), n of the finite values."""
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if len(v) == 0:
        return dict(mean=None, sd=None, n=0)
    return dict(mean=float(v.mean()), sd=float(v.std(ddof=1)) if len(v) > 1 else None,
                n=int(len(v)))


def _parameter(values, fit_uncertainties, unit, origin):
    """One calibrated parameter over seeds: the mean, the seed scatter, the fits' own error.

    ``uncertainty`` (of the mean) is the standard error over seeds when there are two or
    more, else the fit's; ``fit_uncertainty`` the fits' mean uncertainty over √n.
    """
    st = _stats(values)
    fits = [u for u in fit_uncertainties if u is not None and np.isfinite(u)]
    fit = float(np.mean(fits)) / math.sqrt(len(fits)) if fits else None
    se = st["sd"] / math.sqrt(st["n"]) if st["sd"] is not None else fit
    return dict(value=st["mean"], uncertainty=se, seed_sd=st["sd"], fit_uncertainty=fit,
                n=st["n"], per_seed=[v for v in values], unit=unit, origin=origin)


def _combine(a, b, origin):
    """Inverse-variance weighted mean of two parameters (their uncertainties)."""
    if a["value"] is None or b["value"] is None or not a["uncertainty"] or not b["uncertainty"]:
        return dict(a, origin=origin)
    wa, wb = a["uncertainty"] ** -2, b["uncertainty"] ** -2
    return dict(value=(wa * a["value"] + wb * b["value"]) / (wa + wb),
                uncertainty=(wa + wb) ** -0.5, seed_sd=None, fit_uncertainty=None,
                n=a["n"] + b["n"], per_seed=None, unit=a["unit"], origin=origin)


def source_parameters(measures):
    """Γ0, θ_dyn and v_d of each calibration source (module doc), before γ."""
    out = {}
    for kind in ("drum", "heap"):
        ms = [m for m in measures if m["kind"] == kind]
        out[kind] = dict(
            gamma0=_parameter([m["gamma0"]["value"] for m in ms],
                              [m["gamma0"]["uncertainty"] for m in ms], "s-1",
                              f"{kind}: slope of the linear velocity profile of the layer"),
            theta_dyn=_parameter([m["theta_dyn"]["value"] for m in ms],
                                 [m["theta_dyn"]["uncertainty"] for m in ms], "deg",
                                 f"{kind}: slope of the static/rolling interface"),
            v_d=_parameter([m["v_d"]["value"] for m in ms], [m["v_d"]["uncertainty"] for m in ms],
                           "m s-1", f"{kind}: " + ("steady flux -omega (L^2 - X^2)/2 against R"
                                                   if kind == "drum" else
                                                   "rolling flux against R (q = -v_d R)")))
    out["joint"] = {k: _combine(out["drum"][k], out["heap"][k], "drum and heap, inverse-"
                                "variance weighted") for k in ("gamma0", "theta_dyn", "v_d")}
    return out


def fit_gamma_per_source(aval_dirs, params):
    """γ of BCRE from each avalanche's growing layer, with θ_n = θ_dyn of each source."""
    from coarse_grain import fit_directory

    for src, p in params.items():
        values, errs, fits = [], [], []
        for cg in aval_dirs:
            try:
                f = fit_directory(cg, "avalanche", theta_n=math.radians(p["theta_dyn"]["value"]))
            except Exception as exc:  # a fit that cannot be made is recorded, not fatal
                fits.append(dict(error=f"{type(exc).__name__}: {exc}"))
                values.append(None)
                errs.append(None)
                continue
            values.append(f["gamma"].value)
            errs.append(f["gamma"].uncertainty)
            fits.append(dict(residual_rms=f["gamma"].residual_rms, n=f["gamma"].n_points,
                             method=f["gamma"].method))
        p["gamma"] = _parameter(values, errs, "s-1", "avalanche: growth of the rolling layer, "
                                "E = gamma R (theta - theta_n), theta_n = this source's theta_dyn")
        p["gamma"]["fits"] = fits
        p["gamma"]["residual_rms_per_seed"] = [f.get("residual_rms") for f in fits]
    return params


def calibration_file(p, d, g):
    """``calibration.json`` content of one source (the section 4.1 relations exact)."""
    g0, th = p["gamma0"]["value"], p["theta_dyn"]["value"]
    G = g0 * math.cos(math.radians(th)) ** 2

    def e(v, u, unit):
        return dict(value=v, uncertainty=u, unit=unit)

    out = dict(gamma0=e(g0, p["gamma0"]["uncertainty"], "s-1"),
               gamma0_dimensionless=e(g0 * math.sqrt(d / g), None, "1"),
               theta_dyn=e(th, p["theta_dyn"]["uncertainty"], "deg"),
               mu_dyn=e(math.tan(math.radians(th)), None, "1"), Gamma=e(G, None, "s-1"),
               v_up=e(g / G, None, "m s-1"), theta_n=e(th, p["theta_dyn"]["uncertainty"], "deg"),
               d=e(d, None, "m"), g=e(g, None, "m s-2"))
    for key in ("v_d", "gamma"):
        if p.get(key, {}).get("value") is not None and p[key]["value"] > 0:
            out[key] = e(p[key]["value"], p[key]["uncertainty"], p[key]["unit"])
    out["method"] = dict(description="avalanche validate: every parameter fitted to the grains",
                         parameters={k: {kk: vv for kk, vv in v.items() if kk != "fits"}
                                     for k, v in p.items()})
    return out


# --------------------------------------------------------------------------- the models
@dataclasses.dataclass(frozen=True)
class ModelTask:
    """One model with one source's calibration on one scene, over its seeds' runs."""

    kind: str
    model: str
    source: str
    calibration: str
    measures: tuple          # JSON texts of the scene's seeds' measures
    rheology: str | None = None   # rheology.json of a model of the grains' law (d, g: the
    #                               calibration's)
    options: str = "{}"           # JSON: the source's options of the model's prepare

    @property
    def name(self):
        return f"{self.kind} {self.model} ({self.source})"


def _l1(f_dem, f_model, X):
    from runs.compare.common import _errors

    return _errors(np.asarray(f_dem), np.asarray(f_model), np.asarray(X))["l1_relative"]


def model_task(task: ModelTask) -> dict:
    """Solve ``task`` (in a worker); its model values per seed, or the reason it cannot."""
    import continuum
    from continuum import ContinuumError

    params = continuum.load_calibration(task.calibration)
    model = continuum.get_model(task.model)
    if task.rheology is not None:
        params = model.prepare(params, task.rheology, **json.loads(task.options))
    missing = [n for n in model.NEEDS if n in params.invented]
    if missing:  # never an invented default in the matrix
        return dict(status="not calibrated", message=f"{', '.join(missing)}: no positive value "
                    f"fitted from the grains (source {task.source})")
    ms = [json.loads(m) for m in task.measures]
    try:
        per_seed, convergence = kind_of(task.kind).predict(task.model, params, ms)
    except ContinuumError as exc:
        msg = str(exc).splitlines()[0]
        status = ("not steady" if "not steady" in msg else
                  "cannot flow" if "cannot start" in msg or "nothing rolls" in msg else "error")
        return dict(status=status, message=msg)
    if not convergence["reached"]:   # kept for the record, never scored
        return dict(status="not steady", per_seed=per_seed, convergence=convergence,
                    message=f"{convergence['criterion']}: {convergence['figure']:.3g} reached, "
                            f"tolerance {convergence['tolerance']:g}")
    return dict(status="ok", per_seed=per_seed, convergence=convergence)


def convergence_record(info):
    """What a steady model run reached: ``info["steady"]`` of a continuum result as the
    cell's ``convergence`` (criterion, figure reached, tolerance, reached, t)."""
    st = info.get("steady") or {}
    figure = st.get("figure", st.get("residual"))
    return dict(reached=bool(st.get("reached")), criterion=st.get("criterion",
                st.get("definition", "steady residual")), figure=figure,
                tolerance=st.get("tolerance", st.get("tol")), t=st.get("t"))


def predict_drum(model, params, ms):
    import continuum

    m0 = ms[0]
    res = continuum.solve("drum", params, model=model, n_cells=DRUM_CELLS, L=m0["L"],
                          omega=m0["omega"])
    x, Rp = res.x, res.R[-1] * math.cos(continuum.get_model(model).theta_n(params))
    inside = np.abs(x) <= 0.8 * m0["L"]
    from runs.compare.drum import linear_slope, surface_curvature, surface_end_slopes

    bend = linear_slope(x[inside], res.theta[-1][inside])
    z_s = res.h[-1] + res.R[-1]
    curvature = surface_curvature(x[inside], z_s[inside])
    ends = surface_end_slopes(x, x, z_s, m0["L"])
    out = []
    for m in ms:
        X = np.asarray(m["X"])
        out.append({"R_perp_l1": _l1(m["R_perp"], np.interp(X, x, Rp), X),
                    "R_perp_max_d": float(Rp[inside].max()) / m["d"], "bend": bend,
                    "asymmetry": drum_asymmetry(x, Rp, m0["L"]),
                    "surface_curvature": curvature, **ends,
                    "profile": dict(x=x[inside].tolist(), R_perp=Rp[inside].tolist()),
                    "steady": res.info["steady"]["t"]})
    return out, convergence_record(res.info)


def predict_heap(model, params, ms):
    import continuum

    from runs.compare.heap import slope_deg

    m0 = ms[0]
    res = continuum.solve("heap", params, model=model, n_cells=HEAP_CELLS, L=m0["L"], Q=m0["Q"],
                          steady=True, steady_tol=HEAP_STEADY_TOL)
    x, h, R = res.x, res.h[-1], res.R[-1]
    inside = (x >= 0.2 * m0["L"]) & (x <= 0.8 * m0["L"])
    th = float(np.mean(res.theta[-1][inside]))
    # 𝓡 = R·cos θ with the layer's own bed angle (the DEM's 𝓡 is normal to its interface)
    Rp = float(np.mean(R[inside])) * math.cos(th)
    return [{"R_perp_mean_d": Rp / m["d"], "theta_deg": math.degrees(th),
             "surface_theta_deg": slope_deg(x[inside], (h + R)[inside])} for m in ms], \
        convergence_record(res.info)


def predict_avalanche(model, params, ms):
    from runs.compare.avalanche import solve_from_pile, space_time_errors

    out = []
    for m in ms:
        a = np.load(m["arrays"])
        res = solve_from_pile(a["x_all"], a["h0"], a["times"], params, m["L"], model=model)
        x, t, d, g = a["x"], a["times"], m["d"], m["g"]
        h = _smooth(np.array([np.interp(x, res.x, r) for r in res.h]), t, x, d, g)
        R = _smooth(np.array([np.interp(x, res.x, r) for r in res.R]), t, x, d, g)
        row = avalanche_observables(x, t, h, R, m["L"], m["theta0"], d, g)
        row["R_l1"] = space_time_errors(a["R"], R, x, t)["l1_relative"]
        row["h_l1"] = space_time_errors(a["h"], h, x, t)["l1_relative"]
        row["mass_error_d2"] = res.mass_error / d ** 2
        out.append(row)
    worst = max(abs(r["mass_error_d2"]) for r in out)
    # a transient from the DEM's frames: nothing to converge to; its budget is mass
    return out, dict(reached=True, criterion="transient at the DEM's frames; mass balance "
                     "error (d², worst seed)", figure=worst, tolerance=None, t=None)




# --------------------------------------------------------------------------- verdicts
def _pair_distance_drum(ms, key="R_perp_l1"):
    """Mean L1 relative distance between the seeds' 𝓡(X) (each pair both ways)."""
    out = []
    for j, a in enumerate(ms):
        for k, b in enumerate(ms):
            if j != k:
                X = np.asarray(a["X"])
                out.append(_l1(a["R_perp"], np.interp(X, b["X"], b["R_perp"]), X))
    return out


def _pair_distance_avalanche(ms, key):
    """The seeds' pair distances of the avalanche's R(x, t) or h(x, t) (``key`` R_l1, h_l1)."""
    field = key.split("_")[0]
    from runs.compare.avalanche import space_time_errors

    out = []
    arrays = [np.load(m["arrays"]) for m in ms]
    for j, a in enumerate(arrays):
        for k, b in enumerate(arrays):
            if j == k:
                continue
            n = min(len(a["times"]), len(b["times"]))
            x = a["x"][(a["x"] >= b["x"][0]) & (a["x"] <= b["x"][-1])]
            fa = np.array([np.interp(x, a["x"], r) for r in a[field][:n]])
            fb = np.array([np.interp(x, b["x"], r) for r in b[field][:n]])
            out.append(space_time_errors(fa, fb, x, a["times"][:n])["l1_relative"])
    return out


def dem_statistics(measures_by_kind):
    """The DEM's value of each observable over seeds, and its seed scatter."""
    out = {}
    for name, (kind, vkind, unit, desc) in OBSERVABLES.items():
        ms = measures_by_kind.get(kind)
        if not ms:
            continue
        key = name.split(".", 1)[1]
        if vkind == "profile":
            dist = kind_of(kind).profile_distance(ms, key)
            st = _stats(dist)
            out[name] = dict(kind=vkind, unit=unit, description=desc,
                             seed_distance=st["mean"], n_pairs=len(dist), n=len(ms))
        else:
            vals = [m.get(key) for m in ms]
            st = _stats(vals)
            out[name] = dict(kind=vkind, unit=unit, description=desc, mean=st["mean"],
                             sd=st["sd"], n=st["n"], per_seed=vals)
        measured, note = seed_agreement(vkind, out[name])
        out[name].update(measured=measured, measured_note=note)
    return out


def front_statistics(by_kind, cells):
    """The avalanche's fronts at every threshold (:data:`runs.compare.avalanche.FRONT_R_THRESHOLDS_D`):
    {"DEM" or "model/source": {threshold: {observable: mean, sd, n}}} over the seeds."""
    def stats(rows):
        out = {}
        for thr in (rows[0].get("fronts") or {}) if rows else ():
            out[thr] = {k: _stats([(r["fronts"][thr] or {}).get(k) for r in rows])
                        for k in ("onset_slowness", "stop_slowness", "stop_time_tau")}
        return out

    out = {"DEM": stats(by_kind.get("avalanche") or [])}
    for (kind, model, source), c in sorted(cells.items()):
        if kind_of(kind).transient and c.get("per_seed"):
            out[f"{model}/{source}"] = stats(c["per_seed"])
    return {k: v for k, v in out.items() if v}


def verdict(dem, model_values, lower=None):
    """:func:`_verdict`, unless the DEM's observable is not a measurement (its seeds do
    not agree, :func:`runs.validate.common.seed_agreement`): then nothing is scored.

    ``lower``: per seed, a lower bound of the model's value where it has none (a model
    layer still flowing at the DEM's last frame stops after it): with no value on any
    seed, z of the bounds' mean is a lower bound of the model's z, outside the scatter
    when it exceeds Z_WITHIN (``note`` "z >"), else not judged."""
    if dem.get("measured") is False:
        vals = [v for v in model_values if v is not None and np.isfinite(v)]
        return dict(value=float(np.mean(vals)) if vals else None, score=None, within=None,
                    note=dem["measured_note"])
    bounds = [b for b in (lower or []) if b is not None and np.isfinite(b)]
    if bounds and not any(v is not None and np.isfinite(v) for v in model_values) and \
            dem.get("kind") == "value" and dem.get("mean") is not None and dem.get("sd"):
        lo = float(np.mean(bounds))
        z = (lo - dem["mean"]) / dem["sd"]
        if z > Z_WITHIN:
            return dict(value=None, lower=lo, score=z, within=False, note="z >")
        return dict(value=None, lower=lo, score=None, within=None,
                    note=f"above {lo:.3g} (the record's end): not judged")
    return _verdict(dem, model_values)


def _verdict(dem, model_values):
    """The cell of one observable: the model's value and its distance to the grains.

    ``dem``: :func:`dem_statistics`' entry; ``model_values``: per seed. Returns the
    model's mean ``value``, the ``score`` (z or r, named by ``note``) and ``within``. A value: z, within
    when |z| <= Z_WITHIN; a profile: r = mean model distance / mean seed distance,
    within when r <= 1. None when it cannot be judged (one seed, a missing value).
    """
    vals = [v for v in model_values if v is not None and np.isfinite(v)]
    if not vals:
        return dict(value=None, score=None, within=None, note="no model value")
    mean = float(np.mean(vals))
    if dem["kind"] == "profile":
        ref = dem.get("seed_distance")
        if not ref:
            return dict(value=mean, score=None, within=None, note="one seed: no seed scatter")
        r = mean / ref
        return dict(value=mean, score=r, within=bool(r <= 1.0), note="r")
    if dem.get("mean") is None:
        return dict(value=mean, score=None, within=None, note="no DEM value")
    if not dem.get("sd"):
        return dict(value=mean, score=None, within=None, note="one seed: no seed scatter")
    z = (mean - dem["mean"]) / dem["sd"]
    return dict(value=mean, score=z, within=bool(abs(z) <= Z_WITHIN), note="z")


def build_matrix(dem, cells):
    """Rows of the matrix: one per (model, source, observable)."""
    rows = []
    for (kind, model, source), cell in sorted(cells.items()):
        for name, (k, vkind, unit, _) in OBSERVABLES.items():
            if k != kind or name not in dem:
                continue
            key = name.split(".", 1)[1]
            row = dict(model=model, source=source, scene=kind, observable=name, unit=unit,
                       status=cell["status"], prediction=is_prediction(model, source, kind),
                       measured=dem[name].get("measured"),
                       converged=(cell.get("convergence") or {}).get("reached"))
            if cell["status"] == "ok":
                row.update(verdict(dem[name], [s.get(key) for s in cell["per_seed"]],
                                   lower=[s.get(key + "_lower") for s in cell["per_seed"]]))
            else:   # not scored: a model that cannot do it, or one that did not converge
                vals = [s.get(key) for s in cell.get("per_seed") or []]
                vals = [v for v in vals if v is not None and np.isfinite(v)]
                row.update(value=float(np.mean(vals)) if vals else None, score=None,
                           within=None, note=cell.get("message"))
            rows.append(row)
    return rows


