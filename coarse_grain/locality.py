"""Where the grains leave the local law: μ, I and φ depth by depth under a surface flow.

A steady surface flow (the drum, the heap; an avalanche's window) is sampled along the
normals of its fitted interface, in the tangent frame of :mod:`coarse_grain.calibrate`
(X̂ = (cos θ, sin θ) along the interface, uphill; Ẑ = (−sin θ, cos θ) out of the pile;
Z = 0 on the fitted interface line), at the calibration's positions x_p. At each Z:

    s = −v_X            the downhill speed relative to the static phase (the drum's
                        rigid rotation taken out: ``u_rel``)
    γ̇ = ∂s/∂Z           the shear rate (centred differences along the normal)
    P = −σ_ZZ,  τ = −σ_XZ  the normal and shear stresses on planes parallel to the
                        interface (σ tension-positive, Pa·m in 2D; the flow runs
                        toward −X), the incline's own definitions
                        (:mod:`coarse_grain.rheology`) in this frame
    μ = τ/P,   I = γ̇·d/√(P/ρ_g),   φ

with ρ_g the grains' mass per unit disk area (kg/m²), read from the fields as the
median of ρ/φ over the dense nodes (the incline's geometry gives it outright; the two
agree to the size segregation, ≤ 2 %). The depth below the free surface is
ζ = Z_s − Z, with Z_s where φ falls to half its bulk value along the normal.

Against a law μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I) (the incline's, rheology.json) two
departures are measured at each depth: Δμ = μ − μ_law(I), the friction in excess of
the law at the measured I, and the ratio I/I_law(μ) of the measured I to the one the law
gives at the measured μ (I_law = 0 for μ ≤ μ_s: a creeping node at μ < μ_s has I > 0
where a local law allows none; that is the non-local signature, Kamrin & Koval, Phys.
Rev. Lett. 108, 178301, 2012).

The creep tail: below the flowing layer the speed decays as s ∝ exp(Z/ℓ_c) (Komatsu,
Inagaki, Nakagawa & Nasuno, Phys. Rev. Lett. 86, 1757, 2001: ℓ_c of about a grain size
under 3D heaps). ℓ_c is the slope of ln s against Z, a least-squares line over the
nodes below the layer (s < ``creep_top`` × the largest speed) whose speed stands above
``creep_noise`` standard errors of its block scatter (below that the mean is noise);
its uncertainty is the fit's, scaled by max(1, χ²_red). The Gaussian kernel does not
bias ℓ_c: the convolution of exp(Z/ℓ) with any kernel is exp(Z/ℓ) times a constant.

Uncertainties: every profile is measured on each time block's mean fields; the error is
the standard error over the blocks, std/√n_blocks (as for the calibration).
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from coarse_grain.calibrate import sample_normal
from coarse_grain.errors import CoarseGrainError
from coarse_grain.rheology import _mean_err as mean_err
from coarse_grain.rheology import mu_I
from coarse_grain.surface import FlowingLayer

#: the profiles of one block and the mean: the quantities, each (position, Z)
QUANTITIES = ("speed", "shear_rate", "P", "tau", "mu", "I", "phi")


def mu_law(I, mu_s, mu_2, I_0):
    """The law of :func:`coarse_grain.rheology.mu_I`, μ_s at I ≤ 0 (a node at rest)."""
    I = np.asarray(I, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = mu_I(I, mu_s, mu_2, I_0)
    return np.where(I > 0, out, mu_s)


def inertial_law(mu, mu_s, mu_2, I_0):
    """The law's inverse, I(μ) = I_0·(μ − μ_s)/(μ_2 − μ) for μ_s < μ < μ_2; 0 at μ ≤ μ_s,
    inf at μ ≥ μ_2 (no steady flow)."""
    mu = np.asarray(mu, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = I_0 * (mu - mu_s) / (mu_2 - mu)
    return np.where(mu <= mu_s, 0.0, np.where(mu >= mu_2, np.inf, out))


def frame_stresses(stress, theta):
    """(σ_XZ, σ_ZZ) in the tangent frame from the fixed-frame components
    {"xx", "xz", "zx", "zz"}, X̂ = (cos θ, sin θ), Ẑ = (−sin θ, cos θ)."""
    c, s = math.cos(theta), math.sin(theta)
    sXZ = -c * s * stress["xx"] + c * c * stress["xz"] - s * s * stress["zx"] + s * c * stress["zz"]
    sZZ = s * s * stress["xx"] - s * c * stress["xz"] - c * s * stress["zx"] + c * c * stress["zz"]
    return sXZ, sZZ


def normal_profiles(x, z, phi, u_x, u_z, stress, theta, line, x_p, Z, d, rho_g):
    """The quantities of :data:`QUANTITIES` along the normals through the line
    z = a·x + b at ``x_p``, sampled at ``Z`` (m): a dict of arrays (position, Z), NaN
    outside the grid. Fields (z, x) in the fixed frame, velocities relative to the static
    phase; ``d`` (m), ``rho_g`` (kg/m²)."""
    c, s = math.cos(theta), math.sin(theta)
    ux = sample_normal(x, z, u_x, x_p, theta, line, Z)
    uz = sample_normal(x, z, u_z, x_p, theta, line, Z)
    speed = -(ux * c + uz * s)
    sig = {k: sample_normal(x, z, stress[k], x_p, theta, line, Z) for k in ("xx", "xz", "zx", "zz")}
    sXZ, sZZ = frame_stresses(sig, theta)
    P, tau = -sZZ, -sXZ
    with np.errstate(invalid="ignore", divide="ignore"):
        shear = np.gradient(speed, Z, axis=1) if len(Z) > 1 else np.full_like(speed, np.nan)
        mu = tau / P
        I = shear * d / np.sqrt(np.where(P > 0, P, np.nan) / rho_g)
    return {"speed": speed, "shear_rate": shear, "P": P, "tau": tau, "mu": mu, "I": I,
            "phi": sample_normal(x, z, phi, x_p, theta, line, Z)}


def surface_along_normal(Z, phi, phi_bulk):
    """Z_s per position: the last Z (going up) where φ crosses φ_bulk/2 downward, linearly
    interpolated; NaN where φ never reaches it. ``phi`` (position, Z)."""
    half = 0.5 * phi_bulk
    out = np.full(phi.shape[0], np.nan)
    for k, row in enumerate(phi):
        ok = np.isfinite(row)
        above = np.where(ok, row >= half, False)
        idx = np.nonzero(above[:-1] & ~above[1:] & ok[1:])[0]
        if idx.size:
            i = idx[-1]
            out[k] = Z[i] + (row[i] - half) / (row[i] - row[i + 1]) * (Z[i + 1] - Z[i])
    return out


def grain_mass_per_area(phi, rho, phi_bulk):
    """ρ_g (kg/m²): the median of ρ/φ over the nodes denser than half of φ_bulk."""
    phi = np.asarray(phi, float)
    rho = np.asarray(rho, float)
    dense = np.isfinite(phi) & np.isfinite(rho) & (phi > 0.5 * phi_bulk)
    if not dense.any():
        raise CoarseGrainError("no dense node: the grains' mass per area cannot be read")
    return float(np.median(rho[dense] / phi[dense]))


def creep_length(Z, speed, speed_err, top=0.1, noise=3.0):
    """ℓ_c (m) of s ∝ exp(Z/ℓ_c) below the flowing layer: (value, error, (Z_lo, Z_hi), n).

    The nodes used lie below the highest Z where s falls under ``top`` × its largest value
    (going down from the maximum), and down to the first node whose s is not above
    ``noise`` × its error (or not positive). Weighted least squares of ln s on Z, weights
    (s/σ_s)²; the error is the fit's, scaled by max(1, χ²_red). NaN with fewer than 3
    nodes."""
    Z = np.asarray(Z, float)
    s = np.asarray(speed, float)
    e = np.asarray(speed_err, float)
    bad = (math.nan, math.nan, (math.nan, math.nan), 0)
    if not np.any(np.isfinite(s)):
        return bad
    k = int(np.nanargmax(s))
    smax = s[k]
    i = k
    while i >= 0 and not (np.isfinite(s[i]) and s[i] < top * smax):
        i -= 1
    idx = []
    while i >= 0 and np.isfinite(s[i]) and s[i] > 0 and np.isfinite(e[i]) and s[i] > noise * e[i]:
        idx.append(i)
        i -= 1
    if len(idx) < 3:
        return (math.nan, math.nan, (math.nan, math.nan), len(idx))
    idx = np.array(idx[::-1])
    y = np.log(s[idx])
    w = (s[idx] / np.maximum(e[idx], 1e-300)) ** 2
    A = np.stack([Z[idx], np.ones(idx.size)], axis=1)
    Aw = A * w[:, None]
    cov = np.linalg.inv(A.T @ Aw)
    p = cov @ (Aw.T @ y)
    res = y - A @ p
    dof = idx.size - 2
    chi2 = float(np.sum(w * res * res) / dof) if dof > 0 else 1.0
    cov *= max(1.0, chi2)
    slope, slope_err = p[0], math.sqrt(cov[0, 0])
    if slope <= 0:
        return (math.nan, math.nan, (float(Z[idx[0]]), float(Z[idx[-1]])), int(idx.size))
    return (float(1.0 / slope), float(slope_err / slope**2),
            (float(Z[idx[0]]), float(Z[idx[-1]])), int(idx.size))


def _mean_err(a):
    """:func:`coarse_grain.rheology._mean_err` (mean and standard error over the blocks),
    quiet where a node is NaN in every block (outside the pile)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return mean_err(a)


