"""The runner: owns time and output (PyClaw's Controller).

:func:`solve` builds a case, steps it through the requested times with a
:func:`continuum.solver.make_solver`'s solver and returns a :class:`Result`, or runs it to its
measured steady state (:func:`solve_steady`: the drum's profile stops moving, the open
heap's outflow equals its inflow);
:func:`run_case` does the same and writes ``solution.h5`` and ``solution.png`` into
a folder, refusing to overwrite them unless ``force``.
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from continuum.cases import Case, build_case
from continuum.cases import check_memory as cases_check_memory
from continuum.errors import ContinuumError
from continuum.params import Parameters
from continuum.solver import DEFAULT_SCHEME, make_solver

SOLUTION = "solution.h5"
FIGURE = "solution.png"


@dataclass(frozen=True)
class Result:
    """A finished run. Arrays: ``t`` (n_t,) s, ``x`` (n,) m, ``h``, ``R`` (n_t, n) m,
    ``theta`` (n_t, n) rad, ``h_exact``, ``R_exact`` (n_t, n) m or None."""

    case: str
    model: str
    scheme: str
    cfl: float
    small_slope: bool
    params: Parameters
    t: np.ndarray
    x: np.ndarray
    h: np.ndarray
    R: np.ndarray
    theta: np.ndarray
    h_exact: Optional[np.ndarray]
    R_exact: Optional[np.ndarray]
    steps: int
    wall_time: float
    mass_error: float
    info: dict = field(default_factory=dict)
    description: str = ""
    files: dict = field(default_factory=dict)

    @property
    def dx(self) -> float:
        return float(self.x[1] - self.x[0])

    def l1_error(self, which="R", index=-1) -> float:
        """L1 error Σ|u − u_exact|·dx (m²) of ``which`` ("R" or "h") at time index."""
        exact = self.R_exact if which == "R" else self.h_exact
        if exact is None:
            raise ContinuumError(f"case {self.case!r} has no exact solution for {self.model!r}")
        num = self.R if which == "R" else self.h
        return float(np.sum(np.abs(num[index] - exact[index])) * self.dx)

    @property
    def cell_updates_per_second(self) -> float:
        return len(self.x) * self.steps / self.wall_time if self.wall_time > 0 else math.inf


def check_can_flow(case: Case) -> None:
    """ContinuumError when the model cannot start a flow from the case's initial state.

    A model whose exchange vanishes with R (``STARTS_FROM_REST = False``: BCRE's
    γ·R·(θ − θ_n)), from R = 0 everywhere and nothing fed at a boundary: nothing ever
    rolls, whatever the slope (the saturated laws erode a static pile above θ_max).
    """
    from continuum.models import MODELS, get_model

    fed = case.boundary.right == "inflow" and case.boundary.right_value > 0
    m = get_model(case.model)
    if not m.STARTS_FROM_REST and not fed and not np.any(case.initial.R > 0):
        others = [k for k in MODELS if k != m.name and MODELS[k].STARTS_FROM_REST]
        raise ContinuumError(
            f"{case.name}: {m.label} cannot start a flow from R = 0 everywhere (its exchange "
            f"vanishes with R): seed a rolling layer, or use a model that erodes a pile at "
            f"rest ({', '.join(others)})")


def check_memory(case: Case, steady: bool) -> int:
    """Bytes a run of ``case`` holds (:func:`continuum.cases.check_memory`; ContinuumError
    when above half the free memory): its recorded output and exact solution, or a steady
    run's snapshots and window ends."""
    stored = (2 * STEADY_SNAPSHOTS + 5 * (STEADY_MAX_WINDOWS + 1)) if steady else 5 * len(case.times)
    return cases_check_memory(case.grid.n, stored)


