"""bench engines: Pymunk and LAMMPS side by side; the Hooke contact's overlap, the reference, the cache.

A Hooke contact carries a load F at the overlap F/k_n, so at the same load (the same
pile under the same gravity) the mean overlap scales as 1/k_n. The flowing layer's
collisions overlap as v·√(m/k_n) instead (a weaker, 1/√k_n scaling), and they are a
minority of the contacts in a half-filled drum: between k_n = 300 and 1000 the quick
bench gave a ratio of 3.09 against 10/3 (−7 %; 3.07 at 20 steps per contact), so the
test asks for 20 %.

The end-to-end test needs LAMMPS (skipped without the extra, as tests/test_lammps.py);
the argument checks and the scene's TOML round trip do not.
"""
from __future__ import annotations

import importlib.util
import json
import math

import pytest

from conftest import SCENES
from runs.cli import main

HAVE_LAMMPS = all(importlib.util.find_spec(m) is not None for m in ("lammps", "mpi4py"))
needs_lammps = pytest.mark.skipif(
    not HAVE_LAMMPS, reason="the lammps extra is not installed (pip install -e '.[lammps]')")


@needs_lammps
@pytest.mark.slow
def test_quick_bench_end_to_end(tmp_path, capsys):
    out, runs = tmp_path / "out", tmp_path / "runs"
    argv = ["bench", "engines", "--quick", "--ranks", "1", "--out", str(out), "--runs", str(runs)]
    assert main(argv) == 0
    result = json.loads((out / "engines.json").read_text())
    assert (out / "engines.png").stat().st_size > 0
    table = (out / "engines.md").read_text()
    rows = {r["setting"]: r for r in result["rows"]}
    assert set(rows) == {"pymunk", "lammps-k300", "lammps-k1000"}
    assert {r["engine"] for r in rows.values()} == {"pymunk", "lammps"}
    assert all(f"| {name}" in table for name in rows)
    # the stiffest LAMMPS run is the reference, and its error against itself is zero
    assert result["reference"] == "lammps-k1000"
    ref = rows["lammps-k1000"]
    for key in ("theta_dyn", "gamma0", "surface", "R_mean"):
        assert ref["d_" + key] == 0.0 and ref["d_" + key + "_err"] == 0.0
    for r in rows.values():
        assert r["replicas"] == 2 and all(r["simulated_now"])
        for key in ("theta_dyn", "gamma0", "surface", "R_mean", "overlap_mean",
                    "wall_s_per_tau", "grain_steps_per_s"):
            assert math.isfinite(r[key]), (r["setting"], key)
        assert math.isfinite(r["theta_dyn_err"]) and r["theta_dyn_err"] > 0
    # Hooke at fixed load: the mean overlap is F/k_n (module doc)
    ratio = rows["lammps-k300"]["overlap_mean"] / rows["lammps-k1000"]["overlap_mean"]
    assert ratio == pytest.approx(1000 / 300, rel=0.2)
    # the time step follows the stiffness: t_c ∝ 1/√k_n
    assert rows["lammps-k300"]["dt_tau"] / ref["dt_tau"] == pytest.approx(math.sqrt(1000 / 300),
                                                                         rel=0.02)
    # a rerun computes nothing (every stage is cached) and gives the same numbers
    records = {p: p.stat().st_mtime_ns for p in runs.rglob("stage-*.json")}
    assert len(records) == 3 * (2 * 4 + 1)   # per run: 2 × (simulate, cg, calibrate, measure), combined
    capsys.readouterr()
    assert main(argv + ["--force"]) == 0
    assert {p: p.stat().st_mtime_ns for p in runs.rglob("stage-*.json")} == records
    again = {r["setting"]: r for r in json.loads((out / "engines.json").read_text())["rows"]}
    assert not any(any(r["simulated_now"]) for r in again.values())
    assert all(again[k]["theta_dyn"] == rows[k]["theta_dyn"]
               and again[k]["overlap_mean"] == rows[k]["overlap_mean"] for k in rows)


