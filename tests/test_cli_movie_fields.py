"""avalanche movie --fields: fields coarse-grained from another run are refused, the same run
and a moved run are not; by the trajectory's identity fields.h5 records (trajectory_id), and
for fields written before it, by their packing fraction computed again."""
from __future__ import annotations

import json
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


def test_the_same_run_keeps_its_fields(two_runs, tmp_path):
    out = tmp_path / "m.gif"
    assert main(["movie", str(two_runs / "s7" / "trajectory.h5"), "--fields",
                 str(two_runs / "s7" / "cg" / "fields.h5"), "-o", str(out), "--stride", "5"]) == 0
    assert out.stat().st_size > 0


def _fields_copy(two_runs, tmp_path, edit):
    """A copy of s7's fields.h5 with its method attribute edited by ``edit(method)``."""
    import h5py

    path = tmp_path / "fields.h5"
    shutil.copy(two_runs / "s7" / "cg" / "fields.h5", path)
    with h5py.File(path, "r+") as f:
        method = json.loads(f.attrs["method"])
        edit(method)
        f.attrs["method"] = json.dumps(method)
        f.attrs.pop("trajectory_id", None)
    return path


def test_fields_record_the_trajectory_id(two_runs):
    import h5py

    from coarse_grain.io import trajectory_id

    tid = trajectory_id(two_runs / "s7" / "trajectory.h5")
    assert tid.startswith("sha256:") and tid != trajectory_id(two_runs / "s8" / "trajectory.h5")
    with h5py.File(two_runs / "s7" / "cg" / "fields.h5", "r") as f:
        assert f.attrs["trajectory_id"] == tid
        assert json.loads(f.attrs["method"])["trajectory_id"] == tid


def test_the_identity_decides(two_runs, tmp_path, capsys):
    """Same φ, another recorded identity: refused (the φ are not computed again)."""
    def other(method):
        method["trajectory_id"] = "sha256:" + "0" * 64

    fields = _fields_copy(two_runs, tmp_path, other)
    assert main(["movie", str(two_runs / "s7" / "trajectory.h5"), "--fields", str(fields),
                 "-o", str(tmp_path / "m.gif")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "trajectory_id sha256:0000" in err


def test_fields_without_an_identity_are_checked_by_their_packing_fraction(two_runs, tmp_path,
                                                                          capsys):
    """fields.h5 written before trajectory_id existed: the φ recomputation still decides."""
    fields = _fields_copy(two_runs, tmp_path, lambda method: method.pop("trajectory_id"))
    assert main(["movie", str(two_runs / "s8" / "trajectory.h5"), "--fields", str(fields),
                 "-o", str(tmp_path / "m.gif")]) == 2
    assert "packing fraction at t =" in capsys.readouterr().err
    assert main(["movie", str(two_runs / "s7" / "trajectory.h5"), "--fields", str(fields),
                 "-o", str(tmp_path / "m.gif"), "--stride", "5"]) == 0
