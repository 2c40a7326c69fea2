"""The grains' rheology from steady uniform flows down the rough incline (:mod:`dem.incline`).

Frame: the incline's own, x along the base (flow toward −x), z normal to it
from the base's top. The trajectory is coarse-grained by
:class:`~coarse_grain.fields.KernelFields` through :class:`SlopeReader`, which
keeps that frame (no rotation by the gravity angle) and moves the seam from
x = 0 ≡ L to the middle of the period (x → (x + L/2) mod L, contacts across the
wrap joined by their shortest image), so that the kernel's support is cut only
at the grid's ends, far from the seam in the flow: the columns within
``SEAM_BAND_D`` of the middle are the flow near the seam, those farther than
``FAR_BAND_D`` (and a kernel cutoff from the grid's ends) the flow far from it.

Profiles, far from the seam, averaged along x, per time block (uncertainty:
standard error over the blocks): φ(z); v(z) = −u_x (downslope speed); the
shear rate γ̇ = dv/dz; the stresses τ = −σ_xz and P = −σ_zz (normal stress on
planes parallel to the base; σ tension-positive, Pa·m in 2D); the inertial
number I = γ̇·d/√(P/ρ_g) with ρ_g the grain mass per unit disk area (kg/m², the
geometry's ``grain_mass_per_area``: P/ρ_g is then m²/s² in 2D as in 3D);
μ(z) = τ/P.

Exact momentum balance of a steady uniform flow (GDR MiDi, Eur. Phys. J. E
14, 341, 2004, eq. 3): ∂_z σ_xz = −ρ g_x and ∂_z σ_zz = −ρ g_z, so with
gravity g·(−sin θ, −cos θ)

    P_exact(z) = g cos θ ∫_z^∞ ρ dz',   τ_exact(z) = g sin θ ∫_z^∞ ρ dz',

ρ the coarse-grained mass density (per block, its φ times the window's ρ/φ at
the node: ρ/φ differs from ρ_g by up to 2 % where the sizes segregate), integrated
by the trapezoid rule, and τ/P = tan θ at every depth. The measured P and τ
against these check the stress coarse-graining and the engine's contact forces
(:class:`dem.engine.ContactReader`: Chipmunk's total impulse of a re-formed
contact counted the forces of a flow 5-13 % high, until they were corrected).

Velocity profile shapes, over 0 ≤ z ≤ h (h where φ falls to half its bulk
value): Bagnold's v = v_b + A·(h^{3/2} − (h − z)^{3/2}) (Silbert et al., PRE 64,
051302, 2001) and the linear v = v_b + B·z, each with its rms residual relative
to the surface speed.

Fits over many runs (:func:`fit_mu_I`, :func:`fit_linear_mu`, :func:`fit_phi_I`,
:func:`fit_h_stop`), with ``scipy.optimize.least_squares`` and the covariance
(JᵀJ)⁻¹·max(1, χ²/(n − p)): μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I) (Jop, Forterre &
Pouliquen, Nature 441, 727, 2006), μ = μ_min + b·I (da Cruz et al., PRE 72,
021309, 2005), φ = φ_max − a·I (ibid.), and Pouliquen's h_stop law
tan θ_stop(h) = tan θ_1 + (tan θ_2 − tan θ_1)/(1 + h/(ℓ·d)) (Pouliquen, Phys.
Fluids 11, 542, 1999; Jop et al. 2006). μ = tan θ is exact for a steady flow;
the error is in I, so each point's weight is its effective variance
σ_I²·(dμ/dI)² (iterated once from the first fit).

A fit whose data cannot constrain a parameter says so (:class:`Fit`'s
``not_constrained``): a relative uncertainty above :data:`MAX_RELATIVE_ERROR`, an
uncertainty that could not be computed, or a value at a bound of the fit. Such a fit
is not a law: :mod:`runs.rheology` reports it "not constrained" and keeps its numbers
out of rheology.json's laws.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from coarse_grain.errors import CoarseGrainError

#: columns within this distance of the seam are "near" it (d)
SEAM_BAND_D = 2.0
#: columns farther than this from the seam are "far" from it (d)
FAR_BAND_D = 5.0
#: φ below which a node's ρ/φ is taken as ρ_g (no grain there to weigh)
PHI_EMPTY_RHO = 1e-3
#: the bulk of a layer, where I and μ are averaged: this fraction of h, from the base
BULK = (0.25, 0.75)


def _min_image(dx, L):
    return dx - L * np.round(dx / L)


class SlopeReader:
    """A trajectory reader seen in the incline's own frame, the seam moved to x = L/2.

    Wraps a :class:`dem.h5md.TrajectoryReader` of an incline run: the geometry
    has no gravity angle (no rotation), positions are x → (x + L/2) mod L, and
    every contact is given to the coarse-graining as a contact of grain a with
    the point r_b (the nearest image of grain b, or the contact point for the
    base or a ghost, nearest to a): its branch vector never spans the period.
    """

    variable = True

    def __init__(self, tr):
        g = tr.geometry
        if g.get("kind") != "incline":
            raise CoarseGrainError(f"{tr.path}: not an incline trajectory (geometry kind "
                                   f"{g.get('kind')!r})")
        self.tr = tr
        self.L = float(g["period"])
        self.shift = 0.5 * self.L
        self.geometry = dict(g, gravity_angle=0.0, flow_direction=-1)

    def __getattr__(self, name):
        return getattr(self.tr, name)

    def _x(self, p):
        p = np.array(p, dtype=float, copy=True)
        p[:, 0] = np.mod(p[:, 0] + self.shift, self.L)
        return p

    def frame(self, i):
        fr = self.tr.frame(i)
        return dataclasses.replace(fr, position=self._x(fr.position))

    def contacts(self, i):
        a, b, force, point = self.tr.contacts(i)
        pos = self.tr.frame(i).position
        ra = pos[a]
        other = np.where((b >= 0)[:, None], pos[np.maximum(b, 0)], point)
        d = ra - other
        d[:, 0] = _min_image(d[:, 0], self.L)
        ra_new = self._x(ra)
        return a, np.full(len(a), -1), force, ra_new - d


def _block_profiles(fields, x_keep):
    """Per-block profiles along z averaged over the columns ``x_keep`` (bool, nx)."""
    out = {}
    nb = fields.n_blocks
    phi = np.nanmean(fields.phi_block[:, :, x_keep], axis=2)
    ux = np.nanmean(fields.u_rel_x_block[:, :, x_keep], axis=2)
    out["phi"], out["v"] = phi, -ux
    if fields.stress_block is not None:
        out["sxz"] = np.nanmean(fields.stress_block["xz"][:, :, x_keep], axis=2)
        out["szz"] = np.nanmean(fields.stress_block["zz"][:, :, x_keep], axis=2)
    out["n_blocks"] = nb
    return out


def _mean_err(a):
    """Mean and standard error over the first axis (the time blocks)."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    m = np.nanmean(a, axis=0)
    e = np.nanstd(a, axis=0, ddof=1) / math.sqrt(n) if n > 1 else np.full_like(m, np.nan)
    return m, e


