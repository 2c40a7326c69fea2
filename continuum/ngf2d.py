"""The non-local granular fluidity in two dimensions (x, z): an incompressible flow, steady
(and, for the periodic layer, in time).

**The model.** The non-local granular fluidity (NGF) of Kamrin & Koval (Phys. Rev. Lett.
108, 178301, 2012), in the dynamical form of Henann & Kamrin (PNAS 110, 6730, 2013), as
:mod:`continuum.fluidity` solves it in one column, here in a 2D continuum (x along the
slope, z normal to it), which a column cannot replace: a surface flow over a creeping bed
needs a stress ratio that falls with depth, and only a 2D stress field gives one. The
grains are an incompressible continuum of areal density ρ_g (kg/m², as in fluidity.py),
under gravity g·(sin θ, −cos θ), with the stress σ = −p·I + σ', σ' = 2η·D,
D = ½(∇v + ∇vᵀ). The norms: γ̇ = 2|D| and τ = |σ'|, |T| = √(½ T:T) (in 2D, with D
traceless, |σ'| = √(σ'_xx² + σ'_xz²)); P = p, the mechanical pressure (σ' is traceless).
The law is the fluidity's: γ̇ = g·μ, μ = τ/P, so that

    η = τ/γ̇ = μP/(g·μ) = P/g,

a viscosity that does not depend on μ at all (the stress ratio enters through g only).
This is the way Lagrée, Staron & Popinet (J. Fluid Mech. 686, 378, 2011) solve μ(I) as
an incompressible viscoplastic fluid, η = μ(I)·P/γ̇ there, with NGF's law in its place:
where g → 0 (a zone at rest) η → ∞, so η is capped, here by g ≥ g_min (η ≤ P/g_min), the
usual regularisation of such viscoplastic solvers (Lagrée et al. bound theirs by a
maximum viscosity: cited from memory, to be checked against the paper); g_min =
``g_min_rel``·√(P_base/(ρ_g d²)) (P_base = ρ_g·g·cos θ·H, the inertial rate at the base)
is the one regularisation knob (default 1e-8). The fluidity solves the 2D steady form of
Henann & Kamrin's equation,

    A²d²·∇²g + (μ − μ_s)·g − b·√(ρ_g d²/P)·μ·g² = 0,

with g = 0 on the rough base and ∂g/∂z = 0 on the free surface (the boundary conditions of
fluidity.py and of :func:`coarse_grain.rheology.tan_theta_stop_nonlocal`), periodic in x.
The flow is steady Stokes: ∇·σ + ρ_g·g = 0, ∇·v = 0, inertia ρ_g·(v·∇)v neglected. In a
layer uniform in x (the flows of this milestone's physics tests) v = (u(z), 0) and the
inertia vanishes identically, so the neglect is exact there; in a flow that varies along
x it is an approximation, which the transient solver below does not lift yet either.

**Domain and boundaries.** x ∈ [0, Lx) periodic, z ∈ [0, H] fixed: at z = 0 no slip
(u = w = 0) and g = 0; at z = H a flat surface with a given traction σ·e_z = (t_x, t_z),
zero for a free surface, and ∂g/∂z = 0. The surface is not moved: w(H) is an unknown of
the flow, and zero in a steady uniform layer. The pressure has no free constant (no
pinned cell): the normal traction fixes it.

**Discretisation** (finite volumes on the uniform marker-and-cell grid of Harlow &
Welch, Phys. Fluids 8, 2182, 1965; Lagrée et al. use Gerris's adaptive quadtree
instead). nx × nz cells of dx = Lx/nx, dz = H/nz; p, g, η_c at the centres ((i + ½)dx,
(k + ½)dz); u on the x-faces (i·dx, (k + ½)dz); w on the z-faces ((i + ½)dx, k·dz), k =
1..nz (w = 0 on the base is not an unknown); the shear stress and a second viscosity η_n
at the corners (i·dx, k·dz). Each momentum equation is the balance of its face's control
volume, −∇·σ' + ∇p = f:

* x-momentum at u(i, k): −(σ'_xx,i − σ'_xx,i−1)/dx − (τ_{k+1} − τ_k)/dz + (p_i − p_{i−1})/dx
  = f_x, σ'_xx = 2η_c·(u_{i+1} − u_i)/dx, τ = η_n·((u_k − u_{k−1})/dz + (w_i − w_{i−1})/dx);
  on the base τ = η_n·2u_0/dz (the no-slip ghost u_{−1} = −u_0), on the surface τ = t_x;
* z-momentum at w(i, k), k < nz: the same with the roles of x and z exchanged; at the
  surface (k = nz) a half cell of height dz/2 whose upper stress is the traction:
  (σ'_zz − p)_{nz−1}·2/dz = f_z + 2t_z/dz + ∂t_x/∂x;
* continuity at each centre: (u_{i+1} − u_i)/dx + (w_{k+1} − w_k)/dz = 0, exact to the
  solver's round-off (the discrete divergence is returned).

The saddle-point matrix [[A(η), −B], [Dᵀ, 0]] is assembled from sparse difference
operators (scipy.sparse) and solved by SuperLU with one step of iterative refinement
(without it the rows of a bed at rest, |u| ~ g_min, keep a backward error ~1e-8). The
corner viscosity is η_n = P_n/max(g_n, g_min) with P_n, g_n the means of the four cells
(on the base g_n = 0, the boundary condition, and P_n extrapolated linearly), so that in
a uniform layer ∂u/∂z = μ·g_n at the corners exactly. μ is taken from the stresses, not
from η·γ̇: μ = √(σ'_xx² + τ_c²)/P with τ_c the mean of the four corners' shear stress,
which keeps a uniform layer's linear τ(z) exact, hence μ = tan θ to round-off. P is
max(p, ``P_FLOOR_REL``·P_base) in μ and η. The fluidity equation is discretised on the
centres by the five-point Laplacian with ghost cells (−g_0 below the base, g_{nz−1} above
the surface): in a uniform layer it is fluidity.py's tridiagonal system exactly.

**Solvers.** :func:`steady_fluidity_2d`: as fluidity.py's column, implicit pseudo-time
steps from g_loc (each an M-matrix, so g ≥ 0; Δt doubling) into the basin of the flowing
root, then damped Newton on the sparse discrete equations (J = A²d²∇² + diag(μ − μ_s −
2c·g); a step halved until it keeps g ≥ 0, does not jump to the trivial root g = 0 and
lowers ‖F‖) to max|F| < tol·max|μ − μ_s|·g_ref. :func:`steady_ngf2d`: Picard iterations
between (i) the Stokes flow for η of the previous iterate (a constant at the first) and
(ii) the fluidity for the new flow's μ and P (Newton warm-started from the previous g),
η under-relaxed in its logarithm with ω = ½: plain Picard (ω = 1) converges for a
uniform layer but, measured on a flow modulated along x (the tests' 10 % forcing on 16 ×
16 cells), falls into a growing period-two oscillation (the base pressure swinging
between ≈ 2–3 and 5–6 Pa·m about its hydrostatic 3.7 Pa·m), because η = P/g feeds the
pressure back into the viscosity; with ω = ½ the same flow converges linearly (≈ 0.4 per
iteration, 23 iterations). The iterate is converged when the flow is a solution of the
Stokes system of its own fluidity: the componentwise backward error max_i |M(η)·x −
b|_i/(|M|·|x| + |b|)_i (Oettli & Prager, Numer. Math. 6, 405, 1964) below ``tol``
(1e-9), with the fluidity converged. A uniform layer converges in two iterations: its
stresses are statically determined, so the first flow, whatever η, already carries the
exact P and μ. A solve that does not converge raises :class:`ContinuumError`
(``strict=False`` returns it, marked).

**Cost** (measured on this machine, 2 cores shared with background runs; uniform incline
nx = nz = n; time.perf_counter, best of 2–3 repeats, after numba's cache is warm): one
Picard iteration costs 69, 90, 146 µs per cell at n = 32, 64, 96 (whole
:func:`steady_ngf2d` time over iterations and cells), of which the Stokes LU with its
refinement is 28, 48, 81 µs per cell (growing with n: a sparse direct solve), the
Stokes assembly 3.6, 1.6, 1.0 µs, a warm fluidity Newton solve (3 iterations) 10–13 µs,
and the five numba kernels together (viscosities, stress ratio and strain rate, g_loc,
fluidity residual, Jacobian diagonal) 40–190 ns per cell. The first Picard iteration's
pseudo-time adds up to ~40 sparse solves of the fluidity.

**The transient layer** (:func:`transient_ngf2d`, the periodic layer only). Backward
Euler with the viscosity implicit and lagged one step: ρ_g(vⁿ⁺¹ − vⁿ)/Δt = ∇·σ(ηⁿ,
vⁿ⁺¹) + ρ_g·g, ∇·vⁿ⁺¹ = 0, the saddle system of the steady solver plus ρ_g/Δt on the
velocity rows; then the fluidity t_0·∂g/∂t = (the steady operator) with its growth
explicit and the rest implicit (an M-matrix: g ≥ 0 for any Δt); then η = P/g. Its fixed
point is the steady discrete system. The advection ρ_g(v·∇)v is left out: zero in a
layer uniform in x, the only flow it may run. A height function h(x, t) is advanced by
the flux form of the kinematic condition, which keeps Σh·dx to round-off, but the grid
does not follow it: a surface that moves off z = H is refused. t_0 is an input (the
equation's time scale; the steady state does not depend on it). Measured: from rest
(g seeded at 1e-6 of the inertial rate, since g = 0 is itself steady) a layer above
h_stop accelerates monotonically to the steady flow (u, g to 1e-8, p to 1e-12), one
below decays to rest; Δt from 0.001 to 100 s (t_0 = √(d/g) = 0.014 s, viscous time
ρ_g H²/η ≈ 0.1 s) all converge, so no stability limit shows in this layer.

**Verified** (tests/test_ngf2d.py): a manufactured variable-viscosity Stokes solution
(periodic, no slip, a given traction on the surface) converges at second order in u, w
and p; a manufactured fluidity in x and z at second order; the uniform incline finds P
and μ = tan θ to round-off, fluidity.py's discrete g to round-off, its speed to a
difference that falls at second order, and ∇·v = 0 to round-off; layers 10 % either side
of h_stop stop and flow; a flowing layer does not depend on g_min, a stopped one creeps
at u ∝ g_min; a flow forced to vary along x converges (under-relaxed) to a pair that
solves both discrete systems, with its x-mean shear stress balancing the mean force to
1e-8; the numba kernels: the stress ratio and strain rate at second order on the
manufactured flow, the fluidity residual equal to the sparse operator plus the local
terms, each compiled kernel equal to its Python source; the cell-mean coefficient's
orders (above); the transient layer from rest reaches the steady flow (also with Δt = 100 s),
keeps Σh·dx to 1e-15, and a layer below h_stop stays at rest.

**Accuracy under the free surface.** There P → 0 and the g² term's coefficient
b·√(ρ_g d²/P)·μ is singular. Taken at the cells' centres (``coefficient="centre"``, the
default, as fluidity.py takes it), the max-norm error converges slowly: in the uniform
layer (θ = 21.8°, H = 20 d, against 8192 cells of the cell-mean column) g's error is
0.059, 0.044, 0.032 at nz = 16, 32, 64 (order 0.45), u's 0.0115, 0.0098, 0.0073, the
largest in the top cell; fluidity.py's column has the same g (it is the same discrete
system) and a flow modulated along x barely converges between grids (u changes by
3.1e-3 and 3.2e-3 of its maximum from 16² to 32² to 64²). With ``coefficient=
"cell_mean"`` the coefficient takes each cell's mean of P^(−1/2) for P linear between its
faces, 2/(√P_a + √P_b), with P = 0 on the free surface (:func:`_coefficient_pressure`):
the uniform layer's errors become 7.6e-3, 2.5e-3, 7.9e-4 in g (order 1.6) and 5.9e-3,
1.5e-3, 3.9e-4 in u (order 2), and the modulated flow's changes between grids 4.6e-3,
1.2e-3 in u and 8.3e-3, 2.9e-3 in g. The default stays "centre" so that a uniform layer
is fluidity.py's discrete column to round-off; the cell mean is the fix to make in both
(for the column, P_c = 1/mean(P^(−1/2))² given as its P, as the tests do). The manufactured
solutions, whose P stays positive, converge at second order with either. The modulated
flow (23–25 Picard iterations) costs 68 and 93 µs per cell per iteration at 32² and 64²,
as the uniform layer.

**Not done, and the plan** (free surface, scenes).

* *Free surface.* Two ways. (a) Lagrée et al.'s: two phases on the fixed grid, the
  grains and a light passive fluid above them (density and viscosity ~1e-2–1e-3 of the
  grains'), the interface a volume-of-fluid tracer c advected geometrically, ρ and η
  the mixture's; the traction-free surface becomes an interior interface, which takes
  the drum's curved, moving surface and a heap's growing one alike. Its costs: the light
  phase's cells are solved for too; P → 0 at the interface makes μ = τ/P singular (the
  floor here) and the fluidity's ∂g/∂n = 0 on the interface must be imposed on a
  masked (c > ½) domain. (b) A height function with a terrain-following mapping z =
  h(x, t)·ζ, ζ ∈ [0, 1]: it keeps this module's sharp surface conditions and the
  transient's Σh·dx conservation, but only while the surface is a graph over x (the
  periodic layer, the avalanche, the heap; not the drum's wall). Plan: (b) first, for the
  layer and the avalanche, as the bridge from this module's verified steady state;
  (a) for the drum and the heap, checked against (b) where both apply.
* *Time stepping.* As here: the viscosity implicit (essential: an explicit one is
  limited to Δt < ρ_g·dz²/(2η_max) = ρ_g·dz²·g_min/(2P), vanishingly small in a bed at
  rest), lagged one step; the advection explicit and upwinded (the CFL limit Δt <
  dx/|v|_max); the fluidity's growth explicit, the rest implicit (Δt ≲ t_0/(μ − μ_s)
  for accuracy, not stability). The steady Picard's oscillation along x warns that the
  lag of η = P/g may set a limit in non-uniform flows: to be measured before trusting a
  step size, and under-relaxed or iterated within the step if so.
* *Scenes.* The drum: a no-slip circle rotating at Ω (velocity Ω × r, g = 0 on it) by
  volume penalisation or cut cells on the Cartesian grid, the grains' fill by the VOF
  tracer, run to the steady state in the lab frame. The heap: fed at a flux Q (an inflow
  of a given profile at the top against a wall, free outflow or a growing toe at the
  foot). The avalanche: the layer tilted, θ stepped above θ_stop(h), from rest with the
  seeded g, as the transient here. Each scene's measured stress ratio against depth
  (falling in the bed) is the check that this 2D model can do what the column could
  not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from continuum.errors import ContinuumError

#: the smallest grid (cells along x, along z) the solver accepts: the periodic stencils
#: need three distinct columns, the base's extrapolation of P two cells, and below four
#: cells a layer's fluidity mode is not resolved at all
MIN_CELLS = (4, 4)
#: the pressure floor, as a fraction of the base's hydrostatic pressure ρ_g·g·cos θ·H: P
#: = max(p, floor) in μ = τ/P and η = P/g (p ≤ 0 can occur near a free surface in 2D)
P_FLOOR_REL = 1e-9


# ------------------------------------------------------------------ numba kernels


@njit(cache=True)
def _viscosities(p, g, g_min, p_floor):
    """η = P/max(g, g_min) at the cell centres (nx, nz) and at the corners (x_i, z_k),
    k = 0..nz−1 (nx, nz): the corners' P and g are the means of their four cells, at the
    base (k = 0) g = 0 (the boundary condition) and P the linear extrapolation."""
    nx, nz = p.shape
    eta_c = np.empty((nx, nz))
    eta_n = np.empty((nx, nz))
    for i in range(nx):
        im = (i - 1) % nx
        for k in range(nz):
            P = max(p[i, k], p_floor)
            eta_c[i, k] = P / max(g[i, k], g_min)
            if k == 0:
                Pn = 0.5 * (1.5 * (p[i, 0] + p[im, 0]) - 0.5 * (p[i, 1] + p[im, 1]))
                gn = 0.0
            else:
                Pn = 0.25 * (max(p[i, k], p_floor) + max(p[im, k], p_floor)
                             + max(p[i, k - 1], p_floor) + max(p[im, k - 1], p_floor))
                gn = 0.25 * (g[i, k] + g[im, k] + g[i, k - 1] + g[im, k - 1])
            eta_n[i, k] = max(Pn, p_floor) / max(gn, g_min)
    return eta_c, eta_n


@njit(cache=True)
def _stress_ratio(u, w, p, eta_c, eta_n, tx, dx, dz, p_floor):
    """μ = |σ'|/P, P = max(p, floor) and γ̇ = 2|D| at the cell centres (nx, nz).

    u (nx, nz) on the x-faces, w (nx, nz) on the z-faces z_k, k = 1..nz (w = 0 at the
    base); σ'_xx = 2η·∂u/∂x at the centres, the shear τ = η·(∂u/∂z + ∂w/∂x) at the
    corners, τ = tx (the top traction) on the surface's corners; a centre's τ and
    shear rate are the means of its four corners'. |σ'| = √(σ'_xx² + τ²) = √(½σ':σ')."""
    nx, nz = u.shape
    S = np.empty((nx, nz + 1))
    tau = np.empty((nx, nz + 1))
    for i in range(nx):
        im = (i - 1) % nx
        S[i, 0] = 2.0 * u[i, 0] / dz
        tau[i, 0] = eta_n[i, 0] * S[i, 0]
        for k in range(1, nz):
            S[i, k] = (u[i, k] - u[i, k - 1]) / dz + (w[i, k - 1] - w[im, k - 1]) / dx
            tau[i, k] = eta_n[i, k] * S[i, k]
        tau[i, nz] = tx[i]
        S[i, nz] = 2.0 * tx[i] / (eta_c[i, nz - 1] + eta_c[im, nz - 1])
    mu = np.empty((nx, nz))
    P = np.empty((nx, nz))
    gdot = np.empty((nx, nz))
    for i in range(nx):
        ip = (i + 1) % nx
        for k in range(nz):
            Dxx = (u[ip, k] - u[i, k]) / dx
            sxx = 2.0 * eta_c[i, k] * Dxx
            tc = 0.25 * (tau[i, k] + tau[ip, k] + tau[i, k + 1] + tau[ip, k + 1])
            Sc = 0.25 * (S[i, k] + S[ip, k] + S[i, k + 1] + S[ip, k + 1])
            P[i, k] = max(p[i, k], p_floor)
            mu[i, k] = math.sqrt(sxx * sxx + tc * tc) / P[i, k]
            gdot[i, k] = math.sqrt(4.0 * Dxx * Dxx + Sc * Sc)
    return mu, P, gdot


@njit(cache=True)
def _local_fluidity(mu, P, mu_s, b, d, rho_g):
    """g_loc = √(P/(ρ_g d²))·(μ − μ_s)/(b·μ) where μ > μ_s, else 0 (1/s)."""
    out = np.zeros(mu.shape)
    for i in range(mu.shape[0]):
        for k in range(mu.shape[1]):
            if mu[i, k] > mu_s:
                rate = math.sqrt(P[i, k] / (rho_g * d * d))
                out[i, k] = rate * (mu[i, k] - mu_s) / (b * mu[i, k])
    return out


@njit(cache=True)
def _fluidity_residual(g, mu, P, src, mu_s, b, A, d, rho_g, dx, dz):
    """F = A²d²·∇²g + (μ − μ_s)·g − b·√(ρ_g d²/P)·μ·g² + src on the centres (nx, nz):
    periodic in x, g = 0 on the base face (ghost −g_0), ∂g/∂z = 0 on the surface (ghost
    g_{nz−1}), second-order centred differences."""
    nx, nz = g.shape
    ax = (A * d / dx) ** 2
    az = (A * d / dz) ** 2
    F = np.empty((nx, nz))
    for i in range(nx):
        ip = (i + 1) % nx
        im = (i - 1) % nx
        for k in range(nz):
            gc = g[i, k]
            below = -gc if k == 0 else g[i, k - 1]
            above = gc if k == nz - 1 else g[i, k + 1]
            lap = ax * (g[ip, k] - 2.0 * gc + g[im, k]) + az * (above - 2.0 * gc + below)
            c = b * math.sqrt(rho_g * d * d / P[i, k]) * mu[i, k]
            F[i, k] = lap + (mu[i, k] - mu_s) * gc - c * gc * gc + src[i, k]
    return F


@njit(cache=True)
def _fluidity_reaction(g, mu, P, mu_s, b, d, rho_g):
    """The local part of the fluidity equation's Jacobian, ∂F/∂g − A²d²∇² =
    (μ − μ_s) − 2c·g, and c = b·√(ρ_g d²/P)·μ, on the centres (nx, nz)."""
    nx, nz = g.shape
    jd = np.empty((nx, nz))
    c = np.empty((nx, nz))
    for i in range(nx):
        for k in range(nz):
            c[i, k] = b * math.sqrt(rho_g * d * d / P[i, k]) * mu[i, k]
            jd[i, k] = (mu[i, k] - mu_s) - 2.0 * c[i, k] * g[i, k]
    return jd, c


@njit(cache=True)
def _coefficient_pressure(P):
    """The pressure P_c that the g² term's coefficient b·√(ρ_g d²/P_c)·μ uses when it is the
    cell's mean of P^(−1/2) rather than its centre's value: for P linear across a cell from
    P_a (lower face) to P_b (upper face) that mean is 2/(√P_a + √P_b), so P_c =
    ((√P_a + √P_b)/2)². The faces' P: the means of the cells beside them, on the base
    linearly extrapolated, on the free surface 0 (its normal traction is zero; in 2D p =
    σ'_zz there, neglected). Not extrapolated to the surface: √P is not Lipschitz at 0,
    and an extrapolated P_b ≈ 0 turned the pressure's round-off into a 4e-4 noise of g
    along a uniform layer (measured). On the centres (nx, nz); nz ≥ 2."""
    nx, nz = P.shape
    out = np.empty((nx, nz))
    for i in range(nx):
        for k in range(nz):
            if k == 0:
                Pa = max(1.5 * P[i, 0] - 0.5 * P[i, 1], 0.0)
            else:
                Pa = 0.5 * (P[i, k - 1] + P[i, k])
            if k == nz - 1:
                Pb = 0.0
            else:
                Pb = 0.5 * (P[i, k] + P[i, k + 1])
            m = 0.5 * (math.sqrt(Pa) + math.sqrt(Pb))
            out[i, k] = max(m * m, 1e-12 * P[i, k])
    return out


# ------------------------------------------------------------------ sparse operators


def _sp(rows, cols, vals, shape):
    from scipy.sparse import coo_matrix

    return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=shape).tocsr()


