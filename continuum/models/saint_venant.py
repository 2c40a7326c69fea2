"""Saint-Venant (Douady, Andreotti & Daerr 1999; Khakhar et al. 2001), the paper's eq. (13).

    q = −Γ·R²/2          E = (g/Γ)·(θ − θ_dyn)·f,   Γ = Γ0·cos²θ_dyn,   f = min(1, R/λ)

Depth-averaged mass and momentum of a layer with the linear profile v_X(Z) = −Γ0·Z and
the Coulomb friction μ_dyn = tan θ_dyn at its base: the flux of that profile, and an
exchange that brings the layer's momentum balance back to θ_dyn at the rate g/Γ. Both
parameters come from the calibration (Γ0, θ_dyn).
"""
import numpy as np

from continuum import laws

NAME = "saint_venant"
LABEL = "Saint-Venant"
DESCRIPTION = ("Saint-Venant, q = -Gamma R^2/2, E = (g/Gamma)(theta - theta_dyn) "
               "min(1, R/lambda)")
COLOR = "tab:blue"
FLUX = "quadratic"
EXCHANGE = "saturated"

face_flux, face_speed, exchange, cell_speed, exchange_rate = laws.kernels(FLUX, EXCHANGE)


def vector(params):
    return np.array([params.Gamma, params.g / params.Gamma, params.theta_dyn, params.lam,
                     max(params.theta_max, params.theta_dyn)])
