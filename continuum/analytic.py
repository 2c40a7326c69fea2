"""Exact solutions of the continuum equations (docs/design.md, "Exact solutions").

All solve, in the fixed frame (uphill +x, q the downhill flux, q ≤ 0),

    ∂R/∂t + ∂q/∂x = E          ∂h/∂t = −E + S

with the pure exchange laws (λ = 0) of :mod:`continuum.models`: saturated BCRE
q = −v_d·R, E = v_up·(θ − θ_n) (the paper's eq. (5)); Saint-Venant q = −Γ·R²/2,
E = (g/Γ)·(θ − θ_dyn) (eq. (13)), i.e. v_up = g/Γ, θ_n = θ_dyn (sec. 4.1); BCRE
E = γ·R·(θ − θ_n) (eq. (3)). The flux is given as ``flux="linear"`` with
``a = v_d`` (m/s) or ``flux="quadratic"`` with ``a = Γ`` (1/s) (Saint-Venant and the
modified BCRE of sec. 4.1, v_d(R) = Γ·R).

Small slopes θ = ∂h/∂x by default, as in docs/design.md. Where the exact-angle form
θ = arctan(∂h/∂x) has a closed solution as well, ``small_slope=False`` gives it
(the rolling thickness R is the same in both forms for the steady cases; the
avalanche's static front then moves at v_up·δθ/(tan θ0 − tan θ_n), the
Rankine–Hugoniot speed of the slope jump).

Every function takes positions ``x`` (m, any shape) and a time ``t`` (s) and returns
``(h, R)`` (m, the shape of x): static height and vertical rolling thickness.
"""
from __future__ import annotations

import math

import numpy as np


def _slope(theta, small_slope):
    return theta if small_slope else math.tan(theta)


def _check_flux(flux):
    if flux not in ("linear", "quadratic"):
        raise ValueError(f"flux must be 'linear' or 'quadratic', not {flux!r}")


# --------------------------------------------------------------------------- homogeneous
def homogeneous_bcre(x, t, *, R0, theta0, theta_n, gamma, h0=0.0, small_slope=True):
    """Homogeneous slope under BCRE (eq. (3)): R = R0·exp(γ·(θ0 − θ_n)·t), h + R constant.

    x (m, any shape), t (s); R0 (m) the uniform initial rolling layer, theta0, theta_n
    (rad), gamma γ (1/s), h0 (m) the static height at x = 0 at t = 0.
    Returns h = h0 + s0·x − (R − R0) and R (m), s0 = θ0 (small slope) or tan θ0.
    """
    x = np.asarray(x, dtype=float)
    R = R0 * math.exp(gamma * (theta0 - theta_n) * t)
    h = h0 + _slope(theta0, small_slope) * x - (R - R0)
    return h, np.full_like(x, R)


def homogeneous_saturated(x, t, *, R0, theta0, theta_n, v_up, h0=0.0, small_slope=True):
    """Homogeneous slope under saturated BCRE or Saint-Venant: R = R0 + v_up·(θ0 − θ_n)·t.

    Valid while R > 0. For Saint-Venant v_up = g/Γ and θ_n = θ_dyn. x (m), t (s),
    R0 (m), angles (rad), v_up (m/s), h0 (m). Returns (h, R) with h + R constant.
    """
    x = np.asarray(x, dtype=float)
    R = R0 + v_up * (theta0 - theta_n) * t
    h = h0 + _slope(theta0, small_slope) * x - (R - R0)
    return h, np.full_like(x, R)


# --------------------------------------------------------------------------- waves
def waves_saturated(x, t, *, h0, R0, theta_n, v_up, v_d):
    """Uphill and downhill waves of saturated BCRE (eq. (5)), constant v_d, small slopes.

    h(x, t) = θ_n·x + F(x − v_up·t), F(ξ) = h0(ξ) − θ_n·ξ (static waves carried uphill);
    R(x, t) = R0(x + v_d·t) + v_up/(v_up + v_d)·[F(x + v_d·t) − F(x − v_up·t)].
    Valid while R > 0 everywhere. ``h0``, ``R0``: callables of x (m → m), the initial
    condition; v_up, v_d (m/s); theta_n (rad). Returns (h, R) (m).
    """
    x = np.asarray(x, dtype=float)

    def F(xi):
        return h0(xi) - theta_n * xi

    k = v_up / (v_up + v_d)
    h = theta_n * x + F(x - v_up * t)
    R = R0(x + v_d * t) + k * (F(x + v_d * t) - F(x - v_up * t))
    return h, R


