"""The rotating drum, run for real (drum-small): containment, conservation, no slip, surface angle."""
from __future__ import annotations

import math

import numpy as np
import pytest

import dem
from dem.diagnostics import bed_rotation_ratio, block_stats, free_surface_angle
from dem.engine import ShapeCoefficients, check_no_overlap
from dem.h5md import TrajectoryReader
from dem.scene import parse_scene

pytestmark = pytest.mark.slow


def test_pair_coefficients_survive_pymunk_multiplication():
    scene = parse_scene('[scene]\nkind = "drum"\n[grains]\nfriction = 0.3\nrestitution = 0.6\n'
                        '[walls]\nfriction = 0.9\nrestitution = 0.2\n')
    c = ShapeCoefficients.from_scene(scene.grains, scene.walls)
    assert math.isclose(c.grain_friction**2, 0.3)
    assert math.isclose(c.grain_friction * c.wall_friction, 0.9)
    assert math.isclose(c.grain_elasticity**2, 0.6)
    assert math.isclose(c.grain_elasticity * c.wall_elasticity, 0.2)


def test_initial_fill_has_no_overlap(tiny_drum_scene):
    from dem import drum

    setup = drum.build(tiny_drum_scene, np.random.default_rng(3))
    pos = np.array([b.position for b in setup.bodies])
    check_no_overlap(pos, setup.radius)  # raises on any overlap
    R = tiny_drum_scene.drum.diameter_d / 2
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) + setup.radius <= R)


def test_grains_stay_inside_and_are_conserved(drum_small_trajectory):
    with TrajectoryReader(drum_small_trajectory) as tr:
        R = tr.geometry["radius"]
        n = tr.capacity
        pos = tr.read("position")
        r = np.hypot(pos[..., 0], pos[..., 1])
        assert np.isfinite(pos).all()
        # The deepest a grain can sit is in the pocket between two wall grains,
        # touching both: its centre is then at Rw - sqrt((rw + r)² - (s/2)²) from
        # the axis (Rw the wall grains' circle, s their spacing). Allow the slop.
        rw = tr.geometry["wall_grain_diameter"] / 2
        Rw = R + rw
        half = Rw * math.sin(math.pi / tr.geometry["n_wall_grains"])
        deepest = Rw - np.sqrt((rw + tr.radius) ** 2 - half**2)
        slop = 0.02 * tr.geometry["d"]
        assert np.all(r < deepest + slop), (r - deepest).max() / tr.geometry["d"]
        _, count = tr.observable("grain_count")
        assert np.all(count == n)


def test_bed_turns_with_the_drum(drum_small_trajectory):
    """No slip at the rough wall: the grains next to it turn at the drum's ω·r.

    The band 0.95-1.02 allows the creep of a frictional bed (a few per cent) but
    not slip: a smooth wall lets the bed lag by tens of per cent.
    """
    with TrajectoryReader(drum_small_trajectory) as tr:
        g = tr.geometry
        ratios = [bed_rotation_ratio(fr.position, fr.velocity, (0, 0), g["radius"], g["omega"],
                                     r_band=(0.85, 1.0)) for fr in tr.frames()]
    mean, err = block_stats(ratios)
    assert 0.95 < mean < 1.02, (mean, err)


def test_free_surface_rises_toward_plus_x_in_the_literature_band(drum_small_trajectory):
    """Counter-clockwise rotation: the surface rises toward +x (docs/design.md's frame).

    The band: DEM of frictional disks without rolling resistance in a rotating
    drum flows at 20-30° for μ ≈ 0.5 (GDR MiDi, Eur. Phys. J. E 14, 341 (2004),
    section on rotating drums); this estimator takes the top of the highest
    grain per column of a small drum whose surface is S-shaped and surges, so the
    band is widened by its block scatter (≈ 1-2° measured) to 20-35°.
    """
    with TrajectoryReader(drum_small_trajectory) as tr:
        R = tr.geometry["radius"]
        angles = [free_surface_angle(fr.position, fr.radius, (0, 0), R) for fr in tr.frames()]
    mean, err = block_stats(np.degrees(angles))
    assert mean > 0
    assert 20.0 < mean < 35.0, (mean, err)


def test_same_seed_one_thread_same_trajectory(tiny_drum_scene, tmp_path):
    a = dem.simulate(tiny_drum_scene, tmp_path / "a", progress=False)
    b = dem.simulate(tiny_drum_scene, tmp_path / "b", progress=False)
    with TrajectoryReader(a.trajectory) as ta, TrajectoryReader(b.trajectory) as tb:
        assert ta.n_frames == tb.n_frames > 5
        for name in ("position", "velocity", "angular_velocity"):
            np.testing.assert_array_equal(ta.read(name), tb.read(name))
    other = dem.simulate(tiny_drum_scene.replace(scene={"seed": 8}), tmp_path / "c",
                         progress=False)
    with TrajectoryReader(a.trajectory) as ta, TrajectoryReader(other.trajectory) as tc:
        assert not np.array_equal(ta.read("position", -1), tc.read("position", -1))


def test_refuses_to_overwrite(tiny_drum_scene, tmp_path):
    dem.simulate(tiny_drum_scene.replace(run={"record_time": 4.0}), tmp_path, progress=False)
    with pytest.raises(FileExistsError, match="--force"):
        dem.simulate(tiny_drum_scene, tmp_path, progress=False)


def test_watchdog_stops_a_blow_up_and_names_the_knob(tiny_drum_scene, tmp_path):
    """dt = 0.5 τ with one iteration: contacts cannot hold; the run must stop, not write garbage."""
    from dem.errors import WatchdogError

    bad = tiny_drum_scene.replace(engine={"dt": 0.5, "iterations": 1},
                                  watchdog={"check_interval": 1})
    with pytest.raises(WatchdogError, match="engine.dt"):
        dem.simulate(bad, tmp_path, progress=False)