def flowing_blocks(fields, fraction=0.5):
    """The time blocks of a transient that flow: those whose mean speed over the dense nodes
    (φ above half the bulk's) is at least ``fraction`` of the fastest block's."""
    from coarse_grain.surface import bulk_phi

    half = 0.5 * bulk_phi(fields.phi_mean)
    speeds = []
    for b in range(fields.n_blocks):
        ph, ux, uz, _ = fields.block(b)
        dense = np.isfinite(ph) & (ph > half)
        sp = np.hypot(ux, uz)[dense]
        speeds.append(float(np.nanmean(sp)) if sp.size else 0.0)
    top = max(speeds)
    return [b for b, v in enumerate(speeds) if top > 0 and v >= fraction * top]


class Locality:
    """Depth profiles of μ, I, φ under a surface flow, and their departure from a law.

    Parameters
    ----------
    law : dict or None
        ``{"mu_s", "mu_2", "I_0"}`` of the law to compare with (the incline's); None:
        profiles only.
    n_profiles, profile_span : as :class:`coarse_grain.Calibration` (the positions x_p).
    dZ_d, below_d, above_d : the sampling step along the normals, and how far they run
        below the interface and above the largest 𝓡, in d.
    creep_top, creep_noise : the creep tail's nodes (:func:`creep_length`).
    base_margin_d : nodes closer than this (d, vertically) to the pile's base (the drum's
        wall, the heap's rough base) are left out: the wall's own contacts and layering are
        no bulk rheology.
    layer_options : more options of :class:`coarse_grain.FlowingLayer`.
    """

    def __init__(self, law=None, n_profiles=5, profile_span=0.5, dZ_d=0.25, below_d=10.0,
                 above_d=2.0, creep_top=0.1, creep_noise=3.0, base_margin_d=2.0,
                 **layer_options):
        self.law = None if law is None else {k: float(law[k]) for k in ("mu_s", "mu_2", "I_0")}
        if int(n_profiles) < 1:
            raise CoarseGrainError(f"n_profiles must be >= 1, got {n_profiles}")
        if not 0.0 < float(profile_span) <= 1.0:
            raise CoarseGrainError(f"profile_span must be in (0, 1], got {profile_span}")
        for name, v in (("dZ_d", dZ_d), ("below_d", below_d), ("above_d", above_d)):
            if not (math.isfinite(float(v)) and float(v) > 0):
                raise CoarseGrainError(f"{name} must be > 0, got {v}")
        if not 0.0 < float(creep_top) < 1.0:
            raise CoarseGrainError(f"creep_top must be in (0, 1), got {creep_top}")
        self.n_profiles, self.profile_span = int(n_profiles), float(profile_span)
        self.dZ_d, self.below_d, self.above_d = float(dZ_d), float(below_d), float(above_d)
        self.creep_top, self.creep_noise = float(creep_top), float(creep_noise)
        if not float(base_margin_d) >= 0:
            raise CoarseGrainError(f"base_margin_d must be >= 0, got {base_margin_d}")
        self.base_margin_d = float(base_margin_d)
        self.layer_args = dict(layer_options)
        FlowingLayer(**self.layer_args)  # validates
        self.results = None

    def compute(self, fields, blocks=None):
        """Measure on a :class:`coarse_grain.FieldSet` with stresses; returns self.

        ``blocks``: the time blocks to measure (default all), for a transient whose flow
        fills only some of its window (an avalanche's first blocks): the frame is fitted on
        their mean, and the errors are their scatter."""
        if fields.stress is None or fields.stress_block is None:
            raise CoarseGrainError("these fields carry no stresses: simulate with "
                                   "run.stresses = true and coarse-grain again")
        geo = fields.geometry
        d = float(geo["d"])
        if blocks is None:
            blocks_used = list(range(fields.n_blocks))
            phi, ux, uz, _ = fields.block(None)
        else:
            blocks_used = sorted({int(b) for b in blocks})
            if not blocks_used or min(blocks_used) < 0 or max(blocks_used) >= fields.n_blocks:
                raise CoarseGrainError(f"blocks {blocks} are not among the fields' "
                                       f"{fields.n_blocks} blocks")
            phi, ux, uz = (np.mean([fields.block(b)[k] for b in blocks_used], axis=0)
                           for k in range(3))
        layer = FlowingLayer(**self.layer_args).compute(fields.x, fields.z, phi, ux, uz, geo)
        theta, line = layer.theta, layer.line
        sel = layer.flowing
        xs = fields.x[sel]
        mid, half = 0.5 * (xs.min() + xs.max()), 0.5 * self.profile_span * (xs.max() - xs.min())
        x_p = (np.array([mid]) if self.n_profiles == 1 else
               np.linspace(mid - half, mid + half, self.n_profiles))
        Rmax = float(np.nanmax(layer.R_perp))
        Z = np.arange(-self.below_d * d, Rmax + self.above_d * d + 1e-12 * d, self.dZ_d * d)
        rho_g = grain_mass_per_area(fields.phi_mean, fields.rho_mean, layer.phi_bulk)
        near_base = self._near_base(layer, theta, line, x_p, Z, d)
        blocks = []
        for b in blocks_used:
            ph, vx, vz, st = fields.block(b)
            bk = normal_profiles(fields.x, fields.z, ph, vx, vz, st, theta, line, x_p, Z, d, rho_g)
            for q in QUANTITIES:
                bk[q][near_base] = np.nan
            blocks.append(bk)
        prof = {}
        for q in QUANTITIES:
            arr = np.stack([bk[q] for bk in blocks])          # (block, position, Z)
            prof[q], prof[q + "_err"] = _mean_err(arr)          # (position, Z)
            # the mean over positions, block by block, then over blocks
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                per_block = np.nanmean(arr, axis=1)           # (block, Z)
            prof[q + "_avg"], prof[q + "_avg_err"] = _mean_err(per_block)
        # μ and I of the position means from the mean stresses and speeds (ratios of means)
        with np.errstate(invalid="ignore", divide="ignore"):
            Zs = surface_along_normal(Z, prof["phi"], layer.phi_bulk)
        res = {"Z": Z, "x_p": x_p, "theta": theta, "line": line, "rho_g": rho_g, "d": d,
               "phi_bulk": layer.phi_bulk, "Z_surface": Zs,
               "Z_surface_avg": float(np.nanmean(Zs)) if np.any(np.isfinite(Zs)) else math.nan,
               "n_blocks": len(blocks_used), "blocks": blocks_used, "profiles": prof,
               "layer": layer}
        res["creep"] = creep_length(Z, prof["speed_avg"], prof["speed_avg_err"],
                                    self.creep_top, self.creep_noise)
        if self.law is not None:
            law = self.law
            I, Ie = prof["I_avg"], prof["I_avg_err"]
            mu, mue = prof["mu_avg"], prof["mu_avg_err"]
            ml = mu_law(I, **law)
            # the law's slope at I, for the error of μ_law(I) from I's error
            with np.errstate(invalid="ignore", divide="ignore"):
                dml = (law["mu_2"] - law["mu_s"]) * law["I_0"] / (I + law["I_0"]) ** 2
                res["delta_mu"] = mu - ml
                res["delta_mu_err"] = np.hypot(mue, np.where(I > 0, dml * Ie, 0.0))
                Il = inertial_law(mu, **law)
                res["I_over_law"] = np.where(Il > 0, I / Il, np.where(I > 0, np.inf, np.nan))
            res["mu_law"] = ml
        self.results = res
        return self

    def _near_base(self, layer, theta, line, x_p, Z, d):
        """(position, Z) True where the sampled point lies within ``base_margin_d`` of the
        base z_base(x) (vertically), or below it."""
        c, s = math.cos(theta), math.sin(theta)
        px = x_p[:, None] - Z[None, :] * s
        pz = (line[0] * x_p + line[1])[:, None] + Z[None, :] * c
        zb = layer.z_base
        ok = np.isfinite(zb)
        if not ok.any():
            return np.zeros(px.shape, bool)
        base = np.interp(px, layer.x[ok], zb[ok])
        return pz - base < self.base_margin_d * d

    def summary(self):
        """Scalars (JSON-ready, in d and √(g d) where it says): θ, the layer's 𝓡, ρ_g, the
        creep length, and where the profile leaves the law (when a law is given)."""
        r = self._need()
        d = r["d"]
        lc, lce, rng, n = r["creep"]
        out = {"theta_deg": math.degrees(r["theta"]),
               "Z_surface_d": r["Z_surface_avg"] / d,
               "rho_g_kg_m2": r["rho_g"],
               "creep_length_d": {"value": lc / d, "uncertainty": lce / d, "unit": "d",
                                  "Z_range_d": [rng[0] / d, rng[1] / d], "n": n},
               "n_blocks": r["n_blocks"], "blocks": list(r["blocks"]),
               "n_profiles": int(len(r["x_p"]))}
        if "delta_mu" in r:
            out["law"] = dict(self.law)
        return out

    def _need(self):
        if self.results is None:
            raise AttributeError("no result yet: call compute() first")
        return self.results
