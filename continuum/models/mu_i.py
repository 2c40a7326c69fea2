"""The depth-averaged μ(I) model: a Bagnold rolling layer with the grains' measured law.

Same pair of laws as every model (:mod:`continuum.models`), fixed frame, uphill +x::

    ∂R/∂t + ∂q/∂x = E          ∂h/∂t = −E + S

with the flux driven by the slope of the free surface, s_f = ∂(h + R)/∂x, and the
exchange by the slope of the static bed, s = ∂h/∂x = tan θ:

    q(R, s_f, θ) = −(2/5)·I(s_f)·√(φ(I)·g·cos θ)·𝓡^(5/2)/d,   𝓡 = R·cos θ
    E(R, θ)      = (g/Γ_μ)·(tan θ − tan θ_stop(R))·f,     Γ_μ = I_0·√(φ_max·g·cos θ/d)

I(s) is the inertial number at which the measured friction equals the slope,
μ(I) = s: I = I_0·(s − μ_s)/(μ_2 − s) for μ_s < s < μ_2, I = 0 (no flow) for s ≤ μ_s;
φ(I) = φ_max − a·I the measured packing; 𝓡 the layer's thickness normal to its bed;
tan θ_stop the threshold of the static bed (6. below; by default tan θ_1, the
thick-layer stopping angle of the grains' measured θ_stop(h)); f = 1, or min(1, R/λ)
for deposition (E < 0) below the screening length λ.

Derivation
----------
1. *Mass and momentum of the rolling layer* (the review: Aradian, Raphaël & de Gennes,
   C. R. Physique 3 (2002) 187, section "Saint-Venant hydrodynamic description", eqs.
   ConservationMasse and ConservationQuantiteMvmt): at constant density, in the frame
   (X, Z) tangent to the static bed (Z = 0 at the interface), per unit density,
   ∂ℛ/∂t + ∂(v̄ℛ)/∂X = v_Z|₀ and ∂(v̄ℛ)/∂t + ∂(β·v̄²·ℛ)/∂X = σ_XZ|₀/ρ − g·ℛ·sin θ,
   β = mean(v_X²)/v̄² the shape factor of the profile; eq. HauteurStatiqueHydro gives
   ∂h/∂t = −v_Z|₀/cos θ. The review closes them with a linear profile of fixed shear
   rate Γ0 and a Coulomb friction σ_XZ|₀ = μ_dyn·ρ·g·ℛ·cos θ, and leaves out the
   "additional terms" of the momentum balance, among them the pressure gradient
   −g·cos θ·ℛ·∂ℛ/∂X of a layer of varying thickness.
2. *The friction of the measured law* (Jop, Forterre & Pouliquen, Nature 441 (2006)
   727): the stress ratio of a dense flow is μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I),
   I = γ̇·d/√(P/ρ_s), between μ_s (I → 0) and μ_2 (I → ∞); it replaces μ_dyn.
3. *The profile that law implies* (GDR MiDi, Eur. Phys. J. E 14 (2004) 341, steady
   uniform flow down an inclined plane): the stress ratio is tan θ at every depth, so I
   is uniform with μ(I) = tan θ; with P = φ·ρ_s·g·cos θ·(ℛ − Z) the shear rate is
   γ̇ = I·√(φ·g·cos θ·(ℛ − Z))/d and, without slip at Z = 0, the Bagnold profile
   u(Z) = (2/3)·I·√(φ g cos θ)·(ℛ^(3/2) − (ℛ − Z)^(3/2))/d, of mean
   v̄ = (2/5)·I·√(φ g cos θ)·ℛ^(3/2)/d (β = 5/4). Pouliquen's flow rule (Phys. Fluids
   11 (1999) 542), v̄ ∝ ℛ^(3/2) at a given slope, has this scaling.
4. *Slaving the velocity to R* (as the review slaves it through Γ0): the layer's
   velocity follows this local equilibrium. Kept, the pressure gradient of 1. adds
   −g·cos θ·∂ℛ/∂X to the driving g·sin θ: the weight drives the layer along its free
   surface, whose slope is s_f. So ℛ·v̄ = (2/5)·I(s_f)·√(φ g cos θ)·ℛ^(5/2)/d: the
   Bagnold flux of the measured law at the free-surface slope, and it vanishes where
   s_f ≤ μ_s (there a layer stops). In the vertical frame (X → x): ℛ is the
   thickness normal to the bed, ℛ = 𝓡 = R·cos θ with R the vertical thickness the
   model carries, and the flux through a vertical section is the flux along the bed
   (the grains crossing the layer-normal section 𝓡 at v̄ cross the vertical one, R
   high, at the horizontal speed v̄·cos θ: R·v̄·cos θ = 𝓡·v̄). So q = −k·R^(5/2) with
   k = (2/5)·I(s_f)·√(φ g)·cos³θ/d: cos θ from the bed's slope (the layer's geometry
   and its weight's normal part), I from the free surface's (the drive). (The review's
   last step takes ℛ → R; here the cos^(5/2) θ of 𝓡, 0.88 at 18°, is kept.) Through
   s_f the flux has a diffusive part, −(∂q/∂s_f)·∂R/∂x with −∂q/∂s_f ≥ 0: well
   posed, parabolic.
5. *The exchange is the static phase's*. With the velocity at equilibrium the
   momentum balance leaves nothing for the exchange (eliminating ∂ℛ/∂t with the mass
   equation, as the review does, gives (∂q/∂ℛ)·v_Z|₀ = g·ℛ·cos θ·(tan θ_f − μ(I)) plus
   terms of order β·v̄²·∂ℛ/∂X, and μ(I) = tan θ_f; those terms, O(Fr²) for these slow
   layers, are left out as the review leaves out its own). So the exchange is set by
   the static bed: its grains are at rest and hold on their own slope θ up to a
   threshold tan θ_stop (6.). The weight in excess, g·cos θ·(tan θ − tan θ_stop) per
   unit thickness, sets grains into motion; as in the review's eq.
   StVenantEqhRepereFixe1 it is divided by the shear rate that brings them to the
   layer's speed. That rate is our closure: Γ_μ = I_0·√(φ_max·g·cos θ/d), the shear
   rate at the law's own inertial number I_0 of one grain layer at the static packing
   (where the review has Γ0 ≃ √(g/d)). Then E = (g/Γ_μ)·(tan θ − tan θ_stop): a
   static bed erodes where it is steeper than its threshold and takes grains back
   where it is gentler. This loads the bed by its own slope, as the paper's models
   do (their E depends on ∂h/∂x only): the shear the layer adds at the interface is
   the part of the closure with no derivation. (Dividing instead by the layer's own
   ∂q/∂ℛ gives an exchange ∝ (μ_2 − tan θ)/I_0, which falls as the slope rises and
   has no threshold.)
6. *The threshold, from what the grains measured.* The law's μ_s = μ(I → 0) is the
   fit's extrapolation below every layer that flowed (on the rough incline none
   flowed below 16°; the stored μ_s = 0.214 is 12.1°). What the grains measured about
   a layer's threshold is θ_stop(h), the slope below which a layer of thickness h
   stops (rheology.json, ``theta_stop``: 18.75° at 8 d to 16.5° at 24 d), fitted by
   the thick-layer limit of Pouliquen's law, tan θ_stop(h) = tan θ_1 + A/h
   (``fits.h_stop_thick``: θ_1 = 15.3 ± 1.8°, A = 0.5 ± 0.4 d; Pouliquen, Phys.
   Fluids 11 (1999) 542, whose h_stop(θ) is that of a layer on a rigid rough base;
   Pouliquen & Forterre, J. Fluid Mech. 453 (2002) 133, take tan θ_stop(h) as the
   friction of a depth-averaged layer at rest). The static bed of a heap, a drum or
   a pile is deep, and the rolling layer lies on its own grains, not on a rigid
   base: the part A/h, the hold of the rigid base on a layer within a few ℓ of it,
   has no base to come from. So the default threshold (``Rheology.threshold``) is
   ``theta_1``: tan θ_stop = tan θ_1, a measured limit. The alternatives: ``h_stop``,
   the layer's own thickness in Pouliquen's law, tan θ_stop(R) =
   tan θ_1 + (μ_2 − tan θ_1)/(1 + R/ℓ) with ℓ = A·d/(μ_2 − tan θ_1), whose thick
   limit is the fit's tan θ_1 + A·d/R and whose thin limit is μ_2 (no layer flows
   steadily above μ_2), so that a bare bed (R = 0) starts only at atan μ_2; and
   ``mu_s``, the law's μ_s (the model before). The friction at the layer's own
   inertial number is not offered: in the Bagnold layer of 3. μ(I) = tan θ at every
   depth, the base's too, so it would make every uniform layer neutral (E ≡ 0) and
   select no thickness.

Consequences: the flux and the exchange see different slopes, and that is what lets a
layer that deposits still flow (its free surface steeper than its bed where it
thins downhill): the drum reaches a steady state with a bent bed (the uphill end
steeper than its threshold, the downhill end gentler). A heap fed at Q > 0 has a
steady uniform layer where the threshold lies above μ_s: E = 0 at tan θ = tan θ_stop,
where a uniform layer carries k·R^(5/2) = Q (:func:`uniform_layer`); with the
threshold ``mu_s`` it has none (E = 0 needs tan θ = μ_s, where a uniform layer carries
nothing: the layer thickens for ever). With the bed slope in I instead of the free
surface's, the grains reaching a bed gentler than μ_s stop and pile up in one cell
(tried: R of 2·10⁴ d in one cell of a 100-cell drum); with the free surface's slope in
cos θ too, a steep step of the free surface carries nothing (tried: the fed top cell
of a heap fills without end).

Numerics: the shared stepper of :mod:`continuum.kernels` (its finite volumes, schemes,
deposition limit and time step); this module's kernels. The flux at face i−½ is q of
the uphill reconstructed R (upwind: q decreases with R ≥ 0, its waves run downhill) at
the centred face slope ((h + R)_i − (h + R)_{i−1})/dx and bed slope (h_i − h_{i−1})/dx;
E takes the downhill-upwinded bed slope. At an open foot the face takes the slopes of
the first interior face (the stepper's rule): the flux out is what arrives (as the other
models' foot, whose flux depends on R only); the foot's ghost bed, reflected about
h = 0, would otherwise set its free-surface slope to the bed's, at the threshold, where
nothing leaves. The time step dt = ν·min(dx/c, 1/r) bounds, at each face, the rolling
waves and the diffusion, c_R + 2·D/dx with c_R = |∂q/∂R| and D = |∂q/∂s_f| + |∂q/∂s|
(:func:`face_speed`); in each cell the static waves c_h = |∂E/∂s|; and the exchange rate
r (the deposition below λ and the threshold's dependence on R); the diffusion makes dt
∝ dx² on fine grids. ``small_slope`` sets cos θ = 1 (the slopes are tangents in both
forms). I is capped at :data:`I_MAX` (the law has no steady flow for s ≥ μ_2; the cap
keeps q finite, it is no measurement).

Parameter vector ``p`` (:func:`vector`): ``[mu_s, mu_2, I_0,
phi_max, a, d, g, lambda, I_max, mu_stop, A, ell]``, tan θ_stop(R) = mu_stop + A/(R + ell)
(A, ell in m; A = 0 but for ``h_stop``).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from continuum.errors import ContinuumError

NAME = "mu_i"
LABEL = "μ(I)"
DESCRIPTION = ("depth-averaged mu(I), q = -(2/5) I(theta) sqrt(phi g cos theta) "
               "(R cos theta)^(5/2)/d, E = (g/Gamma_mu)(tan theta - tan theta_stop)")
COLOR = "tab:red"
#: its parameters are the grains' measured law (``rheology.json``), not the calibration
RHEOLOGY = True
#: where its parameters come from in the validation: the rough incline, with each of the
#: exchange thresholds the docstring weighs (the first is the default), and the fit of
#: ``rheology.json`` it reads
SOURCES = {"incline": dict(threshold="theta_1", fit="mu_I_thick"),
           "incline-h_stop": dict(threshold="h_stop", fit="mu_I_thick"),
           "incline-mu_s": dict(threshold="mu_s", fit="mu_I_thick")}
#: the scene kinds its sources are fitted on
SOURCE_RUNS = ("incline",)

#: the largest inertial number of the flux (a numerical cap, not a measurement)
I_MAX = 1.0

P_MU_S, P_MU_2, P_I0, P_PHI, P_APHI, P_D, P_G, P_LAM, P_IMAX, P_MU_STOP, P_ASTOP, P_ELL = \
    range(12)
N_PARAMS = 12


def vector(params_or_rheology, d=None, g=None, lam=0.0) -> np.ndarray:
    """The kernels' vector ``[mu_s, mu_2, I_0, phi_max, a, d, g, lambda, I_max, mu_stop, A,
    ell]`` from a :class:`continuum.params.Parameters` carrying the law, or from a
    :class:`continuum.params.Rheology`, d (m), g (m/s²) and λ (m): the exchange's threshold
    tan θ_stop(R) = mu_stop + A/(R + ell) (A, ell in m; A = 0 but for ``h_stop``)."""
    if d is None:
        params = params_or_rheology
        if params.rheology is None:
            raise ContinuumError("model 'mu_i' needs the grains' law: build the case with "
                                 "rheology=... (rheology.json or a dict)")
        r, d, g, lam = params.rheology, params.d, params.g, params.lam
    else:
        r = params_or_rheology
    A = ell = 0.0
    if r.threshold == "h_stop" and r.A_stop > 0.0:
        A = r.A_stop * d
        ell = A / (r.mu_2 - r.mu_stop)  # tan θ_stop(0) = μ_2
    return np.array([r.mu_s, r.mu_2, r.I_0, r.phi_max, r.a, d, g, lam, I_MAX, r.mu_stop, A,
                     ell], dtype=float)


def theta_n(params) -> float:
    """The static threshold of a thick layer (rad): atan of tan θ_1 or μ_s."""
    return math.atan(params.rheology.mu_stop)


def rate(params) -> float:
    """g/Γ_μ = √(g d/(φ_max cos θ))/I_0 at the threshold (m/s)."""
    r = params.rheology
    return math.sqrt(params.g * params.d * math.sqrt(1.0 + r.mu_stop ** 2) / r.phi_max) / r.I_0


def prepare(params, rheology=None, fit="mu_I", threshold=None):
    """``params`` with the grains' law: ``rheology`` (a path to rheology.json, a dict, a
    :class:`continuum.params.Rheology`; None: the parameters' own, else the suite's
    docs/rheology/rheology.json), its ``fit`` and exchange ``threshold``."""
    from continuum.params import get_rheology

    if rheology is None and params.rheology is not None and threshold is None:
        return params
    return params.with_(rheology=get_rheology(rheology, fit, threshold))


@njit(cache=True, inline="always")
def inertial(s, p):
    """I(θ) with μ(I) = tan θ = s; 0 for s ≤ μ_s, capped at I_max."""
    mu_s = p[P_MU_S]
    mu_2 = p[P_MU_2]
    if s <= mu_s:
        return 0.0
    if s >= mu_2:
        return p[P_IMAX]
    return min(p[P_I0] * (s - mu_s) / (mu_2 - s), p[P_IMAX])


@njit(cache=True, inline="always")
def _cos(s, small_slope):
    return 1.0 if small_slope else 1.0 / math.sqrt(1.0 + s * s)


@njit(cache=True, inline="always")
def bagnold_k(sf, sb, small_slope, p):
    """k (m^-1/2 s^-1) of the flux q = −k·R^(5/2) at the free-surface slope sf and the
    bed slope sb = tan θ: (2/5)·I(sf)·√(φ·g·cos θ)·cos^(5/2)θ/d, the Bagnold flux of the
    layer-normal thickness 𝓡 = R·cos θ."""
    I = inertial(sf, p)
    if I <= 0.0:
        return 0.0
    phi = max(p[P_PHI] - p[P_APHI] * I, 0.0)
    c = _cos(sb, small_slope)
    return 0.4 * I * math.sqrt(phi * p[P_G]) * c * c * c / p[P_D]


@njit(cache=True, inline="always")
def bagnold_dk(sf, sb, small_slope, p):
    """An upper bound of |∂k/∂sf| + |∂k/∂sb| (m^-1/2 s^-1) (for the time step)."""
    mu_s = p[P_MU_S]
    mu_2 = p[P_MU_2]
    if sf <= mu_s or sf >= mu_2:
        return 0.0
    I = p[P_I0] * (sf - mu_s) / (mu_2 - sf)
    if I >= p[P_IMAX]:
        return 0.0
    dI = p[P_I0] * (mu_2 - mu_s) / ((mu_2 - sf) * (mu_2 - sf))
    c = _cos(sb, small_slope)
    c3 = c * c * c
    dc3 = 0.0 if small_slope else 3.0 * abs(sb) * c3 * c * c  # |d(cos³θ)/ds| = 3 s cos⁵θ
    phi = max(p[P_PHI] - p[P_APHI] * I, 1e-12)
    root = math.sqrt(phi)
    return 0.4 * math.sqrt(p[P_G]) / p[P_D] * ((dI * root + I * p[P_APHI] * dI / (2.0 * root))
                                             * c3 + I * root * dc3)


@njit(cache=True, inline="always")
def flux(R, sf, sb, small_slope, p):
    """Downhill flux q(R, s_f, θ) (m²/s, ≤ 0)."""
    r = max(R, 0.0)
    return -bagnold_k(sf, sb, small_slope, p) * r * r * math.sqrt(r)


@njit(cache=True, inline="always")
def wave_speed(R, sf, sb, small_slope, p):
    """|∂q/∂R| (m/s) of the rolling waves (downhill)."""
    r = max(R, 0.0)
    return 2.5 * bagnold_k(sf, sb, small_slope, p) * r * math.sqrt(r)


@njit(cache=True, inline="always")
def threshold(R, p):
    """tan θ_stop(R), the bed slope at which the exchange vanishes under a layer R (m):
    mu_stop + A/(R + ell) (A = 0: the thick-layer threshold mu_stop alone)."""
    A = p[P_ASTOP]
    if A > 0.0:
        return p[P_MU_STOP] + A / (max(R, 0.0) + p[P_ELL])
    return p[P_MU_STOP]


@njit(cache=True, inline="always")
def exchange_speed(s, small_slope, p):
    """g/Γ_μ (m/s): E = (g/Γ_μ)·(tan θ − tan θ_stop(R))."""
    return math.sqrt(p[P_G] * p[P_D] / (p[P_PHI] * _cos(s, small_slope))) / p[P_I0]


@njit(cache=True, inline="always")
def exchange(R, s, small_slope, p):
    """E(R, θ) (m/s, erosion > 0) before the deposition limit."""
    e = exchange_speed(s, small_slope, p) * (s - threshold(R, p))
    lam = p[P_LAM]
    if e < 0.0 and lam > 0.0 and R < lam:
        return e * R / lam
    return e


@njit(cache=True, inline="always")
def static_speed(s, R, small_slope, p):
    """|∂E/∂s| (m/s) of the static-phase waves (uphill)."""
    v = exchange_speed(s, small_slope, p)
    if small_slope:
        return v
    # v ∝ (1 + s²)^(1/4): ∂[v (s − μ)]/∂s = v (1 + (s − μ) s / (2 (1 + s²)))
    return v * abs(1.0 + (s - threshold(R, p)) * s / (2.0 * (1.0 + s * s)))


# --------------------------------------------------------------------------- the five kernels
@njit(cache=True, inline="always")
def face_flux(RL, RR, sf, sb, small_slope, p):
    """q of the uphill reconstructed R at the face's free-surface and bed slopes (upwind)."""
    return flux(RR, sf, sb, small_slope, p)


