"""Inverse tests of the v_d and γ fits (coarse_grain.model_fits).

Data with known v_d and γ come from the continuum solver itself; seeded Gaussian
noise of a stated level is added; the fits must give back the parameters within
3 of their reported uncertainties, and that uncertainty must match the scatter of
the fitted values over 20 noise realisations within a factor 1.5. Data made with
Saint-Venant must leave a residual well above the noise. The directory fit runs
on a synthetic fields.h5 with a known flux.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import continuum
from coarse_grain import FieldSet, write_fields
from coarse_grain.errors import CoarseGrainError
from coarse_grain.model_fits import (calibration_entries, fit_directory, fit_gamma, fit_vd,
                                     rolling_flux)

D, G = 0.002, 9.81
V_D = 0.3 * math.sqrt(G * D)          # m/s, the truth of the inverse tests
GAMMA = 0.5 * math.sqrt(G / D)        # 1/s
PARAMS = continuum.Parameters(d=D, g=G, v_d=V_D, gamma=GAMMA)
N_REAL = 20
SIGMA_R = 0.05 * D                    # noise of R (m)
SIGMA_THETA = 0.001                   # noise of θ (rad)


def realisations(make_fit, truth):
    """Fits over N_REAL noise realisations: (values, reported uncertainties)."""
    rng = np.random.default_rng(12345)
    fits = [make_fit(rng) for _ in range(N_REAL)]
    return fits, np.array([truth(f)[0] for f in fits]), np.array([truth(f)[1] for f in fits])


def check_calibrated(values, uncs, true):
    """The fit within 3 σ of the truth; the scatter matches the mean σ within 1.5.

    The first realisation must lie within 3 σ, and at most one of the 20 outside
    (all 20 within 3 σ would fail 5 % of seeds for a correct σ).
    """
    z = (values - true) / uncs
    assert abs(z[0]) < 3 and np.sum(np.abs(z) >= 3) <= 1, z
    ratio = np.std(values, ddof=1) / np.mean(uncs)
    assert 1 / 1.5 < ratio < 1.5, ratio


@pytest.fixture(scope="module")
def homogeneous():
    return continuum.solve("homogeneous", PARAMS, model="bcre", n_cells=50, n_out=41)


def noisy(res, rng):
    return (res.R + rng.normal(0, SIGMA_R, res.R.shape),
            res.theta + rng.normal(0, SIGMA_THETA, res.R.shape))


def test_gamma_of_a_homogeneous_bcre_layer(homogeneous):
    res = homogeneous
    assert res.R[-1].mean() > 2.5 * res.R[0].mean()        # the layer grows, e-fold

    def make(rng):
        R, th = noisy(res, rng)
        return fit_gamma(res.t, res.x, R, th, PARAMS.theta_n, n_boot=100)

    fits, v, u = realisations(make, lambda f: (f.value, f.uncertainty))
    check_calibrated(v, u, GAMMA)
    # the residual of the integral form is the noise of R
    assert np.mean([f.residual_rms for f in fits]) == pytest.approx(SIGMA_R, rel=0.15)
    m = fits[0].method
    assert m["window"]["n_frames"] == 41 and m["n_points"] == 41 * 50
    assert m["residual_unit"] == "m" and m["theta_n"]["fitted"] is False


def test_gamma_theta_n_and_flux_of_bcre_waves():
    # small slopes: the case's period h_period = θ_n·L belongs to the small-slope form
    res = continuum.solve("waves", PARAMS, model="bcre", n_cells=100, n_out=81, t_end=0.2,
                          small_slope=True)
    assert np.ptp(res.theta) > math.radians(5)             # θ varies: θ_n is determined
    q_true = -V_D * res.R

    def make(rng):
        R, th = noisy(res, rng)
        q = q_true + rng.normal(0, V_D * SIGMA_R, res.R.shape)
        return fit_gamma(res.t, res.x, R, th, PARAMS.theta_n + 0.01, q=q, fit_theta_n=True,
                         n_boot=100)

    fits, v, u = realisations(make, lambda f: (f.value, f.uncertainty))
    check_calibrated(v, u, GAMMA)
    tn = np.array([f.others["theta_n"][0] for f in fits])
    tn_u = np.array([f.others["theta_n"][1] for f in fits])
    z = (tn - PARAMS.theta_n) / tn_u
    assert abs(z[0]) < 3 and np.sum(np.abs(z) >= 3) <= 1, z
    # θ_n's column bootstrap is conservative here (measured: 1.9x the scatter; resampling
    # columns also resamples the spread of θ that determines θ_n), never overconfident
    assert np.std(tn, ddof=1) < 1.5 * np.mean(tn_u)


def test_vd_of_a_steady_saturated_bcre_heap():
    Q = V_D * 5 * D
    L = 100 * D
    res = continuum.solve("heap", PARAMS, model="bcre_saturated", n_cells=100, n_out=41, Q=Q,
                          t_end=3 * L / V_D)
    steady = res.t >= 1.5 * L / V_D                       # the filling front has left
    R_true, t = res.R[steady], res.t[steady]
    assert np.allclose(R_true, Q / V_D, rtol=1e-3)
    sigma = 0.1 * D

    def make(rng):
        R = R_true + rng.normal(0, sigma, R_true.shape)
        return fit_vd(R, -Q, x=res.x, t=t, residual="R", n_boot=100)

    fits, v, u = realisations(make, lambda f: (f.value, f.uncertainty))
    check_calibrated(v, u, V_D)
    assert fits[0].residual_rms == pytest.approx(sigma, rel=0.1)
    assert fits[0].window["t_s"] == [float(t[0]), float(t[-1])]


def test_saint_venant_data_do_not_fit_bcre():
    """Saint-Venant grows R linearly, BCRE exponentially: the residual flags the model."""
    params = PARAMS.with_(gamma0=0.5 * math.sqrt(G / D))
    sv = continuum.solve("homogeneous", params, model="saint_venant", n_cells=50, n_out=41,
                         t_end=1.0)
    assert sv.R[-1].mean() > 3 * sv.R[0].mean()
    rng = np.random.default_rng(7)
    R, th = noisy(sv, rng)
    fit = fit_gamma(sv.t, sv.x, R, th, params.theta_n, n_boot=20)
    # BCRE data leave the noise (test above, within 15 %); these leave 5.7 times it
    assert fit.residual_rms > 3 * SIGMA_R


def test_rolling_flux_of_a_linear_profile():
    """φ = φ_b up to z_s, u_x = −Γ0·(z − z_i) above z_i: q = −Γ0·R²/2 (bulk-equivalent)."""
    z = np.arange(0, 40) * 0.25 * D
    phi_b, gamma0, z_i, z_s = 0.8, 30.0, 3.0 * D, 8.125 * D   # z_s between nodes
    zz = z[:, None] * np.ones((1, 3))
    phi = np.where(zz <= z_s, phi_b, 0.0)
    u = np.where(zz > z_i, -gamma0 * (zz - z_i), 0.0)
    q = rolling_flux(z, phi, u, np.array([z_i, z_i, np.nan]), phi_b)
    assert q[:2] == pytest.approx(-gamma0 * (z_s - z_i) ** 2 / 2, rel=0.02)
    assert np.isnan(q[2])                                   # no rolling layer


def test_errors_are_clear():
    R = np.full((4, 5), 2 * D)
    with pytest.raises(CoarseGrainError, match="no rolling layer"):
        fit_vd(np.full((4, 5), np.nan), -1e-4)
    with pytest.raises(CoarseGrainError, match="too few points"):
        fit_vd(R[:1, :2], -1e-4)
    with pytest.raises(CoarseGrainError, match="infinite"):
        fit_vd(np.where(R > 0, np.inf, R), -1e-4)
    with pytest.raises(CoarseGrainError, match="not finite"):
        fit_vd(R, np.full(R.shape, np.nan))
    with pytest.raises(CoarseGrainError, match="uphill"):
        fit_vd(R, +1e-4)
    t, x = np.arange(4.0), np.arange(5.0)
    with pytest.raises(CoarseGrainError, match="theta_n"):
        fit_gamma(t, x, R, np.zeros_like(R))
    with pytest.raises(CoarseGrainError, match="no rolling layer"):
        fit_gamma(t, x, np.zeros_like(R), np.zeros_like(R), 0.1)
    with pytest.raises(CoarseGrainError, match="too few points"):
        fit_gamma(t[:2], x[:2], R[:2, :2], np.zeros((2, 2)), 0.1)


# --------------------------------------------------------------------------- directory
def heap_fields(n_t=40):
    """A synthetic heap's FieldSet: per-frame layers of thickness R(x, t) flowing at
    a mean speed V_D (linear profile), bulk packing φ_b; q = −V_D·R exactly."""
    dx = 0.25 * D
    x = np.arange(0, 30 * D, dx)
    z = np.arange(0, 20 * D, dx)
    t = np.arange(n_t) * 2 * math.sqrt(D / G)
    phi_b, z_i = 0.8, 4.0 * D
    # R varies slowly in time (the running median of the directory fit keeps it)
    R = 5 * D * (1 + 0.3 * np.sin(4 * np.pi * np.arange(n_t) / n_t))[:, None] * np.ones((1, x.size))
    zz = z[None, :, None]
    z_s = z_i + R[:, None, :]
    phi = np.where(zz <= z_s, phi_b, 0.0)
    u = np.where((zz > z_i) & (zz <= z_s), -2 * V_D * (zz - z_i) / R[:, None, :], 0.0)
    mean = lambda a: a.mean(axis=0)                              # noqa: E731
    zeros = np.zeros((z.size, x.size))
    layer = {"z_s": z_i + R, "z_i": np.full(R.shape, z_i), "R": R, "h": np.full(R.shape, z_i),
             "R_perp": R, "theta": np.zeros(R.shape)}
    layer.update({k + "_mean": v.mean(axis=0) for k, v in list(layer.items())})
    geo = {"kind": "heap", "g": G, "d": D, "flow_direction": -1, "gravity_angle": 0.0}
    return FieldSet(x=x, z=z, t=t, phi=phi, u_rel_x=u, u_rel_z=np.zeros_like(u),
                    phi_mean=mean(phi), rho_mean=mean(phi) * 7800, u_x_mean=mean(u),
                    u_z_mean=zeros, u_rel_x_mean=mean(u), u_rel_z_mean=zeros, phi_std=zeros,
                    u_rel_x_std=zeros, u_rel_z_std=zeros, phi_block=phi[:2], u_rel_x_block=u[:2],
                    u_rel_z_block=np.zeros_like(u[:2]), geometry=geo, method={}, layer=layer), R


def test_fit_directory_of_a_synthetic_heap(tmp_path):
    fields, R = heap_fields()
    write_fields(fields, tmp_path / "fields.h5")
    # the heap carries its feed: Q = V_D·<R>
    Q = V_D * float(R.mean())
    fits = fit_directory(tmp_path, "heap", geometry={"base_length": 30 * D, "foot_x": 0.0,
                                                      "feed_flux": Q, "base_z": 0.0})
    v = fits["v_d"]
    assert v.value == pytest.approx(V_D, rel=0.02)
    assert v.method["residual_rms_relative"] < 0.03           # q = −v_d·R holds exactly
    assert v.window["x_m"][0] >= 0.2 * 30 * D - 1e-12 and v.window["x_m"][1] <= 0.8 * 30 * D
    assert fits["v_d_mass_balance"].value == pytest.approx(V_D, rel=0.02)
    cal = calibration_entries(fits, D, G)
    assert cal["v_d"]["unit"] == "m s-1"
    assert cal["v_d_dimensionless"]["value"] == pytest.approx(v.value / math.sqrt(G * D))
    assert "window" in cal["method"]["v_d"] and "residual_rms" in cal["method"]["v_d"]
    with pytest.raises(CoarseGrainError, match="theta_n"):
        fit_directory(tmp_path, "avalanche")
