"""Checkpoints and resume: a killed run goes on, bit for bit, from its last checkpoint."""
from __future__ import annotations

import json
import pickle
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import dem
from dem import checkpoint
from dem.errors import CheckpointError
from dem.h5md import TrajectoryReader
from dem.loop import RunState, versions
from dem.scene import load_scene
from runs import SCENES
from runs.cli import main

ROOT = SCENES.parent.parent
#: drum-small (490 τ, ~6 s) with a checkpoint every 50 τ
INTERVAL = 50.0


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    text = (SCENES / "drum-small.toml").read_text()
    text = text.replace("checkpoint_interval = 0.0", f"checkpoint_interval = {INTERVAL}")
    assert f"checkpoint_interval = {INTERVAL}" in text
    path = tmp_path_factory.mktemp("scene") / "drum-ck.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def reference(scene_file, tmp_path_factory):
    """The uninterrupted run (one thread), and its wall time."""
    out = tmp_path_factory.mktemp("reference")
    t0 = time.perf_counter()
    res = dem.simulate(scene_file, out, progress=False)
    assert res.checkpoints == 1 + int(res.simulated_time_tau // INTERVAL)
    assert not (out / checkpoint.FILENAME).exists()     # a complete run leaves none
    return out / "trajectory.h5", time.perf_counter() - t0


def _start(scene_file, out):
    # a job started in the background by a non-interactive shell (as CI may be)
    # inherits SIGINT ignored: give the run the default disposition of a terminal
    return subprocess.Popen(
        [sys.executable, "-m", "runs.cli", "simulate", str(scene_file), "-o", str(out),
         "--no-progress"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_checkpoint(out, proc, at_least_tau):
    """Wait until the run has a checkpoint at or after ``at_least_tau``."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if checkpoint.read_header(out / checkpoint.FILENAME)["time_tau"] >= at_least_tau:
                return
        except (CheckpointError, KeyError):
            pass
        time.sleep(0.05)
    pytest.fail("the run ended (or stalled) before its checkpoint")


def _resume_and_compare(out, ref, scene_file=None):
    """Resume with the command line, or as ``avalanche run`` and sweeps do (``scene_file``)."""
    if scene_file is None:
        r = subprocess.run([sys.executable, "-m", "runs.cli", "simulate", "--resume", str(out),
                            "--no-progress"], cwd=ROOT, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr
    else:
        res = dem.simulate(scene_file, out, force=True, resume=True, progress=False)
        assert res.steps > 0
    with TrajectoryReader(ref) as a, TrajectoryReader(out / "trajectory.h5") as b:
        assert a.n_frames == b.n_frames > 0
        np.testing.assert_array_equal(a.steps, b.steps)
        for name in ("position", "velocity", "angular_velocity"):
            for i in range(a.n_frames):     # frame by frame, bit for bit
                np.testing.assert_array_equal(a.read(name, i, i + 1), b.read(name, i, i + 1),
                                              err_msg=f"{name}, frame {i}")
        for name in a.observable_names:
            np.testing.assert_array_equal(a.observable(name)[1], b.observable(name)[1])
        assert b.parameters["summary"]["completed"]
    assert not (out / checkpoint.FILENAME).exists()


def test_sigkill_at_a_random_moment_then_resume_is_bit_identical(scene_file, reference,
                                                                 tmp_path):
    ref, wall = reference
    # a random moment of the run: after a random checkpoint (the last one at 400 τ of the
    # 490), plus a random part of half an interval's wall time (the machine is shared:
    # the run must still be going when the kill comes)
    at = random.choice(np.arange(0.0, 401.0, INTERVAL))
    extra = random.uniform(0.0, 0.5) * wall * INTERVAL / 490.0
    print(f"SIGKILL {extra:.2f} s after the checkpoint at {at:g} τ")
    out = tmp_path / "killed"
    proc = _start(scene_file, out)
    _wait_for_checkpoint(out, proc, at)
    time.sleep(extra)
    assert proc.poll() is None, "the run ended before the kill"
    proc.kill()
    proc.wait()
    head = checkpoint.read_header(out / checkpoint.FILENAME)
    if (out / "trajectory.h5").exists():
        with TrajectoryReader(out / "trajectory.h5") as tr:   # readable up to its last frame
            assert tr.n_frames >= head["frames"]
    _resume_and_compare(out, ref)


def test_ctrl_c_leaves_a_resumable_checkpoint(scene_file, reference, tmp_path):
    out = tmp_path / "interrupted"
    proc = _start(scene_file, out)
    _wait_for_checkpoint(out, proc, 2 * INTERVAL)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert f"avalanche simulate --resume {out}" in err and "Traceback" not in err
    with TrajectoryReader(out / "trajectory.h5") as tr:
        assert tr.parameters["summary"]["interrupted"]
    _resume_and_compare(out, reference[0], scene_file)


def test_space_pickling_made_linear_gives_pymunk_s_own_bytes():
    scene = load_scene(SCENES / "drum-small.toml")
    st = RunState(scene)
    st.setup.phases[0].start()
    for _ in range(500):
        st.space.step(st.dt)
    assert len(st.space._get_arbiters()) > 100
    assert checkpoint.dumps(st.space) == pickle.dumps(st.space, protocol=5)


def _write_checkpoint(tmp_path, **edit):
    scene = load_scene(SCENES / "drum-small.toml")
    payload = checkpoint.dumps(RunState(scene))
    head = dict(versions=versions(), scene_name="drum-small", step=0, time_tau=0.0, frames=0)
    head.update(edit)
    checkpoint.save(tmp_path / checkpoint.FILENAME, payload, **head)
    return tmp_path / checkpoint.FILENAME


def test_checkpoint_from_another_pymunk_is_refused(tmp_path, capsys):
    other = dict(versions(), pymunk_version="7.3.0")
    path = _write_checkpoint(tmp_path, versions=other)
    with pytest.raises(CheckpointError, match=r"pymunk 7\.3\.0 \(here 7\.4"):
        checkpoint.load(path, versions())
    assert main(["simulate", "--resume", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pymunk 7.3.0" in err and "Traceback" not in err


def test_checkpoint_of_an_older_format_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "FORMAT", checkpoint.FORMAT - 1)
    path = _write_checkpoint(tmp_path)            # written as the previous format
    monkeypatch.undo()
    with pytest.raises(CheckpointError, match=f"format {checkpoint.FORMAT - 1}; this suite "
                                              f"reads format {checkpoint.FORMAT}"):
        checkpoint.load(path, versions())


@pytest.mark.parametrize("damage", ["flip", "truncate", "header", "foreign"])
def test_damaged_checkpoint_is_refused(tmp_path, damage):
    path = _write_checkpoint(tmp_path)
    data = bytearray(path.read_bytes())
    if damage == "flip":
        data[-100] ^= 0xFF
    elif damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "header":
        end = data.index(b"\n", len(checkpoint.MAGIC))
        data[len(checkpoint.MAGIC):end] = b"{not json"
    else:
        data = bytearray(b"\x89HDF\r\n\x1a\n" + bytes(100))
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="damaged|not a checkpoint"):
        checkpoint.load(path, versions())


def test_resume_refuses_a_complete_run_and_simulate_an_unfinished_one(scene_file, tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        dem.resume(tmp_path)
    _write_checkpoint(tmp_path)
    # a checkpoint of an unfinished run is a result too: not overwritten without force
    with pytest.raises(FileExistsError, match="--resume"):
        dem.simulate(scene_file, tmp_path)
    header = json.loads(
        (tmp_path / checkpoint.FILENAME).read_bytes().split(b"\n")[1])
    assert header["versions"] == versions()
