"""Behaviour of every model's exchange for thin layers, below the screening length λ.

Beside the kernels' comparison with naive code (tests/test_continuum_naive.py), what
the exchange does to a layer thinner than λ, for every model of the registry
(:data:`continuum.MODELS`), at the kernel and through the solver on the periodic
homogeneous slope (uniform R: the flux divergence is zero, so R obeys dR/dt = E(R)):

* the four paper models (continuum/laws.py): for θ < θ_max the crossover
  f = R/λ applies to both signs, E = rate·(θ − θ_n)·R/λ, so a thin layer deposits
  below θ_n and grows between θ_n and θ_max exponentially, at the rate
  k = rate·|θ − θ_n|/λ; at or above θ_max it grows at the full rate·(θ − θ_n)
  whatever R (the static bed fails by itself). BCRE's E = γ·R·(θ − θ_n) is ∝ R at
  every thickness: λ plays no part;
* μ(I) (continuum/models/mu_i.py): only deposition is screened, E = v(θ)·(tan θ − μ_s)·R/λ
  below μ_s; above μ_s a thin layer grows at the full rate.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import continuum
from continuum import laws
from continuum.models import mu_i as mu_i_kernels

LAM = 0.004               # λ = 2 d
DTH = math.radians(2.0)   # |θ − θ_n|
PAPER = [k for k, m in continuum.MODELS.items() if m.FLUX]   # the paper's laws
SATURATED = [m for m in PAPER if m != "bcre"]


def params(theta_max_above=math.radians(5.0)):
    p = continuum.Parameters(lam=LAM)
    return p.with_(theta_max=p.theta_n + theta_max_above)


def test_every_model_is_covered():
    assert set(continuum.models.BUILTIN) == set(PAPER) | {"mu_i"}


def exchange(m, R, theta, p):
    """The model's kernel E at the angle θ: with small_slope its tangent is the angle
    itself, so the paper's laws see θ exactly."""
    return m.module.exchange(R, theta, True, p)


@pytest.mark.parametrize("name", SATURATED)
def test_paper_kernel_screens_both_signs_below_theta_max(name):
    m, P = continuum.get_model(name), params()
    p = m.vector(P)
    th_n, rate = m.theta_n(P), m.rate(P)
    for sign in (-1.0, 1.0):          # deposition below θ_n, growth between θ_n and θ_max
        theta = th_n + sign * DTH
        E = [exchange(m, R, theta, p) for R in (0.25 * LAM, 0.5 * LAM, LAM, 2 * LAM)]
        assert math.isclose(E[0], sign * rate * DTH * 0.25, rel_tol=1e-12)
        assert math.isclose(E[1], 2 * E[0], rel_tol=1e-12)             # ∝ R below λ
        assert E[2] == E[3] == pytest.approx(sign * rate * DTH, rel=1e-12)   # saturated above
        assert math.isclose(m.module.exchange_rate(0.0, theta, True, p), rate * DTH / LAM,
                            rel_tol=1e-12)
    # at or above θ_max: the full rate for a thin layer and for a bare bed
    theta = m.vector(P)[laws.P_THETA_MAX] + DTH
    full = rate * (theta - th_n)
    for R in (0.0, 0.25 * LAM):
        assert math.isclose(exchange(m, R, theta, p), full, rel_tol=1e-12)
    # a bare bed below θ_max stays at rest
    assert exchange(m, 0.0, th_n + DTH, p) == 0.0


def test_bcre_exchange_is_proportional_to_R_at_every_thickness():
    m, P = continuum.get_model("bcre"), params()
    p = m.vector(P)
    gamma = P.gamma
    for theta in (P.theta_n - DTH, P.theta_n + DTH, P.theta_max + DTH):
        for R in (0.25 * LAM, 3 * LAM):
            assert math.isclose(exchange(m, R, theta, p),
                                gamma * R * (theta - P.theta_n), rel_tol=1e-12)
    assert exchange(m, 0.0, P.theta_max + DTH, p) == 0.0


def _mu_i_vector():
    case = continuum.build_case("homogeneous", continuum.Parameters(lam=LAM), model="mu_i",
                                n_cells=8)
    return case.params, continuum.get_model("mu_i").vector(case.params)


def test_mu_i_kernel_screens_deposition_only():
    """Below its threshold (tan θ_1 by default, the bed's static friction of a thick layer:
    continuum.params.Rheology.mu_stop) a thin layer deposits at a rate ∝ R/λ; above it,
    it grows at the full rate whatever its thickness."""
    P, p = _mu_i_vector()
    mu_t = P.rheology.mu_stop
    assert P.rheology.threshold == "theta_1" and mu_t > P.rheology.mu_s
    for s, screened in ((mu_t - 0.03, True), (mu_t + 0.03, False)):
        v = mu_i_kernels.exchange_speed(s, False, p)
        full = v * (s - mu_t)
        for R in (0.25 * LAM, 0.5 * LAM):
            want = full * R / LAM if screened else full
            assert math.isclose(mu_i_kernels.exchange(R, s, False, p), want, rel_tol=1e-12)
        assert math.isclose(mu_i_kernels.exchange(2 * LAM, s, False, p), full, rel_tol=1e-12)