def ke_drift(t, ke):
    """Change of the kinetic energy's straight-line trend over the record, relative to its mean.

    The scene ends its flow phase once E(t) is flat over ``incline.steady_window``;
    this checks the whole record (a flow creeping to a stop can look flat over a
    window).
    """
    t, ke = np.asarray(t, float), np.asarray(ke, float)
    if len(t) < 3 or not np.mean(ke) > 0:
        return math.nan
    slope = np.polyfit(t - t.mean(), ke, 1)[0]
    return float(slope * (t[-1] - t[0]) / np.mean(ke))


def surface_height(z, phi):
    """Height (z, m) where φ(z) falls below half its bulk value (the median of its upper half)."""
    filled = phi > 0.2
    if not filled.any():
        return math.nan
    bulk = float(np.median(phi[filled]))
    above = np.flatnonzero(phi >= 0.5 * bulk)
    k = above[-1]
    if k + 1 >= len(z):
        return float(z[-1])
    # linear interpolation between k (above half) and k + 1 (below)
    f0, f1 = phi[k] - 0.5 * bulk, phi[k + 1] - 0.5 * bulk
    return float(z[k] + (z[k + 1] - z[k]) * f0 / (f0 - f1))


def fit_shapes(z, v, h):
    """Bagnold and linear fits of v(z) on 0 ≤ z ≤ h; returns parameters and rms residuals."""
    from scipy.optimize import least_squares

    ok = (z >= 0) & (z <= h) & np.isfinite(v)
    zz, vv = z[ok], v[ok]
    vs = float(np.nanmax(vv)) if len(vv) else math.nan
    shapes = {"bagnold": lambda p, z: p[0] + p[1] * (h**1.5 - (h - z) ** 1.5),
              "linear": lambda p, z: p[0] + p[1] * z}
    out = {}
    for name, f in shapes.items():
        if len(zz) < 3 or not vs > 0:
            out[name] = dict(v_base=math.nan, coefficient=math.nan, rms_relative=math.nan)
            continue
        x0 = [0.0, vs / max(h, 1e-12) ** (1.5 if name == "bagnold" else 1.0)]
        res = least_squares(lambda p: f(p, zz) - vv, x0=x0)
        r = res.fun
        out[name] = dict(v_base=float(res.x[0]), coefficient=float(res.x[1]),
                         rms_relative=float(np.sqrt(np.mean(r * r)) / vs))
    return out


