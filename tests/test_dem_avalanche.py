"""The avalanche (avalanche-small, run for real): gravity convention, surface-only flow, frozen base."""
from __future__ import annotations

import math

import numpy as np
import pytest

import dem
from dem.diagnostics import pile_surface_angle
from dem.h5md import TrajectoryReader
from dem.scene import load_scene
from dem.skips import surface_depth
from runs import SCENES

pytestmark = pytest.mark.slow


def _run(tmp_path_factory, name, **changes):
    scene = load_scene(SCENES / "avalanche-small.toml")
    if changes:
        scene = scene.replace(**changes)
    out = tmp_path_factory.mktemp(name)
    dem.simulate(scene, out, progress=False)
    return out / "trajectory.h5"


@pytest.fixture(scope="module")
def unfrozen(tmp_path_factory):
    """avalanche-small with no skip (seed 1)."""
    return _run(tmp_path_factory, "aval-off", skips={"freeze": False, "sleep": False})


@pytest.fixture(scope="module")
def frozen(tmp_path_factory):
    """avalanche-small with its default skips (frozen deep grains, sleeping)."""
    return _run(tmp_path_factory, "aval-on")


def _final_slope(path):
    """Surface angle at the end, relative to the tilted gravity (rad)."""
    with TrajectoryReader(path) as tr:
        geo = tr.geometry
        L = geo["base_length"]
        fr = tr.frame(-1)
        return pile_surface_angle(fr.position, fr.radius, 0.15 * L, 0.85 * L) - geo["gravity_angle"]


def test_tilt_follows_the_gravity_convention(unfrozen):
    with TrajectoryReader(unfrozen) as tr:
        geo = tr.geometry
        a = geo["gravity_angle"]
        # gravity = g (sin a, -cos a) leans toward the open foot (-x): a < 0
        assert a < 0 and geo["tilt_angle"] == pytest.approx(-a)
        assert geo["effective_angle"] == pytest.approx(geo["repose_angle"] + geo["delta"])
        assert geo["tilt_time"] == pytest.approx(tr.times[0])
        # the tilt moves no grain: the first frame is the pile at rest (but for a
        # straggler or two still rolling off the foot after the feed stopped)
        fr = tr.frame(0)
        speed = np.hypot(*fr.velocity.T) / math.sqrt(geo["g"] * geo["d"])
        assert np.percentile(speed, 99) < 0.05 and np.count_nonzero(speed > 0.05) <= 3
        t, _ = tr.observable("present")
        dt = np.diff(t)
        # finer frames while grains flow (0.5 τ), coarser afterwards (2 τ)
        tau = math.sqrt(geo["d"] / geo["g"])
        assert dt.min() == pytest.approx(0.5 * tau, rel=1e-6)


def test_avalanche_moves_only_grains_near_the_surface(unfrozen):
    with TrajectoryReader(unfrozen) as tr:
        d = tr.geometry["d"]
        f0, f1 = tr.frame(0), tr.frame(-1)
        _, removed = tr.observable("removed")
    assert removed[-1] > removed[0]                     # something did flow out
    common, i0, i1 = np.intersect1d(f0.id, f1.id, return_indices=True)
    # depth of each remaining grain below the final free surface (d)
    depth = surface_depth(f1.position / d, f1.radius / d)[i1]
    disp = np.linalg.norm(f1.position[i1] - f0.position[i0], axis=1) / d
    # A tilt 10° above repose fails the pile down to its final surface: in avalanche-
    # small (seeds 1-3, measured) grains in the top 2 d moved by 5.8-9.2 d (median), those
    # 4-6 d below the final surface by 0.02-0.17 d (median), those deeper than 6 d by
    # 0.004-0.005 d (median) and at most 0.03 d but in seed 1, where 3 of its 9 deep
    # grains, at the base under the feed zone by the wall, settled by 0.27-0.53 d as
    # gravity turned (seed 3 has no grain 6 d deep; with the pile built as it was before
    # dem.heap built it, seeds 1-3: at most 0.11 d). The deep ones do not flow: their
    # median stays below a fifth of a grain, and none moves by a grain.
    deep = depth > 6.0
    assert deep.sum() >= 5
    assert np.median(disp[deep]) < 0.2 and disp[deep].max() < 1.0
    mid = (depth > 4.0) & (depth <= 6.0)
    assert np.median(disp[mid]) < 0.2
    top = depth < 2.0
    assert np.median(disp[top]) > 2.0           # while the surface layer flowed


def test_frozen_deep_grains_keep_the_final_slope(frozen, unfrozen, tmp_path_factory):
    seed2 = _run(tmp_path_factory, "aval-off-2", scene={"seed": 2},
                 skips={"freeze": False, "sleep": False})
    with TrajectoryReader(frozen) as tr:
        _, nf = tr.observable("frozen")
    assert nf.max() > 50                                # the skip did freeze the base
    on, off, off2 = (math.degrees(_final_slope(p)) for p in (frozen, unfrozen, seed2))
    # The final slope of avalanche-small scatters by about 2.5° between seeds (measured,
    # seeds 1-3: 24.5, 17.0, 17.9° without skips; 20.9, 25.3, 19.3° with them: means
    # 19.8 and 21.9°; with the pile built as before dem.heap built it 20.3, 22.8, 24.1°
    # and 25.1, 18.7, 21.1°): a 30 d pile ends its avalanche after a few surges. Frozen deep
    # grains must keep the final slope within 2.5 such standard deviations of the mean
    # of two unfrozen seeds; a frozen base that pinned the avalanche would leave the
    # pile at the 32° of the tilt, 10° above.
    assert abs(on - 0.5 * (off + off2)) < 2.5 * 2.5
    assert on < 32.0 - 4.0 and off < 32.0 - 4.0
