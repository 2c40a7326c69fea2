"""continuum.ngf2d_surface: the NGF layer under a moving free surface z = h(x, t). The
uniform layer against continuum.ngf2d and continuum.fluidity, Σh·dx to round-off, a
thickness perturbation's decay and advection (their grid orders, the long-wave speed, the
amplitude following the measured eigenvalue), a layer below h_stop at rest, and the
explicit step's stability limit (measured, and refused above it), and a layer partly at rest
by the pseudo-time iteration (its creep ∝ g_min, its flowing part independent of it)."""
import math
from functools import lru_cache

import numpy as np
import pytest

from continuum import ngf2d, ngf2d_surface as S
from continuum.errors import ContinuumError

D = 0.002
RHO_G = 10.5
G = 9.81
LAW = dict(mu_s=0.27, b=0.6, A=1.2, d=D, rho_g=RHO_G)
THETA, H = 21.8, 20 * D
LX = 10 * H                           # the perturbed layers' period: k·H = 2π/10


def _fine_column(n=8192):
    """fluidity.py's uniform column with the cell-mean coefficient (as tests/test_ngf2d.py's
    reference): its g and speed at the centres of n cells."""
    from continuum.fluidity import layer_profile, steady_fluidity

    t, cz = math.tan(math.radians(THETA)), RHO_G * G * math.cos(math.radians(THETA))
    depth = H - np.arange(n + 1) * H / n
    depth[-1] = 0.0
    mean = 2 * (np.sqrt(cz * depth[:-1]) - np.sqrt(cz * depth[1:])) / cz / (H / n)
    g, _ = steady_fluidity(np.full(n, t), 1 / mean ** 2, H, **LAW)
    return (np.arange(n) + 0.5) * H / n, g, layer_profile(g, np.full(n, t), H / n)[1]


@lru_cache(maxsize=None)
def _limit(nx, nz):
    return S.stable_dt(THETA, np.full(nx, H), LX, nz, **LAW)


def test_a_uniform_layer_stays_uniform_and_is_the_flow_of_ngf2d():
    """H = 20 d, θ = 21.8°, 4 columns, nz = 8, 16, 32: the flux is the same through every
    column to round-off (so h does not move: 3 steps of 2e-4 s, below the limit 4.4e-4 s of
    this short period, keep it to 1e-13·H), the flow is
    uniform along x and w = 0 to the discretisation's level (≤ 1e-5 of u, falling with
    the grid: 7.5e-6, 5.0e-6, 1.5e-6 measured), and the speed converges to the fine
    cell-mean column (max errors 8.4e-3, 5.9e-3, 4.2e-3: order ≈ 0.5, the singular g²
    coefficient P^(−1/2) at the surface, as ngf2d's "centre" rule) and toward
    :func:`continuum.ngf2d.steady_ngf2d`'s (cell-mean) flow, their difference 2.8e-2,
    1.1e-2, 5.3e-3 of the speed."""
    zf, gf, vf = _fine_column()
    errs, diffs, ws = [], [], []
    for nz in (8, 16, 32):
        f = S.flow_under_surface(THETA, np.full(4, H), 8 * D, nz, **LAW)
        assert f.converged
        assert np.ptp(f.q) <= 1e-13 * f.q.max()
        u = f.u.reshape(8, -1)
        assert np.ptp(u, axis=0).max() <= 1e-4 * u.max()
        ws.append(np.max(np.abs(f.w)) / u.max())
        z = f.mesh.zn.reshape(8, -1)[0]
        errs.append(np.max(np.abs(u[0] - np.interp(z, zf, vf))) / vf.max())
        r = ngf2d.steady_ngf2d(THETA, H, 8 * D, 4, nz, coefficient="cell_mean", **LAW)
        diffs.append(np.max(np.abs(np.interp(r.z, z, u[0]) - r.u[0])) / vf.max())
    print("w/u", ws, "u vs fine column", errs, "u vs steady_ngf2d", diffs)
    assert max(ws) <= 1e-5 and ws[2] < ws[0]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 5e-3
    assert diffs[0] > diffs[1] > diffs[2] and diffs[2] < 7e-3
    st, hist = S.evolve_surface(THETA, np.full(4, H), 8 * D, 8, dt=2e-4, t_end=6e-4, **LAW)
    assert np.max(np.abs(hist["h"] - H)) <= 1e-13 * H


