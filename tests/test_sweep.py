"""Sweeps: process pool and Dask give the same table; failures are named; reruns skip."""
from __future__ import annotations


import numpy as np
import pytest

from runs.cli import main
from runs.sweep import SweepError, fit_power_law, load_sweep, run_sweep

from conftest import ROOT, SCENES

TINY = f"""
[sweep]
name = "tiny"
base = "{SCENES / 'drum-small.toml'}"
stages = "simulate"
[set]
"drum.diameter_d" = 12.0
"run.settle_time" = 5.0
"run.warmup_time" = 5.0
"run.record_time" = 4.0
[grid]
# 1e-6 d passes the sweep's checks and stops its run at the first overlap (a failure at run time)
"watchdog.max_overlap" = [0.1, 0.2, 1e-6]
[collect]
grains = "summary.n_grains"
overlap = "summary.max_overlap_d"
steps = "summary.steps"
"""


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.mark.slow
def test_pool_and_dask_give_the_same_table_and_name_the_failure(tiny, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    pool = run_sweep(tiny, tmp_path / "pool", workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask = run_sweep(tiny, tmp_path / "dask", scheduler=client, progress=False)
    for s in (pool, dask):
        assert s["tasks"] == 3 and s["finished"] == 2
        assert list(s["failures"]) == ["max_overlap=1e-06"]
        assert "watchdog.max_overlap = 1e-06 d" in s["failures"]["max_overlap=1e-06"]
    # one thread per run: deterministic, so the tables are equal, not merely close
    assert pool["rows"] == dask["rows"]
    csv = (tmp_path / "pool" / "results.csv").read_text().splitlines()
    assert csv[0].split(",")[0] == "task" and len(csv) == 3


@pytest.mark.slow
def test_rerun_skips_finished_tasks(tiny, tmp_path):
    first = run_sweep(tiny, tmp_path / "s", workers=1, progress=False)
    traj = tmp_path / "s" / "max_overlap=0.1" / "dem" / "trajectory.h5"
    stamp = traj.stat().st_mtime_ns
    again = run_sweep(tiny, tmp_path / "s", workers=1, progress=False)
    assert traj.stat().st_mtime_ns == stamp
    assert again["rows"] == first["rows"]


def test_power_law_fit_recovers_a_known_exponent():
    rng = np.random.default_rng(2)
    L = np.array([20.0, 40.0, 80.0, 160.0, 320.0])
    rows = [dict(L=x, R=3.0 * x**0.5 * (1 + 0.01 * rng.normal())) for x in L]
    fit = fit_power_law(rows, dict(x="L", y="R", expected_exponent=0.5))
    assert abs(fit["exponent"] - 0.5) < 3 * fit["exponent_uncertainty"] + 1e-3
    assert 0 < fit["exponent_uncertainty"] < 0.02
    assert abs(fit["prefactor"] - 3.0) < 0.1


@pytest.mark.parametrize("text, message", [
    ("[sweep]\nname = 'x'\n", "missing key sweep.base"),
    ("[sweep]\nbase = 'drum'\nstages = 'all'\n", "sweep.stages"),
    ("[sweep]\nbase = 'drum'\n[grid]\n'froude' = [1]\n", "must be 'table.key'"),
    ("[sweep]\nbase = 'drum'\n[collect]\na = 'nowhere.x'\n", "must start with one of"),
    ("[sweep]\nbase = 'no-such-scene'\n", "no such scene"),
    ("[sweeps]\nbase = 'drum'\n", "unknown table [sweeps]"),
    # nothing is written outside the sweep's directory: names that would lead there
    ("[sweep]\nbase = 'avalanche'\n[grid]\n'avalanche.build' = ['../../x']\n",
     "cannot name a task directory"),
    ("[sweep]\nbase = 'drum'\n[collect]\n'../evil' = 'summary.steps'\n", "cannot name a file"),
])
def test_bad_sweep_files(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SweepError) as info:
        load_sweep(path)
    assert message in str(info.value) and str(path) in str(info.value)


def test_bundled_sweeps_load():
    for name in ("drum-speed", "avalanche-length"):
        path = ROOT / "runs" / "sweeps" / f"{name}.toml"
        if path.exists():
            sweep = load_sweep(path)
            assert sweep.grid and sweep.collect


def test_cli_bad_sweep_is_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[sweep]\n")
    assert main(["sweep", str(path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
