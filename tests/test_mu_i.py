"""The depth-averaged μ(I) model (continuum.models.mu_i): a manufactured solution with its
observed order, the exact homogeneous layer, mass to round-off, the CFL limit, the
grains' law read from rheology.json, and the physics of the threshold μ_s.

The law used here is a test law of the usual shape for glass beads (μ_s = 0.38,
μ_2 = 0.64, I_0 = 0.28, φ = 0.82 − 0.25 I) with a stopping angle θ_stop(h) of thick-layer
limit θ_1 = 22° (tan θ_1 = 0.404) and A = 2 d; the tests re-derive q and E from it in
numpy, independently of the kernels. The exchange's threshold is the default one,
tan θ_1, unless a test says otherwise.
"""
import itertools
import json
import math

import numpy as np
import pytest

import continuum
from continuum import Boundary, ContinuumError, Grid, Solver, State, kernels
from continuum.models import mu_i

STEPPER = continuum.get_model("mu_i").kernels   # the shared stepper, compiled for μ(I)
from continuum.params import Parameters, Rheology, get_rheology, load_rheology
from runs.cli import main

LAW = dict(mu_s=0.38, mu_2=0.64, I_0=0.28, phi_max=0.82, a=0.25, theta_1_deg=22.0, A_stop=2.0)
RH = Rheology(**{k: v for k, v in LAW.items() if k != "theta_1_deg"},
              theta_1=math.radians(LAW["theta_1_deg"]))
MU_STOP = math.tan(RH.theta_1)
P = Parameters(rheology=RH)
D, G = P.d, P.g
L = 50 * D


def inertial(s):
    """I with μ(I) = s: the inversion of μ_s + (μ_2 − μ_s)/(1 + I_0/I)."""
    s = np.asarray(s, float)
    return np.where(s > RH.mu_s, RH.I_0 * (s - RH.mu_s) / (RH.mu_2 - s), 0.0)


def bagnold_flux(R, s, small, sb=None):
    """|q| = (2/5) I(s_f) √(φ g cos θ) 𝓡^(5/2)/d, 𝓡 = R cos θ, θ the bed's (sb, default
    the free surface's s): GDR MiDi's inclined-plane profile in the layer-normal thickness."""
    I = inertial(s)
    sb = s if sb is None else sb
    c = 1.0 if small else 1.0 / np.sqrt(1.0 + sb * sb)
    return 0.4 * I * np.sqrt((RH.phi_max - RH.a * I) * G * c) * (R * c) ** 2.5 / D


def stop_slope(R, threshold="theta_1"):
    """tan θ_stop: tan θ_1, μ_s, or Pouliquen's tan θ_1 + (μ_2 − tan θ_1)/(1 + R/ℓ)."""
    if threshold == "mu_s":
        return RH.mu_s
    if threshold == "theta_1":
        return MU_STOP
    ell = RH.A_stop * D / (RH.mu_2 - MU_STOP)
    return MU_STOP + (RH.mu_2 - MU_STOP) / (1 + np.asarray(R) / ell)


def exchange(s, small, R=0.0, threshold="theta_1"):
    c = 1.0 if small else 1.0 / np.sqrt(1.0 + s * s)
    return np.sqrt(G * D / (RH.phi_max * c)) / RH.I_0 * (s - stop_slope(R, threshold))


def observed_order(errors, grids):
    return -np.polyfit(np.log(grids), np.log(errors), 1)[0]


# ----------------------------------------------------------------- manufactured solution
# A steady state h*(x), R*(x) on a periodic slope, held by the feeds: S = E of the
# static bed (so h stays put: the scheme's own E, so h is exactly steady) and the
# rolling source S_R = ∂q(R*, s_f*)/∂x − E(s*) (exact, from the formulas above). The
# scheme's R must stay at R*: its error at T is its truncation error.
S0, KW = 0.47, 2 * math.pi / L
A_H, R0, B_R = 0.03 / KW, 5 * D, 0.1


