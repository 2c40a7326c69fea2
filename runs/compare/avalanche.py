"""The avalanche: DEM h(x,t), R(x,t) against Saint-Venant started from the DEM's own pile.

Two stages of :mod:`runs.pipeline` for an avalanche scene:

* :func:`continuum_stage` reads the coarse-grained fields (``fields.h5``) and the
  drum's calibration (Γ0, θ_dyn = θ_n, v_up = g/(Γ0·cos²θ_dyn)), and solves the
  Saint-Venant avalanche (:func:`continuum.build_case`, exact-angle form
  θ = arctan ∂h/∂x) started from the DEM's own static height h(x) at the tilt,
  R = 0, open foot h(0) = 0 at x = 0 and a wall at the top of the pile, with one
  output at every DEM frame after the tilt; writes ``solution.h5``
  (:func:`continuum.write_solution`) and ``solution.png``.
* :func:`compare` puts the two side by side on the DEM's grid and frames and
  writes ``comparison.json``, ``comparison.png`` and ``table.txt``.

Frame and fields (both sides): the fixed frame of docs/design.md, gravity along −z
(the tilt undone by the coarse-graining), x horizontal from the open foot
(the foot, the origin of the trajectory, is a fixed point of the rotation),
uphill +x; h and R vertical thicknesses (m). In the DEM

    h(x, t) = z_s − R   (the interface z_i in a flowing column, the free
                         surface z_s in a column at rest), measured from z = 0,
                         the top of the base grains at the foot;
    R(x, t) = z_s − z_i where the coarse-graining finds a flowing layer, 0 in a
              column at rest, clipped to [0, z_s − z_base(x)] (z_base = x·tan a,
              the base's top; a failed interface fit can put z_i below it).

The top of the pile in the fixed frame is L_eff = L·cos θ_eff / cos α (the
surface point at the wall of a pile of angle α tilted by θ_eff − α), the
continuum's length.

Definitions (stated in ``comparison.json`` too):

* smoothing: R and h (DEM and model alike, on the same grid and frames) are
  running medians over a time window of ``SMOOTH_TAU`` τ (τ = √(d/g)) centred on
  each frame, then over ``SMOOTH_X_D`` d in x: a single frame's kernel field of a
  2-3 d layer is noisy, and a failed interface fit gives outliers of tens of d
  that a median, unlike a mean, ignores;
* region: REGION = (0.1, 0.9) × L_eff from the foot (the foot, where grains
  leave over the edge, and the corner by the wall are left out);
* times: every DEM frame from the tilt to the end of the record (t − t_tilt);
* errors (space-time, over the region and times): L1 relative
  Σ_t ∫|f_DEM − f_model| dx / Σ_t ∫|f_model| dx and maximum relative
  max|f_DEM − f_model| / max|f_model| (f = R, h, and the erosion depth
  h(x, 0) − h(x, t)); per-frame values at a few stated times too
  (:func:`runs.compare.common._errors`);
* R_max: the largest smoothed R over the region and times;
* front: the static front x_f(t) that relaxes the slope to θ_n runs uphill; its
  position is the length of the relaxed zone, x_f = x_lo + Δx·#{columns of the
  region whose slope (a difference of the smoothed h over ``FRONT_SPAN_D`` d, at
  most a third of the region) is below θ_mid}, θ_mid = (θ_0 + θ_n)/2 (θ_0 the
  initial slope fitted over the region, θ_n the calibration's): a count, so a
  few noisy columns move it by a few Δx only; the front speed is the slope of a straight-line fit (with its
  standard error) of the running maximum of x_f(t) over the frames where it lies
  within ``FRONT_FIT`` of its rise, before it first reaches the upper bound.

Replicas (:mod:`runs.pipeline`, ``run.replicas`` = R > 1): each replica's avalanche is
compared with the model started from its own pile (``out/continuum/replica-K``,
``out/report/replica-K``), and :func:`combine_replicas` gives the mean and standard
error over the R replicas of each figure (:data:`REPLICA_FIGURES`) and of the DEM's own
observables (:func:`dem_measures`): a transient has no time blocks, so the error is
the replicas' scatter, s/√R.

Exact reference (docs/design.md, "Exact solutions"): on a straight slope θ_0 = θ_n + δθ
the Saint-Venant avalanche has R_max = (g/Γ²)·[√(1 + 2Γ²·δθ·L/g) − 1] and, in the
exact-angle form, a front at v_up·δθ/(tan θ_0 − tan θ_n); both are given beside
the measured values, for the DEM's fitted δθ and L_eff.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from runs.compare.common import (_cal_value, _errors, _fmt, _pyplot, _save, default_model,
                                 _trajectory_geometry, text_table)
from runs.stages import write_json_atomic

#: the compared part of the slope, from the foot, in units of L_eff
REGION = (0.1, 0.9)
#: running-median window in time (τ) and in x (d)
SMOOTH_TAU = 3.0
SMOOTH_X_D = 1.0
#: part of the region the front must be inside for the front-speed fit
FRONT_FIT = (0.1, 0.9)
#: span (d) of the difference that gives the local slope for the front (at most a third
#: of the region): the grain-scale roughness of a DEM pile's h is ~0.3 d
FRONT_SPAN_D = 8.0
#: model cells per grain diameter (default)
CELLS_PER_D = 4
#: the rolling thickness (d) above which a column counts as flowing, for the onset and stop
#: times of :func:`threshold_fronts` (the default), and the thresholds of its sensitivity:
#: the smoothed DEM R of a pile at rest is below 0.3 d, its flowing layer 5-25 d thick
FRONT_R_THRESHOLD_D = 1.0
FRONT_R_THRESHOLDS_D = (0.5, 1.0, 2.0)


# --------------------------------------------------------------------------- DEM fields
def dem_fields(fields, geo):
    """The DEM's h(x, t), R(x, t) (m, shape (t, x)) in the fixed frame, see module doc."""
    layer = fields.layer or {}
    z_s = np.asarray(layer["z_s"], dtype=float)
    R = np.asarray(layer["R"], dtype=float)
    tilt = -float(geo.get("gravity_angle", 0.0))
    z_base = fields.x * math.tan(tilt)
    have = np.isfinite(z_s)
    with np.errstate(invalid="ignore"):
        R = np.where(have & np.isfinite(R), R, np.where(have, 0.0, np.nan))
        R = np.clip(R, 0.0, np.maximum(z_s - z_base, 0.0))
    return z_s - R, R


