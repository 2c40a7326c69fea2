"""DEM against continuum, the same case on both sides: error figures, a PNG and a table.

Each comparison reads the coarse-grained fields (``fields.h5``), the calibration
used by the continuum stage and the continuum solution (``solution.h5``), and
writes ``comparison.json`` (figures with units, the compared region and times),
``comparison.png`` and ``table.txt`` into the report directory.

Error figures, over the compared region only (stated in the file):

* L1 relative error of a thickness f: ∫|f_DEM − f_model| dX / ∫|f_model| dX;
* maximum relative error: max|f_DEM − f_model| / max|f_model|;
* angles: mean and maximum absolute difference (degrees).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from continuum.errors import ContinuumError
from runs.stages import write_json_atomic

#: fraction of the chord compared in the drum (the ends, against the wall, are left out:
#: there the flow turns into the bed and the depth-averaged model does not apply)
DRUM_REGION = 0.8


def _errors(f_dem, f_model, X):
    ok = np.isfinite(f_dem) & np.isfinite(f_model)
    if ok.sum() < 3:
        return dict(l1_relative=None, max_relative=None, points=int(ok.sum()))
    diff = np.abs(f_dem[ok] - f_model[ok])
    l1 = np.trapezoid(diff, X[ok]) / np.trapezoid(np.abs(f_model[ok]), X[ok])
    return dict(l1_relative=float(l1), max_relative=float(diff.max() / np.abs(f_model[ok]).max()),
                points=int(ok.sum()))


def _cal_value(cal, key):
    entry = cal.get(key) or {}
    return entry.get("value"), entry.get("uncertainty")


class NotSteadyError(ContinuumError):
    """A steady comparison was handed a model profile that is not a measured steady state."""


def model_steady_state(attrs, path):
    """The steady-state record of a continuum solution (its ``info["steady"]``).

    Raises :class:`NotSteadyError` when the solution was not run to a measured steady
    state (``continuum.runner.solve_steady``): a drum is compared only at its steady state.
    """
    try:
        steady = json.loads(attrs.get("info", "{}")).get("steady")
    except (TypeError, ValueError):
        steady = None
    if not steady or not steady.get("reached"):
        raise NotSteadyError(f"{path}: the model's profile is not a measured steady state; "
                             "solve the drum with steady=True (the default without t_end)")
    return {k: steady[k] for k in ("t", "tol", "window", "residual", "definition", "unit")}


def compare_drum(cg_dir, cont_dir, cal_file, out_dir, *, scene=None):
    """Drum: 𝓡(X) along the chord and θ(X) from DEM against the Saint-Venant steady state.

    X is the coordinate along the chord, from the drum's centre, uphill positive;
    the DEM's 𝓡 = R·cos θ is the time average over the recorded window; the
    model's 𝓡 = R·cos θ_dyn with its x read as X (R(x) = √(ω(L² − x²)/Γ) gives
    𝓡(X) = √(ω(L² − X²)/Γ0), DESIGN.md).
    """
    import h5netcdf

    from coarse_grain import read_fields

    fields = read_fields(cg_dir)
    cal = json.loads(Path(cal_file).read_text())
    theta_dyn_deg, _ = _cal_value(cal, "theta_dyn")
    theta_dyn = math.radians(theta_dyn_deg)
    geo = fields.geometry
    layer = fields.layer or {}
    x0 = geo.get("center_x", 0.0)
    X_dem = (fields.x - x0) / math.cos(theta_dyn)
    Rp_dem = np.asarray(layer["R_perp_mean"], dtype=float)
    th_raw = np.asarray(layer["theta_mean"], dtype=float)
    # The local slope of a measured interface is the derivative of a noisy curve;
    # the bend is a smooth function of X (linear in the model), so θ_DEM(X) is
    # taken from a quadratic fit of the interface height z_i(x) over the region.
    z_i = np.asarray(layer["z_i_mean"], dtype=float)
    Rp_frames = layer.get("R_perp")
    Rp_band = np.full((2,) + Rp_dem.shape, np.nan)
    if Rp_frames is not None and len(Rp_frames) > 1:
        import warnings

        with warnings.catch_warnings():  # all-NaN columns beyond the pile
            warnings.simplefilter("ignore", RuntimeWarning)
            Rp_band = np.nanpercentile(Rp_frames, [16, 84], axis=0)

    with h5netcdf.File(Path(cont_dir) / "solution.h5", "r") as f:
        x_c = f.variables["x"][...]
        R_c = f.variables["R"][...][-1]
        th_c = f.variables["theta"][...][-1]
        t_c = f.variables["t"][...][-1]
        steady = model_steady_state(f.attrs, Path(cont_dir) / "solution.h5")
    L = float(x_c[-1] - x_c[0] + (x_c[1] - x_c[0])) / 2
    Rp_c = R_c * math.cos(theta_dyn)

    region = DRUM_REGION * L
    sel = np.abs(X_dem) <= region
    fit = sel & np.isfinite(z_i)
    th_dem = np.full_like(z_i, np.nan)
    if fit.sum() > 5:
        c2, c1, _ = np.polyfit(fields.x[fit] - x0, z_i[fit], 2)
        th_dem[sel] = np.arctan(c1 + 2 * c2 * (fields.x[sel] - x0))
    Rp_model = np.interp(X_dem[sel], x_c, Rp_c)
    th_model = np.interp(X_dem[sel], x_c, th_c)
    err_R = _errors(Rp_dem[sel], Rp_model, X_dem[sel])
    dth = np.degrees(th_dem[sel] - th_model)
    okt = np.isfinite(dth)
    err_theta = dict(mean_abs_deg=float(np.mean(np.abs(dth[okt]))) if okt.any() else None,
                     max_abs_deg=float(np.max(np.abs(dth[okt]))) if okt.any() else None)

    def bend(X, th):
        ok = np.isfinite(th)
        return float(np.polyfit(X[ok], th[ok], 1)[0]) if ok.sum() > 3 else None

    v_up, _ = _cal_value(cal, "v_up")
    omega = geo.get("omega")
    gamma0, gamma0_err = _cal_value(cal, "gamma0")
    Rmax_dem = float(np.nanmax(Rp_dem[sel])) if np.isfinite(Rp_dem[sel]).any() else None
    Rmax_model = float(np.nanmax(Rp_c))
    result = dict(
        case="drum",
        model="saint_venant",
        region=dict(X_min=-region, X_max=region, unit="m",
                    description=f"|X| <= {DRUM_REGION:g} L along the chord, L = {L:.4g} m"),
        times=dict(dem="time average over the coarse-grained window",
                   dem_window=[float(fields.t[0]), float(fields.t[-1])],
                   model=float(t_c), unit="s"),
        model_steady=steady,
        calibration=str(cal_file),
        R_perp=dict(err_R, unit="1"),
        theta=dict(err_theta, unit="deg"),
        R_perp_max=dict(dem=Rmax_dem, model=Rmax_model, unit="m",
                        dem_d=Rmax_dem / geo["d"] if Rmax_dem else None,
                        model_d=Rmax_model / geo["d"]),
        bend=dict(dem=bend(X_dem[sel], th_dem[sel]), model=bend(x_c, th_c),
                  expected=(omega / v_up) if (omega and v_up) else None, unit="rad m-1",
                  description="dθ/dX; the model's bend is ω/v_up"),
        gamma0=dict(value=gamma0, uncertainty=gamma0_err, unit="1/s"),
        theta_dyn=dict(value=theta_dyn_deg, unit="deg"),
    )
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "comparison.json", result)
    _drum_figure(X_dem, Rp_dem, Rp_band, th_dem, th_raw, x_c, Rp_c, th_c, region, geo["d"],
                 out_dir / "comparison.png")
    table = drum_table(result, cal, geo)
    (out_dir / "table.txt").write_text(table + "\n")
    return dict(R_perp_l1=err_R["l1_relative"], R_perp_max=err_R["max_relative"],
                theta_mean_abs_deg=err_theta["mean_abs_deg"])


def _fmt(v, spec=".3g"):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def drum_table(result, cal, geo):
    g0, g0e = _cal_value(cal, "gamma0")
    g0d, g0de = _cal_value(cal, "gamma0_dimensionless")
    th, the = _cal_value(cal, "theta_dyn")
    vup, _ = _cal_value(cal, "v_up")
    rows = [
        ("Γ0·√(d/g)", f"{_fmt(g0d)} ± {_fmt(g0de, '.2g')}", "(calibrated)"),
        ("θ_dyn (°)", f"{_fmt(th)} ± {_fmt(the, '.2g')}", "(calibrated)"),
        ("v_up (m/s)", _fmt(vup), "g/(Γ0 cos²θ_dyn)"),
        ("max 𝓡 / d", _fmt(result["R_perp_max"]["dem_d"]), _fmt(result["R_perp_max"]["model_d"])),
        ("bend dθ/dX (rad/m)", _fmt(result["bend"]["dem"]), _fmt(result["bend"]["model"])),
        ("𝓡 L1 relative error", _fmt(result["R_perp"]["l1_relative"]), ""),
        ("𝓡 max relative error", _fmt(result["R_perp"]["max_relative"]), ""),
        ("θ mean |Δ| (°)", _fmt(result["theta"]["mean_abs_deg"]), ""),
        ("θ max |Δ| (°)", _fmt(result["theta"]["max_abs_deg"]), ""),
    ]
    st = result.get("model_steady")
    if st:
        rows.append(("model steady at t (s)", "", f"{st['t']:.4g}"))
        rows.append((f"  moved in its last {st['window']:.3g} s by", "",
                     f"{st['residual']:.1e} < {st['tol']:g}"))
    return text_table(f"Drum: DEM against Saint-Venant ({result['region']['description']})",
                      rows, 16)


def text_table(title, rows, width):
    """A terminal table: a title, then (label, DEM, model) rows in columns of ``width``."""
    w = max(len(r[0]) for r in rows)
    lines = [title, f"{'':{w}}  {'DEM':>{width}}  {'model':>{width}}"]
    lines += [f"{a:{w}}  {b:>{width}}  {c:>{width}}" for a, b, c in rows]
    return "\n".join(lines)


def _drum_figure(X, Rp, Rp_band, th, th_raw, x_c, Rp_c, th_c, region, d, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 6.2), sharex=True)
    a1.fill_between(X / d, Rp_band[0] / d, Rp_band[1] / d, color="C0", alpha=0.25,
                    label="DEM, 16-84 % of frames")
    a1.plot(X / d, Rp / d, "C0-", label="DEM (time average)")
    a1.plot(x_c / d, Rp_c / d, "k--", label="Saint-Venant steady state")
    for s in (-1, 1):
        a1.axvline(s * region / d, color="0.6", lw=0.8)
    a1.set_ylabel(r"$\mathcal{R}$ / d")
    a1.legend(fontsize=8)
    a2.plot(X / d, np.degrees(th_raw), "-", color="C0", alpha=0.3, lw=0.8,
            label="DEM local interface slope")
    a2.plot(X / d, np.degrees(th), "C0-", label="DEM, from a quadratic fit of the interface")
    a2.plot(x_c / d, np.degrees(th_c), "k--", label="θ_n + ω·X/v_up")
    a2.set_xlabel("X / d (along the chord, uphill)")
    a2.set_ylabel("θ (°)")
    a2.legend(fontsize=8)
    lo = np.nanmin(np.degrees(th_c)) - 10
    hi = np.nanmax(np.degrees(th_c)) + 10
    a2.set_ylim(lo, hi)
    a1.set_title("Drum: DEM against the continuum model, same case")
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


#: part of the heap's slope compared (from the foot, in units of L): the feed zone by
#: the wall and the last grains before the open foot are not the uniform layer
HEAP_REGION = (0.2, 0.8)


def _trajectory_geometry(cg_dir):
    """The DEM geometry of the trajectory coarse-grained into ``cg_dir`` (SI)."""
    from dem.h5md import TrajectoryReader

    traj = Path(cg_dir).parent / "dem" / "trajectory.h5"
    with TrajectoryReader(traj) as tr:
        return tr.geometry, tr.observable_names and {
            name: tr.observable(name) for name in tr.observable_names}


def compare_heap(cg_dir, cont_dir, cal_file, out_dir, *, scene=None):
    """Heap: 𝓡 and θ along the slope against √(2Q/Γ0) and θ_dyn, the drum's calibration.

    Q is the bulk feed flux (m²/s); in the steady state it is the flux of the
    rolling layer, q = Γ0·𝓡²/2 (DESIGN.md), so 𝓡 = √(2Q/Γ0) and the slope is
    θ_dyn, both uniform. The continuum heap case, fed at the same Q with the same
    calibration, is compared too (its R·cos θ_dyn at the end of its run).
    """
    import h5netcdf

    from coarse_grain import read_fields

    fields = read_fields(cg_dir)
    geo, _ = _trajectory_geometry(cg_dir)
    cal = json.loads(Path(cal_file).read_text())
    gamma0, gamma0_err = _cal_value(cal, "gamma0")
    theta_dyn_deg, theta_err = _cal_value(cal, "theta_dyn")
    Q = float(geo["feed_flux"])
    L = float(geo["base_length"])
    foot = float(geo.get("foot_x", 0.0))
    d = float(geo["d"])
    Rp_model = math.sqrt(2 * Q / gamma0)
    # the DEM: time averages over the recorded steady window
    layer = fields.layer or {}
    x = fields.x - foot
    Rp_dem = np.asarray(layer["R_perp_mean"], dtype=float)
    z_i = np.asarray(layer["z_i_mean"], dtype=float)
    lo, hi = HEAP_REGION[0] * L, HEAP_REGION[1] * L
    sel = (x >= lo) & (x <= hi)
    fit = sel & np.isfinite(z_i)
    slope = np.polyfit(x[fit], z_i[fit], 1)[0] if fit.sum() > 3 else np.nan
    theta_dem_deg = math.degrees(math.atan(slope))
    err_R = _errors(Rp_dem[sel], np.full(sel.sum(), Rp_model), x[sel])
    with h5netcdf.File(Path(cont_dir) / "solution.h5", "r") as f:
        x_c = f.variables["x"][...]
        R_c = f.variables["R"][...][-1]
    Rp_c = R_c * math.cos(math.radians(theta_dyn_deg))
    err_c = _errors(Rp_dem[sel], np.interp(x[sel], x_c, Rp_c), x[sel])
    mean_Rp = float(np.nanmean(Rp_dem[sel]))
    # outflow against inflow over the record (the steady state the comparison assumes)
    result = dict(
        case="heap", model="saint_venant",
        region=dict(x_min=lo, x_max=hi, unit="m",
                    description=f"{HEAP_REGION[0]:g} L <= x <= {HEAP_REGION[1]:g} L from the "
                                f"foot, L = {L:.4g} m"),
        times=dict(dem="time average over the coarse-grained (steady) window",
                   dem_window=[float(fields.t[0]), float(fields.t[-1])], unit="s"),
        calibration=str(cal_file),
        feed_flux=dict(value=Q, unit="m2 s-1"),
        R_perp=dict(err_R, unit="1", against="sqrt(2 Q / Gamma0)"),
        R_perp_continuum=dict(err_c, unit="1", against="continuum heap, Saint-Venant"),
        R_perp_mean=dict(dem=mean_Rp, model=Rp_model, unit="m", dem_d=mean_Rp / d,
                         model_d=Rp_model / d),
        theta=dict(dem=theta_dem_deg, model=theta_dyn_deg, model_uncertainty=theta_err,
                   difference=theta_dem_deg - theta_dyn_deg, unit="deg"),
        gamma0=dict(value=gamma0, uncertainty=gamma0_err, unit="1/s",
                    source="the calibration file (the drum's, not the heap's)"),
    )
    own = Path(cg_dir) / "calibration.json"
    if own.exists():
        mine = json.loads(own.read_text())
        result["heap_own_calibration"] = {k: mine[k] for k in ("gamma0", "gamma0_flux",
                                                               "theta_dyn") if k in mine}
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "comparison.json", result)
    _heap_figure(x, Rp_dem, z_i, x_c, Rp_c, Rp_model, theta_dyn_deg, lo, hi, d,
                 out_dir / "comparison.png")
    (out_dir / "table.txt").write_text(heap_table(result, d) + "\n")
    return dict(R_perp_l1=err_R["l1_relative"], theta_difference_deg=result["theta"]["difference"])


def heap_table(r, d):
    rows = [
        ("mean 𝓡 / d", _fmt(r["R_perp_mean"]["dem_d"]), _fmt(r["R_perp_mean"]["model_d"])),
        ("θ (°)", _fmt(r["theta"]["dem"]), _fmt(r["theta"]["model"])),
        ("𝓡 L1 relative error", _fmt(r["R_perp"]["l1_relative"]), "√(2Q/Γ0)"),
        ("𝓡 max relative error", _fmt(r["R_perp"]["max_relative"]), ""),
        ("𝓡 L1 vs continuum", _fmt(r["R_perp_continuum"]["l1_relative"]), "Saint-Venant"),
    ]
    return text_table(f"Heap: DEM against the drum's calibration ({r['region']['description']})",
                      rows, 12)


def _heap_figure(x, Rp, z_i, x_c, Rp_c, Rp_model, theta_dyn_deg, lo, hi, d, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
    a1.plot(x / d, Rp / d, "C0-", label="DEM (time average)")
    a1.axhline(Rp_model / d, color="k", ls="--", label=r"$\sqrt{2Q/\Gamma_0}$ (drum's $\Gamma_0$)")
    a1.plot(x_c / d, Rp_c / d, "C1:", label="Saint-Venant heap")
    a1.set_ylabel(r"$\mathcal{R}$ / d")
    a1.legend(fontsize=8)
    a2.plot(x / d, z_i / d, "C0-", label="DEM interface")
    ok = np.isfinite(z_i) & (x >= lo) & (x <= hi)
    if ok.any():
        x0 = x[ok][0]
        z0 = z_i[ok][0]
        xs = np.array([lo, hi])
        a2.plot(xs / d, (z0 + math.tan(math.radians(theta_dyn_deg)) * (xs - x0)) / d, "k--",
                label=f"θ_dyn = {theta_dyn_deg:.1f}° (drum)")
    a2.set_xlabel("x / d (from the open foot)")
    a2.set_ylabel("z / d")
    a2.legend(fontsize=8)
    for a in (a1, a2):
        a.axvspan(lo / d, hi / d, color="0.9", zorder=0)
    a1.set_title("Heap: DEM against the continuum model with the drum's calibration")
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def compare_avalanche(cg_dir, cont_dir, cal_file, out_dir, *, scene=None):
    from runs import compare_avalanche as ca

    return ca.compare(cg_dir, cont_dir, cal_file, out_dir, scene=scene)


COMPARISONS = {"drum": compare_drum, "heap": compare_heap, "avalanche": compare_avalanche}