class InclineFlow:
    """Profiles, momentum balance and bulk μ, I, φ of one incline run (freud pattern).

    Parameters
    ----------
    width_d, spacing_d : float
        Gaussian kernel width and grid spacing (d).
    n_blocks : int
        Time blocks for the uncertainties.
    """

    def __init__(self, width_d=0.5, spacing_d=0.25, n_blocks=4):
        self.width_d, self.spacing_d, self.n_blocks = width_d, spacing_d, int(n_blocks)
        self._res = None

    @property
    def results(self):
        if self._res is None:
            raise AttributeError("no result yet: call compute() first")
        return self._res

    def compute(self, trajectory):
        """Coarse-grain an incline ``trajectory`` (path); returns self."""
        from coarse_grain.fields import KernelFields
        from coarse_grain.kernels import cutoff
        from dem.h5md import TrajectoryReader

        with TrajectoryReader(trajectory) as tr:
            g = tr.geometry
            if g.get("kind") != "incline":
                raise CoarseGrainError(f"{trajectory}: not an incline trajectory")
            if bool(g.get("stopped", False)):
                self._res = dict(stopped=True, steady=False, geometry=dict(g))
                return self
            sr = SlopeReader(tr)
            d, L = float(g["d"]), float(g["period"])
            zmax = float(np.nanmax(tr.frame(-1).position[:, 1])) + 3 * d
            extent = (0.0, L, -1.0 * d, zmax)
            cg = KernelFields("gaussian", width_d=self.width_d, spacing_d=self.spacing_d,
                              n_blocks=self.n_blocks, extent=extent,
                              max_snapshots=1).compute(sr)
            t, ke = tr.observable("kinetic_energy")
        self._res = self._conclude(cg.fields, g, cutoff("gaussian", self.width_d * d))
        self._res["ke_drift"] = ke_drift(t, ke)
        return self

    def _conclude(self, f, g, c):
        import warnings

        with warnings.catch_warnings():       # empty rows above the layer are NaN, as meant
            warnings.simplefilter("ignore", RuntimeWarning)
            return self._profiles(f, g, c)

    def _profiles(self, f, g, c):
        d, L = float(g["d"]), float(g["period"])
        theta = float(g["incline_angle"])
        grav = float(g["g"])
        rho_g = float(g["grain_mass_per_area"])
        x, z = f.x, f.z
        seam = np.abs(x - 0.5 * L) <= SEAM_BAND_D * d
        far = (np.abs(x - 0.5 * L) >= FAR_BAND_D * d) & (x >= c) & (x <= L - c)
        pf, pn = _block_profiles(f, far), _block_profiles(f, seam)
        phi, phi_e = _mean_err(pf["phi"])
        v, v_e = _mean_err(pf["v"])
        h = surface_height(z, phi)
        dz = z[1] - z[0]
        gd = np.gradient(pf["v"], dz, axis=1)
        res = dict(stopped=False, steady=bool(g.get("steady_reached", False)), geometry=dict(g),
                   z=z, h=h, theta=theta, phi=phi, phi_err=phi_e, v=v, v_err=v_e)
        res["gamma_dot"], res["gamma_dot_err"] = _mean_err(gd)
        # near the seam against far from it, in the bulk
        bulk = (z >= BULK[0] * h) & (z <= BULK[1] * h)
        vs = float(np.nanmax(v))
        vn, _ = _mean_err(pn["v"])
        phin, _ = _mean_err(pn["phi"])
        dv_b = np.nanmean(pn["v"][:, bulk] - pf["v"][:, bulk], axis=1)
        dphi_b = np.nanmean(pn["phi"][:, bulk] - pf["phi"][:, bulk], axis=1)
        res["seam"] = dict(v_near=vn, phi_near=phin,
                           dv_rel=_mean_err(dv_b / vs), dphi=_mean_err(dphi_b))
        if "sxz" in pf:
            self._stresses(res, pf, pn, f, far, z, theta, grav, rho_g, d, bulk)
        res["shapes"] = fit_shapes(z, v, h)
        res["phi_bulk"] = _mean_err(np.nanmean(pf["phi"][:, bulk], axis=1))
        return res

    def _stresses(self, res, pf, pn, f, far, z, theta, grav, rho_g, d, bulk):
        dz = z[1] - z[0]
        P_b, tau_b = -pf["szz"], -pf["sxz"]
        # exact: g cos θ ∫_z^∞ ρ dz' from each block's density: its φ times the window's mass
        # per unit disk area ρ/φ at the node (the sizes segregate: ρ/φ is not ρ_g everywhere),
        # integrated by the trapezoid rule from the grid's top (the reverse cumulative sum
        # less half the node's own cell: the sum alone counts ρ(z)·dz/2 too many)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(f.phi_mean > PHI_EMPTY_RHO, f.rho_mean / f.phi_mean, rho_g)
        rho_b = np.nanmean(f.phi_block[:, :, far] * ratio[None][:, :, far], axis=2)
        col = (np.cumsum(rho_b[:, ::-1], axis=1)[:, ::-1] - 0.5 * rho_b) * dz
        P_ex, tau_ex = grav * math.cos(theta) * col, grav * math.sin(theta) * col
        res["P"], res["P_err"] = _mean_err(P_b)
        res["tau"], res["tau_err"] = _mean_err(tau_b)
        res["P_exact"], _ = _mean_err(P_ex)
        res["tau_exact"], _ = _mean_err(tau_ex)
        with np.errstate(invalid="ignore", divide="ignore"):
            mu_b = tau_b / P_b
            I_b = np.gradient(pf["v"], dz, axis=1) * d / np.sqrt(np.maximum(P_b, 0) / rho_g)
        res["mu"], res["mu_err"] = _mean_err(mu_b)
        res["I"], res["I_err"] = _mean_err(I_b)
        res["mu_bulk"] = _mean_err(np.nanmean(mu_b[:, bulk], axis=1))
        res["I_bulk"] = _mean_err(np.nanmean(I_b[:, bulk], axis=1))
        res["P_ratio_bulk"] = _mean_err(np.nanmean(P_b[:, bulk] / P_ex[:, bulk], axis=1))
        res["tau_ratio_bulk"] = _mean_err(np.nanmean(tau_b[:, bulk] / tau_ex[:, bulk], axis=1))
        Pn = -pn["szz"]
        res["seam"]["P_ratio"] = _mean_err(np.nanmean(Pn[:, bulk] / P_b[:, bulk], axis=1))

    def summary(self):
        """The run's scalar results as {name: {value, uncertainty, unit}} (JSON-ready)."""
        r = self.results
        g = r["geometry"]
        d = float(g["d"])
        out = dict(theta_deg=_v(math.degrees(float(g["incline_angle"])), 0.0, "deg"),
                   thickness_asked_d=_v(float(g["thickness"]) / d, 0.0, "d"),
                   stopped=bool(r["stopped"]), steady=bool(r["steady"]))
        if r["stopped"]:
            return out
        V = math.sqrt(float(g["g"]) * d)
        out["h_d"] = _v(r["h"] / d, 0.5 * self.spacing_d, "d")
        out["v_surface"] = _v(float(np.nanmax(r["v"])) / V, float(np.nanmax(r["v_err"])) / V,
                              "sqrt(g d)")
        out["phi_bulk"] = _v(*r["phi_bulk"], "1")
        # slip on the base: the speed at the base's top (z = 0) over the surface speed
        v0 = float(np.interp(0.0, r["z"], r["v"]))
        out["v_base_relative"] = _v(v0 / float(np.nanmax(r["v"])), None, "1")
        for k in ("I_bulk", "mu_bulk", "P_ratio_bulk", "tau_ratio_bulk"):
            if k in r:
                out[k] = _v(*r[k], "1")
        out["tan_theta"] = _v(math.tan(float(g["incline_angle"])), 0.0, "1")
        out["ke_drift_record"] = _v(r.get("ke_drift", math.nan), None, "1")
        out["seam_dv_relative"] = _v(*r["seam"]["dv_rel"], "1")
        out["seam_dphi"] = _v(*r["seam"]["dphi"], "1")
        if "P_ratio" in r["seam"]:
            out["seam_P_ratio"] = _v(*r["seam"]["P_ratio"], "1")
        for name, s in r["shapes"].items():
            out[f"{name}_rms_relative"] = _v(s["rms_relative"], None, "1")
        return out


