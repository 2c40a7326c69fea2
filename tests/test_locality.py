"""The locality measurement (coarse_grain.locality) on synthetic fields whose μ, I, φ and creep
length are known in closed form."""
import math

import numpy as np
import pytest

from coarse_grain.errors import CoarseGrainError
from coarse_grain.fields import FieldSet
from coarse_grain.locality import (Locality, creep_length, frame_stresses, inertial_law, mu_law,
                                   normal_profiles)

D = 0.002
G = 9.81
RHO_G = 10.5          # kg/m² (steel disks of d = 2 mm: about 10.5)
PHI0 = 0.8
THETA = math.radians(22.0)
H = 8.0 * D           # the layer above the interface
ELL = 1.5 * D         # the creep length below it
GAMMA = 0.12 * math.sqrt(G / D)
B0 = 20.0 * D         # the interface line z = tan θ·x + B0
MU0, MU1 = 0.35, 0.01 / D   # μ(Z) = MU0 + MU1·Z in the layer


def synthetic(h_d=0.1, mu1=MU1):
    """Fields (z, x) of a tilted layer: φ0 below Z = H; s = Γ·(Z + ℓ) above the interface
    and Γ·ℓ·exp(Z/ℓ) below (continuous with its slope); P = ρ_g φ0 g cos θ (H − Z) linear;
    τ = μ(Z)·P; σ_XX = σ_ZZ."""
    x = np.arange(0.0, 40.0 * D + 1e-12, h_d * D)
    z = np.arange(0.0, 45.0 * D + 1e-12, h_d * D)
    X, Zg = np.meshgrid(x, z)
    c, s = math.cos(THETA), math.sin(THETA)
    Zn = (Zg - math.tan(THETA) * X - B0) * c
    inside = Zn < H
    phi = np.where(inside, PHI0, 0.0)
    speed = np.where(Zn >= 0, GAMMA * (Zn + ELL), GAMMA * ELL * np.exp(np.minimum(Zn, 0) / ELL))
    speed = np.where(inside, speed, 0.0)
    u_x, u_z = -speed * c, -speed * s
    P = np.where(inside, RHO_G * PHI0 * G * c * (H - Zn), 0.0)
    tau = (MU0 + mu1 * Zn) * P
    # tangent-frame tensor: σ_XZ = σ_ZX = −τ, σ_ZZ = σ_XX = −P; lab = Q σ' Qᵀ, Q = [X̂ Ẑ]
    Q = np.array([[c, -s], [s, c]])
    sp = np.array([[-P, -tau], [-tau, -P]])            # (A, B, z, x)
    lab = np.einsum("aA,ABij,bB->abij", Q, sp, Q)
    stress = {"xx": lab[0, 0], "xz": lab[0, 1], "zx": lab[1, 0], "zz": lab[1, 1]}
    return x, z, phi, u_x, u_z, stress, P, tau


def test_frame_stresses_invert_the_rotation():
    x, z, phi, ux, uz, st, P, tau = synthetic(h_d=0.5)
    sXZ, sZZ = frame_stresses(st, THETA)
    np.testing.assert_allclose(-sZZ, P, atol=1e-12 * P.max())
    np.testing.assert_allclose(-sXZ, tau, atol=1e-12 * P.max())