@njit(cache=True, inline="always")
def face_speed(RL, R0, RR, sf, sb, small_slope, p, dx):
    """c_R + 2·D/dx (m/s) at a face, with R the largest of the three cells around it and
    D = |dk/ds|·R^(5/2) the diffusivity of the free-surface slope."""
    rr = max(RL, R0, RR)
    diff = bagnold_dk(sf, sb, small_slope, p) * rr * rr * math.sqrt(rr)
    return wave_speed(rr, sf, sb, small_slope, p) + 2.0 * diff / dx


@njit(cache=True, inline="always")
def cell_speed(R, s, small_slope, p):
    """|∂E/∂s| (m/s), the static-phase waves."""
    return static_speed(s, R, small_slope, p)


@njit(cache=True, inline="always")
def exchange_rate(R, s, small_slope, p):
    """|∂E/∂R| (1/s): the deposition below λ, and the threshold's own dependence on R."""
    lam = p[P_LAM]
    v = exchange_speed(s, small_slope, p)
    d = s - threshold(R, p)
    rate = 0.0
    if lam > 0.0 and d < 0.0:
        rate = v * (-d) / lam
    A = p[P_ASTOP]
    if A > 0.0:
        r = max(R, 0.0) + p[P_ELL]
        rate += v * A / (r * r)
    return rate


