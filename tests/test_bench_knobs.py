"""bench dem --parts knobs: seed statistics, the lower front, the resumable task list, a quick run."""
import argparse
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from runs.bench import knobs
from runs.bench.knobs import Setting


def test_standard_error_shrinks_as_one_over_sqrt_n():
    rng = np.random.default_rng(3)
    v = rng.normal(10.0, 2.0, 4096)
    small, large = knobs.seed_stats(v[:64]), knobs.seed_stats(v)
    assert small["n"] == 64 and large["n"] == 4096
    assert small["se"] == pytest.approx(small["std"] / 8.0)
    # 64 times the seeds: an eighth of the error (the scatter itself stays at 2)
    assert large["se"] / small["se"] == pytest.approx(1 / 8, rel=0.15)
    assert large["std"] == pytest.approx(2.0, rel=0.05)
    # NaN (a stopped run) is left out, one value has no error
    st = knobs.seed_stats([1.0, math.nan, 3.0])
    assert (st["n"], st["mean"], st["std"]) == (2, 2.0, pytest.approx(math.sqrt(2)))
    assert math.isnan(knobs.seed_stats([1.0])["se"])


def test_bias_error_is_both_standard_errors_in_quadrature():
    b, e = knobs.bias(dict(mean=5.0, se=0.3), dict(mean=4.0, se=0.4))
    assert (b, e) == (pytest.approx(1.0), pytest.approx(0.5))


def test_total_error_of_one_run():
    tot, err = knobs.total_error(0.3, 0.1, 0.4, 9)
    assert tot == pytest.approx(0.5)
    # d_std = 0.4 / 4 = 0.1: (0.3·0.1 ⊕ 0.4·0.1) / 0.5
    assert err == pytest.approx(math.hypot(0.03, 0.04) / 0.5)


def test_lower_front_is_the_lower_envelope():
    pts = [(3, 4), (1, 5), (2, 3), (4, 1), (5, 2), (6, math.nan), (2.5, 3.0)]
    assert knobs.lower_front(pts) == [(1, 5), (2, 3), (4, 1)]
    assert knobs.lower_front([]) == []


def _rec(name, seed, **obs):
    r = dict(setting=name, seed=seed, status="ok", cpu_time=10.0 + seed, wall_time=12.0)
    r.update(obs)
    return r


def test_aggregate_biases_and_verdicts():
    """Synthetic per-seed numbers: the bias, its error, Γ0 relative, and the cheapest verdict."""
    ref, fast = Setting("reference", {"dt": 0.005}), Setting("fast", {"dt": 0.04})
    seeds = [1, 2, 3, 4]
    theta_ref = [24.0, 25.2, 24.5, 24.3]
    theta_fast = [v + 1.0 for v in theta_ref]
    g_ref, g_fast = [0.14, 0.15, 0.145, 0.145], [0.142, 0.152, 0.147, 0.147]
    records = {}
    for k, s in enumerate(seeds):
        records[("reference", s)] = _rec("reference", s, theta_dyn=theta_ref[k], gamma0=g_ref[k])
        records[("fast", s)] = _rec("fast", s, theta_dyn=theta_fast[k], gamma0=g_fast[k])
    records[("fast", 4)]["cpu_time"] = 1.0
    rows = knobs.aggregate(records, [ref, fast], seeds)
    r = {row["setting"]: row for row in rows}
    se = np.std(theta_ref, ddof=1) / 2
    th = r["fast"]["obs"]["theta_dyn"]
    assert th["bias"] == pytest.approx(1.0)
    assert th["bias_err"] == pytest.approx(math.hypot(se, se))
    g = r["fast"]["obs"]["gamma0"]
    assert g["bias"] == pytest.approx(0.002 / np.mean(g_ref))          # relative
    assert r["reference"]["obs"]["theta_dyn"]["total"] == pytest.approx(np.std(theta_ref, ddof=1))
    assert not r["fast"]["verdict"]["theta_dyn"]["within"]              # 1° > 0.5°
    assert r["fast"]["verdict"]["gamma0"]["within"]                     # 1.4 % < 4 %
    # ... but not by two errors (2.0 %), which resolve it (≤ 3 %); 1° is significant (0.5°)
    assert r["fast"]["verdict"]["gamma0"]["resolution"] == "fine"
    assert not r["fast"]["verdict"]["gamma0"]["shown_within"]
    assert r["fast"]["verdict"]["theta_dyn"]["significant"]
    assert r["fast"]["verdict"]["theta_dyn"]["resolution"] == "coarse"     # 0.36° error
    assert knobs.cheapest_within(rows)["setting"] == "reference"
    # a stopped run counts as a task, not as a value
    records[("fast", 4)] = dict(setting="fast", seed=4, status="stopped", message="watchdog",
                                cpu_time=1.0, wall_time=1.0)
    row = knobs.aggregate(records, [ref, fast], seeds)[1]
    assert (row["n_tasks"], row["n_ok"], row["obs"]["theta_dyn"]["n"]) == (4, 3, 3)
    assert row["not_ok"][0]["status"] == "stopped"
    # a setting the watchdog stops once is not a candidate, however close its biases
    records[("fast", 4)]["status"] = "ok"
    records[("fast", 4)].update(theta_dyn=theta_ref[3], gamma0=g_ref[3])
    for k, s in enumerate(seeds[:3]):
        records[("fast", s)].update(theta_dyn=theta_ref[k], gamma0=g_ref[k])
    assert knobs.cheapest_within(knobs.aggregate(records, [ref, fast], seeds))["setting"] == "fast"
    records[("fast", 4)]["status"] = "stopped"
    assert knobs.cheapest_within(knobs.aggregate(records, [ref, fast], seeds))["setting"] == \
        "reference"


