"""A continuum model from outside the repository, through its entry point (docs/plugins.md).

The example package of docs/plugins.md is written from the page into a temporary
folder, installed there with pip (``--target``: the test's environment is not touched)
and run in new processes that have that folder on their path: it is in the registry,
``avalanche continuum`` solves with it (the homogeneous case against the exact solution
of the saturated exchange it declares; the heap to its steady layer), and a quick
validation gives it its rows beside Saint-Venant's. Beside it, the registry's refusals
(a module without its kernels, a taken name) and a model registered at run time.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import continuum
from continuum import ContinuumError

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "plugins.md"


def page_files(page=PAGE):
    """{path: text} of the page's code blocks that open with ``# file: PATH``."""
    out = {}
    for block in re.findall(r"```[a-z]*\n(.*?)```", page.read_text(), flags=re.S):
        first, _, rest = block.partition("\n")
        m = re.fullmatch(r"# file: (\S+)", first.strip())
        if m:
            out[m.group(1)] = rest
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The page's package built and installed into a folder of its own: (site, env)."""
    root = tmp_path_factory.mktemp("plugin")
    pkg, site = root / "surface-sv", root / "site"
    files = page_files()
    assert set(files) == {"pyproject.toml", "surface_sv.py"}   # two files, nothing else
    for name, text in files.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(text)
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                        "--target", str(site), str(pkg)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT),
                                                       os.environ.get("PYTHONPATH", "")]))
    return site, env


def _run(env, *args, cwd=None, timeout=600):
    return subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


def test_the_entry_point_joins_the_registry(installed):
    _, env = installed
    code = ("import continuum; m = continuum.get_model('surface_sv'); "
            "print(list(continuum.MODELS)); print(m.label, '|', m.origin, '|', m.color)")
    r = _run(env, "-c", code)
    assert r.returncode == 0, r.stderr[-2000:]
    names, info = r.stdout.strip().splitlines()
    assert eval(names)[-1] == "surface_sv" and set(continuum.models.BUILTIN) <= set(eval(names))
    assert info == "free-surface Saint-Venant | entry point surface_sv = surface_sv | tab:olive"


def test_continuum_command_solves_with_it(installed, tmp_path):
    """The homogeneous slope: uniform R, so the flux divides to zero and the saturated
    exchange's exact solution holds to round-off; the heap: the steady uniform layer of
    its own ``uniform_layer`` (√(2Q/Γ) at θ_dyn), the mass to round-off."""
    _, env = installed
    r = _run(env, "-m", "runs.cli", "continuum", "homogeneous", "--model", "surface_sv",
             "--quiet", "-o", str(tmp_path / "hom"))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "surface_sv" in r.stdout
    err = float(re.search(r"L1 error at t_end: R ([0-9.e+-]+) m\^2 \(([0-9.e+-]+)%", r.stdout)
                .group(2))
    assert err < 1e-9
    code = ("import continuum, numpy as np; "
            "r = continuum.solve('heap', model='surface_sv', n_cells=50, steady=True); "
            "x = r.x; i = (x > 0.2 * x[-1]) & (x < 0.8 * x[-1]); "
            "print(r.info['steady']['reached'], np.max(np.abs(r.R[-1][i] / r.info['R_steady'] - 1)), "
            "abs(r.mass_error) / (r.info['Q'] * r.t[-1]), "
            "np.max(np.abs(r.theta[-1][i] - r.params.theta_dyn)))")
    r = _run(env, "-c", code)
    assert r.returncode == 0, r.stderr[-2000:]
    reached, rel, mass, dth = r.stdout.split()
    assert reached == "True" and float(rel) < 0.01 and float(mass) < 1e-12
    assert float(dth) < 1e-3