def effective_length(geo):
    """L_eff (m): the horizontal extent of the tilted pile's surface, foot to wall."""
    L = float(geo["base_length"])
    return L * math.cos(float(geo["effective_angle"])) / math.cos(float(geo["pile_angle"]))


def tilt_index(t, geo):
    """Index of the DEM frame at the tilt (the first at or after it, within 1e-9 s)."""
    k = int(np.searchsorted(t, float(geo.get("tilt_time", t[0])) - 1e-9))
    if k >= len(t):
        raise ValueError("no DEM frame after the tilt")
    return k


def running_median(f, t, x, window_t, window_x):
    """Running median of f (t, x) over ``window_t`` (s) centred in time, then ``window_x`` (m).

    NaN entries are ignored (a window of NaN stays NaN). Returns a new array.
    """
    import warnings

    f = np.asarray(f, dtype=float)
    out = np.empty_like(f)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows
        lo = np.searchsorted(t, t - window_t / 2, side="left")
        hi = np.searchsorted(t, t + window_t / 2, side="right")
        for k in range(len(t)):
            out[k] = np.nanmedian(f[lo[k]:max(hi[k], lo[k] + 1)], axis=0)
        if window_x > 0 and len(x) > 1:
            half = max(0, int(round(window_x / (x[1] - x[0]) / 2)))
            if half:
                pad = np.pad(out, ((0, 0), (half, half)), constant_values=np.nan)
                win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1, axis=1)
                out = np.nanmedian(win, axis=-1)
    return out


# --------------------------------------------------------------------------- continuum
def continuum_stage(cg_dir, cal_file, out_dir, *, scene=None, model=None,
                    n_cells=None, scheme=None, cfl=None, small_slope=False, figure=True):
    """Solve the avalanche from the DEM's own h(x) at the tilt; write ``solution.h5``.

    The pile (:func:`dem_pile`) is handed to :func:`solve_from_pile`; the result
    goes to ``out_dir/solution.h5`` (:func:`continuum.write_solution`, t from
    the tilt, ``info`` holding t_tilt, L_eff, θ0, δθ) and ``solution.png``.
    Returns a JSON-able summary.
    """
    import continuum

    x, h0, times, geo, t_tilt = dem_pile(cg_dir)
    params = continuum.load_calibration(cal_file)
    res = solve_from_pile(x, h0, times, params, effective_length(geo), model=model,
                          n_cells=n_cells, scheme=scheme, cfl=cfl, small_slope=small_slope)
    res.info["t_tilt"] = t_tilt
    out_dir = Path(out_dir)
    continuum.write_solution(out_dir / "solution.h5", res)
    if figure:
        continuum.plot_result(res, out_dir / "solution.png")
    i = res.info
    return dict(steps=res.steps, wall_time=res.wall_time, mass_error=res.mass_error,
                model=res.model, scheme=res.scheme, n_cells=len(res.x), L_eff=i["L_eff"],
                t_tilt=t_tilt, theta0_deg=math.degrees(i["theta0"]),
                dtheta_deg=math.degrees(i["dtheta"]), small_slope=small_slope,
                R_max_model=float(np.max(res.R)), R_max_straight_slope=i["R_max"])


def dem_pile(cg_dir):
    """The DEM's pile at the tilt: (x (m), h0 (m), times (s from the tilt), geometry, t_tilt).

    h0 is the DEM's h (:func:`dem_fields`) of the frame at the tilt, a running
    median over ``SMOOTH_X_D`` d, NaN where the column holds no grain; ``times``
    are the frames from the tilt on, the first 0.
    """
    from coarse_grain import read_fields

    fields = read_fields(cg_dir)
    geo, _ = _trajectory_geometry(cg_dir)
    h_dem, _ = dem_fields(fields, geo)
    k0 = tilt_index(fields.t, geo)
    h0 = running_median(h_dem[k0:k0 + 1], fields.t[k0:k0 + 1], fields.x, 0.0,
                        SMOOTH_X_D * float(geo["d"]))[0]
    times = fields.t[k0:] - fields.t[k0]
    times[0] = 0.0
    return fields.x, h0, times, geo, float(fields.t[k0])


