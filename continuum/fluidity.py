"""The non-local granular fluidity in one column: the steady fluidity under a given stress.

The model (Kamrin & Koval, Phys. Rev. Lett. 108, 178301, 2012; in the dynamical form of
Henann & Kamrin, PNAS 110, 6730, 2013, with which Kamrin & Henann, Soft Matter 11, 179,
2015, derive h_stop): the shear rate is γ̇ = g·μ, μ = τ/P the stress ratio, and the
fluidity g obeys

    t_0·∂g/∂t = A²d²·∂²g/∂z² − (μ_s − μ)·g − b·√(ρ_g d²/P)·μ·g²,

ρ_g the grains' mass per unit area (kg/m² in 2D, so that P/ρ_g is m²/s² as in 3D). Its
steady state away from any boundary (A → 0) is the local law: g = 0 for μ ≤ μ_s, else
g = g_loc = √(P/(ρ_g d²))·(μ − μ_s)/(b·μ), that is μ = μ_s + b·I with
I = γ̇·d/√(P/ρ_g): the local part is the linear law of da Cruz et al. (Phys. Rev. E 72,
021309, 2005), not the saturating μ(I) of Jop et al. The cooperative length
ξ = A·d/√|μ − μ_s| is the length over which a flow spreads into a bed below μ_s
(where g ∝ exp(−distance/ξ): the creep) and a flow is slowed near a bed at rest.

A column: z from its bottom (z = 0: a rough base or the deep bed, g = 0) to its free
surface (z = H: ∂g/∂z = 0), with μ(z) and P(z) given (measured, or a layer's
μ = tan θ, P = φ·ρ_g·g·cos θ·(H − z)). :func:`steady_fluidity` finds the steady g on
cell centres z_i = (i + ½)·H/n by pseudo-time steps from g_loc (the growth explicit, the
decay, the diffusion and the lagged g² term implicit: each step an M-matrix, so g stays
≥ 0; a step much longer than the growth time with the growth implicit overshoots below
zero and lands on g = 0), then damped Newton iterations on the discrete equations (second-order centred differences, the Neumann
surface by a ghost cell, the Dirichlet bottom at the face z = 0) to a residual of
``tol``; the tridiagonal systems by :func:`scipy.linalg.solve_banded`. g = 0 solves
the equations too: a column whose layer is thinner than h_stop decays to it, and the
solver returns it (:func:`coarse_grain.rheology.tan_theta_stop_nonlocal` is that
threshold for a uniform layer).

Verified (tests/test_fluidity.py): a manufactured solution converges at second order, a
thick uniform layer (ξ ≪ H) reproduces the local law in its interior, and the
threshold between a flowing and a stopped uniform layer is the linear analysis' h_stop.
"""
from __future__ import annotations

import math

import numpy as np

from continuum.errors import ContinuumError


