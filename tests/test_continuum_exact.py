"""Each exact solution against the solver, for every model and scheme it applies to,
with the observed order of convergence asserted (docs/design.md "Exact solutions").

Expected orders: ≥ 1.8 for the second-order schemes on smooth solutions, ≥ 0.9 for
first-order upwind; near discontinuities the textbook rates (shock 1, contact
1/2 and 2/3); where the exact R has a square-root edge (Saint-Venant at a wall) or
kinks (the avalanche front), the rates measured and explained in the comments.
"""
import math

import numpy as np
import pytest

import continuum
from continuum import analytic

#: the paper's four models (the laws continuum.analytic solves)
PAPER = [k for k, m in continuum.MODELS.items() if m.FLUX]

SECOND = ("muscl-minmod", "muscl-vanleer")


def observed_order(errors, grids):
    """Least-squares slope of −log(error) against log(n)."""
    return -np.polyfit(np.log(grids), np.log(errors), 1)[0]


def errors(case, model, scheme, grids, which="R", t_end=None, **kw):
    out = []
    for n in grids:
        r = continuum.solve(case, model=model, scheme=scheme, n_cells=n, small_slope=True,
                            n_out=2, t_end=t_end, **kw)
        out.append(r.l1_error(which))
    return np.array(out)


# (case, models, extra kwargs, grids, {scheme: min order}, why)
SMOOTH = [
    ("waves", ("bcre_saturated",), {}, (100, 200, 400, 800),
     {"upwind": 0.95, "muscl-minmod": 1.8, "muscl-vanleer": 1.8}),
    ("homogeneous", ("bcre",), {}, (25, 50, 100, 200),
     {"upwind": 0.95, "muscl-minmod": 1.9, "muscl-vanleer": 1.9}),
    ("drum", ("bcre_saturated",), {"start": "steady", "steady": False}, (100, 200, 400, 800),
     {"upwind": 0.95, "muscl-minmod": 1.8, "muscl-vanleer": 1.8}),
    ("closed-heap", ("bcre_saturated",), {}, (100, 200, 400, 800),
     {"upwind": 0.95, "muscl-minmod": 1.8, "muscl-vanleer": 1.8}),
    # R = sqrt(omega (L^2 - x^2)/Gamma) and sqrt(2 u x/Gamma) have infinite slope at the
    # walls, and the drum has a slowly damped sloshing mode: first order is what is
    # measured for the second-order schemes too (reported in the benchmark).
    ("drum", ("saint_venant", "bcre_modified"), {"start": "steady", "steady": False},
     (100, 200, 400, 800),
     {"upwind": 0.9, "muscl-minmod": 0.9, "muscl-vanleer": 0.9}),
    ("closed-heap", ("saint_venant", "bcre_modified"), {}, (100, 200, 400, 800),
     {"upwind": 0.9, "muscl-minmod": 0.95, "muscl-vanleer": 0.95}),
    # the static front is a jump in theta (kinks in h and R): between first and second order
    ("avalanche", ("bcre_saturated",), {}, (100, 200, 400, 800),
     {"upwind": 0.95, "muscl-minmod": 1.25, "muscl-vanleer": 1.25}),
    ("avalanche", ("saint_venant", "bcre_modified"), {}, (100, 200, 400, 800),
     {"upwind": 0.85, "muscl-minmod": 1.3, "muscl-vanleer": 1.35}),
]

PARAMS = [pytest.param(case, model, scheme, kw, grids, orders[scheme],
                       id=f"{case}-{model}-{scheme}")
          for case, models, kw, grids, orders in SMOOTH for model in models
          for scheme in continuum.SCHEMES]


@pytest.mark.parametrize("case,model,scheme,kw,grids,min_order", PARAMS)
def test_observed_order(case, model, scheme, kw, grids, min_order):
    e = errors(case, model, scheme, grids, **kw)
    order = observed_order(e, grids)
    assert np.all(np.diff(e) < 0), f"error does not decrease: {e}"
    assert order >= min_order, f"observed order {order:.3f} < {min_order} (errors {e})"
    # a second-order scheme is also more accurate than upwind on the finest grid
    if scheme in SECOND:
        e1 = errors(case, model, "upwind", grids[-1:], **kw)
        assert e[-1] < e1[0]


def _heap_t(model):
    c = continuum.build_case("heap", model=model, n_cells=8, small_slope=True)
    return 0.5 * c.info["L"] / c.info["front_speed"]


@pytest.mark.parametrize("model", PAPER)
@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
def test_heap_front_orders(model, scheme):
    """The filling front: a Saint-Venant shock converges at first order (Godunov flux),
    a linear contact at 1/2 (upwind) and about 2/3 (MUSCL)."""
    grids = (100, 200, 400, 800)
    e = errors("heap", model, scheme, grids, t_end=_heap_t(model))
    order = observed_order(e, grids)
    if continuum.MODELS[model].linear_flux:
        lo, hi = {"upwind": (0.45, 0.55), "muscl-minmod": (0.6, 0.72),
                  "muscl-vanleer": (0.62, 0.8)}[scheme]
    else:
        lo, hi = 0.9, 1.15
    assert lo <= order <= hi, f"order {order:.3f} not in [{lo}, {hi}] ({e})"