def solve_from_pile(x, h0, times, params, L, *, model=None, n_cells=None,
                    scheme=None, cfl=None, small_slope=False):
    """The continuum avalanche on [0, L] from the static height h0(x), R = 0, output at ``times``.

    x, h0 (m): the pile (NaN entries ignored), interpolated onto the cell centres;
    times (s, increasing, from 0); params: :class:`continuum.Parameters`; L (m);
    ``n_cells`` (default ``CELLS_PER_D`` per d). Open foot h(0) = 0, a wall at L
    (the avalanche case of :func:`continuum.build_case`), exact-angle form unless ``small_slope``.
    ``info`` of the result: L_eff, θ0 (the slope fitted over REGION), δθ = θ0 − θ_n,
    and the straight-slope R_max and front speed of that δθ (docs/design.md).
    Returns a :class:`continuum.Result`.
    """
    import continuum
    from continuum import DEFAULT_SCHEME, analytic

    x = np.asarray(x, dtype=float)
    h0 = np.asarray(h0, dtype=float)
    times = np.asarray(times, dtype=float)
    ok = np.isfinite(h0)
    d = params.d
    m = continuum.get_model(model or continuum.DEFAULT_MODEL)
    model = m.name
    theta_n = m.theta_n(params)
    theta0 = initial_angle(x[ok], h0[ok], L)
    dtheta = theta0 - theta_n
    n = int(n_cells) if n_cells else max(50, int(round(CELLS_PER_D * L / d)))
    case = continuum.build_case("avalanche", params, model=model, L=L,
                                dtheta_deg=max(math.degrees(dtheta), 0.1), n_cells=n,
                                small_slope=small_slope, t_end=float(times[-1]),
                                n_out=len(times))
    initial = continuum.State(case.grid, np.interp(case.grid.x, x[ok], h0[ok]), np.zeros(n), 0.0)
    straight = dtheta > 0
    c = analytic.avalanche_front_speed(theta_n=theta_n, dtheta=dtheta, v_up=params.v_up,
                                       small_slope=small_slope) if straight else 0.0
    info = dict(case.info, source="a given static pile h0(x) (the DEM's at the tilt)", L_eff=L,
                theta0=theta0, dtheta=dtheta, theta_n=theta_n, small_slope=small_slope,
                R_max=rmax_straight_slope(L=L, dtheta=dtheta, Gamma=params.Gamma,
                                          v_up=params.v_up, c=c) if straight else 0.0,
                R_max_small_slope=analytic.avalanche_rmax_saint_venant(
                    L=L, dtheta=dtheta, Gamma=params.Gamma, g=params.g) if straight else 0.0,
                front_speed=c)
    if m.EXCHANGE != "saturated":  # the straight-slope estimates are the paper's saturated laws
        info.update(R_max=math.nan, R_max_small_slope=math.nan, front_speed=math.nan)
    case = dataclasses.replace(case, initial=initial, times=times, t_end=float(times[-1]),
                               exact=None, info=info,
                               description=f"avalanche from a given pile, L_eff = {L:.4g} m, "
                                           f"theta0 = {math.degrees(theta0):.3g} deg")
    return continuum.solve_case(case, scheme=scheme or DEFAULT_SCHEME, cfl=cfl)


def rmax_straight_slope(*, L, dtheta, Gamma, v_up, c):
    """Largest R (m) of the Saint-Venant avalanche on a straight slope, front speed c (m/s).

    Ahead of the front R = min(E·t, √(2E·(L − x)/Γ)), E = v_up·δθ; the front, at
    x = c·t, carries the largest R where both meet: E·t*²·Γ/2 + c·t* = L, so
    R_max = E·t* = [√(c² + 2E·Γ·L) − c]/Γ. With c = v_up = g/Γ (small slopes) this
    is docs/design.md's (g/Γ²)·[√(1 + 2Γ²·δθ·L/g) − 1]; the exact-angle front is
    slower, c = v_up·δθ/(tan θ0 − tan θ_n), and R_max larger. Both grow as √(2E·L/Γ) for
    large L.
    """
    E = v_up * dtheta
    return (math.sqrt(c * c + 2.0 * E * Gamma * L) - c) / Gamma


def front_threshold(x, h_last, L, theta0, theta_n):
    """The slope (rad) below which a column counts as relaxed: halfway from θ0 to the
    final slope, that of the least-squares line through the last frame ``h_last`` (as
    :func:`initial_angle`); θ_n in its place when fewer than 3 columns are finite."""
    ok = np.isfinite(h_last)
    final = initial_angle(x[ok], h_last[ok], L) if ok.sum() >= 3 else theta_n
    return 0.5 * (theta0 + final)


def initial_angle(x, h, L):
    """Slope angle (rad) of the least-squares line through h(x) over REGION × L."""
    sel = (x >= REGION[0] * L) & (x <= REGION[1] * L) & np.isfinite(h)
    if sel.sum() < 3:
        raise ValueError("the initial pile has fewer than 3 columns in the compared region")
    return math.atan(np.polyfit(x[sel], h[sel], 1)[0])


# --------------------------------------------------------------------------- measures
def front_positions(h, x, theta_mid, span):
    """x_f(t) (m): the relaxed length x[0] − Δx/2 + Δx·#{columns with slope < ``theta_mid``}.

    The slope of each column is arctan[(h(x + span/2) − h(x − span/2))/span], a
    difference over ``span`` (m) that averages the grain-scale roughness of h;
    columns within span/2 of the ends have none and count as not relaxed.
    Returns (x_f (t,), slope angles (t, x)).
    """
    dx = float(x[1] - x[0])
    k = max(1, int(round(span / dx / 2)))
    th = np.full(h.shape, np.nan)
    with np.errstate(invalid="ignore"):
        th[:, k:-k] = np.arctan((h[:, 2 * k:] - h[:, :-2 * k]) / (x[2 * k:] - x[:-2 * k]))
        relaxed = th < theta_mid
    return x[0] - dx / 2 + dx * np.sum(relaxed, axis=1), th


def front_speed(t, xf):
    """Speed (m/s) of the uphill front from x_f(t): (speed, standard error, frames used).

    The front only runs uphill, so its running maximum x_f*(t) is fitted with a
    straight line over the frames, before it first reaches 90 % of its rise, where
    it lies between ``FRONT_FIT`` of its rise x_f*(0) → max x_f* (the start and the
    arrival, where the count saturates, are left out).
    """
    xs = np.maximum.accumulate(np.where(np.isfinite(xf), xf, -np.inf))
    a, b = xs[0], xs[-1]
    if not (np.isfinite(a) and b > a):
        return None, None, 0
    lo, hi = a + FRONT_FIT[0] * (b - a), a + FRONT_FIT[1] * (b - a)
    arrival = int(np.argmax(xs >= hi))
    sel = np.zeros(len(t), bool)
    sel[:arrival + 1] = True
    sel &= (xs >= lo) & (xs <= hi)
    if sel.sum() < 3:   # a front faster than the frames: bracket it by the two frames
        k1 = int(np.argmax(xs >= lo))
        dt = t[arrival] - t[max(k1 - 1, 0)]
        return (float((xs[arrival] - xs[max(k1 - 1, 0)]) / dt) if dt > 0 else None), None, \
            int(sel.sum())
    (c, _), cov = np.polyfit(t[sel], xs[sel], 1, cov=True) if sel.sum() > 3 else \
        (np.polyfit(t[sel], xs[sel], 1), np.full((2, 2), np.nan))
    err = float(math.sqrt(cov[0, 0])) if np.isfinite(cov[0, 0]) else None
    return float(c), err, int(sel.sum())


