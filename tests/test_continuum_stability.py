"""Stress tests of numerical stability (issue 5): CFL numbers up to the limit (1 for
upwind), CFL above the limit refused, 1e5-step runs without drift, an avalanche
front reaching the top wall, a heap fed much faster than it drains; and the
small-slope and exact-angle forms agreeing as the slope goes to zero."""
import math

import numpy as np
import pytest

import continuum
from continuum import ContinuumError, Solver, kernels

EPS = np.finfo(float).eps


def roundoff(steps, scale):
    """Bound of accumulated round-off on a sum of size ``scale`` after ``steps`` steps
    (random walk of one ulp per step, with a safety factor 50)."""
    return 50 * EPS * math.sqrt(steps) * scale


@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
@pytest.mark.parametrize("case,model", [("avalanche", "saint_venant"),
                                        ("avalanche", "bcre_saturated"),
                                        ("heap", "saint_venant"), ("waves", "bcre_saturated")])
def test_cfl_up_to_the_limit(scheme, case, model):
    """At the scheme's limit (1 for upwind) the run is stable, R ≥ 0, mass is kept and
    the solution still converges (error halves at least ×0.6 per refinement).

    Measured: at CFL exactly 1, upwind on the saturated-BCRE avalanche is first order
    but ~8× less accurate than at 0.9 (the static front is then shifted exactly one
    cell per step, unsmeared, while R moves at 0.84 cell per step); reported, not hidden.
    """
    limit = continuum.SCHEMES[scheme].cfl_max
    e = []
    for n in (100, 200, 400):
        r = continuum.solve(case, model=model, scheme=scheme, cfl=limit, n_cells=n,
                            small_slope=True, n_out=3)
        assert np.all(r.R >= 0) and np.all(np.isfinite(r.h))
        assert abs(r.mass_error) < 1e-14
        e.append(r.l1_error("R"))
    if e[0] > 1e-14:  # (the steady heap is exact to round-off)
        assert e[2] < 0.6 * e[1] < 0.36 * e[0], e


@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
def test_cfl_above_the_limit_is_refused(scheme):
    limit = continuum.SCHEMES[scheme].cfl_max
    case = continuum.build_case("avalanche", n_cells=20)
    if limit < 1.0:
        with pytest.raises(ContinuumError, match="above the stable limit"):
            Solver("saint_venant", case.params, case.boundary, scheme=scheme,
                   cfl=min(1.0, limit + 0.05))
        with pytest.raises(ContinuumError, match="stable limit"):
            continuum.solve("avalanche", scheme=scheme, cfl=limit * 1.01, n_cells=20)
    for bad in (0.0, -0.5, 1.01, 2.0, float("nan"), "fast"):
        with pytest.raises(ContinuumError, match=r"\(0, 1\]|must be a number"):
            Solver("saint_venant", case.params, case.boundary, scheme=scheme, cfl=bad)


def test_the_limit_is_real():
    """Bypassing the wrapper, the upwind kernel at CFL 1.5 does go wrong (the limit
    is not arbitrary): non-finite or wildly inaccurate."""
    c = continuum.build_case("waves", n_cells=100, small_slope=True)
    bcl, bcl_val, bcr, bcr_val, h_period = c.boundary.codes()
    m = continuum.get_model(c.model)
    out = m.kernels.advance(c.initial.h, c.initial.R, np.zeros(100), np.zeros(100), c.grid.dx,
                            0.0, 10 * c.t_end, 1.5, 10**6, m.vector(c.params), 1, 0, True, bcl,
                            bcl_val, bcr, bcr_val, h_period)
    h, R, t, steps, _, _, status = out
    _he, Re = c.exact(c.grid.x, t)
    assert status == kernels.NOT_FINITE or np.max(np.abs(R - Re)) > 100 * np.max(Re)


@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
def test_long_run_without_drift(scheme):
    """1e5 steps of the drum from its exact steady state: mass to round-off, R ≥ 0, no
    drift. Upwind settles geometrically on its discrete steady state (1e-14 m after 5e4 steps); the MUSCL schemes
    keep a bounded limit cycle of the limiter (measured: ~1e-7 m for van Leer, ~2e-5 m,
    0.2 % of R_max, for minmod, on 40 cells), which must stay below 1 % of R_max."""
    case = continuum.build_case("drum", model="bcre_saturated", n_cells=40, small_slope=True,
                                start="steady")
    solver = Solver(case.model, case.params, case.boundary, scheme=scheme,
                    small_slope=True, source=case.source)
    s0 = case.initial
    s_half = solver.advance(s0, 1e9, max_steps=50_000)
    s_end = solver.advance(s_half, 1e9, max_steps=50_000)
    assert s_end.steps == 100_000
    assert abs(s_end.mass - s0.mass) < roundoff(s_end.steps, np.sum(np.abs(s0.h) + s0.R) * s0.grid.dx)
    assert np.all(s_end.R >= 0)
    rmax = s0.R.max()
    tol = 1e-10 if scheme == "upwind" else 1e-2
    assert np.max(np.abs(s_end.R - s_half.R)) < tol * rmax
    assert np.max(np.abs(s_end.h - s_half.h)) < tol * rmax
    assert abs(np.sum(s_end.R) - np.sum(s_half.R)) < 1e-4 * np.sum(s_half.R)
    he, Re = case.exact(case.grid.x, 0.0)
    # discretisation error on 40 cells: first order for upwind (R_i ~ R(x_i - dx/2))
    assert np.sum(np.abs(s_end.R - Re)) / np.sum(Re) < (0.05 if scheme == "upwind" else 0.02)