def test_the_kinematic_update_keeps_the_mass_to_round_off():
    """A layer whose thickness varies by ±15 % along x (two modes), 8 × 4 cells, 8 steps at
    0.9 of the stability limit: h moves (by > 0.5 % of H) and Σh·dx stays to 1e-12 relative
    (≈ 4e-16 measured): the flux differences telescope over the period."""
    x = np.arange(8) * LX / 8
    h0 = H * (1 + 0.1 * np.cos(2 * math.pi * x / LX) + 0.05 * np.sin(4 * math.pi * x / LX))
    dt = 0.9 * _limit(8, 4)
    st, hist = S.evolve_surface(THETA, h0, LX, 4, dt=dt, t_end=8 * dt, check_dt=False, **LAW)
    mass0 = h0.sum() * LX / 8
    assert len(hist["t"]) == 9
    print("moved", np.max(np.abs(st.h - h0)) / H,
          "mass", np.max(np.abs(hist["mass"] - mass0)) / mass0)
    assert np.max(np.abs(st.h - h0)) > 0.005 * H
    assert np.max(np.abs(hist["mass"] - mass0)) <= 1e-12 * mass0


def _rate(nx, nz, eps=0.02):
    """λ = (∂ĥ/∂t)/ĥ of the fundamental mode of h = H(1 + ε cos kx), from one flow."""
    x = np.arange(nx) * LX / nx
    h = H * (1 + eps * np.cos(2 * math.pi * x / LX))
    f = S.flow_under_surface(THETA, h, LX, nz, **LAW)
    dhdt = -(f.q - np.roll(f.q, 1)) / (LX / nx)
    return np.fft.fft(dhdt)[1] / np.fft.fft(h)[1], h


def test_a_thickness_perturbation_decays_and_advects_at_a_converged_rate():
    """θ = 21.8° (above θ_stop(20 d)), h = H(1 + 0.02 cos kx), kH = 2π/10. The mode's
    eigenvalue λ = −σ − i·k·c from the flow on 8 × 4, 16 × 8, 32 × 16 cells: σ = 20.49,
    21.75, 22.03 /s and c = 1.696, 1.829, 1.860 m/s measured, the changes falling at
    order ≈ 2.2 and 2.1 (asserted > 1.5). c is the long-wave kinematic speed ∂q/∂h of the
    uniform column (1.815 m/s) within 5 %; σ is below the long-wave diffusion D·k²
    (D = ∂q/∂μ of the column, 58 /s): at kH = 0.63 the 2D layer is far from the long-wave
    limit (σ/(Dk²) measured 0.16, 0.38, 0.60, 0.71 at kH = 1.26, 0.63, 0.31, 0.16, 16 × 8
    cells). In time (8 × 4, Δt = ½ the limit, 10 steps) the mode's complex amplitude is
    multiplied by 1 + Δt·λ each step, as forward Euler on the linear theory says (its
    modulus and phase over the run to 1 % and 0.01 rad)."""
    lam = [_rate(nx, nz)[0] for nx, nz in ((8, 4), (16, 8), (32, 16))]
    k = 2 * math.pi / LX
    sig = -np.real(lam)
    c = -np.imag(lam) / k
    order_s = math.log2(abs(sig[1] - sig[0]) / abs(sig[2] - sig[1]))
    order_c = math.log2(abs(c[1] - c[0]) / abs(c[2] - c[1]))
    _, c_col, D_col = S.column_flux_law(H, math.tan(math.radians(THETA)), 128, theta_deg=THETA,
                                        **LAW)
    print("sigma", sig, "c", c, "orders", order_s, order_c, "column c, Dk^2", c_col,
          D_col * k * k)
    assert np.all(sig > 0) and order_s > 1.5 and order_c > 1.5
    assert abs(c[2] / c_col - 1) < 0.05
    assert sig[2] < D_col * k * k
    # the amplitude in time
    l1, h0 = _rate(8, 4)
    dt = 0.5 * _limit(8, 4)
    st, hist = S.evolve_surface(THETA, h0, LX, 4, dt=dt, t_end=10 * dt, check_dt=False, **LAW)
    A = np.fft.fft(hist["h"][-1])[1] / np.fft.fft(hist["h"][0])[1]
    pred = (1 + dt * l1) ** 10
    print("amplitude ratio", A, "predicted", pred)
    assert abs(abs(A) / abs(pred) - 1) < 0.01 and abs(np.angle(A / pred)) < 0.01
    assert abs(A) < 0.2                                       # 0.10 measured: it did decay


