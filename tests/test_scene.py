"""Scene files: every kind of bad input gives one line naming the file and key, exit status 2."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from dem.errors import SceneError
from dem.scene import load_scene, parse_scene
from runs.cli import main

from conftest import SCENES

MINIMAL = '[scene]\nkind = "drum"\n'


def test_bundled_scenes_load():
    for name in ("drum", "drum-small"):
        scene = load_scene(SCENES / f"{name}.toml")
        assert scene.scene.kind == "drum"
        assert scene.text.startswith("#")  # the file's own text is kept for the trajectory
    drum = load_scene(SCENES / "drum.toml")
    # the defaults
    assert drum.drum.diameter_d == 40 and drum.drum.fill_fraction == 0.5
    assert drum.drum.froude == 2e-3 and drum.grains.diameter == 0.002
    assert drum.grains.friction == drum.walls.friction == 0.5
    assert drum.grains.restitution == drum.walls.restitution == 0.5
    assert (drum.grains.size_min, drum.grains.size_max) == (0.9, 1.1)


@pytest.mark.parametrize("body, expected", [
    ('[grains]\nfriciton = 0.3\n', ["grains.friciton", "did you mean 'friction'"]),
    ('[grain]\nfriction = 0.3\n', ["unknown table [grain]", "did you mean 'grains'"]),
    ('[grains]\nfriction = "high"\n', ["grains.friction", "expected a number"]),
    ('[grains]\nfriction = -0.1\n', ["grains.friction = -0.1", "out of range", ">= 0"]),
    ('[grains]\ndiameter = 0.0\n', ["grains.diameter", "> 0"]),
    ('[grains]\ndiameter = nan\n', ["grains.diameter", "NaN"]),
    ('[drum]\nfroude = inf\n', ["drum.froude", "out of range"]),
    ('[engine]\niterations = 2.5\n', ["engine.iterations", "expected an integer"]),
    ('[engine]\nsolver = "fast"\n', ["engine.solver", "one of 'auto', 'baseline'"]),
    ('[run]\nfields = ["position", "force"]\n', ["run.fields", "one of"]),
    ('[grains]\nsize_min = 0.5\nsize_max = 1.5\n[drum]\ndiameter_d = 5.0\n',
     ["drum.diameter_d", "too small"]),
    ('[grains]\nsize_min = 0.8\nsize_max = 1.1\n', ["size_min + grains.size_max", "allowed: 2"]),
    ('[drum]\ndiameter_d = 1000.0\nfill_fraction = 0.9\n', ["grains", "at most"]),
    ('[run]\nrecord_time = 1e8\nrecord_interval = 1.0\n', ["frames", "at most 1e6"]),
    ('[run]\nrecord_interval = 0.001\n', ["record_interval", "shorter than"]),
    ('[engine]\nthreads = 2\n', ["engine.threads = 2", 'engine.solver = "baseline"']),
])
def test_bad_scene_message(body, expected):
    with pytest.raises(SceneError) as info:
        parse_scene(MINIMAL + body, "bad.toml")
    msg = str(info.value)
    assert msg.startswith("bad.toml: ")
    assert "\n" not in msg
    for part in expected:
        assert part in msg


def test_missing_kind_and_bad_toml():
    with pytest.raises(SceneError, match="missing key scene.kind"):
        parse_scene("[scene]\nseed = 1\n", "s.toml")
    with pytest.raises(SceneError, match="missing table \\[scene\\]"):
        parse_scene("[drum]\nfroude = 0.001\n", "s.toml")
    with pytest.raises(SceneError, match="not valid TOML"):
        parse_scene("[scene\nkind = 1", "s.toml")


def test_missing_file(tmp_path):
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene(tmp_path / "nope.toml")


def test_infinite_sleep_threshold_is_allowed():
    scene = parse_scene(MINIMAL + "[engine]\nsleep_time_threshold = inf\n")
    assert math.isinf(scene.engine.sleep_time_threshold)


def test_replace_validates():
    scene = parse_scene(MINIMAL)
    assert scene.replace(engine={"dt": 0.01}).engine.dt == 0.01
    with pytest.raises(SceneError, match="engine.dt"):
        scene.replace(engine={"dt": -1.0})


@pytest.mark.parametrize("body", [
    '[grains]\nfriciton = 0.3\n',
    '[drum]\nfroude = -1\n',
    '[engine]\ndt = "small"\n',
])
def test_cli_bad_scene_exit_status_2(tmp_path, capsys, body):
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL + body)
    assert main(["simulate", str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0]
    assert not (tmp_path / "out" / "trajectory.h5").exists()


def test_cli_missing_scene_in_a_real_process(tmp_path):
    """The installed command: exit status 2, one line, no traceback."""
    proc = subprocess.run([sys.executable, "-m", "runs.cli", "simulate",
                           str(tmp_path / "missing.toml"), "-o", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "missing.toml: no such scene file" in proc.stderr


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith("avalanche ")
    from runs.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert "simulate" in sub.choices
    for name in sub.choices:
        with pytest.raises(SystemExit) as info:
            main([name, "--help"])
        assert info.value.code == 0
        assert "usage:" in capsys.readouterr().out


def test_two_threads_run_chipmunks_threaded_space():
    """threads = 2 (with the baseline solver it needs) builds and steps a drum."""
    import dem.drum
    import numpy as np

    scene = parse_scene(MINIMAL + '[engine]\nthreads = 2\nsolver = "baseline"\n')
    setup = dem.drum.build(scene, np.random.default_rng(1))
    assert setup.space.threaded and setup.space.threads == 2
    for _ in range(20):
        setup.space.step(scene.engine.dt)


def test_a_directory_named_like_a_bundled_scene_does_not_hide_it(tmp_path, monkeypatch):
    from runs import SCENES, scene_path

    monkeypatch.chdir(tmp_path)
    (tmp_path / "drum-small").mkdir()              # e.g. a run's output directory
    assert scene_path("drum-small") == SCENES / "drum-small.toml"
    (tmp_path / "mine").mkdir()                     # not a bundled name: the caller's error
    assert scene_path("mine") == Path("mine")
    (tmp_path / "own.toml").write_text("")
    assert scene_path("own.toml") == Path("own.toml")
