"""Benchmarks write where the user says (default out/bench/NAME), never over a result without --force."""
from __future__ import annotations

import pytest

from runs.bench import RESULTS
from runs.cli import main


@pytest.fixture()
def quick_continuum_bench(monkeypatch, tmp_path):
    """bench continuum on two coarse grids and no throughput part, run from ``tmp_path``."""
    from runs.bench import continuum

    monkeypatch.setattr(continuum, "QUICK_GRIDS", (16, 32))
    monkeypatch.setattr(continuum, "throughput", lambda: {"upwind": 1.0})
    monkeypatch.chdir(tmp_path)
    return ["bench", "continuum", "--quick", "--cases", "avalanche"]


def _stored():
    return {p: p.stat().st_mtime_ns for p in (RESULTS / "continuum").iterdir()}


def test_default_is_out_bench_name_and_never_the_stored_results(quick_continuum_bench, tmp_path,
                                                                 capsys):
    stored = _stored()
    assert main(quick_continuum_bench) == 0
    out = tmp_path / "out" / "bench" / "continuum"
    assert {p.name for p in out.iterdir()} == {"results.json", "table.txt", "pareto.png"}
    assert _stored() == stored
    capsys.readouterr()
    # an existing result is not overwritten without --force, and nothing runs first
    before = (out / "results.json").stat().st_mtime_ns
    assert main(quick_continuum_bench) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("avalanche bench continuum: error: ")
    assert "--force" in err[0] and (out / "results.json").stat().st_mtime_ns == before
    assert main(quick_continuum_bench + ["--force"]) == 0
    assert (out / "results.json").stat().st_mtime_ns != before


def test_stored_results_need_force(quick_continuum_bench, capsys):
    stored = _stored()
    assert main(quick_continuum_bench + ["--out", str(RESULTS / "continuum")]) == 2
    assert "--force" in capsys.readouterr().err
    assert _stored() == stored


def test_bad_cases_leave_no_result_files(quick_continuum_bench, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "continuum", "--cases", "nope", "--out", str(tmp_path / "b")])
    assert exc.value.code == 2
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("stage,result", [
    ("dem", "bench_dem.json"), ("dem-skips", "dem_skips.json"),
    ("coarse-grain", "bench_coarse_grain.json"), ("continuum", "results.json"),
    ("stability", "stability.json"), ("restore-effect", "restore_effect.json"),
    ("threads", "threads.json"),
])
def test_every_bench_refuses_an_existing_result_before_any_work(tmp_path, monkeypatch, capsys,
                                                               stage, result):
    monkeypatch.chdir(tmp_path)
    name = stage.replace("-", "_")
    out = tmp_path / "out" / "bench" / name
    out.mkdir(parents=True)
    (out / result).write_text("{}\n")
    assert main(["bench", stage]) == 2
    err = capsys.readouterr().err
    assert f"out/bench/{name}/{result} exists" in err and "--force" in err
    assert (out / result).read_text() == "{}\n" and len(list(out.iterdir())) == 1
