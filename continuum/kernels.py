"""The finite-volume stepper (numba), one for every model: pure array functions, no objects.

Discretisation of (docs/design.md "continuum/"; the paper's eqs. (1), (5), (13))

    ∂R/∂t + ∂q/∂x = E + S_R          ∂h/∂t = −E + S

on a uniform grid of N cells of width dx (m), cell averages ``h[i]``, ``R[i]`` (m)
at the centres x_i. A model (:mod:`continuum.models`) brings five pointwise kernels
and the stepper brings everything else; each term is upwinded along its own waves:

* the rolling flux at face i−½ (between cells i−1 and i) is the model's numerical
  flux ``face_flux(RL, RR, sf, sb, small_slope, p)`` of the reconstructed states RL
  (downhill side) and RR (uphill side), at the face's free-surface slope
  sf = ((h + R)_i − (h + R)_{i−1})/dx and bed slope sb = (h_i − h_{i−1})/dx (at an
  open foot those of face ½: the layer leaves as it arrives). Rolling waves run
  downhill, so for R ≥ 0 an upwind flux is q of the uphill (right) state;
* the exchange ``exchange(R, s, small_slope, p)`` is a source term; its slope s is
  taken from the downhill side, s_i = (h⁻_{i+½} − h⁻_{i−½})/dx with h⁻ the face value
  reconstructed from the downhill (left) cell, since the static-phase waves run uphill;
* the time step is dt = ν·min(dx/c, 1/r): c the largest of ``face_speed(RL, R0, RR,
  sf, sb, small_slope, p, dx)`` over the faces (a flux that depends on a slope is
  diffusive: its bound c_R + 2·D/dx) and ``cell_speed(R, s, small_slope, p)`` over the
  cells (rolling and static waves), r the largest ``exchange_rate(R, s, small_slope,
  p)`` = |∂E/∂R|.

Slopes are passed as tangents; a kernel makes the angle it needs (θ = arctan s, or s
with ``small_slope``). ``S_R`` is a source of rolling grains (zero but for
manufactured solutions), ``S`` the feed of the static phase (the drum's rotation).

``limiter`` 0 is first order (piecewise constant, forward Euler); 1 (minmod) and
2 (van Leer) are MUSCL reconstructions, used with SSP-RK2 (Heun) by ``order`` 2.

Deposition is limited to the rolling grains present after transport, so R ≥ 0,
and every exchange moves the same amount between h and R, so Σ(h + R)·dx changes
only by the boundary fluxes and the feeds (to round-off).

Boundary codes: left ``OPEN`` (open foot: h fixed to ``bcl_val`` at the face,
grains leave freely), ``WALL`` (no flux; the rolling grains that reach a downhill
wall stop there, R = 0 in the wall cell), ``PERIODIC``; right ``WALL`` (no flux),
``INFLOW`` (a flux ``bcr_val`` = Q > 0, m²/s, enters downhill), ``PERIODIC``.
Periodic h is periodic up to ``h_period``: h(x + L) = h(x) + h_period.

**One stepper, compiled per model.** :func:`stepper` builds :func:`face_fluxes`,
:func:`euler_stage`, :func:`stable_dt` and :func:`advance` for a model module: the same
code objects with the module's kernels as their globals, so that numba inlines them as
it would a switch, and caches each build on disk under a key made of the kernels'
names and a digest of their modules' sources (a closure variable, which numba's cache
index hashes), so that a model edited or installed elsewhere gets its own build, and
models with the same kernels (Saint-Venant and modified BCRE) share one.
"""
from __future__ import annotations

import hashlib
import inspect
import types

import numpy as np
from numba import njit

from continuum.state import INFLOW, OPEN, PERIODIC, WALL  # the boundary codes

NG = 2  # ghost cells on each side

# status codes of :func:`advance`
OK = 0
MAX_STEPS = 1
NOT_FINITE = 2


@njit(cache=True, inline="always")
def limited_slope(a, b, limiter):
    """Limited undivided slope of a cell from its left (a) and right (b) differences.

    0: none (first order); 1: minmod; 2: van Leer (harmonic mean). Zero at extrema.
    """
    if limiter == 0 or a * b <= 0.0:
        return 0.0
    if limiter == 1:
        return a if abs(a) < abs(b) else b
    return 2.0 * a * b / (a + b)