def _h(x):
    return S0 * x + A_H * np.sin(KW * x)


def _R(x):
    return R0 * (1 + B_R * np.cos(KW * x))


def _rolling_source(x, small, threshold):
    def q(xx):
        sb = S0 + A_H * KW * np.cos(KW * xx)
        sf = sb - R0 * B_R * KW * np.sin(KW * xx)
        return -bagnold_flux(_R(xx), sf, small, sb)

    e = 1e-6 * L
    return (q(x + e) - q(x - e)) / (2 * e) - exchange(S0 + A_H * KW * np.cos(KW * x), small,
                                                      _R(x), threshold)


def manufactured_error(scheme, n, small, T=0.02, threshold="theta_1"):
    sc = continuum.SCHEMES[scheme]
    grid = Grid(0.0, L, n)
    x, dx = grid.x, grid.dx
    h0, R_star = _h(x), _R(x)
    codes = Boundary("periodic", "periodic", h_period=S0 * L).codes()
    p = mu_i.vector(RH.with_threshold(threshold), D, G)
    slope = kernels.angles(h0, R_star, dx, sc.limiter, True, *codes)
    S = np.array([mu_i.exchange(R_star[i], slope[i], small, p) for i in range(n)])
    h, R, t, steps, _, _, status = STEPPER.advance(
        h0, R_star, S, _rolling_source(x, small, threshold), dx, 0.0, T, 0.9 * sc.cfl_max,
        10**7, p,
        sc.order, sc.limiter, small, *codes)
    assert status == kernels.OK and t == T
    if threshold != "h_stop":  # E does not depend on R: the bed is held exactly
        assert np.max(np.abs(h - h0)) < 1e-15
    # with h_stop E follows R's own error, and so does the bed: both are measured
    return float((np.sum(np.abs(R - R_star)) + np.sum(np.abs(h - h0))) * dx)


@pytest.mark.parametrize("small", [True, False], ids=["small-slope", "exact-angle"])
@pytest.mark.parametrize("scheme,min_order", [("upwind", 0.95), ("muscl-minmod", 1.9),
                                              ("muscl-vanleer", 1.9)])
def test_manufactured_solution_order(scheme, min_order, small):
    """Both slopes vary (bed 24-27°, free surface 22-28°, all above μ_s = 20.8° and
    θ_1 = 22°), so the flux's dependence on both slopes and its diffusive part are
    exercised. Measured on 25-200 cells: orders 1.02 (upwind), 2.01 (minmod), 1.94 (van
    Leer), both forms (flux in R cos θ of the bed, threshold tan θ_1)."""
    grids = (25, 50, 100, 200)
    e = np.array([manufactured_error(scheme, n, small) for n in grids])
    assert np.all(np.diff(e) < 0), e
    order = observed_order(e, grids)
    assert order >= min_order, f"observed order {order:.3f} < {min_order} ({e})"


@pytest.mark.parametrize("threshold", ["h_stop", "mu_s"])
@pytest.mark.parametrize("scheme,min_order", [("upwind", 0.95), ("muscl-minmod", 1.9)])
def test_manufactured_solution_order_other_thresholds(scheme, min_order, threshold):
    """The same with the threshold of the layer's own thickness (tan θ_stop(R) varies
    with R along the slope; the bed then moves with R's error, and the error counts
    both) and with μ_s."""
    grids = (25, 50, 100, 200)
    e = np.array([manufactured_error(scheme, n, False, threshold=threshold) for n in grids])
    assert np.all(np.diff(e) < 0), e
    order = observed_order(e, grids)
    assert order >= min_order, f"observed order {order:.3f} < {min_order} ({e})"


