"""The paper's flux and exchange laws as numba kernels, the pieces its four models share.

A model module (:mod:`continuum.models`) names five kernels of one signature; the
paper's four take theirs from here (PyClaw's Riemann solvers are such a library):

============================= =========================================================
kernel                          the paper's laws
============================= =========================================================
``face_flux``                   linear q = −a·R or quadratic q = −a·R²/2, Godunov
``face_speed``                  0 (their flux has no slope in it: no face-only bound)
``exchange``                    BCRE γ·R·(θ − θ_n), or saturated v·(θ − θ_n)·f
``cell_speed``                  max(|dq/dR|, ∂E/∂θ): rolling waves (downhill) and static
                                waves (uphill)
``exchange_rate``               |∂E/∂R|: γ|θ − θ_n|, or v|θ − θ_n|/λ below λ
============================= =========================================================

with ``p = [a, rate, theta_n, lambda, theta_max]`` (:data:`P_A` …): ``a`` is v_d (m/s)
for the linear flux or Γ (1/s) for the quadratic one; ``rate`` γ (1/s) for BCRE, v_up or
g/Γ (m/s) for the saturated law; angles in rad, λ in m. ``f = min(1, R/λ)`` is the
crossover to the linear law below the screening length λ (λ = 0: f = 1, the pure law).
A static pile (R = 0) starts to flow only at or above θ_max; below it E = 0 where R = 0.

Every kernel takes the slope as its tangent ``s`` and makes the angle itself,
θ = arctan s (θ = s with ``small_slope``). The expressions are those of the solver
before the models became modules, operation for operation: the paper's models are
reproduced bit for bit (``tests/test_continuum_reference.py``).
"""
from __future__ import annotations

import numpy as np
from numba import njit

# indices in the parameter vector
P_A = 0
P_RATE = 1
P_THETA_N = 2
P_LAMBDA = 3
P_THETA_MAX = 4
N_PARAMS = 5


@njit(cache=True, inline="always")
def angle(s, small_slope):
    """θ (rad) of the slope tangent s."""
    return s if small_slope else np.arctan(s)


# --------------------------------------------------------------------------- fluxes
@njit(cache=True, inline="always")
def linear_flux(R, p):
    """q = −v_d·R (m²/s)."""
    return -p[P_A] * R


@njit(cache=True, inline="always")
def quadratic_flux(R, p):
    """q = −Γ·R²/2 (m²/s)."""
    return -0.5 * p[P_A] * R * R


@njit(cache=True, inline="always")
def linear_face_flux(RL, RR, sf, sb, small_slope, p):
    """Godunov flux of q = −a·R at a face between RL (downhill) and RR (uphill): the
    exact Riemann solution, q(RR) for R ≥ 0."""
    qL = linear_flux(RL, p)
    qR = linear_flux(RR, p)
    if RL <= RR:
        return min(qL, qR)
    return max(qL, qR)


@njit(cache=True, inline="always")
def quadratic_face_flux(RL, RR, sf, sb, small_slope, p):
    """Godunov flux of the concave q = −a·R²/2 (maximum at R = 0): q(RR) for R ≥ 0, its
    shocks at the Rankine–Hugoniot speed [q]/[R], 0 across a transonic rarefaction."""
    qL = quadratic_flux(RL, p)
    qR = quadratic_flux(RR, p)
    if RL <= RR:
        return min(qL, qR)
    if RR < 0.0 < RL:
        return 0.0
    return max(qL, qR)


@njit(cache=True, inline="always")
def no_face_speed(RL, R0, RR, sf, sb, small_slope, p, dx):
    """0: the flux depends on R alone, its waves are bounded cell by cell."""
    return 0.0


# --------------------------------------------------------------------------- exchanges
@njit(cache=True, inline="always")
def bcre_exchange(R, s, small_slope, p):
    """E = γ·R·(θ − θ_n) (m/s, erosion > 0)."""
    return p[P_RATE] * R * (angle(s, small_slope) - p[P_THETA_N])


@njit(cache=True, inline="always")
def saturated_exchange(R, s, small_slope, p):
    """E = v·(θ − θ_n)·f, f = min(1, R/λ); 0 on a bare pile below θ_max."""
    theta = angle(s, small_slope)
    dth = theta - p[P_THETA_N]
    theta_max = p[P_THETA_MAX]
    if R <= 0.0 and theta < theta_max:
        return 0.0  # a static pile below its maximum angle stays at rest
    lam = p[P_LAMBDA]
    if lam > 0.0 and R < lam and theta < theta_max:
        return p[P_RATE] * dth * (R / lam)
    return p[P_RATE] * dth


@njit(cache=True, inline="always")
def bcre_exchange_rate(R, s, small_slope, p):
    """|∂E/∂R| = γ·|θ − θ_n| (1/s)."""
    return p[P_RATE] * abs(angle(s, small_slope) - p[P_THETA_N])


@njit(cache=True, inline="always")
def saturated_exchange_rate(R, s, small_slope, p):
    """|∂E/∂R| = v·|θ − θ_n|/λ (1/s) below λ; 0 for the pure saturated law."""
    dth = abs(angle(s, small_slope) - p[P_THETA_N])
    lam = p[P_LAMBDA]
    if lam > 0.0:
        return p[P_RATE] * dth / lam
    return 0.0


# --------------------------------------------------------------------------- wave speeds
@njit(cache=True, inline="always")
def linear_bcre_speed(R, s, small_slope, p):
    """max(v_d, γ|R|) (m/s): BCRE's rolling and static waves."""
    return max(p[P_A], p[P_RATE] * abs(R))


@njit(cache=True, inline="always")
def linear_saturated_speed(R, s, small_slope, p):
    """max(v_d, v_up) (m/s): saturated BCRE's rolling and static waves."""
    return max(p[P_A], p[P_RATE])


@njit(cache=True, inline="always")
def quadratic_saturated_speed(R, s, small_slope, p):
    """max(Γ|R|, v) (m/s): the quadratic flux's rolling waves, the static waves."""
    return max(p[P_A] * abs(R), p[P_RATE])


#: the kernels of each pair of the paper's laws, in the order of continuum.kernels.MODEL_KERNELS
_KITS = {
    ("linear", "bcre"): (linear_face_flux, no_face_speed, bcre_exchange, linear_bcre_speed,
                         bcre_exchange_rate),
    ("linear", "saturated"): (linear_face_flux, no_face_speed, saturated_exchange,
                              linear_saturated_speed, saturated_exchange_rate),
    ("quadratic", "saturated"): (quadratic_face_flux, no_face_speed, saturated_exchange,
                                 quadratic_saturated_speed, saturated_exchange_rate),
}


def kernels(flux, exchange):
    """The five kernels (face_flux, face_speed, exchange, cell_speed, exchange_rate) of the
    paper's ``flux`` law ("linear", "quadratic") with its ``exchange`` law ("bcre",
    "saturated"): a model module declares its laws and takes their kernels from here, so
    that the two cannot disagree."""
    try:
        return _KITS[(flux, exchange)]
    except KeyError:
        raise ValueError(f"no kernels for the flux law {flux!r} with the exchange law "
                         f"{exchange!r}; the paper has {sorted(_KITS)}") from None