@pytest.mark.parametrize("model", ["bcre_saturated", "saint_venant", "bcre_modified"])
@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
def test_homogeneous_saturated_is_exact(model, scheme):
    """Linear growth R0 + v_up δθ t with h + R constant is reproduced to round-off."""
    r = continuum.solve("homogeneous", model=model, scheme=scheme, n_cells=20, small_slope=True)
    assert np.max(np.abs(r.R - r.R_exact)) < 1e-14
    assert np.max(np.abs(r.h - r.h_exact)) < 1e-14
    assert r.R[-1, 0] > r.R[0, 0]


def test_heap_steady_layer_is_exact():
    """After the front has left, the fed heap carries the uniform layer √(2Q/Γ)."""
    for model in PAPER:
        t_end = 4 * _heap_t(model) / 0.5
        r = continuum.solve("heap", model=model, n_cells=50, small_slope=True, t_end=t_end)
        Q = r.info["Q"]
        a = continuum.get_model(model).a(r.params)
        R_in = analytic.heap_thickness(Q=Q, flux="linear" if continuum.MODELS[model].linear_flux
                                       else "quadratic", a=a)
        np.testing.assert_allclose(r.R[-1], R_in, rtol=1e-12)


@pytest.mark.parametrize("model,formula", [
    ("bcre_saturated", "saturated"), ("saint_venant", "sv"), ("bcre_modified", "sv")])
def test_avalanche_rmax(model, formula):
    """R_max of the avalanche: v_up δθ L/(v_up + v_d) (saturated), growing as √L for
    Saint-Venant; the solver's maximum over time converges to it."""
    P = continuum.Parameters()
    rmax = []
    for L in (0.1, 0.4, 1.6):
        n = 400
        r = continuum.solve("avalanche", model=model, n_cells=n, small_slope=True, L=L,
                            n_out=41)
        rmax.append((r.R.max(), r.info["R_max"]))
    num, exact = np.array(rmax).T
    np.testing.assert_allclose(num, exact, rtol=0.02)
    slope = np.polyfit(np.log([0.1, 0.4, 1.6]), np.log(exact), 1)[0]
    if formula == "saturated":
        assert abs(slope - 1.0) < 1e-9
        np.testing.assert_allclose(
            exact[0], analytic.avalanche_rmax_saturated(L=0.1, dtheta=math.radians(2),
                                                        v_up=P.v_up, v_d=P.v_d))
    else:
        assert 0.5 < slope < 0.8  # tends to 1/2 for large L (√L)
        big = [analytic.avalanche_rmax_saint_venant(L=L, dtheta=0.05, Gamma=P.Gamma, g=P.g)
               for L in (1e3, 4e3)]
        assert abs(math.log(big[1] / big[0]) / math.log(4) - 0.5) < 0.01


def test_avalanche_exact_angle_front():
    """Exact angle: the static front moves at v_up δθ/(tan θ0 − tan θ_n), and the
    solver agrees with that exact solution too."""
    grids = (100, 200, 400)
    e = []
    for n in grids:
        r = continuum.solve("avalanche", model="saint_venant", n_cells=n, small_slope=False,
                            n_out=2, t_end=0.3)
        e.append(r.l1_error("R"))
    assert observed_order(np.array(e), grids) > 1.2
    P = continuum.Parameters()
    c = analytic.avalanche_front_speed(theta_n=P.theta_n, dtheta=0.1, v_up=P.v_up,
                                       small_slope=False)
    assert c < P.v_up
    np.testing.assert_allclose(c, P.v_up * math.cos(P.theta_n) ** 2, rtol=0.1)


def test_waves_formula_solves_pde():
    """The wave solution satisfies h_t = −v_up(h_x − θ_n), R_t = v_d R_x + v_up(h_x − θ_n)."""
    v_up, v_d, thn = 0.3, 0.2, 0.4

    def h0(x):
        return thn * x + 0.01 * np.sin(3 * x)

    def R0(x):
        return 0.05 + 0.01 * np.cos(2 * x)

    x, t, e = np.linspace(0, 2, 7), 0.7, 1e-6

    def f(xx, tt):
        return analytic.waves_saturated(xx, tt, h0=h0, R0=R0, theta_n=thn, v_up=v_up, v_d=v_d)

    h_t = (f(x, t + e)[0] - f(x, t - e)[0]) / (2 * e)
    R_t = (f(x, t + e)[1] - f(x, t - e)[1]) / (2 * e)
    h_x = (f(x + e, t)[0] - f(x - e, t)[0]) / (2 * e)
    R_x = (f(x + e, t)[1] - f(x - e, t)[1]) / (2 * e)
    np.testing.assert_allclose(h_t, -v_up * (h_x - thn), atol=1e-7)
    np.testing.assert_allclose(R_t, v_d * R_x + v_up * (h_x - thn), atol=1e-7)


def test_drum_formula():
    """Drum: the flux −ΓR²/2 equals −ω(L² − x²)/2 and θ = θ_n + ωx/v_up."""
    x = np.linspace(-0.1, 0.1, 11)
    h, R = analytic.drum_steady(x, L=0.1, omega=0.5, theta_n=0.4, v_up=0.3, flux="quadratic",
                                a=20.0)
    np.testing.assert_allclose(20.0 * R ** 2 / 2, 0.5 * (0.01 - x ** 2) / 2, atol=1e-15)
    hh, _ = analytic.drum_steady(x + 1e-6, L=0.1, omega=0.5, theta_n=0.4, v_up=0.3,
                                 flux="quadratic", a=20.0)
    np.testing.assert_allclose((hh - h) / 1e-6, 0.4 + 0.5 * x / 0.3, atol=1e-5)