def _v(value, unc, unit):
    def clean(a):
        return None if a is None or not np.isfinite(a) else float(a)
    return dict(value=clean(float(value)), uncertainty=clean(None if unc is None else float(unc)),
                unit=unit)


# -------------------------------------------------------------------------- the fits


#: a parameter whose uncertainty exceeds this fraction of its value is not constrained
MAX_RELATIVE_ERROR = 1.0
#: a parameter within this fraction of its bounds' span of a bound is at it
AT_BOUND = 1e-6


class Fit(dict):
    """A fit's parameters, ``{name: (value, error)}``, with ``not_constrained``: the names
    of those the data cannot constrain, each with its reason (``{name: reason}``; empty
    for a fit that is a law)."""

    def __init__(self, params, not_constrained=None):
        super().__init__(params)
        self.not_constrained = dict(not_constrained or {})

    @property
    def constrained(self):
        return not self.not_constrained


def not_constrained(names, p, err, bounds=(-np.inf, np.inf)):
    """``{name: reason}`` for the parameters of a least-squares fit that its data do not
    constrain: an uncertainty not finite or above :data:`MAX_RELATIVE_ERROR` of the value,
    or a value at one of ``bounds`` (where the covariance means nothing)."""
    lo, hi = (np.broadcast_to(np.asarray(b, float), np.shape(p)) for b in bounds)
    out = {}
    for k, name in enumerate(names):
        v, e = float(p[k]), float(err[k])
        span = hi[k] - lo[k] if np.isfinite(hi[k] - lo[k]) else max(abs(v), 1.0)
        for b in (lo[k], hi[k]):
            if np.isfinite(b) and abs(v - b) <= AT_BOUND * span:
                out[name] = f"at its bound {b:g}"
        if name in out:
            continue
        if not np.isfinite(e):
            out[name] = "no uncertainty (singular fit)"
        elif e > MAX_RELATIVE_ERROR * abs(v):
            out[name] = (f"uncertainty {e:.2g} above {MAX_RELATIVE_ERROR:g}× its value "
                         f"{v:.3g}")
    return out


