"""BCRE with the velocity-dependent v_d(R) = Γ·R, the paper's section 4.1.

    q = −Γ·R²/2          E = v_up·(θ − θ_n)·f,   f = min(1, R/λ)

The paper's v_d(R) = Γ0·cos²θ_dyn·R in the non-conservative form ∂R/∂t = v_d(R)·∂R/∂x + E
has the conservative flux q = −∫₀^R v_d = −Γ·R²/2: it is Saint-Venant with v_up and θ_n
kept as separate (BCRE) parameters, equal to g/Γ and θ_dyn when they come from the same
calibration (then the two models give the same solution).
"""
import numpy as np

from continuum import laws

NAME = "bcre_modified"
LABEL = "modified BCRE"
DESCRIPTION = ("BCRE with v_d(R) = Gamma R, q = -Gamma R^2/2, E = v_up (theta - theta_n) "
               "min(1, R/lambda)")
COLOR = "tab:cyan"
FLUX = "quadratic"
EXCHANGE = "saturated"

face_flux, face_speed, exchange, cell_speed, exchange_rate = laws.kernels(FLUX, EXCHANGE)


def vector(params):
    return np.array([params.Gamma, params.v_up, params.theta_n, params.lam, params.theta_max])