def estimate_time(case: Case, *, scheme=DEFAULT_SCHEME, cfl=None, steady=False, windows=3,
                  probe_steps=20) -> float:
    """Seconds of wall time the run of ``case`` would take, from ``probe_steps`` timed steps.

    Their time step is extrapolated to the run's end; a steady run is counted for
    ``windows`` windows of its criterion (the bundled drums settle in 1-3). The time
    step may shrink as the flow grows, so this is a lower estimate. Checks the memory
    first (ContinuumError).
    """
    check_memory(case, steady)
    solver = make_solver(case.model, case.params, case.boundary, scheme=scheme, cfl=cfl,
                    small_slope=case.small_slope, source=case.source)
    state = case.initial.copy()
    t_end = windows * case.info["steady_window"] if steady else case.t_end
    solver.advance(state, t_end, max_steps=2)  # compile
    start = _time.perf_counter()
    probe = solver.advance(state, t_end, max_steps=probe_steps)
    wall = _time.perf_counter() - start
    if probe.steps == 0 or probe.t <= state.t:
        return 0.0
    return wall / probe.steps * (t_end - state.t) / ((probe.t - state.t) / probe.steps)


def _progress(total, enabled, desc):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="s sim", leave=False,
                bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} s [{elapsed}<{remaining}]")


def solve_case(case: Case, *, scheme=DEFAULT_SCHEME, cfl=None, progress=False,
               max_steps=10**9) -> Result:
    """Run a built :class:`~continuum.cases.Case` through its output times."""
    check_memory(case, steady=False)
    check_can_flow(case)
    solver = make_solver(case.model, case.params, case.boundary, scheme=scheme, cfl=cfl,
                    small_slope=case.small_slope, source=case.source)
    state = case.initial.copy()
    n_t, n = len(case.times), case.grid.n
    h = np.empty((n_t, n))
    R = np.empty((n_t, n))
    theta = np.empty((n_t, n))
    h[0], R[0], theta[0] = state.h, state.R, solver.theta(state)
    bar = _progress(case.t_end, progress, f"{case.name} ({case.model})")
    start = _time.perf_counter()
    try:
        for k in range(1, n_t):
            # sub-intervals so that the progress bar moves on long runs
            sub = np.linspace(case.times[k - 1], case.times[k], 11 if bar else 2)[1:]
            for t_target in sub:
                state = solver.advance(state, float(t_target), max_steps=max_steps - state.steps)
                if bar:
                    bar.update(float(t_target) - bar.n)
                if state.t < t_target:
                    raise ContinuumError(f"stopped after {state.steps} steps at t = {state.t:g} s "
                                         f"before t = {t_target:g} s (max_steps)")
            h[k], R[k], theta[k] = state.h, state.R, solver.theta(state)
    finally:
        if bar:
            bar.close()
    wall = _time.perf_counter() - start
    h_ex = R_ex = None
    if case.exact is not None:
        h_ex = np.empty((n_t, n))
        R_ex = np.empty((n_t, n))
        for k, t in enumerate(case.times):
            h_ex[k], R_ex[k] = case.exact(case.grid.x, float(t))
    return Result(case=case.name, model=case.model, scheme=solver.scheme.name, cfl=solver.cfl,
                  small_slope=case.small_slope, params=case.params, t=case.times.copy(),
                  x=case.grid.x, h=h, R=R, theta=theta, h_exact=h_ex, R_exact=R_ex,
                  steps=state.steps, wall_time=wall,
                  mass_error=solver.mass_budget(case.initial, state), info=dict(case.info),
                  description=case.description)


#: relative L1 movement of the profile allowed over the last window of a steady run
STEADY_TOL = 0.005
#: snapshots per window of a steady run
STEADY_SNAPSHOTS = 50
#: windows a steady run may take before it is declared not steady
STEADY_MAX_WINDOWS = 30

#: a layer thinner than this (in grain diameters) everywhere has died: nothing rolls
DEAD_LAYER = 1e-3

STEADY_DEFINITION = ("max over the snapshots u_k of the last window W of "
                     "(||R_k - R_end||_1 + ||h_k - h_end||_1) / ||R_end||_1")


def steady_residual(h, R):
    """The steady-state residual of snapshots ``h``, ``R`` (k, n) of one window (m).

    The largest relative L1 distance of any snapshot from the last one:
    max_k (Σ|R_k − R_end| + Σ|h_k − h_end|) / Σ|R_end| (:data:`STEADY_DEFINITION`);
    ``inf`` when nothing rolls at the end (R_end ≡ 0: no steady flow to measure).
    """
    h, R = np.asarray(h, dtype=float), np.asarray(R, dtype=float)
    scale = float(np.sum(np.abs(R[-1])))
    if not scale > 0.0:
        return math.inf
    with np.errstate(over="ignore"):  # a run that blew up: an infinite residual
        dist = np.sum(np.abs(R - R[-1]), axis=1) + np.sum(np.abs(h - h[-1]), axis=1)
        return float(dist.max() / scale)