@njit(cache=True)
def fill_ghosts(h, R, hg, Rg, bcl, bcl_val, bcr, bcr_val, h_period):
    """Copy (N,) ``h``, ``R`` into the padded (N+4,) ``hg``, ``Rg`` and fill the ghosts."""
    n = h.size
    for i in range(n):
        hg[i + NG] = h[i]
        Rg[i + NG] = R[i]
    if bcl == PERIODIC:
        hg[0] = h[n - 2] - h_period
        hg[1] = h[n - 1] - h_period
        Rg[0] = R[n - 2]
        Rg[1] = R[n - 1]
    elif bcl == OPEN:  # h fixed at the face: odd reflection about bcl_val
        hg[1] = 2.0 * bcl_val - h[0]
        hg[0] = 2.0 * bcl_val - h[1]
        Rg[0] = R[0]
        Rg[1] = R[0]
    else:  # wall: linear extrapolation (only the limiter sees it)
        hg[1] = 2.0 * h[0] - h[1]
        hg[0] = 3.0 * h[0] - 2.0 * h[1]
        Rg[0] = R[0]
        Rg[1] = R[0]
    if bcr == PERIODIC:
        hg[n + 2] = h[0] + h_period
        hg[n + 3] = h[1] + h_period
        Rg[n + 2] = R[0]
        Rg[n + 3] = R[1]
    else:
        hg[n + 2] = 2.0 * h[n - 1] - h[n - 2]
        hg[n + 3] = 3.0 * h[n - 1] - 2.0 * h[n - 2]
        Rg[n + 2] = R[n - 1]
        Rg[n + 3] = R[n - 1]


@njit(cache=True)
def slope_angles(hg, dx, limiter, small_slope, theta):
    """Downhill-upwinded slope angle θ (rad) of each cell into (N,) ``theta``."""
    n = theta.size
    # left-state face value at face i-1/2 comes from padded cell i+1
    k = NG - 1
    prev = hg[k] + 0.5 * limited_slope(hg[k] - hg[k - 1], hg[k + 1] - hg[k], limiter)
    for i in range(n):
        k = i + NG
        face = hg[k] + 0.5 * limited_slope(hg[k] - hg[k - 1], hg[k + 1] - hg[k], limiter)
        s = (face - prev) / dx
        theta[i] = s if small_slope else np.arctan(s)
        prev = face


#: the kernels a model module defines (:mod:`continuum.models`), in stepper order
MODEL_KERNELS = ("face_flux", "face_speed", "exchange", "cell_speed", "exchange_rate")


@njit(cache=True, inline="always")
def face_slopes(hg, Rg, j, dx, bcl):
    """The free-surface and bed slopes (s_f, s_b) at face j; at an open foot (face 0)
    those of face 1: the layer leaves as it arrives (no condition on it at the foot)."""
    if j == 0 and bcl == OPEN:
        j = 1
    k = j + NG
    sb = (hg[k] - hg[k - 1]) / dx
    return sb + (Rg[k] - Rg[k - 1]) / dx, sb


# ----------------------------------------------------------------------------- templates
# The stepper's functions, written once, each in a maker of one argument: it names
# ``model`` (the build's key) so that it is a closure, and calls the model's kernels and
# its sibling functions by their names, as globals: :func:`stepper` gives them a model's.
# They are never compiled as they stand here.
def _face_fluxes(model):
    def face_fluxes(hg, Rg, dx, p, limiter, small_slope, bcl, bcr, bcr_val, F):
        """The model's numerical fluxes (m²/s) at the N+1 faces into ``F``; face j is
        x_{j−½}."""
        model  # noqa: B018 (the build's key)
        nf = F.size
        for j in range(nf):
            kl = j + NG - 1
            kr = j + NG
            RL = Rg[kl]
            RR = Rg[kr]
            if limiter != 0:
                RL += 0.5 * limited_slope(Rg[kl] - Rg[kl - 1], Rg[kl + 1] - Rg[kl], limiter)
                RR -= 0.5 * limited_slope(Rg[kr] - Rg[kr - 1], Rg[kr + 1] - Rg[kr], limiter)
            sf, sb = face_slopes(hg, Rg, j, dx, bcl)
            F[j] = face_flux(RL, RR, sf, sb, small_slope, p)
        if bcl == WALL:
            F[0] = 0.0
        if bcr == WALL:
            F[nf - 1] = 0.0
        elif bcr == INFLOW:
            F[nf - 1] = -bcr_val

    return face_fluxes


