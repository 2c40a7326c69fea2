"""The avalanche comparison (runs/compare/avalanche.py): exact solutions and the chain.

Physics: the continuum stage's solver, started from a straight static slope given
as a DEM-like pile, must give back the exact Saint-Venant avalanche (docs/design.md):
R_max = [√(c² + 2E·Γ·L) − c]/Γ and an uphill front at c = v_up·δθ/(tan θ0 − tan θ_n)
(exact-angle form), measured with the comparison's own definitions. The
avalanche-small chain (with drum-small for the calibration) runs end to end.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import continuum
from continuum import analytic
from continuum.io import read_solution
from runs.compare import avalanche as ca

D = 0.002
G = 9.81
TAU = math.sqrt(D / G)
#: Γ0·√(d/g) and θ_dyn of the drum-small calibration (about)
PARAMS = continuum.Parameters(d=D, g=G, gamma0=0.17 * math.sqrt(G / D),
                              theta_dyn=math.radians(24.0))


def _straight_pile(theta0_deg, L, rng=None, noise_d=0.0):
    x = np.arange(-2 * D, L + 2 * D, 0.25 * D)       # the coarse-graining's columns
    h = math.tan(math.radians(theta0_deg)) * x
    if rng is not None:
        h = h + noise_d * D * rng.standard_normal(x.size)
    h[(x < 0) | (x > L)] = np.nan                     # no grain beyond the pile
    return x, h


@pytest.mark.parametrize("theta0_deg", [29.0, 32.0])
def test_straight_slope_gives_the_exact_avalanche(theta0_deg):
    L = 30 * D
    x, h0 = _straight_pile(theta0_deg, L)
    times = np.arange(0.0, 40 * TAU, 0.1 * TAU)
    res = ca.solve_from_pile(x, h0, times, PARAMS, L)
    info = res.info
    assert info["theta0"] == pytest.approx(math.radians(theta0_deg), abs=1e-9)
    dtheta = info["dtheta"]
    c = analytic.avalanche_front_speed(theta_n=PARAMS.theta_n, dtheta=dtheta, v_up=PARAMS.v_up,
                                       small_slope=False)
    assert info["front_speed"] == pytest.approx(c)
    # R_max of the exact solution itself, sampled finely, matches the closed form
    xs = np.linspace(0, L, 2001)
    peak = max(analytic.avalanche(xs, t, L=L, theta_n=PARAMS.theta_n, dtheta=dtheta,
                                  v_up=PARAMS.v_up, flux="quadratic", a=PARAMS.Gamma,
                                  small_slope=False)[1].max()
               for t in np.linspace(0, 2 * L / c, 400))
    assert info["R_max"] == pytest.approx(peak, rel=0.01)
    # the solver: R_max within 5 % (minmod clips the peak by ~3 % at 4 cells per d)
    assert res.R.max() == pytest.approx(info["R_max"], rel=0.05)
    # it is not the small-slope front (v_up): that one is 25-30 % faster
    assert abs(PARAMS.v_up - c) / c > 0.2
    # the front, measured as the comparison measures it, runs uphill at c within 5 %
    sel = (res.x >= ca.REGION[0] * L) & (res.x <= ca.REGION[1] * L)
    xf, _ = ca.front_positions(res.h[:, sel], res.x[sel],
                               0.5 * (info["theta0"] + info["theta_n"]), ca.FRONT_SPAN_D * D)
    speed, err, frames = ca.front_speed(res.t, xf)
    assert frames >= 10
    assert speed == pytest.approx(c, rel=0.05)
    # mass: nothing enters; what is lost left through the open foot
    assert abs(res.mass_error) < 1e-10


def test_rmax_straight_slope_reduces_to_design_formula():
    L, dth = 50 * D, math.radians(5.0)
    got = ca.rmax_straight_slope(L=L, dtheta=dth, Gamma=PARAMS.Gamma, v_up=PARAMS.v_up,
                                 c=PARAMS.v_up)
    want = analytic.avalanche_rmax_saint_venant(L=L, dtheta=dth, Gamma=PARAMS.Gamma, g=PARAMS.g)
    assert got == pytest.approx(want, rel=1e-12)
    # √L at large L
    big = [ca.rmax_straight_slope(L=ell, dtheta=dth, Gamma=PARAMS.Gamma, v_up=PARAMS.v_up,
                                  c=0.8 * PARAMS.v_up) for ell in (1e3, 4e3)]
    assert big[1] / big[0] == pytest.approx(2.0, rel=0.02)


def test_running_median_ignores_outliers():
    rng = np.random.default_rng(3)
    t = np.arange(0, 40) * 0.5 * TAU
    x = np.arange(0, 60) * 0.25 * D
    f = np.full((t.size, x.size), 2 * D)
    f[rng.integers(0, t.size, 30), rng.integers(0, x.size, 30)] = 40 * D  # failed fits
    f[:, :3] = np.nan
    out = ca.running_median(f, t, x, 3 * TAU, 1 * D)
    assert np.nanmax(np.abs(out[:, 5:-5] - 2 * D)) < 1e-12
    assert np.isnan(out[:, 0]).all()
    assert np.nanmax(f) == 40 * D                            # the input is not changed


def test_front_on_a_noisy_pile_does_not_move_without_flow():
    # a rough pile at rest: the counted front stays within a few grains of the foot
    rng = np.random.default_rng(1)
    L = 30 * D
    x, h = _straight_pile(32.0, L, rng, noise_d=0.3)
    sel = (x >= 0.1 * L) & (x <= 0.9 * L)
    hs = ca.running_median(np.tile(h, (5, 1)), np.arange(5.0), x, 0.0, D)[:, sel]
    xf, _ = ca.front_positions(hs, x[sel], math.radians(28.0), ca.FRONT_SPAN_D * D)
    assert np.all(xf - x[sel][0] < 3 * D)


@pytest.mark.slow
def test_avalanche_small_chain(shared_run):
    res = shared_run("avalanche-small")
    c = res.comparison
    assert c["case"] == "avalanche" and c["form"].startswith("exact-angle")
    r = c["region"]
    assert 0 < r["x_min"] < r["x_max"] <= r["L_eff"]
    assert c["times"]["frames"] > 50 and c["times"]["t_last"] > 0
    # every frame after the tilt is kept by the coarse-graining and matched by the model
    sol = read_solution(res.out / "continuum" / "solution.h5")
    assert len(sol["t"]) == c["times"]["frames"]
    for key in ("R", "h", "erosion"):
        for e in ("l1_relative", "max_relative"):
            assert c[key][e] is not None and np.isfinite(c[key][e]) and c[key][e] >= 0
    assert c["R_max"]["dem_d"] > 0.5 and c["R_max"]["model_d"] > 0.5
    assert c["R_max"]["straight_slope_d"] > 0
    # the onset and stop fronts of both sides, at every threshold: each side's layer
    # switches on over the region; the grains' stops within the record on most columns
    # (a stop line at mid-slope between the tilt and the last frame); a model's stop line,
    # where it has one (it may still flow at the DEM's last frame), lies within it too
    fr = c["fronts"]
    assert set(fr["dem"]) == set(fr["model"]) == {f"{t:g}" for t in ca.FRONT_R_THRESHOLDS_D}
    t_last = c["times"]["t_last_tau"]
    for side in ("dem", "model"):
        e = fr[side][f"{ca.FRONT_R_THRESHOLD_D:g}"]
        assert e["onset_slowness"] is not None and e["onset_columns"] >= 3
        if side == "dem" or e["stop_time_tau"] is not None:
            assert 0 < e["stop_time_tau"] < t_last
            assert 2 * e["stop_columns"] >= e["onset_columns"]
    assert "not a measurement" in c["front_speed"]["note"]
    assert c["smoothing"]["window_tau"] > 0 and "front" in c["definitions"]
    # the DEM pile was tilted above the drum's θ_dyn
    assert c["theta0"]["value"] > c["theta_n"]["value"]
    assert (res.out / "report" / "comparison.png").stat().st_size > 0
    assert "R_max / d" in res.table
    json.dumps(c)


def _relaxing_pile(theta0_deg, theta_end_deg, c, L, t, rng, noise_d):
    """h(t, x) of a pile whose slope falls from θ0 to θ_end behind a front x_f = c·t."""
    x = np.arange(0.0, L, 0.25 * D)
    h = np.empty((t.size, x.size))
    for k, tk in enumerate(t):
        slope = np.where(x < c * tk, math.tan(math.radians(theta_end_deg)),
                         math.tan(math.radians(theta0_deg)))
        h[k] = np.concatenate([[0.0], np.cumsum(0.5 * (slope[1:] + slope[:-1]) * np.diff(x))])
    return x, h + noise_d * D * rng.standard_normal(h.shape)


def test_front_threshold_is_the_piles_own_final_slope():
    """A DEM pile that relaxes from 22° to 17°, below the calibration's θ_n = 21.5°: the
    front halfway to its own final slope runs at the speed it was made with; halfway to
    θ_n (0.25° below θ0, within the smoothed slope's noise) the noise counts as relaxed
    columns from the first frame on, and the front's rise, and its speed, come out
    0.55-0.61 of the true one."""
    rng = np.random.default_rng(7)
    L, c = 100 * D, 0.4 * math.sqrt(G * D)
    t = np.arange(0.0, 1.2 * L / c, 0.5 * TAU)   # avalanche.flow_record_interval
    x, h = _relaxing_pile(22.0, 17.0, c, L, t, rng, noise_d=0.3)
    hs = ca.running_median(h, t, x, ca.SMOOTH_TAU * TAU, ca.SMOOTH_X_D * D)
    sel = (x >= 0.1 * L) & (x <= 0.9 * L)
    xs, hs = x[sel], hs[:, sel]
    span = ca.FRONT_SPAN_D * D
    theta0 = ca.initial_angle(xs, hs[0], L)
    mid = ca.front_threshold(xs, hs[-1], L, theta0, math.radians(21.5))
    assert math.degrees(mid) == pytest.approx(19.5, abs=0.3)
    speed, _, _ = ca.front_speed(t, ca.front_positions(hs, xs, mid, span)[0])
    assert speed == pytest.approx(c, rel=0.05)   # 0.987-1.006 c over the seeds 0-7
    old, _, _ = ca.front_speed(t, ca.front_positions(
        hs, xs, 0.5 * (theta0 + math.radians(21.5)), span)[0])
    assert old is None or abs(old / c - 1) > 0.3


def _onset_and_stop(x, t, t_on, t_off, R0, rng, noise_d):
    """R(t, x) of a layer that switches on at t_on(x), holds R0 and stops at t_off(x),
    with rising and falling ramps of 2 τ and Gaussian noise of ``noise_d`` d."""
    ramp = 2 * TAU
    up = np.clip((t[:, None] - t_on[None, :]) / ramp, 0, 1)
    down = np.clip((t_off[None, :] - t[:, None]) / ramp, 0, 1)
    return R0 * np.minimum(up, down) + noise_d * D * rng.standard_normal((t.size, x.size))


@pytest.mark.parametrize("seed", range(4))
def test_threshold_fronts_recover_a_known_onset_and_stop(seed):
    """An onset that spreads uphill at 3 √(g d) and a stop front that runs downhill at
    0.5 √(g d), on a layer of 8 d with noise of 0.3 d, smoothed as the DEM's: the fitted
    slownesses are 1/3 and −2 τ/d. The threshold times are those of the ramps' crossings,
    shifted by the same ramp fraction in every column, so the slopes are exact but for the
    noise and the frames' spacing of 0.5 τ. Measured over seeds 0-3: within 0.0015 τ/d,
    with the fit's standard error 0.0006; tolerance 0.005 τ/d (8 standard errors); the
    stop time to the frames' spacing."""
    rng = np.random.default_rng(seed)
    L = 100 * D
    x = np.arange(0.1 * L, 0.9 * L, 0.25 * D)
    t = np.arange(0.0, 400 * TAU, 0.5 * TAU)
    c_on, c_off = 3.0 * math.sqrt(G * D), 0.5 * math.sqrt(G * D)
    t_on = 5 * TAU + (x - x[0]) / c_on
    t_off = 350 * TAU - (x - x[0]) / c_off
    # smoothed as the DEM's and the models' R are (a single frame's noise of 0.3 d crosses
    # a 1 d threshold at 3.3 s.d.: hundreds of false "flowing" points in 2.6e5)
    R = ca.smooth_dem(_onset_and_stop(x, t, t_on, t_off, 8 * D, rng, 0.3), t, x, D, G)
    fr = ca.threshold_fronts(x, t, R, 1.0 * D, D, G)
    assert fr["onset_slowness"] == pytest.approx(1 / 3, abs=0.005)
    assert fr["stop_slowness"] == pytest.approx(-2.0, abs=0.005)
    mid = 0.5 * (x[0] + x[-1])
    assert fr["stop_time_tau"] == pytest.approx((350 * TAU - (mid - x[0]) / c_off) / TAU, abs=0.5)
    assert fr["onset_columns"] == fr["stop_columns"] == x.size
    # the threshold moves the lines, not their slopes (the ramps are the same everywhere)
    for thr in (0.5, 2.0):
        other = ca.threshold_fronts(x, t, R, thr * D, D, G)
        assert other["stop_slowness"] == pytest.approx(fr["stop_slowness"], abs=0.005)


def test_threshold_times_of_a_column_that_never_stops_or_never_flows():
    t = np.arange(5.0)
    R = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [2, 0, 0], [2, 0, 0]], float)
    t_on, t_off = ca.threshold_times(R, t, 1.0)
    assert t_on[0] == 1 and math.isnan(t_off[0])        # still flowing at the end
    assert t_on[1] == 2 and t_off[1] == 3               # stopped after its last frame above
    assert math.isnan(t_on[2]) and math.isnan(t_off[2])  # never flowed
    fr = ca.threshold_fronts(np.arange(3.0), t, R, 1.0, 1.0, 1.0)
    assert fr["onset_slowness"] is None and fr["onset_columns"] == 2
