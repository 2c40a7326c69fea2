"""The 2D NGF layer under a free surface that moves: 0 ≤ z ≤ h(x, t), periodic in x.

**The model** is :mod:`continuum.ngf2d`'s (its docstring derives it): an incompressible
continuum of areal density ρ_g on a rough base (no slip, g = 0) under gravity g·(sin θ,
−cos θ), σ = −p·I + 2η·D, η = P/max(g, g_min), P = max(p, floor), μ = |σ'|/P, and the
steady fluidity A²d²∇²g + (μ − μ_s)·g − b·√(ρ_g d²/P)·μ·g² = 0 (∂g/∂n = 0 on the
surface). Inertia is neglected, as in the steady solver: at each instant the flow is the
quasi-static Stokes–fluidity pair under the current surface (the fluidity's own relaxation
t_0·∂g/∂t is not carried: the pair is re-solved, warm-started, each step), and the
surface moves by the kinematic condition. What is new is the domain: its top is
z = h(x, t), traction-free, σ·n = 0 with n ∝ (−∂h/∂x, 1), and it moves.

**The discretisation chosen: terrain-following finite elements.** The brief's two ways
were a mapping z = h(x, t)·ζ, ζ ∈ [0, 1], or a Cartesian grid cut by the surface. The
mapping keeps the surface sharp and on the grid; written out on ngf2d's MAC grid it turns
each stress into metric-weighted sums (∂/∂x|_z = ∂/∂x|_ζ − ζ·(h_x/h)·∂/∂ζ), whose
staggered averages and the tilted traction on the half cells under ζ = 1 are where such a
discretisation goes wrong. Here the mapping is kept and the MAC grid dropped: the mesh's
vertices sit at (x_i, h_i·ζ_k) (nx columns, nz + 1 levels, each quad split along one
diagonal), and the flow is solved by Galerkin finite elements on that mesh, so that the
mapping enters only through each triangle's geometry, and the traction-free condition is
the weak form's natural boundary condition: nothing is imposed on the surface at all
(e.g. Elman, Silvester & Wathen, *Finite Elements and Fast Iterative Solvers*, OUP 2005,
ch. 3, for the Stokes weak form and its natural outflow condition, and the Taylor–Hood
pair). Velocities are P2 (quadratic on each triangle), the pressure P1 (linear): the
Taylor–Hood pair, inf-sup stable on such meshes (each triangle has a vertex off the
no-slip base). The weak form, for all test velocities v vanishing on the base and test
pressures ψ:

    ∫ 2η·D(u):D(v) − ∫ p·∇·v = ∫ ρ_g·g·v,    −∫ ψ·∇·u = 0,

and for the fluidity (P2, g = 0 on the base, ∂g/∂n = 0 natural on the surface), for all
test φ vanishing on the base: ∫ A²d²·∇g·∇φ − ∫ ((μ − μ_s)·g − b·√(ρ_g d²/P)·μ·g²)·φ =
0, with η, μ and P taken at the quadrature points (the 6-point degree-4 rule of Dunavant,
Int. J. Numer. Meth. Eng. 21, 1129, 1985), μ = η·γ̇/P with γ̇ = 2|D| of the deviatoric
part. The mesh is rebuilt on hⁿ each step (its logical structure is the same, so the
previous step's η and g start the next one's iterations).

**The kinematic condition in flux form.** Integrating ∇·u = 0 over 0 ≤ z ≤ h with
u = 0 on the base and the kinematic condition ∂h/∂t + u·∂h/∂x = w at z = h gives
∂h/∂t + ∂q/∂x = 0, q = ∫₀ʰ u dz. h_i lives at the mesh's vertex columns x_i; the fluxes
q_{i+½} through the verticals x = (i + ½)·dx are integrated exactly: that vertical runs
through the P2 nodes of the horizontal edges' and the diagonals' midpoints, u is
quadratic on each segment between them, and Simpson's rule with the segment's midpoint
value (from its triangle's P2 functions) is exact (:func:`column_flux`). Then
hⁿ⁺¹_i = hⁿ_i − Δt·(q_{i+½} − q_{i−½})/dx (forward Euler): the differences telescope over
the period, so Σh·dx is kept to round-off whatever the flow's error (measured 2–4e-16
relative), and the mesh's area is exactly Σh·dx (the trapezoidal rule of a periodic
piecewise-linear surface).

**The solver** (:func:`flow_under_surface`): Picard iterations between the Stokes flow
for η (one SuperLU factorisation of the saddle system plus one refinement) and the
fluidity for its μ and P (damped Newton, g ≥ 0, leaving an unstable trivial root g = 0
by its growing mode: :func:`_fluidity`), η
updated in log η by Anderson's acceleration (depth 4) of the under-relaxed (ω = ½) step,
to a componentwise backward error of the Stokes system of the new η below 1e-9 (as
:func:`continuum.ngf2d.steady_ngf2d`). Measured: plain Picard (ω = 1) does not converge
in 60 iterations on a flow that varies along x (16 × 8 cells), ω = ½ alone takes 19–23
iterations per step, with Anderson 12–15. The first iterate matters: a constant η (ngf2d's
start) gave a first flow whose surface pressure was negative (−0.03 Pa·m at the surface
vertices, against 0.24 Pa·m of one cell's overburden), μ = τ/P blew up under the surface
and the iterations diverged at 32 × 16; starting from each column's uniform-layer
fluidity (:mod:`continuum.fluidity`) at its local thickness and the overburden's P, the
same flow converges in 21 iterations.

**A layer partly at rest** needs the other iteration (``pseudo_rate`` = t_0/Δτ, e.g.
0.7): pseudo-transient continuation of the fluidity's dynamical form t_0·∂g/∂t = A²d²∇²g
+ (μ − μ_s)·g − c·g·max(g, 0) (:func:`_fluidity_step`: one implicit step per iteration,
Newton on the active set of g ≥ 0), η = P/max(g, g_min) not relaxed, to both systems'
residuals (:func:`_pseudo_time_flow`). Its damping is of g, per unit of the fluidity's own
rates, rather than of log η, and it keeps g ≥ 0 by the complementarity g ≥ 0, R ≥ 0,
g·R = 0 instead of a projected Newton step (the node-wise clipping of :func:`_fluidity`,
whose residual at the nodes held at 0 never vanishes); see "Not done" for the measurements.

**The step's stability limit** (measured, :func:`kinematic_spectrum`,
:func:`stable_dt`). Forward Euler multiplies each Fourier mode of h by 1 + Δt·λ(k), λ the
eigenvalue of the linearised kinematic operator −∂q/∂x of the discrete 2D flow; it is
stable iff |1 + Δt·λ| ≤ 1 for all k, i.e. Δt ≤ min_k 2·(−Re λ)/|λ|². λ is measured from one
extra flow: one column raised by 1e-3·H; the uniform layer is invariant under a shift by
dx, so the flux response's DFT over the bump's is λ at every resolved k (checked against
one flow per mode: same λ to 1e-3). For θ = 21.8°, H = 20 d, Lx = 10 H: −Re λ stays at
20–36 /s across the spectrum (short surface waves are not damped faster, unlike the
long-wave diffusion D·k²), and the limit is set by a mid-spectrum mode's advection:
0.0327, 0.0192, 0.0062 s on 8 × 4, 16 × 8, 32 × 16 cells (falling toward dx², as
2σ/(c·k)² does for advected, weakly damped modes; the CFL time dx/u_surface is 0.043,
0.021, 0.011 s there). The long-wave estimate min(dx²/2D, 2D/c²) from the column's
∂q/∂μ and ∂q/∂h (1.3e-3 s at 16 × 8) is 15 times too strict, because the 2D layer's
short waves decay far more slowly than D·k². Measured in time: from a random 1e-3
perturbation, the worst mode's amplitude per step is 0.839 at 0.8 of the limit (0.839
predicted) and 1.561 at 1.5 of it (1.545 predicted). :func:`evolve_surface` refuses a
step above the limit of the uniform layer as thick as max(h) (checked at the start and
every 10 steps; two extra flows each). A sharper scheme (an upwinded flux or a
third-order Runge–Kutta, whose stability region contains part of the imaginary axis)
would lift the dx² scaling toward the CFL's dx; not done.

**Cost** (time.perf_counter, best of 2, 6 steps at ½ the limit, warm numba/scipy, 2
cores shared with background runs at load 4–5, so ± ~50 %): per step 0.09, 0.38, 1.9–2.8
s on 8 × 4, 16 × 8, 32 × 16 cells (nx·nz cells of the vertex grid), i.e. 2.8, 2.9,
3.6–5.5 ms per cell per step, at 12–15 Picard iterations per step, 0.20–0.46 ms per cell
per iteration (ngf2d's MAC Picard iteration: 0.07–0.15 ms per cell). Of an iteration
(16 × 8, cProfile) about half is the SuperLU factorisation (the saddle matrix of 1168
unknowns fills to 2.4e5 entries: the periodic direction), a fifth the fluidity's Newton
solves, a fifth the assembly (einsum of the element matrices, summed into a CSC pattern
built once per mesh). The limit's measurement costs two flows (0.6–2.9 s).

**Verified** (tests/test_ngf2d_surface.py): the uniform layer's flux is the same in every
column to round-off (h does not move: 1e-13·H), w ≤ 1e-5 of u (7.5e-6, 5.0e-6, 1.5e-6 at
nz = 8, 16, 32: the discretisation's, not zero), its speed converges to the fine cell-mean
column (max errors 8.4e-3, 5.9e-3, 4.2e-3: order 0.5, limited as ngf2d's "centre" rule by
the g² coefficient's P^(−1/2) at the surface and by μ = τ/P there, both → 0) and toward
steady_ngf2d's cell-mean flow (differences 2.8e-2, 1.1e-2, 5.3e-3); Σh·dx kept to 2–4e-16
over a layer varying by ±15 %; a perturbation's eigenvalue converges at order 2.2 (decay
rate 20.49, 21.75, 22.03 /s) and 2.1 (speed 1.696, 1.829, 1.860 m/s), the speed within 3 %
of the long-wave ∂q/∂h = 1.815 m/s, the decay rate 0.38 of the long-wave D·k² = 58 /s
at kH = 0.63 (0.16, 0.38, 0.60, 0.71 at kH = 1.26, 0.63, 0.31, 0.16: approaching it
slowly, roughly as 1 − O(kH), not O((kH)²)), and in time its complex amplitude follows
(1 + Δt·λ)ⁿ to 0.04 % in modulus and 2e-3 rad in phase; a layer below h_stop has
g = 0 and creeps at u ∝ g_min, h moving by 4e-10 m in 5 s (4e-8 of its thickness), 100
times less with g_min 100 times smaller; the stability limit as above, refused above it.

**Not done, and doubtful.**

* A layer partly at rest: converges by the pseudo-transient iteration
  (``pseudo_rate``), not by the Picard–Anderson default. Measured, θ = 20°, 200 d:
  Picard–Anderson on h = 12 d·(1 ± 0.3) at g_min = 1e-2 cycles at a backward error
  1e-6–8e-5 for 80 iterations, and on h = 6 d·(1 ± 0.5) (below) at 1e-4 at 2e-5–1e-3
  after 150 (16 × 8); the pseudo-time iteration converges there (rate 0.7:
  174 iterations, at g_min = 1e-8 148). With the rate adapted to the residual (switched
  evolution relaxation) it drifted to ≈ 0.15 and the coupling oscillated (backward error
  ≈ 1e-2 for 200 iterations); at rate 3.6 it converges, slowly (6e-6 after 300). A
  Newton–Krylov solve of the Picard map's fixed point (scipy ``root``, krylov, on g) did
  not converge (1200 map evaluations). On a layer that is partly at rest, h = 6 d·(1 +
  0.5 cos kx) (3–9 d; h_stop = 6.15 d), rate 0.7: 8 × 4 cells converge at g_min = 1e-4
  and 1e-3 (265, 238 iterations), 16 × 8 at 1e-4 (332), 32 × 16 at 1e-4 (347, 161 s);
  from the column start 16 × 8 fails at g_min = 1e-8 (drifts toward rest, backward error
  0.6 after 600) and 8 × 4 at 1e-6, but continuation in g_min (``start`` = the flow at
  the larger g_min) converges on 16 × 8: 1e-4 → 1e-6 → 1e-8 in 332, 153, 104 iterations
  (on 8 × 4 it does not below 1e-4: dx = 25 d is far coarser than ξ). (These counts with
  each pseudo-time step solved to convergence; with one Newton step, the default, 270,
  238 on 8 × 4 and 258, 154, 103 on 16 × 8.) The likely cause,
  not proven: the Stokes solve's round-off (η contrast P/g_min against the flowing part's)
  reaches the strain rate of the zone at rest, γ̇ ~ g_min·μ, so that μ there is noise.
  Then the flowing part does not depend on g_min (16 × 8: u and g within 1.2e-4 and
  1.6e-4 of their maxima between 1e-4 and 1e-6) and the part at rest creeps ∝ g_min (u
  ratio 105 over the nodes at rest for a factor 100; from 1e-6 to 1e-8 the flowing part
  moves by 9.4e-6, the creep falls 27-fold only: the fluidity's decaying tail, above
  g_min there, then carries it); on the grids 8 × 4, 16 × 8, 32 ×
  16 (g_min 1e-4) the mean flux is 2.633e-4, 2.810e-4, 2.819e-4 m²/s and max u 0.13903,
  0.14661, 0.14661 m/s (the surface's g converges slowly: 25.25, 25.07, 24.74 /s at x =
  0, the surface singularity above). The time stepper :func:`evolve_surface` still uses
  the Picard default.
* The pseudo-time iteration is not robust from the column start on finer grids:
  h = 12 d·(1 ± 0.5), 20°, 32 × 16 at g_min = 1e-6 diverged (backward error 1, max u
  8.9 m/s after 800 iterations at rate 0.7; 3.2 m/s after 500 at rate 2), while 1e-4
  converges (162 iterations, 55 s) and 1e-6 from it (42; u and g within 2.3e-7 and
  3.6e-7 of their maxima of 1e-4's: this bed creeps, g ≫ g_min); the rate (0.7) is
  chosen by hand on 16 × 8 (0.36 with adaptation oscillated, 3.6 was slow), not from a
  stability analysis of the coupling, and there is no acceleration (a few hundred
  iterations).
* Stress ratio against depth on a layer with a creeping bed, h = 12 d·(1 ± 0.5), 20°
  (measured, not a test): where it thickens downstream (x/Lx = 0.72, h = 10.8 d) μ falls
  with depth from 0.352/0.354 (surface quarter; 16 × 8 / 32 × 16) to 0.236/0.237 (base
  quarter), below μ_s = 0.27 over the lower ≈ 5 d; that bed creeps, g = 1–7 /s ≫ g_min
  (so it does not depend on g_min: 16 × 8 the same at 1e-6 and 1e-8), and g falls to the
  base's g = 0 almost linearly: a fit g ∝ sinh(z/ℓ) there gives ℓ = 11.9/9.2 d against
  ξ = A·d/√(μ_s − μ) = 10.5/8.2 d of the zone's mean μ (at x/Lx = 0.78: ℓ = 12.1/9.2 d, ξ
  = 12.0/10.1 d; at 0.66 no curvature resolved), a zone thinner than ξ, so a weak test
  of the decay length. In the layer partly at rest, h = 6 d·(1 ± 0.5), the thin part is
  at rest with μ above μ_s (0.33–0.46 on 32 × 16, g_min 1e-4): arrested by its thickness
  (below h_stop), not by μ < μ_s; g decays into it along x over 6.0 to 1.9 d, following
  ℓ(h) = A·d/√(A²d²π²/(4h²) − (μ − μ_s)) of a column h thick with g = 0 at its base
  (4.9, 3.7, 3.2, 2.5, 2.2 d at h = 4.1, 3.7, 3.4, 3.1, 3.0 d, against 4.4–5.4, 3.4–4.2,
  2.6–3.5, 2.1–2.6, 1.9–2.5 d measured), not ξ (2.9–4.2 d, the wrong trend). The μ at
  rest does depend on g_min (16 × 8 at 1e-8: 0.57–2.2 in the thinnest columns): the
  stress of a zone at rest is set by the regularisation.
* Stress ratio against depth (the stretch question), measured on the layer that does
  converge, h = 12 d·(1 + 0.1 cos kx), θ = 20°, 200 d, flowing over its whole depth (g
  = 25–44 /s: no bed at rest), on 32 × 16 cells (16 × 8 within 0.003): where the layer
  thickens downstream (h_x = +0.037, long-wave μ = tan θ − h_x = 0.327) μ is 0.357, 0.348,
  0.343, 0.339 at depths 0.22, 0.47, 0.72, 0.97 of h: it falls with depth, by 0.018; at
  the thickest column (0.382 → 0.362) too; where it thins (h_x = −0.037, long-wave 0.401)
  it rises, 0.381 → 0.389, and at the thinnest column 0.351 → 0.367. The uniform layer's
  μ stays within 0.398–0.401 on the same grid, so these ±0.02 are the flow's, not the
  discretisation's. Not a test.
* The order 0.5 of the uniform layer's max-norm error under the surface (as ngf2d's
  "centre"); the cell-mean remedy has no direct analogue at the quadrature points yet.
* The fluidity's time relaxation t_0·∂g/∂t and the inertia are not carried (quasi-static).
* Forward Euler for h, with its dx²-like limit; the limit is that of the uniform layer as
  thick as max(h), not of the actual non-uniform layer (whose spectrum is not measured).
* Only a surface that is a graph over x, periodic; no walls, no inflow, no drum.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from continuum.errors import ContinuumError
from continuum.ngf2d import MIN_CELLS, P_FLOOR_REL, _check_law

#: the safety factor on the explicit kinematic step's limit (refused above it)
DT_SAFETY = 1.0

# the 6-point degree-4 rule on the reference triangle (Dunavant 1985), barycentrics, weights
_A, _B = 0.445948490915965, 0.091576213509771
_WA, _WB = 0.223381589678011, 0.109951743655322
_QL = np.array([[_A, _A, 1 - 2 * _A], [_A, 1 - 2 * _A, _A], [1 - 2 * _A, _A, _A],
                [_B, _B, 1 - 2 * _B], [_B, 1 - 2 * _B, _B], [1 - 2 * _B, _B, _B]])
_QW = np.array([_WA, _WA, _WA, _WB, _WB, _WB])


def _p2_values(lam):
    """The six P2 basis functions (vertices 0, 1, 2, edges 01, 12, 20) at barycentrics
    lam (..., 3)."""
    l0, l1, l2 = lam[..., 0], lam[..., 1], lam[..., 2]
    return np.stack([l0 * (2 * l0 - 1), l1 * (2 * l1 - 1), l2 * (2 * l2 - 1),
                     4 * l0 * l1, 4 * l1 * l2, 4 * l2 * l0], axis=-1)


_PHI = _p2_values(_QL)                    # (nq, 6)


@dataclass(frozen=True)
class SurfaceMesh:
    """The terrain-following P2 mesh of the layer 0 ≤ z ≤ h(x): nx columns of vertices at
    x_i = i·dx (h_i there), nz + 1 levels ζ_k = k/nz, vertex (i, k) at (x_i, h_i·ζ_k); each
    quad split along its (i, k)–(i + 1, k + 1) diagonal. P2 nodes on the logical
    (2nx, 2nz + 1) grid (index a·(2nz + 1) + c), vertices (P1 pressure) on (nx, nz + 1).
    ``tri`` (ne, 6) P2 nodes, ``tri_v`` (ne, 3) vertices, ``area`` (ne), ``grad_l``
    (ne, 3, 2) the barycentrics' gradients, ``xq``/``zq`` (ne, nq) the quadrature points,
    ``wq`` (ne, nq) their weights (area included)."""
    nx: int
    nz: int
    dx: float
    h: np.ndarray
    xn: np.ndarray
    zn: np.ndarray
    tri: np.ndarray
    tri_v: np.ndarray
    area: np.ndarray
    grad_l: np.ndarray
    wq: np.ndarray
    zq: np.ndarray
    base: np.ndarray          # the P2 nodes on z = 0


def build_mesh(h, Lx, nz):
    """The :class:`SurfaceMesh` of the height function ``h`` (nx,) (m) on x_i = i·Lx/nx."""
    h = np.asarray(h, float)
    nx = h.size
    if nx < MIN_CELLS[0] or nz < 2 or int(nz) != nz:
        raise ContinuumError(f"the mesh needs at least {MIN_CELLS[0]} columns and 2 levels, "
                             f"got {nx} x {nz}")
    if not (np.all(np.isfinite(h)) and np.all(h > 0)):
        raise ContinuumError("the layer's thickness h must be finite and > 0 everywhere")
    dx, na, nc = Lx / nx, 2 * nx, 2 * nz + 1
    zeta = np.arange(nz + 1) / nz
    hp = np.roll(h, -1)
    zn = np.empty((na, nc))
    zn[0::2, 0::2] = h[:, None] * zeta                                  # vertices
    zn[1::2, 0::2] = 0.5 * (h + hp)[:, None] * zeta                     # horizontal edges
    zn[0::2, 1::2] = h[:, None] * 0.5 * (zeta[:-1] + zeta[1:])          # vertical edges
    zn[1::2, 1::2] = 0.5 * (h[:, None] * zeta[:-1] + hp[:, None] * zeta[1:])   # diagonals
    xn = np.repeat(np.arange(na) * 0.5 * dx, nc).reshape(na, nc)
    node = lambda a, c: (a % na) * nc + c                               # noqa: E731
    vert = lambda i, k: (i % nx) * (nz + 1) + k                         # noqa: E731
    I, K = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
    I, K = I.ravel(), K.ravel()
    a, c = 2 * I, 2 * K
    t1 = np.stack([node(a, c), node(a + 2, c), node(a + 2, c + 2), node(a + 1, c),
                   node(a + 2, c + 1), node(a + 1, c + 1)], axis=1)
    t2 = np.stack([node(a, c), node(a + 2, c + 2), node(a, c + 2), node(a + 1, c + 1),
                   node(a + 1, c + 2), node(a, c + 1)], axis=1)
    v1 = np.stack([vert(I, K), vert(I + 1, K), vert(I + 1, K + 1)], axis=1)
    v2 = np.stack([vert(I, K), vert(I + 1, K + 1), vert(I, K + 1)], axis=1)
    tri, tri_v = np.concatenate([t1, t2]), np.concatenate([v1, v2])
    # the vertices' coordinates, unwrapped across the periodic seam
    X = np.stack([I * dx, (I + 1) * dx, (I + 1) * dx], axis=1)
    X = np.concatenate([X, np.stack([I * dx, (I + 1) * dx, I * dx], axis=1)])
    Z = zn.ravel()[tri[:, :3]]
    det = (X[:, 1] - X[:, 0]) * (Z[:, 2] - Z[:, 0]) - (X[:, 2] - X[:, 0]) * (Z[:, 1] - Z[:, 0])
    if np.any(det <= 0):
        raise ContinuumError("the mesh of this height function has inverted cells")
    area = 0.5 * det
    # ∇λ_j = (z_{j+1} − z_{j+2}, x_{j+2} − x_{j+1})/(2·area)
    gl = np.empty((tri.shape[0], 3, 2))
    for j in range(3):
        j1, j2 = (j + 1) % 3, (j + 2) % 3
        gl[:, j, 0] = (Z[:, j1] - Z[:, j2]) / det
        gl[:, j, 1] = (X[:, j2] - X[:, j1]) / det
    wq = area[:, None] * _QW[None, :]
    zq = Z @ _QL.T
    base = np.array([node(aa, 0) for aa in range(na)])
    return SurfaceMesh(nx=nx, nz=nz, dx=dx, h=h.copy(), xn=xn.ravel(), zn=zn.ravel(), tri=tri,
                       tri_v=tri_v, area=area, grad_l=gl, wq=wq, zq=zq, base=base)


def _p2_grads(m):
    """∇φ of the six P2 functions at the quadrature points: (ne, nq, 6, 2)."""
    gl = m.grad_l[:, None, :, :]                        # (ne, 1, 3, 2)
    lam = _QL[None, :, :, None]                         # (1, nq, 3, 1)
    g = np.empty((m.tri.shape[0], _QL.shape[0], 6, 2))
    for j in range(3):
        g[:, :, j] = (4 * lam[:, :, j] - 1) * gl[:, :, j]
    for e, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
        g[:, :, 3 + e] = 4 * (lam[:, :, i] * gl[:, :, j] + lam[:, :, j] * gl[:, :, i])
    return g


def _sparse(m, rows_idx, cols_idx, local, shape):
    """Assemble the element matrices local (ne, r, s) at (rows_idx (ne, r), cols_idx (ne, s))."""
    from scipy.sparse import coo_matrix

    r = np.broadcast_to(rows_idx[:, :, None], local.shape).ravel()
    c = np.broadcast_to(cols_idx[:, None, :], local.shape).ravel()
    return coo_matrix((local.ravel(), (r, c)), shape=shape).tocsr()


class _Pattern:
    """A sparse matrix's pattern, assembled once: entries (rows, cols) of the element
    matrices, those outside the kept unknowns dropped, summed into CSC order by one
    bincount (scipy's COO→CSC conversion each Picard iteration cost as much as the LU)."""

    def __init__(self, rows, cols, n, keep):
        from scipy.sparse import csc_matrix

        new = np.full(n, -1)
        new[keep] = np.arange(keep.size)
        r, c = new[rows], new[cols]
        self.mask = (r >= 0) & (c >= 0)
        m = keep.size
        key = c[self.mask].astype(np.int64) * m + r[self.mask]
        uniq, self.inv = np.unique(key, return_inverse=True)
        self.nnz, self.m = uniq.size, m
        self.indices = (uniq % m).astype(np.int32)
        self.indptr = np.searchsorted(uniq // m, np.arange(m + 1)).astype(np.int32)
        self._csc = csc_matrix

    def matrix(self, vals):
        data = np.bincount(self.inv, vals[self.mask], self.nnz)
        return self._csc((data, self.indices, self.indptr), shape=(self.m, self.m))


class _Fields:
    """The quadrature-point operators of one mesh: P2 gradients and values, P1 values."""

    def __init__(self, m):
        self.m = m
        self.G = _p2_grads(m)                           # (ne, nq, 6, 2)
        self.nn = m.xn.size
        self.nv = m.nx * (m.nz + 1)
        nn, nv, T, V = self.nn, self.nv, m.tri, m.tri_v
        keep = np.ones(2 * nn + nv, bool)
        keep[m.base] = False
        keep[nn + m.base] = False
        self.free = np.flatnonzero(keep)
        def rr(a, b):
            return np.broadcast_to(a[:, :, None], a.shape + b.shape[1:])

        def cc(a, b):
            return np.broadcast_to(b[:, None, :], a.shape + b.shape[1:])

        blocks = [(T, T), (T, nn + T), (nn + T, T), (nn + T, nn + T), (2 * nn + V, T),
                  (2 * nn + V, nn + T), (T, 2 * nn + V), (nn + T, 2 * nn + V)]
        rows = np.concatenate([rr(a, b).ravel() for a, b in blocks])
        cols = np.concatenate([cc(a, b).ravel() for a, b in blocks])
        self.stokes_pattern = _Pattern(rows, cols, 2 * nn + nv, self.free)
        self.gfree = np.setdiff1d(np.arange(nn), m.base)
        self.scalar_pattern = _Pattern(rr(T, T).ravel(), cc(T, T).ravel(), nn, self.gfree)

    def at_q(self, f):
        """A P2 nodal field at the quadrature points (ne, nq)."""
        return f[self.m.tri] @ _PHI.T

    def grad_q(self, f):
        """∇ of a P2 nodal field at the quadrature points (ne, nq, 2)."""
        return np.einsum("eqjd,ej->eqd", self.G, f[self.m.tri])

    def p_q(self, p):
        """A P1 (vertex) field at the quadrature points (ne, nq)."""
        return p[self.m.tri_v] @ _QL.T


def _stokes(F, eta_q, fx, fz):
    """The Taylor–Hood (P2 velocity, P1 pressure) system of −∇·(2ηD) + ∇p = f, ∇·v = 0,
    no slip on the base, traction-free on the surface (the weak form's natural condition).
    Unknowns (u on the P2 nodes, w on the P2 nodes, p on the vertices), the base's nodes
    removed. Returns (matrix, rhs, free)."""
    m, G, W = F.m, F.G, F.m.wq
    ew = (eta_q * W)[:, :, None, None]
    gx, gz = G[..., 0], G[..., 1]
    Axx = np.einsum("eqab->eab", ew * (2 * gx[..., :, None] * gx[..., None, :]
                                       + gz[..., :, None] * gz[..., None, :]))
    Azz = np.einsum("eqab->eab", ew * (2 * gz[..., :, None] * gz[..., None, :]
                                       + gx[..., :, None] * gx[..., None, :]))
    Axz = np.einsum("eqab->eab", ew * (gz[..., :, None] * gx[..., None, :]))
    lam = _QL[None, :, :, None] * W[:, :, None, None]            # (ne, nq, 3, 1)
    Bx = -np.einsum("eqvk,eqa->eva", lam, gx)                    # (ne, 3, 6)
    Bz = -np.einsum("eqvk,eqa->eva", lam, gz)
    nn, nv = F.nn, F.nv
    tr = lambda a: a.transpose(0, 2, 1)                          # noqa: E731
    vals = np.concatenate([a.ravel() for a in (Axx, Axz, tr(Axz), Azz, Bx, Bz, tr(Bx),
                                               tr(Bz))])
    M = F.stokes_pattern.matrix(vals)
    load = (W[:, :, None] * _PHI[None]).sum(axis=1)              # ∫φ_a per element (ne, 6)
    bx = np.bincount(m.tri.ravel(), (fx * load).ravel(), nn)
    bz = np.bincount(m.tri.ravel(), (fz * load).ravel(), nn)
    rhs = np.concatenate([bx, bz, np.zeros(nv)])
    return M, rhs[F.free], F.free


def _solve_stokes(F, eta_q, fx, fz):
    from scipy.sparse.linalg import splu

    M, rhs, free = _stokes(F, eta_q, fx, fz)
    lu = splu(M)
    y = lu.solve(rhs)
    y = y + lu.solve(rhs - M @ y)
    x = np.zeros(2 * F.nn + F.nv)
    x[free] = y
    return x[:F.nn], x[F.nn:2 * F.nn], x[2 * F.nn:]


def _stress_ratio_q(F, u, w, p, eta_q, p_floor):
    """μ = |σ'|/P, P = max(p, floor), γ̇ = 2|D| at the quadrature points; |T| = √(½T:T)
    of the deviatoric part (the weak divergence is not zero pointwise)."""
    gu, gw = F.grad_q(u), F.grad_q(w)
    dxx, dzz, dxz = gu[..., 0], gw[..., 1], 0.5 * (gu[..., 1] + gw[..., 0])
    gdot = 2.0 * np.sqrt((0.5 * (dxx - dzz)) ** 2 + dxz ** 2)
    P = np.maximum(F.p_q(p), p_floor)
    return eta_q * gdot / P, P, gdot


def _fluidity_forms(F, mu, P, law):
    """The Galerkin fluidity's pieces for μ, P at the quadrature points: the residual
    R(g) (all P2 nodes) of A²d²∇²g + (μ − μ_s)·g − c·g·max(g, 0), c = b·√(ρ_g d²/P)·μ,
    its Jacobian on the free nodes (CSC), the free nodes' mass and stiffness matrices, and
    μ − μ_s, c, the weighted test functions (ne, nq, 6)."""
    m, G, W = F.m, F.G, F.m.wq
    A2 = (law["A"] * law["d"]) ** 2
    c = law["b"] * np.sqrt(law["rho_g"] * law["d"] ** 2 / P) * mu
    grow = mu - law["mu_s"]
    Kloc = A2 * np.einsum("eq,eqad,eqbd->eab", W, G, G)
    K = _sparse(m, m.tri, m.tri, Kloc, (F.nn, F.nn))
    Kf = F.scalar_pattern.matrix(Kloc.ravel())
    phiw = W[:, :, None] * _PHI[None]                              # (ne, nq, 6)
    phi = np.broadcast_to(_PHI, phiw.shape)
    Mf = F.scalar_pattern.matrix(np.einsum("eqa,eqb->eab", phiw, phi).ravel())

    def resid(gg):
        gq = F.at_q(gg)
        return K @ gg - np.bincount(m.tri.ravel(), np.einsum(
            "eqa,eq->ea", phiw, grow * gq - c * gq * np.maximum(gq, 0.0)).ravel(), F.nn)

    def jac(gg):
        Jloc = np.einsum("eqa,eqb,eq->eab", phiw, phi,
                         -(grow - 2 * c * np.maximum(F.at_q(gg), 0.0)))
        return Kf + F.scalar_pattern.matrix(Jloc.ravel())

    return resid, jac, Mf, Kf, grow, c, phiw


def _fluidity(F, g, mu, P, law, tol=1e-10, max_iter=60):
    """The steady fluidity on the P2 nodes: the Galerkin form of A²d²∇²g + (μ − μ_s)·g −
    b·√(ρ_g d²/P)·μ·g² = 0 (g = 0 on the base, ∂g/∂n = 0 on the surface: natural), μ and P
    given at the quadrature points; damped Newton from ``g`` (refusing a step onto the
    trivial root g = 0 while g > 0), the nodal values kept ≥ 0, and the g² term taken as
    g·max(g, 0) at the quadrature points (the same for g ≥ 0; the P2 interpolant may dip
    below 0 between nodes): the equation then has no negative root (measured: with g²
    Newton fell into the spurious root (μ − μ_s)/c < 0 of a zone below μ_s at every
    Picard iteration of a layer whose surface slope takes μ below μ_s; with g·|g| into
    the mirror image −g of the flowing root). When it lands on g = 0 and that root is
    unstable (the largest eigenvalue of ∫(μ − μ_s)·φφ' − A²d²∇φ·∇φ' against the mass
    matrix > 0), it restarts from that eigenmode at g_loc's size with a decaying mass
    shift. Returns (g, converged)."""
    from scipy.sparse.linalg import spsolve

    m = F.m
    resid, jac, Mf, Kf, grow, c, phiw = _fluidity_forms(F, mu, P, law)
    free = F.gfree
    scale = float(np.max(np.abs(grow))) * max(float(np.max(g)), 1.0) * float(np.mean(m.area))

    def newton(g, shift=0.0):
        g = g.copy()
        g[m.base] = 0.0
        r = resid(g)
        for _ in range(max_iter):
            if np.max(np.abs(r[free])) < tol * scale:
                return g, True
            step = spsolve(jac(g) + shift * Mf if shift else jac(g), r[free])
            alpha, norm = 1.0, np.linalg.norm(r[free])
            while True:
                trial = g.copy()
                trial[free] = np.maximum(trial[free] - alpha * step, 0.0)
                if np.max(g) > 0 and np.max(trial) <= 1e-12 * np.max(g) and alpha > 1e-6:
                    alpha *= 0.5
                    continue
                rt = resid(trial)
                if np.linalg.norm(rt[free]) < norm or alpha < 1e-6:
                    break
                alpha *= 0.5
            g, r = trial, rt
            shift *= 0.5
        return g, bool(np.max(np.abs(r[free])) < tol * scale)

    g, ok = newton(g)
    g_loc = np.sqrt(P / (law["rho_g"] * law["d"] ** 2)) * np.maximum(grow, 0) / (law["b"] * mu)
    if np.max(np.abs(g)) <= 1e-6 * max(float(np.max(g_loc)), 1e-300):
        # at the trivial root: is it unstable (a mode of A²d²∇² + (μ − μ_s) that grows)?
        from scipy.sparse.linalg import eigsh

        Gloc = np.einsum("eqa,eqb,eq->eab", phiw, np.broadcast_to(_PHI, phiw.shape), grow)
        L = F.scalar_pattern.matrix(Gloc.ravel()) - Kf
        sigma = float(np.max(grow)) + 1e-3
        lam, v = eigsh(L, k=1, M=Mf, sigma=sigma, which="LM")
        if lam[0] > 0:
            # yes: start from that mode, at g_loc's size, with a shift that decays
            v = np.abs(v[:, 0])
            g = np.zeros(F.nn)
            g[free] = v / v.max() * float(np.max(g_loc))
            g, ok = newton(g, shift=4 * float(np.max(np.abs(grow))))
    return g, ok


def _fluidity_step(F, g, mu, P, law, rate, tol=1e-12, max_iter=1):
    """One implicit (backward Euler) pseudo-time step of the fluidity's dynamical form
    t_0·∂g/∂t = A²d²∇²g + (μ − μ_s)·g − c·g·max(g, 0) with t_0/Δτ = ``rate``
    (dimensionless, against μ − μ_s): the Galerkin rate·M·(g¹ − g⁰) + R(g¹) = 0 for μ, P
    given at the quadrature points, by damped Newton (its Jacobian that of R plus rate·M,
    better conditioned than R's), the nodal values kept ≥ 0: a node at 0 whose residual
    would push it below 0 is held there (removed from the Newton system: an active-set
    Newton method for the complementarity problem g ≥ 0, R ≥ 0, g·R = 0), ``max_iter``
    Newton iterations: one by default, the inexact step of pseudo-transient continuation
    (Kelley & Keyes, SIAM J. Numer. Anal. 35, 508, 1998), its fixed point the same
    (measured, 16 × 8 at g_min 1e-4: 258 coupled iterations and 7.3 s with one, 332 and
    22 s with up to 30, the two states equal to 3e-11 of max u). As rate → 0 it is the
    steady solve;
    a finite rate damps the update of g, which is what the coupled iteration needs
    (:func:`flow_under_surface`, ``pseudo_rate``). Returns (g¹, the steady residual R(g¹)
    on all nodes, the residual's scale max|μ − μ_s|·max(max g, 1)·mean area)."""
    from scipy.sparse.linalg import spsolve

    resid, jac, Mf, _, grow, _, _ = _fluidity_forms(F, mu, P, law)
    free = F.gfree
    g0 = g.copy()
    g0[F.m.base] = 0.0
    g1 = g0.copy()

    def full(gg):
        return resid(gg)[free] + rate * (Mf @ (gg[free] - g0[free]))

    def merit(gg, rr):
        # the residual of the complementarity problem g ≥ 0, r ≥ 0, g·r = 0
        return np.linalg.norm(np.where(gg[free] > 0, rr, np.minimum(rr, 0.0)))

    r = full(g1)
    for _ in range(max_iter):
        # active set: nodes held at 0 whose residual pushes them below 0; Newton on the rest
        act = (g1[free] <= 0) & (r > 0)
        ina = np.flatnonzero(~act)
        J = (jac(g1) + rate * Mf).tocsc()
        dg = np.zeros(free.size)
        dg[ina] = spsolve(J[ina][:, ina].tocsc(), r[ina])
        alpha, norm = 1.0, merit(g1, r)
        while True:
            trial = g1.copy()
            trial[free] = np.maximum(trial[free] - alpha * dg, 0.0)
            rt = full(trial)
            if merit(trial, rt) < norm or alpha < 1e-4:
                break
            alpha *= 0.5
        g1, r = trial, rt
        if np.max(np.abs(alpha * dg)) <= tol * max(float(np.max(g1)), 1e-300):
            break
    scale = float(np.max(np.abs(grow))) * max(float(np.max(g1)), 1.0) * float(np.mean(F.m.area))
    return g1, resid(g1), scale


def _fluidity_residual(F, g, R, scale):
    """The steady fluidity's residual, relative to ``scale``, of the non-negative nodal g:
    |R| where g > 0, and R's negative part where g = 0 (the complementarity of g ≥ 0: a
    node held at 0 may have R ≥ 0)."""
    fr = F.gfree
    r = np.where(g[fr] > 0, np.abs(R[fr]), np.maximum(-R[fr], 0.0))
    return float(np.max(r)) / scale


# ------------------------------------------------------------------ the flow under h


@dataclass(frozen=True)
class SurfaceFlow:
    """The quasi-static NGF flow under one height function: ``u``, ``w`` (m/s) and ``g``
    (1/s) on the P2 nodes, ``p`` (Pa·m) on the vertices, ``mu``, ``P``, ``eta`` at the
    quadrature points (ne, nq), ``q`` (nx) the flux ∫₀ʰ u dz (m²/s) through the columns
    x_{i+½}, and the Picard record."""
    mesh: SurfaceMesh
    u: np.ndarray
    w: np.ndarray
    p: np.ndarray
    g: np.ndarray
    mu: np.ndarray
    P: np.ndarray
    eta: np.ndarray
    q: np.ndarray
    residuals: tuple
    converged: bool
    fluidity_residuals: tuple = ()


def _law_scales(theta_deg, h, law, gravity, g_min_rel):
    th = math.radians(theta_deg)
    P_base = law["rho_g"] * gravity * math.cos(th) * float(np.max(h))
    g_in = math.sqrt(P_base / (law["rho_g"] * law["d"] ** 2))
    return th, P_base, g_in, g_min_rel * g_in, P_FLOOR_REL * P_base


def _backward_error(M, y, b):
    r = np.abs(M @ y - b)
    return float(np.max(r / np.maximum(abs(M) @ np.abs(y) + np.abs(b), 1e-300)))


def column_flux(F, u):
    """q_{i+½} = ∫₀ʰ u dz along the vertical x = (i + ½)·dx, which runs through the P2
    nodes of the logical column a = 2i + 1 (the midpoints of the horizontal edges and of
    the diagonals): u is quadratic on each of its segments, so Simpson's rule with the
    segment's midpoint value (from the element's P2 functions) is exact. (nx,) m²/s."""
    m = F.m
    nx, nz, nc = m.nx, m.nz, 2 * m.nz + 1
    ne1 = nx * nz                     # the first nx·nz elements are the lower triangles
    # lower triangle of quad (i, k): from m01 (λ = ½,½,0) to m20 (½,0,½), midpoint (½,¼,¼)
    # upper triangle: from m01 (½,½,0) to m12 (0,½,½), midpoint (¼,½,¼)
    mid_lo = _p2_values(np.array([0.5, 0.25, 0.25]))
    mid_up = _p2_values(np.array([0.25, 0.5, 0.25]))
    um_lo = u[m.tri[:ne1]] @ mid_lo
    um_up = u[m.tri[ne1:]] @ mid_up
    a = 2 * np.arange(nx) + 1
    col = a[:, None] * nc + np.arange(nc)[None, :]             # (nx, 2nz + 1)
    uc, zc = u[col], m.zn[col]
    q = np.zeros(nx)
    um_lo, um_up = um_lo.reshape(nx, nz), um_up.reshape(nx, nz)
    for k in range(nz):
        lo, md, hi = 2 * k, 2 * k + 1, 2 * k + 2
        q += (zc[:, md] - zc[:, lo]) / 6 * (uc[:, lo] + 4 * um_lo[:, k] + uc[:, md])
        q += (zc[:, hi] - zc[:, md]) / 6 * (uc[:, md] + 4 * um_up[:, k] + uc[:, hi])
    return q


def _anderson(X, R, x, r, relax, depth):
    """One step of Anderson's acceleration (Walker & Ni, SIAM J. Numer. Anal. 49, 1715,
    2011) of the fixed point x ← x + relax·r (r = G(x) − x, here in log η): the update
    mixes the last ``depth`` iterates so that their residuals' combination is least in
    the 2-norm; ``depth`` = 0 is the under-relaxed Picard step. Returns exp(x_new)."""
    X.append(x.ravel())
    R.append(r.ravel())
    del X[:-depth - 1], R[:-depth - 1]
    xn = x.ravel() + relax * r.ravel()
    if len(X) > 1:
        dX = np.stack([X[j + 1] - X[j] for j in range(len(X) - 1)], axis=1)
        dR = np.stack([R[j + 1] - R[j] for j in range(len(R) - 1)], axis=1)
        gamma = np.linalg.lstsq(dR, R[-1], rcond=None)[0]
        xn = xn - (dX + relax * dR) @ gamma
    return np.exp(xn).reshape(x.shape)


def _column_start(m, F, th, law, gravity, g_min, p_floor):
    """The first iterate: each P2 node column's fluidity is :mod:`continuum.fluidity`'s
    uniform column of the local thickness at μ = tan θ (interpolated in ζ), η =
    P_lith/max(g, g_min) with the overburden P_lith = ρ_g·g·cos θ·(h − z). (A constant η
    made the first Stokes flow's surface pressure negative, and μ = τ/P blow up there.)"""
    from continuum.fluidity import steady_fluidity

    nc = 2 * m.nz + 1
    zn = m.zn.reshape(2 * m.nx, nc)
    cz = law["rho_g"] * gravity * math.cos(th)
    t = math.tan(th)
    g = np.zeros_like(zn)
    ncol = 64
    zeta_c = (np.arange(ncol) + 0.5) / ncol
    for a in range(zn.shape[0]):
        hh = zn[a, -1]
        gc, _ = steady_fluidity(np.full(ncol, t), cz * hh * (1 - zeta_c), hh, **law)
        g[a] = np.interp(zn[a] / hh, np.concatenate([[0.0], zeta_c, [1.0]]),
                         np.concatenate([[0.0], gc, [gc[-1]]]))
    g = g.ravel()
    Pq = np.maximum(cz * (F.at_q(np.repeat(zn[:, -1], nc)) - m.zq), p_floor)
    return g, Pq / np.maximum(F.at_q(g), g_min)


def _pseudo_time_flow(F, g, eta, law, fx, fz, g_min, p_floor, rate, tol, max_iter, strict):
    """The coupled iteration by pseudo-transient continuation of the fluidity: each
    iteration the Stokes flow for η, its μ and P, one implicit pseudo-time step of the
    fluidity (:func:`_fluidity_step`, t_0/Δτ = ``rate``), then η = P/max(g, g_min), not
    relaxed. Converged when the Stokes system of the new η has a componentwise backward
    error below ``tol`` and the steady fluidity's residual (:func:`_fluidity_residual`)
    is below 10·``tol``: the state then solves both discrete systems."""
    residuals, f_res, converged = [], [], False
    for _ in range(max_iter):
        u, w, p = _solve_stokes(F, eta, fx, fz)
        mu, P, _ = _stress_ratio_q(F, u, w, p, eta, p_floor)
        g, Rg, scale = _fluidity_step(F, g, mu, P, law, rate)
        new = P / np.maximum(F.at_q(g), g_min)
        M, rhs, free = _stokes(F, new, fx, fz)
        residuals.append(_backward_error(M, np.concatenate([u, w, p])[free], rhs))
        f_res.append(_fluidity_residual(F, g, Rg, scale))
        eta = new
        if residuals[-1] < tol and f_res[-1] < 10 * tol:
            converged = True
            break
        if not (np.isfinite(residuals[-1]) and np.isfinite(f_res[-1])):
            break
    if strict and not converged:
        raise ContinuumError(f"the flow under the surface did not converge in {max_iter} "
                             f"pseudo-time iterations (Stokes residual {residuals[-1]:.2e}, "
                             f"fluidity residual {f_res[-1]:.2e})")
    return SurfaceFlow(mesh=F.m, u=u, w=w, p=p, g=g, mu=mu, P=P, eta=eta, q=column_flux(F, u),
                       residuals=tuple(residuals), converged=converged,
                       fluidity_residuals=tuple(f_res))


def flow_under_surface(theta_deg, h, Lx, nz, *, mu_s, b, A, d, rho_g, gravity=9.81,
                       g_min_rel=1e-8, tol=1e-9, max_picard=60, relax=0.5, start=None,
                       strict=True, anderson=4, pseudo_rate=None):
    """The quasi-static NGF flow of the layer 0 ≤ z ≤ h(x) (h (nx,) at x_i = i·Lx/nx, m)
    on an incline θ, nz levels: Picard iterations between the Stokes flow for η =
    P/max(g, g_min) (the previous iterate's; a constant at the first) and the fluidity for
    its μ and P, η under-relaxed in log η with ω = ``relax``, until the flow solves the
    Stokes system of its own fluidity to a componentwise backward error ``tol``, as
    :func:`continuum.ngf2d.steady_ngf2d`. ``start``: a :class:`SurfaceFlow` on a mesh of
    the same shape (the previous step's), whose η and g start the iterations.
    ``pseudo_rate`` (t_0/Δτ, e.g. 0.7): iterate instead by pseudo-transient continuation
    of the fluidity (:func:`_pseudo_time_flow`; ``max_picard`` then bounds its iterations,
    a few hundred), which a layer partly at rest needs; for a small g_min there, start
    from the flow at a larger one. Returns a :class:`SurfaceFlow` (its
    ``fluidity_residuals`` recorded by the pseudo-time iteration only)."""
    law = dict(mu_s=mu_s, b=b, A=A, d=d, rho_g=rho_g)
    _check_law(theta_deg, mu_s, b, A, d, rho_g, gravity)
    m = build_mesh(h, Lx, nz)
    F = _Fields(m)
    th, P_base, g_in, g_min, p_floor = _law_scales(theta_deg, h, law, gravity, g_min_rel)
    fx, fz = rho_g * gravity * math.sin(th), -rho_g * gravity * math.cos(th)
    if start is not None and start.g.shape == (F.nn,):
        eta, g = start.eta.copy(), start.g.copy()
    else:
        g, eta = _column_start(m, F, th, law, gravity, g_min, p_floor)
    if pseudo_rate is not None:
        return _pseudo_time_flow(F, g, eta, law, fx, fz, g_min, p_floor, pseudo_rate, tol,
                                 max_picard, strict)
    residuals, converged = [], False
    X, R = [], []                  # Anderson's history: log η and its Picard update
    for it in range(1, max_picard + 1):
        u, w, p = _solve_stokes(F, eta, fx, fz)
        mu, P, _ = _stress_ratio_q(F, u, w, p, eta, p_floor)
        g, ok = _fluidity(F, g, mu, P, law)
        new = P / np.maximum(F.at_q(g), g_min)
        M, rhs, free = _stokes(F, new, fx, fz)
        r = _backward_error(M, np.concatenate([u, w, p])[free], rhs)
        residuals.append(r)
        if r < tol and ok:
            converged = True
            break
        if it == 1 and start is None:
            eta = new
            continue
        eta = _anderson(X, R, np.log(eta), np.log(new) - np.log(eta), relax, anderson)
    if strict and not converged:
        raise ContinuumError(f"the flow under the surface did not converge in {max_picard} "
                             f"Picard iterations (Stokes residual {residuals[-1]:.2e})")
    return SurfaceFlow(mesh=m, u=u, w=w, p=p, g=g, mu=mu, P=P, eta=eta, q=column_flux(F, u),
                       residuals=tuple(residuals), converged=converged)


# ------------------------------------------------------------------ the kinematic step


def column_flux_law(h, mu, nz_col, *, mu_s, b, A, d, rho_g, theta_deg, gravity=9.81):
    """The long-wave flux q(h, μ) (m²/s) of a uniform layer h (m) thick whose stress ratio
    is μ at every depth (:mod:`continuum.fluidity`'s column, ``nz_col`` cells, the
    cell-mean coefficient), with its derivatives c = ∂q/∂h (m/s) and D = ∂q/∂μ (m²/s) by
    centred differences: the kinematic wave speed and the diffusivity of a layer whose
    surface slope ∂h/∂x changes its stress ratio to μ = tan θ − ∂h/∂x. 0 below h_stop."""
    from continuum.fluidity import layer_profile, steady_fluidity

    cz = rho_g * gravity * math.cos(math.radians(theta_deg))

    def q(hh, mm):
        depth = hh - np.arange(nz_col + 1) * hh / nz_col
        depth[-1] = 0.0
        mean = 2 * (np.sqrt(cz * depth[:-1]) - np.sqrt(cz * depth[1:])) / cz / (hh / nz_col)
        g, info = steady_fluidity(np.full(nz_col, mm), 1 / mean ** 2, hh, mu_s=mu_s, b=b,
                                  A=A, d=d, rho_g=rho_g)
        if not info["flowing"]:
            return 0.0
        return float(np.sum(layer_profile(g, np.full(nz_col, mm), hh / nz_col)[1]) * hh
                     / nz_col)

    eh, em = 1e-3 * h, 1e-3 * (mu - mu_s)
    q0 = q(h, mu)
    c = (q(h + eh, mu) - q(h - eh, mu)) / (2 * eh)
    D = (q(h, mu + em) - q(h, mu - em)) / (2 * em)
    return q0, c, D


def kinematic_spectrum(theta_deg, H, Lx, nx, nz, *, mu_s, b, A, d, rho_g, gravity=9.81,
                       g_min_rel=1e-8, rel=1e-3):
    """The eigenvalues λ(k_j) (1/s), j = 0..nx−1, of the linearised kinematic operator
    ∂h/∂t = −∂q/∂x of the uniform layer H (m) on this grid, measured: the flow under the
    layer with one column raised by ``rel``·H, minus the uniform flow's, is the operator's
    impulse response (the uniform layer is invariant under a shift by dx, so the
    response's DFT divided by the bump's is λ at every resolved wavenumber). Costs two
    flow solves. Returns (lam, uniform flow)."""
    law = dict(mu_s=mu_s, b=b, A=A, d=d, rho_g=rho_g, gravity=gravity, g_min_rel=g_min_rel)
    h = np.full(nx, float(H))
    f0 = flow_under_surface(theta_deg, h, Lx, nz, **law)
    h[0] += rel * H
    f1 = flow_under_surface(theta_deg, h, Lx, nz, start=f0, **law)
    dq = f1.q - f0.q
    dhdt = -(dq - np.roll(dq, 1)) / (Lx / nx)
    return np.fft.fft(dhdt) / (rel * H), f0


def stable_dt(theta_deg, h, Lx, nz, *, mu_s, b, A, d, rho_g, gravity=9.81, g_min_rel=1e-8):
    """The largest stable step (s) of the explicit kinematic update hⁿ⁺¹ = hⁿ −
    Δt·∂q/∂x: forward Euler multiplies a mode by 1 + Δt·λ, which stays in the unit disc
    iff Δt ≤ 2·(−Re λ)/|λ|², minimised over the modes of :func:`kinematic_spectrum` of
    the uniform layer as thick as the thickest column, max(h) (∞ when nothing flows,
    modes with Re λ ≥ 0, physically growing, left out). Two flow solves."""
    h = np.asarray(h, float)
    lam, _ = kinematic_spectrum(theta_deg, float(np.max(h)), Lx, h.size, nz, mu_s=mu_s, b=b,
                                A=A, d=d, rho_g=rho_g, gravity=gravity, g_min_rel=g_min_rel)
    lam = lam[1:]
    damped = lam.real < 0
    if not np.any(damped):
        return math.inf
    return float(np.min(2 * -lam.real[damped] / np.abs(lam[damped]) ** 2))


@dataclass(frozen=True)
class SurfaceState:
    """The moving layer at time ``t`` (s): the height function ``h`` (nx,) (m) at x_i = i·dx,
    and the flow under it (:class:`SurfaceFlow`)."""
    t: float
    h: np.ndarray
    flow: SurfaceFlow


def evolve_surface(theta_deg, h0, Lx, nz, *, mu_s, b, A, d, rho_g, dt, t_end, gravity=9.81,
                   g_min_rel=1e-8, tol=1e-9, check_dt=True, record=None):
    """The layer's thickness h(x, t) from ``h0`` (nx,) (m) to ``t_end`` (s) in steps ``dt``
    (s): each step the quasi-static flow under hⁿ (:func:`flow_under_surface`, warm-started
    from the previous one), then the kinematic condition in flux form, hⁿ⁺¹_i = hⁿ_i −
    Δt·(q_{i+½} − q_{i−½})/dx (:func:`column_flux`), which keeps Σh·dx to round-off (the
    differences telescope over the period). A step above :func:`stable_dt` is refused
    (``check_dt``, evaluated at the start and every 10 steps). ``record(state)``, if
    given, is called after every step. Returns (state, history): history = {"t", "mass"
    (Σh·dx, m²), "h" (per step, (nsteps + 1, nx))}."""
    law = dict(mu_s=mu_s, b=b, A=A, d=d, rho_g=rho_g)
    for name, v in (("dt", dt), ("t_end", t_end)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ContinuumError(f"{name} must be > 0 (s), got {v!r}")
    h = np.array(h0, float)
    dx = Lx / h.size
    t, flow, n = 0.0, None, 0
    hist = {"t": [0.0], "mass": [float(h.sum() * dx)], "h": [h.copy()]}
    while t < t_end * (1 - 1e-12):
        if check_dt and n % 10 == 0:
            lim = stable_dt(theta_deg, h, Lx, nz, gravity=gravity, g_min_rel=g_min_rel, **law)
            if dt > DT_SAFETY * lim:
                raise ContinuumError(f"dt = {dt:.3g} s is above the kinematic step's stability "
                                     f"limit {lim:.3g} s (2|Re lam|/|lam|^2 over the modes) "
                                     f"at t = {t:.4g} s")
        flow = flow_under_surface(theta_deg, h, Lx, nz, gravity=gravity, g_min_rel=g_min_rel,
                                  tol=tol, start=flow, **law)
        h = h - dt * (flow.q - np.roll(flow.q, 1)) / dx
        t, n = t + dt, n + 1
        hist["t"].append(t)
        hist["mass"].append(float(h.sum() * dx))
        hist["h"].append(h.copy())
        if record is not None:
            record(SurfaceState(t=t, h=h.copy(), flow=flow))
    return SurfaceState(t=t, h=h, flow=flow), {k: np.array(v) for k, v in hist.items()}