def _operators(nx, nz, dx, dz):
    """The MAC grid's difference operators on flattened (nx, nz) arrays (index i·nz + k).

    Dux, Dwz: ∂u/∂x, ∂w/∂z at the centres; Su, Sw: ∂u/∂z, ∂w/∂x at the corners k =
    0..nz−1 (u = −u_0 mirrored below the base, w = 0 on it); Bx: u-rows ← centres,
    −(c_i − c_{i−1})/dx; Bz: u-rows ← corners, −(n_{k+1} − n_k)/dz (the surface's corner
    is the traction, on the right-hand side); Cx: w-rows ← corners, −(n_{i+1} − n_i)/dx
    (none on the surface row, again the traction); Cz: w-rows ← centres, −(c_k −
    c_{k−1})/dz, and on the surface row (a half cell) +c_{nz−1}/(dz/2)."""
    N = nx * nz
    I, K = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
    I, K = I.ravel(), K.ravel()
    idx = I * nz + K
    ip = ((I + 1) % nx) * nz + K
    im = ((I - 1) % nx) * nz + K
    one = np.ones(N)
    up = K >= 1            # a corner (or a w-face) above the base
    top = K == nz - 1
    ops = {}
    ops["Dux"] = _sp([idx, idx], [ip, idx], [one / dx, -one / dx], (N, N))
    # w unknowns: face k (1..nz) at index i·nz + k − 1; centre (i, k) uses faces k + 1, k
    ops["Dwz"] = _sp([idx, idx[up]], [idx, idx[up] - 1], [one / dz, -one[up] / dz], (N, N))
    ops["Su"] = _sp([idx[up], idx[up], idx[~up]], [idx[up], idx[up] - 1, idx[~up]],
                    [one[up] / dz, -one[up] / dz, 2.0 * one[~up] / dz], (N, N))
    ops["Sw"] = _sp([idx[up], idx[up]], [idx[up] - 1, im[up] - 1],
                    [one[up] / dx, -one[up] / dx], (N, N))
    ops["Bx"] = _sp([idx, idx], [idx, im], [-one / dx, one / dx], (N, N))
    ops["Bz"] = _sp([idx, idx[~top]], [idx, idx[~top] + 1], [one / dz, -one[~top] / dz], (N, N))
    # w-row of face k (index i·nz + k − 1) ← corners (i, k), (i + 1, k), k ≤ nz − 1
    wr = idx[up] - 1
    ops["Cx"] = _sp([wr, wr], [ip[up], idx[up]], [-one[up] / dx, one[up] / dx], (N, N))
    inner = ~top
    ops["Cz"] = _sp([idx[inner], idx[inner], idx[top]], [idx[inner] + 1, idx[inner], idx[top]],
                    [-one[inner] / dz, one[inner] / dz, 2.0 * one[top] / dz], (N, N))
    return ops


