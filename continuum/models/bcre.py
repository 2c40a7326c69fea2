"""BCRE (Bouchaud, Cates, Ravi Prakash & Edwards 1994), the paper's eqs. (1)-(3).

    q = −v_d·R          E = γ·R·(θ − θ_n)

The rolling grains move downhill at the constant speed v_d; each erodes (θ > θ_n) or
is captured (θ < θ_n) at the collision frequency γ. Its exchange vanishes with R: a
static pile at rest never starts to flow by itself (seed a layer, or feed one).
Parameters: v_d and γ from the model's own fits to the grains
(:mod:`coarse_grain.model_fits`: v_d from q = −v_d·R, γ from the avalanche's growing
layer), θ_n = θ_dyn.
"""
import numpy as np

from continuum import laws

NAME = "bcre"
LABEL = "BCRE"
DESCRIPTION = "BCRE, q = -v_d R, E = gamma R (theta - theta_n)"
COLOR = "tab:purple"
FLUX = "linear"
EXCHANGE = "bcre"
STARTS_FROM_REST = False
#: fitted to the grains, never an invented default in a comparison
NEEDS = ("v_d", "gamma")
#: γ is fitted on the avalanche's runs whatever the calibration source
FITTED_ON = ("avalanche",)

face_flux, face_speed, exchange, cell_speed, exchange_rate = laws.kernels(FLUX, EXCHANGE)


def vector(params):
    return np.array([params.v_d, params.gamma, params.theta_n, params.lam, params.theta_max])
