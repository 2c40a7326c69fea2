"""The skips benchmark: its freezing bound on a synthetic pile whose resting grains are known, its stored command."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dem.h5md import TrajectoryWriter
from runs.bench.dem_skips import _rest_analysis

G, D = 9.81, 0.002
TAU, V = math.sqrt(D / G), math.sqrt(G * D)
COLS, ROWS, FRAMES = 10, 6, 15


def _pile(path):
    """A 10 × 6 lattice of beads: the three deep rows rest, the three top rows flow at 0.1 √(g·d).

    Grain 0 (deep) is kicked to 0.05 √(g·d) in frame 7; grain 1 (deep) spins with
    |ω|·r = 0.03 √(g·d) in every frame.
    """
    x, z = np.meshgrid(np.arange(COLS) + 0.5, np.arange(ROWS) + 0.5)
    pos = np.column_stack([x.ravel(), z.ravel()]) * D           # row by row from the base
    n = len(pos)
    radius = np.full(n, 0.5 * D)
    w = TrajectoryWriter(path, radius, radius**3,
                         fields=("position", "velocity", "angular_velocity"),
                         parameters=dict(geometry=dict(kind="heap", g=G, d=D,
                                                       base_length=COLS * D)))
    deep = pos[:, 1] < 3 * D
    for i in range(FRAMES):
        vel = np.zeros((n, 2))
        vel[~deep, 0] = 0.1 * V
        if i == 7:
            vel[0, 0] = 0.05 * V
        ang = np.zeros(n)
        ang[1] = 0.03 * V / radius[1]
        w.write_frame(i, i * TAU, position=pos, velocity=vel, angular_velocity=ang)
    w.close()
    return n


def test_freezable_fraction_counts_grains_at_rest_for_the_rest_time(tmp_path):
    n = _pile(tmp_path / "t.h5")
    res = _rest_analysis(tmp_path / "t.h5", freeze_speed=0.02, rest_time=3.0)
    # at rest for 3 tau = slow in 4 frames in a row: frames 3-14 of each resting deep grain;
    # grain 0 loses frames 7-10 (kicked in 7, then slow again from 8: freezable from 11);
    # grain 1 never counts (its spin makes it a mover); the flowing rows never count
    resting = COLS * ROWS // 2 - 2
    expected = (resting * (FRAMES - 3) + (FRAMES - 3 - 4)) / (n * FRAMES)
    assert res["freezable_fraction"] == pytest.approx(expected, rel=1e-12)
    assert res["speedup_bound"] == pytest.approx(1.0 / (1.0 - expected), rel=1e-12)


def test_depth_profile_separates_the_resting_rows_from_the_flowing_ones(tmp_path):
    _pile(tmp_path / "t.h5")
    res = _rest_analysis(tmp_path / "t.h5", freeze_speed=0.02, rest_time=3.0, bin_d=1.0)
    prof = {round(q["depth_d"] - 0.5): q for q in res["profile"]}
    # the top of the pile is 6 d: rows 3-5 at depths 0.5-2.5 d flow, rows 0-2 rest
    for depth in (0, 1, 2):
        assert prof[depth]["median_speed"] == pytest.approx(0.1)
    for depth in (3, 4, 5):
        assert prof[depth]["median_speed"] == pytest.approx(0.0, abs=1e-12)
    # two thirds of the grains lie deeper than the top two rows' depths
    assert 1.5 <= res["depth_for_x3_d"] <= 2.5


def test_needs_two_frames(tmp_path):
    radius = np.full(1, 0.5 * D)
    w = TrajectoryWriter(tmp_path / "one.h5", radius, radius**3, fields=("position", "velocity"),
                         parameters=dict(geometry=dict(kind="heap", g=G, d=D, base_length=D)))
    w.write_frame(0, 0.0, position=np.zeros((1, 2)), velocity=np.zeros((1, 2)))
    w.close()
    with pytest.raises(ValueError, match="fewer than two frames"):
        _rest_analysis(tmp_path / "one.h5", freeze_speed=0.02, rest_time=3.0)


def test_stored_command_names_the_way_the_bench_was_run(monkeypatch):
    from runs.bench import command_line

    monkeypatch.setattr("sys.argv", ["/venv/bin/avalanche", "bench", "dem-skips", "--seeds",
                                     "1", "2"])
    assert command_line("runs.bench.dem_skips") == "avalanche bench dem-skips --seeds 1 2"
    monkeypatch.setattr("sys.argv", ["/work/runs/bench/dem_skips.py", "--variants", "all on"])
    assert command_line("runs.bench.dem_skips") == \
        "python -m runs.bench.dem_skips --variants 'all on'"
