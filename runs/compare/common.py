"""What every comparison shares: the error figures, the calibration's values, the table, figures.

Error figures, over the compared region only (each comparison states it in its file):

* L1 relative error of a thickness f: ∫|f_DEM − f_model| dX / ∫|f_model| dX;
* maximum relative error: max|f_DEM − f_model| / max|f_model|;
* angles: mean and maximum absolute difference (degrees).

A figure that cannot be computed (fewer than 3 finite points) is ``None``, which the
JSON writer stores as ``null``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from continuum import ContinuumError


def _errors(f_dem, f_model, X):
    """L1 and maximum relative errors of ``f_dem`` against ``f_model`` over X (same shapes).

    Only the points where both are finite count; fewer than 3 give ``None`` figures.
    Returns ``dict(l1_relative, max_relative, points)`` (dimensionless, count).
    """
    ok = np.isfinite(f_dem) & np.isfinite(f_model)
    if ok.sum() < 3:
        return dict(l1_relative=None, max_relative=None, points=int(ok.sum()))
    diff = np.abs(f_dem[ok] - f_model[ok])
    l1 = np.trapezoid(diff, X[ok]) / np.trapezoid(np.abs(f_model[ok]), X[ok])
    return dict(l1_relative=float(l1), max_relative=float(diff.max() / np.abs(f_model[ok]).max()),
                points=int(ok.sum()))


def _cal_value(cal, key):
    """(value, uncertainty) of ``key`` in a calibration dictionary (``None`` when absent)."""
    entry = cal.get(key) or {}
    return entry.get("value"), entry.get("uncertainty")


def _fmt(v, spec=".3g"):
    """``v`` formatted with ``spec``; "—" for ``None`` or a non-finite float."""
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def text_table(title, rows, width):
    """A terminal table: a title, then (label, DEM, model) rows in columns of ``width``."""
    w = max(len(r[0]) for r in rows)
    lines = [title, f"{'':{w}}  {'DEM':>{width}}  {'model':>{width}}"]
    lines += [f"{a:{w}}  {b:>{width}}  {c:>{width}}" for a, b, c in rows]
    return "\n".join(lines)


def _trajectory_geometry(cg_dir):
    """The DEM geometry of the trajectory coarse-grained into ``cg_dir`` (SI).

    Returns (geometry dict, observables by name) of ``cg_dir/../dem/trajectory.h5``; a
    replica's ``out/cg/replica-K`` reads ``out/dem/replica-K``, and the replicas combined
    (``out/cg`` of a run of replicas, :mod:`runs.pipeline`) the first replica's (the
    replicas differ in their seed only).
    """
    from dem import TrajectoryReader

    cg = Path(cg_dir)
    if cg.name.startswith("replica-"):
        traj = cg.parent.parent / "dem" / cg.name / "trajectory.h5"
    else:
        traj = cg.parent / "dem" / "trajectory.h5"
        if not traj.exists() and (cg.parent / "dem" / "replica-1" / "trajectory.h5").exists():
            traj = cg.parent / "dem" / "replica-1" / "trajectory.h5"
    with TrajectoryReader(traj) as tr:
        return tr.geometry, tr.observable_names and {
            name: tr.observable(name) for name in tr.observable_names}


class NotSteadyError(ContinuumError):
    """A steady comparison was handed a model profile that is not a measured steady state."""


def model_steady_state(attrs, path):
    """The steady-state record of a continuum solution (its ``info["steady"]``).

    Raises :class:`NotSteadyError` when the solution was not run to a measured steady
    state (``continuum.solve_steady``): a drum is compared only at its steady state.
    """
    try:
        steady = json.loads(attrs.get("info", "{}")).get("steady")
    except (TypeError, ValueError):
        steady = None
    if not steady or not steady.get("reached"):
        raise NotSteadyError(f"{path}: the model's profile is not a measured steady state; "
                             "solve the drum with steady=True (the default without t_end)")
    return {k: steady[k] for k in ("t", "tol", "window", "residual", "definition", "unit")}


def _pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (imported only when drawing),
    with labels that do not depend on the working directory (:func:`runs.figures.pyplot`)."""
    from runs.figures import pyplot

    return pyplot()


def _save(fig, path):
    """Write ``fig`` to ``path`` atomically (:func:`runs.figures.save_figure_atomic`), close it."""
    from runs.figures import save_figure_atomic

    save_figure_atomic(fig, path)
    _pyplot().close(fig)


def default_model():
    """The continuum's default model (a solution file without a ``model`` attribute is one
    of it)."""
    from continuum import DEFAULT_MODEL

    return DEFAULT_MODEL