def _lsq(fun, x0, bounds=(-np.inf, np.inf), weighted=True):
    """least_squares with the covariance (JᵀJ)⁻¹·max(1, χ²_red); returns (p, errors, chi2_red).

    The residuals are weighted by the points' own uncertainties, so (JᵀJ)⁻¹ is the
    covariance those uncertainties give; it is scaled up by χ²_red when the points
    scatter more than their uncertainties say, never down (θ_stop's brackets, whose
    midpoints scatter far less than their widths, would otherwise shrink the errors
    below the brackets' own). Unweighted residuals (``weighted=False``: points without
    uncertainties, each counted as 1) say nothing of the scale: the covariance is then
    (JᵀJ)⁻¹·χ²_red, the points' own scatter (``curve_fit``'s default).
    """
    from scipy.optimize import least_squares

    res = least_squares(fun, x0, bounds=bounds)
    n, p = len(res.fun), len(res.x)
    dof = max(n - p, 1)
    chi2 = float(res.fun @ res.fun) / dof
    try:
        cov = np.linalg.inv(res.jac.T @ res.jac) * (max(1.0, chi2) if weighted else chi2)
        err = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        err = np.full(p, np.nan)
    return res.x, err, chi2


def mu_I(I, mu_s, mu_2, I_0):
    """μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I) (Jop et al. 2006)."""
    I = np.asarray(I, dtype=float)
    return mu_s + (mu_2 - mu_s) / (1.0 + I_0 / I)


