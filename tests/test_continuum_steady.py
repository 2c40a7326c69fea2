"""The drum run to a measured steady state; what the continuum refuses up front.

The drum is compared with the DEM at its steady state, so the profile handed to the
comparison must be one that no longer moves: these tests check the criterion against an
independent continuation of the run, against the exact steady state, and against the
same state reached from rest; and that a state that is not steady is an error, never a
silent result.
"""
import json
import math

import numpy as np
import pytest

import continuum
from continuum.cases import build_case
from continuum.runner import STEADY_TOL, solve_steady, steady_residual
from continuum.solver import Solver
from runs.cli import main
from runs.compare import NotSteadyError, model_steady_state

# drum-small's geometry (chord half-length 12 d, Fr 2e-3 over the drum's radius) and a
# calibration of its size: Γ0·√(d/g) = 0.17, θ_dyn = 24°
D = 0.002
CAL = continuum.Parameters(d=D, gamma0=0.17 * math.sqrt(9.81 / D), theta_dyn=math.radians(24))
GEO = dict(L=12 * D, omega=0.904)


def _relative_l1_move(a, b):
    return (np.sum(np.abs(a.R - b.R)) + np.sum(np.abs(a.h - b.h))) / np.sum(np.abs(b.R))


def test_residual_is_the_largest_distance_from_the_last_snapshot():
    R = np.array([[1.0, 1.0], [2.0, 2.0], [1.5, 1.5]])
    h = np.zeros_like(R)
    h[0] = [0.3, 0.0]
    # snapshot 0: |R - R_end| = 1.0, |h - h_end| = 0.3; snapshot 1: 1.0; over |R_end| = 3
    assert steady_residual(h, R) == pytest.approx(1.3 / 3.0)
    assert steady_residual(h[-1:], R[-1:]) == 0.0
    assert steady_residual(h, np.zeros_like(R)) == math.inf  # nothing rolls: no steady flow


@pytest.mark.parametrize("model", ["saint_venant", "bcre_saturated"])
def test_drum_steady_state_does_not_move_and_is_the_exact_one(model):
    res = continuum.solve("drum", CAL, model=model, n_cells=100, **GEO)
    st = res.info["steady"]
    assert st["reached"] and st["residual"] < STEADY_TOL == st["tol"]
    assert st["window"] == pytest.approx(50 / GEO["omega"]) and res.t[-1] == st["t"]
    # independent check: one more window from the returned state, sampled as finely
    case = build_case("drum", CAL, model=model, n_cells=100, **GEO)
    solver = Solver(case.model, case.params, case.boundary, source=case.source)
    end = continuum.State(case.grid, res.h[-1], res.R[-1], res.t[-1])
    state, worst = end, 0.0
    for k in range(1, 51):
        state = solver.advance(state, end.t + st["window"] * k / 50)
        worst = max(worst, _relative_l1_move(state, end))
    assert worst < STEADY_TOL
    # and it is the exact steady state, up to the grid's error (0.1-0.4 % at 100 cells)
    l1 = np.sum(np.abs(res.R[-1] - res.R_exact[-1])) / np.sum(res.R_exact[-1])
    assert l1 < 0.01
    assert abs(res.mass_error) < 1e-12 * np.sum(np.abs(res.h[0]) + res.R[0]) * res.dx


def test_from_rest_reaches_the_same_steady_state():
    """The state depends only on the mass (the same from rest and from the exact state):
    the criterion did not stop a transient that merely paused."""
    kw = dict(model="bcre_saturated", n_cells=50, **GEO)
    a = continuum.solve("drum", CAL, start="rest", **kw)
    b = continuum.solve("drum", CAL, start="steady", **kw)
    assert a.info["steady"]["t"] > b.info["steady"]["t"]  # from rest it took longer
    assert np.sum(np.abs(a.R[-1] - b.R[-1])) / np.sum(b.R[-1]) < 2 * STEADY_TOL


def test_not_steady_is_an_error_not_a_result():
    case = build_case("drum", CAL, model="saint_venant", n_cells=50, start="rest", **GEO)
    with pytest.raises(continuum.ContinuumError, match="not steady after"):
        solve_steady(case, max_windows=1)


def test_fixed_time_still_available_and_not_accepted_as_steady(tmp_path):
    """With t_end the drum is a transient; its solution.h5 says so and the drum
    comparison refuses it."""
    res = continuum.run_case("drum", tmp_path, CAL, model="saint_venant", n_cells=50,
                             t_end=1.0, **GEO)
    assert "steady" not in res.info and res.t[-1] == pytest.approx(1.0)
    from continuum.io import read_solution

    attrs = read_solution(tmp_path / "solution.h5")["attrs"]
    with pytest.raises(NotSteadyError, match="not a measured steady state"):
        model_steady_state(attrs, "solution.h5")
    steady = continuum.run_case("drum", tmp_path / "s", CAL, n_cells=50, **GEO)
    attrs = read_solution(tmp_path / "s" / "solution.h5")["attrs"]
    got = model_steady_state(attrs, "solution.h5")
    assert got["residual"] == pytest.approx(steady.info["steady"]["residual"])


