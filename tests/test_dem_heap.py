"""The heap (heap-small, run for real): insertion without overlap, counts that add up, steady state."""
from __future__ import annotations

import math

import numpy as np
import pytest

import dem
from dem import heap
from dem.diagnostics import count_rate, pile_surface_angle
from dem.engine import check_no_overlap
from dem.errors import SceneError
from dem.h5md import TrajectoryReader
from dem.scene import load_scene, parse_scene
from runs import SCENES

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def heap_small(tmp_path_factory):
    out = tmp_path_factory.mktemp("heap-small")
    result = dem.simulate(SCENES / "heap-small.toml", out, progress=False)
    return result, out / "trajectory.h5"


class _Loop:
    def invalidate(self):
        pass


def test_insertion_never_overlaps():
    """Feed a settled heap-small wedge for 60 τ, checking every grain pair after each insertion."""
    scene = load_scene(SCENES / "heap-small.toml").replace(skips={"freeze": False, "sleep": False})
    setup = heap.build(scene, np.random.default_rng(5))
    feeder = next(h.func for h in setup.hooks if isinstance(h.func, heap.Feeder))
    slots, space = setup.slots, setup.space
    for _ in range(500):          # settle the wedge first (10 τ)
        space.step(scene.engine.dt)
    feeder.enabled = True
    n0, checks = slots.n_slots, 0
    for _ in range(3000):
        before = slots.n_slots
        feeder(_Loop())
        if slots.n_slots > before:
            pos = np.array([b.position for b in slots.bodies])
            # the contacts of the settled pile overlap by up to the collision slop;
            # a new grain must not touch anything at all
            new = np.arange(before, slots.n_slots)
            others = np.setdiff1d(np.arange(slots.n_slots), new)
            gap = (np.linalg.norm(pos[new, None] - pos[None, others], axis=2)
                   - slots.radius[new, None] - slots.radius[None, others])
            assert gap.min() >= 0.0
            checks += 1
        space.step(scene.engine.dt)
    # 60 τ at 3.1 grains/τ: about 190 insertions; all of them made it
    assert checks > 100 and slots.n_slots - n0 == slots.inserted - n0
    assert feeder.min_gap >= 0.0
    check_no_overlap(np.array([b.position for b in slots.bodies]), slots.radius, tol=0.05)


def test_counts_add_up_in_every_frame(heap_small):
    result, path = heap_small
    with TrajectoryReader(path) as tr:
        assert tr.variable
        _, ins = tr.observable("inserted")
        _, pre = tr.observable("present")
        _, rem = tr.observable("removed")
        assert len(ins) == tr.n_frames > 10
        assert np.array_equal(ins, pre + rem)
        assert np.all(np.diff(ins) >= 0) and np.all(np.diff(rem) >= 0)
        assert rem[-1] > rem[0]                     # grains left at the foot while recording
        ids = tr.read("id")
        for i in range(tr.n_frames):
            fr = tr.frame(i)
            assert len(fr.id) == pre[i] == np.count_nonzero(ids[i] >= 0)
            assert len(np.unique(fr.id)) == len(fr.id)
            assert np.all(np.isfinite(fr.position))
            raw = tr.read("position", i, i + 1)[0]
            assert np.all(np.isnan(raw[ids[i] < 0]))
            # every present grain has its own radius, the ones fed during the record too
            assert np.all((fr.radius >= 0.45 * tr.geometry["d"])
                          & (fr.radius <= 0.55 * tr.geometry["d"]))
    assert result.inserted - result.removed == result.n_grains


#: heap-small (freezing off, the scene's default) over seeds 1-6, as the test below
#: measures them: mean and seed standard deviation (dem.simulate of
#: runs/scenes/heap-small.toml with scene.seed = 1..6, on commit 3a2686e).
#: Per seed: angle 18.8, 19.7, 18.5, 22.1, 19.4, 18.5°; outflow/inflow 0.958, 1.024,
#: 0.889, 1.003, 0.984, 0.999; grains gained over the record 5, -12, 35, -6, -3, 14.
HEAP_SEEDS = {"theta_deg": (19.51, 1.38), "outflow_over_inflow": (0.976, 0.048),
              "grains_gained": (5.5, 17.0)}
#: as in the regression of the pipeline's figures (runs/regression.py): 3 seed
#: standard deviations, so a seed within the measured scatter passes
K_SIGMA = 3.0


def _within_seed_scatter(name, value):
    mean, sd = HEAP_SEEDS[name]
    assert abs(value - mean) <= K_SIGMA * sd, (
        f"{name} = {value:.4g}, outside {mean:.4g} ± {K_SIGMA:g} x {sd:.3g} (seeds 1-6)")


def test_heap_reaches_steady_state_angle_and_outflow(heap_small):
    result, path = heap_small
    with TrajectoryReader(path) as tr:
        geo = tr.geometry
        assert geo["steady_reached"] and geo["flow_direction"] == -1
        L = geo["base_length"]
        t, rem = tr.observable("removed")
        _, ins = tr.observable("inserted")
        angles = [pile_surface_angle(f.position, f.radius, 0.15 * L, 0.85 * L)
                  for f in tr.frames()]
        present = tr.observable("present")[1]
    outflow, inflow = count_rate(t, rem), count_rate(t, ins)
    # the inserter keeps the scene's rate exactly (its debt is carried over): seeds
    # 1-6 fed 218.1-220.1 grains/s against 218.6, within 0.7 %; 3 % is four times that
    assert inflow == pytest.approx(geo["feed_rate"], rel=0.03)
    # steady: what leaves at the foot is what is fed, and the pile neither grows nor
    # shrinks, within the scatter of the seeds (the foot sheds surges of tens of grains)
    _within_seed_scatter("outflow_over_inflow", outflow / inflow)
    _within_seed_scatter("grains_gained", present[-1] - present[0])
    # the surface angle (2D frictional disks without rolling resistance: about 20°,
    # Lee & Herrmann, J. Phys. A 26, 373, 1993; Zhou et al., PRE 64, 021301, 2001):
    # a change of friction, gravity or the solver moves it by more than 3 x 1.4°
    _within_seed_scatter("theta_deg", math.degrees(np.nanmean(angles)))


def test_heap_scene_errors_are_one_line():
    base = '[scene]\nkind = "heap"\n'
    with pytest.raises(SceneError, match=r"heap\.flux = -1"):
        parse_scene(base + "[heap]\nflux = -1\n")
    with pytest.raises(SceneError, match="did you mean 'flux'"):
        parse_scene(base + "[heap]\nflx = 2\n")
    with pytest.raises(SceneError, match=r"\[drum\] is not used"):
        parse_scene(base + "[drum]\ndiameter_d = 20\n")
    with pytest.raises(SceneError, match="feed_width_d"):
        parse_scene(base + "[heap]\nlength_d = 10\nfeed_width_d = 8\n")
    with pytest.raises(SceneError, match="expected true or false"):
        parse_scene(base + "[skips]\nfreeze = 1\n")
    with pytest.raises(SceneError, match="needs skips.freeze and skips.sleep = false"):
        parse_scene(base + "[run]\nstresses = true\n")
    with pytest.raises(SceneError, match=r"set by \[skips\]"):
        parse_scene(base + "[engine]\nsleep_time_threshold = 1.0\n")
