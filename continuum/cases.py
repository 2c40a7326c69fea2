"""The ready cases, each a small builder function (pyro2 ``problems/``).

A case is data: the grid, the boundary conditions, the initial state, the feed S,
the times to record, and the exact solution where one exists (for the small-slope
form, and where :mod:`continuum.analytic` derives it, for the exact angle too).
All are built from the same :class:`continuum.params.Parameters` that
``calibration.json`` holds; lengths default to multiples of the grain diameter d.

========== =========================================================== ================
case        set-up                                                      exact for
========== =========================================================== ================
drum        chord −L < x < L, walls, bed feed S = ω·x; from rest or       saturated, SV,
            from the steady state (``start``)                           modified
heap        open foot h(0) = 0, fed Q at the top x = L, at rest at θ_n   all
closed-heap wall at x = 0, fed Q at the top, rising at u = Q/L            saturated, SV,
                                                                        modified
avalanche   open slope of length L tilted δθ above θ_n, R = 0, top wall  saturated, SV,
                                                                        modified
homogeneous periodic uniform slope θ_n + δθ, uniform R0                   all
waves       periodic saturated BCRE with sinusoidal h and R (small slope) saturated
========== =========================================================== ================
"""
from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from continuum import analytic
from continuum.errors import ContinuumError
from continuum.models import DEFAULT, get_model, rheology_models
from continuum.params import Parameters, get_parameters
from continuum.state import Boundary, Grid, State


@dataclass(frozen=True)
class Case:
    """A built case. ``exact(x, t) -> (h, R)`` (m) or None; ``info`` its geometry (SI)."""

    name: str
    model: str
    params: Parameters
    grid: Grid
    boundary: Boundary
    initial: State
    source: Optional[np.ndarray]
    t_end: float
    times: np.ndarray
    small_slope: bool
    exact: Optional[Callable] = None
    info: dict = field(default_factory=dict)
    description: str = ""


#: float64 arrays of n cells a run holds besides what it records (the kernel's work arrays,
#: ghost cells, the source, the initial state)
WORK_ARRAYS = 20