def fit_mu_I(I, mu, I_err=None):
    """Fit μ_s, μ_2, I_0 to points (I, μ = tan θ); returns {name: (value, error)} and χ²_red.

    The error is in I (``I_err``; none: unweighted): each residual is divided by
    σ_I·|dμ/dI| at the previous fit (effective variance), floored at 1e-3 of μ.
    """
    I, mu = np.asarray(I, float), np.asarray(mu, float)
    if len(I) < 4:
        raise CoarseGrainError(f"μ(I) needs at least 4 flowing points, got {len(I)}")
    p0 = [float(mu.min()) - 0.02, float(mu.max()) + 0.1, float(np.median(I))]
    bounds = ([0.0, 0.0, 1e-6], [5.0, 10.0, 10.0])
    sig = np.ones_like(I)
    p = np.array(p0)
    for _ in range(2 if I_err is not None else 1):
        p, err, chi2 = _lsq(lambda q: (mu_I(I, *q) - mu) / sig, p, bounds,
                            weighted=I_err is not None)
        if I_err is not None:
            slope = (p[1] - p[0]) * p[2] / (I + p[2]) ** 2
            sig = np.maximum(np.abs(slope) * np.asarray(I_err, float), 1e-3 * mu)
    names = ("mu_s", "mu_2", "I_0")
    return Fit(zip(names, zip(p, err)), not_constrained(names, p, err, bounds)), chi2


def fit_linear_mu(I, mu, I_err=None):
    """Fit μ = μ_min + b·I (da Cruz et al. 2005); returns {name: (value, error)} and χ²_red."""
    I, mu = np.asarray(I, float), np.asarray(mu, float)
    if len(I) < 3:
        raise CoarseGrainError(f"the linear μ(I) needs at least 3 flowing points, got {len(I)}")
    sig = np.ones_like(I)
    p = np.array([float(mu.min()), 1.0])
    for _ in range(2 if I_err is not None else 1):
        p, err, chi2 = _lsq(lambda q: (q[0] + q[1] * I - mu) / sig, p, weighted=I_err is not None)
        if I_err is not None:
            sig = np.maximum(abs(p[1]) * np.asarray(I_err, float), 1e-3 * mu)
    names = ("mu_min", "b")
    return Fit(zip(names, zip(p, err)), not_constrained(names, p, err)), chi2


def fit_phi_I(I, phi, phi_err=None):
    """Fit φ = φ_max − a·I (da Cruz et al. 2005); returns {name: (value, error)} and χ²_red."""
    I, phi = np.asarray(I, float), np.asarray(phi, float)
    if len(I) < 3:
        raise CoarseGrainError(f"φ(I) needs at least 3 flowing points, got {len(I)}")
    sig = np.ones_like(I) if phi_err is None else np.maximum(np.asarray(phi_err, float), 1e-4)
    p, err, chi2 = _lsq(lambda q: (q[0] - q[1] * I - phi) / sig, [float(phi.max()), 0.1],
                        weighted=phi_err is not None)
    names = ("phi_max", "a")
    return Fit(zip(names, zip(p, err)), not_constrained(names, p, err)), chi2


def tan_theta_stop(h, tan1, tan2, ell):
    """Pouliquen's tan θ_stop(h) = tan θ_1 + (tan θ_2 − tan θ_1)/(1 + h/ℓ) (h, ℓ in d)."""
    return tan1 + (tan2 - tan1) / (1.0 + np.asarray(h, float) / ell)