# ----------------------------------------------------------------- exact solutions
@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
@pytest.mark.parametrize("small", [True, False])
def test_homogeneous_layer_is_exact(scheme, small):
    """A uniform layer on a uniform slope above μ_s: R = R0 + E·t, h + R constant."""
    r = continuum.solve("homogeneous", model="mu_i", rheology=LAW, scheme=scheme, n_cells=20,
                        small_slope=small)
    s = np.tan(continuum.get_model("mu_i").theta_n(r.params) + r.info["dtheta"])
    s = s if not small else RH.theta_1 + r.info["dtheta"]
    np.testing.assert_allclose(r.R[:, 0], r.info["R0"] + exchange(s, small) * r.t, rtol=1e-13)
    assert np.max(np.abs(r.R - r.R_exact)) < 1e-15
    assert np.max(np.abs(r.h - r.h_exact)) < 1e-15


def test_steady_flux_is_the_bagnold_flux_of_the_law():
    """The grains carried through a face of a uniform layer on a slope above μ_s are the
    Bagnold flux of the law: ∫q dt = −k·((R0 + E·T)^(7/2) − R0^(7/2))/(7/2·E), to the
    time discretisation (SSP-RK2: relative error O(dt²), measured 2e-6)."""
    s = 0.45
    grid = Grid(0.0, L, 20)
    solver = Solver("mu_i", P, Boundary("periodic", "periodic", h_period=s * L))
    s1 = solver.advance(State(grid, s * grid.x, np.full(20, R0)), 0.2)
    e, k = exchange(s, False), bagnold_flux(1.0, s, False)
    want = -k * ((R0 + e * 0.2) ** 3.5 - R0 ** 3.5) / (3.5 * e)
    assert s1.flux_foot == pytest.approx(want, rel=1e-5)
    np.testing.assert_allclose(s1.R, R0 + e * 0.2, rtol=1e-13)


def test_below_mu_s_a_layer_stops_and_deposits():
    """On a bed gentler than μ_s the layer does not move (q = 0) and deposits at
    (g/Γ_μ)(tan θ_1 − tan θ): gone at t = R0/(that rate); above θ_1 a bare bed erodes."""
    s = 0.30
    grid = Grid(0.0, L, 20)
    # upwind: forward Euler stops the layer exactly (SSP-RK2 halves the last remainder)
    solver = Solver("mu_i", P, Boundary("periodic", "periodic", h_period=s * L),
                    scheme="upwind")
    st0 = State(grid, s * grid.x, np.full(20, R0))
    t_stop = R0 / -exchange(s, False)
    half = solver.advance(st0, 0.5 * t_stop)
    np.testing.assert_allclose(half.R, 0.5 * R0, rtol=1e-12)
    assert half.flux_foot == 0.0 and half.flux_top == 0.0
    end = solver.advance(st0, 1.01 * t_stop)
    assert np.all(end.R == 0.0)
    np.testing.assert_allclose(end.h, st0.h + R0, rtol=0, atol=1e-16)
    # a bare bed: still below θ_1, eroding above it (0.42 > tan θ_1 = 0.404)
    bare = State(grid, s * grid.x, np.zeros(20))
    assert np.all(solver.advance(bare, 0.1).R == 0.0)
    steep = State(grid, 0.42 * grid.x, np.zeros(20))
    assert np.all(Solver("mu_i", P, Boundary("periodic", "periodic", h_period=0.42 * L))
                  .advance(steep, 0.01).R > 0.0)


# ----------------------------------------------------------------- conservation, CFL
@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mass_conserved_to_round_off(scheme, seed):
    """Random piles (bare patches, steps, slopes from below μ_s to above μ_2) in a closed
    box, and open with inflow: Σ(h + R)dx to round-off, R ≥ 0."""
    rng = np.random.default_rng(seed)
    n = 24
    grid = Grid(0.0, L, n)
    h = rng.uniform(0.2, 0.8) * grid.x + rng.normal(0, 0.002, n)
    h[rng.integers(0, n):] += rng.normal(0, 0.01)
    R = np.abs(rng.normal(0, 0.004, n))
    R[rng.random(n) < 0.3] = 0.0
    scale = np.sum(np.abs(h) + R) * grid.dx
    for bc in (Boundary("wall", "wall"), Boundary("open", "inflow", 0.0, 1e-4)):
        solver = Solver("mu_i", P.with_(lam=rng.choice([0.0, 2 * D])), bc, scheme=scheme)
        s0 = State(grid, h - (h[0] if bc.left == "open" else 0.0), R)
        s1 = solver.advance(s0, 0.05, max_steps=400)
        assert np.all(s1.R >= 0.0) and np.all(np.isfinite(s1.h))
        assert abs(solver.mass_budget(s0, s1)) <= 1e-13 * scale, bc
    closed = Solver("mu_i", P, Boundary("wall", "wall"), scheme=scheme)
    s1 = closed.advance(State(grid, h, R), 0.05, max_steps=400)
    assert abs(s1.mass - np.sum(h + R) * grid.dx) <= 1e-13 * scale