def test_a_layer_thinner_than_h_stop_does_not_flow():
    """θ = 20°, h = 0.8·h_stop·(1 + 0.1 cos kx) (below h_stop everywhere): the fluidity is 0
    (< 1e-12 of the inertial rate), the layer creeps at the regularisation's speed
    (u ∝ g_min: 1e-8 → 1e-10 of the inertial rate divides it by 100 to 1 %), and 5 steps
    of 1 s move h by the creep only: 4e-10 m ≈ 1e-8·H measured, 100 times less with
    g_min 100 times smaller."""
    from coarse_grain.rheology import tan_theta_stop_nonlocal

    theta = 20.0
    t = math.tan(math.radians(theta))
    h_stop = math.pi * LAW["A"] / (2 * math.sqrt(t - LAW["mu_s"]))     # in d
    assert tan_theta_stop_nonlocal(h_stop, LAW["mu_s"], LAW["A"]) == pytest.approx(t)
    x = np.arange(8) * LX / 8
    h0 = 0.8 * h_stop * D * (1 + 0.1 * np.cos(2 * math.pi * x / LX))
    g_in = math.sqrt(G * math.cos(math.radians(theta)) * h0.max() / D ** 2)
    f = S.flow_under_surface(theta, h0, LX, 4, **LAW)
    f2 = S.flow_under_surface(theta, h0, LX, 4, g_min_rel=1e-10, **LAW)
    assert np.max(np.abs(f.g)) < 1e-12 * g_in
    assert np.max(np.abs(f2.u)) == pytest.approx(1e-2 * np.max(np.abs(f.u)), rel=1e-2)
    assert np.max(np.abs(f.u)) < 1e-6 * g_in * h0.max()
    moved = []
    for g_min_rel in (1e-8, 1e-10):
        st, _ = S.evolve_surface(theta, h0, LX, 4, dt=1.0, t_end=5.0, g_min_rel=g_min_rel,
                                 **LAW)
        moved.append(np.max(np.abs(st.h - h0)))
    print("h moved", moved)
    assert moved[0] < 1e-7 * H and moved[1] == pytest.approx(1e-2 * moved[0], rel=0.05)


def test_the_explicit_steps_stability_limit_is_measured_and_refused_above():
    """8 × 4 cells of the flowing layer: the limit min 2|Re λ|/|λ|² over the measured
    spectrum (0.0327 s, set by the mode k = 2·2π/Lx); from a random 1e-3 perturbation
    12 steps at 0.8 of it decay and at 1.5 of it grow, the worst mode by |1 + Δt·λ| per
    step (0.839 and 1.545 predicted, 0.839 and 1.561 measured); a step above it is
    refused in one line."""
    lim = _limit(8, 4)
    lam, _ = S.kinematic_spectrum(THETA, H, LX, 8, 4, **LAW)
    j = int(np.argmin(2 * -lam.real[1:] / np.abs(lam[1:]) ** 2)) + 1
    rng = np.random.default_rng(1)
    h0 = H * (1 + 1e-3 * rng.standard_normal(8))
    for fac, grows in ((0.8, False), (1.5, True)):
        dt = fac * lim
        _, hist = S.evolve_surface(THETA, h0, LX, 4, dt=dt, t_end=12 * dt * (1 - 1e-9),
                                   check_dt=False, **LAW)
        amp = np.abs(np.fft.fft(hist["h"], axis=1)[:, j])
        per_step = (amp[-1] / amp[-5]) ** 0.25
        print(fac, "growth per step", per_step, "predicted", abs(1 + dt * lam[j]))
        assert per_step == pytest.approx(abs(1 + dt * lam[j]), rel=0.03)
        assert (np.ptp(hist["h"][-1]) > np.ptp(h0)) == grows
    with pytest.raises(ContinuumError, match="above the kinematic step's stability limit"):
        S.evolve_surface(THETA, h0, LX, 4, dt=1.05 * lim, t_end=1.0, **LAW)
    with pytest.raises(ContinuumError, match="dt must be"):
        S.evolve_surface(THETA, h0, LX, 4, dt=0.0, t_end=1.0, **LAW)


def test_the_fluidity_leaves_an_unstable_trivial_root_and_stays_non_negative():
    """The uniform layer's stresses (μ = tan θ, the overburden's P) on a 4 × 8 mesh: from
    g = 0, a root of the equations, the solver sees that it is unstable (a growing mode of
    A²d²∇² + (μ − μ_s)) and reaches the flowing root, the same as from the column start
    (to 1e-8), non-negative at every node; for a layer below h_stop it stays at 0."""
    th = math.radians(THETA)
    for H_, flowing in ((H, True), (4 * D, False)):
        m = S.build_mesh(np.full(4, H_), 8 * D, 8)
        F = S._Fields(m)
        zq = m.zq
        P = RHO_G * G * math.cos(th) * (H_ - zq)
        mu = np.full(zq.shape, math.tan(th))
        g0, eta = S._column_start(m, F, th, LAW, G, 1e-12, 1e-12)
        ref, ok_ref = S._fluidity(F, g0, mu, P, LAW)
        g, ok = S._fluidity(F, np.zeros(F.nn), mu, P, LAW)
        assert ok and ok_ref and np.all(g >= 0)
        if flowing:
            assert ref.max() > 10 and np.max(np.abs(g - ref)) <= 1e-8 * ref.max()
        else:
            assert g.max() == 0.0 and ref.max() < 1e-12