def _stokes_matrix(ops, eta_c, eta_n):
    """The saddle-point matrix of −∇·(2ηD) + ∇p = f, ∇·v = 0 in the unknowns (u, w, p)."""
    from scipy.sparse import bmat, diags

    Ec, En = diags(2.0 * eta_c.ravel()), diags(eta_n.ravel())
    Auu = ops["Bx"] @ Ec @ ops["Dux"] + ops["Bz"] @ En @ ops["Su"]
    Auw = ops["Bz"] @ En @ ops["Sw"]
    Awu = ops["Cx"] @ En @ ops["Su"]
    Aww = ops["Cz"] @ Ec @ ops["Dwz"] + ops["Cx"] @ En @ ops["Sw"]
    return bmat([[Auu, Auw, -ops["Bx"]], [Awu, Aww, -ops["Cz"]],
                 [ops["Dux"], ops["Dwz"], None]], format="csc")


def _stokes_rhs(fx, fz, tx, tz, dx, dz):
    """The right-hand side: f_x on the u-faces (+ t_x/dz in the surface's cells), f_z on
    the w-faces (+ on the surface's half cells, 2t_z/dz + ∂t_x/∂x), zero divergence."""
    nx, nz = fx.shape
    bu = fx.copy()
    bu[:, -1] += tx / dz
    bw = fz.copy()
    bw[:, -1] += 2.0 * tz / dz + (np.roll(tx, -1) - tx) / dx
    return np.concatenate([bu.ravel(), bw.ravel(), np.zeros(nx * nz)])