@needs_lammps
@pytest.mark.slow
def test_quick_bench_with_persistence_and_more_pymunk_replicas(tmp_path, capsys):
    out, runs = tmp_path / "out", tmp_path / "runs"
    argv = ["bench", "engines", "--quick", "--ranks", "1", "--stiffness", "300",
            "--pymunk-replicas", "4", "--reference-replicas", "3", "--persistence", "1,3",
            "--out", str(out), "--runs", str(runs)]
    assert main(argv) == 0
    result = json.loads((out / "engines.json").read_text())
    rows = {r["setting"]: r for r in result["rows"]}
    assert set(rows) == {"pymunk", "pymunk-p1", "lammps-k300"}
    assert rows["pymunk"]["persistence"] == 3 and rows["pymunk-p1"]["persistence"] == 1
    assert rows["lammps-k300"]["persistence"] is None
    assert [rows[k]["replicas"] for k in ("pymunk", "pymunk-p1", "lammps-k300")] == [4, 4, 3]
    # the replicas' own mean is the combined value (the combination's mean)
    p1 = rows["pymunk-p1"]
    assert p1["theta_dyn_replicas"] == pytest.approx(p1["theta_dyn"])
    assert len(p1["per_replica"]["gamma0"]) == 4 and math.isfinite(p1["gamma0_replicas_err"])
    # the persistence run against the scene's own: its difference and its line
    assert p1["p_theta_dyn"] == pytest.approx(p1["theta_dyn"] - rows["pymunk"]["theta_dyn"])
    notes = "\n".join(result["notes"])
    assert "collision_persistence 1 (pymunk-p1, 4 replicas) against the scene's 3" in notes
    assert "Pymunk − lammps-k300 on θ_dyn: known to" in notes
    # the engine really ran with the persistence asked for
    for name, p in (("pymunk-p1", 1), ("pymunk", 3)):
        record = json.loads((runs / name / "dem" / "replica-1" / "stage-simulate.json").read_text())
        assert record["settings"]["engine"]["collision_persistence"] == p