def solve_steady(case: Case, *, tol=None, window=None, max_windows=None, t_max=None,
                 scheme=DEFAULT_SCHEME, cfl=None, progress=False) -> Result:
    """Run ``case`` to its measured steady state; the steady state is ``[-1]``.

    The drum (:func:`solve_steady_profile`: the profile stops moving; tolerance
    :data:`STEADY_TOL`, an error when not reached) or the open heap
    (:func:`solve_steady_outflow`: the outflow at the foot equals the inflow and the
    layer stops moving; tolerance :data:`OUTFLOW_TOL`; not reached within the budget is
    a result with ``info["steady"]["reached"]`` False). Either way ``info["steady"]``
    carries ``reached``, ``criterion`` (text), ``figure`` (the value the criterion
    measured over the last window), ``tolerance`` and ``t`` (s, the time reached, None
    when not). ``t_max`` (s): the heap's budget of simulated time besides ``max_windows``.
    """
    if "outflow_window" in case.info:
        return solve_steady_outflow(case, tol=OUTFLOW_TOL if tol is None else tol,
                                    window=window, t_max=t_max, scheme=scheme, cfl=cfl,
                                    progress=progress,
                                    max_windows=OUTFLOW_MAX_WINDOWS if max_windows is None
                                    else max_windows)
    if t_max is not None:
        raise ContinuumError(f"case {case.name!r}: t_max is the heap's budget; the drum's is "
                             "max_windows")
    return solve_steady_profile(case, tol=STEADY_TOL if tol is None else tol, window=window,
                                max_windows=STEADY_MAX_WINDOWS if max_windows is None
                                else max_windows, scheme=scheme, cfl=cfl, progress=progress)