# --------------------------------------------------------------------------- avalanche
def avalanche_front_speed(*, theta_n, dtheta, v_up, small_slope=True):
    """Speed (m/s) of the uphill static front that relaxes θ0 = θ_n + δθ to θ_n.

    v_up for small slopes; v_up·δθ/(tan θ0 − tan θ_n) for the exact angle.
    """
    if small_slope:
        return v_up
    return v_up * dtheta / (math.tan(theta_n + dtheta) - math.tan(theta_n))


def _rolling_ahead(x, t, E, L, flux, a):
    """R ahead of the static front: fed by the uniform erosion E, nothing from the top."""
    if flux == "linear":
        return E * np.minimum(t, np.maximum(L - x, 0.0) / a)
    return np.minimum(E * t, np.sqrt(2.0 * E * np.maximum(L - x, 0.0) / a))


def avalanche(x, t, *, L, theta_n, dtheta, v_up, flux="linear", a, small_slope=True):
    """Avalanche on an open slope of length L (docs/design.md; the paper's sec. 4.2).

    At t = 0 the pile at rest (R = 0) has the slope θ0 = θ_n + δθ (h = s0·x,
    h(0, t) = 0 at the open foot x = 0, nothing fed at the top x = L, a wall).
    The static front x_f = c·t (c = :func:`avalanche_front_speed`) runs uphill;
    above it the slope is still θ0 and the erosion E = v_up·δθ is uniform, below
    it θ = θ_n and E = 0, so R is carried downhill along the characteristics
    dx/dt = −dq/dR from the front. Ahead of the front R = E·min(t, (L − x)/v_d)
    (linear flux, a = v_d) or min(E·t, √(2E(L − x)/Γ)) (quadratic, a = Γ, Saint-Venant
    with v_up = g/Γ); behind it R is the front value where the characteristic
    through (x, t) left the front (found by bisection), zero once the front has
    reached the top and the slope drained.

    x (m), t (s), L (m), angles (rad), v_up (m/s), a (m/s or 1/s).
    Returns (h, R) (m).
    """
    _check_flux(flux)
    x = np.asarray(x, dtype=float)
    E = v_up * dtheta
    c = avalanche_front_speed(theta_n=theta_n, dtheta=dtheta, v_up=v_up, small_slope=small_slope)
    s_n = _slope(theta_n, small_slope)
    s_0 = _slope(theta_n + dtheta, small_slope)
    h = s_n * x + (s_0 - s_n) * np.maximum(0.0, x - c * t)

    def speed(R):
        return a if flux == "linear" else a * R

    def launched(tf):  # position at t of the characteristic that left the front at tf
        Rf = _rolling_ahead(c * tf, tf, E, L, flux, a)
        return c * tf - speed(Rf) * (t - tf), Rf

    R = _rolling_ahead(x, t, E, L, flux, a)
    behind = x < c * t
    if np.any(behind):
        xb = x[behind]
        t_max = min(t, L / c)
        x_hi, R_hi = launched(np.full_like(xb, t_max))
        lo = np.zeros_like(xb)
        hi = np.full_like(xb, t_max)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            xm, _r = launched(mid)
            below = xm < xb
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        _x, Rb = launched(0.5 * (lo + hi))
        Rb = np.where(xb >= x_hi, np.where(t_max >= t, R_hi, 0.0), Rb)
        R = R.copy()
        R[behind] = Rb
    return h, R


def avalanche_rmax_saturated(*, L, dtheta, v_up, v_d):
    """Largest R (m) of the saturated-BCRE avalanche: v_up·δθ·L/(v_up + v_d), ∝ L."""
    return v_up * dtheta * L / (v_up + v_d)


def avalanche_rmax_saint_venant(*, L, dtheta, Gamma, g):
    """Largest R (m) of the Saint-Venant avalanche: (g/Γ²)·[√(1 + 2Γ²·δθ·L/g) − 1] ~ √L."""
    return g / Gamma ** 2 * (math.sqrt(1.0 + 2.0 * Gamma ** 2 * dtheta * L / g) - 1.0)


# --------------------------------------------------------------------------- heaps
def heap_thickness(*, Q, flux="linear", a):
    """Uniform steady R (m) of a heap fed at the bulk flux Q (m²/s): Q/v_d or √(2Q/Γ)."""
    _check_flux(flux)
    return Q / a if flux == "linear" else math.sqrt(2.0 * Q / a)


