"""The solver: one finite-volume solver for every model, schemes in a registry.

``Solver(model, params, boundary, scheme, cfl, small_slope, source)`` validates its
inputs once (:func:`make_solver` gives it, or the model's own ``Solver`` when its module
has one: a model that is not a pair of fluxes and exchanges, say depth-resolved); :meth:`Solver.advance` steps a :class:`continuum.state.State` to a
given time with the stepper compiled for the model (:func:`continuum.kernels.stepper`,
``Model.kernels.advance``) and returns a new State (the input is not modified).

Schemes (registry :data:`SCHEMES`, swept by the tests), each with the largest
CFL number for which its forward-Euler stages keep R ≥ 0 and are TVD:

* ``upwind``: first order, piecewise constant, forward Euler; limit 1;
* ``muscl-minmod``: MUSCL with the minmod limiter, SSP-RK2; limit 2/3;
* ``muscl-vanleer``: MUSCL with the van Leer limiter, SSP-RK2; limit 1/2.

The CFL number ν bounds the time step by all the waves and the exchange:
dt = ν·min(dx/c_R, dx/c_h, 1/|∂E/∂R|), c_R = |dq/dR| (rolling, downhill), c_h = ∂E/∂θ
(static, uphill). ν must be in (0, 1] and not above the scheme's limit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from continuum.errors import ContinuumError
from continuum.models import get_model
from continuum.state import Boundary, State


@dataclass(frozen=True)
class Scheme:
    """A registered scheme: time order (1 Euler, 2 SSP-RK2), limiter code, CFL limit."""

    name: str
    order: int
    limiter: int
    cfl_max: float
    description: str


SCHEMES = {
    "upwind": Scheme("upwind", 1, 0, 1.0, "first order upwind, forward Euler"),
    "muscl-minmod": Scheme("muscl-minmod", 2, 1, 2.0 / 3.0, "MUSCL minmod, SSP-RK2"),
    "muscl-vanleer": Scheme("muscl-vanleer", 2, 2, 0.5, "MUSCL van Leer, SSP-RK2"),
}

DEFAULT_SCHEME = "muscl-minmod"


def get_scheme(name) -> Scheme:
    if isinstance(name, Scheme):
        return name
    key = str(name).lower().replace("_", "-")
    if key not in SCHEMES:
        raise ContinuumError(f"unknown scheme {name!r}; choose one of {', '.join(SCHEMES)}")
    return SCHEMES[key]


def check_cfl(cfl, scheme: Scheme) -> float:
    """The CFL number as a float, or ContinuumError if outside (0, 1] or above the limit."""
    try:
        cfl = float(cfl)
    except (TypeError, ValueError):
        raise ContinuumError(f"the CFL number must be a number, got {cfl!r}") from None
    if not (math.isfinite(cfl) and 0.0 < cfl <= 1.0):
        raise ContinuumError(f"the CFL number must be in (0, 1], got {cfl!r}")
    if cfl > scheme.cfl_max + 1e-12:
        raise ContinuumError(f"CFL {cfl:g} is above the stable limit {scheme.cfl_max:.4g} of "
                             f"scheme {scheme.name!r}; use --cfl <= {scheme.cfl_max:.4g}")
    return cfl


def make_solver(model, params, boundary: Boundary, **options):
    """The solver of ``model``: its module's own ``Solver`` class when it has one (the
    plug-in's, :mod:`continuum.models`), else the finite-volume :class:`Solver`; the same
    arguments either way."""
    cls = get_model(model).hook("Solver") or Solver
    return cls(model, params, boundary, **options)


class Solver:
    """Steps (h, R) of one model with one scheme under given boundary conditions.

    model: a name in :data:`continuum.models.MODELS`; params: a
    :class:`continuum.params.Parameters`; boundary: a :class:`continuum.state.Boundary`;
    scheme: a name in :data:`SCHEMES`; cfl: CFL number (default 0.9 of the limit);
    small_slope: θ = ∂h/∂x instead of arctan(∂h/∂x); source: the static-phase feed
    S (m/s), shape (n,) or None; rolling_source: a feed S_R (m/s, (n,)) of the rolling
    layer, for manufactured solutions, or None.
    """

    def __init__(self, model, params, boundary: Boundary, scheme=DEFAULT_SCHEME, cfl=None,
                 small_slope=False, source=None, rolling_source=None):
        self.model = get_model(model)
        self.scheme = get_scheme(scheme)
        self.cfl = check_cfl(0.9 * self.scheme.cfl_max if cfl is None else cfl, self.scheme)
        self.params = params
        self.p = self.model.vector(params)
        self.boundary = boundary
        self.small_slope = bool(small_slope)
        self.source = None if source is None else np.asarray(source, dtype=float)
        self.rolling_source = (None if rolling_source is None
                               else np.asarray(rolling_source, dtype=float))

    def _source(self, n, which="source"):
        src = getattr(self, which)
        if src is None:
            return np.zeros(n)
        if src.shape != (n,) or not np.all(np.isfinite(src)):
            raise ContinuumError(f"the {which.replace('_', ' ')} must be finite with shape ({n},)")
        return src

    def advance(self, state: State, t_end: float, max_steps: int = 10**9) -> State:
        """A new State advanced from ``state.t`` to ``t_end`` (s) or by ``max_steps`` steps.

        Raises ContinuumError if the solution stops being finite (it should not under
        the CFL limits; this is the watchdog, not a way to find them).
        """
        if not math.isfinite(t_end):
            raise ContinuumError(f"t_end must be finite, got {t_end!r}")
        n = state.grid.n
        bcl, bcl_val, bcr, bcr_val, h_period = self.boundary.codes()
        h, R, t, steps, m_foot, m_top, status = self.model.kernels.advance(
            state.h, state.R, self._source(n), self._source(n, "rolling_source"),
            state.grid.dx, float(state.t), float(t_end), self.cfl, int(max_steps), self.p,
            self.scheme.order, self.scheme.limiter, self.small_slope, bcl, bcl_val, bcr,
            bcr_val, h_period)
        from continuum.kernels import NOT_FINITE

        if status == NOT_FINITE:
            raise ContinuumError(f"the solution stopped being finite at t = {t:g} s "
                                 f"({self.model.name}, {self.scheme.name}, CFL {self.cfl:g})")
        out = State.__new__(State)
        out.grid, out.h, out.R, out.t = state.grid, h, R, float(t)
        out.steps = state.steps + int(steps)
        out.flux_foot = state.flux_foot + float(m_foot)
        out.flux_top = state.flux_top + float(m_top)
        out.meta = dict(state.meta)
        return out

    def theta(self, state: State) -> np.ndarray:
        """Slope angle θ (rad, shape (n,)) the exchange sees in ``state``."""
        from continuum import kernels

        bcl, bcl_val, bcr, bcr_val, h_period = self.boundary.codes()
        return kernels.angles(state.h, state.R, state.grid.dx, self.scheme.limiter,
                              self.small_slope, bcl, bcl_val, bcr, bcr_val, h_period)

    def mass_budget(self, state0: State, state: State) -> float:
        """Σ(h+R)dx(t) − Σ(h+R)dx(0) minus what the boundaries and the feeds brought (m²);
        ~0."""
        n = state.grid.n
        src = float(np.sum(self._source(n) + self._source(n, "rolling_source")) * state.grid.dx) \
            * (state.t - state0.t)
        inflow = -(state.flux_top - state0.flux_top) + (state.flux_foot - state0.flux_foot)
        return state.mass - state0.mass - inflow - src