def test_profiles_recover_mu_P_I_exactly_where_the_fields_are_linear():
    """P and the linear speed are linear in (x, z): bilinear sampling is exact there, and so
    are μ (τ quadratic: its error is the bilinear bound h²·max|τ''|/8 ≪ 1e-3) and I."""
    h = 0.1
    x, z, phi, ux, uz, st, P, tau = synthetic(h_d=h)
    Z = np.arange(-6.0, 8.0, 0.25) * D
    x_p = np.array([15.0, 20.0, 25.0]) * D
    prof = normal_profiles(x, z, phi, ux, uz, st, THETA, (math.tan(THETA), B0), x_p, Z, D, RHO_G)
    layer = (Z > 0.5 * D) & (Z < H - 0.5 * D)
    P_exact = RHO_G * PHI0 * G * math.cos(THETA) * (H - Z)
    np.testing.assert_allclose(prof["P"][:, layer], np.broadcast_to(P_exact[layer], (3, layer.sum())),
                               rtol=1e-10)
    mu_exact = MU0 + MU1 * Z
    # τ'' along z: 2·μ1·P'·cos²θ-ish, bounded by 2·MU1·ρφg; the bound over P
    bound = (h * D) ** 2 / 8 * 2 * MU1 * RHO_G * PHI0 * G * 2 / P_exact[layer].min()
    assert np.max(np.abs(prof["mu"][:, layer] - mu_exact[layer])) < max(bound, 1e-12)
    np.testing.assert_allclose(prof["shear_rate"][:, layer], GAMMA, rtol=1e-9)
    I_exact = GAMMA * D / np.sqrt(P_exact / RHO_G)
    np.testing.assert_allclose(prof["I"][:, layer], np.broadcast_to(I_exact[layer], (3, layer.sum())),
                               rtol=1e-9)
    np.testing.assert_allclose(prof["phi"][:, layer], PHI0)
    # the speed is the synthetic one, below the interface too (interpolation of exp: h²/8ℓ²)
    below = Z < -0.5 * D
    s_exact = GAMMA * ELL * np.exp(Z[below] / ELL)
    np.testing.assert_allclose(prof["speed"][:, below], np.broadcast_to(s_exact, (3, below.sum())),
                               rtol=(h * D / ELL) ** 2 / 8 * 1.5)


def test_creep_length_of_an_exponential_tail_and_the_noise_cut():
    """ℓ_c of s = Γℓ·exp(Z/ℓ) is ℓ; the fit stops where s is no longer 3 errors above zero
    (errors 1 % of s plus a floor 1e-4·Γℓ: there s = 3·err, Z = ℓ·ln(3e-4/0.97))."""
    Z = np.arange(-12.0, 8.0, 0.125) * D
    s = np.where(Z >= 0, GAMMA * (Z + ELL), GAMMA * ELL * np.exp(np.minimum(Z, 0) / ELL))
    err = 0.01 * s + 1e-4 * GAMMA * ELL
    lc, lce, (lo, hi), n = creep_length(Z, s, err)
    assert lc == pytest.approx(ELL, rel=1e-9)
    assert 0 < lce < 0.01 * ELL      # the errors given (1 %), not the residual (0)
    z_cut = ELL * math.log(3e-4 / 0.97)
    assert z_cut - 0.125 * D <= lo <= z_cut + 0.125 * D
    assert hi <= ELL * math.log(0.1 * s.max() / (GAMMA * ELL)) + 1e-12
    # too few nodes above the noise: not measured
    lc, _, _, n = creep_length(Z, s, 0.5 * s)
    assert math.isnan(lc) and n < 3


def test_the_law_and_its_inverse():
    law = dict(mu_s=0.21, mu_2=0.80, I_0=0.30)
    I = np.array([1e-4, 0.01, 0.1, 0.5, 3.0])
    np.testing.assert_allclose(inertial_law(mu_law(I, **law), **law), I, rtol=1e-12)
    assert inertial_law(0.2, **law) == 0.0 and inertial_law(0.9, **law) == np.inf
    assert mu_law(0.0, **law) == pytest.approx(0.21)


def _fieldset(noise=0.0):
    """Three blocks: the fields times 1 − noise, 1 and 1 + noise (μ exact in each, the block
    means of I off by (1 − noise²/8 ...) − 1 ≈ 1e-5 at 1 %)."""
    x, z, phi, ux, uz, st, P, tau = synthetic(h_d=0.25)

    def blk(a):
        return np.stack([a * (1 + noise * k) for k in (-1, 0, 1)])

    sb = {k: blk(v) for k, v in st.items()}
    geometry = {"kind": "heap", "d": D, "g": G}
    zeros = np.zeros_like(phi)
    return FieldSet(x=x, z=z, t=np.array([0.0]), phi=phi[None], u_rel_x=ux[None], u_rel_z=uz[None],
                    phi_mean=phi, rho_mean=phi * RHO_G, u_x_mean=ux, u_z_mean=uz, u_rel_x_mean=ux,
                    u_rel_z_mean=uz, phi_std=zeros, u_rel_x_std=zeros, u_rel_z_std=zeros,
                    phi_block=blk(phi), u_rel_x_block=blk(ux), u_rel_z_block=blk(uz),
                    geometry=geometry, method={}, stress=st, stress_block=sb)