@pytest.mark.parametrize("case,kw", [("drum", dict(start="rest")), ("avalanche", {})])
def test_bcre_from_rest_cannot_flow_and_says_so(case, kw):
    with pytest.raises(continuum.ContinuumError, match="BCRE cannot start a flow"):
        continuum.solve(case, CAL, model="bcre", n_cells=20, **kw)


def test_bcre_fed_heap_still_runs():
    r = continuum.solve("heap", CAL, model="bcre", n_cells=20)
    assert r.R[-1].max() > 0


@pytest.mark.parametrize("kw,needle", [
    (dict(L=-1.0), "L must be a positive number"),
    (dict(L="a"), "L must be a finite number"),
    (dict(froude=-1e-3), "froude must be a positive number"),
    (dict(omega=float("nan")), "omega must be a finite number"),
])
def test_drum_geometry_checked_before_use(kw, needle):
    with pytest.raises(continuum.ContinuumError, match=needle):
        continuum.solve("drum", **kw)


def test_a_grid_too_large_for_memory_is_refused_before_allocating():
    with pytest.raises(continuum.ContinuumError, match="GiB"):
        continuum.build_case("drum", n_cells=10**11)


def test_cli_drum_runs_to_steady_state_with_the_calibration_geometry(tmp_path, capsys):
    cal = {"gamma0": {"value": CAL.gamma0, "uncertainty": 1.0, "unit": "s-1"},
           "theta_dyn": {"value": 24.0, "uncertainty": 1.0, "unit": "deg"},
           "d": {"value": D, "uncertainty": None, "unit": "m"},
           "method": {"scene_geometry": {"kind": "drum", "drum_radius": 0.024,
                                         "fill_fraction": 0.5, "omega": 0.904}}}
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(cal))
    out = tmp_path / "c"
    assert main(["continuum", "drum", "--calibration", str(path), "-o", str(out),
                 "--cells", "50", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "geometry from the calibration's scene" in text and "L = 0.024" in text
    assert "steady at t =" in text and "at the steady state" in text
    from continuum.io import read_solution

    info = json.loads(read_solution(out / "solution.h5")["attrs"]["info"])
    assert info["L"] == pytest.approx(0.024) and info["omega"] == pytest.approx(0.904)
    # a flag overrides the calibration's geometry
    assert main(["continuum", "drum", "--calibration", str(path), "-o", str(out), "--force",
                 "--cells", "50", "--quiet", "--length", "0.03"]) == 0
    info = json.loads(read_solution(out / "solution.h5")["attrs"]["info"])
    assert info["L"] == pytest.approx(0.03)


@pytest.mark.parametrize("argv,needle", [
    (["continuum", "heap", "--omega", "1"], "--omega applies to drum"),
    (["continuum", "drum", "--omega", "1", "--froude", "1e-3"], "not both"),
    (["continuum", "heap", "--steady-tol", "0.01"], "--steady-tol applies to the drum"),
    (["continuum", "drum", "--cells", "100000000000"], "GiB"),
])
def test_cli_geometry_and_size_errors_are_one_line(tmp_path, capsys, argv, needle):
    assert main(argv + ["-o", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_cli_refuses_a_run_longer_than_a_day(tmp_path, capsys):
    assert main(["continuum", "avalanche", "--t-end", "1e300", "-o", str(tmp_path / "x"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "more than a day" in err and len(err.splitlines()) == 1


def test_calibration_carries_the_fitted_bcre_parameters():
    """v_d and γ from calibration.json reach the models; without them they are defaults
    and Parameters.invented says so."""
    cal = {"gamma0": {"value": 30.0}, "theta_dyn": {"value": 24.0},
           "v_d": {"value": 0.06, "uncertainty": 0.003, "unit": "m s-1"},
           "gamma": {"value": 45.0, "uncertainty": 17.0, "unit": "s-1"}}
    p = continuum.get_parameters(cal)
    assert (p.v_d, p.gamma, p.invented) == (0.06, 45.0, ())
    assert continuum.Parameters().invented == ("v_d", "gamma")
    assert continuum.Parameters().with_(v_d=0.1).invented == ("gamma",)
    with pytest.raises(continuum.ContinuumError, match="v_d"):
        continuum.get_parameters(dict(cal, v_d={"value": -1.0}))
