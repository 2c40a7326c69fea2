"""The continuum solutions against stored ones: a refactor of the solver must not move them.

``tests/regression/continuum_solutions.npz`` holds h, R and θ at the output times, the
step count and the boundary mass budget of every model on every case it runs, for the
three schemes, in both slope forms, on small grids (:data:`RUNS`), recorded with the
versions of numpy and numba and the machine it names. On that set-up the paper's four
models (bcre, bcre_saturated, saint_venant, bcre_modified) must be reproduced bit for
bit: the kernels are deterministic (no fast-math, one thread), so any difference is a
change of the arithmetic. The μ(I) model's kernel path was rewritten onto the shared
stepper (its time step is now cfl·dx/speed where it was cfl/rate: the same number up to
one rounding), so it is held to 1e-9 relative of each field's scale. Elsewhere (other
versions or another machine, where libm's arctan may round otherwise) every model is held
to 1e-9 and the test says so.

Regenerate (only when the physics is meant to change, with the reason in the commit):
``python tests/test_continuum_reference.py --write``.
"""
from __future__ import annotations

import platform
import sys
from pathlib import Path

import numpy as np
import pytest

REFERENCE = Path(__file__).parent / "regression" / "continuum_solutions.npz"
PAPER = ("bcre", "bcre_saturated", "saint_venant", "bcre_modified")
SCHEMES = ("upwind", "muscl-minmod", "muscl-vanleer")
#: case -> (models, keywords): small grids, a few output times, the cases' own end times
#: unless a shorter one keeps the file small and the run under a second
RUNS = {
    "drum": (PAPER + ("mu_i",), dict(n_cells=40, n_out=3, start="rest")),
    "heap": (PAPER + ("mu_i",), dict(n_cells=40, n_out=3)),
    "closed-heap": (("bcre_saturated", "saint_venant", "bcre_modified"), dict(n_cells=40, n_out=3)),
    "avalanche": (PAPER[1:] + ("mu_i",), dict(n_cells=40, n_out=3)),   # BCRE cannot start
    "homogeneous": (PAPER + ("mu_i",), dict(n_cells=20, n_out=3)),
    "waves": (("bcre_saturated",), dict(n_cells=40, n_out=3)),
}
#: relative tolerance (of each field's largest magnitude) where bits are not promised
TOL = 1e-9


def _runs():
    for case, (models, kw) in RUNS.items():
        for model in models:
            for scheme in SCHEMES:
                for small in (False, True):
                    yield case, model, scheme, small, kw


def _key(case, model, scheme, small):
    return f"{case}/{model}/{scheme}/{'small' if small else 'exact'}"


def _solve(case, model, scheme, small, kw):
    import continuum

    kw = dict(kw)
    if case == "drum" and model == "bcre":
        kw["start"] = "steady"   # BCRE cannot start a flow from rest
    if case == "drum":
        kw["t_end"] = 0.5          # s: the drum from rest, before steady
    res = continuum.solve(case, model=model, scheme=scheme, small_slope=small, **kw)
    return dict(h=res.h, R=res.R, theta=res.theta, steps=np.array(res.steps),
                mass_error=np.array(res.mass_error))


def _setup():
    import numba

    return dict(numpy=np.__version__, numba=numba.__version__, machine=platform.machine(),
                python=platform.python_version())


def write(path=REFERENCE):
    data = {}
    for case, model, scheme, small, kw in _runs():
        for name, arr in _solve(case, model, scheme, small, kw).items():
            data[f"{_key(case, model, scheme, small)}/{name}"] = arr
    for k, v in _setup().items():
        data[f"setup/{k}"] = np.array(v)
    np.savez_compressed(path, **data)
    return path


@pytest.fixture(scope="module")
def stored():
    if not REFERENCE.is_file():
        pytest.fail(f"{REFERENCE} is missing: python {__file__} --write")
    with np.load(REFERENCE) as z:
        return {k: z[k] for k in z.files}


def same_setup(stored):
    here = _setup()
    return all(str(stored[f"setup/{k}"]) == here[k] for k in ("numpy", "numba", "machine"))


@pytest.mark.parametrize("case,model,scheme,small,kw",
                         list(_runs()), ids=[_key(*r[:4]) for r in _runs()])
def test_solution_as_stored(stored, case, model, scheme, small, kw):
    key = _key(case, model, scheme, small)
    got = _solve(case, model, scheme, small, kw)
    bits = model in PAPER and same_setup(stored)
    for name in ("h", "R", "theta"):
        want = stored[f"{key}/{name}"]
        assert got[name].shape == want.shape
        if bits:
            assert np.array_equal(got[name], want), (
                f"{key}: {name} moved by up to {np.max(np.abs(got[name] - want)):.3g} m "
                "(the paper's models must be reproduced bit for bit)")
        else:
            scale = max(float(np.max(np.abs(want))), 1e-300)
            assert np.max(np.abs(got[name] - want)) <= TOL * scale, key
    if bits:
        assert int(got["steps"]) == int(stored[f"{key}/steps"])
    else:   # a rounding of the time step may add or save the last, short step
        assert abs(int(got["steps"]) - int(stored[f"{key}/steps"])) <= 1
    # the mass budget is round-off either way; it is checked against zero elsewhere
    assert abs(float(got["mass_error"])) < 1e-12 or np.isclose(
        float(got["mass_error"]), float(stored[f"{key}/mass_error"]), rtol=1e-6, atol=1e-15)


def test_setup_recorded(stored):
    """The file names the set-up its bits belong to; on another one the test says so."""
    setup = {k: str(stored[f"setup/{k}"]) for k in ("numpy", "numba", "machine")}
    assert all(setup.values())
    if not same_setup(stored):
        pytest.skip(f"recorded on {setup}, here {_setup()}: the paper's models are held to "
                    f"{TOL:g} relative instead of bit for bit")


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        print(write())
    else:
        sys.exit(f"usage: python {sys.argv[0]} --write")