def heap_steady(x, t=None, *, Q, theta_n, flux="linear", a, small_slope=True):
    """Heap fed at the top at Q (m²/s), open foot h(0) = 0, steady: θ = θ_n, R uniform.

    R = Q/v_d (linear flux, a = v_d) or √(2Q/Γ) (quadratic, a = Γ);
    h = s_n·x. x (m), t ignored. Returns (h, R) (m).
    """
    x = np.asarray(x, dtype=float)
    R = heap_thickness(Q=Q, flux=flux, a=a)
    return _slope(theta_n, small_slope) * x, np.full_like(x, R)


def heap_filling(x, t, *, L, Q, theta_n, flux="linear", a, small_slope=True):
    """Heap at the neutral angle (h = s_n·x, R = 0), fed at the top x = L at Q from t = 0.

    E = 0 throughout; the layer R_in = :func:`heap_thickness` enters and its front
    runs downhill: a contact discontinuity at speed v_d (linear flux) or a shock
    at the Rankine–Hugoniot speed Γ·R_in/2 (quadratic flux), until it leaves at the
    open foot and the steady state of :func:`heap_steady` remains.
    x (m), t (s), L (m), Q (m²/s), theta_n (rad). Returns (h, R) (m).
    """
    x = np.asarray(x, dtype=float)
    R_in = heap_thickness(Q=Q, flux=flux, a=a)
    speed = a if flux == "linear" else 0.5 * a * R_in
    R = np.where(x > L - speed * t, R_in, 0.0)
    return _slope(theta_n, small_slope) * x, R


def closed_heap(x, t, *, L, Q, theta_n, v_up, flux="linear", a, h0=0.0, small_slope=True):
    """Closed heap (wall at x = 0) filled at the top x = L at Q (m²/s): rises at u = Q/L.

    q(x) = −u·x, so R = u·x/v_d (linear flux) or √(2u·x/Γ) (quadratic) from the closed
    end; E = −u everywhere, so θ = θ_c = θ_n − u/v_up (Saint-Venant: θ_dyn − u·Γ/g);
    h = h0 + s_c·x + u·t. x (m), t (s), L (m), v_up (m/s), a (m/s or 1/s).
    Returns (h, R) (m).
    """
    _check_flux(flux)
    x = np.asarray(x, dtype=float)
    u = Q / L
    R = u * x / a if flux == "linear" else np.sqrt(2.0 * u * np.maximum(x, 0.0) / a)
    theta_c = theta_n - u / v_up
    return h0 + _slope(theta_c, small_slope) * x + u * t, R


# --------------------------------------------------------------------------- drum
def drum_theta(x, *, omega, theta_n, v_up):
    """Steady slope angle (rad) in the drum: θ(x) = θ_n + ω·x/v_up."""
    return theta_n + omega * np.asarray(x, dtype=float) / v_up


def drum_steady(x, t=None, *, L, omega, theta_n, v_up, flux="linear", a, mass=0.0,
                small_slope=True):
    """Half-filled drum, chord −L < x < L, rotation ω (rad/s), bed feed S = ω·x, steady.

    The flux −ω·(L² − x²)/2 gives R = ω·(L² − x²)/(2·v_d) (saturated BCRE) or
    √(ω·(L² − x²)/Γ) (Saint-Venant: a semi-ellipse; 𝓡 = √(ω·(L² − X²)/Γ0) in the
    tilted frame); E = ω·x bends the surface, θ = θ_n + ω·x/v_up. h follows up to a
    constant fixed by the total mass ``mass`` = ∫(h + R)dx (m²), conserved from the
    initial condition (0 for a pile at rest with h odd in x). x (m), t ignored,
    L (m), v_up (m/s), a (m/s or 1/s). Returns (h, R) (m).
    """
    _check_flux(flux)
    x = np.asarray(x, dtype=float)
    if flux == "linear":
        R = omega * np.maximum(L * L - x * x, 0.0) / (2.0 * a)
        R_int = 2.0 * omega * L ** 3 / (3.0 * a)
    else:
        R = np.sqrt(omega * np.maximum(L * L - x * x, 0.0) / a)
        R_int = 0.5 * math.pi * L * L * math.sqrt(omega / a)
    k = omega / v_up
    if small_slope:
        def shape(y):
            return theta_n * y + 0.5 * k * y * y
        shape_int = k * L ** 3 / 3.0
    else:
        def shape(y):
            return (np.log(math.cos(theta_n)) - np.log(np.cos(theta_n + k * y))) / k
        yq, wq = np.polynomial.legendre.leggauss(64)
        shape_int = float(np.sum(wq * shape(L * yq)) * L)
    c = (mass - shape_int - R_int) / (2.0 * L)
    return shape(x) + c, R