def threshold_times(R, t, threshold):
    """Onset and stop times of each column of R (t, x): (t_on (x,), t_off (x,)), s.

    t_on is the first frame where R > ``threshold``, t_off the frame after the last one
    where it is (the column has stopped by then); NaN where R never exceeds it, and t_off
    NaN where it still does at the last frame (the column never stopped in the record).
    """
    above = np.asarray(R, dtype=float) > threshold   # NaN compares False
    ever = above.any(axis=0)
    first = np.argmax(above, axis=0)
    last = len(t) - 1 - np.argmax(above[::-1], axis=0)
    t_on = np.where(ever, t[first], np.nan)
    stopped = ever & (last < len(t) - 1)
    t_off = np.where(stopped, t[np.minimum(last + 1, len(t) - 1)], np.nan)
    return t_on, t_off


def _line(x, y):
    """(intercept, slope, slope's standard error, points) of the least-squares line through
    the finite points of y(x); Nones with fewer than 3 points."""
    ok = np.isfinite(y)
    n = int(ok.sum())
    if n < 3 or np.ptp(x[ok]) == 0:
        return None, None, None, n
    A = np.vstack([np.ones(n), x[ok]]).T
    coef, res, _, _ = np.linalg.lstsq(A, y[ok], rcond=None)
    resid = y[ok] - A @ coef
    s2 = float(resid @ resid) / (n - 2) if n > 2 else math.nan
    cov = s2 * np.linalg.inv(A.T @ A)
    return float(coef[0]), float(coef[1]), float(math.sqrt(cov[1, 1])), n


def threshold_fronts(x, t, R, threshold, d, g):
    """The onset and stop fronts of an avalanche: lines through its threshold times.

    x (m, the region), t (s from the tilt), R (t, x) smoothed (m), threshold (m). The
    onset time t_on(x) and stop time t_off(x) of each column (:func:`threshold_times`)
    are fitted with straight lines t = a + b·x; their slopes are the fronts'
    *slownesses* b = dt/dx, reported in τ/d (τ = √(d/g)): 1/b is the front's speed in
    √(g·d), + uphill. A slowness near 0 is a front faster than the frames can tell (the
    whole slope at once), which a speed could not state. Returns a dict: ``onset_slowness``,
    ``onset_slowness_err``, ``stop_slowness``, ``stop_slowness_err`` (τ/d), ``stop_time_tau``
    (the stop line at the region's middle, τ), ``onset_columns``, ``stop_columns``,
    ``threshold_d``; None for a line through fewer than half the region's columns (or
    fewer than 3): a layer that stops on a few columns only has no stop front in the record.
    """
    tau = math.sqrt(d / g)
    t_on, t_off = threshold_times(R, t, threshold)
    # a front is a line through most of the region: fitted to fewer than half its columns
    # (a layer that flowed, or stopped, on a few columns only) it is extrapolated, not seen
    half = 0.5 * len(x)
    a_on, b_on, e_on, n_on = _line(x, t_on) if np.isfinite(t_on).sum() >= half else \
        (None, None, None, int(np.isfinite(t_on).sum()))
    a_off, b_off, e_off, n_off = _line(x, t_off) if np.isfinite(t_off).sum() >= half else \
        (None, None, None, int(np.isfinite(t_off).sum()))
    mid = 0.5 * (x[0] + x[-1])

    def slow(b):
        return None if b is None else b / tau * d

    return dict(onset_slowness=slow(b_on), onset_slowness_err=slow(e_on),
                stop_slowness=slow(b_off), stop_slowness_err=slow(e_off),
                stop_time_tau=None if b_off is None else (a_off + b_off * mid) / tau,
                onset_columns=n_on, stop_columns=n_off, threshold_d=threshold / d)


def space_time_errors(f_dem, f_model, x, t):
    """L1 and maximum relative errors over all (t, x) of the arrays (t, x)."""
    ok = np.isfinite(f_dem) & np.isfinite(f_model)
    if ok.sum() < 3:
        return dict(l1_relative=None, max_relative=None, points=int(ok.sum()))
    diff = np.where(ok, np.abs(f_dem - f_model), 0.0)
    ref = np.where(ok, np.abs(f_model), 0.0)
    num = float(np.sum(np.trapezoid(diff, x, axis=1)))
    den = float(np.sum(np.trapezoid(ref, x, axis=1)))
    mx = float(ref.max())
    return dict(l1_relative=num / den if den > 0 else None,
                max_relative=float(diff.max()) / mx if mx > 0 else None, points=int(ok.sum()))


def _peak(R, t, x):
    if not np.isfinite(R).any():
        return None, None, None
    k, i = np.unravel_index(np.nanargmax(R), R.shape)
    return float(R[k, i]), float(t[k]), float(x[i])