def solve_steady_profile(case: Case, *, tol=STEADY_TOL, window=None,
                         max_windows=STEADY_MAX_WINDOWS, scheme=DEFAULT_SCHEME, cfl=None,
                         progress=False) -> Result:
    """Run a steady case (the drum) until its profile stops moving; the steady state is ``[-1]``.

    The run goes window by window (``window`` in s, default the case's
    ``info["steady_window"]``, which spans its slowest oscillation) with
    :data:`STEADY_SNAPSHOTS` snapshots each, and stops at the end of the first
    window whose :func:`steady_residual` is below ``tol``: every snapshot of that
    window lies within ``tol`` (relative L1) of the final profile. The Result holds
    the state at t = 0 and at the end of each window; ``info["steady"]`` the
    criterion, the residual of each window and the time it was reached (the keys of
    :func:`solve_steady`, ``figure`` the last residual, and ``tol``, ``residual``,
    ``residuals``, ``window``, ``definition``).
    ContinuumError when it is not reached within ``max_windows`` windows, or when
    nothing rolls (a model that cannot start a flow from the initial state).
    """
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and 0 < tol < 1):
        raise ContinuumError(f"the steady tolerance must be in (0, 1), got {tol!r}")
    window = case.info.get("steady_window") if window is None else window
    if not (isinstance(window, (int, float)) and math.isfinite(window) and window > 0):
        raise ContinuumError(f"case {case.name!r} has no steady window; give one in s")
    if isinstance(max_windows, bool) or not isinstance(max_windows, int) or max_windows < 1:
        raise ContinuumError(f"max_windows must be an integer >= 1, got {max_windows!r}")
    check_memory(case, steady=True)
    check_can_flow(case)
    solver = make_solver(case.model, case.params, case.boundary, scheme=scheme, cfl=cfl,
                    small_slope=case.small_slope, source=case.source)
    state = case.initial.copy()
    n = case.grid.n
    hs, Rs, ths, ts, residuals = [state.h], [state.R], [solver.theta(state)], [0.0], []
    bar = _progress(max_windows * window, progress, f"{case.name} ({case.model}) to steady")
    start = _time.perf_counter()
    reached = False
    try:
        for _ in range(max_windows):
            snap_h, snap_R = np.empty((STEADY_SNAPSHOTS, n)), np.empty((STEADY_SNAPSHOTS, n))
            t0 = state.t
            for k in range(STEADY_SNAPSHOTS):   # the bar moves at every snapshot (H1)
                state = solver.advance(state, t0 + window * (k + 1) / STEADY_SNAPSHOTS)
                snap_h[k], snap_R[k] = state.h, state.R
                if bar:
                    bar.update(window / STEADY_SNAPSHOTS)
            residuals.append(steady_residual(snap_h, snap_R))
            hs.append(state.h)
            Rs.append(state.R)
            ths.append(solver.theta(state))
            ts.append(state.t)
            if not np.any(state.R > DEAD_LAYER * case.params.d):
                raise ContinuumError(
                    f"{case.name} ({case.model}): nothing rolls at t = {state.t:.4g} s (R < "
                    f"{DEAD_LAYER:g} d everywhere, the slope reaches "
                    f"{math.degrees(float(np.max(solver.theta(state)))):.3g} deg): this model "
                    "cannot start or keep a flow from this state")
            if residuals[-1] < tol:
                reached = True
                break
    finally:
        if bar:
            bar.close()
    if not reached:
        raise ContinuumError(
            f"{case.name} ({case.model}): not steady after {state.t:.4g} s ({max_windows} "
            f"windows of {window:.4g} s): the profile still moves by {residuals[-1]:.3g} "
            f"(relative L1) within a window, above the tolerance {tol:g}")
    wall = _time.perf_counter() - start
    t = np.array(ts)
    h, R, theta = np.array(hs), np.array(Rs), np.array(ths)
    h_ex = R_ex = None
    if case.exact is not None:
        pairs = [case.exact(case.grid.x, float(tk)) for tk in t]
        h_ex, R_ex = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    info = dict(case.info, steady=dict(
        reached=True, t=float(t[-1]), tol=float(tol), window=float(window),
        residual=float(residuals[-1]), residuals=[float(r) for r in residuals],
        snapshots_per_window=STEADY_SNAPSHOTS, definition=STEADY_DEFINITION, unit="s",
        criterion=f"{STEADY_DEFINITION} < tolerance", figure=float(residuals[-1]),
        tolerance=float(tol)))
    return Result(case=case.name, model=case.model, scheme=solver.scheme.name, cfl=solver.cfl,
                  small_slope=case.small_slope, params=case.params, t=t, x=case.grid.x, h=h,
                  R=R, theta=theta, h_exact=h_ex, R_exact=R_ex, steps=state.steps,
                  wall_time=wall, mass_error=solver.mass_budget(case.initial, state),
                  info=info, description=case.description + ", run to its steady state")


#: |outflow/inflow − 1| and the layer's movement allowed over the last window of a heap
OUTFLOW_TOL = 0.01
#: windows a heap may take before it is returned as not steady
OUTFLOW_MAX_WINDOWS = 40
#: the heap's default budget of simulated time, in its ``info["fill_time"]``
OUTFLOW_BUDGET_FILLS = 50.0

OUTFLOW_DEFINITION = ("over the last window W: |outflow at the foot / inflow Q·W − 1| and "
                      "max over the snapshots of (||R_k - R_end||_1 + ||h_k - h_end||_1) / "
                      "||R_end||_1; figure = the larger of the two")


def _heap_window(case, state, window):
    """A heap's window (s): ``window``, else the longer of the case's crossing time
    ``info["outflow_window"]`` and the layer's residence time ΣR·dx/Q (the time its
    content takes to be renewed)."""
    if window is not None:
        return float(window)
    return max(float(case.info["outflow_window"]),
               float(np.sum(state.R) * state.grid.dx) / float(case.info["Q"]))