@pytest.mark.parametrize("extra, message", [
    (["--persistence", "0"], "0 is outside 1..1000"),
    (["--pymunk-replicas", "1"], "must be in 2..512"),
    (["--reference-replicas", "300"], "must be in 2..256"),
    (["--ranks", "2"], "--ranks 2: include 1"),
    (["--scene", "heap-small"], "bench engines runs a drum"),
    (["--stiffness", "0,1000"], "0 is outside 1..1e+09"),
    (["--stiffness", "soft"], "'soft' is not a number"),
    (["--replicas", "1"], "must be in 2..64"),
])
def test_bad_arguments_give_one_line_before_any_work(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    code = None
    try:
        code = main(["bench", "engines", "--quick", "--out", str(out),
                     "--runs", str(tmp_path / "runs"), *extra])
    except SystemExit as exc:        # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1]
    assert not out.exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("bench", ["engines", "scaling"])
def test_an_existing_result_is_kept_without_force(tmp_path, capsys, bench):
    out = tmp_path / "out"
    out.mkdir()
    (out / f"{bench}.json").write_text("{}\n")
    assert main(["bench", bench, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bench}.json exists" in err[0] and "--force" in err[0]
    assert (out / f"{bench}.json").read_text() == "{}\n"


def test_scaling_needs_one_rank(tmp_path, capsys):
    assert main(["bench", "scaling", "--ranks", "2", "--out", str(tmp_path / "out"),
                 "--runs", str(tmp_path / "runs")]) == 2
    assert "--ranks 2: include 1" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_scene_for_mpiexec_reads_back_as_the_same_scene():
    from dem.scene import load_scene, parse_scene
    from runs.bench import engines

    base = load_scene(SCENES / "drum-small.toml")
    s = engines.Setting("lammps-k3000-r2", "lammps", 3000.0, 2)
    sc = engines.setting_scene(base, s, True, 2).replace(scene={"seed": 7}, run={"replicas": 1})
    back = parse_scene(engines.scene_toml(sc))
    assert back == sc and back.engine.contact_steps == engines.QUICK_CONTACT_STEPS
    assert back.engine.name == "lammps" and back.scene.seed == 7


def test_settings_and_reference():
    from runs.bench.engines import settings_of

    settings, reference = settings_of([10000.0, 1000.0, 3000.0], [1, 2], 3000.0)
    assert [s.name for s in settings] == ["pymunk", "lammps-k1000", "lammps-k3000",
                                          "lammps-k10000", "lammps-k3000-r2"]
    assert reference == "lammps-k10000"
    # the several-rank run takes the listed stiffness nearest the scene's, in log
    assert settings_of([300.0, 1000.0], [1, 2], 3000.0)[0][-1].name == "lammps-k1000-r2"


def test_persistence_settings_keep_the_scene_own_run():
    from runs.bench.engines import settings_of

    settings, reference = settings_of([3000.0], [1], 3000.0, [3, 1, 5], 3)
    assert [s.name for s in settings] == ["pymunk", "pymunk-p1", "pymunk-p5", "lammps-k3000"]
    by = {s.name: s for s in settings}
    # the scene's own persistence is the run pymunk, whose scene (and cache key) is unchanged
    assert by["pymunk"].changes(False) == {"name": "pymunk"}
    assert by["pymunk-p1"].changes(False) == {"name": "pymunk", "collision_persistence": 1}
    assert reference == "lammps-k3000"


def test_replicas_of_each_engine():
    import argparse

    from dem.scene import load_scene
    from runs.bench import engines

    args = argparse.Namespace(replicas=4, pymunk_replicas=40, reference_replicas=20)
    base = load_scene(SCENES / "drum-small.toml")
    for s, n in ((engines.Setting("pymunk-p1", "pymunk", persistence=1), 40),
                 (engines.Setting("lammps-k3000", "lammps", 3000.0), 4),
                 (engines.Setting("lammps-k10000", "lammps", 10000.0), 20)):
        sc = engines.setting_scene(base, s, False, engines.replicas_of(s, args, "lammps-k10000"))
        assert sc.run.replicas == n
    sc = engines.setting_scene(base, engines.Setting("pymunk-p1", "pymunk", persistence=1),
                               False, 2)
    assert sc.engine.collision_persistence == 1 and sc.engine.name == "pymunk"


def test_replicas_needed_is_the_cheapest_way_to_the_target():
    from runs.bench.engines import replicas_needed

    sigma, cost, target = (2.0, 1.5), (7.0, 260.0), 0.3

    def err(n):
        return math.hypot(sigma[0] / math.sqrt(n[0]), sigma[1] / math.sqrt(n[1]))

    n = replicas_needed(sigma, cost, (4, 4), target)
    assert err(n) <= target
    best = min(((a, b) for a in range(4, 2000) for b in range(4, 200)
                if err((a, b)) <= target), key=lambda ab: ab[0] * cost[0] + ab[1] * cost[1])
    spent = n[0] * cost[0] + n[1] * cost[1]
    assert spent <= 1.01 * (best[0] * cost[0] + best[1] * cost[1])
    # a run already past its share keeps its replicas; the other makes up the rest
    n = replicas_needed(sigma, cost, (1000, 4), target)
    assert n[0] == 1000 and err(n) <= target and err((1000, n[1] - 1)) > target
    # reached already: nothing more
    assert replicas_needed(sigma, cost, (400, 100), target) == (400, 100)


def test_persistence_against_the_scene_own_run():
    from runs.bench.engines import add_errors, persistence_lines

    def row(name, theta, gamma0, p):
        return dict(setting=name, persistence=p, replicas=40, theta_dyn=theta,
                    theta_dyn_err=0.2, surface=28.0, surface_err=0.1, gamma0=gamma0,
                    gamma0_err=0.002, R_mean=3.2, R_mean_err=0.02)

    rows = add_errors([row("pymunk", 24.0, 0.140, 3), row("pymunk-p1", 23.0, 0.140, 1),
                       dict(row("lammps-k10000", 24.2, 0.130, None), replicas=20)],
                      "lammps-k10000")
    p1 = rows[1]
    assert p1["p_theta_dyn"] == pytest.approx(-1.0)
    assert p1["p_theta_dyn_err"] == pytest.approx(math.hypot(0.2, 0.2))
    assert p1["p_resolved_theta_dyn"] is True and p1["p_resolved_gamma0"] is False
    assert "p_theta_dyn" not in rows[0] and "p_theta_dyn" not in rows[2]
    (line,) = persistence_lines(rows)
    assert "θ_dyn 23.00 ± 0.20 against 24.00 ± 0.20 (Δ -1.00 ± 0.28° *)" in line


def test_errors_against_the_reference():
    from runs.bench.engines import add_errors

    rows = [dict(setting="a", theta_dyn=25.5, theta_dyn_err=0.3, surface=24.0, surface_err=0.4,
                 gamma0=0.44, gamma0_err=0.011, R_mean=3.0, R_mean_err=0.1),
            dict(setting="ref", theta_dyn=24.0, theta_dyn_err=0.4, surface=24.0, surface_err=0.3,
                 gamma0=0.40, gamma0_err=0.01, R_mean=3.0, R_mean_err=0.1)]
    a, ref = add_errors(rows, "ref")
    assert a["d_theta_dyn"] == pytest.approx(1.5) and a["d_theta_dyn_err"] == pytest.approx(0.5)
    assert a["resolved_theta_dyn"] is True and a["resolved_surface"] is False
    assert a["d_gamma0"] == pytest.approx(0.1)
    assert a["d_gamma0_err"] == pytest.approx(math.hypot(0.011 / 0.40, 0.44 * 0.01 / 0.16))
    assert ref["d_theta_dyn"] == 0.0 and ref["d_gamma0_err"] == 0.0


# ----------------------------------------------------------------- bench scaling
def test_scaling_drums_hold_the_grains_asked_for():
    from dem.scene import estimate_grain_count, load_scene
    from runs.bench.scaling import size_scene

    base = load_scene(SCENES / "drum-small.toml")
    for n in (10_000, 100_000):
        sc = size_scene(base, n, 300, 100)
        assert estimate_grain_count(sc) == pytest.approx(n, rel=0.005)
        # 100 steps at rest, then 300 timed steps and two frames (at their start and end)
        dt = sc.run.record_time / 300
        assert sc.run.settle_time / dt == pytest.approx(100) and sc.run.warmup_time == 0.0
        assert sc.run.record_interval == sc.run.record_time


def test_scaling_projection_is_grain_steps_over_the_parallel_rate():
    from dem.scene import load_scene
    from runs.bench.scaling import CORES, TARGET_GRAINS, projection

    base = load_scene(SCENES / "drum-small.toml")
    rows = [dict(n_grains=100_000, ranks=1, timed_wall_s=10.0, grain_steps_per_s=3e6),
            dict(n_grains=100_000, ranks=2, timed_wall_s=6.0, grain_steps_per_s=5e6),
            dict(n_grains=10_000, ranks=2, timed_wall_s=1.0, grain_steps_per_s=3e6)]
    # the stored whole runs are slower than the first steps: their rate is taken
    proj = projection(rows, base, (2e6, "stored"))
    assert proj["efficiency"] == pytest.approx(10.0 / 12.0)
    assert proj["per_core_rate"] == 2e6
    core_hours = TARGET_GRAINS * proj["steps"] / (2e6 * 10.0 / 12.0) / 3600.0
    for c, P in zip(proj["cores"], CORES):
        assert c["core_hours"] == pytest.approx(core_hours)
        assert c["wall_hours"] == pytest.approx(core_hours / P)
    assert projection(rows, base, (None, None))["per_core_rate"] == 3e6
