"""Replicas (run.replicas, avalanche run --replicas): parallel = sequential bit for bit,
the combined uncertainty shrinks as 1/√R, a rerun redoes only the missing replica, bad
counts are refused."""
from __future__ import annotations

import concurrent.futures as cf
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from coarse_grain import read_fields
from coarse_grain.combine import combine_estimates
from dem.h5md import TrajectoryReader
from dem.scene import load_scene
from runs.cli import main
from runs.pipeline import grain_stages, run_pipeline

from conftest import SCENES

#: drum-small on a short schedule: seconds per replica, still a flowing layer to calibrate
SHORT = {"settle_time": 20.0, "warmup_time": 40.0, "record_time": 60.0}
SEEDS = (3, 4)


def _scene(**run):
    return load_scene(SCENES / "drum-small.toml").replace(scene={"seed": SEEDS[0]},
                                                          run=dict(SHORT, **run))


def _values(path):
    cal = json.loads(path.read_text())
    return {k: (v["value"], v["uncertainty"]) for k, v in cal.items() if k != "method"}


def _positions(path):
    with TrajectoryReader(path) as tr:
        return tr.read("position")


@pytest.fixture(scope="module")
def parallel_run(tmp_path_factory):
    """Two replicas of the short drum-small, run on a pool of two processes."""
    out = tmp_path_factory.mktemp("replicas") / "drum-small"
    res = run_pipeline(_scene(replicas=2), out, progress=False, workers=2)
    return out, res


@pytest.mark.slow
def test_parallel_replicas_are_the_seeds_run_one_after_the_other(parallel_run, tmp_path):
    out, res = parallel_run
    assert [r["seed"] for r in res.replicas] == list(SEEDS)
    assert all(all(r["ran"].values()) for r in res.replicas) and all(res.ran.values())
    for k, seed in enumerate(SEEDS, start=1):   # one after the other, in this process
        alone = tmp_path / f"seed{seed}"
        for st in grain_stages(_scene().replace(scene={"seed": seed}), alone):
            st.execute()
        assert np.array_equal(_positions(out / "dem" / f"replica-{k}" / "trajectory.h5"),
                              _positions(alone / "dem" / "trajectory.h5"))
        assert (_values(out / "cg" / f"replica-{k}" / "calibration.json")
                == _values(alone / "cg" / "calibration.json"))
    # the seeds differ: the two replicas are not one run twice
    assert not np.array_equal(_positions(out / "dem" / "replica-1" / "trajectory.h5"),
                              _positions(out / "dem" / "replica-2" / "trajectory.h5"))
    combined = json.loads((out / "cg" / "calibration.json").read_text())
    per = [_values(out / "cg" / f"replica-{k}" / "calibration.json") for k in (1, 2)]
    assert combined["method"]["seeds"] == list(SEEDS) and combined["method"]["replicas"] == 2
    assert combined["method"]["per_replica"]["theta_dyn"]["value"] == [p["theta_dyn"][0]
                                                                       for p in per]
    assert combined["theta_dyn"]["value"] == pytest.approx(
        np.mean([p["theta_dyn"][0] for p in per]), rel=1e-12)
    # the comparison's DEM side is the replicas' mean profile, and says so
    mean = read_fields(out / "cg").layer["R_perp_mean"]
    reps = [read_fields(out / "cg" / f"replica-{k}").layer["R_perp_mean"] for k in (1, 2)]
    both = np.isfinite(reps[0]) & np.isfinite(reps[1])
    assert both.sum() > 10 and np.allclose(mean[both], 0.5 * (reps[0] + reps[1])[both])
    cmp_ = json.loads((out / "report" / "comparison.json").read_text())
    assert cmp_["dem_replicas"]["seeds"] == list(SEEDS)


def _draws(rng, R, n_draws, n_blocks, sigma_block, sigma_replica=0.0):
    """Synthetic replicas: n_blocks block values each, N(offset, sigma_block²), the offset
    N(0, sigma_replica²) per replica; (values, uncertainties) as Calibration makes them."""
    blocks = (rng.normal(0.0, sigma_block, (n_draws, R, n_blocks))
              + rng.normal(0.0, sigma_replica, (n_draws, R, 1)))
    return blocks.mean(-1), blocks.std(-1, ddof=1) / np.sqrt(n_blocks)


def _combined(values, uncertainties, n_blocks):
    res = [combine_estimates(v, u, [n_blocks] * len(v)) for v, u in zip(values, uncertainties)]
    return (np.array([r["value"] for r in res]), np.array([r["uncertainty"] for r in res]))