def _euler_stage(model):
    def euler_stage(h, R, S, SR, dx, dt, p, limiter, small_slope, bcl, bcl_val, bcr, bcr_val,
                    h_period, hg, Rg, F, slope, h_out, R_out):
        """One forward-Euler stage of length dt (s) from (h, R) into (h_out, R_out).

        Returns the fluxes (m²/s) through the foot (face 0) and the top (face N).
        """
        model  # noqa: B018
        n = h.size
        fill_ghosts(h, R, hg, Rg, bcl, bcl_val, bcr, bcr_val, h_period)
        face_fluxes(hg, Rg, dx, p, limiter, small_slope, bcl, bcr, bcr_val, F)
        slope_angles(hg, dx, limiter, True, slope)  # the downhill-upwinded tangent ∂h/∂x
        c = dt / dx
        for i in range(n):
            r_star = R[i] - c * (F[i + 1] - F[i]) + dt * SR[i]
            e = exchange(R[i], slope[i], small_slope, p)
            if (bcl == WALL and i == 0) or r_star + dt * e <= 0.0:
                # deposition limited to the grains available; the grains that reach a
                # downhill wall stop there. R is set to exactly 0 (no round-off below).
                R_out[i] = 0.0
                h_out[i] = h[i] + dt * S[i] + r_star
            else:
                R_out[i] = r_star + dt * e
                h_out[i] = h[i] + dt * (S[i] - e)
        return F[0], F[n]

    return euler_stage


def _stable_dt(model):
    def stable_dt(h, R, dx, cfl, p, small_slope, bcl, bcl_val, bcr, bcr_val, h_period,
                  hg, Rg, slope):
        """The time step (s) at CFL number ``cfl``: dt = cfl·min(dx/c, 1/r) (module doc).
        inf if nothing moves."""
        model  # noqa: B018
        n = h.size
        fill_ghosts(h, R, hg, Rg, bcl, bcl_val, bcr, bcr_val, h_period)
        slope_angles(hg, dx, 0, True, slope)
        speed = 0.0
        for j in range(n + 1):
            k = j + NG
            sf, sb = face_slopes(hg, Rg, j, dx, bcl)
            speed = max(speed, face_speed(Rg[k - 1], Rg[k], Rg[k + 1], sf, sb, small_slope, p,
                                          dx))
        rate = 0.0
        for i in range(n):
            speed = max(speed, cell_speed(R[i], slope[i], small_slope, p))
            rate = max(rate, exchange_rate(R[i], slope[i], small_slope, p))
        dt = np.inf
        if speed > 0.0:
            dt = cfl * dx / speed
        if rate > 0.0:
            dt = min(dt, cfl / rate)
        return dt

    return stable_dt


def _advance(model):
    def advance(h0, R0, S, SR, dx, t0, t_end, cfl, max_steps, p, order, limiter, small_slope,
                bcl, bcl_val, bcr, bcr_val, h_period):
        """Advance (N,) ``h0``, ``R0`` (m) from t0 to t_end (s), or by at most max_steps.

        ``S``, ``SR`` (m/s, (N,)): the feeds of the static phase and of the rolling layer.
        Returns ``(h, R, t, steps, flux_foot, flux_top, status)``: new arrays, the time
        reached, the number of steps, the time integrals (m²) of the flux through the
        foot face and the top face (q < 0 is downhill), and a status code (OK,
        MAX_STEPS, NOT_FINITE). The inputs are not modified.
        """
        model  # noqa: B018
        n = h0.size
        h = h0.copy()
        R = R0.copy()
        h1 = np.empty(n)
        R1 = np.empty(n)
        h2 = np.empty(n)
        R2 = np.empty(n)
        hg = np.empty(n + 2 * NG)
        Rg = np.empty(n + 2 * NG)
        F = np.empty(n + 1)
        slope = np.empty(n)
        t = t0
        steps = 0
        m_foot = 0.0
        m_top = 0.0
        status = OK
        while t < t_end:
            if steps >= max_steps:
                status = MAX_STEPS
                break
            dt = stable_dt(h, R, dx, cfl, p, small_slope, bcl, bcl_val, bcr, bcr_val, h_period,
                           hg, Rg, slope)
            last = False
            if t + dt >= t_end or t + 1.0000001 * dt >= t_end:
                dt = t_end - t
                last = True
            if order == 1:
                f0, fn = euler_stage(h, R, S, SR, dx, dt, p, limiter, small_slope, bcl, bcl_val,
                                     bcr, bcr_val, h_period, hg, Rg, F, slope, h1, R1)
                m_foot += dt * f0
                m_top += dt * fn
                for i in range(n):
                    h[i] = h1[i]
                    R[i] = R1[i]
            else:  # SSP-RK2: u1 = u + dt L(u); u = (u + u1 + dt L(u1)) / 2
                f0, fn = euler_stage(h, R, S, SR, dx, dt, p, limiter, small_slope, bcl, bcl_val,
                                     bcr, bcr_val, h_period, hg, Rg, F, slope, h1, R1)
                g0, gn = euler_stage(h1, R1, S, SR, dx, dt, p, limiter, small_slope, bcl,
                                     bcl_val, bcr, bcr_val, h_period, hg, Rg, F, slope, h2, R2)
                m_foot += 0.5 * dt * (f0 + g0)
                m_top += 0.5 * dt * (fn + gn)
                for i in range(n):
                    h[i] = 0.5 * (h[i] + h2[i])
                    R[i] = 0.5 * (R[i] + R2[i])
            t = t_end if last else t + dt
            steps += 1
            bad = False
            for i in range(n):
                if not (np.isfinite(R[i]) and np.isfinite(h[i])):
                    bad = True
                    break
            if bad:
                status = NOT_FINITE
                break
        return h, R, t, steps, m_foot, m_top, status

    return advance