def fit_h_stop_thick(h, theta_stop, theta_err):
    """Fit Pouliquen's law's thick-layer limit, tan θ_stop(h) = tan θ_1 + A/h (h ≫ ℓ, so that
    A = (tan θ_2 − tan θ_1)·ℓ, in d): the two parameters that θ_stop brackets of layers much
    thicker than ℓ constrain when θ_2 and ℓ apart are not; returns {theta_1 (rad), A (d)},
    χ²_red."""
    h, th = np.asarray(h, float), np.asarray(theta_stop, float)
    if len(h) < 3:
        raise CoarseGrainError(f"the thick-layer h_stop law needs at least 3 thicknesses, got "
                               f"{len(h)}")
    sig = np.maximum(np.asarray(theta_err, float) / np.cos(th) ** 2, 1e-4)
    t = np.tan(th)
    p, err, chi2 = _lsq(lambda q: (q[0] + q[1] / h - t) / sig, [float(t.min()), 1.0])
    th1 = math.atan(p[0])
    return Fit(dict(theta_1=(th1, err[0] * math.cos(th1) ** 2), A=(p[1], err[1])),
               not_constrained(("theta_1", "A"), p, err)), chi2


#: the thresholds tan θ_stop(h) of :func:`fit_stop_outcomes` (h in d): the non-local
#: fluidity's (:func:`tan_theta_stop_nonlocal`) and the thick limit of Pouliquen's law
STOP_LAWS = ("nonlocal", "pouliquen_thick")


def tan_theta_stop_nonlocal(h, mu_s, A):
    """The non-local granular fluidity's threshold of a layer h (d) thick on a rough base:
    tan θ_stop(h) = μ_s + (π·A/(2h))².

    Derivation (the model's dynamical form, as Kamrin & Henann, Soft Matter 11, 179, 2015
    use it for h_stop; the form of Henann & Kamrin, PNAS 110, 6730, 2013):
    t_0·∂g/∂t = A²d²·∇²g − (μ_s − μ)·g − b·√(ρ_s d²/P)·μ·g², g the fluidity (γ̇ = g·μ).
    In a uniform layer on an incline the stress ratio is μ = tan θ at every depth, so
    about the layer at rest (g = 0) the linear part is t_0·∂g/∂t = A²d²·∂²g/∂z² +
    (tan θ − μ_s)·g. With g = 0 on the rough base (z = 0) and ∂g/∂z = 0 at the free
    surface (z = h), its modes are sin((2k + 1)·π·z/(2h)); the first grows, and the
    layer flows, where tan θ − μ_s > (π·A·d/(2h))². (The boundary conditions are this
    derivation's choice: with ∂g/∂z = 0 at both ends no layer would hold above μ_s, with
    g = 0 at both the factor π/2 becomes π.)"""
    return mu_s + (math.pi * A / (2.0 * np.asarray(h, float))) ** 2


def _stop_threshold(law, h, q):
    if law == "nonlocal":
        return tan_theta_stop_nonlocal(h, q[0], q[1])
    return q[0] + q[1] / np.asarray(h, float)