# --------------------------------------------------------------------------- compare
def compare(cg_dir, cont_dir, cal_file, out_dir, *, scene=None):
    """DEM against the continuum avalanche on the DEM's grid and frames (module doc)."""
    from coarse_grain import read_fields
    from continuum import read_solution

    fields = read_fields(cg_dir)
    geo, _ = _trajectory_geometry(cg_dir)
    cal = json.loads(Path(cal_file).read_text())
    sol = read_solution(Path(cont_dir) / "solution.h5")
    info = json.loads(sol["attrs"]["info"])
    d, g = float(geo["d"]), float(geo.get("g", 9.81))
    tau = math.sqrt(d / g)
    L = float(info["L_eff"])
    k0 = tilt_index(fields.t, geo)
    t = fields.t[k0:] - fields.t[k0]
    if len(sol["t"]) != len(t) or not np.allclose(sol["t"], t, atol=1e-9 + 1e-6 * t[-1]):
        raise ValueError(f"{cont_dir}: the solution's times are not the DEM's frames after the tilt")
    lo, hi = REGION[0] * L, REGION[1] * L
    sel = (fields.x >= lo) & (fields.x <= hi)
    x = fields.x[sel]
    h_dem, R_dem = (f[k0:][:, sel] for f in dem_fields(fields, geo))
    h_mod = np.array([np.interp(x, sol["x"], row) for row in sol["h"]])
    R_mod = np.array([np.interp(x, sol["x"], row) for row in sol["R"]])

    def smooth(f):
        return running_median(f, t, x, SMOOTH_TAU * tau, SMOOTH_X_D * d)

    hs_dem, Rs_dem, hs_mod, Rs_mod = smooth(h_dem), smooth(R_dem), smooth(h_mod), smooth(R_mod)
    theta_n = float(info["theta_n"])
    theta0 = float(info["theta0"])
    # each front is where its own slope has fallen halfway from θ0 to its own final
    # slope: the DEM's pile stops below the calibration's θ_n (or above it), so a
    # threshold from θ_n can sit at the DEM's θ0 and count its noise as a front
    theta_mid_dem, theta_mid_mod = (front_threshold(x, f[-1], L, theta0, theta_n)
                                    for f in (hs_dem, hs_mod))
    span = min(FRONT_SPAN_D * d, (hi - lo) / 3)
    xf_dem, _ = front_positions(hs_dem, x, theta_mid_dem, span)
    xf_mod, _ = front_positions(hs_mod, x, theta_mid_mod, span)
    c_dem, c_dem_err, n_dem = front_speed(t, xf_dem)
    c_mod, c_mod_err, n_mod = front_speed(t, xf_mod)
    fronts = {side: {f"{thr:g}": threshold_fronts(x, t, f, thr * d, d, g)
                     for thr in FRONT_R_THRESHOLDS_D}
              for side, f in (("dem", Rs_dem), ("model", Rs_mod))}
    Rmax_dem, tR_dem, xR_dem = _peak(Rs_dem, t, x)
    Rmax_mod, tR_mod, xR_mod = _peak(Rs_mod, t, x)
    # errors over the whole region × times, and per frame at a few stated times
    err_R = space_time_errors(Rs_dem, Rs_mod, x, t)
    err_h = space_time_errors(hs_dem, hs_mod, x, t)
    err_e = space_time_errors(hs_dem[0] - hs_dem, hs_mod[0] - hs_mod, x, t)
    t_flow = _flow_time(Rs_dem, t, x)
    snaps = sorted({int(np.argmin(np.abs(t - f * t_flow))) for f in (0.1, 0.25, 0.5, 0.75, 1.0)})
    per_frame = [dict(t=float(t[k]), t_tau=float(t[k] / tau),
                      R=_errors(Rs_dem[k], Rs_mod[k], x), h=_errors(hs_dem[k], hs_mod[k], x))
                 for k in snaps]
    v_up, _ = _cal_value(cal, "v_up")
    gamma0, gamma0_err = _cal_value(cal, "gamma0")
    theta_dyn_deg, theta_dyn_err = _cal_value(cal, "theta_dyn")

    def in_d(v):
        return v / d if v is not None else None

    def speed_entry(c, err, n):
        return dict(value=c, uncertainty=err, frames=n, unit="m s-1",
                    sqrt_gd=c / math.sqrt(g * d) if c is not None else None)

    result = dict(
        case="avalanche", model=sol["attrs"].get("model", default_model()),
        form="small-slope" if info.get("small_slope") else "exact-angle (theta = arctan dh/dx)",
        region=dict(x_min=lo, x_max=hi, L_eff=L, unit="m",
                    description=f"{REGION[0]:g} L_eff <= x <= {REGION[1]:g} L_eff from the open "
                                f"foot, L_eff = {L:.4g} m = {L / d:.3g} d (fixed frame)"),
        times=dict(t_tilt=float(fields.t[k0]), t_first=0.0, t_last=float(t[-1]),
                   frames=int(len(t)), t_last_tau=float(t[-1] / tau), flow_time=t_flow,
                   unit="s", description="every DEM frame from the tilt to the end of the "
                                         "record, t from the tilt; the model output at the same t"),
        smoothing=dict(kind="running median", window_tau=SMOOTH_TAU, window_x_d=SMOOTH_X_D,
                       applies_to="R and h of the DEM and of the model alike"),
        definitions=dict(
            h="DEM: z_s - R, from z = 0 at the foot (fixed frame); model: h",
            R="vertical rolling thickness; DEM: z_s - z_i in flowing columns, 0 at rest, "
              "clipped to [0, z_s - z_base]",
            R_max="largest smoothed R over the region and times",
            front=f"x_lo + dx * (columns of the region whose slope, a difference of the "
                  f"smoothed h over {span / d:.3g} d, is below theta_mid), "
                  "theta_mid = (theta0 + the final slope)/2, the DEM's and the model's own "
                  "final slope (at the last frame) for each",
            front_speed=f"slope of a line fitted to the running maximum x_f*(t) over the frames "
                        f"where it lies between {FRONT_FIT[0]:g} and {FRONT_FIT[1]:g} of its rise, "
                        "before it first reaches the upper bound",
            errors="space-time over region x times: L1 = sum_t int|f_dem - f_model| dx / "
                   "sum_t int|f_model| dx; max = max|f_dem - f_model| / max|f_model|"),
        calibration=str(cal_file),
        R=dict(err_R, unit="1"), h=dict(err_h, unit="1"),
        erosion=dict(err_e, unit="1", description="h(x, 0) - h(x, t)"),
        per_frame=per_frame,
        R_max=dict(dem=Rmax_dem, model=Rmax_mod, unit="m", dem_d=in_d(Rmax_dem),
                   model_d=in_d(Rmax_mod), dem_at=dict(t=tR_dem, x=xR_dem),
                   model_at=dict(t=tR_mod, x=xR_mod),
                   straight_slope=info.get("R_max"), straight_slope_d=in_d(info.get("R_max")),
                   straight_slope_small_slope_d=in_d(info.get("R_max_small_slope")),
                   straight_slope_description="[sqrt(c^2 + 2 E Gamma L_eff) - c]/Gamma, E = v_up "
                                              "dtheta, c the exact-angle front speed, for the "
                                              "fitted dtheta (small_slope: docs/design.md's "
                                              "(g/Gamma^2)[sqrt(1 + 2 Gamma^2 dtheta L/g) - 1])"),
        fronts=dict(fronts, threshold_d=FRONT_R_THRESHOLD_D, unit="tau/d",
                    description="lines t = a + b x through the onset times t_on(x) (R first "
                                "above the threshold) and stop times t_off(x) (R last above "
                                "it) of the smoothed R; slowness b = dt/dx in tau/d (1/b the "
                                "front speed in sqrt(g d), + uphill), stop_time_tau the stop "
                                "line at the region's middle; keyed by the threshold in d"),
        front_speed=dict(dem=speed_entry(c_dem, c_dem_err, n_dem),
                         note="the slope-count front: not a measurement on the DEM (it reads "
                              "part of the slope relaxed at the tilt and its seeds disagree "
                              "by more than their mean); the validation uses the fronts",
                         model=speed_entry(c_mod, c_mod_err, n_mod),
                         straight_slope=info.get("front_speed"),
                         v_up=v_up, unit="m s-1",
                         theta_mid_deg=dict(dem=math.degrees(theta_mid_dem),
                                            model=math.degrees(theta_mid_mod))),
        theta0=dict(value=math.degrees(theta0), unit="deg",
                    description="initial slope fitted over the region"),
        theta_n=dict(value=math.degrees(theta_n), unit="deg"),
        dtheta=dict(value=math.degrees(theta0 - theta_n), unit="deg"),
        gamma0=dict(value=gamma0, uncertainty=gamma0_err, unit="1/s"),
        theta_dyn=dict(value=theta_dyn_deg, uncertainty=theta_dyn_err, unit="deg"),
        length=dict(L=float(geo["base_length"]), L_d=float(geo["base_length"]) / d, unit="m"),
    )
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "comparison.json", result)
    _figure(x, t, tau, d, Rs_dem, Rs_mod, hs_dem, hs_mod, xf_dem, xf_mod, snaps, lo, hi,
            out_dir / "comparison.png")
    (out_dir / "table.txt").write_text(avalanche_table(result) + "\n")
    return dict(R_l1=err_R["l1_relative"], h_l1=err_h["l1_relative"],
                R_max_dem_d=result["R_max"]["dem_d"], R_max_model_d=result["R_max"]["model_d"],
                front_speed_dem=c_dem, front_speed_model=c_mod)