@pytest.mark.parametrize("scheme", list(continuum.SCHEMES))
def test_cfl_above_the_limit_is_refused(scheme):
    limit = continuum.SCHEMES[scheme].cfl_max
    case = continuum.build_case("avalanche", model="mu_i", rheology=LAW, n_cells=20)
    for bad in (limit * 1.01, 0.0, 1.5):
        with pytest.raises(ContinuumError, match="CFL"):
            Solver("mu_i", case.params, case.boundary, scheme=scheme, cfl=bad)


def test_time_step_is_the_stable_one():
    """At CFL 1 (upwind's limit) the run stays finite and R ≥ 0; the step includes the
    diffusion of the free-surface slope: 4x the cells takes more than the 4x steps of
    the waves alone, at most the 16x of diffusion alone (measured: 29 and 188 steps)."""
    steps = []
    for n in (50, 200):
        r = continuum.solve("avalanche", model="mu_i", rheology=LAW, scheme="upwind", cfl=1.0,
                            n_cells=n, t_end=0.2, n_out=2)
        assert np.all(np.isfinite(r.R)) and np.all(r.R >= 0)
        steps.append(r.steps)
    assert 5 < steps[1] / steps[0] <= 16


# ----------------------------------------------------------------- the cases, the law
@pytest.mark.parametrize("case", ["drum", "heap", "avalanche"])
def test_cases_build_and_run(case):
    c = continuum.build_case(case, model="mu_i", rheology=LAW, n_cells=40, t_end=0.05)
    assert c.model == "mu_i" and c.params.rheology == RH and c.exact is None
    r = continuum.solve_case(c)
    assert np.all(r.R >= 0) and abs(r.mass_error) < 1e-15


def test_drum_reaches_a_steady_bent_bed():
    """The drum (walls, feed S = ω x) settles where ∂h/∂t = 0, E(θ) = ω x: the bed
    steeper than its threshold tan θ_1 uphill (erosion), gentler downhill (deposition),
    with the layer still flowing there (its free surface steeper than μ_s). (Run to 5 s:
    with the flux in R cos θ and the threshold θ_1 it settles later than with μ_s; from
    2 to 3 s it still moved by 1.3e-4 of R_max.)"""
    c = continuum.build_case("drum", model="mu_i", rheology=LAW, n_cells=40, t_end=5.0,
                             n_out=6)
    r = continuum.solve_case(c)
    assert np.max(np.abs(r.R[-1] - r.R[-2])) < 1e-4 * r.R[-1].max()  # t = 4 s to 5 s
    x, s = r.x, np.tan(r.theta[-1])
    omega, half = r.info["omega"], r.info["L"]
    inner = np.abs(x) < 0.8 * half
    assert np.max(np.abs(exchange(s, False) - omega * x)[inner]) < 0.02 * omega * half
    assert np.all(s[inner & (x > 0.1 * half)] > MU_STOP)
    assert np.all(s[inner & (x < -0.1 * half)] < MU_STOP)
    assert np.all(r.R[-1][inner] > 0)