def available_memory() -> int:
    """Bytes of memory free on this machine now (physical pages available)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not POSIX: no check
        return 2 ** 62


def check_memory(n_cells, stored_arrays) -> int:
    """Bytes of ``stored_arrays`` + :data:`WORK_ARRAYS` float64 arrays of ``n_cells``.

    ContinuumError when that is above half the memory free on this machine, before
    anything is allocated.
    """
    need, free = 8 * int(n_cells) * (int(stored_arrays) + WORK_ARRAYS), available_memory()
    if need > free / 2:
        raise ContinuumError(
            f"{n_cells} cells need about {need / 2**30:.3g} GiB, more than half the "
            f"{free / 2**30:.3g} GiB free on this machine: use fewer cells")
    return need


def _times(t_end, n_out):
    if not (math.isfinite(t_end) and t_end > 0):
        raise ContinuumError(f"t_end must be a positive time in s, got {t_end!r}")
    if isinstance(n_out, bool) or not isinstance(n_out, (int, np.integer)) or n_out < 2:
        raise ContinuumError(f"the number of output times must be an integer >= 2, got {n_out!r}")
    return np.linspace(0.0, t_end, int(n_out))


def _model_constants(model, params):
    """The model and its constants: the resting angle θ_n (rad), the exchange speed (m/s)
    and, for the paper's laws, the flux constant ``a`` and its ``flux`` law ("linear",
    "quadratic"; None for another model: no closed form)."""
    m = get_model(model)
    return m, dict(theta_n=m.theta_n(params), rate=m.rate(params), a=m.a(params), flux=m.FLUX)


def _saturated(m):
    """The paper's saturated laws (bcre_saturated, saint_venant, bcre_modified): the exact
    drum, closed heap and avalanche of continuum.analytic are theirs."""
    return m.EXCHANGE == "saturated" and m.FLUX in ("linear", "quadratic")


def _slope(theta, small_slope):
    return theta if small_slope else math.tan(theta)


def _check_positive(**kw):
    for k, v in kw.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ContinuumError(f"case parameter {k} must be a positive number, got {v!r}")


# --------------------------------------------------------------------------- builders
def drum(params, model, n_cells, small_slope, *, L=None, omega=None, froude=5e-3, start=None,
         t_end=None, n_out=6):
    """Half-filled drum: chord −L < x < L (m, default 50·d), walls at both ends, the
    rotating bed feeds the static phase S = ω·x (m/s); ω (rad/s) from the Froude number
    ω²·L/g (default 5e-3). ``start``: "rest" (h = s_n·x, R = 0) or "steady" (the exact
    steady state; for BCRE, which has no closed form for h, its steady R = ω·(L² − x²)/(2·v_d)
    on the neutral slope); default "steady" when the run goes to its steady state
    (no ``t_end``), else "rest". Exact steady state of :func:`continuum.analytic.drum_steady`.

    ``info["steady_window"]`` = 50/ω (s) is the window of the steady-state criterion
    (:func:`continuum.runner.solve_steady`): it spans the slowest oscillation measured,
    the sloshing mode of period about 36/ω of the calibrated ``drum-small``.
    """
    L = 50 * params.d if L is None else L
    _check_positive(L=L)
    L = float(L)
    if omega is None:
        _check_positive(froude=froude)
        omega = math.sqrt(froude * params.g / L)
    _check_positive(omega=omega)
    omega = float(omega)
    m, k = _model_constants(model, params)
    if start is None:  # a model with no closed-form steady state: always from rest
        start = "steady" if t_end is None and m.FLUX else "rest"
    grid = Grid(-L, 2 * L, n_cells)
    x = grid.x
    exact_ok = _saturated(m)

    def exact(xx, t=None, mass=0.0):
        return analytic.drum_steady(xx, L=L, omega=omega, theta_n=k["theta_n"], v_up=k["rate"],
                                    flux=k["flux"], a=k["a"], mass=mass, small_slope=small_slope)

    if start == "rest":
        h0, R0 = _slope(k["theta_n"], small_slope) * x, np.zeros_like(x)
    elif start == "steady" and exact_ok:
        h0, R0 = exact(x)
    elif start == "steady" and m.FLUX != "linear":
        raise ContinuumError(f"the {m.name} drum has no steady state to start from (no closed "
                             f"form): use start='rest'")
    elif start == "steady":  # BCRE: the steady flux −ω(L² − x²)/2 carried at v_d
        h0 = _slope(k["theta_n"], small_slope) * x
        R0 = omega * np.maximum(L * L - x * x, 0.0) / (2.0 * k["a"])
    else:
        raise ContinuumError(f"drum start must be 'rest' or 'steady', got {start!r}")
    mass = float(np.sum(h0 + R0) * grid.dx)
    if k["flux"] is None:
        speed = k["rate"]
    else:
        speed = min(k["rate"], math.sqrt(omega * k["a"]) * L if k["flux"] == "quadratic"
                    else k["a"])
    if t_end is None:
        t_end = 60.0 * L / speed if start == "rest" else 2.0 * L / speed
    return dict(grid=grid, boundary=Boundary("wall", "wall"), h0=h0, R0=R0, source=omega * x,
                t_end=t_end, n_out=n_out,
                exact=(lambda xx, t: exact(xx, t, mass)) if exact_ok else None,
                info=dict(L=L, omega=omega, froude=omega ** 2 * L / params.g, start=start,
                          steady_window=50.0 / omega),
                description=f"half-filled drum, chord 2L = {2 * L:g} m, omega = {omega:.3g} rad/s")


def heap(params, model, n_cells, small_slope, *, L=None, Q=None, t_end=None, n_out=6):
    """Heap fed at the top x = L (default 100·d) at the bulk flux Q (m²/s, default
    Γ·(5d)²/2), open foot h(0) = 0, at rest at the neutral angle at t = 0. Exact:
    :func:`continuum.analytic.heap_filling` (a front, a shock for Saint-Venant),
    then the steady uniform layer. ``info["outflow_window"]`` = L/front speed (s) is
    the shortest window of the steady-outflow criterion
    (:func:`continuum.runner.solve_steady_outflow`, ``solve(..., steady=True)``), and
    ``info["fill_time"]`` (s) the longer of it and R_steady·L/Q (the steady layer's
    residence time; the crossing time alone where there is no steady layer), the unit of
    its default budget."""
    L = 100 * params.d if L is None else float(L)
    Q = 0.5 * params.Gamma * (5 * params.d) ** 2 if Q is None else float(Q)
    _check_positive(L=L, Q=Q)
    m, k = _model_constants(model, params)
    grid = Grid(0.0, L, n_cells)
    x = grid.x
    exact = None
    if m.hook("uniform_layer"):  # the model's own steady layer (None: it has none)
        layer = m.hook("uniform_layer")(Q, m.vector(params), small_slope)
        R_in, speed = (None if layer is None else layer[0]), k["rate"]
    elif not k["flux"]:
        raise ContinuumError(f"the heap of model {m.name!r} needs its uniform_layer (its "
                             f"steady layer, continuum.models)")
    else:
        R_in = analytic.heap_thickness(Q=Q, flux=k["flux"], a=k["a"])
        speed = k["a"] if k["flux"] == "linear" else 0.5 * k["a"] * R_in

        def exact(xx, t):
            return analytic.heap_filling(xx, t, L=L, Q=Q, theta_n=k["theta_n"], flux=k["flux"],
                                         a=k["a"], small_slope=small_slope)
    if t_end is None:
        t_end = 1.5 * L / speed

    return dict(grid=grid, boundary=Boundary("open", "inflow", 0.0, Q),
                h0=_slope(k["theta_n"], small_slope) * x, R0=np.zeros_like(x), source=None,
                t_end=t_end, n_out=n_out, exact=exact,
                info=dict(L=L, Q=Q, R_steady=R_in, front_speed=speed,
                          outflow_window=L / speed,
                          fill_time=max(L / speed, (R_in or 0.0) * L / Q)),
                description=f"heap fed at Q = {Q:.3g} m^2/s, open foot, L = {L:g} m")


def closed_heap(params, model, n_cells, small_slope, *, L=None, Q=None, t_end=None, n_out=6):
    """Closed heap: a wall at x = 0, fed at the top x = L (default 100·d) at Q (m²/s,
    default Γ·(5d)²/2); starts in the filling state of
    :func:`continuum.analytic.closed_heap`, which rises uniformly at u = Q/L."""
    L = 100 * params.d if L is None else float(L)
    Q = 0.5 * params.Gamma * (5 * params.d) ** 2 if Q is None else float(Q)
    _check_positive(L=L, Q=Q)
    m, k = _model_constants(model, params)
    if not _saturated(m):
        raise ContinuumError(f"the closed heap has no uniform-slope filling state for model "
                             f"{m.name!r}")
    grid = Grid(0.0, L, n_cells)

    def exact(xx, t):
        return analytic.closed_heap(xx, t, L=L, Q=Q, theta_n=k["theta_n"], v_up=k["rate"],
                                    flux=k["flux"], a=k["a"], small_slope=small_slope)

    h0, R0 = exact(grid.x, 0.0)
    if t_end is None:
        t_end = 2.0 * L / k["rate"]
    return dict(grid=grid, boundary=Boundary("wall", "inflow", 0.0, Q), h0=h0, R0=R0, source=None,
                t_end=t_end, n_out=n_out, exact=exact, info=dict(L=L, Q=Q, u=Q / L),
                description=f"closed heap filled at Q = {Q:.3g} m^2/s, L = {L:g} m")


def avalanche(params, model, n_cells, small_slope, *, L=None, dtheta_deg=2.0, t_end=None,
              n_out=6):
    """Avalanche on an open slope of length L (default 100·d): at rest (R = 0) at
    θ_n + δθ (δθ in degrees, default 2), open foot h(0) = 0, a wall at the top.
    Exact: :func:`continuum.analytic.avalanche`, with R_max of
    :func:`~continuum.analytic.avalanche_rmax_saturated` /
    :func:`~continuum.analytic.avalanche_rmax_saint_venant`."""
    L = 100 * params.d if L is None else float(L)
    _check_positive(L=L, dtheta_deg=dtheta_deg)
    dtheta = math.radians(dtheta_deg)
    m, k = _model_constants(model, params)
    grid = Grid(0.0, L, n_cells)
    c = analytic.avalanche_front_speed(theta_n=k["theta_n"], dtheta=dtheta, v_up=k["rate"],
                                       small_slope=small_slope)
    if t_end is None:
        t_end = 1.5 * L / c
    exact = None
    rmax = None
    if _saturated(m):
        def exact(xx, t):
            return analytic.avalanche(xx, t, L=L, theta_n=k["theta_n"], dtheta=dtheta,
                                      v_up=k["rate"], flux=k["flux"], a=k["a"],
                                      small_slope=small_slope)
    if k["flux"] == "linear":
        rmax = analytic.avalanche_rmax_saturated(L=L, dtheta=dtheta, v_up=k["rate"], v_d=k["a"])
    elif k["flux"] == "quadratic":
        rmax = analytic.avalanche_rmax_saint_venant(L=L, dtheta=dtheta, Gamma=k["a"],
                                                    g=k["rate"] * k["a"])
    return dict(grid=grid, boundary=Boundary("open", "wall"),
                h0=_slope(k["theta_n"] + dtheta, small_slope) * grid.x, R0=np.zeros(n_cells),
                source=None, t_end=t_end, n_out=n_out, exact=exact,
                info=dict(L=L, dtheta=dtheta, front_speed=c, R_max=rmax if exact else None),
                description=f"avalanche on an open slope, L = {L:g} m, dtheta = {dtheta_deg:g} deg")


def homogeneous(params, model, n_cells, small_slope, *, L=None, R0=None, dtheta_deg=2.0,
                t_end=None, n_out=6):
    """Periodic uniform slope θ_n + δθ (default 2°) of length L (default 50·d) with a
    uniform rolling layer R0 (default 2·d). Exact: exponential (BCRE) or linear growth
    (a model's own ``homogeneous``, as μ(I)'s R0 + E(θ0)·t, :func:`continuum.models.mu_i.homogeneous`)."""
    L = 50 * params.d if L is None else float(L)
    R0 = 2 * params.d if R0 is None else float(R0)
    _check_positive(L=L, R0=R0)
    dtheta = math.radians(dtheta_deg)
    m, k = _model_constants(model, params)
    theta0 = k["theta_n"] + dtheta
    grid = Grid(0.0, L, n_cells)
    s0 = _slope(theta0, small_slope)
    if t_end is None:
        t_end = 1.0 / (k["rate"] * abs(dtheta)) if m.EXCHANGE == "bcre" else 0.2
    own = m.hook("homogeneous")
    if own is None and m.EXCHANGE not in ("bcre", "saturated"):
        raise ContinuumError(f"the homogeneous case of model {m.name!r} needs its homogeneous "
                             f"(exact solution, continuum.models)")

    def exact(xx, t):
        if own is not None:
            return own(xx, t, R0=R0, slope=s0, p=m.vector(params), small_slope=small_slope)
        if m.EXCHANGE == "bcre":
            return analytic.homogeneous_bcre(xx, t, R0=R0, theta0=theta0, theta_n=k["theta_n"],
                                             gamma=k["rate"], small_slope=small_slope)
        return analytic.homogeneous_saturated(xx, t, R0=R0, theta0=theta0, theta_n=k["theta_n"],
                                              v_up=k["rate"], small_slope=small_slope)

    h0, Rinit = exact(grid.x, 0.0)
    return dict(grid=grid, boundary=Boundary("periodic", "periodic", h_period=s0 * L), h0=h0,
                R0=Rinit, source=None, t_end=t_end, n_out=n_out, exact=exact,
                info=dict(L=L, R0=R0, dtheta=dtheta),
                description=f"homogeneous periodic slope, dtheta = {dtheta_deg:g} deg")


def waves(params, model, n_cells, small_slope, *, L=None, amplitude=None, t_end=None, n_out=6):
    """Periodic saturated BCRE (length L, default 50·d) with the static perturbation
    F(ξ) = A·sin(2πξ/L) (A default d/2) and R0 = 4d + d·cos(2πx/L): uphill and
    downhill waves, exact :func:`continuum.analytic.waves_saturated` (small slopes,
    linear flux only)."""
    L = 50 * params.d if L is None else float(L)
    A = 0.5 * params.d if amplitude is None else float(amplitude)
    _check_positive(L=L, amplitude=A)
    m, k = _model_constants(model, params)
    grid = Grid(0.0, L, n_cells)
    thn = k["theta_n"]
    d = params.d
    kw = 2 * math.pi / L

    def h_init(xx):
        return thn * xx + A * np.sin(kw * xx)

    def R_init(xx):
        return 4 * d + d * np.cos(kw * xx)

    exact = None
    if m.EXCHANGE == "saturated" and k["flux"] == "linear" and small_slope:
        def exact(xx, t):
            return analytic.waves_saturated(xx, t, h0=h_init, R0=R_init, theta_n=thn,
                                            v_up=k["rate"], v_d=k["a"])
    if t_end is None:
        t_end = 0.5 * L / k["rate"]
    xs = grid.x
    return dict(grid=grid, boundary=Boundary("periodic", "periodic", h_period=thn * L),
                h0=h_init(xs) if small_slope else math.tan(thn) * xs + A * np.sin(kw * xs),
                R0=R_init(xs), source=None, t_end=t_end, n_out=n_out, exact=exact,
                info=dict(L=L, amplitude=A),
                description="periodic uphill and downhill waves")


def _paper_flux(m):
    return m.FLUX in ("linear", "quadratic")


#: case name -> (builder, default model, which models it has an exact solution for (a
#: predicate on a :class:`continuum.models.Model`), default cells)
CASES = {
    "drum": (drum, DEFAULT, _saturated, 200),
    "heap": (heap, DEFAULT, _paper_flux, 200),
    "closed-heap": (closed_heap, DEFAULT, _saturated, 200),
    "avalanche": (avalanche, DEFAULT, _saturated, 200),
    "homogeneous": (homogeneous, DEFAULT,
                    lambda m: m.EXCHANGE in ("bcre", "saturated") or bool(m.hook("homogeneous")),
                    50),
    "waves": (waves, "bcre_saturated", lambda m: m.EXCHANGE == "saturated" and m.FLUX == "linear",
              200),
}


def case_names():
    return list(CASES)


def exact_models(case) -> list:
    """The registered models for which ``case`` has an exact solution."""
    from continuum.models import MODELS

    return [name for name, m in MODELS.items() if CASES[case][2](m)]


def build_case(name, calibration=None, *, model=None, n_cells=None, small_slope=False,
               t_end=None, n_out=6, rheology=None, rheology_fit="mu_I", **geometry) -> Case:
    """Build the case ``name`` (see :data:`CASES`) for ``model`` on ``n_cells`` cells.

    calibration: path to calibration.json, a parsed dict, Parameters or None
    (defaults); geometry: the builder's keywords (lengths in m, angles in degrees
    where the key says ``_deg``). rheology (a model that reads the grains' law, as
    ``mu_i``): path to rheology.json, a parsed or flat dict, a
    :class:`continuum.params.Rheology`, or None (the parameters' own law, else
    ``docs/rheology/rheology.json``), its fit ``rheology_fit`` ("mu_I" or "mu_I_thick"),
    given to the model's ``prepare``. ContinuumError on a bad name or value.
    """
    key = str(name).lower().replace("_", "-")
    if key not in CASES:
        raise ContinuumError(f"unknown case {name!r}; choose one of {', '.join(CASES)}")
    builder, default_model, _exact_models, default_n = CASES[key]
    params = get_parameters(calibration)
    m = get_model(model or default_model)
    if m.RHEOLOGY:
        params = m.prepare(params, rheology, fit=rheology_fit)
    elif rheology is not None:
        raise ContinuumError(f"rheology is for the models that read the grains' law "
                             f"({', '.join(rheology_models())}), not {m.name!r}")
    n = default_n if n_cells is None else n_cells
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 4:
        raise ContinuumError(f"the number of cells must be an integer >= 4, got {n!r}")
    if isinstance(n_out, (int, np.integer)) and not isinstance(n_out, bool):
        check_memory(n, 5 * n_out)   # before the grid and the initial state are allocated
    for k, v in geometry.items():
        if k != "start" and (isinstance(v, bool) or not isinstance(v, numbers.Real)
                             or not math.isfinite(v)):
            raise ContinuumError(f"case {key!r}: {k} must be a finite number, got {v!r}")
    try:
        spec = builder(params, m.name, int(n), bool(small_slope), t_end=t_end, n_out=n_out,
                       **geometry)
    except TypeError as exc:
        raise ContinuumError(f"case {key!r}: {exc}") from None
    times = _times(spec["t_end"], spec["n_out"])
    grid = spec["grid"]
    initial = State(grid, spec["h0"], spec["R0"], 0.0)
    return Case(name=key, model=m.name, params=params, grid=grid, boundary=spec["boundary"],
                initial=initial, source=spec["source"], t_end=float(times[-1]), times=times,
                small_slope=bool(small_slope), exact=spec["exact"], info=spec["info"],
                description=spec["description"])