def _flow_time(R, t, x):
    """Time (s) after which the region-integrated R stays below 5 % of its largest value."""
    tot = np.trapezoid(np.nan_to_num(R), x, axis=1)
    if not np.any(tot > 0):
        return float(t[-1])
    above = np.flatnonzero(tot > 0.05 * tot.max())
    return float(t[min(above[-1] + 1, len(t) - 1)])


def avalanche_table(r):
    fs, fr = r["front_speed"], r["fronts"]
    k = f"{fr['threshold_d']:g}"

    def pm(e):
        return f"{_fmt(e['value'])} ± {_fmt(e['uncertainty'], '.2g')}"

    rows = [
        ("θ0 (°), fitted at the tilt", _fmt(r["theta0"]["value"]), ""),
        ("θ_n = θ_dyn (°)", "", _fmt(r["theta_n"]["value"])),
        ("R_max / d", _fmt(r["R_max"]["dem_d"]), _fmt(r["R_max"]["model_d"])),
        ("R_max / d, straight slope", "", _fmt(r["R_max"]["straight_slope_d"])),
        ("onset slowness dt_on/dx (τ/d)", _fmt(fr["dem"][k]["onset_slowness"]),
         _fmt(fr["model"][k]["onset_slowness"])),
        ("stop slowness dt_off/dx (τ/d)", _fmt(fr["dem"][k]["stop_slowness"]),
         _fmt(fr["model"][k]["stop_slowness"])),
        ("stop time at mid-slope (τ)", _fmt(fr["dem"][k]["stop_time_tau"]),
         _fmt(fr["model"][k]["stop_time_tau"])),
        ("front speed, straight slope (m/s)", "", _fmt(fs["straight_slope"])),
        ("R L1 relative error", _fmt(r["R"]["l1_relative"]), ""),
        ("R max relative error", _fmt(r["R"]["max_relative"]), ""),
        ("h L1 relative error", _fmt(r["h"]["l1_relative"]), ""),
        ("h max relative error", _fmt(r["h"]["max_relative"]), ""),
        ("erosion L1 relative error", _fmt(r["erosion"]["l1_relative"]), ""),
    ]
    tm = r["times"]
    title = (f"Avalanche: DEM against Saint-Venant from the DEM's pile, {r['form']}\n"
             f"region {r['region']['description']}; {tm['frames']} frames, 0 to "
             f"{tm['t_last_tau']:.3g} tau after the tilt; running median "
             f"{r['smoothing']['window_tau']:g} tau x {r['smoothing']['window_x_d']:g} d")
    return text_table(title, rows, 18)


