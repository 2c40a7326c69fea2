"""The defects of the new-user audit of 2026-12-22 (docs: /work/shared/audits): one test per
audit id, named by it. Each reproduces the audit's row on a small input (a trajectory written
in code, a hand-made dump) and checks what should happen: one line naming the input, exit 2,
no output left behind."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, SCENES, edited_scene

D = 0.002          # the bundled scenes' grain diameter (m)


def _main(argv, capsys):
    """``avalanche ARGV``: (exit status, stdout, stderr)."""
    from runs.cli import main

    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def small_trajectory(path, *, n=6, frames=3, fields=("position", "velocity", "angular_velocity"),
                     parameters=True, position=None):
    """A trajectory of ``n`` grains and ``frames`` frames written in code (a drum's geometry)."""
    from dem.h5md import TrajectoryWriter

    rng = np.random.default_rng(0)
    radius = np.full(n, 0.5 * D)
    geometry = dict(kind="drum", g=9.81, d=D, density=2500.0, flow_direction=-1, center_x=0.0,
                    center_y=0.0, radius=12 * D, omega=1.0)
    params = dict(kind="drum", geometry=geometry) if parameters else None
    with TrajectoryWriter(path, radius, 0.5 * radius**2, fields=fields, parameters=params) as w:
        for i in range(frames):
            pos = rng.uniform(-5 * D, 5 * D, (n, 2)) if position is None else position
            data = dict(position=pos, velocity=rng.normal(0, 0.01, (n, 2)),
                        angular_velocity=rng.normal(0, 1, n))
            w.write_frame(i * 10, 0.1 * i, **{k: v for k, v in data.items() if k in fields})
    return path


# --- S5: an atomic writer never renames over a device node or a FIFO ------------------------------

def test_S5_export_force_never_replaces_a_fifo_or_a_device(tmp_path, capsys):
    from dem.atomic import write_atomic, write_json_atomic
    from runs.stages import publish

    traj = small_trajectory(tmp_path / "t.h5")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    rc, _, err = _main(["export", traj, "-o", fifo, "--force"], capsys)
    assert rc == 2 and _one_line(err).endswith(f"{fifo}: not a regular file (never replaced)")
    assert fifo.is_fifo()
    # every writer of the suite goes through the same check, not only the command line's
    for write in (lambda: write_atomic(fifo, lambda fh: fh.write("x")),
                  lambda: write_json_atomic(fifo, {"a": 1})):
        with pytest.raises(OSError, match="not a regular file"):
            write()
        assert fifo.is_fifo()
    tmp = tmp_path / "tmpfile"
    tmp.write_text("x")
    with pytest.raises(OSError, match="not a regular file"):
        publish(tmp, fifo)
    assert fifo.is_fifo()
    # a symbolic link to a device is judged by what it points to
    link = tmp_path / "null"
    link.symlink_to("/dev/null")
    rc, _, err = _main(["export", traj, "-o", link, "--force"], capsys)
    assert rc == 2 and "not a regular file" in err and link.is_symlink()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


# --- S3: scene.name names out/NAME: only a file-name-safe label -----------------------------------

@pytest.mark.parametrize("name", ["../hx", "../../etc/x", "/tmp/abs", ".hidden", "a b/c", "x" * 300])
def test_S3_scene_name_that_leads_outside_out_is_refused(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    scene = edited_scene("drum-small", {"[scene]\n": f"[scene]\nname = {name!r}\n"},
                         tmp_path / "sc.toml")
    for argv in (["run", scene], ["simulate", scene, "-o", "o"]):
        rc, _, err = _main(argv, capsys)
        line = _one_line(err)
        assert rc == 2 and "sc.toml: scene.name = " in line, line
        assert "allowed: letters, digits and _ . + -" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sc.toml"]


def test_S3_a_scene_file_stem_that_is_not_a_name_is_not_used():
    from dem.scene import parse_scene

    assert parse_scene('[scene]\nkind = "drum"\n', "....toml").name == "drum"
    assert parse_scene('[scene]\nkind = "drum"\n', "d/ok-1.toml").name == "ok-1"


# --- T3: run.fields with a field twice is refused when the scene is read -------------------------

def test_T3_run_fields_duplicates_refused_at_load(tmp_path, capsys):
    scene = edited_scene("drum-small", {"[run]\n": '[run]\nfields = ["position", "position", '
                                                   '"velocity"]\n'}, tmp_path / "sc.toml")
    rc, _, err = _main(["simulate", scene, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and _one_line(err).endswith("sc.toml: run.fields lists 'position' twice; "
                                               "allowed: each of position, velocity, "
                                               "angular_velocity at most once")
    assert not (tmp_path / "o").exists()
