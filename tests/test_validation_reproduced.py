"""The published validation's model cells, recomputed from its own published inputs.

``docs/validation`` publishes the calibrations of every source, the law of the μ(I)
model and the scenes' geometry. The drum's and the heap's model observables depend on
nothing else (the DEM enters them only through those files; its profiles only through
the drum's 𝓡(X) distance, left out here), so every converged drum and heap cell of the
published matrix is recomputed here through the validation's own code
(:mod:`runs.validate.models`) and must come out as published: to 1e-10 relative for
the paper's four models, to 1e-9 for μ(I) (measured 9.5e-12). On the machine that
published them the paper's cells came out to 1.6e-16 (the matrix's value is the mean of
the seeds' identical values, hence not the bit); on another machine with the same
versions of Python, numpy and numba the drum's cells at the heap's and the joint
calibration differ by up to 3.4e-12 (the bend at the heap's), the drum's own and every
heap cell by ≤ 1.7e-16, and the 139 stored solutions of
tests/test_continuum_reference.py stay bit-identical. Neither numba's CPU target
(generic, haswell, skylake-avx512), OpenBLAS's kernel nor numpy's AVX-512 loops move
those cells on either machine: the cause is not found (a libm call whose last bit
differs between the machines' images, over those longer runs, is the guess). 1e-10 is
thirty times that and far below any change of the physics. μ(I)'s stepper's time step now
rounds once differently (a run to a steady state of 1 % tolerance keeps that far below
its own tolerance). A change that moves a published verdict fails here before it is
republished.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import continuum
from runs.validate.common import source_options
from runs.validate.models import predict_drum, predict_heap

STORED = Path(__file__).resolve().parents[1] / "docs" / "validation"
PAPER = [k for k, m in continuum.MODELS.items() if m.FLUX]
#: observables that need the DEM's own profiles, not only the published files
NEEDS_DEM = {"drum.R_perp_l1"}


def _stored():
    return json.loads((STORED / "validation.json").read_text())


def _cells():
    v = _stored()
    out = {}
    for r in v["matrix"]:
        if r["scene"] in ("drum", "heap") and r["status"] == "ok" and \
                r["observable"] not in NEEDS_DEM and r["model"] in continuum.MODELS:
            out.setdefault((r["scene"], r["model"], r["source"]), {})[r["observable"]] = r
    return out


#: the μ(I) cells recomputed (of 6: each runs to its steady state from rest, 4-18 s; these two
#: hold its stepper to the published numbers on both scenes and two thresholds)
MU_I_CELLS = {("drum", "mu_i", "incline"), ("heap", "mu_i", "incline-h_stop")}
ALL_CELLS = _cells()
CELLS = {k: v for k, v in ALL_CELLS.items()
         if continuum.get_model(k[1]).FLUX or k in MU_I_CELLS}


def _params(model, source):
    m = continuum.get_model(model)
    cal = STORED / "calibrations" / ("heap.json" if m.RHEOLOGY else f"{source}.json")
    params = continuum.load_calibration(cal)
    if m.RHEOLOGY:
        params = m.prepare(params, STORED / "calibrations" / "rheology.json",
                           **source_options(model, source))
    return params


@pytest.mark.parametrize("scene,model,source", sorted(CELLS), ids=["/".join(k) for k in
                                                                    sorted(CELLS)])
def test_published_cell_is_reproduced(scene, model, source):
    geo = _stored()["scene_geometry"][scene]
    params = _params(model, source)
    if scene == "drum":
        ms = [dict(L=geo["L"], omega=geo["omega"], d=params.d, X=[0.0], R_perp=[1.0])]
        per_seed, conv = predict_drum(model, params, ms)
    else:
        ms = [dict(L=geo["L"], Q=geo["Q"], d=params.d)]
        per_seed, conv = predict_heap(model, params, ms)
    assert conv["reached"]
    tol = 1e-10 if model in PAPER else 1e-9
    for name, row in CELLS[(scene, model, source)].items():
        got, want = per_seed[0][name.split(".", 1)[1]], row["value"]
        assert math.isclose(got, want, rel_tol=tol, abs_tol=1e-14 * max(1.0, abs(want))), \
            (name, got, want)


def test_every_published_drum_and_heap_cell_is_covered():
    """The cells above are every converged drum and heap cell of the paper's models and two
    of μ(I)'s, every observable but the DEM's profile distance."""
    v = _stored()
    assert {r["model"] for r in v["matrix"]} <= set(continuum.MODELS)
    want = {(r["scene"], r["model"], r["source"]) for r in v["matrix"]
            if r["scene"] in ("drum", "heap") and r["status"] == "ok"}
    assert want == set(ALL_CELLS) and MU_I_CELLS <= set(CELLS) and len(CELLS) >= 20
    assert {k for k in ALL_CELLS if continuum.get_model(k[1]).FLUX} <= set(CELLS)
    assert np.all([len(c) >= 3 for c in CELLS.values()])