def test_a_layer_partly_at_rest_converges_by_pseudo_time_and_creeps_in_proportion_to_g_min():
    """θ = 20°, h = 6 d·(1 + 0.5 cos kx) on 200 d (3 to 9 d: the thin part far below
    h_stop = 6.15 d, the thick part above it), 8 × 4 cells: the pseudo-transient
    iteration (pseudo_rate = 0.7) converges at g_min = 1e-4 and 1e-3 of the inertial rate
    (270 and 238 iterations measured) to a state that solves both discrete systems (the
    Stokes backward error < 1e-9, the fluidity's complementarity residual < 1e-8); the
    thin part is at rest (g = 0 at surface nodes), the thick part flows (g ≈ 25 /s), the
    creep at rest is ∝ g_min (u ratio 10.95, 9.75–12.4 over the nodes at rest, measured)
    and the flowing part hardly depends on it (0.37 % of max u on this coarse grid, 3.8 %
    when each pseudo-time step was solved to convergence: on dx = 25 d the iteration's
    path picks between states that differ by that much; 1.2e-4 between 1e-4 and 1e-6 on
    16 × 8, the next test)."""
    theta, nx = 20.0, 8
    lx = 200 * D
    x = np.arange(nx) * lx / nx
    h0 = 6 * D * (1 + 0.5 * np.cos(2 * math.pi * x / lx))
    flows = [S.flow_under_surface(theta, h0, lx, 4, g_min_rel=gm, pseudo_rate=0.7,
                                  max_picard=600, **LAW) for gm in (1e-4, 1e-3)]
    for f in flows:
        assert f.converged and f.residuals[-1] < 1e-9 and f.fluidity_residuals[-1] < 1e-8
        assert np.all(f.g >= 0)
    f4, f3 = flows
    top = f4.g.reshape(2 * nx, -1)[:, -1]
    assert np.any(top == 0) and top.max() > 10
    rest = (f4.g == 0) & (f3.g == 0) & (f4.mesh.zn > 0)
    ratio = np.abs(f3.u[rest]) / np.abs(f4.u[rest])
    flow = (f4.g > 0.1 * f4.g.max()) & (f3.g > 0.1 * f3.g.max())
    du = np.max(np.abs(f3.u[flow] - f4.u[flow])) / np.abs(f4.u).max()
    print("iterations", [len(f.residuals) for f in flows], "creep ratio", np.median(ratio),
          ratio.min(), ratio.max(), "flowing du", du)
    assert rest.sum() >= 3 and 8 < np.median(ratio) < 13
    assert du < 0.05


def test_continuation_in_g_min_takes_the_layer_partly_at_rest_to_the_default_g_min():
    """The layer of the previous test on 16 × 8 cells, by the pseudo-time iteration from
    g_min = 1e-4 of the inertial rate, then warm-started (``start``) at 1e-6 and 1e-8, the
    default (from the column start 1e-8 does not converge: 0.6 after 600 iterations,
    measured, not run here): each converges (258, 154, 103 iterations measured), the
    flowing part (g > 0.1·max g) moves by 1.3e-4 of max u from 1e-4 to 1e-6 and by 9.4e-6
    from 1e-6 to 1e-8, and the nodes at rest creep ∝ g_min from 1e-4 to 1e-6 (u ratio
    93 measured over the 4 nodes at 0 in all three, for the factor 100); from 1e-6 to 1e-8
    the creep fell 27-fold only (measured with each pseudo-time step solved to
    convergence), being then carried by the fluidity's own tail (g > g_min there)."""
    theta, nx = 20.0, 16
    lx = 200 * D
    x = np.arange(nx) * lx / nx
    h0 = 6 * D * (1 + 0.5 * np.cos(2 * math.pi * x / lx))
    flows, f = [], None
    for gm in (1e-4, 1e-6, 1e-8):
        f = S.flow_under_surface(theta, h0, lx, 8, g_min_rel=gm, pseudo_rate=0.7,
                                 max_picard=600, start=f, **LAW)
        assert f.converged and f.residuals[-1] < 1e-9 and f.fluidity_residuals[-1] < 1e-8
        flows.append(f)
    umax = np.abs(flows[0].u).max()
    flow = np.all([fl.g > 0.1 * fl.g.max() for fl in flows], axis=0)
    du = [np.max(np.abs(b.u[flow] - a.u[flow])) / umax for a, b in zip(flows, flows[1:])]
    rest = np.all([fl.g == 0 for fl in flows], axis=0) & (flows[0].mesh.zn > 0)
    ratio = np.median(np.abs(flows[0].u[rest]) / np.abs(flows[1].u[rest]))
    print("iterations", [len(fl.residuals) for fl in flows], "flowing du", du,
          "creep ratio 1e-4/1e-6", ratio, "nodes at rest", rest.sum())
    assert flow.sum() > 100 and rest.sum() >= 3
    assert du[0] < 1e-3 and du[1] < 1e-4
    assert 70 < ratio < 140