def solve_steady_outflow(case: Case, *, tol=OUTFLOW_TOL, window=None,
                         max_windows=OUTFLOW_MAX_WINDOWS, t_max=None, scheme=DEFAULT_SCHEME,
                         cfl=None, progress=False) -> Result:
    """Run an open heap fed at Q until what leaves at its foot is what enters at its top.

    Window by window (``window`` in s, default :func:`_heap_window`, re-evaluated at the
    start of each window) with :data:`STEADY_SNAPSHOTS` snapshots each; steady at the
    end of the first window whose outflow through the open foot (the time integral of
    the foot's flux over the window) is Q·W within ``tol`` relative, and whose
    :func:`steady_residual` (the layer and the bed stop moving) is below ``tol``
    (:data:`OUTFLOW_DEFINITION`). The budget is ``max_windows`` windows and ``t_max``
    (s, simulated; default :data:`OUTFLOW_BUDGET_FILLS` times the case's
    ``info["fill_time"]``, the windows growing with the layer): not steady within it is not an
    error, the Result is the last state with ``info["steady"]["reached"]`` False,
    ``t`` None and ``figure`` the last window's. ``info["steady"]`` also holds
    ``imbalance`` and ``residual`` (the last window's), their lists per window, the
    windows' ends ``t_windows`` and ``t_end`` (s, where the run stopped), and the drum's
    ``tol``, ``window`` (the last one, s) and ``definition``. The Result
    holds the state at t = 0 and at the end of each window.
    """
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and 0 < tol < 1):
        raise ContinuumError(f"the steady tolerance must be in (0, 1), got {tol!r}")
    if window is not None and not (isinstance(window, (int, float)) and math.isfinite(window)
                                   and window > 0):
        raise ContinuumError(f"the window must be a positive number of s, got {window!r}")
    if isinstance(max_windows, bool) or not isinstance(max_windows, int) or max_windows < 1:
        raise ContinuumError(f"max_windows must be an integer >= 1, got {max_windows!r}")
    if t_max is not None and not (isinstance(t_max, (int, float)) and t_max > 0):
        raise ContinuumError(f"t_max must be a positive number of s or None, got {t_max!r}")
    Q = float(case.info["Q"])
    if t_max is None:
        t_max = OUTFLOW_BUDGET_FILLS * float(case.info["fill_time"])
    cases_check_memory(case.grid.n, 2 * STEADY_SNAPSHOTS + 5 * (max_windows + 1))
    check_can_flow(case)
    solver = make_solver(case.model, case.params, case.boundary, scheme=scheme, cfl=cfl,
                    small_slope=case.small_slope, source=case.source)
    state = case.initial.copy()
    n = case.grid.n
    hs, Rs, ths, ts = [state.h], [state.R], [solver.theta(state)], [0.0]
    imbalances, residuals = [], []
    bar = _progress(t_max, progress, f"{case.name} ({case.model}) to steady")
    start = _time.perf_counter()
    reached = False
    try:
        for _ in range(max_windows):
            w = _heap_window(case, state, window)
            w = min(w, t_max - state.t)
            t0, foot0 = state.t, state.flux_foot
            snap_h, snap_R = np.empty((STEADY_SNAPSHOTS, n)), np.empty((STEADY_SNAPSHOTS, n))
            for k in range(STEADY_SNAPSHOTS):
                state = solver.advance(state, t0 + w * (k + 1) / STEADY_SNAPSHOTS)
                snap_h[k], snap_R[k] = state.h, state.R
                if bar:
                    bar.update(w / STEADY_SNAPSHOTS)
            imbalances.append(abs(-(state.flux_foot - foot0) / (Q * (state.t - t0)) - 1.0))
            residuals.append(steady_residual(snap_h, snap_R))
            hs.append(state.h)
            Rs.append(state.R)
            ths.append(solver.theta(state))
            ts.append(state.t)
            if imbalances[-1] < tol and residuals[-1] < tol:
                reached = True
                break
            if state.t >= t_max * (1 - 1e-12):
                break
    finally:
        if bar:
            bar.close()
    wall = _time.perf_counter() - start
    figure = max(imbalances[-1], residuals[-1])
    info = dict(case.info, steady=dict(
        reached=reached, criterion=OUTFLOW_DEFINITION + " < tolerance",
        figure=float(figure), tolerance=float(tol), t=float(state.t) if reached else None,
        t_end=float(state.t), imbalance=float(imbalances[-1]), residual=float(residuals[-1]),
        imbalances=[float(v) for v in imbalances], residuals=[float(v) for v in residuals],
        t_windows=[float(v) for v in ts[1:]], snapshots_per_window=STEADY_SNAPSHOTS,
        max_windows=max_windows, t_max=float(t_max), unit="s", tol=float(tol),
        window=float(ts[-1] - ts[-2]), definition=OUTFLOW_DEFINITION))
    suffix = ", run to its steady outflow" if reached else ", stopped before its steady outflow"
    return Result(case=case.name, model=case.model, scheme=solver.scheme.name, cfl=solver.cfl,
                  small_slope=case.small_slope, params=case.params, t=np.array(ts),
                  x=case.grid.x, h=np.array(hs), R=np.array(Rs), theta=np.array(ths),
                  h_exact=None, R_exact=None, steps=state.steps, wall_time=wall,
                  mass_error=solver.mass_budget(case.initial, state), info=info,
                  description=case.description + suffix)


