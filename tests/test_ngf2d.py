"""continuum.ngf2d: the 2D NGF flow. Its Stokes part and its fluidity operator against
manufactured solutions (their orders), the uniform incline against the column of
continuum.fluidity, mass conservation, the regularisation's reach, h_stop, a flow that
varies along x, and the transient layer from rest to the steady flow."""
import math

import numpy as np
import pytest

from continuum import ngf2d
from continuum.errors import ContinuumError

D = 0.002
RHO_G = 10.5
G = 9.81
LAW = dict(mu_s=0.27, b=0.6, A=1.2, d=D, rho_g=RHO_G)


# ------------------------------------------------------------------ Stokes, manufactured

def _mms_stokes(nx, nz, L=1.0, H=0.5):
    """ψ = s(x)·φ(z), s = 1 + ½ sin kx, φ = z² − z³/(3H): u = sφ', w = −s'φ (divergence-free,
    u = w = 0 on the base since φ(0) = φ'(0) = 0); η = m(x)·n(z), m = 1 + 0.4 cos kx,
    n = 1 + z/H; p = (1 + 0.3 sin kx)·(H − z). The body force f = −∇·σ and the surface
    traction σ·e_z (nonzero: the test covers the traction terms) make them exact. Returns
    the solved and the exact (u, w, p), the system's backward error, and the kernel's and
    the exact μ and γ̇ at the centres."""
    k = 2 * math.pi / L
    s = lambda x: 1 + 0.5 * np.sin(k * x)                       # noqa: E731
    s1 = lambda x: 0.5 * k * np.cos(k * x)                      # noqa: E731
    s2 = lambda x: -0.5 * k ** 2 * np.sin(k * x)                # noqa: E731
    s3 = lambda x: -0.5 * k ** 3 * np.cos(k * x)                # noqa: E731
    ph = lambda z: z ** 2 - z ** 3 / (3 * H)                    # noqa: E731
    ph1 = lambda z: 2 * z - z ** 2 / H                          # noqa: E731
    ph2 = lambda z: 2 - 2 * z / H                               # noqa: E731
    ph3 = lambda z: -2 / H + 0 * z                              # noqa: E731
    m = lambda x: 1 + 0.4 * np.cos(k * x)                       # noqa: E731
    m1 = lambda x: -0.4 * k * np.sin(k * x)                     # noqa: E731
    n = lambda z: 1 + z / H                                     # noqa: E731
    n1 = lambda z: 1 / H + 0 * z                                # noqa: E731
    c = lambda x: 1 + 0.3 * np.sin(k * x)                       # noqa: E731
    c1 = lambda x: 0.3 * k * np.cos(k * x)                      # noqa: E731
    r = lambda z: H - z                                         # noqa: E731
    r1 = lambda z: -1 + 0 * z                                   # noqa: E731

    def fx(x, z):
        dsxx = 2 * n(z) * ph1(z) * (m1(x) * s1(x) + m(x) * s2(x))
        dtau = m(x) * (s(x) * (n1(z) * ph2(z) + n(z) * ph3(z))
                       - s2(x) * (n1(z) * ph(z) + n(z) * ph1(z)))
        return -(dsxx + dtau - c1(x) * r(z))

    def fz(x, z):
        dtau = n(z) * (ph2(z) * (m1(x) * s(x) + m(x) * s1(x))
                       - ph(z) * (m1(x) * s2(x) + m(x) * s3(x)))
        dszz = -2 * m(x) * s1(x) * (n1(z) * ph1(z) + n(z) * ph2(z))
        return -(dtau + dszz - c(x) * r1(z))

    dx, dz = L / nx, H / nz
    xc, zc = (np.arange(nx) + 0.5) * dx, (np.arange(nz) + 0.5) * dz
    xf, zf = np.arange(nx) * dx, np.arange(1, nz + 1) * dz
    Xu, Zu = np.meshgrid(xf, zc, indexing="ij")
    Xw, Zw = np.meshgrid(xc, zf, indexing="ij")
    Xc, Zc = np.meshgrid(xc, zc, indexing="ij")
    Xn, Zn = np.meshgrid(xf, np.arange(nz) * dz, indexing="ij")
    tx = m(xf) * n(H) * (s(xf) * ph2(H) - s2(xf) * ph(H))
    tz = -c(xc) * r(H) - 2 * m(xc) * n(H) * s1(xc) * ph1(H)
    u, w, p, res = ngf2d.stokes_solve(m(Xc) * n(Zc), m(Xn) * n(Zn), fx(Xu, Zu), fz(Xw, Zw),
                                      tx, tz, L, H)
    exact = (s(Xu) * ph1(Zu), -s1(Xw) * ph(Zw), c(Xc) * r(Zc))
    # the stress ratio at the centres, from the solved flow by the kernel, and exact
    eta_c = m(Xc) * n(Zc)
    mu, _, gdot = ngf2d._stress_ratio(u, w, p, eta_c, m(Xn) * n(Zn), tx, dx, dz, 1e-300)
    sxx = 2 * eta_c * s1(Xc) * ph1(Zc)
    S = s(Xc) * ph2(Zc) - s2(Xc) * ph(Zc)
    mu_e = np.sqrt(sxx ** 2 + (eta_c * S) ** 2) / exact[2]
    gdot_e = np.sqrt(4 * (s1(Xc) * ph1(Zc)) ** 2 + S ** 2)
    return (u, w, p), exact, res, (mu, mu_e, gdot, gdot_e)