def _backward_error(M, x, b):
    """The componentwise backward error max_i |M·x − b|_i/(|M|·|x| + |b|)_i (Oettli &
    Prager 1964): each equation's residual against the size of its own terms, so that
    the rows of a zone at rest (η up to P/g_min) weigh as the others, and round-off
    stays near machine precision on every grid."""
    r = np.abs(M @ x - b)
    size = abs(M) @ np.abs(x) + np.abs(b)
    return float(np.max(r / np.maximum(size, 1e-300)))


def _solve(M, b):
    """x = M⁻¹b by a sparse LU (SuperLU) and one step of iterative refinement: the base's
    rows at rest (|u| ~ g_min) are otherwise left with a backward error of ~1e-8."""
    from scipy.sparse.linalg import splu

    lu = splu(M)
    x = lu.solve(b)
    return x + lu.solve(b - M @ x)


def _check_grid(Lx, H, nx, nz):
    for name, v in (("Lx", Lx), ("H", H)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ContinuumError(f"{name} must be a finite size > 0 (m), got {v!r}")
    if int(nx) != nx or int(nz) != nz or nx < MIN_CELLS[0] or nz < MIN_CELLS[1]:
        raise ContinuumError(f"the grid must have at least {MIN_CELLS[0]} x {MIN_CELLS[1]} "
                             f"cells (nx x nz), got {nx} x {nz}")


def stokes_solve(eta_c, eta_n, fx, fz, tx, tz, Lx, H):
    """The variable-viscosity Stokes flow −∇·(2η D) + ∇p = f, ∇·v = 0 on the periodic
    (x ∈ [0, Lx)) layer z ∈ [0, H]: no slip at z = 0, the traction (t_x, t_z) = σ·e_z
    given at z = H (zero for a free surface). Returns (u, w, p, residual).

    Shapes (nx, nz): η and p at the centres ((i + ½)dx, (k + ½)dz); ``eta_n`` at the
    corners (i·dx, k·dz), k = 0..nz−1; u and ``fx`` on the x-faces (i·dx, (k + ½)dz); w
    and ``fz`` on the z-faces ((i + ½)dx, (k + 1)dz) (w = 0 on the base is not stored);
    ``tx`` (nx) at the surface's corners i·dx, ``tz`` (nx) at (i + ½)dx. The pressure has
    no free constant: the surface's normal traction fixes it. ``residual`` is the solved
    system's componentwise backward error (:func:`_backward_error`)."""
    eta_c = np.asarray(eta_c, float)
    nx, nz = eta_c.shape
    _check_grid(Lx, H, nx, nz)
    if not (np.all(eta_c > 0) and np.all(np.asarray(eta_n) > 0)):
        raise ContinuumError("the viscosity must be > 0 at every centre and corner")
    dx, dz = Lx / nx, H / nz
    ops = _operators(nx, nz, dx, dz)
    M = _stokes_matrix(ops, eta_c, np.asarray(eta_n, float))
    rhs = _stokes_rhs(np.asarray(fx, float), np.asarray(fz, float), np.asarray(tx, float),
                      np.asarray(tz, float), dx, dz)
    x = _solve(M, rhs)
    res = _backward_error(M, x, rhs)
    N = nx * nz
    return x[:N].reshape(nx, nz), x[N:2 * N].reshape(nx, nz), x[2 * N:].reshape(nx, nz), res


def divergence(u, w, Lx, H):
    """The discrete ∇·v = (u_{i+1} − u_i)/dx + (w_{k+1} − w_k)/dz at the centres (1/s)."""
    nx, nz = u.shape
    dx, dz = Lx / nx, H / nz
    wb = np.concatenate([np.zeros((nx, 1)), w], axis=1)
    return (np.roll(u, -1, axis=0) - u) / dx + (wb[:, 1:] - wb[:, :-1]) / dz


# ------------------------------------------------------------------ the fluidity


def _coefficient(P, rule):
    """The pressure of the g² term's coefficient: P itself ("centre") or the cells' mean
    of P^(−1/2) ("cell_mean", :func:`_coefficient_pressure`)."""
    if rule == "centre":
        return P
    if rule == "cell_mean":
        return _coefficient_pressure(P)
    raise ContinuumError(f"coefficient must be 'centre' or 'cell_mean', got {rule!r}")


def _laplacian(nx, nz, dx, dz, A, d):
    """A²d²·∇² with the fluidity's boundary conditions, as a sparse (N, N) matrix."""
    N = nx * nz
    I, K = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
    I, K = I.ravel(), K.ravel()
    idx = I * nz + K
    ax, az = (A * d / dx) ** 2, (A * d / dz) ** 2
    diag = np.full(N, -2.0 * ax - 2.0 * az)
    diag[K == 0] -= az          # ghost −g_0 below the base
    diag[K == nz - 1] += az     # ghost g_{nz−1} above the surface
    rows = [idx, idx, idx]
    cols = [idx, ((I + 1) % nx) * nz + K, ((I - 1) % nx) * nz + K]
    vals = [diag, np.full(N, ax), np.full(N, ax)]
    dn, upk = K >= 1, K <= nz - 2
    rows += [idx[dn], idx[upk]]
    cols += [idx[dn] - 1, idx[upk] + 1]
    vals += [np.full(dn.sum(), az), np.full(upk.sum(), az)]
    return _sp(rows, cols, vals, (N, N))


def _pseudo_time(g, L, mu, P, src, mu_s, b, d, rho_g, dx, dz, A, gl):
    """Implicit pseudo-time steps toward the steady fluidity, each an M-matrix (so g ≥ 0),
    as :func:`continuum.fluidity.steady_fluidity` does in one column: the growth explicit,
    the decay, the diffusion and the lagged g² term implicit; Δt doubles each step."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    grow = (mu - mu_s).ravel()
    up, down = np.maximum(grow, 0.0), np.minimum(grow, 0.0)
    _, c = _fluidity_reaction(g, mu, P, mu_s, b, d, rho_g)
    c = c.ravel()
    rate = float(np.max(np.abs(grow)) + 4.0 * (A * d) ** 2 * (1 / dx ** 2 + 1 / dz ** 2)) or 1.0
    dt = 1.0 / rate
    x = g.ravel().copy()
    s = src.ravel()
    for _ in range(200):
        m = diags(1.0 / dt - down + c * x) - L
        x_new = spsolve(m.tocsc(), (1.0 / dt + up) * x + s)
        change = float(np.max(np.abs(x_new - x))) / max(float(np.max(np.abs(x_new))), 1e-300)
        x = x_new
        if change < 1e-6 or (not np.any(s) and np.max(x) < 1e-14 * max(float(np.max(gl)), 1e-300)):
            break
        dt = min(2.0 * dt, 1e12 / rate)
    return x.reshape(g.shape)


def steady_fluidity_2d(mu, P, Lx, H, *, mu_s, b, A, d, rho_g, source=None, g0=None,
                       tol=1e-10, max_iter=100, g_ref=None, coefficient="centre"):
    """The steady fluidity (1/s) on the (nx, nz) cell centres of the periodic layer, for the
    stress ratio ``mu`` and pressure ``P`` (Pa·m, > 0) given there:
    A²d²·∇²g + (μ − μ_s)·g − b·√(ρ_g d²/P)·μ·g² (+ source) = 0, g = 0 on the base,
    ∂g/∂z = 0 on the surface. Returns (g, info): info = {iterations, residual, converged,
    flowing}.

    From ``g0`` (default: implicit pseudo-time steps from g_loc, or from 1 where g_loc = 0
    everywhere) damped Newton iterations, each step halved until it keeps g ≥ 0 and lowers
    ‖F‖, to max|F| < tol·scale, scale = max(max|μ − μ_s|·g_ref, max|source|) with g_ref
    the largest g_loc (or ``g_ref``, 1/s).

    ``coefficient``: "centre" takes the g² term's P^(−1/2) at the centres (as fluidity.py
    does), "cell_mean" as each cell's mean (:func:`_coefficient_pressure`), which the
    singular P^(−1/2) under a free surface needs for a faster convergence (see the
    module's "Accuracy under the free surface")."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    mu, P = np.asarray(mu, float), np.asarray(P, float)
    if mu.ndim != 2 or P.shape != mu.shape:
        raise ContinuumError(f"mu and P must be (nx, nz) arrays of one shape, got {mu.shape}, "
                             f"{P.shape}")
    nx, nz = mu.shape
    _check_grid(Lx, H, nx, nz)
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(P)) and np.all(P > 0)):
        raise ContinuumError("mu must be finite and P finite and > 0 on every cell")
    for name, v in (("b", b), ("d", d), ("rho_g", rho_g)):
        if not (math.isfinite(v) and v > 0):
            raise ContinuumError(f"{name} must be > 0, got {v}")
    if not (math.isfinite(A) and A >= 0):
        raise ContinuumError(f"A must be >= 0, got {A}")
    dx, dz = Lx / nx, H / nz
    src = np.zeros_like(mu) if source is None else np.asarray(source, float)
    L = _laplacian(nx, nz, dx, dz, A, d)
    gl = _local_fluidity(mu, P, mu_s, b, d, rho_g)
    Pc = _coefficient(P, coefficient)
    gscale = float(g_ref) if g_ref is not None else max(float(np.max(gl)), 1e-300)
    scale = max(float(np.max(np.abs(mu - mu_s))) * gscale, float(np.max(np.abs(src))), 1e-300)
    it = 0
    if g0 is None:
        g = _pseudo_time(gl.copy() if gl.max() > 0 else np.ones_like(mu), L, mu, Pc, src,
                         mu_s, b, d, rho_g, dx, dz, A, gl)
        it += 1
    else:
        g = np.array(g0, float)

    def F_of(x):
        return _fluidity_residual(x, mu, Pc, src, mu_s, b, A, d, rho_g, dx, dz)

    F = F_of(g)
    r = float(np.max(np.abs(F))) / scale
    converged = r < tol
    for _ in range(max_iter):
        if converged:
            break
        jd, _c = _fluidity_reaction(g, mu, Pc, mu_s, b, d, rho_g)
        step = spsolve((L + diags(jd.ravel())).tocsc(), F.ravel()).reshape(g.shape)
        alpha, norm = 1.0, float(np.linalg.norm(F))
        while True:
            trial = g - alpha * step
            if source is None:
                trial = np.maximum(trial, 0.0)
                if not np.any(trial > 0.0) and np.any(g > 0.0) and alpha > 1e-6:
                    alpha *= 0.5        # a full step can jump to the trivial root g = 0
                    continue
            Ft = F_of(trial)
            if np.linalg.norm(Ft) < norm or alpha < 1e-6:
                break
            alpha *= 0.5
        g, F = trial, Ft
        r = float(np.max(np.abs(F))) / scale
        it += 1
        converged = r < tol
    flowing = bool(np.max(g) > 1e-6 * gscale)
    return g, {"iterations": it, "residual": r, "converged": converged, "flowing": flowing}