def solve(case, calibration=None, *, model=None, scheme=DEFAULT_SCHEME, n_cells=None, cfl=None,
          small_slope=False, t_end=None, n_out=6, progress=False, steady=None,
          steady_tol=None, **geometry) -> Result:
    """Build the case ``case`` (a name of :data:`continuum.cases.CASES`) and run it.

    calibration: path of calibration.json, a dict, Parameters or None (defaults);
    model: a name of :data:`continuum.models.MODELS` (default per case); scheme: a
    name of :data:`continuum.solver.SCHEMES`; n_cells; cfl in (0, 1] and not above
    the scheme's limit; small_slope: θ = ∂h/∂x; t_end (s) and n_out output times.
    steady: run to the measured steady state (:func:`solve_steady`, tolerance
    ``steady_tol``, default the case's: :data:`STEADY_TOL` for the drum,
    :data:`OUTFLOW_TOL` for the heap) instead of to t_end; default: for the drum when
    no t_end is given (the heap only when asked, ``steady=True``; a dict instead of True
    passes ``max_windows``, ``t_max`` and ``window`` to :func:`solve_steady`). Returns a
    :class:`Result`.
    """
    built = case if isinstance(case, Case) else build_case(
        case, calibration, model=model, n_cells=n_cells, small_slope=small_slope, t_end=t_end,
        n_out=n_out, **geometry)
    return _solve_built(built, steady, steady_tol, t_end, scheme=scheme, cfl=cfl,
                        progress=progress)


def _solve_built(built, steady, steady_tol, t_end, **solve_kw):
    """A built case to its steady state or through its times (see :func:`solve`)."""
    if steady is None:
        steady = "steady_window" in built.info and t_end is None
    if steady:
        budget = steady if isinstance(steady, dict) else {}
        return solve_steady(built, tol=steady_tol, **budget, **solve_kw)
    return solve_case(built, **solve_kw)


def run_case(case, out_dir, calibration=None, *, force=False, **kwargs) -> Result:
    """:func:`solve`, then write ``solution.h5`` and ``solution.png`` into ``out_dir``.

    Raises FileExistsError if a result is already there and not ``force``.
    """
    from continuum import io, plot

    out_dir = Path(out_dir)
    targets = [out_dir / SOLUTION, out_dir / FIGURE]
    solve_kw = {k: kwargs.pop(k) for k in ("scheme", "cfl", "progress") if k in kwargs}
    steady, steady_tol = kwargs.pop("steady", None), kwargs.pop("steady_tol", None)
    built = case if isinstance(case, Case) else build_case(case, calibration, **kwargs)
    from continuum.solver import check_cfl, get_scheme
    scheme = get_scheme(solve_kw.get("scheme", DEFAULT_SCHEME))
    if solve_kw.get("cfl") is not None:
        check_cfl(solve_kw["cfl"], scheme)
    if not force:
        for p in targets:
            if p.exists():
                raise FileExistsError(f"{p} exists; pass --force to overwrite it")
    result = _solve_built(built, steady, steady_tol, kwargs.get("t_end"), **solve_kw)
    out_dir.mkdir(parents=True, exist_ok=True)
    io.write_solution(targets[0], result)
    plot.plot_result(result, targets[1])
    result.files.update(solution=str(targets[0]), figure=str(targets[1]))
    return result
