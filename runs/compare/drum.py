"""The drum: 𝓡(X) along the chord and θ(X) from DEM against the Saint-Venant steady state.

Reads the coarse-grained fields (``fields.h5``), the drum's own calibration and the
continuum solution (``solution.h5``, run to a measured steady state), and writes
``comparison.json`` (figures with units, the compared region and times, the steady
criterion), ``comparison.png`` and ``table.txt`` into the report directory. The error
figures are those of :mod:`runs.compare.common`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from runs.compare.common import (_cal_value, _errors, _fmt, _pyplot, _save, default_model,
                                 model_steady_state,
                                 text_table)
from runs.accuracy import accuracy
from runs.stages import write_json_atomic

#: fraction of the chord compared in the drum (the ends, against the wall, are left out:
#: there the flow turns into the bed and the depth-averaged model does not apply)
DRUM_REGION = 0.8


def linear_slope(X, y):
    """Slope of the least-squares line through the finite points of y(X), or None (< 4)."""
    ok = np.isfinite(y)
    return float(np.polyfit(X[ok], y[ok], 1)[0]) if ok.sum() > 3 else None


def surface_curvature(x, z):
    """Curvature (1/m) at the middle of the parabola fitted to the finite points of z(x).

    κ = z''/(1 + z'²)^(3/2) of the least-squares parabola at the mean x: the curvature of
    the curve, whatever the frame's tilt, so that a surface in the fixed frame and one in
    the chord frame compare; < 0 for a surface that bulges upwards. None with fewer than 5
    points.
    """
    x, z = np.asarray(x, dtype=float), np.asarray(z, dtype=float)
    ok = np.isfinite(x) & np.isfinite(z)
    if ok.sum() < 5:
        return None
    x0 = float(x[ok].mean())
    c2, c1, _ = np.polyfit(x[ok] - x0, z[ok], 2)
    return float(2.0 * c2 / (1.0 + c1 * c1) ** 1.5)


def dem_profile(fields, theta, L):
    """The DEM drum's time-averaged layer along its chord, in the frame tilted by ``theta``.

    ``fields``: the drum's :class:`coarse_grain.FieldSet`; theta (rad): the angle of the
    chord frame; L (m): the chord half-length. Returns a dict: ``X`` (m, along the chord
    from the centre, uphill), ``R_perp`` (m, 𝓡 = R·cos θ, time average), ``R_perp_band``
    (16-84 % of frames), ``theta_raw`` (local interface slope) and ``theta`` (rad, from a
    quadratic fit of the interface height z_i(x) over the region: the local slope of a
    measured interface is the derivative of a noisy curve, the bend a smooth function of
    X), ``sel`` (|X| <= DRUM_REGION·L), ``bend`` (dθ/dX, rad/m), ``R_perp_max`` (m),
    ``surface_curvature`` (1/m, :func:`surface_curvature` of the mean free surface z_s) there
    and the free surface's slopes at the two ends (:func:`surface_end_slopes`).
    """
    import warnings

    geo = fields.geometry
    layer = fields.layer or {}
    x0 = geo.get("center_x", 0.0)
    X = (fields.x - x0) / math.cos(theta)
    Rp = np.asarray(layer["R_perp_mean"], dtype=float)
    z_i = np.asarray(layer["z_i_mean"], dtype=float)
    frames = layer.get("R_perp")
    band = np.full((2,) + Rp.shape, np.nan)
    if frames is not None and len(frames) > 1:
        with warnings.catch_warnings():  # all-NaN columns beyond the pile
            warnings.simplefilter("ignore", RuntimeWarning)
            band = np.nanpercentile(frames, [16, 84], axis=0)
    sel = np.abs(X) <= DRUM_REGION * L
    fit = sel & np.isfinite(z_i)
    th = np.full_like(z_i, np.nan)
    if fit.sum() > 5:
        c2, c1, _ = np.polyfit(fields.x[fit] - x0, z_i[fit], 2)
        th[sel] = np.arctan(c1 + 2 * c2 * (fields.x[sel] - x0))
    finite = np.isfinite(Rp[sel])
    z_s = np.asarray(layer["z_s_mean"], dtype=float) if "z_s_mean" in layer else None
    out = dict(X=X, R_perp=Rp, R_perp_band=band, theta_raw=np.asarray(layer["theta_mean"], float),
               theta=th, sel=sel, bend=linear_slope(X[sel], th[sel]),
               R_perp_max=float(np.nanmax(Rp[sel])) if finite.any() else None,
               surface_curvature=None, surface_theta_up_deg=None, surface_theta_down_deg=None)
    if z_s is not None:
        out.update(surface_curvature=surface_curvature(fields.x[sel], z_s[sel]),
                   **surface_end_slopes(fields.x - x0, X, z_s, L))
    return out


#: the two ends of the chord whose free-surface slopes are compared (in units of L)
SURFACE_ENDS = (0.3, 0.8)


def surface_end_slopes(x, X, z, L):
    """The free surface's slope (deg) on the uphill (0.3 <= X/L <= 0.8) and the downhill
    (−0.8 <= X/L <= −0.3) part of the chord: z(x) in the fixed frame (x horizontal, X the
    position along the chord that selects the parts). A surface that bulges upwards is
    gentler uphill than downhill; a straight one has the same slope on both."""
    from runs.compare.heap import slope_deg

    lo, hi = SURFACE_ENDS
    up = (X >= lo * L) & (X <= hi * L)
    down = (X <= -lo * L) & (X >= -hi * L)
    return dict(surface_theta_up_deg=slope_deg(x[up], z[up]),
                surface_theta_down_deg=slope_deg(x[down], z[down]))


def compare_drum(cg_dir, cont_dir, cal_file, out_dir, *, scene=None):
    """Drum: 𝓡(X) along the chord and θ(X) from DEM against the Saint-Venant steady state.

    X is the coordinate along the chord, from the drum's centre, uphill positive;
    the DEM's 𝓡 = R·cos θ is the time average over the recorded window; the
    model's 𝓡 = R·cos θ_dyn with its x read as X (R(x) = √(ω(L² − x²)/Γ) gives
    𝓡(X) = √(ω(L² − X²)/Γ0), docs/design.md).
    """
    import h5netcdf

    from coarse_grain import read_fields

    fields = read_fields(cg_dir)
    cal = json.loads(Path(cal_file).read_text())
    theta_dyn_deg, _ = _cal_value(cal, "theta_dyn")
    theta_dyn = math.radians(theta_dyn_deg)
    geo = fields.geometry
    with h5netcdf.File(Path(cont_dir) / "solution.h5", "r") as f:
        x_c = f.variables["x"][...]
        R_c = f.variables["R"][...][-1]
        th_c = f.variables["theta"][...][-1]
        t_c = f.variables["t"][...][-1]
        steady = model_steady_state(f.attrs, Path(cont_dir) / "solution.h5")
        model = f.attrs.get("model", default_model())
    L = float(x_c[-1] - x_c[0] + (x_c[1] - x_c[0])) / 2
    Rp_c = R_c * math.cos(theta_dyn)
    dem = dem_profile(fields, theta_dyn, L)
    X_dem, Rp_dem, th_dem, sel = dem["X"], dem["R_perp"], dem["theta"], dem["sel"]
    region = DRUM_REGION * L
    Rp_model = np.interp(X_dem[sel], x_c, Rp_c)
    th_model = np.interp(X_dem[sel], x_c, th_c)
    err_R = _errors(Rp_dem[sel], Rp_model, X_dem[sel])
    dth = np.degrees(th_dem[sel] - th_model)
    okt = np.isfinite(dth)
    err_theta = dict(mean_abs_deg=float(np.mean(np.abs(dth[okt]))) if okt.any() else None,
                     max_abs_deg=float(np.max(np.abs(dth[okt]))) if okt.any() else None)

    v_up, _ = _cal_value(cal, "v_up")
    omega = geo.get("omega")
    gamma0, gamma0_err = _cal_value(cal, "gamma0")
    Rmax_dem = dem["R_perp_max"]
    Rmax_model = float(np.nanmax(Rp_c))
    result = dict(
        case="drum",
        model=model,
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
        bend=dict(dem=dem["bend"], model=linear_slope(x_c, th_c),
                  expected=(omega / v_up) if (omega and v_up) else None, unit="rad m-1",
                  description="dθ/dX; the model's bend is ω/v_up"),
        gamma0=dict(value=gamma0, uncertainty=gamma0_err, unit="1/s"),
        theta_dyn=dict(value=theta_dyn_deg, unit="deg"),
        accuracy=accuracy(scene, cal),
    )
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "comparison.json", result)
    _drum_figure(X_dem, Rp_dem, dem["R_perp_band"], th_dem, dem["theta_raw"], x_c, Rp_c, th_c,
                 region, geo["d"],
                 out_dir / "comparison.png")
    table = drum_table(result, cal, geo)
    (out_dir / "table.txt").write_text(table + "\n")
    return dict(R_perp_l1=err_R["l1_relative"], R_perp_max=err_R["max_relative"],
                theta_mean_abs_deg=err_theta["mean_abs_deg"])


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
    acc = result.get("accuracy") or {}
    if acc.get("available"):
        sq = g0d / g0 if g0 else float("nan")
        a, b = acc["theta_dyn"], acc["gamma0"]
        rows.append(("θ_dyn total error (°)", f"± {a['total']:.2g}",
                     f"bias {a['bias']:+.2g} ± {a['bias_error']:.2g}"))
        rows.append(("Γ0·√(d/g) total error", f"± {b['total'] * sq:.2g}",
                     f"bias {b['bias'] * sq:+.2g} ± {b['bias_error'] * sq:.2g}"))
    st = result.get("model_steady")
    if st:
        rows.append(("model steady at t (s)", "", f"{st['t']:.4g}"))
        rows.append((f"  moved in its last {st['window']:.3g} s by", "",
                     f"{st['residual']:.1e} < {st['tol']:g}"))
    table = text_table(f"Drum: DEM against Saint-Venant ({result['region']['description']})",
                       rows, 16)
    if acc.get("available"):
        table += (f"\ntotal error = statistics ⊕ the knobs' bias ⊕ its error, the bias from "
                  f"{acc['source']}")
    elif acc:
        table += f"\naccuracy: {acc['reason']}"
    return table


def _drum_figure(X, Rp, Rp_band, th, th_raw, x_c, Rp_c, th_c, region, d, path):
    plt = _pyplot()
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
    _save(fig, path)
