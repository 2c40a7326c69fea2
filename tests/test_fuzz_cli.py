"""Fuzzed output paths and numbers of the fast commands: exit 0 or 2, one line on 2, nothing outside.

Output paths are drawn from {a nonexistent nested directory, an existing regular
file, a path under a regular file, a read-only directory (mocked: os.access,
mkdir and temporary files fail with EROFS there, as on a read-only mount), an
existing result without --force}; numbers from {0, negative, nan, inf, huge,
non-numeric, a sane value}. ``continuum`` runs for real (8 cells); the other
commands meet a stand-in trajectory, so only their checks run.
"""
from __future__ import annotations

import errno
import os
import pathlib
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from runs.bench import RESULTS
from runs.cli import main

ROOT = Path(__file__).resolve().parents[1]
PATHS = ("nested", "file", "under-file", "read-only", "existing")
NUMBERS = ("0", "-3", "nan", "inf", "-inf", "1e308", "1000000000000", "abc", "", "2")


def _out(tmp, kind, name):
    """An output path of ``kind`` in ``tmp`` (``name``: the result file a command would leave)."""
    if kind == "nested":
        return tmp / "new" / "deeper" / "out"
    if kind == "file":
        return tmp / "afile"
    if kind == "under-file":
        return tmp / "afile" / "out"
    if kind == "read-only":
        return tmp / "ro" / "out"
    out = tmp / "done"
    out.mkdir(exist_ok=True)
    (out / name).write_text("an earlier result\n")
    return out


def _continuum(tmp, kind, number, option):
    out = _out(tmp, kind, "solution.h5")
    return ["continuum", "avalanche", "--cells", "8", "--quiet", "-o", str(out), option, number]


def _export(tmp, kind, number, option):
    out = _out(tmp, kind, "t.extxyz")
    target = out / "t.extxyz" if kind == "existing" else out
    return ["export", str(tmp / "t.h5"), "--stride", number, "-o", str(target)]


def _movie(tmp, kind, number, option):
    out = _out(tmp, kind, "m.gif")
    target = out / "m.gif" if kind in ("existing", "nested") else Path(f"{out}.gif")
    return ["movie", str(tmp / "t.h5"), "--" + option.lstrip("-"), number, "-o", str(target)]


def _report(tmp, kind, number, option):
    out = _out(tmp, kind, "report.html")
    target = out / "report.html" if kind == "existing" else out
    return ["report", str(tmp / "run"), "-o", str(target)]


def _coarse_grain(tmp, kind, number, option):
    out = _out(tmp, kind, "fields.h5")
    return ["coarse-grain", str(tmp / "t.h5"), "--no-progress", "-o", str(out), option, number]


def _bench(tmp, kind, number, option):
    out = _out(tmp, kind, "results.json")
    # a valid case with a writable, empty target would run the whole benchmark: not here
    case = "nope" if kind == "nested" else "avalanche"
    return ["bench", "continuum", "--quick", "--cases", case, "--out", str(out)]


COMMANDS = {
    "continuum": (_continuum, ("--cfl", "--times", "--cells", "--t-end")),
    "export": (_export, ("--stride",)),
    "movie": (_movie, ("--fps", "--stride")),
    "report": (_report, ("-",)),
    "coarse-grain": (_coarse_grain, ("--width", "--spacing", "--blocks", "--snapshots",
                                     "--stride")),
    "bench continuum": (_bench, ("-",)),
}


def _read_only(monkeypatch, ro):
    """Writing under ``ro`` fails with EROFS, as on a read-only mount (root ignores chmod)."""
    real_access, real_mkdir, real_mkstemp = os.access, pathlib.Path.mkdir, tempfile.mkstemp

    def inside(p):
        return p is not None and Path(os.path.abspath(p)).is_relative_to(ro)

    def refuse(p):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(p))

    def access(p, mode, *a, **k):
        return False if inside(p) and mode & os.W_OK else real_access(p, mode, *a, **k)

    def mkdir(self, *a, **k):
        return refuse(self) if inside(self) else real_mkdir(self, *a, **k)

    def mkstemp(*a, dir=None, **k):
        return refuse(dir) if inside(dir) else real_mkstemp(*a, dir=dir, **k)

    monkeypatch.setattr(os, "access", access)
    monkeypatch.setattr(pathlib.Path, "mkdir", mkdir)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


def _snapshot():
    return sorted(os.listdir(ROOT)), {p: p.stat().st_mtime_ns for p in RESULTS.rglob("*")}


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # capsys is drained per example
@given(command=st.sampled_from(sorted(COMMANDS)), kind=st.sampled_from(PATHS),
       number=st.sampled_from(NUMBERS), pick=st.integers(0, 10))
def test_outputs_and_numbers_end_in_0_or_one_line_2(capsys, command, kind, number, pick):
    build, options = COMMANDS[command]
    option = options[pick % len(options)]
    before = _snapshot()
    with tempfile.TemporaryDirectory() as name, pytest.MonkeyPatch.context() as mp:
        tmp = Path(name).resolve()
        mp.chdir(tmp)
        (tmp / "afile").write_text("a regular file\n")
        (tmp / "ro").mkdir()
        (tmp / "t.h5").write_text("a stand-in trajectory, not HDF5\n")
        (tmp / "run").mkdir()
        (tmp / "run" / "figure.png").write_bytes(b"\x89PNG\r\n")
        argv = build(tmp, kind, number, option)
        if kind == "read-only":
            _read_only(mp, tmp / "ro")
        capsys.readouterr()
        try:
            status = main(argv)
        except SystemExit as exc:        # argparse: a usage line, then its one-line error
            assert exc.code == 2, argv
            err = capsys.readouterr().err.strip().splitlines()
            assert err[-1].startswith(f"avalanche {command}: error: argument"), (argv, err)
            return
        err = capsys.readouterr().err.strip()
        assert status in (0, 2), (argv, err)
        if status == 2:
            assert len(err.splitlines()) == 1, (argv, err)
            assert err.startswith(f"avalanche {command}: error: "), (argv, err)
            assert "Traceback" not in err and "[Errno" not in err, (argv, err)
        assert not (tmp / "ro" / "out").exists()
        if kind == "existing" and command != "report":   # never overwritten without --force
            assert status == 2
    assert _snapshot() == before
