"""Velocity profiles in the tangent frame and the calibration of Γ0, θ_dyn and μ_dyn.

Tangent frame (docs/design.md): X̂ = (cos θ, sin θ) along the interface, uphill;
Ẑ = (−sin θ, cos θ) normal, out of the pile; Z = 0 on the fitted interface line.
At each chosen position x_p the fields are sampled (bilinear interpolation)
along the normal through the interface, giving v_X(Z) and φ(Z); the downhill
speed s = −v_X is fitted by a straight line s = Γ0·(Z − Z0) over the stretch of
the flowing layer whose speed lies in ``band`` × its largest value and whose
φ is dense (this leaves out the dilute top and the creep tail, Aradian et al.
2002 eq. (VelocityProfile); Rajchenbach 2000; Bonamy et al. 2002).

Calibration (the paper's section 4.1), written to ``calibration.json``:

    Γ0        mean slope of the profile fits over the positions (1/s)
    θ_dyn     arctan of the slope of the fitted interface line (deg in the file)
    μ_dyn     tan θ_dyn; cross-checked by σ_XZ/σ_ZZ at Z = 0 when stresses exist
    Γ         Γ0·cos²θ_dyn,   v_up = g/(Γ0·cos²θ_dyn),   θ_n = θ_dyn

Every quantity is also measured on each time block's mean fields; its
uncertainty is the standard error over the blocks, std/√n_blocks. For a heap,
a second Γ0 comes from the flux-thickness relation q = Γ0·𝓡²/2, with the
volume flux q = ∫ (φ/φ_bulk)·s dZ through the normal line.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from coarse_grain.errors import CoarseGrainError
from coarse_grain.surface import FlowingLayer, _line_fit, fit_band


#: units of the calibrated quantities in ``calibration.json``
UNITS = {"gamma0": "s-1", "gamma0_dimensionless": "1", "theta_dyn": "deg", "mu_dyn": "1",
         "Gamma": "s-1", "v_up": "m s-1", "theta_n": "deg", "gamma0_flux": "s-1",
         "mu_stress": "1"}
#: measured on their own, beside Γ0 and θ_dyn: cross-checks, not derived from them
MEASURED_CROSS_CHECKS = ("gamma0_flux", "mu_stress")


def derived_values(gamma0, theta, d, g, **cross_checks):
    """Every calibrated quantity of section 4.1 from Γ0 (1/s) and θ_dyn (rad).

    Returns {name: value} in the units of :data:`UNITS`: Γ0, Γ0·√(d/g), θ_dyn (deg),
    μ_dyn = tan θ_dyn, Γ = Γ0·cos²θ_dyn, v_up = g/Γ, θ_n = θ_dyn (deg), and the
    ``cross_checks`` given (``gamma0_flux``, ``mu_stress``) as they are.
    ``d`` (m) and ``g`` (m/s²) are the grain diameter and gravity.
    """
    G = gamma0 * math.cos(theta) ** 2
    out = {"gamma0": gamma0, "gamma0_dimensionless": gamma0 * math.sqrt(d / g),
           "theta_dyn": math.degrees(theta), "mu_dyn": math.tan(theta), "Gamma": G,
           "v_up": g / G if G else np.nan, "theta_n": math.degrees(theta)}
    out.update(cross_checks)
    return out


def sample_normal(x, z, field, x_p, theta, line, Z):
    """Values of ``field`` (z, x) along the normals through the line z = a·x + b.

    Returns an array (len(x_p), len(Z)); NaN outside the grid.
    """
    interp = RegularGridInterpolator((z, x), field, bounds_error=False, fill_value=np.nan)
    a, b = line
    c, s = math.cos(theta), math.sin(theta)
    x_p = np.asarray(x_p, dtype=np.float64)
    px = x_p[:, None] - Z[None, :] * s
    pz = (a * x_p + b)[:, None] + Z[None, :] * c
    return interp(np.stack([pz.ravel(), px.ravel()], axis=-1)).reshape(px.shape)


def fit_profile(Z, speed, phi, phi_bulk, band, dense_fraction):
    """Linear fit s = Γ0·(Z − Z0) of one profile; dict (gamma0, Z0, r2, Z_range, n)."""
    idx, smax = fit_band(Z, speed, phi, phi_bulk, band, dense_fraction)
    if idx.size < 3:
        return {"gamma0": np.nan, "Z0": np.nan, "r2": np.nan, "Z_range": [np.nan, np.nan],
                "n": int(idx.size), "speed_max": smax}
    a, b, r2 = _line_fit(Z[idx], speed[idx])
    return {"gamma0": a, "Z0": -b / a if a != 0 else np.nan, "r2": r2,
            "Z_range": [float(Z[idx].min()), float(Z[idx].max())], "n": int(idx.size),
            "speed_max": smax}


class Calibration:
    """Γ0, θ_dyn, μ_dyn, Γ, v_up, θ_n (and Γ0 from the flux for a heap) from a :class:`FieldSet`.

    Parameters
    ----------
    interface : {"fit", "threshold"}
        Interface definition (see :class:`coarse_grain.surface.FlowingLayer`).
    band : (float, float)
        Fraction of the largest speed bounding the fitted stretch of each profile.
    n_profiles : int
        Number of positions along the slope where profiles are taken.
    profile_span : float
        Central fraction of the flowing region holding these positions.
    dZ_d, below_d, above_d : float
        Sampling step of the profiles, and how far they extend below the
        interface and above the surface, in d.
    layer_options : dict
        More options of :class:`FlowingLayer` (threshold, dense_fraction, ...).
    """

    def __init__(self, interface="fit", band=(0.2, 0.8), n_profiles=5, profile_span=0.5,
                 dZ_d=0.125, below_d=4.0, above_d=3.0, **layer_options):
        self.layer_args = dict(interface=interface, band=band, **layer_options)
        FlowingLayer(**self.layer_args)  # validates
        if int(n_profiles) < 1:
            raise CoarseGrainError(f"n_profiles must be >= 1, got {n_profiles}")
        if not 0.0 < float(profile_span) <= 1.0:
            raise CoarseGrainError(f"profile_span must be in (0, 1], got {profile_span}")
        self.n_profiles = int(n_profiles)
        self.profile_span = float(profile_span)
        self.dZ_d, self.below_d, self.above_d = float(dZ_d), float(below_d), float(above_d)
        self._res = None

    def _need(self):
        if self._res is None:
            raise AttributeError("no result yet: call compute() first")
        return self._res

    @property
    def values(self):
        """Calibrated quantities: name -> (value, uncertainty, unit)."""
        return dict(self._need()["values"])

    @property
    def gamma0(self):
        return self._need()["values"]["gamma0"][0]

    @property
    def theta_dyn(self):
        """θ_dyn in radians."""
        return math.radians(self._need()["values"]["theta_dyn"][0])

    @property
    def mu_dyn(self):
        return self._need()["values"]["mu_dyn"][0]

    @property
    def layer(self):
        """The :class:`FlowingLayer` of the window's mean fields."""
        return self._need()["layer"]

    @property
    def profiles(self):
        """Profiles: dict with Z (m), x_p (m), v_X (p, Z), v_X_std over blocks, phi, fits."""
        return self._need()["profiles"]

    @property
    def method(self):
        return dict(self._need()["method"])

    # --------------------------------------------------------------------------
    def _measure(self, fields, b, x_p=None, Z=None, require_flow=True):
        """Everything measured on the mean fields of block b (None: the whole window)."""
        geo = fields.geometry
        d = geo["d"]
        phi, ux, uz, stress = fields.block(b)
        layer = FlowingLayer(**self.layer_args).compute(fields.x, fields.z, phi, ux, uz, geo,
                                                        require_flow=require_flow)
        theta = layer.theta
        out = {"layer": layer, "theta": theta}
        if not np.isfinite(theta):
            out.update(gamma0=np.nan, gamma0_flux=np.nan, mu_stress=np.nan)
            return out
        if x_p is None:
            sel = layer.flowing
            xs = fields.x[sel]
            mid, half = 0.5 * (xs.min() + xs.max()), 0.5 * (xs.max() - xs.min())
            half *= self.profile_span
            x_p = (np.array([mid]) if self.n_profiles == 1 else
                   np.linspace(mid - half, mid + half, self.n_profiles))
        c, s = math.cos(theta), math.sin(theta)
        Rmax = np.nanmax(layer.R_perp) if np.any(np.isfinite(layer.R_perp)) else 0.0
        if Z is None:
            Z = np.arange(-self.below_d * d, Rmax + self.above_d * d, self.dZ_d * d)
        line = layer.line
        vx = sample_normal(fields.x, fields.z, ux, x_p, theta, line, Z)
        vz = sample_normal(fields.x, fields.z, uz, x_p, theta, line, Z)
        ph = sample_normal(fields.x, fields.z, phi, x_p, theta, line, Z)
        vX = vx * c + vz * s
        fits = [fit_profile(Z, -vX[k], ph[k], layer.phi_bulk, layer.band, layer.dense_fraction)
                for k in range(len(x_p))]
        g0 = np.array([f["gamma0"] for f in fits])
        out.update(x_p=x_p, Z=Z, v_X=vX, phi=ph, fits=fits,
                   gamma0=float(np.nanmean(g0)) if np.any(np.isfinite(g0)) else np.nan)
        # flux-thickness Γ0 (heap): q = ∫ (φ/φ_bulk) s dZ and 𝓡 at x_p
        if geo.get("kind") == "heap":
            q = np.trapezoid(np.nan_to_num(ph / layer.phi_bulk * -vX), Z, axis=1)
            Rp = np.interp(x_p, fields.x[np.isfinite(layer.R_perp)],
                           layer.R_perp[np.isfinite(layer.R_perp)])
            out["gamma0_flux"] = float(np.mean(2.0 * q / Rp**2))
            out["flux"] = q
            out["R_perp_p"] = Rp
        # stress ratio at the interface
        if stress is not None:
            sig = {k: sample_normal(fields.x, fields.z, v, x_p, theta, line, np.array([0.0]))[:, 0]
                   for k, v in stress.items()}
            # σ_XZ = X̂_α σ_αβ Ẑ_β, σ_ZZ = Ẑ_α σ_αβ Ẑ_β with X̂ = (c, s), Ẑ = (−s, c)
            sXZ = (c * (-s) * sig["xx"] + c * c * sig["xz"] - s * s * sig["zx"]
                   + s * c * sig["zz"])
            sZZ = (s * s * sig["xx"] - s * c * sig["xz"] - c * s * sig["zx"] + c * c * sig["zz"])
            with np.errstate(invalid="ignore", divide="ignore"):
                out["mu_stress"] = float(np.nanmean(sXZ / sZZ))
        return out

    def compute(self, fields):
        """Calibrate from a :class:`~coarse_grain.fields.FieldSet`; returns self."""
        geo = fields.geometry
        d, g = geo["d"], geo["g"]
        main = self._measure(fields, None)
        if not np.isfinite(main["gamma0"]):
            raise CoarseGrainError("empty flowing layer: no velocity profile could be fitted "
                                   "(fewer than 3 dense nodes in the fitted speed band)")
        blocks = [self._measure(fields, b, x_p=main["x_p"], Z=main["Z"], require_flow=False)
                  for b in range(fields.n_blocks)]

        def derived(m):
            return derived_values(m["gamma0"], m["theta"], d, g,
                                  **{k: m[k] for k in MEASURED_CROSS_CHECKS if k in m})

        val = derived(main)
        per_block = [derived(m) if np.isfinite(m["theta"]) and np.isfinite(m["gamma0"]) else None
                     for m in blocks]
        good = [p for p in per_block if p is not None]
        values = {}
        for k, v in val.items():
            arr = np.array([p[k] for p in good if np.isfinite(p.get(k, np.nan))])
            unc = float(arr.std(ddof=1) / math.sqrt(arr.size)) if arr.size >= 2 else np.nan
            values[k] = (float(v), unc, UNITS[k])
        values["d"] = (float(d), 0.0, "m")
        values["g"] = (float(g), 0.0, "m s-2")

        # profile scatter over blocks, at the same positions and Z
        vb = np.stack([m["v_X"] for m in blocks if "v_X" in m]) if any(
            "v_X" in m for m in blocks) else None
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN Z outside the pile
            v_std = (np.nanstd(vb, axis=0, ddof=1) if vb is not None and vb.shape[0] >= 2
                     else np.full_like(main["v_X"], np.nan))
        layer = main["layer"]
        fits = main["fits"]
        r2 = [f["r2"] for f in fits if np.isfinite(f["r2"])]
        method = dict(fields.method)
        method.update({
            "interface_definition": layer.interface,
            "interface_options": layer.params,
            "phi_bulk": layer.phi_bulk,
            "theta_fit_r2": layer.line_r2,
            "n_profiles": len(main["x_p"]),
            "profile_positions_x_m": [float(v) for v in main["x_p"]],
            "profile_Z_step_m": float(main["Z"][1] - main["Z"][0]),
            "fit_band_of_max_speed": list(layer.band),
            "fit_Z_range_m": [[float(v) for v in f["Z_range"]] for f in fits],
            "fit_Z_range_d": [[float(v) / d for v in f["Z_range"]] for f in fits],
            "fit_r2": [float(f["r2"]) for f in fits],
            "fit_r2_min": float(min(r2)) if r2 else np.nan,
            "fit_gamma0_per_position_s-1": [float(f["gamma0"]) for f in fits],
            "fit_Z0_m": [float(f["Z0"]) for f in fits],
            "uncertainty": f"standard error over {fields.n_blocks} contiguous time blocks "
                           f"({len(good)} usable)",
            "n_blocks_usable": len(good),
            "gamma0_definition": "mean over the positions of the slope of the linear fit of -v_X(Z)",
            "theta_dyn_definition": "arctan of the slope of the line fitted to the interface "
                                    "z_i(x) over the central flowing region",
            # the DEM scene's geometry (SI), so a continuum case can be solved for it
            "scene_geometry": {k: v for k, v in geo.items()
                               if isinstance(v, (str, bool, int, float, np.number))},
        })
        self._res = {"values": values, "layer": layer, "method": method,
                     "blocks": per_block,
                     "profiles": {"x_p": main["x_p"], "Z": main["Z"], "v_X": main["v_X"],
                                  "v_X_std": v_std, "phi": main["phi"], "fits": fits}}
        if "flux" in main:
            self._res["profiles"]["flux"] = main["flux"]
            self._res["profiles"]["R_perp"] = main["R_perp_p"]
        return self

    def to_dict(self):
        """The content of ``calibration.json`` (NaN written as null)."""
        res = self._need()
        out = {k: {"value": _num(v), "uncertainty": _num(u), "unit": unit}
               for k, (v, u, unit) in res["values"].items()}
        out["method"] = _clean(res["method"])
        return out


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _clean(obj):
    """``obj`` under the suite's JSON rule (:func:`dem.atomic.json_ready`)."""
    from dem.atomic import json_ready

    return json_ready(obj)