def test_combined_uncertainty_shrinks_as_one_over_sqrt_r():
    """Independent blocks, σ_block = 1, 4 blocks: one replica's value has σ = 0.5.

    Over 3000 draws per R (R = 2..32) the mean combined uncertainty times √R stays at
    σ within 3 % (measured: within 1.5 %; the pooled estimate has R·4 − 1 degrees of
    freedom), the log-log slope is −1/2 within 0.01, and the uncertainty is the real
    scatter of the combined value: RMS ratio within 10 % (measured 0.92 at R = 2, where
    the F test falls back on the one-degree-of-freedom scatter in 5 % of the draws,
    0.95-1.02 above; 3000 draws give ±1.3 %)."""
    rng = np.random.default_rng(17)
    Rs = np.array([2, 4, 8, 16, 32])
    mean_unc = []
    for R in Rs:
        v, u = _draws(rng, R, 3000, 4, 1.0)
        m, unc = _combined(v, u, 4)
        assert np.mean(unc) * np.sqrt(R) == pytest.approx(0.5, rel=0.03)
        assert np.sqrt(np.mean(m**2)) / np.sqrt(np.mean(unc**2)) == pytest.approx(1.0, abs=0.10)
        mean_unc.append(np.mean(unc))
    slope = np.polyfit(np.log(Rs), np.log(mean_unc), 1)[0]
    assert slope == pytest.approx(-0.5, abs=0.01)


def test_combined_uncertainty_is_the_scatter_when_replicas_differ_more_than_their_blocks():
    """Replicas offset by σ = 1 each, blocks within σ = 1 (a block error of 0.5): the blocks
    alone would claim 0.5/√R, the truth is 1.12/√R. From R = 8 the combination sees it
    (the F test) and its RMS uncertainty is the scatter of the combined value within 6 %
    (measured within 2 %)."""
    rng = np.random.default_rng(5)
    for R in (8, 16, 32):
        v, u = _draws(rng, R, 3000, 4, 1.0, sigma_replica=1.0)
        m, unc = _combined(v, u, 4)
        true = np.sqrt(0.25 + 1.0) / np.sqrt(R)
        assert np.sqrt(np.mean(m**2)) == pytest.approx(true, rel=0.06)
        assert np.sqrt(np.mean(unc**2)) == pytest.approx(true, rel=0.06)


@pytest.mark.slow
def test_rerun_redoes_only_the_missing_replica(parallel_run, tmp_path, monkeypatch):
    import coarse_grain
    import dem
    from runs import executors

    src, _ = parallel_run
    out = tmp_path / "drum-small"
    shutil.copytree(src, out)
    shutil.rmtree(out / "dem" / "replica-2")
    shutil.rmtree(out / "cg" / "replica-2")
    calls = {"simulate": [], "coarse-grain": [], "calibrate": []}
    real = (dem.simulate, coarse_grain.coarse_grain_trajectory, coarse_grain.calibrate_directory)

    def counted(name, func, record):
        def wrapper(*args, **kwargs):
            calls[name].append(record(*args))
            return func(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(dem, "simulate",
                        counted("simulate", real[0], lambda scene, d: (scene.scene.seed, Path(d))))
    monkeypatch.setattr(coarse_grain, "coarse_grain_trajectory",
                        counted("coarse-grain", real[1], lambda traj, d: Path(d)))
    monkeypatch.setattr(coarse_grain, "calibrate_directory",
                        counted("calibrate", real[2], lambda d: Path(d)))
    # the same executor path, on threads: the patched functions are seen by the tasks
    monkeypatch.setattr(executors, "make_executor",
                        lambda workers, scheduler: (cf.ThreadPoolExecutor(workers), None))
    res = run_pipeline(_scene(replicas=2), out, progress=False)
    assert calls["simulate"] == [(SEEDS[1], out / "dem" / "replica-2")]
    assert calls["coarse-grain"] == calls["calibrate"] == [out / "cg" / "replica-2"]
    assert [r["ran"] for r in res.replicas] == [
        dict.fromkeys(("simulate", "coarse-grain", "calibrate"), False),
        dict.fromkeys(("simulate", "coarse-grain", "calibrate"), True)]
    assert np.array_equal(_positions(out / "dem" / "replica-2" / "trajectory.h5"),
                          _positions(src / "dem" / "replica-2" / "trajectory.h5"))


@pytest.mark.parametrize("bad", ["0", "-1", "x"])
def test_bad_replica_count_is_one_error_line(tmp_path, monkeypatch, capsys, bad):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["run", "drum-small", "--replicas", bad, "-o", str(tmp_path / "out")])
    assert exc.value.code == 2
    errors = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
    assert len(errors) == 1 and errors[0].startswith("avalanche run: error: argument --replicas")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text,what", [
    ("replicas = 0", "run.replicas = 0 is out of range"),
    ("replicas = 2.5", "run.replicas: expected an integer"),
])
def test_bad_replicas_key_is_one_error_line(tmp_path, capsys, text, what):
    scene = tmp_path / "d.toml"
    scene.write_text((SCENES / "drum-small.toml").read_text().replace(
        "[run]\n", f"[run]\n{text}\n"))
    assert main(["run", str(scene), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and what in err and err.startswith("avalanche run: error:")
    assert not (tmp_path / "out").exists()


def test_a_replica_seed_out_of_range_is_one_error_line(tmp_path, capsys):
    """A heap runs as replicas too (tests/test_replicas_open_piles.py); the last replica's
    seed, seed + R − 1, must be in the scene's range, checked before any work."""
    scene = tmp_path / "h.toml"
    scene.write_text((SCENES / "heap-small.toml").read_text().replace(
        "seed = 1", f"seed = {2**63 - 1}"))
    assert main(["run", str(scene), "--replicas", "2", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "scene.seed" in err, err
    assert not (tmp_path / "out").exists()
