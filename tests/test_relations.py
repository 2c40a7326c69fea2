"""The section 4.1 relations and the exact steady profiles, pinned to numbers typed here.

Each expected value is a literal worked out by hand in the comment beside it (no
Parameters object on the expected side): a relation that changes (a lost cos θ, a
factor 2, Γ0 for Γ) fails here even if every piece of code changes consistently.
The round trip Parameters → calibration.json → loader closes the file.

The numbers: Γ0 = 35 1/s, θ_dyn = 25°, d = 2 mm, g = 9.81 m/s², so
cos 25° = 0.9063078, cos²25° = 0.8213938, tan 25° = 0.4663077, 25° = 0.4363323 rad,
Γ = Γ0·cos²θ_dyn = 35 × 0.8213938 = 28.74878 1/s, v_up = g/Γ = 9.81/28.74878 = 0.3412318 m/s.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from continuum import analytic
from continuum.models import MODELS
from continuum.params import Parameters, load_calibration

REL = 1e-6   # the literals carry 7 significant digits

GAMMA0 = 35.0
THETA = math.radians(25.0)


def close(a, b, rel=REL):
    return math.isclose(float(a), b, rel_tol=rel)


def params(**kw):
    return Parameters(d=0.002, g=9.81, gamma0=GAMMA0, theta_dyn=THETA, **kw)


def test_parameters_fill_the_section_4_1_relations():
    p = params()
    assert close(p.Gamma, 28.74878)          # 35 × cos²25° = 35 × 0.8213938
    assert close(p.v_up, 0.3412318)          # 9.81 / 28.74878
    assert close(p.theta_n, 0.4363323)       # θ_n = θ_dyn = 25° = 25π/180
    assert close(p.theta_max, 0.4363323)     # no hysteresis by default: θ_max = θ_n
    # the documented invented defaults: v_d = Γ·(10 d)/2 = 28.74878 × 0.01, γ = v_up/d
    assert close(p.v_d, 0.2874878)
    assert close(p.gamma, 170.6159)          # 0.3412318 / 0.002
    assert p.invented == ("v_d", "gamma")
    # without a file: Γ0 = 0.5·√(g/d) = 0.5·√4905 = 0.5 × 70.03571
    assert close(Parameters().gamma0, 35.01785)
    assert close(Parameters().theta_dyn, 0.4363323)


def test_given_gamma_and_v_up_are_kept_not_rederived():
    p = params(Gamma=20.0, v_up=0.5, theta_n=0.4)
    assert (p.Gamma, p.v_up, p.theta_n) == (20.0, 0.5, 0.4)


@pytest.mark.parametrize("name, a, rate, theta_n", [
    # BCRE: [v_d, γ, θ_n]
    ("bcre", 0.2874878, 170.6159, 0.4363323),
    # saturated BCRE: [v_d, v_up, θ_n]
    ("bcre_saturated", 0.2874878, 0.3412318, 0.4363323),
    # Saint-Venant: [Γ, g/Γ, θ_dyn]: its v_up is g/Γ whatever v_up the file says
    ("saint_venant", 28.74878, 0.3412318, 0.4363323),
    # modified BCRE: [Γ, v_up, θ_n]
    ("bcre_modified", 28.74878, 0.3412318, 0.4363323),
])
def test_model_vectors(name, a, rate, theta_n):
    m, p = MODELS[name], params()
    v = m.vector(p)
    assert close(v[0], a) and close(v[1], rate) and close(v[2], theta_n)
    assert v[3] == 0.0 and close(v[4], 0.4363323)
    assert close(m.a(p), a) and close(m.rate(p), rate) and close(m.theta_n(p), theta_n)


def test_saint_venant_rate_is_g_over_gamma_even_with_another_v_up():
    v = MODELS["saint_venant"].vector(params(v_up=1.0))
    assert close(v[1], 0.3412318)            # 9.81 / 28.74878, not the given 1.0


def test_saint_venant_flux_and_exchange():
    sv = MODELS["saint_venant"].module
    p = MODELS["saint_venant"].vector(params())
    # q = −Γ·R²/2 = −28.74878 × (0.002)² / 2 = −28.74878 × 2e-6 (the face flux of two equal
    # states is q(R))
    assert close(sv.face_flux(0.002, 0.002, 0.0, 0.0, False, p), -5.749757e-5)
    # E = (g/Γ)·(θ − θ_dyn) at θ = 27°: 0.3412318 × 2π/180 = 0.3412318 × 0.03490659
    assert close(sv.exchange(0.01, math.tan(math.radians(27.0)), False, p), 0.01191124)


def test_drum_steady_saint_venant_semi_ellipse_and_r_perp():
    """R = √(ω(L² − x²)/Γ); 𝓡 = R·cos θ_dyn = √(ω(L² − X²)/Γ0)."""
    L, omega = 0.024, 0.1
    x = np.array([0.0, 0.012])
    _, R = analytic.drum_steady(x, L=L, omega=omega, theta_n=THETA, v_up=0.3412318,
                                flux="quadratic", a=28.74878)
    # x = 0: √(0.1 × 0.000576 / 28.74878) = √(2.003563e-6)
    assert close(R[0], 1.415473e-3)
    # x = L/2: √(0.1 × (0.000576 − 0.000144) / 28.74878) = √(1.502672e-6)
    assert close(R[1], 1.225835e-3)
    # 𝓡 at the centre: √(0.1 × 0.000576 / 35) = √(1.645714e-6), the tilted frame's Γ0
    assert close(R[0] * math.cos(THETA), 1.282854e-3)


def test_drum_steady_linear_flux_parabola_and_bend():
    L, omega = 0.024, 0.1
    x = np.array([0.0, 0.012])
    _, R = analytic.drum_steady(x, L=L, omega=omega, theta_n=THETA, v_up=0.3412318,
                                flux="linear", a=0.05)
    # R = ω(L² − x²)/(2 v_d): 0.1 × 0.000576 / 0.1 and 0.1 × 0.000432 / 0.1
    assert close(R[0], 5.76e-4) and close(R[1], 4.32e-4)
    # θ(x) = θ_n + ω·x/v_up: 0.4363323 + 0.1 × 0.012 / 0.3412318 = 0.4363323 + 0.003516667
    th = analytic.drum_theta(x, omega=omega, theta_n=THETA, v_up=0.3412318)
    assert close(th[0], 0.4363323) and close(th[1], 0.4398490)


def test_drum_steady_conserves_the_given_mass():
    """h is fixed up to a constant by ∫(h + R) dx = mass (midpoint rule on 4000 cells)."""
    L = 0.024
    n = 4000
    x = -L + (np.arange(n) + 0.5) * (2 * L / n)
    for small_slope in (True, False):
        h, R = analytic.drum_steady(x, L=L, omega=0.1, theta_n=THETA, v_up=0.3412318,
                                    flux="quadratic", a=28.74878, mass=1e-5,
                                    small_slope=small_slope)
        # the semi-ellipse's √ edge limits the midpoint rule to ~(Δx)^1.5: 1e-5 relative
        assert math.isclose(np.sum(h + R) * (2 * L / n), 1e-5, rel_tol=1e-3)


def test_heap_thickness_and_r_perp():
    """R = √(2Q/Γ), 𝓡 = R·cos θ_dyn = √(2Q/Γ0) (runs/compare/heap.py's model value)."""
    Q = 1e-4
    # √(2e-4 / 28.74878) = √(6.956816e-6)
    R = analytic.heap_thickness(Q=Q, flux="quadratic", a=28.74878)
    assert close(R, 2.637578e-3)
    # √(2e-4 / 35) = √(5.714286e-6)
    assert close(R * math.cos(THETA), 2.390457e-3)
    assert close(analytic.heap_thickness(Q=Q, flux="linear", a=0.05), 2e-3)   # Q/v_d
    h, Rs = analytic.heap_steady(np.array([0.1]), Q=Q, theta_n=THETA, flux="quadratic",
                                 a=28.74878, small_slope=False)
    assert close(h[0], 0.04663077) and close(Rs[0], 2.637578e-3)               # tan 25° × 0.1


def test_avalanche_rmax_and_front():
    L, dth = 0.1, math.radians(3.0)                 # 3° = 0.05235988 rad
    # (g/Γ²)[√(1 + 2Γ²δθL/g) − 1]: 2 × 826.4924 × 0.05235988 × 0.1 / 9.81 = 0.8822640,
    # 9.81/826.4924 × (√1.8822640 − 1) = 0.01186945 × 0.3719572
    assert close(analytic.avalanche_rmax_saint_venant(L=L, dtheta=dth, Gamma=28.74878, g=9.81),
                 4.414911e-3)
    # v_up·δθ·L/(v_up + v_d) = 0.3412318 × 0.05235988 × 0.1 / 0.6412318
    assert close(analytic.avalanche_rmax_saturated(L=L, dtheta=dth, v_up=0.3412318, v_d=0.3),
                 2.786333e-3)
    # front: v_up (small slopes); v_up·δθ/(tan 28° − tan 25°) = 0.3412318 × 0.05235988 /
    # (0.5317094 − 0.4663077) = 0.01786688 / 0.06540177
    assert analytic.avalanche_front_speed(theta_n=THETA, dtheta=dth, v_up=0.3412318) == 0.3412318
    assert close(analytic.avalanche_front_speed(theta_n=THETA, dtheta=dth, v_up=0.3412318,
                                                small_slope=False), 0.2731861)


def test_homogeneous_slope_growth():
    # saturated: R = R0 + v_up·(θ0 − θ_n)·t = 0.001 + 0.3412318 × 0.05235988 × 0.1
    _, R = analytic.homogeneous_saturated(np.zeros(1), 0.1, R0=0.001, theta0=THETA + math.radians(3),
                                          theta_n=THETA, v_up=0.3412318)
    assert close(R[0], 2.786686e-3)
    # BCRE: R = R0·exp(γ(θ0 − θ_n)t) = 0.001 × exp(170.6159 × 0.05235988 × 0.1) = 0.001 × e^0.8933428
    _, R = analytic.homogeneous_bcre(np.zeros(1), 0.1, R0=0.001, theta0=THETA + math.radians(3),
                                     theta_n=THETA, gamma=170.6159)
    assert close(R[0], 2.443283e-3)


def test_parameters_round_trip_through_calibration_json(tmp_path):
    """Parameters → calibration.json (the calibration's own formulas, coarse_grain.calibrate
    .derived_values, and the suite's JSON writer) → load_calibration → the same Parameters."""
    from coarse_grain.calibrate import UNITS, derived_values
    from continuum.io import write_json

    p = params(v_d=0.12, gamma=150.0)
    values = derived_values(p.gamma0, p.theta_dyn, p.d, p.g)
    cal = {k: {"value": v, "uncertainty": 0.0, "unit": UNITS[k]} for k, v in values.items()}
    cal.update(d={"value": p.d, "uncertainty": None, "unit": "m"},
               g={"value": p.g, "uncertainty": None, "unit": "m s-2"},
               v_d={"value": p.v_d, "uncertainty": 0.01, "unit": "m s-1"},
               gamma={"value": p.gamma, "uncertainty": 5.0, "unit": "s-1"},
               method={"by": "test"})
    # the file itself holds the hand numbers
    assert close(values["Gamma"], 28.74878) and close(values["v_up"], 0.3412318)
    assert close(values["mu_dyn"], 0.4663077) and close(values["theta_n"], 25.0)
    assert close(values["gamma0_dimensionless"], 0.4997451)   # 35 × √(0.002/9.81) = 35 × 0.01427843
    path = write_json(tmp_path / "calibration.json", cal)
    back = load_calibration(path)
    assert back.source == str(path) and back.invented == ()
    for name in ("d", "g", "gamma0", "theta_dyn", "Gamma", "v_up", "theta_n", "v_d", "gamma",
                 "lam", "theta_max"):
        assert math.isclose(getattr(back, name), getattr(p, name), rel_tol=1e-14), name
    # without the BCRE fits, the loader says their defaults are invented
    del cal["v_d"], cal["gamma"]
    back = load_calibration(write_json(tmp_path / "c2.json", cal))
    assert back.invented == ("v_d", "gamma") and close(back.v_d, 0.2874878)