def fit_stop_outcomes(h, theta, stopped, seeds, law="nonlocal", mu_s=None):
    """Maximum-likelihood fit of a threshold to every run's outcome, stopped or not.

    Each of the ``seeds`` runs at (h (d), θ (rad)) stops with the probability
    Φ((tan θ_stop(h) − tan θ)/σ): a threshold of one of :data:`STOP_LAWS` blurred by σ,
    the scatter of a finite layer's stopping angle from seed to seed (``stopped`` of them
    stopped). This uses the runs inside a bracket, which the brackets of
    :func:`fit_h_stop` leave out. ``law`` "nonlocal": parameters (μ_s, A, σ) of
    :func:`tan_theta_stop_nonlocal`, or (A, σ) with ``mu_s`` given (the dense law's);
    "pouliquen_thick": (tan θ_1, A, σ) of tan θ_1 + A/h.

    The errors are the inverse Fisher information of the binomial outcomes,
    Σ n·(∂p/∂q)(∂p/∂q)ᵀ/(p·(1 − p)), with ∂p/∂q by central differences. Returns
    (:class:`Fit`, {"log_likelihood", "aic", "runs"})."""
    from scipy.optimize import minimize
    from scipy.stats import norm

    if law not in STOP_LAWS:
        raise CoarseGrainError(f"unknown threshold law {law!r}: one of {', '.join(STOP_LAWS)}")
    h, t = np.asarray(h, float), np.tan(np.asarray(theta, float))
    k, n = np.asarray(stopped, float), np.asarray(seeds, float)
    if h.size < 3 or np.unique(h).size < 2:
        raise CoarseGrainError("the stop outcomes need runs at 2 thicknesses or more")
    fixed = mu_s is not None and law == "nonlocal"
    names = (("A", "sigma") if fixed else
             ("mu_s", "A", "sigma") if law == "nonlocal" else ("tan_theta_1", "A", "sigma"))

    def full(q):
        return np.concatenate([[mu_s], q]) if fixed else np.asarray(q)

    def prob(q):
        qq = full(q)
        return norm.cdf((_stop_threshold(law, h, qq[:2]) - t) / qq[2])

    def nll(q):
        qq = full(q)
        z = (_stop_threshold(law, h, qq[:2]) - t) / qq[2]
        return -float(np.sum(k * norm.logcdf(z) + (n - k) * norm.logcdf(-z)))

    bounds = ([(0.0, 50.0), (1e-4, 0.5)] if fixed else [(0.0, 2.0), (0.0, 50.0), (1e-4, 0.5)])
    # starts on a grid: the likelihood has flat valleys (μ_s against A, A against σ)
    firsts = [None] if fixed else list(np.linspace(t.min() - 0.1, t.min(), 6))
    best = None
    for f0 in firsts:
        for a0 in (0.3, 1.0, 3.0):
            for s0 in (0.005, 0.02):
                start = [a0, s0] if fixed else [f0, a0, s0]
                r = minimize(nll, start, method="L-BFGS-B", bounds=bounds)
                if best is None or r.fun < best.fun:
                    best = r
    q = best.x
    p = np.clip(prob(q), 1e-12, 1 - 1e-12)
    J = np.empty((h.size, q.size))
    for j in range(q.size):
        step = 1e-6 * max(abs(q[j]), 1e-3)
        up, dn = q.copy(), q.copy()
        up[j] += step
        dn[j] -= step
        J[:, j] = (prob(up) - prob(dn)) / (2 * step)
    info = (J * (n / (p * (1 - p)))[:, None]).T @ J
    try:
        err = np.sqrt(np.maximum(np.diag(np.linalg.inv(info)), 0.0))
    except np.linalg.LinAlgError:
        err = np.full(q.size, np.nan)
    lo, hi = zip(*bounds)
    fit = Fit(dict(zip(names, zip(q.tolist(), err.tolist()))),
              not_constrained(names, q, err, (np.array(lo), np.array(hi))))
    ll = -float(best.fun)
    return fit, {"log_likelihood": ll, "aic": 2 * q.size - 2 * ll, "runs": int(n.sum())}


def fit_h_stop(h, theta_stop, theta_err):
    """Fit θ_1, θ_2 (rad) and ℓ (d) to θ_stop(h) brackets; returns {name: (value, error)}, χ²_red."""
    h, th = np.asarray(h, float), np.asarray(theta_stop, float)
    if len(h) < 3:
        raise CoarseGrainError(f"Pouliquen's h_stop law needs at least 3 thicknesses, got {len(h)}")
    sig = np.maximum(np.asarray(theta_err, float) / np.cos(th) ** 2, 1e-4)
    t = np.tan(th)
    bounds = ([0.0, 0.0, 1e-3], [3.0, 10.0, 1e3])
    p, err, chi2 = _lsq(lambda q: (tan_theta_stop(h, *q) - t) / sig,
                        [float(t.min()) - 0.02, float(t.max()) + 0.1, 2.0], bounds)
    th1, th2 = math.atan(p[0]), math.atan(p[1])
    # judged on the fitted tangents (the angles' errors are the same relative to them up to
    # cos²: θ_2 = 84 ± 3346° is tan θ_2 = 9.6 ± 10^3)
    return Fit(dict(theta_1=(th1, err[0] * math.cos(th1) ** 2),
                    theta_2=(th2, err[1] * math.cos(th2) ** 2), ell=(p[2], err[2])),
               not_constrained(("theta_1", "theta_2", "ell"), p, err, bounds)), chi2
