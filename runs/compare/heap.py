"""The heap: 𝓡 and θ along the slope against √(2Q/Γ0) and θ_dyn, with a drum's calibration.

Reads the coarse-grained fields (``fields.h5``), the trajectory's geometry (the feed
flux Q), the drum's calibration and the continuum heap (``solution.h5``), and writes
``comparison.json``, ``comparison.png`` and ``table.txt`` into the report directory.
The error figures are those of :mod:`runs.compare.common`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from runs.compare.common import (_cal_value, _errors, _fmt, _pyplot, _save, default_model,
                                 _trajectory_geometry, text_table)
from runs.stages import write_json_atomic

#: part of the heap's slope compared (from the foot, in units of L): the feed zone by
#: the wall and the last grains before the open foot are not the uniform layer
HEAP_REGION = (0.2, 0.8)


def dem_layer(fields, geo):
    """The heap's time-averaged layer (the recorded steady window) on HEAP_REGION.

    ``fields``: a :class:`coarse_grain.FieldSet`; ``geo``: the trajectory's geometry
    (``base_length``, ``foot_x``). Returns a dict: ``x`` (m from the foot), ``R_perp``,
    ``z_i`` (m, per column), ``sel`` (the region), ``R_perp_mean`` (m, its mean over the
    region), ``theta_deg`` (the slope of the line fitted to z_i over the region) and
    ``surface_theta_deg`` (that of the mean free surface z_s).
    """
    L = float(geo["base_length"])
    layer = fields.layer or {}
    x = fields.x - float(geo.get("foot_x", 0.0))
    Rp = np.asarray(layer["R_perp_mean"], dtype=float)
    z_i = np.asarray(layer["z_i_mean"], dtype=float)
    z_s = np.asarray(layer["z_s_mean"], dtype=float) if "z_s_mean" in layer else None
    sel = (x >= HEAP_REGION[0] * L) & (x <= HEAP_REGION[1] * L)
    return dict(x=x, R_perp=Rp, z_i=z_i, sel=sel, R_perp_mean=float(np.nanmean(Rp[sel])),
                theta_deg=slope_deg(x[sel], z_i[sel]),
                surface_theta_deg=slope_deg(x[sel], z_s[sel]) if z_s is not None else None)


def slope_deg(x, z):
    """Angle (deg) of the least-squares line through the finite points of z(x); NaN (< 4)."""
    ok = np.isfinite(z)
    slope = np.polyfit(x[ok], z[ok], 1)[0] if ok.sum() > 3 else np.nan
    return math.degrees(math.atan(slope))


def steady_check(geo, Q, gamma0, R_perp):
    """Was the recorded heap at steady state? The DEM's own detector: its outflow matched
    its inflow within the scene's ``steady_tolerance`` over its window before the record
    (``steady_reached`` in the trajectory's geometry): ``ok``. Beside it, the layer's mass
    balance under the review's linear profile, Γ0·𝓡²/2 with the heap's own Γ0 and mean 𝓡
    over the feed Q: 1 when that profile carries the feed. It is a finding, not a steady
    criterion: a heap at outflow = inflow whose layer's linear profile carries less than Q
    carries the rest in a profile of another shape (or above or below the layer's bounds)."""
    reached = geo.get("steady_reached")
    ratio = (0.5 * gamma0 * R_perp ** 2 / Q) if gamma0 and R_perp and Q else None
    return dict(reached=None if reached is None else bool(reached),
                outflow_over_inflow=geo.get("steady_outflow_ratio"),
                detected_at=geo.get("steady_time"), tolerance=geo.get("steady_tolerance"),
                layer_flux_over_feed=ratio, ok=bool(reached),
                description="reached/ok: the DEM's outflow matched its inflow within "
                            "tolerance over its window before the record; "
                            "layer_flux_over_feed: Gamma0 R_perp^2 / (2 Q) with the heap's own "
                            "Gamma0 and mean R_perp (1: the linear profile carries the feed)")


def compare_heap(cg_dir, cont_dir, cal_file, out_dir, *, scene=None):
    """Heap: 𝓡 and θ along the slope against √(2Q/Γ0) and θ_dyn, the drum's calibration.

    Q is the bulk feed flux (m²/s); in the steady state it is the flux of the
    rolling layer, q = Γ0·𝓡²/2 (docs/design.md), so 𝓡 = √(2Q/Γ0) and the slope is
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
    d = float(geo["d"])
    Rp_model = math.sqrt(2 * Q / gamma0)
    dem = dem_layer(fields, geo)
    x, Rp_dem, z_i, sel = dem["x"], dem["R_perp"], dem["z_i"], dem["sel"]
    lo, hi = HEAP_REGION[0] * L, HEAP_REGION[1] * L
    theta_dem_deg = dem["theta_deg"]
    err_R = _errors(Rp_dem[sel], np.full(sel.sum(), Rp_model), x[sel])
    with h5netcdf.File(Path(cont_dir) / "solution.h5", "r") as f:
        model = f.attrs.get("model", default_model())
        x_c = f.variables["x"][...]
        R_c = f.variables["R"][...][-1]
    Rp_c = R_c * math.cos(math.radians(theta_dyn_deg))
    err_c = _errors(Rp_dem[sel], np.interp(x[sel], x_c, Rp_c), x[sel])
    mean_Rp = dem["R_perp_mean"]
    result = dict(
        case="heap", model=model,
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
    own_gamma0 = None
    if own.exists():
        mine = json.loads(own.read_text())
        result["heap_own_calibration"] = {k: mine[k] for k in ("gamma0", "gamma0_flux",
                                                               "theta_dyn") if k in mine}
        own_gamma0 = (mine.get("gamma0") or {}).get("value")
    result["steady"] = steady_check(geo, Q, own_gamma0, mean_Rp)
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
    plt = _pyplot()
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
    _save(fig, path)