def test_long_periodic_run_keeps_mass():
    """1e5 upwind steps at CFL 1 of the periodic waves: mass to round-off, and the
    scheme is TVD: R and h − θ_n·x stay within their initial bounds."""
    case = continuum.build_case("waves", n_cells=32, small_slope=True)
    solver = Solver(case.model, case.params, case.boundary, scheme="upwind", cfl=1.0,
                    small_slope=True)
    s = solver.advance(case.initial, 1e9, max_steps=100_000)
    assert s.steps == 100_000
    h0, R0 = case.initial.h, case.initial.R
    assert abs(s.mass - case.initial.mass) < roundoff(s.steps, np.sum(np.abs(h0) + R0) * s.grid.dx)
    thn = continuum.get_model(case.model).theta_n(case.params)
    x = case.grid.x
    dev0, dev = h0 - thn * x, s.h - thn * x
    assert np.ptp(dev) <= np.ptp(dev0) * (1 + 1e-9)
    assert 0 < s.R.min() and s.R.max() < 2 * R0.max()


@pytest.mark.parametrize("model", ["bcre_saturated", "saint_venant"])
def test_avalanche_front_reaches_the_top(model):
    """After the front has reached the top wall the slope is θ_n everywhere and R
    follows the exact drainage."""
    c = continuum.build_case("avalanche", model=model, n_cells=400, small_slope=True)
    L, speed = c.info["L"], c.info["front_speed"]
    r = continuum.solve("avalanche", model=model, n_cells=400, small_slope=True,
                        t_end=2.0 * L / speed, n_out=5)
    thn = continuum.get_model(model).theta_n(c.params)
    np.testing.assert_allclose(r.theta[-1][1:-1], thn, atol=2e-3)
    for k in (3, 4):  # t = 1.5 and 2 L/v_up, after the front reached the top
        assert r.t[k] > L / speed
        exact_mass = np.sum(r.R_exact[k]) * r.dx
        assert np.sum(np.abs(r.R[k] - r.R_exact[k])) * r.dx < 0.03 * exact_mass + 1e-12
    assert np.all(r.R >= 0)
    assert abs(r.mass_error) < 1e-14


@pytest.mark.parametrize("model", [k for k, m in continuum.MODELS.items() if m.FLUX])
def test_heap_fed_faster_than_it_drains(model):
    """A sub-critical heap (5° below θ_n) fed at 100× the default flux: it first
    absorbs the flow, stays finite with R ≥ 0 and the budget closes to round-off;
    the layer ends uniform at the neutral angle."""
    c0 = continuum.build_case("heap", model=model, n_cells=8)
    Q = 100 * c0.info["Q"]
    c = continuum.build_case("heap", model=model, n_cells=60, small_slope=True, Q=Q)
    thn = continuum.get_model(model).theta_n(c.params)
    h0 = (thn - math.radians(5)) * c.grid.x
    init = continuum.State(c.grid, h0, np.zeros(60))
    case = c.__class__(**{**c.__dict__, "initial": init,
                          "t_end": 8 * c.info["L"] / c.params.v_up,
                          "times": np.linspace(0, 8 * c.info["L"] / c.params.v_up, 5)})
    r = continuum.solve_case(case, scheme="muscl-minmod")
    assert np.all(r.R >= 0) and np.all(np.isfinite(r.h))
    assert abs(r.mass_error) < roundoff(r.steps, Q * r.t[-1] + np.sum(np.abs(h0)) * c.grid.dx)
    assert r.R[1].max() > 0
    R_in = c.info["R_steady"]
    if model != "bcre":  # BCRE's exchange vanishes with R: the slope relaxes only under flow
        np.testing.assert_allclose(r.R[-1], R_in, rtol=0.02)
        np.testing.assert_allclose(r.theta[-1][1:], thn, atol=0.01)


def test_small_slope_and_exact_angle_agree_as_slope_goes_to_zero():
    """Scale all angles by ε: the difference between θ = ∂h/∂x and arctan(∂h/∂x)
    vanishes like ε² (arctan s − s ~ s³/3)."""
    diffs = []
    eps_list = (1.0, 0.5, 0.25, 0.125)
    for eps in eps_list:
        P = continuum.Parameters(theta_dyn=eps * math.radians(25))
        out = []
        for small in (True, False):
            r = continuum.solve("avalanche", P, model="saint_venant", n_cells=100,
                                small_slope=small, dtheta_deg=2.0 * eps, n_out=3,
                                t_end=0.3)
            out.append(r)
        a, b = out
        diffs.append(np.sum(np.abs(a.R[-1] - b.R[-1])) / np.sum(np.abs(a.R[-1])))
    diffs = np.array(diffs)
    order = np.polyfit(np.log(eps_list), np.log(diffs), 1)[0]
    assert np.all(np.diff(diffs) < 0)
    assert order > 1.8, (diffs, order)
    assert diffs[-1] < 0.01
