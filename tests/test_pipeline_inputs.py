"""run_pipeline checks every input before the first stage; the calibration drum is chosen
from the scene's contents (size and grains), never its file name, and named in the output."""
from __future__ import annotations

import json

import pytest

from continuum import ContinuumError
from dem.errors import SceneError
from dem.scene import load_scene
from runs.cli import main
from runs.pipeline import calibration_scene, check_inputs, run_pipeline

from conftest import SCENES


def _copy(tmp_path, bundled, name, **changes):
    """``bundled``.toml copied to ``name``.toml, with ``key = value`` lines replaced."""
    text = (SCENES / f"{bundled}.toml").read_text()
    for key, value in changes.items():
        lines = text.splitlines()
        hits = [i for i, ln in enumerate(lines) if ln.split("=")[0].strip() == key]
        assert hits, key
        lines[hits[0]] = f"{key} = {value}"
        text = "\n".join(lines) + "\n"
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("bundled, drum", [("heap-small", "drum-small"), ("heap", "drum"),
                                           ("avalanche-small", "drum-small"),
                                           ("avalanche", "drum")])
def test_the_drum_does_not_depend_on_the_file_name(tmp_path, bundled, drum):
    # the issue: heap-small.toml copied to myheap.toml was calibrated on the full drum
    path = _copy(tmp_path, bundled, "myheap")
    assert calibration_scene(load_scene(path)) == SCENES / f"{drum}.toml"
    # and a scene named like a small one is not small for that
    big = _copy(tmp_path, bundled, "big-small")
    assert calibration_scene(load_scene(big)) == SCENES / f"{drum}.toml"


def test_the_size_class_is_the_nearest_in_log_length(tmp_path):
    # bundled heaps: 30 d (small) and 100 d; the geometric mean is 54.8 d
    for length, drum in ((20.0, "drum-small"), (54.0, "drum-small"), (56.0, "drum"),
                         (400.0, "drum")):
        path = _copy(tmp_path, "heap-small", "h", length_d=length)
        assert calibration_scene(load_scene(path)).stem == drum, length


@pytest.mark.parametrize("key, value, table", [("friction", 0.3, "grains"),
                                               ("density", 2500.0, "grains"),
                                               ("diameter", 0.003, "grains")])
def test_other_grains_are_refused_with_the_way_out(tmp_path, key, value, table):
    path = _copy(tmp_path, "heap-small", "myheap", **{key: value})
    with pytest.raises(SceneError) as info:
        calibration_scene(load_scene(path))
    msg = str(info.value)
    assert f"{table}.{key} = {value:g} differs" in msg and "drum-small.toml" in msg
    assert "--calibration" in msg and str(path) in msg and len(msg.splitlines()) == 1


def test_wall_friction_must_match_too(tmp_path):
    text = (SCENES / "heap-small.toml").read_text().replace(
        "[walls]\nfriction = 0.5", "[walls]\nfriction = 0.8")
    path = tmp_path / "rough.toml"
    path.write_text(text)
    with pytest.raises(SceneError, match=r"walls.friction = 0.8 differs"):
        calibration_scene(load_scene(path))


