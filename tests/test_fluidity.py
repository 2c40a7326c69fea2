"""continuum.fluidity: the non-local fluidity's steady column against a manufactured solution
(its order), its local limit and its h_stop."""
import math

import numpy as np
import pytest

from continuum.errors import ContinuumError
from continuum.fluidity import layer_profile, local_fluidity, residual, steady_fluidity

D = 0.002
RHO_G = 10.5
G = 9.81
LAW = dict(mu_s=0.27, b=0.94, A=1.2, d=D, rho_g=RHO_G)


def _layer(H, theta_deg, n, phi=0.8):
    z = (np.arange(n) + 0.5) * H / n
    th = math.radians(theta_deg)
    return z, np.full(n, math.tan(th)), phi * RHO_G * G * math.cos(th) * (H - z)


def test_manufactured_solution_converges_at_second_order():
    """g_m = G0·sin(πz/2H) (g = 0 at the bottom, flat at the top) with μ and P varying with
    depth, held by the source that makes it steady: the max error falls 4× per halving.
    G0 = 60/s is the scale of g_loc in this column, where g_m is the stable steady state
    that the solver reaches from g_loc (at G0 = 5/s the same equations have a second,
    stable root far from it, and the pseudo-time goes there)."""
    H = 20 * D
    errs = []
    for n in (25, 50, 100, 200):
        z = (np.arange(n) + 0.5) * H / n
        mu = 0.30 + 0.1 * z / H
        P = RHO_G * G * (1.1 * H - z)
        G0 = 60.0
        gm = G0 * np.sin(math.pi * z / (2 * H))
        gpp = -(math.pi / (2 * H)) ** 2 * gm
        c = LAW["b"] * np.sqrt(RHO_G * D * D / P) * mu
        src = -((LAW["A"] * D) ** 2 * gpp + (mu - LAW["mu_s"]) * gm - c * gm * gm)
        g, info = steady_fluidity(mu, P, H, source=src, **LAW)
        assert info["converged"]
        errs.append(np.max(np.abs(g - gm)) / G0)
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.9), orders
    assert errs[-1] < 1e-6


def test_a_thick_layer_follows_the_local_law_inside():
    """ξ = A d/√(tan θ − μ_s) = 3.3 d in a 200 d layer: between 0.2 and 0.8 of its height g is
    g_loc to ξ²·|g_loc''/g_loc| ≤ 0.2 % (g_loc ∝ √(H − z)), and the speed profile is Bagnold's
    there; the steady equations hold to the solver's tolerance."""
    H, n = 200 * D, 800
    z, mu, P = _layer(H, 21.8, n)
    g, info = steady_fluidity(mu, P, H, **LAW)
    assert info["converged"] and info["flowing"]
    gl = local_fluidity(mu, P, LAW["mu_s"], LAW["b"], D, RHO_G)
    inside = (z > 0.2 * H) & (z < 0.8 * H)
    np.testing.assert_allclose(g[inside], gl[inside], rtol=2e-3)
    F = residual(g, mu, P, dz=info["dz"], **{k: LAW[k] for k in LAW})
    assert np.max(np.abs(F)) < 1e-8 * np.max(np.abs((mu - LAW["mu_s"]) * gl))
    gd, v = layer_profile(g, mu, info["dz"])
    assert np.all(np.diff(v) > 0)


@pytest.mark.parametrize("theta_deg", [17.0, 20.0])
def test_a_uniform_layer_stops_below_h_stop_and_flows_above(theta_deg):
    """The threshold of :func:`coarse_grain.rheology.tan_theta_stop_nonlocal`: a layer 10 %
    thinner than h_stop(θ) decays to g = 0 from g_loc, one 10 % thicker flows."""
    from coarse_grain.rheology import tan_theta_stop_nonlocal

    t = math.tan(math.radians(theta_deg))
    h_stop = math.pi * LAW["A"] / (2 * math.sqrt(t - LAW["mu_s"]))       # in d
    assert tan_theta_stop_nonlocal(h_stop, LAW["mu_s"], LAW["A"]) == pytest.approx(t)
    for factor, flows in ((0.9, False), (1.1, True)):
        H = factor * h_stop * D
        z, mu, P = _layer(H, theta_deg, 200)
        g, info = steady_fluidity(mu, P, H, **LAW)
        assert info["flowing"] is flows, (factor, g.max())


def test_bad_columns_are_refused():
    z, mu, P = _layer(10 * D, 20.0, 10)
    with pytest.raises(ContinuumError, match="P finite and > 0"):
        steady_fluidity(mu, np.zeros_like(P), 10 * D, **LAW)
    with pytest.raises(ContinuumError, match="same length"):
        steady_fluidity(mu[:5], P, 10 * D, **LAW)
    with pytest.raises(ContinuumError, match="A must be"):
        steady_fluidity(mu, P, 10 * D, **dict(LAW, A=-1.0))
