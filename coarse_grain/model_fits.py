"""Fits of the BCRE parameters v_d and γ to coarse-grained data (pure array functions).

The continuum models (docs/design.md, "continuum/") share the mass balance of the
rolling layer, in the fixed frame (x uphill, R the vertical thickness, q the
x-flux of rolling grains, negative downhill, a bulk-equivalent flux in m²/s):

    ∂R/∂t + ∂q/∂x = E,      BCRE: q = −v_d·R,  E = γ·R·(θ − θ_n)

(Aradian, Raphaël & de Gennes 2002, eqs. (1)-(3)). Two fits measure the two
parameters that the DEM stage does not calibrate otherwise:

* :func:`fit_vd`: q = −v_d·R through the origin, over the points (x, t) of a
  rolling layer (a steady heap: its flux against its thickness, or the feed flux
  Q against R by mass balance);
* :func:`fit_gamma`: γ (and optionally θ_n) from the balance above, written in
  its time-integrated form per column (see :func:`fit_gamma` for why).

Both use ``scipy.optimize.least_squares``. The uncertainty of a fit is the
larger of (i) the Jacobian estimate, (JᵀJ)⁻¹ scaled by the residual variance
Σr²/(n − p), right for independent residuals, and (ii) a moving-block bootstrap
(v_d: whole frames resampled in blocks of consecutive ones, so residuals
correlated within a frame or over neighbouring frames are accounted for; γ:
whole columns in blocks of adjacent ones, since its time integrals correlate a
column's residuals along time); both are recorded. Measured on solver-made data
(tests/test_model_fits.py) the reported σ of v_d and γ matches the scatter over
noise realisations within 1.5; that of a fitted θ_n is about 2x conservative. Each fit returns a frozen :class:`ModelFit` whose :meth:`ModelFit.entry`
and ``method`` are ready for ``calibration.json``.

:func:`rolling_flux` computes the flux from the fields (∫ φ·u_x dz / φ_bulk above
the interface) and :func:`fit_directory` applies the fits to a coarse-graining
output directory (``fields.h5``) of a heap or an avalanche.

This module must not import :mod:`continuum` (the tests use the solver to make
data with known parameters).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from coarse_grain.errors import CoarseGrainError

#: bootstrap defaults: resamples, and the seed (fixed: a fit is reproducible)
N_BOOT = 200
BOOT_SEED = 0
#: heap: the part of the slope fitted, from the foot, in units of the base length
#: (the feed zone by the wall and the last grains before the foot are left out;
#: the same region as the heap comparison, runs.compare.heap.HEAP_REGION)
HEAP_REGION = (0.2, 0.8)
#: avalanche: the central fraction of the pile's columns fitted, running-median
#: window (τ in time, d in x) against failed interface fits, and the span (d) of the
#: local slope of the static height
AVALANCHE_REGION = (0.1, 0.9)
SMOOTH_TAU = 3.0
SMOOTH_X_D = 1.0
SLOPE_SPAN_D = 4.0


@dataclass(frozen=True)
class ModelFit:
    """One fitted parameter.

    Attributes
    ----------
    parameter, unit : str
        Its name (``"v_d"``, ``"gamma"``) and SI unit.
    value, uncertainty : float
        The fit and its one-sigma uncertainty (the larger of the two estimates).
    uncertainty_jacobian, uncertainty_bootstrap : float
        The two estimates (NaN if the bootstrap had fewer than 3 blocks).
    residual_rms : float
        √(Σr²/(n − p)), in the unit of the fitted quantity (stated in ``method``).
    n_points : int
        Points (x, t) fitted.
    window : dict
        The x range (m), the t range (s), frames and columns used.
    method : dict
        Data, model, window, residual and uncertainty definitions, JSON-able.
    others : dict
        Other parameters fitted with it: name -> (value, uncertainty, unit).
    """

    parameter: str
    value: float
    uncertainty: float
    unit: str
    uncertainty_jacobian: float
    uncertainty_bootstrap: float
    residual_rms: float
    n_points: int
    window: dict
    method: dict
    others: dict = field(default_factory=dict)

    def entry(self):
        """``{"value", "uncertainty", "unit"}`` of ``calibration.json``."""
        return {"value": float(self.value), "uncertainty": float(self.uncertainty),
                "unit": self.unit}

    def dimensionless(self, d, g):
        """(value, uncertainty) in units of √(g·d) for v_d, of √(g/d) for γ."""
        scale = {"v_d": math.sqrt(g * d), "gamma": math.sqrt(g / d)}[self.parameter]
        return self.value / scale, self.uncertainty / scale


# --------------------------------------------------------------------------- checks
def _array(name, a):
    a = np.asarray(a, dtype=np.float64)
    if np.any(np.isinf(a)):
        raise CoarseGrainError(f"{name} holds infinite values")
    return a


def _same_shape(**arrays):
    shapes = {k: np.shape(v) for k, v in arrays.items() if v is not None}
    if len(set(shapes.values())) > 1:
        raise CoarseGrainError("arrays of different shapes: "
                               + ", ".join(f"{k} {s}" for k, s in shapes.items()))


def _frames_of(shape):
    """Frame index of every point of a (t, x) array (a 1-D array: one frame per point)."""
    if len(shape) == 2:
        return np.repeat(np.arange(shape[0]), shape[1])
    return np.arange(shape[0]) if len(shape) == 1 else np.zeros(0, dtype=int)


# --------------------------------------------------------------------------- least squares
def _solve(fun, x0):
    """``least_squares(fun, x0)``: (parameters, Jacobian covariance, residuals, dof)."""
    res = least_squares(fun, np.asarray(x0, dtype=np.float64), method="lm", x_scale="jac")
    r = res.fun
    return res.x, res.jac, r


def _covariance(jac, r, dof):
    s2 = float(np.sum(r**2)) / dof
    try:
        return np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        raise CoarseGrainError("the fit is degenerate (singular Jacobian): the data do not "
                               "determine the parameters (e.g. θ_n with a uniform θ)") from None


def block_bootstrap(frames, refit, *, block_length=None, n_boot=N_BOOT, seed=BOOT_SEED):
    """Moving-block bootstrap over labels: the standard deviation of ``refit`` (p,).

    Parameters
    ----------
    frames : (n,) int
        Label of each point (its frame, or its column): blocks of consecutive
        labels are resampled whole.
    refit : callable
        ``refit(idx) -> (p,) array``: the fit on the points ``idx`` (with repeats).
    block_length : int or None
        Consecutive labels per block; None: round(n_labels^(1/3)), at least 1.

    Returns (std (p,), or None if fewer than 3 block positions fit, block_length).
    """
    uniq = np.unique(frames)
    nf = uniq.size
    ell = max(1, int(round(nf ** (1.0 / 3.0)))) if block_length is None else int(block_length)
    n_blocks = int(math.ceil(nf / ell))
    if nf - ell + 1 < 3 or n_blocks < 2:
        return None, ell
    rank = np.searchsorted(uniq, frames)
    by_frame = [np.flatnonzero(rank == k) for k in range(nf)]
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_boot):
        starts = rng.integers(0, nf - ell + 1, size=n_blocks)
        idx = np.concatenate([by_frame[s + j] for s in starts for j in range(ell)])
        out.append(refit(idx))
    return np.std(np.array(out), axis=0, ddof=1), ell


def _uncertainties(cov, boot):
    jac = np.sqrt(np.diag(cov))
    if boot is None:
        return jac, np.full_like(jac, np.nan), jac
    return jac, boot, np.maximum(jac, boot)


def _window(x, t, frames, cols):
    w = {"n_frames": int(np.unique(frames).size), "n_columns": int(np.unique(cols).size)}
    if x is not None and cols.size:
        xs = np.asarray(x, dtype=np.float64)[cols]
        w["x_m"] = [float(xs.min()), float(xs.max())]
    if t is not None and frames.size:
        ts = np.asarray(t, dtype=np.float64)[frames]
        w["t_s"] = [float(ts.min()), float(ts.max())]
    return w


# --------------------------------------------------------------------------- v_d
def fit_vd(R, q, *, x=None, t=None, sigma=None, residual="q", R_min=0.0, min_points=3,
           block_length=None, n_boot=N_BOOT, data=""):
    """v_d from q = −v_d·R (a line through the origin), by least squares.

    Parameters
    ----------
    R : (t, x) or (n,) array
        Vertical rolling thickness (m); NaN (or ≤ ``R_min``) where there is no
        rolling layer: such points are left out.
    q : array like R, or a float
        x-flux of rolling grains, bulk-equivalent (m²/s, negative downhill, the
        continuum's convention); a float is a flux known everywhere (the feed
        flux −Q of a steady heap). Must be finite wherever R is a layer.
    x, t : (x,), (t,) arrays, optional
        Positions (m) and times (s) of a (t, x) R, for the recorded window.
    sigma : array like R, optional
        One-sigma noise of the fitted quantity per point (weights 1/σ²).
    residual : {"q", "R"}
        Which side carries the noise: "q" fits q against R (r = q + v_d·R, m²/s);
        "R" fits R against q (r = R + q/v_d, m), right when q is known exactly
        (the feed flux) and R is noisy: it avoids the bias (σ_R/R)² of "q".
    R_min : float
        Points with R ≤ R_min (m) are not a rolling layer.

    Returns
    -------
    ModelFit
        ``parameter = "v_d"`` (m/s). The bootstrap resamples whole frames of a
        (t, x) input (blocks of consecutive ones).
    """
    R = _array("R", R)
    q = _array("q", np.broadcast_to(q, R.shape) if np.ndim(q) == 0 else q)
    sig = None if sigma is None else _array("sigma", sigma)
    _same_shape(R=R, q=q, sigma=sig)
    if residual not in ("q", "R"):
        raise CoarseGrainError(f"residual must be 'q' or 'R', got {residual!r}")
    layer = np.isfinite(R) & (R > R_min)
    if not layer.any():
        raise CoarseGrainError("no rolling layer: no point with a finite R > R_min")
    if not np.all(np.isfinite(q[layer])):
        raise CoarseGrainError("the flux q is not finite at some points of the rolling layer")
    frames_all = _frames_of(R.shape)
    cols_all = (np.tile(np.arange(R.shape[1]), R.shape[0]) if R.ndim == 2
                else np.arange(R.size))
    sel = np.flatnonzero(layer.ravel())
    if sel.size < min_points:
        raise CoarseGrainError(f"too few points to fit v_d: {sel.size} in the rolling layer, "
                               f"need {min_points}")
    Rf, qf = R.ravel()[sel], q.ravel()[sel]
    wf = np.ones_like(Rf) if sig is None else 1.0 / sig.ravel()[sel]
    if not np.all(np.isfinite(wf) & (wf > 0)):
        raise CoarseGrainError("sigma must be positive and finite in the rolling layer")
    v0 = -float(np.sum(Rf * qf) / np.sum(Rf * Rf))
    if not v0 > 0:
        raise CoarseGrainError("the flux runs uphill (q > 0 on average): pass q in the "
                               "continuum's convention, negative downhill")

    def resid(idx):
        Ri, qi, wi = Rf[idx], qf[idx], wf[idx]
        if residual == "q":
            return lambda p: wi * (qi + p[0] * Ri)
        return lambda p: wi * (Ri + qi / p[0])

    all_idx = np.arange(sel.size)
    p, jac, r = _solve(resid(all_idx), [v0])
    dof = sel.size - 1
    cov = _covariance(jac, r, dof)
    boot, ell = block_bootstrap(frames_all[sel], lambda idx: _solve(resid(idx), p)[0],
                                block_length=block_length, n_boot=n_boot)
    u_jac, u_boot, u = _uncertainties(cov, boot)
    rms = float(np.sqrt(np.sum((r / wf) ** 2) / dof))
    unit_r = "m2 s-1" if residual == "q" else "m"
    window = _window(x, t, frames_all[sel], cols_all[sel])
    method = {
        "data": data or "R and q given as arrays",
        "model": "q = -v_d R (BCRE flux), a line through the origin",
        "fit": f"scipy.optimize.least_squares, residual {'q + v_d R' if residual == 'q' else 'R + q/v_d'}"
               + ("" if sig is None else ", weighted by 1/sigma"),
        "points": "every (x, t) point with a finite R > R_min",
        "R_min_m": float(R_min), "n_points": int(sel.size), "window": window,
        "residual_rms": rms, "residual_unit": unit_r,
        "residual_rms_relative": rms / (float(np.mean(np.abs(qf))) if residual == "q"
                                        else float(np.mean(Rf))),
        "uncertainty": "max of the Jacobian covariance (scaled by the residual variance) and "
                       "a moving-block bootstrap over frames",
        "uncertainty_jacobian": float(u_jac[0]), "uncertainty_bootstrap": float(u_boot[0]),
        "bootstrap": {"n_boot": int(n_boot), "block_frames": int(ell), "seed": BOOT_SEED},
    }
    return ModelFit("v_d", float(p[0]), float(u[0]), "m s-1", float(u_jac[0]), float(u_boot[0]),
                    rms, int(sel.size), window, method)


# --------------------------------------------------------------------------- γ
def _segments(ok):
    """Runs of consecutive True frames per column of ``ok`` (t, x): list of (col, k0, k1)."""
    out = []
    for j in range(ok.shape[1]):
        col = np.concatenate([[False], ok[:, j], [False]])
        edges = np.flatnonzero(np.diff(col.astype(np.int8)))
        for k0, k1 in zip(edges[::2], edges[1::2]):
            if k1 - k0 >= 2:
                out.append((j, int(k0), int(k1)))
    return out


def _cumulative(f, t):
    """∫_{t0}^{t_k} f dt by the trapezoid rule along axis 0 (0 at k = 0)."""
    inc = 0.5 * (f[1:] + f[:-1]) * np.diff(t)[:, None] if f.ndim == 2 else \
        0.5 * (f[1:] + f[:-1]) * np.diff(t)
    return np.concatenate([np.zeros_like(f[:1]), np.cumsum(inc, axis=0)])


def _integral_form(t, R, theta, dqdx, segs):
    """Per segment, centred: A = R + ∫∂q/∂x dt, P = ∫R·θ dt, S = ∫R dt; points (frame, col)."""
    A, P, S, fr, co = [], [], [], [], []
    for j, k0, k1 in segs:
        tt = t[k0:k1]
        r, th = R[k0:k1, j], theta[k0:k1, j]
        a = r + (_cumulative(dqdx[k0:k1, j], tt) if dqdx is not None else 0.0)
        pp, ss = _cumulative(r * th, tt), _cumulative(r, tt)
        for arr, lst in ((a, A), (pp, P), (ss, S)):
            lst.append(arr - arr.mean())
        fr.append(np.arange(k0, k1))
        co.append(np.full(k1 - k0, j))
    return [np.concatenate(v) for v in (A, P, S, fr, co)]


def fit_gamma(t, x, R, theta, theta_n=None, q=None, *, fit_theta_n=False, min_points=5,
              block_length=None, n_boot=N_BOOT, data=""):
    """γ (and optionally θ_n) from ∂R/∂t + ∂q/∂x = γ·R·(θ − θ_n), by least squares.

    The balance is integrated in time along each column, from the first frame of
    each run of usable frames (a segment):

        R(x, t) + ∫ ∂q/∂x dt − c(x) = γ·∫ R·(θ − θ_n) dt

    with one constant c per segment (R at its start), eliminated by centring. The
    residual is then in metres, a thickness to compare with the noise of R (a
    model that does not fit shows as a residual well above it). Differentiating
    noisy frames instead (the literal E = ∂R/∂t + ∂q/∂x against R·(θ − θ_n))
    makes the residuals of successive frames anti-correlated and the Jacobian
    uncertainty too large by about √(frames).

    Parameters
    ----------
    t : (t,) array
        Times of the frames (s), increasing.
    x : (x,) array
        Column positions (m), increasing (for ∂q/∂x).
    R : (t, x) array
        Vertical rolling thickness (m): 0 where a column is at rest, NaN where
        it is not to be used (a point is usable where R, θ, and ∂q/∂x are finite).
    theta : (t, x) array
        Slope angle of the static phase (rad).
    theta_n : float
        Neutral angle (rad): fixed, or the initial guess when ``fit_theta_n``
        (None: the median θ of the usable points).
    q : (t, x) array or None
        x-flux of rolling grains (m²/s, negative downhill); None: the flux
        divergence is neglected (a uniform layer).
    fit_theta_n : bool
        Fit θ_n with γ (needs θ to vary in the data).

    Returns
    -------
    ModelFit
        ``parameter = "gamma"`` (1/s); ``others["theta_n"]`` (rad) when fitted.
    """
    t = _array("t", t)
    x = _array("x", x)
    R = _array("R", R)
    theta = _array("theta", theta)
    qa = None if q is None else _array("q", q)
    _same_shape(R=R, theta=theta, q=qa)
    if R.ndim != 2 or R.shape != (t.size, x.size):
        raise CoarseGrainError(f"R of shape {R.shape} does not match (t, x) = ({t.size}, {x.size})")
    if t.size < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise CoarseGrainError("t must hold at least 2 finite, increasing times")
    if theta_n is None and not fit_theta_n:
        raise CoarseGrainError("theta_n is needed unless fit_theta_n=True")
    dqdx = None if qa is None else np.gradient(qa, x, axis=1)
    ok = np.isfinite(R) & np.isfinite(theta) & (R >= 0)
    if dqdx is not None:
        ok &= np.isfinite(dqdx)
    if not np.any(ok & (R > 0)):
        raise CoarseGrainError("no rolling layer: no usable point with R > 0")
    segs = _segments(ok)
    n = sum(k1 - k0 for _, k0, k1 in segs)
    n_par = 2 if fit_theta_n else 1
    if n - len(segs) - n_par < min_points:
        raise CoarseGrainError(f"too few points to fit gamma: {n} usable points in "
                               f"{len(segs)} runs of >= 2 frames, need {min_points} degrees "
                               "of freedom after one constant per run")
    A, P, S, fr, co = _integral_form(t, R, theta, dqdx, segs)
    th0 = float(np.median(theta[ok])) if theta_n is None else float(theta_n)
    X0 = P - th0 * S
    g0 = float(np.sum(A * X0) / np.sum(X0 * X0)) if np.any(X0) else 0.0

    def resid(idx):
        a, pp, ss = A[idx], P[idx], S[idx]
        if fit_theta_n:
            return lambda p: a - p[0] * (pp - p[1] * ss)
        return lambda p: a - p[0] * (pp - th0 * ss)

    start = [g0, th0] if fit_theta_n else [g0]
    p, jac, r = _solve(resid(np.arange(A.size)), start)
    dof = A.size - len(segs) - n_par
    cov = _covariance(jac, r, dof)
    # the unit of the bootstrap is the column: the time integrals correlate the
    # residuals of a run (noise of θ and q accumulates along it); adjacent columns
    # go together in blocks (a kernel correlates neighbours)
    boot, ell = block_bootstrap(co, lambda idx: _solve(resid(idx), p)[0],
                                block_length=block_length, n_boot=n_boot)
    u_jac, u_boot, u = _uncertainties(cov, boot)
    rms = float(np.sqrt(np.sum(r**2) / dof))
    window = _window(x, t, fr, co)
    others = {"theta_n": (float(p[1]), float(u[1]), "rad")} if fit_theta_n else {}
    method = {
        "data": data or "R, theta (and q) given as arrays",
        "model": "dR/dt + dq/dx = gamma R (theta - theta_n) (BCRE exchange)",
        "form": "integrated in time per column from the start of each run of usable frames: "
                "R + int dq/dx dt - c = gamma int R (theta - theta_n) dt, one c per run "
                "(eliminated by centring); trapezoid rule",
        "flux_divergence": "neglected (q not given)" if qa is None else "np.gradient of q in x",
        "theta_n": ({"fitted": True, "value_rad": float(p[1]), "uncertainty_rad": float(u[1])}
                    if fit_theta_n else {"fitted": False, "value_rad": th0}),
        "fit": "scipy.optimize.least_squares",
        "n_points": int(A.size), "n_runs": len(segs), "window": window,
        "residual_rms": rms, "residual_unit": "m",
        "residual_rms_relative": rms / float(np.mean(np.abs(R[ok]))),
        "uncertainty": "max of the Jacobian covariance (scaled by the residual variance) and "
                       "a moving-block bootstrap over columns",
        "uncertainty_jacobian": float(u_jac[0]), "uncertainty_bootstrap": float(u_boot[0]),
        "bootstrap": {"n_boot": int(n_boot), "unit": "columns (whole runs of frames)",
                      "block_columns": int(ell), "seed": BOOT_SEED},
    }
    return ModelFit("gamma", float(p[0]), float(u[0]), "s-1", float(u_jac[0]), float(u_boot[0]),
                    rms, int(A.size), window, method, others)


# --------------------------------------------------------------------------- from the fields
def rolling_flux(z, phi, u_x, z_i, phi_bulk):
    """Bulk-equivalent x-flux of the rolling grains, q = ∫_{z_i} φ·u_x dz / φ_bulk (m²/s).

    The integral runs over each column from the interface z_i to the top of the
    grid: the kernel smears the free surface over ~w, so the grains above the
    half-φ surface z_s belong to the layer too (its mass ∫_{z_i} φ dz/φ_bulk is
    then the layer's bulk-equivalent thickness, close to R = z_s − z_i). The node
    straddling z_i counts for the fraction of its cell above z_i. Divided by the
    bulk packing fraction, q is the flux of the continuum models, whose R is a
    bulk-equivalent thickness (their mass h + R is conserved).

    Parameters
    ----------
    z : (z,) array
        Node heights (m), uniform spacing.
    phi, u_x : (..., z, x) arrays
        Packing fraction and x-velocity relative to the static phase (m/s) of a
        frame or of a time average (NaN velocity where no grain: no flux).
    z_i : (..., x) array
        Interface height (m); NaN where there is no rolling layer (q is NaN).
    phi_bulk : float
        Bulk packing fraction.

    Returns
    -------
    (..., x) array, m²/s (negative downhill).
    """
    z = np.asarray(z, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    u_x = np.asarray(u_x, dtype=np.float64)
    z_i = np.asarray(z_i, dtype=np.float64)
    if phi.shape != u_x.shape or phi.shape[-2] != z.size or z_i.shape != phi.shape[:-2] + phi.shape[-1:]:
        raise CoarseGrainError(f"rolling_flux: phi {phi.shape}, u_x {u_x.shape}, z_i {z_i.shape} "
                               f"and {z.size} z nodes do not match")
    if not (math.isfinite(phi_bulk) and phi_bulk > 0):
        raise CoarseGrainError(f"phi_bulk must be positive, got {phi_bulk!r}")
    dz = float(z[1] - z[0])
    # fraction of each node's cell [z - dz/2, z + dz/2] above the interface
    above = np.clip((z[:, None] + 0.5 * dz - z_i[..., None, :]) / dz, 0.0, 1.0)
    flux = np.nan_to_num(phi * u_x) * above
    q = flux.sum(axis=-2) * dz / float(phi_bulk)
    return np.where(np.isfinite(z_i), q, np.nan)


def _trajectory_geometry(fields, cg_dir):
    """The trajectory's geometry (feed flux, tilt time, base length) if it can be read."""
    candidates = [fields.method.get("trajectory"), Path(cg_dir).parent / "dem" / "trajectory.h5"]
    for p in candidates:
        if p and Path(p).is_file():
            from dem.h5md import TrajectoryReader

            with TrajectoryReader(p) as tr:
                return dict(tr.geometry)
    return {}


def _central_columns(x, have, region, base):
    """Columns of ``have`` in ``region`` × base = (x0, length), or the central span of ``have``."""
    if base is not None:
        x0, length = base
        return have & (x >= x0 + region[0] * length) & (x <= x0 + region[1] * length)
    xs = x[have]
    if xs.size == 0:
        return have
    lo, span = xs.min(), xs.max() - xs.min()
    return have & (x >= lo + region[0] * span) & (x <= lo + region[1] * span)


def heap_data(fields, geometry, region=HEAP_REGION, smooth_tau=SMOOTH_TAU,
              smooth_x_d=SMOOTH_X_D):
    """(x, t, R, q, info) of a steady heap: per frame R and the flux above z_i.

    R (t, x) is the fields' per-frame vertical thickness z_s − z_i (NaN where no
    rolling layer), clipped to [0, z_s − base_z]; q (t, x) :func:`rolling_flux` of
    each frame; both are running medians over ``smooth_tau`` τ and ``smooth_x_d``
    d. Only the columns of ``region`` (fractions of the base length from the
    foot) are kept.
    """
    from coarse_grain.surface import bulk_phi

    layer = fields.layer or {}
    if "R" not in layer or "z_i" not in layer:
        raise CoarseGrainError("fields.h5 has no per-frame layer (R, z_i): coarse-grain it again")
    phi_bulk = bulk_phi(fields.phi_mean)
    base = None
    if "base_length" in geometry:
        base = (float(geometry.get("foot_x", 0.0)), float(geometry["base_length"]))
    have = np.any(np.isfinite(layer["R"]), axis=0)
    cols = _central_columns(fields.x, have, region, base)
    if not cols.any():
        raise CoarseGrainError("no rolling layer in the heap's fitted region")
    q = rolling_flux(fields.z, fields.phi, fields.u_rel_x, layer["z_i"], phi_bulk)
    z_top = np.asarray(layer["z_s"]) - float(geometry.get("base_z", -np.inf))
    with np.errstate(invalid="ignore"):
        R = np.clip(np.asarray(layer["R"], dtype=np.float64), 0.0, z_top)
    n_t, n_x, smooth = _smoothing(fields, fields.t, smooth_tau, smooth_x_d)
    R, q = (_smooth(a[:, cols], n_t, n_x) for a in (R, q))
    info = {"phi_bulk": phi_bulk, "region": list(region),
            "region_of": "base length from the foot" if base else "the flowing columns' span",
            "smoothing": smooth}
    return fields.x[cols], fields.t, R, q, info


def _smooth(f, n_t, n_x):
    """Running median over n_t frames and n_x columns (made odd), NaN ignored (a new array).

    A window holding only NaN stays NaN; the windows are cut at the edges.
    """
    import warnings

    nt, nx = max(1, int(n_t)) | 1, max(1, int(n_x)) | 1
    f = np.asarray(f, dtype=np.float64)
    pad = np.pad(f, ((nt // 2, nt // 2), (nx // 2, nx // 2)), constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(pad, (nt, nx))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows
        return np.nanmedian(win, axis=(-2, -1))


def _smoothing(fields, t, smooth_tau, smooth_x_d):
    """Window sizes (frames, columns) of the running median, and their record."""
    d, g = float(fields.geometry["d"]), float(fields.geometry["g"])
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n_t = int(round(smooth_tau * math.sqrt(d / g) / dt))
    n_x = int(round(smooth_x_d * d / float(fields.x[1] - fields.x[0])))
    return n_t, n_x, {"running_median_tau": smooth_tau, "running_median_d": smooth_x_d,
                      "frames": max(1, n_t) | 1, "columns": max(1, n_x) | 1,
                      "why": "a failed per-frame interface fit gives outliers of tens of d"}


def avalanche_data(fields, geometry, *, window="growth", region=AVALANCHE_REGION,
                   smooth_tau=SMOOTH_TAU, smooth_x_d=SMOOTH_X_D, slope_span_d=SLOPE_SPAN_D):
    """(t, x, R, θ, q, info) of an avalanche from its tilt, smoothed, over ``window``.

    Per frame (the fixed frame, gravity along −z): R = z_s − z_i where a rolling
    layer is found, 0 in a column at rest, clipped to [0, z_s − z_base] (z_base =
    x·tan a, the tilted base; a failed interface fit can put z_i below it); the
    static height h = z_s − R; q = :func:`rolling_flux` above z_s − R. R, h and q
    are running medians over ``smooth_tau`` τ and ``smooth_x_d`` d (against
    failed interface fits); θ = arctan of the slope of h, a linear
    Savitzky-Golay derivative over ``slope_span_d`` d. Columns: those holding
    grains in every frame after the tilt, the central ``region`` of their span.
    ``window``: "growth" (from the tilt to the frame of the largest mean R, the
    growing layer), "all" (to the end of the record) or (t0, t1) s after the tilt.
    """
    from scipy.signal import savgol_filter

    from coarse_grain.surface import bulk_phi

    layer = fields.layer or {}
    if "R" not in layer or "z_s" not in layer:
        raise CoarseGrainError("fields.h5 has no per-frame layer (R, z_s): coarse-grain it again")
    d = float(fields.geometry["d"])
    t_tilt = float(geometry.get("tilt_time", fields.t[0]))
    k0 = int(np.searchsorted(fields.t, t_tilt - 1e-9))
    if len(fields.t) - k0 < 3:
        raise CoarseGrainError(f"fewer than 3 frames after the tilt at t = {t_tilt:g} s")
    z_s = np.asarray(layer["z_s"])[k0:]
    R = np.asarray(layer["R"])[k0:]
    z_base = fields.x * math.tan(-float(fields.geometry.get("gravity_angle", 0.0)))
    with np.errstate(invalid="ignore"):
        R = np.where(np.isfinite(R), R, 0.0)
        R = np.clip(R, 0.0, np.maximum(z_s - z_base, 0.0))
    cols = _central_columns(fields.x, np.all(np.isfinite(z_s), axis=0), region, None)
    if cols.sum() < 3:
        raise CoarseGrainError("fewer than 3 columns hold grains in every frame after the tilt")
    q = rolling_flux(fields.z, fields.phi[k0:], fields.u_rel_x[k0:], z_s - R, bulk_phi(fields.phi_mean))
    t = fields.t[k0:] - t_tilt
    dx = float(fields.x[1] - fields.x[0])
    n_t, n_x, smooth = _smoothing(fields, t, smooth_tau, smooth_x_d)
    R, q, z_s = (_smooth(a[:, cols], n_t, n_x) for a in (R, q, z_s))
    h = z_s - R
    span = max(3, int(round(slope_span_d * d / dx)) | 1)
    theta = np.arctan(savgol_filter(h, span, 1, deriv=1, delta=dx, axis=1, mode="interp"))
    frames = _avalanche_window(t, R, window)
    info = {"t_tilt_s": t_tilt, "window": window if isinstance(window, str) else list(window),
            "region": list(region), "smoothing": smooth,
            "theta": f"arctan of the Savitzky-Golay slope of h over {slope_span_d:g} d",
            "R_definition": "z_s - z_i in a flowing column, 0 at rest, clipped to the base"}
    return t[frames], fields.x[cols], R[frames], theta[frames], q[frames], info


def _avalanche_window(t, R, window):
    if window == "growth":
        k1 = int(np.argmax(np.mean(R, axis=1)))
        return slice(0, max(k1 + 1, 3))
    if window == "all":
        return slice(0, len(t))
    try:
        t0, t1 = (float(v) for v in window)
    except (TypeError, ValueError):
        raise CoarseGrainError(f"window must be 'growth', 'all' or (t0, t1), got {window!r}") from None
    idx = np.flatnonzero((t >= t0) & (t <= t1))
    if idx.size < 3:
        raise CoarseGrainError(f"the window [{t0:g}, {t1:g}] s after the tilt holds {idx.size} frames")
    return slice(int(idx[0]), int(idx[-1]) + 1)


def _theta_n(theta_n, calibration):
    if theta_n is not None:
        return float(theta_n), "given"
    if calibration is None:
        return None, None
    import json

    cal = json.loads(Path(calibration).read_text())
    try:
        return math.radians(float(cal["theta_n"]["value"])), str(calibration)
    except (KeyError, TypeError, ValueError):
        raise CoarseGrainError(f"{calibration}: no numeric theta_n value") from None


def fit_directory(cg_dir, kind=None, *, theta_n=None, calibration=None, fit_theta_n=False,
                  window="growth", geometry=None):
    """Fit v_d (a heap) or γ (an avalanche) to ``cg_dir/fields.h5``; {name: ModelFit}.

    Parameters
    ----------
    cg_dir : path
        A coarse-graining output directory (or its ``fields.h5``).
    kind : {"heap", "avalanche"} or None
        None: the fields' geometry kind.
    theta_n, calibration : float (rad) or path, optional
        θ_n for γ: given, or the ``theta_n`` (deg) of a ``calibration.json`` (the
        drum's); needed unless ``fit_theta_n``.
    window : see :func:`avalanche_data`.
    geometry : dict, optional
        The trajectory's geometry (feed_flux, base_length, foot_x, tilt_time);
        None: read from the trajectory the fields were made from, if present.

    Returns
    -------
    heap: ``{"v_d": fit of q = −v_d·R to the fields' flux, "v_d_mass_balance": fit
    of R = Q/v_d to the feed flux Q}`` (the second when the feed flux is known);
    avalanche: ``{"gamma": ...}``.
    """
    from coarse_grain.io import read_fields

    cg_dir = Path(cg_dir)
    fields = read_fields(cg_dir)
    base = cg_dir if cg_dir.is_dir() else cg_dir.parent
    geo = dict(fields.geometry)
    geo.update(_trajectory_geometry(fields, base) if geometry is None else geometry)
    kind = kind or geo.get("kind")
    if kind == "heap":
        x, t, R, q, info = heap_data(fields, geo)
        src = f"{base / 'fields.h5'}: per-frame R = z_s - z_i and q = rolling_flux above z_i"
        # weights 1/R (σ ∝ √R: the flux noise grows with the layer): the estimate is
        # then Σq/ΣR, not biased by the noise of R to first order (an unweighted fit
        # through the origin is, by (σ_R/R)²)
        with np.errstate(invalid="ignore"):
            sigma = np.sqrt(np.where(R > 0, R, np.nan))
        out = {"v_d": fit_vd(R, q, x=x, t=t, residual="q", sigma=sigma, data=src)}
        out["v_d"].method.update(info)
        if "feed_flux" in geo:
            Q = float(geo["feed_flux"])
            out["v_d_mass_balance"] = fit_vd(
                R, -Q, x=x, t=t, residual="R",
                data=f"{base / 'fields.h5'}: per-frame R against the feed flux Q = {Q:.6g} m2/s "
                     "(steady heap: the layer carries the feed)")
            out["v_d_mass_balance"].method.update(info)
        return out
    if kind == "avalanche":
        th_n, th_src = _theta_n(theta_n, calibration)
        if th_n is None and not fit_theta_n:
            raise CoarseGrainError("gamma needs theta_n: pass theta_n, a calibration.json "
                                   "holding it, or fit_theta_n=True")
        t, x, R, theta, q, info = avalanche_data(fields, geo, window=window)
        fit = fit_gamma(t, x, R, theta, th_n, q=q, fit_theta_n=fit_theta_n,
                        data=f"{base / 'fields.h5'}: per-frame R, theta from h, q = rolling_flux")
        fit.method.update(info, theta_n_source=th_src or "fitted")
        return {"gamma": fit}
    raise CoarseGrainError(f"fit_directory: no model fit for kind {kind!r} (heap or avalanche)")


def calibration_entries(fits, d, g):
    """The ``calibration.json`` entries of ``fits`` ({name: ModelFit}), with dimensionless forms.

    Returns ``{name: {value, uncertainty, unit}, name + "_dimensionless": ...,
    "method": {name: method}}`` (v_d/√(g·d), γ·√(d/g)).
    """
    out, method = {}, {}
    for name, fit in fits.items():
        out[name] = fit.entry()
        v, u = fit.dimensionless(d, g)
        out[name + "_dimensionless"] = {"value": v, "uncertainty": u, "unit": "1"}
        method[name] = fit.method
    out["method"] = method
    return out
