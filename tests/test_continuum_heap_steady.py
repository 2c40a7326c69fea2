"""The open heap run to a measured steady state: what leaves at the foot is what enters.

A heap scored while it still fills is a verdict on when it was stopped; these tests check
that every model's heap (the review's four and μ(I)) reaches outflow = inflow, that the
state it returns is the model's steady layer (the exact one where it is known) and stays
put when continued, that a budget too short is reported as not steady (a result, not an
error) with the figure it reached, and that the drum's steady record has the same keys.
"""
import math

import numpy as np
import pytest

import continuum
from continuum.models import mu_i
from continuum.cases import build_case
from continuum.models import MODELS
from continuum.runner import OUTFLOW_TOL, STEADY_TOL
from continuum.solver import Solver

CALIBRATIONS = continuum.params.DEFAULT_RHEOLOGY.parents[1] / "validation" / "calibrations"
#: the keys every steady record carries, whatever its criterion
KEYS = {"reached", "criterion", "figure", "tolerance", "t"}
D = 0.002
# the bundled heap: L = 100 d, Q = 3 d √(g d); the heap's own calibration (Γ0, θ_dyn, v_d,
# γ fitted to its grains) and the stored law of the rough incline
GEO = dict(L=100 * D, Q=3 * D * math.sqrt(9.81 * D))
CELLS = 50


def _params(model, threshold=None):
    params = continuum.load_calibration(CALIBRATIONS / "heap.json")
    if model == "mu_i":
        params = params.with_(rheology=continuum.load_rheology(
            CALIBRATIONS / "rheology.json", fit="mu_I_thick", threshold=threshold))
    return params


def _outflow_over(case, res, window):
    """|outflow/inflow − 1| over one more window from the returned state, run apart."""
    solver = Solver(case.model, case.params, case.boundary, source=case.source)
    end = continuum.State(case.grid, res.h[-1], res.R[-1], res.t[-1])
    later = solver.advance(end, end.t + window)
    out = -(later.flux_foot - end.flux_foot) / (GEO["Q"] * window)
    return abs(out - 1.0), later


@pytest.mark.parametrize("model", list(MODELS))
def test_heap_reaches_outflow_equal_to_inflow(model):
    params = _params(model)
    res = continuum.solve("heap", params, model=model, n_cells=CELLS, steady=True, **GEO)
    st = res.info["steady"]
    assert KEYS <= set(st) and st["reached"] and st["tolerance"] == OUTFLOW_TOL
    assert st["figure"] < OUTFLOW_TOL and st["t"] == res.t[-1]
    assert st["imbalance"] < OUTFLOW_TOL and st["residual"] < OUTFLOW_TOL
    # mass to round-off of what it holds and of what passed through it
    scale = np.sum(res.h[-1] + res.R[-1]) * res.dx + GEO["Q"] * res.t[-1]
    assert abs(res.mass_error) < 1e-12 * scale  # the drum's bound (test_continuum_steady)
    # independent check: one more window, run apart from the criterion, drains Q too
    case = build_case("heap", params, model=model, n_cells=CELLS, **GEO)
    window = st["t_windows"][-1] - (st["t_windows"][-2] if len(st["t_windows"]) > 1 else 0.0)
    imbalance, later = _outflow_over(case, res, window)
    assert imbalance < OUTFLOW_TOL
    assert np.sum(np.abs(later.R - res.R[-1])) < OUTFLOW_TOL * np.sum(res.R[-1])
    # and the layer is the model's steady uniform one (away from the top's inflow cell)
    R_steady = res.info["R_steady"]
    inside = (res.x >= 0.2 * GEO["L"]) & (res.x <= 0.8 * GEO["L"])
    assert np.max(np.abs(res.R[-1][inside] / R_steady - 1.0)) < 0.01
    theta_n = continuum.get_model(model).theta_n(params)
    assert np.max(np.abs(res.theta[-1][inside] - theta_n)) < 1e-3