def _figure(x, t, tau, d, R_dem, R_mod, h_dem, h_mod, xf_dem, xf_mod, snaps, lo, hi, path):
    plt = _pyplot()
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(snaps)))
    slope = (h_dem[0, -1] - h_dem[0, 0]) / (x[-1] - x[0]) if np.isfinite(h_dem[0]).all() else 0.0
    for c, k in zip(colors, snaps):
        ax[0, 0].plot(x / d, R_dem[k] / d, "-", color=c, label=f"t = {t[k] / tau:.3g} τ")
        ax[0, 0].plot(x / d, R_mod[k] / d, "--", color=c)
        ax[0, 1].plot(x / d, (h_dem[k] - slope * x) / d, "-", color=c)
        ax[0, 1].plot(x / d, (h_mod[k] - slope * x) / d, "--", color=c)
    ax[0, 0].set_ylabel("R / d (smoothed)")
    ax[0, 0].legend(fontsize=7)
    ax[0, 0].set_title("solid: DEM, dashed: Saint-Venant", fontsize=9)
    ax[0, 1].set_ylabel(f"(h − {slope:.3g}·x) / d")
    for a in ax[0]:
        a.set_xlabel("x / d (from the open foot)")
    ax[1, 0].plot(t / tau, xf_dem / d, "C0-", label="DEM")
    ax[1, 0].plot(t / tau, xf_mod / d, "k--", label="Saint-Venant")
    ax[1, 0].axhspan(lo / d, hi / d, color="0.93", zorder=0)
    ax[1, 0].set_ylabel("front x_f / d")
    ax[1, 0].set_xlabel("t / τ after the tilt")
    ax[1, 0].legend(fontsize=8)
    ax[1, 1].plot(t / tau, np.nanmax(R_dem, axis=1) / d, "C0-", label="DEM")
    ax[1, 1].plot(t / tau, np.nanmax(R_mod, axis=1) / d, "k--", label="Saint-Venant")
    ax[1, 1].set_ylabel("max over the region of R / d")
    ax[1, 1].set_xlabel("t / τ after the tilt")
    ax[1, 1].legend(fontsize=8)
    fig.suptitle("Avalanche: DEM against the continuum model from the same pile", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


# ---------------------------------------------------------------------- the DEM alone
def avalanche_observables(x, t, h, R, L, theta0, d, g):
    """R_max, the onset and stop fronts, final slope and outflow of a smoothed avalanche.

    (t, x) arrays on ``x``; the DEM's and every model's alike. The fronts are
    :func:`threshold_fronts` at ``FRONT_R_THRESHOLD_D`` (their slownesses in τ/d and the
    stop time in τ), and ``fronts`` holds them at every threshold of
    ``FRONT_R_THRESHOLDS_D`` (the sensitivity). The slope-count front of
    :func:`front_positions` is not among them: on the DEM's piles it reads half the slope
    relaxed at the tilt and wanders with no trend (its seeds disagree by more than their
    mean). Lengths in d.
    """
    final = initial_angle(x, h[-1], L) if np.isfinite(h[-1]).sum() >= 3 else float("nan")
    rmax, _, _ = _peak(R, t, x)
    mass = np.trapezoid(np.nan_to_num(h + R), x, axis=1)
    fronts = {f"{thr:g}": threshold_fronts(x, t, R, thr * d, d, g) for thr in FRONT_R_THRESHOLDS_D}
    main = fronts[f"{FRONT_R_THRESHOLD_D:g}"]
    # a layer still flowing at the last frame on most columns stops after it: the record's
    # end is a lower bound of its stop time (a censored value, judged as such)
    still = main["stop_time_tau"] is None and main["onset_columns"] >= 0.5 * len(x)
    return dict(R_max_d=rmax / d if rmax is not None else None,
                onset_slowness=main["onset_slowness"], stop_slowness=main["stop_slowness"],
                stop_time_tau=main["stop_time_tau"],
                stop_time_tau_lower=float(t[-1] / math.sqrt(d / g)) if still else None,
                fronts=fronts,
                final_slope_deg=math.degrees(final), outflow_d2=float(mass[0] - mass[-1]) / d ** 2)


def smooth_dem(f, t, x, d, g):
    """The running median of the comparison (``SMOOTH_TAU`` τ, ``SMOOTH_X_D`` d)."""
    return running_median(f, t, x, SMOOTH_TAU * math.sqrt(d / g), SMOOTH_X_D * d)


def dem_measures(cg_dir):
    """The DEM avalanche of ``cg_dir`` alone: (arrays, observables).

    arrays: ``x_all``, ``h0`` (the pile at the tilt), ``times`` (from the tilt), ``x``
    (the region), ``h`` and ``R`` smoothed on it; observables: ``d``, ``g``, ``L``
    (L_eff), ``theta0``, ``t_tilt`` and :func:`avalanche_observables`.
    """
    from coarse_grain import read_fields

    fields = read_fields(cg_dir)
    geo, _ = _trajectory_geometry(cg_dir)
    d, g = float(geo["d"]), float(geo.get("g", 9.81))
    L = effective_length(geo)
    x_all, h0, times, _, t_tilt = dem_pile(cg_dir)
    k0 = tilt_index(fields.t, geo)
    sel = (fields.x >= REGION[0] * L) & (fields.x <= REGION[1] * L)
    x = fields.x[sel]
    h, R = (f[k0:][:, sel] for f in dem_fields(fields, geo))
    hs, Rs = smooth_dem(h, times, x, d, g), smooth_dem(R, times, x, d, g)
    theta0 = initial_angle(x_all[np.isfinite(h0)], h0[np.isfinite(h0)], L)
    arrays = dict(x_all=x_all, h0=h0, times=times, x=x, h=hs, R=Rs)
    return arrays, dict(d=d, g=g, L=L, theta0=theta0, t_tilt=t_tilt,
                        **avalanche_observables(x, times, hs, Rs, L, theta0, d, g))


# ---------------------------------------------------------------------- replicas
#: the figures of a comparison combined over replicas: name -> (path in comparison.json)
REPLICA_FIGURES = {
    "R_l1": ("R", "l1_relative"), "h_l1": ("h", "l1_relative"),
    "erosion_l1": ("erosion", "l1_relative"),
    "R_max_dem_d": ("R_max", "dem_d"), "R_max_model_d": ("R_max", "model_d"),
    "front_speed_dem_sqrt_gd": ("front_speed", "dem", "sqrt_gd"),
    "front_speed_model_sqrt_gd": ("front_speed", "model", "sqrt_gd"),
    "theta0_deg": ("theta0", "value"), "dtheta_deg": ("dtheta", "value")}
#: the DEM's own observables combined (:func:`avalanche_observables`; runs.validate's)
REPLICA_OBSERVABLES = ("R_max_d", "onset_slowness", "stop_slowness", "stop_time_tau",
                       "final_slope_deg", "outflow_d2")


def _at(d, path):
    for k in path:
        d = d.get(k) if isinstance(d, dict) else None
    return float(d) if d is not None else math.nan


def combine_replicas(comparisons, observables, seeds, out_dir):
    """The replicas' comparisons combined: ``comparison.json``, ``table.txt``, ``comparison.png``.

    ``comparisons``: each replica's ``comparison.json`` content; ``observables``: each
    replica's :func:`dem_measures` observables; ``seeds``: theirs. Each number is the
    mean over the replicas with the standard error of their scatter
    (:func:`coarse_grain.combine.combine_estimates`, no block errors: "between
    replicas"); a number a replica does not have (no front) leaves it out, and the
    count ``n`` says how many replicas the mean is over.
    """
    from coarse_grain import combine_estimates

    def combined(values):
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v)
        e = combine_estimates(v[ok], np.full(ok.sum(), np.nan), np.zeros(ok.sum(), int))
        return dict(value=e["value"], uncertainty=e["uncertainty"], rule=e["rule"],
                    n=int(ok.sum()), per_replica=[None if not math.isfinite(x) else x for x in v])

    figures = {k: combined([_at(c, p) for c in comparisons]) for k, p in REPLICA_FIGURES.items()}
    dem = {k: combined([o.get(k) if o.get(k) is not None else math.nan for o in observables])
           for k in REPLICA_OBSERVABLES}
    first = comparisons[0]
    result = dict(
        case="avalanche", model=first.get("model"), replicas=len(seeds), seeds=list(seeds),
        rule="mean over the replicas; uncertainty: the standard error of their scatter, "
             "s/sqrt(n) (a transient: no time blocks)",
        figures=figures, dem_observables=dem,
        definitions=dict(first.get("definitions", {}),
                         dem_observables="runs.compare.avalanche.avalanche_observables of each "
                                         "replica's smoothed DEM fields (front: the slope below "
                                         "the mean of the initial and final slopes)"),
        region=first.get("region"), smoothing=first.get("smoothing"),
        calibration=first.get("calibration"),
        per_replica=[dict(replica=k, seed=s, comparison=f"replica-{k}/comparison.json")
                     for k, s in enumerate(seeds, start=1)])
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / "comparison.json", result)
    (out_dir / "table.txt").write_text(replicas_table(result) + "\n")
    _replicas_figure(result, out_dir / "comparison.png")
    return {k: v["value"] for k, v in figures.items()}


