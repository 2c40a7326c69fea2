"""Output paths the commands cannot write: one line naming the file and the real reason, exit 2."""
from __future__ import annotations

import errno
import pathlib

import pytest

from runs.cli import main


def _one_line(capsys, command):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"avalanche {command}: error: "), err
    assert "Traceback" not in err and "Errno" not in err
    return err


@pytest.fixture()
def afile(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("not a directory\n")
    (tmp_path / "t.h5").write_text("a regular file standing for a trajectory\n")
    (tmp_path / "s.toml").write_text("[sweep]\n")
    return "afile"


@pytest.mark.parametrize("argv,command", [
    (["simulate", "drum-small", "-o", "afile"], "simulate"),
    (["simulate", "drum-small", "-o", "afile/sub"], "simulate"),
    (["coarse-grain", "t.h5", "-o", "afile"], "coarse-grain"),
    (["continuum", "drum", "--cells", "8", "--quiet", "-o", "afile"], "continuum"),
    (["continuum", "drum", "--cells", "8", "--quiet", "-o", "afile/x"], "continuum"),
    (["run", "drum-small", "-o", "afile"], "run"),
    (["movie", "t.h5", "-o", "afile/m.gif"], "movie"),
    (["export", "t.h5", "-o", "afile/t.extxyz"], "export"),
    (["sweep", "s.toml", "-o", "afile"], "sweep"),
    (["report", "afile"], "report"),
    (["bench", "continuum", "--out", "afile"], "bench continuum"),
    (["bench", "threads", "--out", "afile/x"], "bench threads"),
])
def test_a_regular_file_in_the_way_is_named(afile, capsys, argv, command):
    assert main(argv) == 2
    err = _one_line(capsys, command)
    assert err.endswith("afile: exists and is not a directory" + (
        " (give a run directory)" if command == "report" else "")), err


def test_report_tells_a_missing_directory_from_a_file(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert _one_line(capsys, "report").endswith("nope: no such run directory")


def _refuse_writing(monkeypatch, code):
    """Every directory made and every temporary file opened fails with ``code`` (as a mount would)."""
    import tempfile

    def fail(path, *args, **kwargs):
        raise OSError(code, __import__("os").strerror(code), str(path))

    def mkstemp(*args, dir=None, **kwargs):
        fail(dir)

    monkeypatch.setattr(pathlib.Path, "mkdir", fail)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


@pytest.mark.parametrize("code,reason", [(errno.EACCES, "permission denied"),
                                         (errno.EROFS, "read-only file system")])
def test_unwritable_output_of_continuum_and_report(tmp_path, capsys, monkeypatch, code, reason):
    run = tmp_path / "run"
    run.mkdir()
    (run / "figure.png").write_bytes(b"\x89PNG\r\n")
    _refuse_writing(monkeypatch, code)
    assert main(["continuum", "avalanche", "--cells", "8", "--quiet", "-o",
                 str(tmp_path / "c")]) == 2
    assert _one_line(capsys, "continuum").endswith(f"c: {reason}")
    assert main(["report", str(run)]) == 2
    assert _one_line(capsys, "report").endswith(f"run: {reason}")
    assert main(["simulate", "drum-small", "--no-progress", "-o", str(tmp_path / "s")]) == 2
    assert _one_line(capsys, "simulate").endswith(f"s: {reason}")


@pytest.mark.slow
def test_unwritable_output_of_coarse_grain(drum_small_trajectory, tmp_path, capsys, monkeypatch):
    _refuse_writing(monkeypatch, errno.EROFS)
    assert main(["coarse-grain", str(drum_small_trajectory), "--no-progress", "--stride", "50",
                 "-o", str(tmp_path / "cg")]) == 2
    assert _one_line(capsys, "coarse-grain").endswith("cg: read-only file system")


def test_unwritable_directory_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import runs.argcheck

    calls = []
    monkeypatch.setattr(runs.argcheck.os, "access", lambda p, mode: False)
    monkeypatch.setattr("continuum.runner.run_case", lambda *a, **k: calls.append(a))
    assert main(["continuum", "drum", "--quiet", "-o", str(tmp_path / "new" / "c")]) == 2
    assert _one_line(capsys, "continuum").endswith(f"{tmp_path}: permission denied")
    assert calls == [] and not (tmp_path / "new").exists()


def test_a_bad_scene_leaves_no_empty_output_directory(tmp_path, capsys):
    from runs import SCENES

    text = (SCENES / "drum-small.toml").read_text()
    lines = ["diameter_d = 4.4" if line.startswith("diameter_d") else line
             for line in text.splitlines()]
    assert "diameter_d = 4.4" in lines
    scene = tmp_path / "small.toml"
    scene.write_text("\n".join(lines) + "\n")
    out = tmp_path / "a" / "b"
    assert main(["simulate", str(scene), "--no-progress", "-o", str(out)]) == 2
    _one_line(capsys, "simulate")
    assert not (tmp_path / "a").exists()