def test_rheology_from_the_file_and_its_errors(tmp_path):
    doc = load_rheology()  # the suite's docs/rheology/rheology.json
    fits = json.loads(continuum.params.DEFAULT_RHEOLOGY.read_text())["fits"]
    assert doc.mu_2 == fits["mu_I"]["mu_2"]["value"] and doc.I_0 == fits["mu_I"]["I_0"]["value"]
    assert doc.phi_max == fits["phi_I"]["phi_max"]["value"] and doc.a == fits["phi_I"]["a"]["value"]
    thick = load_rheology(fit="mu_I_thick")
    assert thick.mu_s == fits["mu_I_thick"]["mu_s"]["value"]
    assert get_rheology(LAW) == RH and get_rheology(RH) is RH
    f = tmp_path / "rheology.json"
    cases = [
        (None, "no such rheology file"),
        ("{", "not valid JSON"),
        ({"fits": {"mu_I": {"mu_s": {"value": 0.3}, "mu_2": {"value": 0.6}}}}, "'I_0'"),
        ({"fits": {"mu_I": {"mu_s": 0.3, "mu_2": 0.6, "I_0": 0.3}}}, "fits.phi_I: missing"),
        (dict(LAW, mu_2=0.2), "mu_2 = 0.2; allowed: > mu_s"),
        (dict(LAW, I_0=-1), "I_0 = -1.0; allowed: > 0"),
        (dict(LAW, phi_max=1.5), "phi_max"),
        (dict(LAW, mu_s={"value": None}), "'mu_s' has no finite numeric"),
    ]
    for content, needle in cases:
        if content is None:
            path = tmp_path / "absent.json"
        else:
            f.write_text(content if isinstance(content, str) else json.dumps(content))
            path = f
        with pytest.raises(ContinuumError, match=needle) as exc:
            load_rheology(path)
        assert "\n" not in str(exc.value) and str(path) in str(exc.value)
    with pytest.raises(ContinuumError, match="unknown rheology fit"):
        load_rheology(fit="mu_linear")
    with pytest.raises(ContinuumError, match=r"for the models that read the grains' law \(mu_i\)"):
        continuum.build_case("heap", model="saint_venant", rheology=LAW)
    with pytest.raises(ContinuumError, match="needs the grains' law"):
        Solver("mu_i", Parameters(), Boundary("wall", "wall"))


def test_threshold_from_the_file_and_its_errors(tmp_path):
    """The default threshold is tan θ_1 of fits.h_stop_thick; the others are chosen by
    name; a law without θ_1 needs threshold 'mu_s'; θ_1 must lie in [μ_s, μ_2)."""
    fits = json.loads(continuum.params.DEFAULT_RHEOLOGY.read_text())["fits"]
    doc = load_rheology(fit="mu_I_thick")
    assert doc.threshold == "theta_1" and doc.theta_1 == fits["h_stop_thick"]["theta_1"]["value"]
    assert doc.A_stop == fits["h_stop_thick"]["A"]["value"]
    assert doc.mu_stop == math.tan(doc.theta_1)
    model = continuum.get_model("mu_i")
    assert model.theta_n(Parameters(rheology=doc)) == pytest.approx(doc.theta_1, rel=1e-15)
    mus = load_rheology(fit="mu_I_thick", threshold="mu_s")
    assert mus.mu_stop == mus.mu_s and model.theta_n(Parameters(rheology=mus)) == math.atan(
        mus.mu_s)
    p = mu_i.vector(doc.with_threshold("h_stop"), D, G)
    assert mu_i.threshold(0.0, p) == pytest.approx(doc.mu_2, rel=1e-14)  # thin limit μ_2
    # thick limit: tan θ_1 + A d/R
    R = 1e4 * D
    assert mu_i.threshold(R, p) - doc.mu_stop == pytest.approx(doc.A_stop * D / R, rel=1e-3)
    no_stop = {k: v for k, v in LAW.items() if k not in ("theta_1_deg", "A_stop")}
    with pytest.raises(ContinuumError, match="threshold 'theta_1' needs theta_1"):
        get_rheology(no_stop)
    assert get_rheology(no_stop, threshold="mu_s").mu_stop == LAW["mu_s"]
    with pytest.raises(ContinuumError, match="threshold 'h_stop' needs A_stop"):
        get_rheology(dict(no_stop, theta_1_deg=22.0), threshold="h_stop")
    with pytest.raises(ContinuumError, match="unknown threshold 'base'"):
        get_rheology(LAW, threshold="base")
    with pytest.raises(ContinuumError, match="allowed: mu_s <= tan theta_1 < mu_2"):
        get_rheology(dict(LAW, theta_1_deg=10.0))
    data = json.loads(continuum.params.DEFAULT_RHEOLOGY.read_text())
    del data["fits"]["h_stop_thick"]
    f = tmp_path / "rheology.json"
    f.write_text(json.dumps(data))
    with pytest.raises(ContinuumError, match="fits.h_stop_thick: missing key 'theta_1'"):
        load_rheology(f, fit="mu_I_thick")
    assert load_rheology(f, fit="mu_I_thick", threshold="mu_s").threshold == "mu_s"