def test_stokes_manufactured_solution_converges_at_second_order():
    """Velocity (u and w), pressure, and the kernel's stress ratio μ = |σ'|/p and strain
    rate γ̇ = 2|D| at the centres: errors in the max norm, relative to their maxima, on
    8², 16², 32², 64²: second order over the last two halvings (each divides them by ≈ 4;
    measured 1.99–2.01 in u and w, 1.94–1.96 in p, 1.99–2.05 in μ over the lower half,
    1.89–1.95 in γ̇). The band > 1.8 leaves room for the
    half cell under the surface and the mirrored no-slip row, whose first-order local
    errors do not show globally: a first-order boundary would give ≈ 1."""
    errs = []
    for n in (8, 16, 32, 64):
        (u, w, p), (ue, we, pe), res, (mu, mu_e, gd, gd_e) = _mms_stokes(n, n)
        assert res < 1e-12
        # μ = τ/p: over the lower half, a region fixed in space (near the surface p → 0
        # and p's O(dz²) error is divided by it)
        inner = np.broadcast_to((np.arange(n) + 0.5) / n < 0.5, pe.shape)
        errs.append([np.max(np.abs(u - ue)) / np.max(np.abs(ue)),
                     np.max(np.abs(w - we)) / np.max(np.abs(we)),
                     np.max(np.abs(p - pe)) / np.max(np.abs(pe)),
                     np.max(np.abs(mu - mu_e)[inner]) / np.max(mu_e[inner]),
                     np.max(np.abs(gd - gd_e)) / np.max(gd_e)])
    errs = np.array(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    print("stokes errs (u, w, p, mu, gdot)", errs, "orders", orders)
    assert np.all(orders[-2:] > 1.8), orders
    assert errs[-1, 0] < 5e-4


# ------------------------------------------------------------------ fluidity, manufactured

def test_fluidity_manufactured_solution_converges_at_second_order():
    """g_m = G0·sin(πz/2H)·(1 + 0.3 cos kx) (g = 0 on the base, flat at the surface) with μ
    varying in x and z and P with depth, held by the source that makes it steady: the max
    error falls ≈ 4× per halving of both steps. G0 = 60/s is g_loc's scale here (as in
    tests/test_fluidity.py, where that root is the one the pseudo-time reaches)."""
    H, Lx, G0 = 20 * D, 40 * D, 60.0
    k = 2 * math.pi / Lx
    errs = []
    for n in (8, 16, 32, 64):
        x = (np.arange(n) + 0.5) * Lx / n
        z = (np.arange(n) + 0.5) * H / n
        X, Z = np.meshgrid(x, z, indexing="ij")
        mu = 0.30 + 0.1 * Z / H + 0.03 * np.sin(k * X)
        P = RHO_G * G * (1.1 * H - Z)
        shape = 1 + 0.3 * np.cos(k * X)
        gm = G0 * np.sin(math.pi * Z / (2 * H)) * shape
        lap = -(math.pi / (2 * H)) ** 2 * gm - G0 * np.sin(math.pi * Z / (2 * H)) * 0.3 * k ** 2 \
            * np.cos(k * X)
        c = LAW["b"] * np.sqrt(RHO_G * D * D / P) * mu
        src = -((LAW["A"] * D) ** 2 * lap + (mu - LAW["mu_s"]) * gm - c * gm * gm)
        g, info = ngf2d.steady_fluidity_2d(mu, P, Lx, H, source=src, **LAW)
        assert info["converged"]
        errs.append(np.max(np.abs(g - gm)) / G0)
    errs = np.array(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    print("fluidity errs", errs, "orders", orders)
    assert np.all(orders > 1.8), orders


# ------------------------------------------------------------------ the uniform incline

def _column(theta_deg, H, n):
    from continuum.fluidity import layer_profile, steady_fluidity

    z = (np.arange(n) + 0.5) * H / n
    t = math.tan(math.radians(theta_deg))
    P = RHO_G * G * math.cos(math.radians(theta_deg)) * (H - z)
    g, info = steady_fluidity(np.full(n, t), P, H, **LAW)
    assert info["converged"] and info["flowing"]
    return z, P, g, layer_profile(g, np.full(n, t), H / n)[1]


def test_the_uniform_incline_is_the_column_of_continuum_fluidity():
    """θ = 21.8° (ξ = 3.3 d), H = 20 d, 4 × n cells: the 2D solver finds P = ρ_g g cos θ (H − z)
    and μ = tan θ itself (to round-off: the discrete hydrostatics and the shear stress are
    exact for linear fields), hence the column's discrete fluidity (the same stencil) to
    round-off; its speed differs from the column's only by the quadrature of γ̇ = μ·g
    (corners' means vs the column's midpoint rule), a difference that falls at second order.
    Against a fine column (2048 cells) both converge slowly in the max norm (measured
    orders 0.3–0.7; the largest error of g sits in the top cell, where the g² term's
    coefficient b·√(ρ_g d²/P)·μ is singular, P → 0, and taken at the centres: see the
    module's "Accuracy under the free surface" and the cell-mean test below), and the 2D
    speed is no further from it than the column's. The flow is uniform in x, w = 0, and
    the discrete divergence is zero to round-off."""
    theta, H = 21.8, 20 * D
    zf, _, _, vf = _column(theta, H, 2048)
    diffs, errs, errs_col = [], [], []
    for n in (16, 32, 64):
        r = ngf2d.steady_ngf2d(theta, H, 8 * D, 4, n, **LAW)
        z, P, g, v = _column(theta, H, n)
        assert r.converged and r.flowing and r.iterations <= 3
        np.testing.assert_allclose(r.z, z)
        assert np.max(np.abs(r.p - P)) <= 1e-12 * P.max()
        assert np.max(np.abs(r.mu - math.tan(math.radians(theta)))) <= 1e-11
        assert np.max(np.abs(r.g - g)) <= 1e-10 * g.max()
        assert np.ptp(r.u, axis=0).max() <= 1e-12 * v.max()
        assert np.max(np.abs(r.w)) <= 1e-12 * v.max()
        assert r.divergence <= 1e-10
        div = ngf2d.divergence(r.u, r.w, 8 * D, H)
        assert np.max(np.abs(div)) * r.dz / np.max(r.u) <= 1e-10
        diffs.append(np.max(np.abs(r.u - v)) / v.max())
        errs.append(np.max(np.abs(r.u - np.interp(z, zf, vf))) / vf.max())
        errs_col.append(np.max(np.abs(v - np.interp(z, zf, vf))) / vf.max())
    print("u vs column", diffs, "u vs fine", errs, "column vs fine", errs_col)
    assert np.all(np.log2(np.array(diffs[:-1]) / np.array(diffs[1:])) > 1.8), diffs
    assert errs[0] > errs[1] > errs[2] and np.all(np.array(errs) <= np.array(errs_col))



def test_the_cell_mean_coefficient_restores_the_convergence_under_the_surface():
    """coefficient="cell_mean": the g² term's P^(−1/2) as each cell's mean, from the faces'
    P (0 on the free surface). In the uniform layer (θ = 21.8°, H = 20 d) the 2D solver is
    then fluidity.py's column given that mean exactly (P_c = 1/mean(P^(−1/2))², P linear)
    to round-off, and against 8192 such cells its max errors fall at order ≈ 1.6 in g
    (7.6e-3, 2.5e-3, 7.9e-4 at nz = 16, 32, 64) and ≈ 2 in u (5.9e-3, 1.5e-3, 3.9e-4),
    where the centres' value gives orders < 0.6 (g 5.9e-2, 4.4e-2, 3.2e-2)."""
    from continuum.fluidity import layer_profile, steady_fluidity

    theta, H = 21.8, 20 * D
    t, cz = math.tan(math.radians(theta)), RHO_G * G * math.cos(math.radians(theta))

    def column(n):
        depth = H - np.arange(n + 1) * H / n          # of the faces, exactly 0 at the top
        depth[-1] = 0.0
        mean = 2 * (np.sqrt(cz * depth[:-1]) - np.sqrt(cz * depth[1:])) / cz / (H / n)
        g, _ = steady_fluidity(np.full(n, t), 1 / mean ** 2, H, **LAW)
        return g, layer_profile(g, np.full(n, t), H / n)[1]

    gf, vf = column(8192)
    zf = (np.arange(8192) + 0.5) * H / 8192
    errs = {"centre": [], "cell_mean": []}
    for n in (16, 32, 64):
        for rule in errs:
            r = ngf2d.steady_ngf2d(theta, H, 8 * D, 4, n, coefficient=rule, **LAW)
            if rule == "cell_mean":
                g, _ = column(n)
                assert np.max(np.abs(r.g - g)) <= 1e-10 * g.max()
            errs[rule].append([np.max(np.abs(r.g - np.interp(r.z, zf, gf))) / gf.max(),
                               np.max(np.abs(r.u - np.interp(r.z, zf, vf))) / vf.max()])
    orders = {k: np.log2(np.array(v[:-1]) / np.array(v[1:])) for k, v in errs.items()}
    print("errors (g, u)", errs, "orders", orders)
    assert np.all(orders["cell_mean"][:, 0] > 1.4) and np.all(orders["cell_mean"][:, 1] > 1.8)
    assert np.all(orders["centre"] < 0.6)
    with pytest.raises(ContinuumError, match="coefficient must be"):
        ngf2d.steady_ngf2d(theta, H, 8 * D, 4, 16, coefficient="face", **LAW)


@pytest.mark.parametrize("theta_deg", [17.0, 20.0])
def test_a_uniform_layer_stops_below_h_stop_and_flows_above(theta_deg):
    """The threshold of :func:`coarse_grain.rheology.tan_theta_stop_nonlocal`: a layer 10 %
    thinner than h_stop(θ) comes to rest (g = 0 to 1e-12 of the flowing layer's, its creep
    the regularisation's: u ∝ g_min), one 10 % thicker flows, and its flow does not depend
    on g_min (1e-8 → 1e-10 of the inertial rate changes u by < 1e-6)."""
    from coarse_grain.rheology import tan_theta_stop_nonlocal

    t = math.tan(math.radians(theta_deg))
    h_stop = math.pi * LAW["A"] / (2 * math.sqrt(t - LAW["mu_s"]))       # in d
    assert tan_theta_stop_nonlocal(h_stop, LAW["mu_s"], LAW["A"]) == pytest.approx(t)
    flow = ngf2d.steady_ngf2d(theta_deg, 1.1 * h_stop * D, 4 * D, 4, 32, **LAW)
    flow2 = ngf2d.steady_ngf2d(theta_deg, 1.1 * h_stop * D, 4 * D, 4, 32, g_min_rel=1e-10,
                               **LAW)
    rest = ngf2d.steady_ngf2d(theta_deg, 0.9 * h_stop * D, 4 * D, 4, 32, **LAW)
    rest2 = ngf2d.steady_ngf2d(theta_deg, 0.9 * h_stop * D, 4 * D, 4, 32, g_min_rel=1e-10,
                               **LAW)
    assert flow.flowing and not rest.flowing
    assert flow.g.max() > 1.0                                # 1/s: 3.3 and 5.7 measured
    assert rest.g.max() < 1e-12 * flow.g.max()
    assert np.max(np.abs(flow2.u - flow.u)) < 1e-6 * flow.u.max()
    assert rest.u.max() < 1e-5 * flow.u.max()
    assert rest2.u.max() == pytest.approx(1e-2 * rest.u.max(), rel=1e-3)



def test_a_flow_that_varies_along_x_converges_and_balances_its_forces():
    """A genuinely 2D flow: gravity plus 10 % of its downslope part modulated as cos(2πx/Lx),
    16 × 16 cells. The plain Picard iteration (relax = 1) oscillates (period two, the
    pressure at the base between ≈ 3 and 5 Pa·m, growing) and is reported as not
    converged; under-relaxed in log η (ω = ½, the default) it converges (23 iterations
    measured). The converged pair solves both discrete systems: the fluidity equation for
    its own μ and P, and the x-mean of the x-momentum, whose x-differences telescope over
    the period, holds exactly: ⟨τ_xz⟩(z_k) = ⟨f_x⟩·(H − z_k). The flow does vary along x,
    and its divergence is zero to round-off."""
    theta, H, Lx, n = 21.8, 20 * D, 40 * D, 16
    th = math.radians(theta)
    fx0 = RHO_G * G * math.sin(th)
    x = np.arange(n) * Lx / n
    extra = (np.tile((0.1 * fx0 * np.cos(2 * math.pi * x / Lx))[:, None], (1, n)),
             np.zeros((n, n)))
    with pytest.raises(ContinuumError, match="did not converge in 6 Picard"):
        ngf2d.steady_ngf2d(theta, H, Lx, n, n, extra_force=extra, relax=1.0, max_picard=6, **LAW)
    r = ngf2d.steady_ngf2d(theta, H, Lx, n, n, extra_force=extra, max_picard=60, **LAW)
    assert r.converged and r.residuals[-1] < 1e-9 and r.iterations < 40
    dx, dz = Lx / n, H / n
    P = np.maximum(r.p, r.knobs["p_floor"])
    F = ngf2d._fluidity_residual(r.g, r.mu, P, np.zeros_like(P), LAW["mu_s"], LAW["b"],
                                 LAW["A"], D, RHO_G, dx, dz)
    assert np.max(np.abs(F)) < 1e-9 * np.max(np.abs(r.mu - LAW["mu_s"]) * r.g)
    _, eta_n = ngf2d._viscosities(r.p, r.g, r.knobs["g_min"], r.knobs["p_floor"])
    shear = np.empty((n, n))
    shear[:, 0] = 2 * r.u[:, 0] / dz
    shear[:, 1:] = (r.u[:, 1:] - r.u[:, :-1]) / dz + (r.w[:, :-1]
                                                       - np.roll(r.w, 1, axis=0)[:, :-1]) / dx
    z_k = np.arange(n) * dz
    balance = np.max(np.abs((eta_n * shear).mean(axis=0) - fx0 * (H - z_k))) / (fx0 * H)
    assert balance < 1e-8, balance
    assert np.ptp(r.u, axis=0).max() > 0.02 * r.u.max()          # 0.033 measured
    assert r.divergence <= 1e-10


# ------------------------------------------------------------------ kernels and refusals

def test_fluidity_kernel_is_the_sparse_operator_plus_the_local_terms():
    """The numba residual against the naive one: the sparse A²d²∇² with its boundary rows
    (built separately) plus (μ − μ_s)·g − c·g² + source, on a random field."""
    rng = np.random.default_rng(5)
    nx, nz, Lx, H = 6, 7, 12 * D, 14 * D
    g, mu = rng.uniform(0, 50, (nx, nz)), rng.uniform(0.1, 0.6, (nx, nz))
    P, src = rng.uniform(0.1, 5.0, (nx, nz)), rng.normal(size=(nx, nz))
    F = ngf2d._fluidity_residual(g, mu, P, src, LAW["mu_s"], LAW["b"], LAW["A"], D, RHO_G,
                                 Lx / nx, H / nz)
    L = ngf2d._laplacian(nx, nz, Lx / nx, H / nz, LAW["A"], D)
    c = LAW["b"] * np.sqrt(RHO_G * D * D / P) * mu
    naive = (L @ g.ravel()).reshape(nx, nz) + (mu - LAW["mu_s"]) * g - c * g * g + src
    np.testing.assert_allclose(F, naive, rtol=1e-12, atol=1e-12 * np.abs(naive).max())
    # the Laplacian itself, on a field that is smooth across the periodic seam: row by row
    ax, az = (LAW["A"] * D / (Lx / nx)) ** 2, (LAW["A"] * D / (H / nz)) ** 2
    ext = np.concatenate([-g[:, :1], g, g[:, -1:]], axis=1)      # the ghosts: base, surface
    lap = ax * (np.roll(g, -1, 0) - 2 * g + np.roll(g, 1, 0)) + az * (ext[:, 2:] - 2 * g
                                                                      + ext[:, :-2])
    np.testing.assert_allclose((L @ g.ravel()).reshape(nx, nz), lap, rtol=1e-12)


def test_the_kernels_compiled_are_the_kernels_in_python():
    """Each numba kernel against its own Python source (``py_func``, what
    NUMBA_DISABLE_JIT=1 runs), on random fields of a 5 × 6 grid."""
    rng = np.random.default_rng(11)
    nx, nz, dx, dz = 5, 6, 2 * D, 1.5 * D
    u, w, p, g = (rng.normal(size=(nx, nz)) for _ in range(4))
    p, g = np.abs(p) + 0.1, np.abs(g)
    mu, P, src, tx = rng.uniform(0.1, 0.6, (nx, nz)), p, rng.normal(size=(nx, nz)), \
        rng.normal(size=nx)
    calls = [(ngf2d._viscosities, (p, g, 1e-3, 1e-9)),
             (ngf2d._stress_ratio, (u, w, p, p / (g + 1e-3), p / (g + 1e-3), tx, dx, dz, 1e-9)),
             (ngf2d._local_fluidity, (mu, P, LAW["mu_s"], LAW["b"], D, RHO_G)),
             (ngf2d._fluidity_residual, (g, mu, P, src, LAW["mu_s"], LAW["b"], LAW["A"], D,
                                         RHO_G, dx, dz)),
             (ngf2d._fluidity_reaction, (g, mu, P, LAW["mu_s"], LAW["b"], D, RHO_G))]
    for kernel, args in calls:
        out, ref = kernel(*args), kernel.py_func(*args)
        for a, b in zip(out if isinstance(out, tuple) else (out,),
                        ref if isinstance(ref, tuple) else (ref,)):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-300, err_msg=kernel.__name__)


def test_bad_input_and_a_non_converged_solve_are_refused():
    ok = dict(theta_deg=21.8, H=20 * D, Lx=8 * D, nx=4, nz=16)
    for bad, match in ((dict(theta_deg=0.0), "theta_deg"), (dict(theta_deg=95.0), "theta_deg"),
                       (dict(H=-1.0), "H must be"), (dict(Lx=0.0), "Lx must be"),
                       (dict(nz=3), "at least"), (dict(nx=2), "at least")):
        with pytest.raises(ContinuumError, match=match):
            ngf2d.steady_ngf2d(**{**ok, **bad}, **LAW)
    with pytest.raises(ContinuumError, match="b must be"):
        ngf2d.steady_ngf2d(**ok, **{**LAW, "b": 0.0})
    with pytest.raises(ContinuumError, match="did not converge in 1 Picard"):
        ngf2d.steady_ngf2d(**ok, max_picard=1, **LAW)
    r = ngf2d.steady_ngf2d(**ok, max_picard=1, strict=False, **LAW)
    assert not r.converged and r.residuals[-1] > 0.5      # a backward error: at most 1
    with pytest.raises(ContinuumError, match="P finite and > 0"):
        ngf2d.steady_fluidity_2d(np.full((4, 4), 0.4), np.zeros((4, 4)), 1.0, 1.0, **LAW)


# ------------------------------------------------------------------ the transient layer

T0 = math.sqrt(D / G)          # the fluidity's time scale, a grain's fall time (a choice)


def test_a_layer_started_from_rest_reaches_the_steady_flow_and_keeps_its_mass():
    """θ = 21.8°, H = 20 d, 4 × 32 cells, from rest (u = 0, g seeded at 1e-6 of the inertial
    rate), Δt = 0.25 s: the speed grows monotonically and the layer reaches the steady
    flow of :func:`steady_ngf2d` (u and g to 1e-8, p to 1e-12: the step's fixed point is
    the steady discrete system), Σh·dx is kept to 1e-15 (the flux differences telescope
    over the period) and h stays at H to 1e-12 (each column's is the round-off of its
    fluxes' difference, accumulated over the ≈ 160 steps), ∇·v = 0.
    Δt = 100 s (7000 t_0, ≈ 1000 viscous times ρ_g H²/η) converges as well: with the
    viscosity implicit and the fluidity's growth explicit but its decay implicit, no
    stability limit shows in this layer."""
    theta, H, Lx = 21.8, 20 * D, 8 * D
    ref = ngf2d.steady_ngf2d(theta, H, Lx, 4, 32, **LAW)
    st, hist = ngf2d.transient_ngf2d(theta, H, Lx, 4, 32, t0=T0, dt=0.25, t_end=500.0,
                                     steady_tol=1e-12, **LAW)
    assert st.t < 500.0 and hist["change"][-1] < 1e-12
    assert hist["u_max"][0] < 1e-4 * ref.u.max()
    assert np.all(np.diff(hist["u_max"]) >= 0)
    assert np.max(np.abs(st.u - ref.u)) < 1e-8 * ref.u.max()
    assert np.max(np.abs(st.g - ref.g)) < 1e-8 * ref.g.max()
    assert np.max(np.abs(st.p - ref.p)) < 1e-12 * ref.p.max()
    assert np.max(np.abs(hist["mass"] - Lx * H)) <= 1e-15 * Lx * H
    assert np.max(np.abs(st.h - H)) <= 1e-12 * H      # 1e-13 measured: round-off of the fluxes
    assert np.max(np.abs(ngf2d.divergence(st.u, st.w, Lx, H))) * H / 32 <= 1e-10 * st.u.max()
    big, _ = ngf2d.transient_ngf2d(theta, H, Lx, 4, 32, t0=T0, dt=100.0, t_end=1e5,
                                   steady_tol=1e-12, **LAW)
    assert np.max(np.abs(big.u - ref.u)) < 1e-8 * ref.u.max()


def test_a_layer_thinner_than_h_stop_started_from_rest_stays_at_rest():
    """0.9·h_stop at θ = 20°: the seeded fluidity decays monotonically (to 2e-11 of the seed
    in 150 steps of 0.5 s: with the growth explicit a long step decays by (t_0/Δt +
    growth)/(t_0/Δt + decay) ≈ 0.85, slower than the continuous rate) and the layer only
    creeps at the regularisation's speed, the steady solver's."""
    t = math.tan(math.radians(20.0))
    H = 0.9 * math.pi * LAW["A"] / (2 * math.sqrt(t - LAW["mu_s"])) * D
    ref = ngf2d.steady_ngf2d(20.0, H, 4 * D, 4, 32, **LAW)
    st, hist = ngf2d.transient_ngf2d(20.0, H, 4 * D, 4, 32, t0=T0, dt=0.5, t_end=75.0, **LAW)
    assert np.all(np.diff(hist["g_max"]) < 0)
    assert hist["g_max"][-1] < 1e-10 * hist["g_max"][0]
    assert st.u.max() == pytest.approx(ref.u.max(), rel=1e-6)


def test_the_transient_refuses_a_surface_its_grid_cannot_follow():
    """A start whose speed varies along x moves the height function (the flux differs from
    column to column): refused in one line, not silently run on a flat grid."""
    H, Lx = 20 * D, 8 * D
    ref = ngf2d.steady_ngf2d(21.8, H, Lx, 4, 16, **LAW)
    u = ref.u * (1 + 0.5 * np.cos(2 * math.pi * np.arange(4) / 4))[:, None]
    start = ngf2d.NGF2DState(t=0.0, u=u, w=ref.w, p=ref.p, g=ref.g, h=np.full(4, H))
    with pytest.raises(ContinuumError, match="grid does not follow"):
        ngf2d.transient_ngf2d(21.8, H, Lx, 4, 16, t0=T0, dt=0.01, t_end=1.0, state=start,
                              **LAW)
    with pytest.raises(ContinuumError, match="dt must be"):
        ngf2d.transient_ngf2d(21.8, H, Lx, 4, 16, t0=T0, dt=0.0, t_end=1.0, **LAW)