# ------------------------------------------------------------------ the coupled solver


@dataclass(frozen=True)
class NGF2DResult:
    """The steady 2D NGF flow. Shapes (nx, nz): ``u`` on the x-faces (m/s), ``w`` on the
    z-faces above the base (m/s), ``p``, ``g`` (1/s), ``mu``, ``gdot`` (1/s), ``eta``
    (Pa·m·s) at the centres; ``x``, ``z`` the centres' coordinates (m)."""
    u: np.ndarray
    w: np.ndarray
    p: np.ndarray
    g: np.ndarray
    mu: np.ndarray
    gdot: np.ndarray
    eta: np.ndarray
    x: np.ndarray
    z: np.ndarray
    dx: float
    dz: float
    residuals: tuple          # the coupled Stokes backward error after each Picard iteration
    iterations: int
    converged: bool
    flowing: bool
    divergence: float         # max|∇·v|·min(dx, dz)/max|v| (relative)
    knobs: dict = field(default_factory=dict)


def _check_law(theta_deg, mu_s, b, A, d, rho_g, gravity):
    if not (math.isfinite(theta_deg) and 0.0 < theta_deg < 90.0):
        raise ContinuumError(f"theta_deg must be in (0, 90) degrees, got {theta_deg}")
    for name, v in (("b", b), ("d", d), ("rho_g", rho_g), ("gravity", gravity)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ContinuumError(f"{name} must be > 0, got {v!r}")
    if not (math.isfinite(A) and A >= 0):
        raise ContinuumError(f"A must be >= 0, got {A}")
    if not (math.isfinite(mu_s) and mu_s >= 0):
        raise ContinuumError(f"mu_s must be >= 0, got {mu_s}")


def _layer(theta_deg, H, Lx, nx, nz, mu_s, b, A, d, rho_g, gravity, g_min_rel,
           extra_force):
    """The checked inputs of a periodic layer and what its solvers share: the grid, the
    operators, the forces and the Stokes right-hand side, the scales and the knobs."""
    _check_law(theta_deg, mu_s, b, A, d, rho_g, gravity)
    _check_grid(Lx, H, nx, nz)
    if not (math.isfinite(g_min_rel) and 0 < g_min_rel < 1):
        raise ContinuumError(f"g_min_rel must be in (0, 1), got {g_min_rel}")
    th = math.radians(theta_deg)
    dx, dz = Lx / nx, H / nz
    P_base = rho_g * gravity * math.cos(th) * H
    g_inertial = math.sqrt(P_base / (rho_g * d * d))
    fx = np.full((nx, nz), rho_g * gravity * math.sin(th))
    fz = np.full((nx, nz), -rho_g * gravity * math.cos(th))
    if extra_force is not None:
        ex, ez = (np.asarray(a, float) for a in extra_force)
        if ex.shape != (nx, nz) or ez.shape != (nx, nz) or not (np.all(np.isfinite(ex))
                                                               and np.all(np.isfinite(ez))):
            raise ContinuumError(f"extra_force must be two finite ({nx}, {nz}) arrays")
        fx, fz = fx + ex, fz + ez
    tx, tz = np.zeros(nx), np.zeros(nx)
    return {"dx": dx, "dz": dz, "P_base": P_base, "g_inertial": g_inertial,
            "g_min": g_min_rel * g_inertial, "p_floor": P_FLOOR_REL * P_base,
            "ops": _operators(nx, nz, dx, dz), "tx": tx,
            "rhs": _stokes_rhs(fx, fz, tx, tz, dx, dz)}


def steady_ngf2d(theta_deg, H, Lx, nx, nz, *, mu_s, b, A, d, rho_g, gravity=9.81,
                 g_min_rel=1e-8, tol=1e-9, max_picard=30, strict=True, extra_force=None,
                 relax=0.5, coefficient="centre"):
    """The steady NGF flow of a periodic layer H (m) deep, Lx (m) long, on an incline of
    ``theta_deg`` (gravity (g sin θ, −g cos θ), m/s²), on nx × nz cells. Returns an
    :class:`NGF2DResult`.

    Picard iterations: the Stokes flow with η = P/max(g, g_min) of the previous iterate
    (a constant η at the first), then the steady fluidity for its μ = |σ'|/P and P = p,
    until the Stokes residual of the new pair (the componentwise backward error of the flow
    in the system M(η) of the new fluidity, :func:`_backward_error`) is below ``tol``.
    g_min = ``g_min_rel``·√(P_base/(ρ_g d²)), P_base = ρ_g·g·cos θ·H. From the second
    iteration on, η is under-relaxed in its logarithm, η ← η_old^(1 − ω)·η_new^ω, ω =
    ``relax`` (½ by default; 1 is plain Picard, which oscillates in a flow that varies
    along x: η = P/g feeds the pressure back into the viscosity). Raises
    :class:`ContinuumError` when the iterations do not converge (``strict=False``
    returns the result with ``converged`` False instead).

    ``extra_force`` (optional): (f_x on the u-faces, f_z on the w-faces), two (nx, nz)
    arrays (N/m², force per area as ρ_g·g) added to gravity, the room for a forcing that
    makes the flow vary along x (a test's, or a scene's). On the fixed domain the flow
    then crosses the flat surface (w(H) ≠ 0): the steady flow of a domain whose surface
    is held flat, not of a free layer. ``coefficient``: as in :func:`steady_fluidity_2d`."""
    lay = _layer(theta_deg, H, Lx, nx, nz, mu_s, b, A, d, rho_g, gravity, g_min_rel,
                 extra_force)
    if not (math.isfinite(relax) and 0 < relax <= 1):
        raise ContinuumError(f"relax must be in (0, 1], got {relax}")
    _coefficient(np.ones((1, 2)), coefficient)          # refuses an unknown rule now
    ops, rhs, tx, dx, dz = lay["ops"], lay["rhs"], lay["tx"], lay["dx"], lay["dz"]
    g_inertial, g_min, p_floor = lay["g_inertial"], lay["g_min"], lay["p_floor"]
    N = nx * nz
    eta0 = lay["P_base"] / g_inertial      # any constant: the first flow only gives μ and P
    eta_c, eta_n = np.full((nx, nz), eta0), np.full((nx, nz), eta0)
    law = dict(mu_s=mu_s, b=b, A=A, d=d, rho_g=rho_g, coefficient=coefficient)
    g, residuals, converged, info = None, [], False, {}
    for it in range(1, max_picard + 1):
        M = _stokes_matrix(ops, eta_c, eta_n)
        x = _solve(M, rhs)
        u, w, p = (x[j * N:(j + 1) * N].reshape(nx, nz) for j in range(3))
        mu, P, gdot = _stress_ratio(u, w, p, eta_c, eta_n, tx, dx, dz, p_floor)
        g, info = steady_fluidity_2d(mu, P, Lx, H, g0=g, g_ref=g_inertial, **law)
        if not info["converged"]:
            g, info = steady_fluidity_2d(mu, P, Lx, H, g_ref=g_inertial, **law)
        new_c, new_n = _viscosities(p, g, g_min, p_floor)
        r = _backward_error(_stokes_matrix(ops, new_c, new_n), x, rhs)
        residuals.append(r)
        if it == 1 or relax == 1.0:
            eta_c, eta_n = new_c, new_n
        else:               # under-relaxed in log η: η ← η_old^(1 − ω)·η_new^ω
            eta_c = eta_c ** (1.0 - relax) * new_c ** relax
            eta_n = eta_n ** (1.0 - relax) * new_n ** relax
        if r < tol and info["converged"]:
            converged = True
            break
    vmax = max(float(np.max(np.abs(u))), float(np.max(np.abs(w))), 1e-300)
    div = float(np.max(np.abs(divergence(u, w, Lx, H)))) * min(dx, dz) / vmax
    if not converged and strict:
        raise ContinuumError(f"the 2D NGF flow did not converge in {max_picard} Picard "
                             f"iterations (Stokes residual {residuals[-1]:.2e} > tol {tol:.0e}, "
                             f"fluidity converged: {info.get('converged')})")
    return NGF2DResult(u=u, w=w, p=p, g=g, mu=mu, gdot=gdot, eta=eta_c,
                       x=(np.arange(nx) + 0.5) * dx, z=(np.arange(nz) + 0.5) * dz, dx=dx, dz=dz,
                       residuals=tuple(residuals), iterations=it, converged=converged,
                       flowing=bool(info["flowing"]), divergence=div,
                       knobs={"g_min": g_min, "p_floor": p_floor, "tol": tol})


# ------------------------------------------------------------------ the transient layer


@dataclass(frozen=True)
class NGF2DState:
    """A state of the transient layer at time ``t`` (s): ``u``, ``w``, ``p``, ``g`` as in
    :class:`NGF2DResult`, and ``h`` (nx) the surface's height function (m) at the
    centres' x."""
    t: float
    u: np.ndarray
    w: np.ndarray
    p: np.ndarray
    g: np.ndarray
    h: np.ndarray


def _fluidity_step(g, mu, P, L, t0, dt, mu_s, b, d, rho_g):
    """One step of t_0·∂g/∂t = A²d²∇²g + (μ − μ_s)·g − c·g²: the growth (μ > μ_s) explicit,
    the decay, the diffusion and the g² term (c·gⁿ·g^{n+1}) implicit,
    (t_0/Δt − L − min(μ − μ_s, 0) + c·gⁿ)·g^{n+1} = (t_0/Δt + max(μ − μ_s, 0))·gⁿ, an
    M-matrix: g stays ≥ 0 for any Δt. Its fixed point is the steady equation."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    grow = (mu - mu_s).ravel()
    _, c = _fluidity_reaction(g, mu, P, mu_s, b, d, rho_g)
    x = g.ravel()
    m = diags(t0 / dt - np.minimum(grow, 0.0) + c.ravel() * x) - L
    return spsolve(m.tocsc(), (t0 / dt + np.maximum(grow, 0.0)) * x).reshape(g.shape)


def transient_ngf2d(theta_deg, H, Lx, nx, nz, *, mu_s, b, A, d, rho_g, t0, dt, t_end,
                    gravity=9.81, g_min_rel=1e-8, g_seed_rel=1e-6, state=None,
                    steady_tol=None, coefficient="centre"):
    """The periodic layer's flow in time, from rest (or from ``state``), to ``t_end`` (s) in
    steps of ``dt`` (s), or until the steady state (the largest change of u or g in a step,
    relative to their maxima, below ``steady_tol``). Returns (state, history): history =
    {"t", "mass" (Σh·dx, m²), "u_max" (m/s), "g_max" (1/s), "change"} per step.

    Each step (backward Euler, the viscous term implicit with the viscosity lagged one
    step): ρ_g(vⁿ⁺¹ − vⁿ)/Δt = ∇·σ(ηⁿ, vⁿ⁺¹) + ρ_g·g, ∇·vⁿ⁺¹ = 0 (the
    advection ρ_g(v·∇)v left out: zero in a layer uniform in x); μ, P of the new flow;
    :func:`_fluidity_step` with t_0 = ``t0`` (s), the fluidity equation's time scale;
    ηⁿ⁺¹ = Pⁿ⁺¹/max(gⁿ⁺¹, g_min); the height function by the flux form of the kinematic
    condition, hⁿ⁺¹_i = hⁿ_i − Δt·(q_{i+1} − q_i)/dx, q_i = Σ_k u_{i,k}·dz, which keeps
    Σh·dx to round-off. The grid does not follow h yet: a surface that leaves z = H by
    more than 1e-9·H is refused. At rest g = 0 is a steady state, so a start from rest
    seeds g = ``g_seed_rel``·√(P_base/(ρ_g d²)) (the fluctuations that start a flow).
    ``coefficient``: as in :func:`steady_fluidity_2d`."""
    from scipy.sparse import diags

    lay = _layer(theta_deg, H, Lx, nx, nz, mu_s, b, A, d, rho_g, gravity, g_min_rel, None)
    _coefficient(np.ones((1, 2)), coefficient)          # refuses an unknown rule now
    for name, v in (("t0", t0), ("dt", dt), ("t_end", t_end)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ContinuumError(f"{name} must be > 0 (s), got {v!r}")
    ops, rhs, tx, dx, dz = lay["ops"], lay["rhs"], lay["tx"], lay["dx"], lay["dz"]
    g_min, p_floor, N = lay["g_min"], lay["p_floor"], nx * nz
    if state is None:
        z = (np.arange(nz) + 0.5) * dz
        p0 = np.tile(rho_g * gravity * math.cos(math.radians(theta_deg)) * (H - z), (nx, 1))
        state = NGF2DState(t=0.0, u=np.zeros((nx, nz)), w=np.zeros((nx, nz)), p=p0,
                           g=np.full((nx, nz), g_seed_rel * lay["g_inertial"]),
                           h=np.full(nx, float(H)))
    L = _laplacian(nx, nz, dx, dz, A, d)
    mass = diags(np.concatenate([np.full(2 * N, rho_g / dt), np.zeros(N)]))
    eta_c, eta_n = _viscosities(state.p, state.g, g_min, p_floor)
    u, w, p, g, h, t = state.u, state.w, state.p, state.g, state.h.copy(), state.t
    hist = {"t": [], "mass": [], "u_max": [], "g_max": [], "change": []}
    while t < t_end * (1 - 1e-12):
        b_t = rhs + np.concatenate([rho_g / dt * u.ravel(), rho_g / dt * w.ravel(), np.zeros(N)])
        x = _solve((_stokes_matrix(ops, eta_c, eta_n) + mass).tocsc(), b_t)
        u_new, w, p = (x[j * N:(j + 1) * N].reshape(nx, nz) for j in range(3))
        mu, P, _ = _stress_ratio(u_new, w, p, eta_c, eta_n, tx, dx, dz, p_floor)
        g_new = _fluidity_step(g, mu, _coefficient(P, coefficient), L, t0, dt, mu_s, b, d,
                               rho_g)
        eta_c, eta_n = _viscosities(p, g_new, g_min, p_floor)
        q = u_new.sum(axis=1) * dz
        h = h - dt * (np.roll(q, -1) - q) / dx
        if np.max(np.abs(h - H)) > 1e-9 * H:
            raise ContinuumError(f"the surface left z = H by {np.max(np.abs(h - H)):.2e} m at "
                                 f"t = {t + dt:.4g} s: this solver's grid does not follow it")
        change = max(float(np.max(np.abs(u_new - u))) / max(float(np.max(np.abs(u_new))), 1e-300),
                     float(np.max(np.abs(g_new - g))) / max(float(np.max(g_new)), 1e-300))
        u, g, t = u_new, g_new, t + dt
        for key, v in (("t", t), ("mass", float(h.sum() * dx)), ("u_max", float(u.max())),
                       ("g_max", float(g.max())), ("change", change)):
            hist[key].append(v)
        if steady_tol is not None and change < steady_tol:
            break
    return NGF2DState(t=t, u=u, w=w, p=p, g=g, h=h), {k: np.array(v) for k, v in hist.items()}