# --------------------------------------------------------------------------- exact solutions
def homogeneous(x, t, *, R0, slope, p, small_slope=False, h0=0.0):
    """Uniform slope s (periodic), uniform R0: E is uniform, q too, so R = R0 + E·t and
    h = h0 + s·x − E·t (valid while R > 0). Returns (h, R)."""
    x = np.asarray(x, dtype=float)
    e = exchange(R0, slope, small_slope, p)
    R = R0 + e * t
    return h0 + slope * x - (R - R0), np.full_like(x, R)


def uniform_layer(Q, p, small_slope=False):
    """The steady uniform layer of a heap fed at Q (m²/s): the (R, s) with E(R, s) = 0,
    s = tan θ_stop(R), and k(s, s)·R^(5/2) = Q (the free surface parallel to the bed);
    R (m) and s found by bisection on R. None for the threshold μ_s (no such layer)."""
    def carried(R):
        s = threshold(R, p)
        return bagnold_k(s, s, small_slope, p) * R ** 2.5 - Q

    if threshold(1.0, p) <= p[P_MU_S]:
        return None
    lo, hi = 1e-9, 1.0
    if carried(hi) < 0.0:
        return None
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if carried(mid) < 0.0 else (lo, mid)
    R = 0.5 * (lo + hi)
    return R, float(threshold(R, p))
