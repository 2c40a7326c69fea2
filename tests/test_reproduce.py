"""A run reproduced from its trajectory alone; Ctrl-C leaves a closed, readable file."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dem.h5md import TrajectoryReader
from runs.cli import main

from conftest import ROOT, SCENES

pytestmark = pytest.mark.slow


def test_simulate_from_a_trajectory_reproduces_it(tiny_drum_scene, tmp_path, capsys):
    import dem

    # knobs changed after the text was read (as sweeps do) are recorded and reapplied
    scene = tiny_drum_scene.replace(drum={"froude": 4e-3}, scene={"seed": 11})
    first = dem.simulate(scene, tmp_path / "a", progress=False)
    assert main(["simulate", "--from", str(first.trajectory), "-o", str(tmp_path / "b"),
                 "--no-progress"]) == 0
    with TrajectoryReader(first.trajectory) as a, \
            TrajectoryReader(tmp_path / "b" / "trajectory.h5") as b:
        assert a.parameters["seed"] == b.parameters["seed"]
        assert a.parameters["scene_text"] == b.parameters["scene_text"]
        assert a.parameters["seed"] == 11
        assert a.geometry["froude"] == b.geometry["froude"] == 4e-3
        for name in ("position", "velocity", "angular_velocity"):
            np.testing.assert_array_equal(a.read(name), b.read(name))  # one thread: bitwise
    # SCENE, --from and --resume together, or none: one line, exit status 2
    capsys.readouterr()
    assert main(["simulate", "-o", str(tmp_path / "c")]) == 2
    assert "give one of SCENE, --from TRAJECTORY or --resume DIR" in capsys.readouterr().err


def test_ctrl_c_leaves_a_closed_readable_file(tmp_path):
    out = tmp_path / "interrupted"
    # A job started in the background by a non-interactive shell (as CI may be)
    # inherits SIGINT ignored, and Python then keeps ignoring it: give the run the
    # default disposition a user's terminal gives it.
    proc = subprocess.Popen([sys.executable, "-m", "runs.cli", "simulate",
                             str(SCENES / "drum-small.toml"), "-o", str(out), "--no-progress"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    path = out / "trajectory.h5"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if path.exists():
            try:
                with TrajectoryReader(path) as tr:
                    if tr.n_frames >= 5:
                        break
            except Exception:
                pass
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "closed and reads up to its last frame" in err and "Traceback" not in err
    with TrajectoryReader(path) as tr:
        assert tr.n_frames >= 5
        summary = tr.parameters["summary"]  # written when the file was closed
        assert summary["interrupted"] and not summary["completed"]
        assert np.isfinite(tr.frame(-1).position).all()