def test_locality_on_a_fieldset_finds_the_frame_the_law_departure_and_the_creep():
    """Through the flowing layer's own interface (the fit's zero of s = Γ·(Z + ℓ) lies ℓ below
    the synthetic one) and θ, ρ_g from ρ/φ, and Δμ = μ − μ_law(I) depth by depth."""
    law = dict(mu_s=0.21, mu_2=0.80, I_0=0.30)
    loc = Locality(law=law).compute(_fieldset(noise=0.01))
    r = loc.results
    assert math.degrees(r["theta"]) == pytest.approx(22.0, abs=1e-6)
    assert r["rho_g"] == pytest.approx(RHO_G, rel=1e-12)
    Zs = r["Z"] - ELL       # the synthetic Z of the measured one
    mid = (Zs > 1.0 * D) & (Zs < H - 1.0 * D)
    p = r["profiles"]
    np.testing.assert_allclose(p["mu_avg"][mid], (MU0 + MU1 * Zs)[mid], rtol=2e-3)
    P_exact = RHO_G * PHI0 * G * math.cos(THETA) * np.maximum(H - Zs, 1e-3 * D)
    I_exact = GAMMA * D / np.sqrt(P_exact / RHO_G)
    np.testing.assert_allclose(p["I_avg"][mid], I_exact[mid], rtol=2e-3)
    np.testing.assert_allclose(r["delta_mu"][mid], (MU0 + MU1 * Zs - mu_law(I_exact, **law))[mid],
                               atol=2e-3)
    # 1 % block scatter: the speed's standard error is 1 %/√3 of it
    np.testing.assert_allclose(p["speed_avg_err"][mid], 0.01 / math.sqrt(3) * p["speed_avg"][mid],
                               rtol=1e-6)
    assert r["Z_surface_avg"] == pytest.approx(H + ELL, abs=0.3 * D)
    lc = loc.summary()["creep_length_d"]
    assert lc["value"] == pytest.approx(ELL / D, rel=0.02)


def test_locality_refuses_fields_without_stresses():
    fs = _fieldset()
    fs.stress = fs.stress_block = None
    with pytest.raises(CoarseGrainError, match="run.stresses"):
        Locality().compute(fs)
    with pytest.raises(CoarseGrainError, match="dZ_d"):
        Locality(dZ_d=0)


# ----------------------------------------------------------------- the incline's thresholds
def test_nonlocal_threshold_is_the_first_unstable_mode():
    """tan θ_stop(h) = μ_s + (πA/2h)²: the growth rate (tan θ − μ_s) − A²(π/2h)² of the mode
    sin(πz/2h) of t_0 ∂g/∂t = A² g'' + (tan θ − μ_s) g (d = 1; g(0) = 0, g'(h) = 0) vanishes
    there; checked on a finite-difference operator (second order in the step)."""
    from coarse_grain.rheology import tan_theta_stop_nonlocal

    mu_s, A, h = 0.27, 1.2, 10.0
    errs = []
    for n in (100, 200):
        dz = h / n
        # nodes z_1..z_n (z_0 = 0 Dirichlet), ghost z_{n+1} = z_{n-1} (Neumann)
        L = (np.diag(-2.0 * np.ones(n)) + np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1))
        L[-1, -2] = 2.0
        lam_max = np.max(np.linalg.eigvals(A**2 * L / dz**2).real)   # the least negative
        tan_stop = mu_s - lam_max                                    # growth rate 0
        errs.append(abs(tan_stop - tan_theta_stop_nonlocal(h, mu_s, A)))
    assert errs[1] < 1e-5
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.05)


