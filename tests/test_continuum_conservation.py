"""h + R conserved to round-off and R ≥ 0 on random initial conditions (hypothesis),
including R = 0 regions, steps in h and slopes far above θ_n, for every model and scheme."""
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

import continuum
from continuum import Boundary, Grid, Solver, State

#: the paper's four models (the laws continuum.analytic solves)
PAPER = [k for k, m in continuum.MODELS.items() if m.FLUX]

P = continuum.Parameters(lam=0.0)
N = 24
L = 0.05


@st.composite
def piles(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    x = Grid(0.0, L, N).x
    slope = draw(st.floats(-0.2, 1.4))  # up to ~55 deg, far above theta_n
    h = slope * x + rng.normal(0, 0.002, N)
    for _ in range(draw(st.integers(0, 3))):  # steps in h
        h[rng.integers(0, N):] += rng.normal(0, 0.01)
    R = np.abs(rng.normal(0, 0.004, N))
    R[rng.random(N) < draw(st.floats(0, 1))] = 0.0  # R = 0 regions
    lam = draw(st.sampled_from([0.0, 0.002]))
    theta_max = draw(st.sampled_from([0.0, 0.2]))
    return h, R, lam, theta_max


SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def run(h, R, lam, theta_max, model, scheme, boundary, source=None):
    params = P.with_(lam=lam, theta_max=P.theta_n + theta_max)
    grid = Grid(0.0, L, N)
    s0 = State(grid, h, R)
    solver = Solver(model, params, boundary, scheme=scheme, small_slope=False, source=source)
    s1 = solver.advance(s0, 0.05, max_steps=300)
    return s0, s1, solver


@SETTINGS
@given(piles())
def test_closed_box_conserves_mass(pile):
    """Walls at both ends: Σ(h + R)·dx is constant to round-off, R ≥ 0."""
    h, R, lam, thm = pile
    scale = np.sum(np.abs(h) + R) * (L / N)
    for model in PAPER:
        for scheme in continuum.SCHEMES:
            s0, s1, _ = run(h, R, lam, thm, model, scheme, Boundary("wall", "wall"))
            assert np.all(s1.R >= 0.0), (model, scheme, s1.R.min())
            assert abs(s1.mass - s0.mass) <= 1e-13 * scale + 1e-18, (model, scheme)
            assert np.all(np.isfinite(s1.h))


@SETTINGS
@given(piles(), st.floats(0.0, 0.01))
def test_open_pile_budget(pile, Q):
    """Open foot and inflow at the top: the change of mass equals the boundary fluxes."""
    h, R, lam, thm = pile
    h = h - h[0]
    scale = np.sum(np.abs(h) + R) * (L / N) + Q * 0.05
    for model in PAPER:
        for scheme in continuum.SCHEMES:
            s0, s1, solver = run(h, R, lam, thm, model, scheme,
                                 Boundary("open", "inflow", 0.0, Q))
            assert np.all(s1.R >= 0.0)
            assert abs(solver.mass_budget(s0, s1)) <= 1e-13 * scale + 1e-18


@SETTINGS
@given(piles(), st.floats(0.0, 2.0))
def test_periodic_with_feed(pile, omega):
    """Periodic ends and a zero-mean feed S: mass constant to round-off, R ≥ 0."""
    h, R, lam, thm = pile
    x = Grid(0.0, L, N).x
    source = omega * (x - x.mean())
    scale = np.sum(np.abs(h) + R) * (L / N)
    for model in PAPER:
        for scheme in continuum.SCHEMES:
            s0, s1, solver = run(h, R, lam, thm, model, scheme,
                                 Boundary("periodic", "periodic", h_period=0.0), source)
            assert np.all(s1.R >= 0.0)
            assert abs(solver.mass_budget(s0, s1)) <= 1e-13 * scale + 1e-18
