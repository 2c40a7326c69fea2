"""The models: a flux q(R) and an exchange E(R, θ) with one signature.

Every model of the paper is the same pair of conservation laws (docs/design.md,
"continuum/"; the paper's eqs. (1), (5), (13)):

    ∂R/∂t + ∂q/∂x = E          ∂h/∂t = −E + S

with q the downhill (−x) flux of rolling grains (q ≤ 0, m²/s) and E the exchange
(erosion > 0, m/s). The models differ only in ``q`` and ``E``:

============== ============== ===================================== =========================
model           q(R)           E(R, θ)                               paper
============== ============== ===================================== =========================
bcre            −v_d·R         γ·R·(θ − θ_n)                         eqs. (1), (2), (3)
bcre_saturated  −v_d·R         v_up·(θ − θ_n)·f                      eqs. (4), (5)
saint_venant    −Γ·R²/2        (g/Γ)·(θ − θ_dyn)·f                   eq. (13), Γ = Γ0·cos²θ_dyn
bcre_modified   −Γ·R²/2        v_up·(θ − θ_n)·f                      sec. 4.1, v_d(R) = Γ·R
mu_i            −k·𝓡^(5/2)     (g/Γ_μ)·(tan θ − tan θ_stop)·f        k(s_f): :mod:`continuum.mu_i`
============== ============== ===================================== =========================

with the crossover ``f = min(1, R/λ)`` to the linear law below the screening length
λ (λ = 0: f = 1, the paper's pure law). The modified BCRE takes the paper's
velocity-dependent v_d(R) = Γ0·cos²θ_dyn·R into its non-conservative form
∂R/∂t = v_d(R)·∂R/∂x + E, whose conservative flux is q = −∫₀^R v_d = −Γ·R²/2: it is
Saint-Venant with v_up and θ_n kept as separate (BCRE) parameters.

The μ(I) model (``mu_i``, in :data:`ALL_MODELS`, not in :data:`MODELS`) has a flux that
depends on the slope too, from the grains' measured law (``rheology.json``); it has its
own kernels in :mod:`continuum.mu_i` and its parameters in ``Parameters.rheology``.

A static pile (R = 0) starts to flow only at or above the maximum angle of
stability θ_max (default θ_n, no hysteresis); below it E = 0 where R = 0. Deposition
is limited to the rolling grains available (done by the solver, which knows dt).

Kernel signature (numba, scalars only, ``p`` the model's parameter vector)::

    flux(kind, R, p) -> q                 [m²/s]
    wave_speed(kind, R, p) -> |dq/dR|     [m/s]   (rolling waves, run downhill)
    exchange(kind, R, theta, p) -> E      [m/s]
    static_speed(kind, R, p) -> ∂E/∂θ     [m/s]   (static-phase waves, run uphill)
    exchange_rate(kind, theta, p) -> |∂E/∂R| [1/s]

The parameter vector ``p`` (float64, length :data:`N_PARAMS`) is
``[a, rate, theta_n, lambda, theta_max]``: ``a`` is v_d (m/s) for linear fluxes or
Γ (1/s) for quadratic ones; ``rate`` is the collision frequency γ (1/s) for BCRE,
v_up or g/Γ (m/s) for the saturated laws; angles in rad, λ in m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from continuum.errors import ContinuumError

# model kinds (the switch inside the kernels)
BCRE = 0
BCRE_SATURATED = 1
SAINT_VENANT = 2
BCRE_MODIFIED = 3
#: the depth-averaged μ(I) model: its own kernels (:mod:`continuum.mu_i`), never these
MU_I = 4

# indices in the parameter vector
P_A = 0
P_RATE = 1
P_THETA_N = 2
P_LAMBDA = 3
P_THETA_MAX = 4
N_PARAMS = 5


@njit(cache=True, inline="always")
def _quadratic(kind):
    return kind == SAINT_VENANT or kind == BCRE_MODIFIED


@njit(cache=True, inline="always")
def flux(kind, R, p):
    """Downhill flux q(R) of rolling grains (m²/s, ≤ 0 for R ≥ 0)."""
    if _quadratic(kind):
        return -0.5 * p[P_A] * R * R
    return -p[P_A] * R


@njit(cache=True, inline="always")
def wave_speed(kind, R, p):
    """Speed |dq/dR| of the rolling waves (m/s), which run toward −x."""
    if _quadratic(kind):
        return p[P_A] * abs(R)
    return p[P_A]


@njit(cache=True, inline="always")
def godunov(kind, RL, RR, p):
    """Godunov flux at a face between the states RL (downhill) and RR (uphill).

    Exact Riemann solution for q(R) = −a·R (any sign of R) or q = −a·R²/2 (concave,
    maximum at R = 0). For R ≥ 0 both reduce to q(RR), the flux upwinded from the
    uphill side, and the shocks of the quadratic flux travel at the Rankine–Hugoniot
    speed [q]/[R].
    """
    qL = flux(kind, RL, p)
    qR = flux(kind, RR, p)
    if RL <= RR:
        return min(qL, qR)
    if _quadratic(kind) and RR < 0.0 < RL:
        return 0.0
    return max(qL, qR)


@njit(cache=True, inline="always")
def exchange(kind, R, theta, p):
    """Exchange E(R, θ) (m/s, erosion > 0), before the deposition limit.

    ``theta`` is the slope angle (rad) taken from the downhill side.
    """
    dth = theta - p[P_THETA_N]
    if kind == BCRE:
        return p[P_RATE] * R * dth
    theta_max = p[P_THETA_MAX]
    if R <= 0.0 and theta < theta_max:
        return 0.0  # a static pile below its maximum angle stays at rest
    lam = p[P_LAMBDA]
    if lam > 0.0 and R < lam and theta < theta_max:
        return p[P_RATE] * dth * (R / lam)
    return p[P_RATE] * dth


@njit(cache=True, inline="always")
def static_speed(kind, R, p):
    """Speed ∂E/∂θ of the static-phase waves (m/s), which run toward +x."""
    if kind == BCRE:
        return p[P_RATE] * abs(R)
    return p[P_RATE]


@njit(cache=True, inline="always")
def exchange_rate(kind, theta, p):
    """Stiffness |∂E/∂R| of the exchange (1/s); 0 for the pure saturated law."""
    dth = abs(theta - p[P_THETA_N])
    if kind == BCRE:
        return p[P_RATE] * dth
    lam = p[P_LAMBDA]
    if lam > 0.0:
        return p[P_RATE] * dth / lam
    return 0.0


#: the largest inertial number of the μ(I) flux (a numerical cap, not a measurement)
MU_I_MAX = 1.0


def mu_i_vector(rheology, d, g, lam=0.0) -> np.ndarray:
    """The μ(I) kernels' vector ``[mu_s, mu_2, I_0, phi_max, a, d, g, lambda, I_max,
    mu_stop, A, ell]`` from a :class:`continuum.params.Rheology`, d (m), g (m/s²) and λ (m):
    the exchange's threshold tan θ_stop(R) = mu_stop + A/(R + ell) (A, ell in m; A = 0 but
    for the threshold ``h_stop``, :mod:`continuum.mu_i`)."""
    r = rheology
    A = ell = 0.0
    if r.threshold == "h_stop" and r.A_stop > 0.0:
        A = r.A_stop * d
        ell = A / (r.mu_2 - r.mu_stop)  # tan θ_stop(0) = μ_2
    return np.array([r.mu_s, r.mu_2, r.I_0, r.phi_max, r.a, d, g, lam, MU_I_MAX, r.mu_stop, A,
                     ell], dtype=float)


@dataclass(frozen=True)
class Model:
    """A registered model: its kernel switch value and how it reads the parameters.

    ``vector(params)`` returns the parameter vector ``p`` of the kernels from a
    :class:`continuum.params.Parameters`; ``theta_n(params)`` the neutral angle
    (rad) and ``rate(params)`` the saturated exchange speed (m/s) of the model.
    """

    name: str
    kind: int
    linear_flux: bool
    description: str

    def vector(self, params) -> np.ndarray:
        if self.kind == MU_I:
            if params.rheology is None:
                raise ContinuumError("model 'mu_i' needs the grains' law: build the case with "
                                     "rheology=... (rheology.json or a dict)")
            return mu_i_vector(params.rheology, params.d, params.g, params.lam)
        p = np.zeros(N_PARAMS)
        if self.kind == BCRE:
            p[:] = (params.v_d, params.gamma, params.theta_n, params.lam, params.theta_max)
        elif self.kind == BCRE_SATURATED:
            p[:] = (params.v_d, params.v_up, params.theta_n, params.lam, params.theta_max)
        elif self.kind == SAINT_VENANT:
            p[:] = (params.Gamma, params.g / params.Gamma, params.theta_dyn, params.lam,
                    max(params.theta_max, params.theta_dyn))
        else:
            p[:] = (params.Gamma, params.v_up, params.theta_n, params.lam, params.theta_max)
        return p

    def theta_n(self, params) -> float:
        if self.kind == MU_I:  # the static threshold of a thick layer (tan θ_1 or μ_s)
            return math.atan(params.rheology.mu_stop)
        return float(self.vector(params)[P_THETA_N])

    def rate(self, params) -> float:
        if self.kind == MU_I:  # g/Γ_μ = √(g d/(φ_max cos θ))/I_0 at the threshold
            r = params.rheology
            return math.sqrt(params.g * params.d * math.sqrt(1.0 + r.mu_stop ** 2)
                             / r.phi_max) / r.I_0
        return float(self.vector(params)[P_RATE])

    def a(self, params) -> float:
        """v_d (m/s) for a linear flux, Γ (1/s) for the quadratic one."""
        return float(self.vector(params)[P_A])


#: the registry of models, swept by the tests
MODELS = {
    "bcre": Model("bcre", BCRE, True, "BCRE, q = -v_d R, E = gamma R (theta - theta_n)"),
    "bcre_saturated": Model("bcre_saturated", BCRE_SATURATED, True,
                            "saturated BCRE, q = -v_d R, E = v_up (theta - theta_n) min(1, R/lambda)"),
    "saint_venant": Model("saint_venant", SAINT_VENANT, False,
                          "Saint-Venant, q = -Gamma R^2/2, E = (g/Gamma)(theta - theta_dyn) min(1, R/lambda)"),
    "bcre_modified": Model("bcre_modified", BCRE_MODIFIED, False,
                           "BCRE with v_d(R) = Gamma R, q = -Gamma R^2/2, E = v_up (theta - theta_n) min(1, R/lambda)"),
}


#: every model: the paper's four (:data:`MODELS`, one kernel path) and the depth-averaged
#: μ(I) model of :mod:`continuum.mu_i` (its flux depends on the slope: its own kernels)
ALL_MODELS = dict(MODELS, mu_i=Model(
    "mu_i", MU_I, False, "depth-averaged mu(I), q = -(2/5) I(theta) sqrt(phi g cos theta) "
    "(R cos theta)^(5/2)/d, E = (g/Gamma_mu)(tan theta - tan theta_stop)"))


def get_model(name) -> Model:
    if isinstance(name, Model):
        return name
    key = str(name).replace("-", "_").lower()
    if key not in ALL_MODELS:
        raise ContinuumError(f"unknown model {name!r}; choose one of {', '.join(ALL_MODELS)}")
    return ALL_MODELS[key]