def test_cli(tmp_path, capsys):
    law = tmp_path / "law.json"
    law.write_text(json.dumps(LAW))
    out = tmp_path / "av"
    assert main(["continuum", "avalanche", "--model", "mu_i", "--rheology", str(law), "-o",
                 str(out), "--cells", "40", "--t-end", "0.1", "--quiet"]) == 0
    assert "mu_i" in capsys.readouterr().out
    attrs = continuum.io.read_solution(out / "solution.h5")["attrs"]
    assert json.loads(attrs["parameters"])["rheology"]["mu_s"] == LAW["mu_s"]
    for argv, needle in [(["--model", "mu_i", "--rheology", str(tmp_path / "no.json")],
                          "no such rheology file"),
                         (["--rheology", str(law)], "--rheology is for --model mu_i only"),
                         (["--rheology-fit", "mu_I_thick"], "--rheology-fit is for --model")]:
        assert main(["continuum", "avalanche", "-o", str(tmp_path / "x"), "--quiet"]
                    + argv) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1


# ----------------------------------------------------------------- naive reference code
def naive_mu_i_euler(h, R, S, dx, dt, lam, limiter, small, bc, threshold="theta_1"):
    """One forward-Euler stage of the μ(I) model, one Python loop per face and cell, the
    boundaries spelled out; written from the module docstring, not from the kernels."""
    n = len(h)
    left, hf, right, Q, hp = bc

    def lim(a, b):
        if limiter == 0 or a * b <= 0:
            return 0.0
        return (a if abs(a) < abs(b) else b) if limiter == 1 else 2 * a * b / (a + b)

    def hval(i):
        if 0 <= i < n:
            return h[i]
        if left == "periodic":
            return h[i % n] + hp * (i // n)
        if i < 0:
            return 2 * hf - h[-i - 1] if left == "open" else h[0] + i * (h[1] - h[0])
        return h[n - 1] + (i - n + 1) * (h[n - 1] - h[n - 2])

    def Rval(i):
        if 0 <= i < n:
            return R[i]
        if left == "periodic":
            return R[i % n]
        return R[0] if i < 0 else R[n - 1]

    def k_of(sf, sb):
        I = mu_i.I_MAX if sf >= RH.mu_2 else min(float(inertial(sf)), mu_i.I_MAX)
        c = 1.0 if small else 1.0 / math.sqrt(1 + sb * sb)
        return 0.4 * I * math.sqrt(max(RH.phi_max - RH.a * I, 0.0) * G * c) * c ** 2.5 / D

    F = []
    for j in range(n + 1):  # face between cells j-1 and j: the uphill cell j
        RR = Rval(j) - 0.5 * lim(Rval(j) - Rval(j - 1), Rval(j + 1) - Rval(j))
        js = 1 if (j == 0 and left == "open") else j  # the open foot: face 1's slopes
        sb = (hval(js) - hval(js - 1)) / dx
        sf = (hval(js) + Rval(js) - hval(js - 1) - Rval(js - 1)) / dx
        F.append(-k_of(sf, sb) * max(RR, 0.0) ** 2.5)
    if left == "wall":
        F[0] = 0.0
    if right == "wall":
        F[n] = 0.0
    elif right == "inflow":
        F[n] = -Q
    h_new, R_new = np.empty(n), np.empty(n)
    for i in range(n):
        up = hval(i) + 0.5 * lim(hval(i) - hval(i - 1), hval(i + 1) - hval(i))
        down = hval(i - 1) + 0.5 * lim(hval(i - 1) - hval(i - 2), hval(i) - hval(i - 1))
        s = (up - down) / dx
        e = float(exchange(s, small, R[i], threshold))
        if e < 0 and lam > 0 and R[i] < lam:
            e *= R[i] / lam
        rs = R[i] - dt / dx * (F[i + 1] - F[i])
        if (left == "wall" and i == 0) or rs + dt * e <= 0:
            R_new[i], h_new[i] = 0.0, h[i] + dt * S[i] + rs
        else:
            R_new[i], h_new[i] = rs + dt * e, h[i] + dt * (S[i] - e)
    return h_new, R_new


NAIVE_BCS = [("open", 0.0, "inflow", 1e-4, 0.0), ("wall", 0.0, "wall", 0.0, 0.0),
             ("periodic", 0.0, "periodic", 0.0, 0.45 * 0.032)]


def compare_naive(tol=1e-13):
    """Max relative difference of one kernel step against the naive code, over every
    scheme, boundary kind, slope form, λ and threshold, on random piles around μ_s."""
    worst = 0.0
    for seed, (scheme, sc) in enumerate(continuum.SCHEMES.items()):
        for bc, small, lam, threshold in itertools.product(
                NAIVE_BCS, (True, False), (0.0, 2 * D), continuum.params.THRESHOLDS):
            rng = np.random.default_rng(seed)
            n = 16
            x = (np.arange(n) + 0.5) * 0.002
            h = 0.45 * x + rng.normal(0, 0.0005, n)
            R = np.abs(rng.normal(0.004, 0.003, n))
            R[rng.random(n) < 0.3] = 0.0
            S = rng.normal(0, 0.01, n)
            p = mu_i.vector(RH.with_threshold(threshold), D, G, lam)
            codes = Boundary(bc[0], bc[2], bc[1], bc[3], bc[4]).codes()
            dt = STEPPER.stable_dt(h, R, 0.002, 0.5 * sc.cfl_max, p, small, *codes,
                                np.empty(n + 4), np.empty(n + 4), np.empty(n))
            out = STEPPER.advance(h, R, S, np.zeros(n), 0.002, 0.0, dt, 0.5 * sc.cfl_max,
                               1, p, sc.order, sc.limiter, small, *codes)
            args = (0.002, dt, lam, sc.limiter, small, bc, threshold)
            h1, R1 = naive_mu_i_euler(h, R, S, *args)
            if sc.order == 2:
                h2, R2 = naive_mu_i_euler(h1, R1, S, *args)
                h1, R1 = 0.5 * (h + h2), 0.5 * (R + R2)
            assert out[3] == 1
            err = max(np.max(np.abs(out[0] - h1)) / np.max(np.abs(h1)),
                      np.max(np.abs(out[1] - R1)) / np.max(R1))
            assert err < tol, (scheme, bc, small, lam, threshold, err)
            worst = max(worst, err)
    return worst


def test_kernels_match_naive_compiled():
    assert compare_naive() < 1e-13


def test_kernels_match_naive_without_jit():
    """The same with NUMBA_DISABLE_JIT=1: the kernels' Python source itself."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    code = ("import sys; sys.path.insert(0, %r); import numba; "
            "assert numba.config.DISABLE_JIT; import test_mu_i as t; "
            "print(t.compare_naive())" % str(here))
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1",
           "PYTHONPATH": os.pathsep.join([str(here.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert float(proc.stdout.strip().splitlines()[-1]) < 1e-13
