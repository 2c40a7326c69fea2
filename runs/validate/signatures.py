"""The review's signature predictions held against the grains (``avalanche signatures``).

Each signature is one figure: the DEM's points of a bundled sweep (mean ± standard
deviation over its seeds at each grid value; the sweep's rows, ``docs/sweeps/NAME``)
and every model's curve at the same grid values, from the parameters that
``avalanche validate`` fitted to the grains (its ``validation.json`` and
``calibrations/SOURCE.json``; sources drum and heap). The models' curves are their
exact steady or similarity solutions (:mod:`continuum.analytic`, through
:func:`continuum.build_case`), so no solver runs:

- ``front-speed`` (avalanche-length): the uphill front of an avalanche on a slope
  θ0 (the DEM's own angle after the tilt, mean over seeds) relaxing to θ_n runs at
  v_up·δθ/(tan θ0 − tan θ_n), v_up = g/(Γ0·cos²θ_dyn) (the small-slope v_up itself);
  BCRE cannot start from a layer at rest (R = 0 stays 0).
- ``avalanche-rmax`` (avalanche-length): the largest R, v_up·δθ·L/(v_up + v_d) for
  saturated BCRE (∝ L) and (g/Γ²)·[√(1 + 2Γ²δθL/g) − 1] for Saint-Venant (√L at
  large L), on the DEM's effective length L_eff.
- ``heap-flux``: the steady layer 𝓡 = R·cos θ_n of a heap fed at Q, Q/v_d (the
  BCREs) or √(2Q/Γ) (Saint-Venant, modified BCRE).
- ``drum-speed-rmax``, ``drum-speed-bend`` (drum-speed), ``drum-size-rmax``,
  ``drum-size-bend`` (drum-size): the steady drum's largest 𝓡 on the chord and the
  bend dθ/dX of its static interface, ω/v_up for every model but BCRE (whose steady
  h has no closed form; its steady R = ω(L² − X²)/(2·v_d) is the flux's), with L and
  ω of each grid point's scene.
- ``drum-speed-gamma0`` (drum-speed), ``drum-size-gamma0``, ``drum-size-theta``
  (drum-size): the drum's own calibration against its speed and its diameter, beside the values the drum and the heap of the validation give
  (horizontal bands: mean ± standard error over seeds).

The exponent b of y ∝ x^b is fitted (log-log least squares) to the DEM's seeds and to
each model's curve over the same grid values, with the DEM's standard error, so the
figure and ``signatures.json`` say which model's scaling the grains follow.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from runs.validate.common import ValidationError, model_names, seed_agreement, sources_of
from runs.validate.report import model_color, model_label

#: the calibration sources drawn (the joint one lies between them)
SIG_SOURCES = ("drum", "heap")


@dataclasses.dataclass(frozen=True)
class Signature:
    name: str
    sweep: str
    x: str            # the swept key
    y: str            # the DEM's column
    label: str        # y axis
    title: str
    predict: str      # name of the model function below, or "bands"
    scale: str = ""   # "gd": the DEM column in m/s, drawn in √(g·d)


SIGNATURES = (
    Signature("front-speed", "avalanche-length", "avalanche.length_d", "front_speed_dem",
              "uphill front speed / √(g d)", "the avalanche's uphill front", "front_speed",
              scale="gd"),
    Signature("avalanche-rmax", "avalanche-length", "avalanche.length_d", "R_max_d",
              "largest R / d", "the avalanche's largest R against L", "avalanche_rmax"),
    Signature("heap-flux", "heap-flux", "heap.flux", "R_perp_mean_d",
              r"mean $\mathcal{R}$ on 0.2-0.8 L / d", "the heap's layer against its flux Q", "heap_layer"),
    Signature("drum-speed-rmax", "drum-speed", "drum.froude", "R_perp_max_d",
              r"largest $\mathcal{R}$ / d", "the drum's layer against its speed", "drum_rmax"),
    Signature("drum-speed-bend", "drum-speed", "drum.froude", "bend_dem",
              "bend dθ/dX (rad/m)", "the drum's interface bend against its speed", "drum_bend"),
    Signature("drum-speed-gamma0", "drum-speed", "drum.froude", "gamma0_dimensionless",
              "Γ0 √(d/g)", "the drum's Γ0 against its speed", "bands"),
    Signature("drum-size-rmax", "drum-size", "drum.diameter_d", "R_perp_max_d",
              r"largest $\mathcal{R}$ / d", "the drum's layer against its size (same Fr)", "drum_rmax"),
    Signature("drum-size-bend", "drum-size", "drum.diameter_d", "bend_dem",
              "bend dθ/dX (rad/m)", "the drum's interface bend against its size", "drum_bend"),
    Signature("drum-size-gamma0", "drum-size", "drum.diameter_d", "gamma0_dimensionless",
              "Γ0 √(d/g)", "the drum's Γ0 against its size (same Fr)", "bands"),
    Signature("drum-size-theta", "drum-size", "drum.diameter_d", "theta_dyn_deg",
              "θ_dyn (°)", "the drum's θ_dyn against its size (same Fr)", "bands"),
)


# ----------------------------------------------------------------------------- inputs
def load_sweep_rows(sweeps_dir, name):
    """The rows of ``sweeps_dir/name/results.json`` (ValidationError when absent)."""
    path = Path(sweeps_dir) / name / "results.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValidationError(f"{path}: no such file; run `avalanche sweep {name} "
                              f"--publish {Path(sweeps_dir) / name}` first") from None
    except (OSError, ValueError) as exc:
        raise ValidationError(f"{path}: cannot read ({exc})") from None
    rows = data.get("rows")
    if not isinstance(rows, list) or not rows:
        raise ValidationError(f"{path}: no finished task rows")
    return rows


def load_sources(validation_dir):
    """{source: (Parameters, the validation's parameter entries)} of a validation dir."""
    import continuum

    vdir = Path(validation_dir)
    try:
        result = json.loads((vdir / "validation.json").read_text())
    except FileNotFoundError:
        raise ValidationError(f"{vdir / 'validation.json'}: no such file; run "
                              "`avalanche validate` first") from None
    out = {}
    for src in SIG_SOURCES:
        cal = vdir / "calibrations" / f"{src}.json"
        if not cal.exists():
            raise ValidationError(f"{cal}: no such file (a validation run writes one per source)")
        out[src] = (continuum.load_calibration(cal), result["parameters"][src])
    return out


def dem_points(rows, x, y, factor=1.0):
    """Per grid value: (x, mean, seed s.d., n) of the column ``y`` (None and NaN left out)."""
    groups = {}
    for r in rows:
        v = r.get(y)
        if isinstance(v, (int, float)) and math.isfinite(v):
            groups.setdefault(float(r[x]), []).append(float(v) * factor)
    pts = []
    for xv in sorted(groups):
        a = np.array(groups[xv])
        p = dict(x=xv, mean=float(a.mean()), sd=float(a.std(ddof=1)) if a.size > 1
                 else None, n=int(a.size), values=a.tolist())
        p["measured"], p["measured_note"] = seed_agreement("value", p)
        pts.append(p)
    return pts


def power_exponent(xs, ys):
    """(b, standard error of b or None) of the log-log least-squares line; None if < 2 x."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = np.isfinite(xs) & np.isfinite(ys) & (xs > 0) & (ys > 0)
    if len(np.unique(xs[ok])) < 2:
        return None, None
    lx, ly = np.log(xs[ok]), np.log(ys[ok])
    if ok.sum() > 2:
        (b, _), cov = np.polyfit(lx, ly, 1, cov=True)
        return float(b), float(math.sqrt(cov[0, 0]))
    return float(np.polyfit(lx, ly, 1)[0]), None


# ----------------------------------------------------------------------------- models
def _scene_of(sweep_name, x, xv):
    """The scene of the sweep's grid point x = xv (its [set] and the swept value)."""
    from dem import load_scene
    from runs.sweep import _changes_to_tables, load_sweep

    sweep = load_sweep(Path(__file__).resolve().parents[1] / "sweeps" / f"{sweep_name}.toml")
    changes = dict(sweep.fixed)
    changes[x] = xv
    return load_scene(sweep.base).replace(**_changes_to_tables(changes))


def _calibrated(model, params):
    import continuum

    missing = [n for n in continuum.get_model(model).NEEDS if n in params.invented]
    return (f"{', '.join(missing)} not fitted from the grains" if missing else None)


def _avalanche_info(model, params, ctx):
    """The straight-slope avalanche's ``info`` at the DEM's θ0 and L_eff (front speed, R_max)."""
    import continuum

    m = continuum.get_model(model)
    if not m.STARTS_FROM_REST:
        raise _NoCurve(f"{m.label} cannot start from a layer at rest")
    dth = ctx["theta0_deg"] - math.degrees(params.theta_n)
    if dth <= 0:
        raise _NoCurve("θ0 below θ_n: nothing flows")
    return continuum.build_case("avalanche", params, model=model, n_cells=8, L=ctx["L_eff"],
                                dtheta_deg=dth).info


def front_speed(model, params, ctx):
    return _avalanche_info(model, params, ctx)["front_speed"] / math.sqrt(params.g * params.d)


def avalanche_rmax(model, params, ctx):
    return _avalanche_info(model, params, ctx)["R_max"] / params.d


def heap_layer(model, params, ctx):
    import continuum

    R = continuum.build_case("heap", params, model=model, n_cells=8, L=ctx["L"],
                             Q=ctx["Q"]).info["R_steady"]
    return R * math.cos(params.theta_n) / params.d


def _drum_steady(model, params, ctx, exact=False):
    """The model's steady drum (x, h, R); with ``exact``, _NoCurve unless its h is the exact
    steady state (not the start on the neutral slope of a model without one)."""
    import continuum

    try:
        case = continuum.build_case("drum", params, model=model, n_cells=200, L=ctx["L"],
                                    omega=ctx["omega"], start="steady")
    except continuum.ContinuumError as exc:
        raise _NoCurve(str(exc).splitlines()[0]) from None
    if exact and case.exact is None:
        raise _NoCurve(f"{continuum.get_model(model).label}'s steady drum has no closed form "
                       "for h (cases.drum starts it on the neutral slope)")
    return case.grid.x, case.initial.h, case.initial.R


def drum_rmax(model, params, ctx):
    x, _, R = _drum_steady(model, params, ctx)
    inside = np.abs(x) <= 0.8 * ctx["L"]
    return float(R[inside].max()) * math.cos(params.theta_n) / params.d


def drum_bend(model, params, ctx):
    from runs.compare.drum import linear_slope

    x, h, _ = _drum_steady(model, params, ctx, exact=True)
    inside = np.abs(x) <= 0.8 * ctx["L"]
    theta = np.arctan(np.gradient(h, x))
    return linear_slope(x[inside], theta[inside])


class _NoCurve(Exception):
    """A model that gives no value here, with the reason."""


PREDICT = {f.__name__: f for f in (front_speed, avalanche_rmax, heap_layer, drum_rmax, drum_bend)}


def _context(sig, xv, rows):
    """What a model needs at the grid point: the scene's geometry, the DEM's θ0 and L_eff."""
    from runs.kinds import continuum_geometry

    ctx = dict(continuum_geometry(_scene_of(sig.sweep, sig.x, xv)))
    at = [r for r in rows if float(r[sig.x]) == xv]
    for key in ("theta0_deg", "L_eff"):
        vals = [r[key] for r in at if isinstance(r.get(key), (int, float))]
        if vals:
            ctx[key] = float(np.mean(vals))
    return ctx


def signature(sig, rows, sources):
    """One signature's DEM points, the models' curves and the exponents (a dict)."""
    g_d = None
    factor = 1.0
    if sig.scale == "gd":
        p0 = next(iter(sources.values()))[0]
        g_d = math.sqrt(p0.g * p0.d)
        factor = 1.0 / g_d
    pts = dem_points(rows, sig.x, sig.y, factor)
    if not pts:
        raise ValidationError(f"signature {sig.name}: sweep {sig.sweep} has no {sig.y} values")
    # the exponent is fitted to the grid points whose seeds agree (a measurement,
    # runs.validate.common.seed_agreement); a signature with fewer than two is not measured
    kept = {p["x"] for p in pts if p["measured"] is not False}
    use = [r for r in rows if isinstance(r.get(sig.y), (int, float)) and float(r[sig.x]) in kept]
    b, b_err = power_exponent([r[sig.x] for r in use], [r[sig.y] for r in use])
    not_measured = [p["x"] for p in pts if p["measured"] is False]
    res = dict(name=sig.name, title=sig.title, sweep=sig.sweep, x=sig.x, y=sig.y,
               label=sig.label, dem=dict(points=pts, exponent=b, exponent_uncertainty=b_err,
                                         not_measured_at=not_measured,
                                         measured=len(kept) >= 2,
                                         seeds=sorted({r.get("scene.seed") for r in rows})),
               models={}, bands={})
    if sig.predict == "bands":
        key = "gamma0" if "gamma0" in sig.y else "theta_dyn"
        for src, (params, entries) in sources.items():
            e = entries[key]
            scale = math.sqrt(params.d / params.g) if key == "gamma0" else 1.0
            res["bands"][src] = dict(value=e["value"] * scale, uncertainty=e["uncertainty"] * scale,
                                     n=e["n"])
        return res
    fn = PREDICT[sig.predict]
    xs = [p["x"] for p in pts]
    ctxs = {xv: _context(sig, xv, rows) for xv in xs}
    for model in model_names():
        for src, (params, _) in sources.items():
            if src not in sources_of(model):   # a model of its own sources (μ(I): the incline)
                continue
            label = f"{model}/{src}"
            why = _calibrated(model, params)
            if why:
                res["models"][label] = dict(status="not calibrated", message=why)
                continue
            try:
                ys = [fn(model, params, ctxs[xv]) for xv in xs]
            except _NoCurve as exc:
                res["models"][label] = dict(status="no curve", message=str(exc))
                continue
            mb, _ = power_exponent(xs, ys)
            res["models"][label] = dict(status="ok", x=xs, y=[float(v) for v in ys], exponent=mb)
    return res


def source_scores(result):
    """{scene: {source: [observables within the DEM's scatter, cells scored]}} of a
    validation: predictions only (a source is not scored on its own scene's runs), every
    model counted, the scored cells only (a converged model on a measured observable)."""
    scores = {}
    for r in result["matrix"]:
        if r.get("within") is None or not r.get("prediction", True):
            continue
        cell = scores.setdefault(r["scene"], {}).setdefault(r["source"], [0, 0])
        cell[0] += bool(r["within"])
        cell[1] += 1
    return scores


def size_trend(res):
    """Whether the drum's calibration approaches the heap's as D grows: the DEM's
    power-law exponent in D and the diameter at which that law reaches the heap's value
    (None when it moves away from it or when there are fewer than 2 diameters)."""
    pts, heap = res["dem"]["points"], res["bands"].get("heap")
    if len(pts) < 2 or heap is None:
        return None
    x = np.array([p["x"] for p in pts])
    y = np.array([p["mean"] for p in pts])
    b, err = power_exponent(x, y)
    (slope, icpt) = np.polyfit(np.log(x), np.log(y), 1)
    gap_first, gap_last = y[0] - heap["value"], y[-1] - heap["value"]
    toward = abs(gap_last) < abs(gap_first)
    reach = (float(math.exp((math.log(heap["value"]) - icpt) / slope))
             if toward and slope != 0 and heap["value"] > 0 else None)
    return dict(exponent=b, exponent_uncertainty=err, first=dict(D=float(x[0]), value=float(y[0])),
                before_last=dict(D=float(x[-2]), value=float(y[-2])),
                last=dict(D=float(x[-1]), value=float(y[-1])), heap=heap["value"],
                toward_heap=bool(toward), reaches_heap_at_D=reach)


#: the sweeps on which the incline's law is read at each drum's own state
LAW_SWEEPS = (("drum-size", "drum.diameter_d"), ("drum-speed", "drum.froude"))


def law_at_the_sweeps(sweeps_dir, validation_dir):
    """The incline's μ(I) at every drum of the drum-size and drum-speed sweeps, under each
    reading of the layer's I (:func:`runs.validate.report.law_readings`), against the
    drum's own θ_dyn: {sweep: [{x, theta_dyn (mean, sd), readings: {name: angle}}]}, each
    the mean over the grid point's seeds. {} without the law or the sweeps."""
    import continuum

    from runs.kinds import continuum_geometry
    from runs.validate.report import law_readings

    law_file = Path(validation_dir) / "calibrations" / "rheology.json"
    if not law_file.is_file():
        return {}
    from runs.validate.common import RHEOLOGY_FIT

    law = continuum.load_rheology(law_file, fit=RHEOLOGY_FIT)
    lawv = {k: getattr(law, k) for k in ("mu_s", "mu_2", "I_0", "phi_max")}
    out = {}
    for name, x in LAW_SWEEPS:
        try:
            rows = load_sweep_rows(sweeps_dir, name)
        except ValidationError:
            continue
        pts = []
        for xv in sorted({float(r[x]) for r in rows}):
            scene = _scene_of(name, x, xv)
            geo = continuum_geometry(scene)
            d, g = scene.grains.diameter, scene.run.g
            per = []
            for r in rows:
                if float(r[x]) != xv or not all(isinstance(r.get(k), (int, float)) for k in
                                                ("gamma0_dimensionless", "theta_dyn_deg",
                                                 "R_perp_max_d")):
                    continue
                rd = law_readings(lawv, gamma0=r["gamma0_dimensionless"] / math.sqrt(d / g),
                                  theta=math.radians(r["theta_dyn_deg"]),
                                  R_perp=r["R_perp_max_d"] * d,
                                  q=0.5 * geo["omega"] * geo["L"] ** 2, d=d, g=g)
                per.append((r["theta_dyn_deg"], {k: v[2] for k, v in rd.items()}))
            if not per:
                continue
            th = np.array([p[0] for p in per])
            pts.append(dict(x=xv, theta_dyn=dict(mean=float(th.mean()), sd=float(th.std(ddof=1))
                                                 if th.size > 1 else None, n=int(th.size)),
                            readings={k: float(np.mean([p[1][k] for p in per]))
                                      for k in per[0][1]}))
        out[name] = dict(x=x, points=pts)
    return out


def _shown(path):
    """``path`` relative to the repository when inside it (no machine's path in a stored file)."""
    root = Path(__file__).resolve().parents[2]
    p = Path(path).resolve()
    return p.relative_to(root).as_posix() if p.is_relative_to(root) else str(path)


def run_signatures(out, *, sweeps_dir, validation_dir, names=None):
    """Every signature (or ``names``) into ``out``: signatures.json and one PNG each."""
    from runs.stages import write_json_atomic

    sources = load_sources(validation_dir)
    wanted = [s for s in SIGNATURES if names is None or s.name in names]
    unknown = set(names or ()) - {s.name for s in SIGNATURES}
    if unknown:
        raise ValidationError(f"unknown signature {sorted(unknown)[0]!r}; choose from "
                              f"{', '.join(s.name for s in SIGNATURES)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for sig in wanted:
        rows = load_sweep_rows(sweeps_dir, sig.sweep)
        # a sweep's run flagged not steady (an open pile still filling) is no point of it
        kept = [r for r in rows if r.get("steady", True) is True]
        res = signature(sig, kept, sources)
        res["left_out"] = [r.get("task") for r in rows if r not in kept]
        figure(res, out / f"{sig.name}.png")
        results.append(res)
    result = json.loads((Path(validation_dir) / "validation.json").read_text())
    trends = {r["name"]: size_trend(r) for r in results
              if r["name"] in ("drum-size-gamma0", "drum-size-theta")}
    summary = dict(sweeps=_shown(sweeps_dir), validation=_shown(validation_dir),
                   source_scores=source_scores(result), size_trends=trends,
                   law_readings=law_at_the_sweeps(sweeps_dir, validation_dir),
                   sources={s: {k: sources[s][1][k]["value"] for k in ("gamma0", "theta_dyn",
                                                                      "v_d", "gamma")}
                            for s in sources},
                   signatures=results)
    write_json_atomic(out / "signatures.json", summary)
    return summary


def curve_groups(models):
    """[(source, [models], curve)]: the models whose curves coincide (to 1e-9) drawn once.

    Several do by construction: modified BCRE and Saint-Venant share the quadratic
    flux and Γ; every model's steady heap or drum with a linear flux is BCRE's and
    saturated BCRE's; the front speed is v_up's for all of them."""
    groups = []
    for label, m in models.items():
        if m["status"] != "ok":
            continue
        model, src = label.split("/")
        for s, members, ref in groups:
            if s == src and np.allclose(ref["y"], m["y"], rtol=1e-9, atol=0.0):
                members.append(model)
                break
        else:
            groups.append((src, [model], m))
    return groups


# ----------------------------------------------------------------------------- figures
_STYLES = {"drum": "-", "heap": "--"}
XLABELS = {"avalanche.length_d": "L / d (avalanche.length_d)",
           "heap.flux": "Q / (d √(g d)) (heap.flux)",
           "drum.froude": "Fr = ω² (D/2) / g (drum.froude)",
           "drum.diameter_d": "D / d (drum.diameter_d)"}


def _fmt_b(b, err=None):
    if b is None:
        return "–"
    return f"{b:.2f} ± {err:.2f}" if err is not None else f"{b:.2f}"


def figure(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    pts = res["dem"]["points"]
    x = np.array([p["x"] for p in pts])
    y = np.array([p["mean"] for p in pts])
    e = np.array([p["sd"] if p["sd"] is not None else 0.0 for p in pts])
    ax.errorbar(x, y, yerr=e, fmt="ko", capsize=3, zorder=5,
                label=f"DEM (seeds {', '.join(map(str, res['dem']['seeds']))}; "
                      f"b = {_fmt_b(res['dem']['exponent'], res['dem']['exponent_uncertainty'])})")
    for src, band in res["bands"].items():
        ax.axhspan(band["value"] - band["uncertainty"], band["value"] + band["uncertainty"],
                   color="tab:blue" if src == "drum" else "tab:red", alpha=0.25,
                   label=f"validation's {'40 d drum' if src == 'drum' else 'full heap'}: "
                         f"{band['value']:.3g} ± {band['uncertainty']:.2g}")
    for src, members, m in curve_groups(res["models"]):
        name = " ≡ ".join(model_label(k) for k in members)
        ax.plot(m["x"], m["y"], _STYLES[src], color=model_color(members[0]),
                label=f"{name} ({src}): b = {_fmt_b(m['exponent'])}")
    ax.set_xscale("log")        # every grid is geometric
    if res["models"]:            # power laws: straight lines
        ax.set_yscale("log")
    ax.set_xlabel(XLABELS.get(res["x"], res["x"]))
    ax.set_ylabel(res["label"])
    ax.set_title(res["title"], fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)