_TEMPLATES = (_face_fluxes, _euler_stage, _stable_dt, _advance)


def _cell(value):
    return (lambda: value).__closure__[0]


def model_key(module) -> str:
    """The key of a model's build: the names of its five kernels and a digest of the
    sources of the modules that define them (and of this file's templates, which the
    build compiles); None when one has no source file. Two models with the same kernels
    (the paper's Saint-Venant and modified BCRE) share one build."""
    kernels = [getattr(module, k) for k in MODEL_KERNELS]
    try:
        sources = sorted({inspect.getsource(inspect.getmodule(k.py_func)) for k in kernels})
    except (OSError, TypeError, AttributeError):   # no source on disk: this process only
        return None
    names = ",".join(f"{k.py_func.__module__}.{k.py_func.__qualname__}" for k in kernels)
    mine = "".join(inspect.getsource(t) for t in _TEMPLATES)
    return f"{names}:" + hashlib.sha256("".join(sources + [mine]).encode()).hexdigest()


#: the builds of this process, by their kernels
_BUILT = {}


def stepper(module):
    """The stepper's functions compiled for a model module (which defines
    :data:`MODEL_KERNELS`): a namespace with ``face_fluxes``, ``euler_stage``,
    ``stable_dt`` and ``advance``, each cached by numba under :func:`model_key`."""
    missing = [k for k in MODEL_KERNELS if not hasattr(module, k)]
    if missing:
        raise TypeError(f"model module {module.__name__} lacks the kernels {', '.join(missing)}")
    kernels = tuple(getattr(module, k) for k in MODEL_KERNELS)
    if kernels in _BUILT:
        return _BUILT[kernels]
    key = model_key(module)
    cache = key is not None        # kernels without a source file are built, never cached
    key = key or f"{module.__name__}:{id(module)}"
    env = dict(globals())
    env.update(zip(MODEL_KERNELS, kernels))
    # numba names a function's cache index after its qualified name: one name per build,
    # so that two builds never share an index (numba's index is not safe for two writers
    # adding different keys at once: one's data file can end under the other's key)
    tag = hashlib.sha256(key.encode()).hexdigest()[:16]
    out = {}
    for make in _TEMPLATES:
        template = make(key)
        name = template.__name__
        fn = types.FunctionType(template.__code__, env, name, None, (_cell(key),))
        fn.__qualname__ = f"stepper_{tag}.{name}"
        fn.__doc__ = template.__doc__
        env[name] = out[name] = njit(cache=cache)(fn)
    _BUILT[kernels] = types.SimpleNamespace(**out)
    return _BUILT[kernels]


@njit(cache=True)
def angles(h, R, dx, limiter, small_slope, bcl, bcl_val, bcr, bcr_val, h_period):
    """The slope angle θ (rad, (N,)) the exchange sees, for output."""
    n = h.size
    hg = np.empty(n + 2 * NG)
    Rg = np.empty(n + 2 * NG)
    theta = np.empty(n)
    fill_ghosts(h, R, hg, Rg, bcl, bcl_val, bcr, bcr_val, h_period)
    slope_angles(hg, dx, limiter, small_slope, theta)
    return theta
