"""avalanche movie --fields: fields coarse-grained from another run are refused, a moved run is not."""
from __future__ import annotations

import shutil

import pytest

from runs.cli import main

from conftest import TINY_DRUM

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two tiny drums that differ only by their seed, the first one coarse-grained."""
    import coarse_grain
    import dem
    from dem.scene import parse_scene

    root = tmp_path_factory.mktemp("two-runs")
    for seed in (7, 8):
        scene = parse_scene(TINY_DRUM.format(seed=seed), f"tiny-{seed}.toml")
        dem.simulate(scene, root / f"s{seed}", progress=False)
    coarse_grain.coarse_grain_trajectory(root / "s7" / "trajectory.h5", root / "s7" / "cg",
                                         figures=False)
    return root


def test_fields_of_another_run_are_refused(two_runs, tmp_path, capsys):
    out = tmp_path / "m.gif"
    assert main(["movie", str(two_runs / "s8" / "trajectory.h5"), "--fields",
                 str(two_runs / "s7" / "cg" / "fields.h5"), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "another trajectory" in err
    assert not out.exists()


def test_a_moved_run_keeps_its_fields(two_runs, tmp_path):
    moved = tmp_path / "moved"
    shutil.copytree(two_runs / "s7", moved)   # the recorded source path is not this one
    out = tmp_path / "m.gif"
    assert main(["movie", str(moved / "trajectory.h5"), "--fields",
                 str(moved / "cg" / "fields.h5"), "-o", str(out), "--stride", "5"]) == 0
    assert out.stat().st_size > 0
