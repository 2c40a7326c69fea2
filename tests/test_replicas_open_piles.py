"""Replicas of the heap and the avalanche (run.replicas, runs.pipeline): two replicas run in
parallel are the same two seeds run one after the other, bit for bit per replica, and
their combination is the mean and standard error over the replicas."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from coarse_grain import read_fields
from coarse_grain.calibrate import UNITS, derived_values
from dem.h5md import TrajectoryReader
from dem.scene import load_scene
from runs.pipeline import grain_stages, replica_cg_options, run_pipeline

from conftest import SCENES

SEEDS = (5, 6)
#: heap-small fed 60 τ (not yet steady, a flowing layer already), recorded 24 τ
HEAP_SHORT = dict(run={"settle_time": 10.0, "warmup_time": 0.0, "record_time": 24.0,
                       "record_interval": 2.0}, heap={"max_build_time": 60.0})
#: avalanche-small fed 20 τ (not steady: a shorter pile), resting 10 τ, flowing 20 τ at most
AVALANCHE_SHORT = dict(run={"settle_time": 10.0, "record_time": 20.0},
                       avalanche={"build_time": 20.0})


def _calibration(path):
    """A drum calibration near drum-small's (Γ0·√(d/g) = 0.14, θ_dyn = 22°), consistent."""
    d, g = 0.002, 9.81
    values = derived_values(0.14 / math.sqrt(d / g), math.radians(22.0), d, g)
    cal = {k: {"value": v, "uncertainty": 0.05 * abs(v), "unit": UNITS[k]}
           for k, v in values.items()}
    cal.update(d={"value": d, "uncertainty": 0.0, "unit": "m"},
               g={"value": g, "uncertainty": 0.0, "unit": "m s-2"})
    path.write_text(json.dumps(cal))
    return path


def _scene(name, short, **run):
    tables = {k: dict(v) for k, v in short.items()}
    tables["run"].update(run)
    return load_scene(SCENES / f"{name}.toml").replace(scene={"seed": SEEDS[0]}, **tables)


def _positions(path):
    with TrajectoryReader(path) as tr:
        return tr.read("position")


def _run_both(name, short, tmp_path):
    """The two replicas in parallel (one pipeline, a pool of two), then each seed alone."""
    cal = _calibration(tmp_path / "calibration.json")
    out = tmp_path / "parallel" / name
    res = run_pipeline(_scene(name, short, replicas=2), out, calibration=cal, progress=False,
                       workers=2)
    assert [r["seed"] for r in res.replicas] == list(SEEDS)
    for k, seed in enumerate(SEEDS, start=1):   # one after the other, in this process
        alone = tmp_path / "alone" / f"seed{seed}"
        sc = _scene(name, short).replace(scene={"seed": seed})
        for st in grain_stages(sc, alone, external=cal, cg_options=replica_cg_options(sc)):
            st.execute()
        assert np.array_equal(_positions(out / "dem" / f"replica-{k}" / "trajectory.h5"),
                              _positions(alone / "dem" / "trajectory.h5"), equal_nan=True)
    assert not np.array_equal(_positions(out / "dem" / "replica-1" / "trajectory.h5"),
                              _positions(out / "dem" / "replica-2" / "trajectory.h5"))
    return out, res


@pytest.mark.slow
def test_heap_replicas_in_parallel_are_the_seeds_one_after_the_other(tmp_path):
    out, res = _run_both("heap-small", HEAP_SHORT, tmp_path)
    for k, seed in enumerate(SEEDS, start=1):
        mine = json.loads((out / "cg" / f"replica-{k}" / "calibration.json").read_text())
        alone = json.loads((tmp_path / "alone" / f"seed{seed}" / "cg" /
                            "calibration.json").read_text())
        assert {q: mine[q] for q in mine if q != "method"} == {q: alone[q] for q in alone
                                                               if q != "method"}
    combined = json.loads((out / "cg" / "calibration.json").read_text())
    per = combined["method"]["per_replica"]["gamma0"]["value"]
    assert combined["method"]["seeds"] == list(SEEDS)
    assert combined["gamma0"]["value"] == pytest.approx(np.mean(per), rel=1e-12)
    # the comparison is made on the replicas' mean layer and says so
    mean = read_fields(out / "cg").layer["R_perp_mean"]
    reps = [read_fields(out / "cg" / f"replica-{k}").layer["R_perp_mean"] for k in (1, 2)]
    both = np.isfinite(reps[0]) & np.isfinite(reps[1])
    assert both.sum() > 10 and np.allclose(mean[both], 0.5 * (reps[0] + reps[1])[both])
    assert res.comparison["dem_replicas"]["seeds"] == list(SEEDS)


@pytest.mark.slow
def test_avalanche_replicas_in_parallel_are_the_seeds_one_after_the_other(tmp_path):
    out, res = _run_both("avalanche-small", AVALANCHE_SHORT, tmp_path)
    cmp_ = res.comparison
    assert cmp_["replicas"] == 2 and cmp_["seeds"] == list(SEEDS)
    assert cmp_["dem_replicas"]["seeds"] == list(SEEDS)
    per = [json.loads((out / "report" / f"replica-{k}" / "comparison.json").read_text())
           for k in (1, 2)]
    r_max = [p["R_max"]["dem_d"] for p in per]
    e = cmp_["figures"]["R_max_dem_d"]
    # mean and standard error of two: |a - b|/2
    assert e["per_replica"] == r_max and e["n"] == 2
    assert e["value"] == pytest.approx(np.mean(r_max), rel=1e-12)
    assert e["uncertainty"] == pytest.approx(abs(r_max[0] - r_max[1]) / 2, rel=1e-12)
    assert set(cmp_["dem_observables"]) == {"R_max_d", "onset_slowness", "stop_slowness",
                                            "stop_time_tau", "final_slope_deg", "outflow_d2"}
    assert (out / "report" / "comparison.png").stat().st_size > 1000
    assert "2 replicas" in res.table