def local_fluidity(mu, P, mu_s, b, d, rho_g):
    """g_loc = √(P/(ρ_g d²))·(μ − μ_s)/(b·μ) for μ > μ_s, else 0 (1/s)."""
    mu = np.asarray(mu, float)
    P = np.asarray(P, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.sqrt(np.maximum(P, 0.0) / (rho_g * d * d)) * (mu - mu_s) / (b * mu)
    return np.where(mu > mu_s, g, 0.0)


def _operator(n, dz, A, d):
    """The banded (3, n) second difference A²d²·∂²/∂z² with g = 0 at the face below cell 0
    (ghost −g_0) and ∂g/∂z = 0 at the face above cell n−1 (ghost g_{n−1})."""
    k = (A * d / dz) ** 2
    ab = np.zeros((3, n))
    ab[0, 1:] = k
    ab[2, :-1] = k
    ab[1, :] = -2.0 * k
    ab[1, 0] = -3.0 * k
    ab[1, -1] = -k
    return ab


def _apply(ab, g):
    out = ab[1] * g
    out[:-1] += ab[0, 1:] * g[1:]
    out[1:] += ab[2, :-1] * g[:-1]
    return out


def residual(g, mu, P, *, mu_s, b, A, d, rho_g, dz, source=None):
    """F(g) = A²d²·g'' + (μ − μ_s)·g − b·√(ρ_g d²/P)·μ·g² (+ source): zero at steady state."""
    c = b * np.sqrt(rho_g * d * d / np.maximum(P, 1e-300)) * mu
    F = _apply(_operator(g.size, dz, A, d), g) + (mu - mu_s) * g - c * g * g
    return F + source if source is not None else F


def steady_fluidity(mu, P, H, *, mu_s, b, A, d, rho_g, source=None, tol=1e-10, max_iter=200,
                    g0=None):
    """The steady fluidity (1/s) on the n cell centres of a column H (m) high, with the stress
    ratio ``mu`` and the pressure ``P`` (Pa·m, > 0) given there. Returns (g, info):
    info = {iterations, residual (max |F| over the local scale), converged, flowing}.

    ``source`` (1/s², optional) is added to the equation (a manufactured solution's);
    ``g0`` a starting guess (default: g_loc, or 1 where g_loc = 0 everywhere)."""
    from scipy.linalg import solve_banded

    mu = np.asarray(mu, float)
    P = np.asarray(P, float)
    n = mu.size
    if P.shape != mu.shape or n < 3:
        raise ContinuumError(f"mu and P must be arrays of the same length >= 3, got {mu.shape}, "
                             f"{P.shape}")
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(P)) and np.all(P > 0)):
        raise ContinuumError("mu must be finite and P finite and > 0 on every cell")
    for name, v in (("H", H), ("b", b), ("d", d), ("rho_g", rho_g)):
        if not (math.isfinite(v) and v > 0):
            raise ContinuumError(f"{name} must be > 0, got {v}")
    if not (math.isfinite(A) and A >= 0):
        raise ContinuumError(f"A must be >= 0, got {A}")
    dz = H / n
    ab = _operator(n, dz, A, d)
    c = b * np.sqrt(rho_g * d * d / P) * mu
    grow = mu - mu_s
    src = np.zeros(n) if source is None else np.asarray(source, float)
    gl = local_fluidity(mu, P, mu_s, b, d, rho_g)
    g = np.array(g0, float) if g0 is not None else (gl.copy() if gl.max() > 0 else np.ones(n))
    scale = max(float(np.max(np.abs(grow) * np.maximum(gl, 1e-12))), float(np.max(np.abs(src))),
                1e-300)
    # pseudo-time, split so that every step keeps g ≥ 0: the growth (μ > μ_s) explicit, the
    # decay (μ < μ_s), the g² term (lagged) and the diffusion implicit,
    #   (1/Δt − L − min(μ − μ_s, 0) + c·g)·g' = (1/Δt + max(μ − μ_s, 0))·g + source,
    # an M-matrix; Δt grows geometrically, so that the late steps are the Picard iteration
    # (c·g − L − min(μ − μ_s, 0))·g' = max(μ − μ_s, 0)·g of the steady equations
    rate = float(np.max(np.abs(grow)) + 4.0 * (A * d / dz) ** 2) or 1.0
    dt = 1.0 / rate
    up, down = np.maximum(grow, 0.0), np.minimum(grow, 0.0)
    it = 0
    for it in range(1, 2000):
        m = -ab.copy()
        m[1] += 1.0 / dt - down + c * g
        g_new = solve_banded((1, 1), m, (1.0 / dt + up) * g + src)
        change = float(np.max(np.abs(g_new - g))) / max(float(np.max(np.abs(g_new))), 1e-300)
        g = g_new
        if change < 1e-6 or (source is None and np.max(g) < 1e-14 * max(float(np.max(gl)), 1e-300)):
            break
        dt = min(2.0 * dt, 1e12 / rate)
    # Newton on F(g) = 0, J = L + diag(grow − 2·c·g), damped: a step is halved until it keeps
    # g ≥ 0 and lowers |F| (a full step can jump to the trivial solution g = 0)
    def F_of(x):
        return residual(x, mu, P, mu_s=mu_s, b=b, A=A, d=d, rho_g=rho_g, dz=dz, source=source)

    converged = False
    F = F_of(g)
    r = float(np.max(np.abs(F))) / scale
    for k in range(max_iter):
        if r < tol:
            converged = True
            break
        J = ab.copy()
        J[1] += grow - 2.0 * c * g
        step = solve_banded((1, 1), J, F)
        alpha, norm = 1.0, float(np.linalg.norm(F))
        while alpha > 1e-6:
            trial = g - alpha * step
            if source is None and np.any(trial < 0.0):
                trial = np.maximum(trial, 0.0)
                if not np.any(trial > 0.0):
                    alpha *= 0.5
                    continue
            Ft = F_of(trial)
            if np.linalg.norm(Ft) < norm:
                break
            alpha *= 0.5
        g, F = trial, Ft
        r = float(np.max(np.abs(F))) / scale
        it += 1
    flowing = bool(np.max(g) > 1e-6 * max(float(np.max(gl)), 1e-300)) if gl.max() > 0 else \
        bool(np.max(g) > 0)
    return g, {"iterations": it, "residual": r, "converged": converged, "flowing": flowing,
               "dz": dz}


def layer_profile(g, mu, dz):
    """The shear rate γ̇ = μ·g on the cells and the speed v(z) = ∫_0^z γ̇ at the cell centres
    (the midpoint rule from the bottom face, where v = 0)."""
    gd = np.asarray(mu, float) * np.asarray(g, float)
    v = np.cumsum(gd) * dz - 0.5 * gd * dz
    return gd, v