def test_a_scene_of_other_grains_creates_nothing(tmp_path, capsys):
    path = _copy(tmp_path, "heap-small", "myheap", friction=0.3)
    out = tmp_path / "u" / "myheap"
    assert main(["run", str(path), "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "grains.friction = 0.3 differs" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "u").exists()


@pytest.fixture
def cal_nan(tmp_path):
    path = tmp_path / "cal_nan.json"
    path.write_text('{"gamma0": {"value": NaN}, "theta_dyn": {"value": 20.0}}')
    return path


def test_a_bad_calibration_file_is_refused_before_any_stage(tmp_path, cal_nan):
    # the issue: refused only after simulate and coarse-grain, leaving dem/, cg/, continuum/
    out = tmp_path / "u" / "heap-small"
    with pytest.raises(ContinuumError, match="cal_nan.json: key 'gamma0'"):
        run_pipeline(SCENES / "heap-small.toml", out, calibration=cal_nan, progress=False)
    assert not (tmp_path / "u").exists()
    # a contradicting one (item 2's check) is refused the same way
    cal = {"gamma0": {"value": 40.0}, "theta_dyn": {"value": 24.0}, "Gamma": {"value": 20.0}}
    (tmp_path / "c.json").write_text(json.dumps(cal))
    with pytest.raises(ContinuumError, match="Gamma = 20.0 contradicts"):
        run_pipeline(SCENES / "heap-small.toml", out, calibration=tmp_path / "c.json",
                     progress=False)
    assert not (tmp_path / "u").exists()


def test_cli_bad_calibration_is_one_line_and_leaves_nothing(tmp_path, cal_nan, capsys):
    out = tmp_path / "u" / "heap-small"
    assert main(["run", "heap-small", "--calibration", str(cal_nan), "-o", str(out),
                 "--no-progress"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "u").exists()


def test_bad_scene_and_output_directory_are_refused_first(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scene]\nkind = 'heap'\n[heap]\nlength_d = -1.0\n")
    with pytest.raises(SceneError, match="heap.length_d"):
        run_pipeline(bad, tmp_path / "u" / "bad", progress=False)
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(NotADirectoryError):
        run_pipeline(SCENES / "heap-small.toml", blocker / "heap-small", progress=False)
    # the drum's run goes beside this one: a regular file there is refused too
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "drum-small").write_text("")
    with pytest.raises(NotADirectoryError):
        run_pipeline(SCENES / "heap-small.toml", tmp_path / "v" / "heap-small", progress=False)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["bad.toml", "drum-small", "file", "v"]


def test_an_output_directory_named_like_the_drum_is_refused(tmp_path):
    # out/../drum-small is where the calibration drum runs: the heap would share it
    with pytest.raises(FileExistsError, match="calibration drum drum-small"):
        check_inputs(SCENES / "heap-small.toml", tmp_path / "drum-small")
    assert not (tmp_path / "drum-small").exists()


def test_a_given_drum_is_checked_like_the_chosen_one(tmp_path):
    scene, out, drum, drum_out = check_inputs(SCENES / "avalanche-small.toml",
                                              tmp_path / "a", calibrate_on=SCENES / "drum.toml")
    assert drum.name == "drum" and drum_out == tmp_path / "drum"
    with pytest.raises(SceneError, match="calibrated on a drum scene, not a heap"):
        check_inputs(SCENES / "avalanche-small.toml", tmp_path / "a",
                     calibrate_on=SCENES / "heap-small.toml")
    other = _copy(tmp_path, "drum-small", "glass", density=2500.0)
    with pytest.raises(SceneError, match="grains.density = 7800 differs"):
        check_inputs(SCENES / "avalanche-small.toml", tmp_path / "a", calibrate_on=other)


@pytest.mark.slow
def test_copied_heap_runs_on_the_small_drum_and_says_so(tmp_path, capsys):
    path = _copy(tmp_path, "heap-small", "myheap")
    out = tmp_path / "u" / "myheap"
    assert main(["run", str(path), "-o", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    drum = SCENES / "drum-small.toml"
    assert (tmp_path / "u" / "drum-small" / "cg" / "calibration.json").exists()
    assert not (tmp_path / "u" / "drum").exists()
    cmp_ = json.loads((out / "report" / "comparison.json").read_text())
    assert cmp_["calibration_scene"] == dict(name="drum-small", path=str(drum),
                                             run=str(tmp_path / "u" / "drum-small"))
    assert f"calibration: from the run of drum-small ({drum})" in printed
    assert "calibration drum run: ran" in printed
    # the total includes the drum's run, which is also reported on its own
    res = run_pipeline(path, out, progress=False)
    assert not any(res.ran.values()) and res.calibration_run["ran"] is False
    assert res.wall_time >= res.calibration_run["wall_time"]
    drum_time = float(printed.split("calibration drum run: ran, ")[1].split(" s")[0])
    total = float(printed.rsplit("(", 1)[1].split(" s)")[0])
    assert total >= drum_time > 0


@pytest.mark.parametrize("scene", ["drum-small", "heap-small", "avalanche-small", "incline-small"])
def test_the_simulation_key_has_the_scene_kind_own_table_only(tmp_path, scene):
    """A key of another kind's table (say a new [incline] key) leaves a heap's stage hash
    alone; one of its own table, its grains or its engine changes it."""
    import dataclasses

    from dem.scene import KINDS
    from runs.pipeline import grain_stages

    sc = load_scene(SCENES / f"{scene}.toml")
    kind = sc.scene.kind
    key = grain_stages(sc, tmp_path)[0].hash
    other = next(k for k in KINDS if k != kind)
    table = getattr(sc, other)
    first = dataclasses.fields(table)[0]
    changed = dataclasses.replace(sc, **{other: dataclasses.replace(
        table, **{first.name: getattr(table, first.name) * 1.5})})
    assert grain_stages(changed, tmp_path)[0].hash == key
    own = getattr(sc, kind)
    f = next(f for f in dataclasses.fields(own) if isinstance(getattr(own, f.name), float))
    assert grain_stages(sc.replace(**{kind: {f.name: getattr(own, f.name) * 1.01}}),
                        tmp_path)[0].hash != key
    assert grain_stages(sc.replace(grains={"friction": 0.4}), tmp_path)[0].hash != key


@pytest.mark.parametrize("scene", ["incline-small", "drum-small"])
def test_a_change_of_what_is_recorded_makes_only_the_contact_runs_stale(tmp_path, scene,
                                                                        monkeypatch):
    """The simulation key of a run that records contacts holds the contacts' revision
    (dem.engine.CONTACTS_REVISION, which runs/ reads through dem's face): a new revision
    makes it stale; a run without contacts keeps its key."""
    import dem
    import dem.engine
    from runs.pipeline import grain_stages

    sc = load_scene(SCENES / f"{scene}.toml")
    key = grain_stages(sc, tmp_path)[0].hash
    new = dem.engine.CONTACTS_REVISION + 1
    monkeypatch.setattr(dem.engine, "CONTACTS_REVISION", new)
    monkeypatch.setattr(dem, "CONTACTS_REVISION", new)     # the face's copy, what runs/ reads
    assert (grain_stages(sc, tmp_path)[0].hash != key) == sc.run.stresses
