"""Shared fixtures: real DEM runs of the small bundled scenes.

:func:`shared_run` runs a bundled small scene through the whole pipeline once per test
session, for every worker of ``pytest -n 2`` (they wait for each other on a lock and
the second finds the stages current): a test reads that run and never writes into it
(copy it first, ``shutil.copytree``). ``drum_small_trajectory`` is its drum's
trajectory. :func:`shared_quick_validation` is ``avalanche validate --quick --seeds 1``
on those runs, made once per session the same way.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "runs" / "scenes"

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def shared_run(tmp_path_factory):
    """``shared_run(scene)``: the :class:`runs.pipeline.PipelineResult` of the bundled
    ``scene`` (``"drum-small"``, ``"heap-small"``, ``"avalanche-small"``), run once for the
    whole session in a directory the workers share. Read only: its ``ran`` says whether
    this call ran the stages (False when another test or worker had)."""
    from runs.pipeline import run_pipeline

    base = tmp_path_factory.getbasetemp()
    # under xdist each worker's basetemp is a folder of the session's (the workers share it)
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "shared-runs"
    root.mkdir(exist_ok=True)

    def run(scene):
        # one lock for all: heap-small and avalanche-small calibrate on the drum-small
        # run beside them, so two scenes at once would race for it
        with open(root / "lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            return run_pipeline(SCENES / f"{scene}.toml", root / scene, progress=False)

    return run


def _shared_root(tmp_path_factory):
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session")
def shared_quick_validation(tmp_path_factory, shared_run):
    """``(out, result)`` of ``validate --quick --seeds 1``, its grains' stages copied from
    the session's shared runs of the -small scenes (the validation finds them current and
    runs no DEM), made once for every worker (the second waits on a lock and reads it).
    Read only: a test that writes copies it first. ``result`` is validation.json's
    content."""
    from runs.validate import run_validation

    root = _shared_root(tmp_path_factory) / "shared-validation"
    root.mkdir(exist_ok=True)
    out = root / "v"
    with open(root / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (out / "validation.json").is_file():
            for scene in ("drum-small", "heap-small", "avalanche-small"):
                run = shared_run(scene).out
                for stage in ("dem", "cg"):
                    dst = out / "grains" / scene / "seed-1" / stage
                    if not dst.exists():
                        shutil.copytree(run / stage, dst)
            run_validation(out, quick=True, seeds=1, workers=2, progress=False)
    return out, json.loads((out / "validation.json").read_text())


@pytest.fixture(scope="session")
def drum_small_trajectory(shared_run) -> Path:
    """Path of ``trajectory.h5`` of the shared run of ``runs/scenes/drum-small.toml``."""
    return shared_run("drum-small").out / "dem" / "trajectory.h5"


#: a drum of 16 d run for a few tens of τ (``{seed}`` to fill in)
TINY_DRUM = """
[scene]
kind = "drum"
seed = {seed}
[drum]
diameter_d = 16.0
[run]
settle_time = 10.0
warmup_time = 10.0
record_time = 20.0
record_interval = 2.0
"""


@pytest.fixture(scope="session")
def tiny_drum_scene():
    """A drum of 16 d run for a few tens of τ: for tests of behaviour, not of physics."""
    from dem.scene import parse_scene

    return parse_scene(TINY_DRUM.format(seed=7), "tiny-drum.toml")


def edited_scene(name, replacements, path):
    """The bundled scene ``name`` with each (old, new) text of ``replacements`` (pairs, or a
    dict) replaced (each old must be there), written to ``path``; returns ``path``."""
    text = (SCENES / f"{name}.toml").read_text()
    for old, new in dict(replacements).items():
        assert old in text, old
        text = text.replace(old, new)
    path.write_text(text)
    return path


def kill_at_checkpoint(scene_file, out, tau, *, cwd=ROOT, timeout=120.0):
    """Start ``avalanche simulate SCENE -o OUT`` in a subprocess and kill it (SIGKILL, no
    clean-up) once its checkpoint is at or after ``tau`` τ; fails if the run ended first."""
    import signal
    import subprocess
    import sys
    import time

    from dem import checkpoint

    proc = subprocess.Popen([sys.executable, "-m", "runs.cli", "simulate", str(scene_file),
                             "-o", str(out), "--no-progress"], cwd=cwd,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if checkpoint.read_header(Path(out) / checkpoint.FILENAME)["time_tau"] >= tau:
                break
        except Exception:       # not written yet, or being renamed into place
            pass
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before the kill"
    proc.kill()
    proc.wait()


def resume_run(out, *, cwd=ROOT):
    """``avalanche simulate --resume OUT`` in a subprocess; asserts that it succeeded."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "runs.cli", "simulate", "--resume", str(out),
                        "--no-progress"], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r
