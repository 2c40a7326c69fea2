"""The continuum part of the stability map: CFL numbers, grids and parameter extremes.

For each scheme of :data:`continuum.SCHEMES`: the CFL number from 0.1 to beyond
the scheme's limit (refused above it; a probe then runs past the check), grids of
25 to 6400 cells and parameter extremes, each run classified by
:func:`continuum_point` against the exact solution (stable: finite, R ≥ 0, mass to
1e-9; accurate: L1 error of R ≤ :data:`~runs.bench.stability.report.TOL`).
"""
from __future__ import annotations

import math
import time

import numpy as np

from runs.bench.stability.report import TOL

CFLS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 2 / 3, 0.8, 0.9, 1.0, 1.2, 1.5, 2.0)
#: the cases of the CFL maps, each with its default model: the avalanche, and smooth waves
#: in both directions
CFL_CASES = ("avalanche", "waves")
GRIDS = (25, 50, 100, 200, 400, 800, 1600, 3200, 6400)
QUICK_CFLS = (0.1, 0.3, 0.5, 2 / 3, 0.9, 1.0, 1.5)
QUICK_GRIDS = (25, 100, 400, 1600)


def extremes():
    """(label, case, model, parameter changes, case keywords) of the parameter extremes."""
    import continuum
    from continuum import Parameters

    p = Parameters()
    d = p.d
    q0 = 0.5 * p.Gamma * (5 * d) ** 2
    sv = continuum.DEFAULT_MODEL
    # the layer-thickness extremes need an exchange ∝ R (the paper's BCRE law), whose
    # homogeneous growth is exponential in R
    linear = [k for k, m in continuum.MODELS.items() if m.EXCHANGE == "bcre"][0]
    lin = continuum.get_model(linear).label

    def heap(Q):  # the front half-way down (a shock): its end state is held to round-off
        c = continuum.build_case("heap", model=sv, n_cells=8, small_slope=True, Q=Q)
        return dict(Q=Q, t_end=0.5 * c.info["L"] / c.info["front_speed"])

    return [
        ("defaults (avalanche)", "avalanche", sv, {}, {}),
        ("Γ0 ×0.1", "avalanche", sv, dict(gamma0=0.1 * p.gamma0), {}),
        ("Γ0 ×10", "avalanche", sv, dict(gamma0=10 * p.gamma0), {}),
        ("θ_dyn 5°", "avalanche", sv, dict(theta_dyn=math.radians(5.0)), {}),
        ("θ_dyn 60°", "avalanche", sv, dict(theta_dyn=math.radians(60.0)), {}),
        (f"thin R: R0 = 0.01 d ({lin})", "homogeneous", linear, {}, dict(R0=0.01 * d)),
        (f"thick R: R0 = 100 d ({lin})", "homogeneous", linear, {}, dict(R0=100 * d)),
        ("heap fed ×1 (R 5 d)", "heap", sv, {}, heap(q0)),
        ("heap fed ×0.01 (R 0.5 d)", "heap", sv, {}, heap(0.01 * q0)),
        ("heap fed ×100 (R 50 d)", "heap", sv, {}, heap(100 * q0)),
    ]


def continuum_point(case, scheme, *, cfl=None, n_cells=200, model=None,
                    params=None, bypass=False, **geometry):
    """One continuum run classified: status ("stable", "unstable", "refused"), the
    relative L1 error of R at the end against the exact solution, R_min, mass error.

    ``bypass``: a CFL above the scheme's limit is not refused but run (a probe)."""
    import continuum
    from continuum import ContinuumError, Parameters, Solver
    pars = Parameters(**params) if params else None
    built = continuum.build_case(case, pars, model=model, n_cells=n_cells, small_slope=True,
                                 n_out=2, **geometry)
    row = dict(case=case, scheme=scheme, cfl=cfl, n_cells=n_cells, model=built.model)
    t0 = time.perf_counter()
    try:
        if bypass:
            sch = continuum.get_scheme(scheme)
            solver = Solver(built.model, built.params, built.boundary, scheme=sch,
                            cfl=sch.cfl_max, small_slope=True, source=built.source)
            solver.cfl = float(cfl)          # past the check: the probe
        else:
            solver = Solver(built.model, built.params, built.boundary, scheme=scheme, cfl=cfl,
                            small_slope=True, source=built.source)
    except ContinuumError as exc:
        return dict(row, status="refused", message=str(exc))
    row["cfl"] = solver.cfl
    try:
        state = solver.advance(built.initial, built.t_end, max_steps=2_000_000)
    except ContinuumError as exc:
        return dict(row, status="unstable", message=str(exc), wall_time=time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    h, R = state.h, state.R
    scale = max(float(np.nanmax(np.abs(R))) if R.size else 0.0, built.params.d)
    mass = abs(solver.mass_budget(built.initial, state)) / max(abs(built.initial.mass),
                                                              abs(state.mass), 1e-300)
    finite = bool(np.all(np.isfinite(h)) and np.all(np.isfinite(R)))
    r_min = float(np.min(R)) if finite else math.nan
    reasons = []
    if state.t < built.t_end * (1 - 1e-12):
        reasons.append("did not reach t_end")
    if not finite:
        reasons.append("not finite")
    elif r_min < -1e-12 * scale:
        reasons.append(f"R < 0 (min {r_min / built.params.d:.2g} d)")
    if not (mass <= 1e-9):
        reasons.append(f"mass error {mass:.1e}")
    err = math.nan
    if built.exact is not None and finite:
        _, R_ex = built.exact(built.grid.x, float(state.t))
        norm = float(np.sum(np.abs(R_ex)))
        err = float(np.sum(np.abs(R - R_ex)) / norm) if norm > 0 else math.nan
    return dict(row, status="unstable" if reasons else "stable", message="; ".join(reasons),
                error=err, r_min_d=r_min / built.params.d if finite else math.nan,
                mass_error=mass, steps=int(state.steps), wall_time=wall,
                accurate=bool(not reasons and math.isfinite(err) and err <= TOL))


def continuum_map(quick=False, log=print):
    """The continuum part: CFL, grid and parameter-extreme maps for every scheme."""
    import continuum

    continuum.solve("avalanche", n_cells=8, n_out=2)     # compile / load the numba cache
    cfls = QUICK_CFLS if quick else CFLS
    grids = QUICK_GRIDS if quick else GRIDS
    out = dict(case="avalanche", model=continuum.DEFAULT_MODEL, small_slope=True, cfl=[],
               grids=[],
               extremes=[], tolerance=TOL)
    for scheme, sch in continuum.SCHEMES.items():
        for case in CFL_CASES:
            model = continuum.CASES[case][1]
            rows = []
            for nu in cfls:
                r = continuum_point(case, scheme, cfl=nu, model=model)
                if r["status"] == "refused":
                    r["probe"] = continuum_point(case, scheme, cfl=nu, model=model, bypass=True)
                rows.append(dict(r, cfl=nu, cfl_max=sch.cfl_max))
            base_err = rows[0].get("error", math.nan)
            for r in rows:
                e = r.get("error", r.get("probe", {}).get("error", math.nan))
                r["error_ratio"] = e / base_err if base_err else math.nan
            out["cfl"] += rows
        for n in grids:
            out["grids"].append(continuum_point("avalanche", scheme, n_cells=n))
        for label, case, model, params, kw in extremes():
            r = continuum_point(case, scheme, model=model, params=params, **kw)
            out["extremes"].append(dict(r, label=label))
        log(f"  continuum {scheme}: CFL, grids and extremes done")
    return out