def replicas_table(r):
    """The combined comparison as a terminal table (mean ± standard error over replicas)."""
    def pm(e, scale=""):
        return f"{_fmt(e['value'])} ± {_fmt(e['uncertainty'])}{scale}" if e["n"] else "—"

    f, o = r["figures"], r["dem_observables"]
    rows = [("R_max (d)", pm(f["R_max_dem_d"]), pm(f["R_max_model_d"])),
            ("front speed (√(g d))", pm(f["front_speed_dem_sqrt_gd"]),
             pm(f["front_speed_model_sqrt_gd"])),
            ("L1 relative error of R", "", pm(f["R_l1"])),
            ("L1 relative error of h", "", pm(f["h_l1"])),
            ("initial slope (deg)", pm(f["theta0_deg"]), ""),
            ("final slope (deg)", pm(o["final_slope_deg"]), ""),
            ("outflow (d²)", pm(o["outflow_d2"]), "")]
    title = (f"avalanche, {r['replicas']} replicas (seeds {r['seeds'][0]}..{r['seeds'][-1]}), "
             f"each against {r['model']} from its own pile: mean ± s.e. over the replicas")
    return text_table(title, rows, 20)


def _replicas_figure(r, path):
    plt = _pyplot()
    pairs = (("R_max_dem_d", "R_max_model_d", "R_max (d)"),
             ("front_speed_dem_sqrt_gd", "front_speed_model_sqrt_gd", "front speed (√(g d))"))
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for ax, (a, b, label) in zip(axes, pairs):
        for k, (key, name) in enumerate(((a, "DEM"), (b, "model"))):
            e = r["figures"][key]
            vals = [v for v in e["per_replica"] if v is not None]
            ax.plot([k] * len(vals), vals, "o", alpha=0.5)
            ax.errorbar([k + 0.15], [e["value"]], yerr=[e["uncertainty"] or 0], fmt="ks", capsize=3)
        ax.set_xticks([0, 1], ["DEM", "model"])
        ax.set_ylabel(label)
    fig.suptitle(f"avalanche: {r['replicas']} replicas, mean ± s.e.")
    _save(fig, path)