# ----------------------------------------------------------------- resume
def _fake_task(base, setting, seed):
    """Stands for run_task: leaves one file per call (it runs in a worker process)."""
    calls = Path(os.environ["KNOBS_TEST_CALLS"])
    n = len(list(calls.glob(f"{setting.name}_{seed}_*")))
    (calls / f"{setting.name}_{seed}_{n}").touch()
    if setting.name == "broken" and seed == 2:
        raise RuntimeError("not a result")
    scene = knobs.task_scene(base, setting, seed)
    return dict(setting=setting.name, seed=seed, status="ok", digest=knobs.scene_digest(scene),
                theta_dyn=20.0 + seed, cpu_time=0.1, wall_time=0.1)


def test_finished_tasks_are_skipped(tmp_path, monkeypatch):
    from dem.scene import load_scene
    from runs import SCENES

    calls = tmp_path / "calls"
    calls.mkdir()
    monkeypatch.setenv("KNOBS_TEST_CALLS", str(calls))
    monkeypatch.setattr(knobs, "run_task", _fake_task)
    base = load_scene(SCENES / "drum-small.toml")
    settings = [Setting("reference", {"dt": 0.01}), Setting("broken", {"dt": 0.03})]
    out = tmp_path / "out"

    recs = knobs.run_tasks(base, settings, [1, 2], out, workers=2, progress=False)
    assert len(list(calls.iterdir())) == 4
    assert sorted(recs) == [("broken", 1), ("reference", 1), ("reference", 2)]
    assert sorted(p.name for p in (out / knobs.TASK_DIR).iterdir()) == \
        ["broken_seed1.json", "reference_seed1.json", "reference_seed2.json"]

    # a rerun with a third seed runs only what is missing: the raised task and seed 3
    recs = knobs.run_tasks(base, settings, [1, 2, 3], out, workers=2, progress=False)
    assert len(list(calls.iterdir())) == 4 + 3
    assert sorted(p.name for p in calls.glob("*_1")) == ["broken_2_1"]
    assert len(recs) == 5

    # --report-only: the stored records, nothing run
    recs = knobs.run_tasks(base, settings, [1, 2, 3, 4], out, workers=2, progress=False,
                           run=False)
    assert len(recs) == 5 and len(list(calls.iterdir())) == 7

    # a stored task made for another scene (here: another time step) is run again
    path = knobs.task_path(out, settings[0], 1)
    rec = json.loads(path.read_text())
    rec["digest"] = "another scene"
    path.write_text(json.dumps(rec))
    knobs.run_tasks(base, settings, [1], out, workers=1, progress=False)
    assert (calls / "reference_1_1").exists()
    assert len(list(calls.iterdir())) == 8


# ----------------------------------------------------------------- end to end
def test_quick_run_end_to_end(tmp_path):
    """--quick: drum-small, 2 seeds × 2 settings, 140 τ per run, through the calibration; a
    rerun runs nothing."""
    from runs.bench import dem as bench_dem

    parser = argparse.ArgumentParser()
    bench_dem.add_arguments(parser)
    args = parser.parse_args(["--quick", "--parts", "knobs", "--out", str(tmp_path)])
    assert bench_dem.run(args) == 0
    report = json.loads((tmp_path / "bench_knobs.json").read_text())
    assert (tmp_path / "bench_knobs.png").stat().st_size > 0
    assert "cheapest setting" in (tmp_path / "bench_knobs.txt").read_text()
    assert len(list((tmp_path / knobs.TASK_DIR).glob("*.json"))) == 4
    rows = {r["setting"]: r for r in report["rows"]}
    assert set(rows) == {"reference", "default"}
    for r in rows.values():
        assert r["n_ok"] == 2 and r["cpu_time"]["mean"] > 0
        for obs in knobs.OBSERVABLES:
            assert math.isfinite(r["obs"][obs]["mean"]), obs
    assert 15 < rows["reference"]["obs"]["theta_dyn"]["mean"] < 40
    assert 0.5 < rows["reference"]["obs"]["phi_bulk"]["mean"] < 0.91
    assert rows["reference"]["obs"]["theta_dyn"]["bias"] == 0.0
    assert math.isfinite(rows["default"]["obs"]["gamma0"]["bias_err"])
    # the reference halves dt and doubles the iterations: it costs more CPU per run
    assert rows["reference"]["cpu_time"]["mean"] > rows["default"]["cpu_time"]["mean"]
    # overlaps grow with dt (about 0.5·dt·d)
    ov = {k: np.mean([t["overlap"] for t in report["tasks"] if t["setting"] == k])
          for k in rows}
    assert ov["reference"] < ov["default"]

    stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / knobs.TASK_DIR).iterdir()}
    args.force = True          # the tables are rewritten; the finished tasks are kept
    assert bench_dem.run(args) == 0
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / knobs.TASK_DIR).iterdir()} == stamp


@pytest.mark.parametrize("argv, message", [
    (["--knob-settings", "dt0.01", "nope"], "unknown knob setting 'nope'"),
    (["--seeds", "0"], "--seeds 0: give N >= 1"),
    (["--seeds", "3", "-1"], "--seeds 3 -1"),
])
def test_bad_knobs_arguments_give_one_line(tmp_path, capsys, argv, message):
    from runs.cli import main

    out = tmp_path / "out"
    assert main(["bench", "dem", "--parts", "knobs", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("avalanche bench dem: error: ") and message in err[0]
    assert not (out / knobs.TASK_DIR).exists()

