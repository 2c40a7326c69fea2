"""Saturated BCRE (Boutreux, Raphaël & de Gennes 1998), the paper's eqs. (4)-(5).

    q = −v_d·R          E = v_up·(θ − θ_n)·f,   f = min(1, R/λ)

A thick layer exchanges at a rate set by the slope alone (the grains of the static
phase are reached by the layer's bottom only); below the screening length λ the BCRE
law comes back (λ = 0: the pure saturated law). v_d from the model's fit to the grains,
v_up = g/Γ and θ_n = θ_dyn from the calibration (section 4.1).
"""
import numpy as np

from continuum import laws

NAME = "bcre_saturated"
LABEL = "saturated BCRE"
DESCRIPTION = "saturated BCRE, q = -v_d R, E = v_up (theta - theta_n) min(1, R/lambda)"
COLOR = "tab:orange"
FLUX = "linear"
EXCHANGE = "saturated"
NEEDS = ("v_d",)

face_flux, face_speed, exchange, cell_speed, exchange_rate = laws.kernels(FLUX, EXCHANGE)


def vector(params):
    return np.array([params.v_d, params.v_up, params.theta_n, params.lam, params.theta_max])