@pytest.mark.slow
def test_a_quick_validation_gives_it_rows(installed, tmp_path, shared_quick_validation):
    """``validate --quick --seeds 1 --models surface_sv`` on the grains of the session's
    shared quick validation (no DEM run, its measures current): its rows, each cell solved
    or saying why not; on the heap its steady layer is the uniform one it declares,
    𝓡 = √(2Q/Γ0) of each source's calibration, to the 1 % of the heap's steady criterion."""
    import math

    _, env = installed
    out = tmp_path / "v"
    shutil.copytree(shared_quick_validation[0] / "grains", out / "grains")
    r = _run(env, "-m", "runs.cli", "validate", "--quick", "--seeds", "1", "--workers", "2",
             "--models", "surface_sv", "-o", str(out), timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    v = json.loads((out / "validation.json").read_text())
    assert v["provenance"]["models"] == ["surface_sv"]
    rows = v["matrix"]
    assert {x["model"] for x in rows} == {"surface_sv"}
    assert {x["source"] for x in rows} == {"drum", "heap", "joint"}
    assert {x["scene"] for x in rows} == {"drum", "heap", "avalanche"}
    assert all(x["status"] in ("ok", "not steady", "cannot flow") for x in rows)
    Q = v["scene_geometry"]["heap"]["Q"]
    for x in rows:
        if x["observable"] == "heap.R_perp_mean_d" and x["status"] == "ok":
            cal = json.loads((out / "calibrations" / f"{x['source']}.json").read_text())
            want = math.sqrt(2 * Q / cal["gamma0"]["value"]) / cal["d"]["value"]
            assert x["value"] == pytest.approx(want, rel=0.02), x["source"]
    assert "free-surface Saint-Venant" in (out / "validation.md").read_text()


# --------------------------------------------------------------------------- the registry
def _module(name="toy", **changes):
    """A model module (namespace) with the paper's Saint-Venant kernels."""
    sv = continuum.get_model("saint_venant").module
    mod = types.ModuleType(name)
    for k in ("vector", "face_flux", "face_speed", "exchange", "cell_speed", "exchange_rate",
              "FLUX", "EXCHANGE"):
        setattr(mod, k, getattr(sv, k))
    mod.NAME, mod.LABEL, mod.DESCRIPTION = name, "toy", "Saint-Venant under another name"
    for k, v in changes.items():
        setattr(mod, k, v)
    return mod


def test_a_model_registered_at_run_time_builds_cases_and_can_be_removed():
    """Registered for a session (no package): in the registry, its cases built from its own
    declarations (Saint-Venant's laws under another name: the same exact solution)."""
    mod = _module()
    try:
        m = continuum.MODELS.register(mod)
        assert "toy" in continuum.MODELS and m.origin == "registered"
        assert "toy" in continuum.cases.exact_models("avalanche")
        a = continuum.build_case("avalanche", model="toy", n_cells=30)
        b = continuum.build_case("avalanche", model="saint_venant", n_cells=30)
        assert a.model == "toy" and a.t_end == b.t_end
        np.testing.assert_array_equal(a.exact(a.grid.x, a.t_end)[1], b.exact(b.grid.x, b.t_end)[1])
        with pytest.raises(ContinuumError, match="already registered"):
            continuum.MODELS.register(mod)
    finally:
        continuum.MODELS.unregister("toy")
    assert "toy" not in continuum.MODELS
    with pytest.raises(ContinuumError, match="built-in"):
        continuum.MODELS.unregister("saint_venant")


def test_a_module_without_its_kernels_or_with_a_bad_name_is_refused():
    mod = _module("broken")
    del mod.exchange_rate
    with pytest.raises(ContinuumError, match="lacks exchange_rate"):
        continuum.MODELS.register(mod)
    with pytest.raises(ContinuumError, match="lower-case identifier"):
        continuum.MODELS.register(_module("Bad-Name"))
    nf = _module("noflux", FLUX=None)
    with pytest.raises(ContinuumError, match="theta_n, rate"):
        continuum.MODELS.register(nf)
    assert "broken" not in continuum.MODELS and "noflux" not in continuum.MODELS


def test_a_model_with_its_own_solver_needs_no_kernels_and_the_runner_uses_it():
    """A module with a ``Solver`` class (a model that is not a flux and an exchange) is
    registered without the five kernels, and every case run goes through its solver:
    here the finite-volume one of Saint-Venant's laws behind it, counting its calls, so
    the avalanche it gives is Saint-Venant's to the bit."""
    from continuum.solver import Solver as FV

    calls = []

    class OwnSolver:
        def __init__(self, model, params, boundary, **options):
            self.inner = FV("saint_venant", params, boundary, **options)
            self.scheme, self.cfl = self.inner.scheme, self.inner.cfl

        def advance(self, state, t_end, max_steps=10**9):
            calls.append(t_end)
            return self.inner.advance(state, t_end, max_steps)

        def theta(self, state):
            return self.inner.theta(state)

        def mass_budget(self, state0, state):
            return self.inner.mass_budget(state0, state)

    sv = continuum.get_model("saint_venant").module
    mod = types.ModuleType("own_solver")
    mod.NAME, mod.LABEL, mod.DESCRIPTION = "own_solver", "own", "its own solver"
    mod.FLUX, mod.EXCHANGE, mod.vector, mod.Solver = sv.FLUX, sv.EXCHANGE, sv.vector, OwnSolver
    try:
        continuum.MODELS.register(mod)
        a = continuum.solve("avalanche", model="own_solver", n_cells=30)
        b = continuum.solve("avalanche", model="saint_venant", n_cells=30)
        assert calls and a.model == "own_solver"
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.h, b.h)
    finally:
        continuum.MODELS.unregister("own_solver")
    # without its Solver it must have the kernels
    del mod.Solver
    with pytest.raises(ContinuumError, match="lacks face_flux"):
        continuum.MODELS.register(mod)
