"""Shared fixtures: real DEM runs of the small bundled scenes, made once per test process.

Under ``pytest -n 2`` each of the two workers makes its own copy (a few seconds
each), which keeps the workers independent.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "runs" / "scenes"

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def drum_small_trajectory(tmp_path_factory) -> Path:
    """Path of ``trajectory.h5`` from a real run of ``runs/scenes/drum-small.toml``."""
    import dem

    out = tmp_path_factory.mktemp("drum-small")
    dem.simulate(SCENES / "drum-small.toml", out, progress=False)
    return out / "trajectory.h5"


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