def _homogeneous(name, dtheta, R0, k_t, P=None, *, scheme="muscl-minmod", cfl=0.1):
    """Solve the homogeneous slope θ_n + dtheta with R0 up to t = k_t/k, k = |E(R0)|/R0."""
    P = params() if P is None else P
    case = continuum.build_case("homogeneous", P, model=name, n_cells=8, R0=R0,
                                dtheta_deg=math.degrees(dtheta), n_out=5, t_end=1.0)
    m = continuum.get_model(name)
    theta0 = m.theta_n(case.params) + dtheta
    if m.name == "mu_i":
        s = math.tan(theta0)
        E0 = mu_i_kernels.exchange(R0, s, False, m.vector(case.params))
    else:
        E0 = exchange(m, R0, theta0, m.vector(case.params))
    t_end = k_t / (abs(E0) / R0)
    times = np.linspace(0.0, t_end, 5)
    import dataclasses

    case = dataclasses.replace(case, times=times, t_end=float(t_end))
    r = continuum.solve_case(case, scheme=scheme, cfl=cfl)
    return r, E0, times


@pytest.mark.parametrize("name", PAPER + ["mu_i"])
def test_thin_layer_deposits_exponentially_below_theta_n(name):
    """R0 = λ/5 below θ_n: R = R0·exp(−k t), k = rate·|δθ|/λ (BCRE: γ|δθ|), never the
    linear law's R0 − rate·|δθ|·t, which would empty the layer at k t = 1/5; at k t = 1:
    R/R0 = e^−1 = 0.3679. The time integration (SSP-RK2 on dR/dt = −kR) is second order:
    at CFL 0.1 the error is at most 1.1e-4 relative (measured, BCRE; 2.2e-5 the others),
    at CFL 0.2 four times that (measured ratios 4.0, 3.9)."""
    R0 = LAM / 5
    P = continuum.Parameters(lam=LAM) if name == "mu_i" else params()
    errors = []
    for cfl in (0.2, 0.1):
        r, E0, times = _homogeneous(name, -DTH, R0, 1.0, P, cfl=cfl)
        k = abs(E0) / R0
        R = r.R[:, 0]
        assert np.allclose(r.R, R[:, None], rtol=1e-12, atol=0)          # stays uniform
        errors.append(np.max(np.abs(R / (R0 * np.exp(-k * times)) - 1.0)))
        # mass: what leaves the layer lands on the bed (h + R constant)
        np.testing.assert_allclose(r.h[:, 0] + R, r.h[0, 0] + R0, rtol=0, atol=1e-15)
    assert errors[1] < 3e-4, errors
    assert 3.5 < errors[0] / errors[1] < 4.5, errors
    assert math.isclose(R[-1] / R0, 0.3679, rel_tol=3e-4)
    if name != "bcre" and name != "mu_i":
        assert math.isclose(k, continuum.get_model(name).rate(P) * DTH / LAM, rel_tol=1e-12)


@pytest.mark.parametrize("name", SATURATED)
def test_thin_layer_grows_exponentially_between_theta_n_and_theta_max(name):
    """R0 = λ/5 at θ_n + 2° < θ_max = θ_n + 5°: R = R0·exp(k t), k = rate·δθ/λ, until
    R reaches λ (here R(k t = 1) = 0.54 λ)."""
    R0 = LAM / 5
    r, E0, times = _homogeneous(name, DTH, R0, 1.0)
    k = E0 / R0
    assert math.isclose(k, continuum.get_model(name).rate(params()) * DTH / LAM, rel_tol=1e-12)
    np.testing.assert_allclose(r.R[:, 0], R0 * np.exp(k * times), rtol=3e-4)


@pytest.mark.parametrize("name", SATURATED)
def test_thin_layer_above_theta_max_grows_at_the_full_rate(name):
    """θ_max = θ_n + 1°, slope θ_n + 2°: E = rate·δθ whatever R, R = R0 + rate·δθ·t exactly."""
    R0 = LAM / 5
    P = params(theta_max_above=math.radians(1.0))
    r, E0, times = _homogeneous(name, DTH, R0, 1.0, P)
    assert math.isclose(E0, continuum.get_model(name).rate(P) * DTH, rel_tol=1e-12)
    np.testing.assert_allclose(r.R[:, 0], R0 + E0 * times, rtol=1e-12)


def test_bcre_thin_layer_grows_exponentially_whatever_lambda():
    R0 = LAM / 5
    for lam in (0.0, LAM):
        P = params().with_(lam=lam)
        r, E0, times = _homogeneous("bcre", DTH, R0, 1.0, P)
        assert math.isclose(E0 / R0, P.gamma * DTH, rel_tol=1e-12)
        np.testing.assert_allclose(r.R[:, 0], R0 * np.exp(P.gamma * DTH * times), rtol=3e-4)


def test_mu_i_thin_layer_above_mu_s_grows_at_the_full_rate():
    R0 = LAM / 5
    r, E0, times = _homogeneous("mu_i", DTH, R0, 1.0, continuum.Parameters(lam=LAM))
    np.testing.assert_allclose(r.R[:, 0], R0 + E0 * times, rtol=1e-10)