@pytest.mark.parametrize("threshold", ["theta_1", "h_stop"])
def test_mu_i_heap_is_the_uniform_layer_at_its_threshold(threshold):
    """μ(I): E = 0 at tan θ = tan θ_stop(R) and k·R^(5/2) = Q (continuum.models.mu_i.uniform_layer);
    the foot drains (its flux is the first face's), so the layer is uniform down to it."""
    params = _params("mu_i", threshold)
    res = continuum.solve("heap", params, model="mu_i", n_cells=CELLS, steady=True, **GEO)
    assert res.info["steady"]["reached"]
    R_u, s_u = mu_i.uniform_layer(GEO["Q"], continuum.get_model("mu_i").vector(params))
    assert res.info["R_steady"] == R_u
    inside = res.x <= 0.8 * GEO["L"]  # the foot included
    np.testing.assert_allclose(res.R[-1][inside], R_u, rtol=0.01)
    np.testing.assert_allclose(np.tan(res.theta[-1][inside]), s_u, rtol=0.01)


def test_mu_i_heap_with_mu_s_has_no_steady_state():
    """With the threshold μ_s the exchange vanishes only where a uniform layer carries
    nothing: the layer thickens and the heap is reported not steady, not an error."""
    params = _params("mu_i", "mu_s")
    assert continuum.build_case("heap", params, model="mu_i", n_cells=8, **GEO).info[
        "R_steady"] is None
    tau = math.sqrt(D / 9.81)
    res = continuum.solve("heap", params, model="mu_i", n_cells=CELLS,
                          steady=dict(t_max=600 * tau), **GEO)
    st = res.info["steady"]
    assert not st["reached"] and st["t"] is None and st["figure"] > OUTFLOW_TOL
    assert st["t_end"] == pytest.approx(600 * tau)


@pytest.mark.parametrize("model", ["saint_venant", "mu_i"])
def test_heap_stopped_by_its_budget_is_reported_not_steady(model):
    params = _params(model)
    res = continuum.solve("heap", params, model=model, n_cells=CELLS,
                          steady=dict(max_windows=1), **GEO)
    st = res.info["steady"]
    assert KEYS <= set(st)
    assert st["reached"] is False and st["t"] is None
    assert st["figure"] == max(st["imbalance"], st["residual"]) > st["tolerance"]
    assert len(st["imbalances"]) == 1 and res.t[-1] == st["t_end"] > 0
    assert "stopped before its steady outflow" in res.description


def test_heap_steady_arguments_are_checked():
    with pytest.raises(continuum.ContinuumError, match="max_windows must be an integer"):
        continuum.solve("heap", n_cells=8, steady=dict(max_windows=0))
    with pytest.raises(continuum.ContinuumError, match="t_max must be a positive"):
        continuum.solve("heap", n_cells=8, steady=dict(t_max=-1.0))
    with pytest.raises(continuum.ContinuumError, match="tolerance must be in"):
        continuum.solve("heap", n_cells=8, steady=True, steady_tol=2.0)
    with pytest.raises(continuum.ContinuumError, match="t_max is the heap's budget"):
        continuum.solve("drum", n_cells=8, steady=dict(t_max=1.0))


def test_heap_without_steady_is_unchanged_and_drum_record_has_the_same_keys():
    """solve('heap') without steady still runs to its t_end (no steady record); the drum's
    steady record carries the heap's keys, its figure the residual it always had."""
    res = continuum.solve("heap", n_cells=20)
    assert "steady" not in res.info
    drum = continuum.solve("drum", n_cells=20)
    st = drum.info["steady"]
    assert KEYS <= set(st) and st["reached"] and st["tolerance"] == st["tol"] == STEADY_TOL
    assert st["figure"] == st["residual"] < STEADY_TOL and st["t"] == drum.t[-1]


def test_one_reader_serves_the_drum_and_the_heap():
    """The comparisons' reader of a steady record (runs.compare.common.model_steady_state)
    takes the heap's as it takes the drum's, and refuses a heap that was not steady."""
    import json

    from continuum.io import json_ready
    from runs.compare.common import NotSteadyError, model_steady_state

    heap = continuum.solve("heap", n_cells=20, steady=True)
    drum = continuum.solve("drum", n_cells=20)
    for res in (heap, drum):
        got = model_steady_state({"info": json.dumps(json_ready(res.info))}, "solution.h5")
        assert got["t"] == res.info["steady"]["t"] == res.t[-1]
        assert got["residual"] == res.info["steady"]["residual"]
    short = continuum.solve("heap", n_cells=20, steady=dict(max_windows=1))
    with pytest.raises(NotSteadyError, match="not a measured steady state"):
        model_steady_state({"info": json.dumps(json_ready(short.info))}, "solution.h5")