@pytest.mark.parametrize("law", ["nonlocal", "pouliquen_thick"])
def test_stop_outcomes_fit_recovers_a_known_threshold(law):
    """Outcomes drawn from Φ((tan θ_stop(h) − tan θ)/σ) with known parameters, 40 runs per
    point: the maximum-likelihood fit returns them within 3 of its own errors."""
    from scipy.stats import norm

    from coarse_grain.rheology import _stop_threshold, fit_stop_outcomes

    rng = np.random.default_rng(3)
    true = (0.27, 1.2, 0.015) if law == "nonlocal" else (0.25, 0.6, 0.015)
    hs, ths = np.meshgrid([8.0, 12.0, 16.0, 24.0], np.radians(np.arange(14.0, 21.01, 0.5)))
    h, th = hs.ravel(), ths.ravel()
    n = np.full(h.size, 40)
    p = norm.cdf((_stop_threshold(law, h, true[:2]) - np.tan(th)) / true[2])
    k = rng.binomial(n, p)
    fit, info = fit_stop_outcomes(h, th, k, n, law=law)
    assert fit.constrained
    for (v, e), t in zip(fit.values(), true):
        assert abs(v - t) < 3 * e, (v, e, t)
    assert info["runs"] == n.sum()
    with pytest.raises(CoarseGrainError, match="2 thicknesses"):
        fit_stop_outcomes([8.0] * 5, th[:5], k[:5], n[:5])


def test_a_transient_is_measured_over_its_flowing_blocks():
    """Blocks whose dense nodes move at under half the fastest block's speed are left out
    (an avalanche's stopping blocks), and the measurement on the others is theirs."""
    from coarse_grain.locality import flowing_blocks

    fs = _fieldset(noise=0.01)
    fs.u_rel_x_block[2] *= 0.1
    fs.u_rel_z_block[2] *= 0.1
    assert flowing_blocks(fs) == [0, 1]
    loc = Locality().compute(fs, blocks=flowing_blocks(fs))
    assert loc.summary()["blocks"] == [0, 1]
    with pytest.raises(CoarseGrainError, match="blocks"):
        Locality().compute(fs, blocks=[5])


# ----------------------------------------------------------------- runs.locality
def _record(seed, mu_shift, err=0.01):
    Z = [-2.0, -1.0, 0.0, 1.0, 2.0]
    rec = {"scene": "drum", "seed": seed, "kind": "drum", "dem_ran": True, "Z": Z,
           "Z_surface": 2.5, "theta_deg": 21.0 + seed, "phi_bulk": 0.8,
           "summary": {"creep_length_d": {"value": 2.0 + 0.1 * seed, "uncertainty": 0.05}}}
    for q in ("speed", "shear_rate", "P", "tau", "I", "phi"):
        rec[q] = [0.8] * 5 if q == "phi" else [0.1] * 5
        rec[q + "_err"] = [err] * 5
    rec["mu"] = [0.3 + mu_shift] * 5
    rec["mu_err"] = [err] * 5
    rec["delta_mu"] = [0.0, 0.0, 0.1 + mu_shift, 0.1 + mu_shift, 0.0]
    rec["delta_mu_err"] = [err] * 5
    return rec


def test_seeds_combine_with_the_larger_of_their_scatter_and_their_errors():
    from runs.locality import combine, leaves_the_law

    # two seeds 0.1 apart with errors 0.01: the scatter's standard error (0.05) wins
    sc = combine([_record(1, 0.0), _record(2, 0.1)])
    assert sc["mu"][0] == pytest.approx(0.35) and sc["mu_err"][0] == pytest.approx(0.05)
    # agreeing seeds: their own errors over √2
    sc2 = combine([_record(1, 0.0), _record(2, 0.0)])
    assert sc2["mu_err"][0] == pytest.approx(0.01 / math.sqrt(2))
    assert sc2["theta_deg"]["value"] == pytest.approx(22.5)
    assert sc2["theta_deg"]["uncertainty"] == pytest.approx(0.5)   # the seeds' standard error
    assert combine([_record(1, 0.0)])["theta_deg"]["uncertainty"] is None
    off = leaves_the_law(sc2)
    assert off["layer"] == {"nodes": 2, "off_law": 1, "delta_mu_min": 0.0, "delta_mu_max": 0.1,
                            "Z_off_law_d": [1.0, 1.0]}
    assert off["bed"]["off_law"] == 1 and off["bed"]["Z_off_law_d"] == [0.0, 0.0]


def test_incline_thresholds_from_a_rheology_file():
    """The stop/flow fits read the rheology's points, the thinnest layers left out, and take
    μ_s from its dense linear law and its μ(I) fit when given."""
    from scipy.stats import norm

    from coarse_grain.rheology import tan_theta_stop_nonlocal
    from runs.locality import incline_thresholds

    rng = np.random.default_rng(11)
    points = []
    for H in (4.0, 8.0, 12.0, 16.0, 24.0):
        for th in np.arange(14.0, 22.01, 0.5):
            p = norm.cdf((tan_theta_stop_nonlocal(H, 0.27, 1.2) - math.tan(math.radians(th))) / 0.015)
            points.append({"thickness_d": H, "theta_deg": float(th), "seeds": 20,
                           "stopped": int(rng.binomial(20, p))})
    rheo = {"points": points, "fits": {"mu_linear_dense": {"mu_min": {"value": 0.27}},
                                       "mu_I_thick": {"mu_s": {"value": 0.21}}}}
    out = incline_thresholds(rheo)
    assert set(out) == {"nonlocal", "nonlocal_mu_s_dense_linear", "nonlocal_mu_s_mu_I",
                        "pouliquen_thick"}
    assert out["nonlocal"]["thicknesses_d"] == [8.0, 12.0, 16.0, 24.0]
    f = out["nonlocal"]["parameters"]
    assert abs(f["A"]["value"] - 1.2) < 3 * f["A"]["uncertainty"]
    # the likelihood ratio against the free fit (χ² of 1 degree of freedom): the true μ_s
    # given is not rejected at 1 % (2ΔlnL < 6.63), a wrong one is, far beyond (> 20)
    ll = out["nonlocal"]["log_likelihood"]
    assert 2 * (ll - out["nonlocal_mu_s_dense_linear"]["log_likelihood"]) < 6.63
    assert 2 * (ll - out["nonlocal_mu_s_mu_I"]["log_likelihood"]) > 20
    assert incline_thresholds({"points": []}) == {}


def test_locality_command_refuses_a_missing_rheology_file(tmp_path, capsys):
    from runs.cli import main

    code = main(["locality", "--quick", "-o", str(tmp_path / "o"), "--rheology",
                 str(tmp_path / "nope.json")])
    assert code != 0
    err = capsys.readouterr().err
    assert "nope.json" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_fluidity_prediction_under_a_measured_stress_profile():
    """A thick uniform layer (μ = tan θ, P linear, in units of d, ρ_g, g) whose measured I is
    the local linear law's: the local prediction matches it exactly, the fluidity's matches it
    inside the layer (ξ = 3.3 d ≪ 60 d), and both are zero where the profile is empty."""
    from runs.locality import fluidity_parameters, predict_profile

    Z = np.round(np.arange(-10.0, 50.0, 0.25), 9)
    mu = np.full(Z.size, math.tan(math.radians(21.8)))
    P = 0.8 * (50.0 - Z) * math.cos(math.radians(21.8))
    params = dict(mu_s=0.27, b=0.94, A=1.2)
    I = (mu - 0.27) / 0.94
    scene = {"Z": Z.tolist(), "mu": mu.tolist(), "P": P.tolist(), "I": I.tolist(),
             "phi": [0.8] * Z.size}
    out = predict_profile(scene, params)
    assert out["converged"]
    assert out["log10_ratio_local_layer"] == pytest.approx(0.0, abs=1e-12)
    assert abs(out["log10_ratio_nonlocal_layer"]) < 0.01
    assert out["zero_local_bed"] == 0 and out["nodes_bed"] == 41
    rheo = {"fits": {"mu_linear_dense": {"mu_min": {"value": 0.27, "uncertainty": 0.01},
                                         "b": {"value": 0.94, "uncertainty": 0.04}}}}
    th = {"nonlocal_mu_s_dense_linear": {"parameters": {"A": {"value": 1.2, "uncertainty": 0.1}}}}
    fp = fluidity_parameters(rheo, th)
    assert (fp["mu_s"], fp["b"], fp["A"]) == (0.27, 0.94, 1.2)
    assert fluidity_parameters({"fits": {}}, th) is None
