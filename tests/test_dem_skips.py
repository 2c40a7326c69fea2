"""The skips: sleeping piles wake when hit, frozen grains come back intact, contacts only when asked."""
from __future__ import annotations


import numpy as np
import pymunk
import pytest

import dem
from dem import avalanche
from dem.engine import BEAD_MASS_FACTOR, BodyReader
from dem.errors import SceneError
from dem.h5md import TrajectoryReader
from dem.scene import parse_scene
from dem.skips import configure_sleep

POUR = """
[scene]
kind = "avalanche"
seed = 3
[avalanche]
length_d = 20.0
build = "pour"
depth_d = 5.0
repose_angle_deg = 22.0
delta_deg = 2.0
[run]
settle_time = 60.0
record_time = 2.0
record_interval = 1.0
"""


def _settled(text, steps):
    scene = parse_scene(text, "pour.toml")
    setup = avalanche.build(scene, np.random.default_rng(scene.scene.seed))
    for _ in range(steps):
        setup.space.step(scene.engine.dt)
    return scene, setup


def _sleeping(slots):
    return sum(1 for b in slots.bodies if b is not None and b.is_sleeping)


@pytest.mark.slow
def test_sleeping_pile_wakes_when_a_grain_is_dropped_on_it():
    scene, setup = _settled(POUR + "[skips]\nfreeze = false\n", 2000)   # 40 τ at rest
    slots, space = setup.slots, setup.space
    configure_sleep(space, scene.skips)    # what the skipper does once the pile rests
    for _ in range(1000):
        space.step(scene.engine.dt)
    n = slots.n_present
    assert _sleeping(slots) == n                    # the whole pile is asleep
    reader = BodyReader(space, slots.bodies)
    pos0, _, _ = reader.read()
    top = np.nanmax(pos0[:, 1] + slots.radius)
    x = 12.0
    slots.add([(x, top + 3.0)], [0.5])               # dropped 3 d above the pile
    woke = False
    for _ in range(200):                              # 4 τ: the grain lands after ~2 τ
        space.step(scene.engine.dt)
        woke = woke or _sleeping(slots) < n
    assert woke                                      # the impact woke the pile
    for _ in range(1500):                            # and it falls asleep again
        space.step(scene.engine.dt)
    assert _sleeping(slots) == slots.n_present
    reader.set_bodies(slots.bodies)
    pos1, _, _ = reader.read()
    # the dropped grain rests on the pile (not through it, not bounced off)
    assert pos1[-1, 1] > top - 2.0 and abs(pos1[-1, 0] - x) < 5.0


@pytest.mark.slow
def test_frozen_grain_comes_back_with_its_id_place_and_mass():
    scene, setup = _settled(POUR + "[skips]\nsleep = false\n", 1500)
    slots, space = setup.slots, setup.space
    fz = setup.skips.freezer
    reader = BodyReader(space, slots.bodies)
    pos, vel, ang = reader.read()
    s = int(np.nanargmin(pos[:, 1]))                  # a deep grain
    body = slots.bodies[s]
    fz.freeze(s, pos[s, 0], pos[s, 1])
    assert body.space is None and fz.n_frozen == 1
    p2, v2, a2 = reader.read()
    assert np.isnan(p2[s, 0])                         # out of the space...
    fz.patch(p2, v2, a2)
    assert np.allclose(p2[s], pos[s]) and np.all(v2[s] == 0)   # ...but in every read
    for _ in range(100):
        space.step(scene.engine.dt)
    fz.release(s)
    assert body.space is space and fz.n_frozen == 0
    r = slots.radius[s]
    assert body.mass == pytest.approx(BEAD_MASS_FACTOR * r**3)
    assert body.body_type == pymunk.Body.DYNAMIC
    p3, _, _ = reader.read()
    assert np.allclose(p3[s], pos[s])


@pytest.mark.slow
def test_contact_forces_balance_the_weight_of_a_pile_at_rest(tmp_path):
    text = (POUR.replace("record_interval = 1.0\n", "record_interval = 1.0\nstresses = true\n")
            + "[skips]\nfreeze = false\nsleep = false\n")
    scene = parse_scene(text, "pour-stresses.toml")
    dem.simulate(scene, tmp_path, progress=False)
    with TrajectoryReader(tmp_path / "trajectory.h5") as tr:
        assert tr.has_contacts
        fr = tr.frame(0)                              # at the tilt: the pile at rest
        a, b, force, point = tr.contacts(0)
        g = tr.geometry["g"]
    n = len(fr.id)
    assert len(a) > n                                 # a packing: more contacts than grains
    assert a.min() >= 0 and a.max() < n and b.min() >= -1 and b.max() < n
    weight = fr.mass.sum() * g
    wall = b == -1
    # the base and the wall carry the whole weight (the last step before the tilt had
    # gravity vertical); 2 % allows the residual motion of a settling pile
    assert force[wall, 1].sum() == pytest.approx(weight, rel=0.02)
    assert abs(force[wall, 0].sum()) < 0.02 * weight
    # each grain-grain contact point lies between the two centres
    gg = ~wall
    ca, cb = fr.position[a[gg]], fr.position[b[gg]]
    dist = np.linalg.norm(cb - ca, axis=1)
    along = np.einsum("ij,ij->i", point[gg] - ca, cb - ca) / dist**2
    assert np.all((along > 0.3) & (along < 0.7))
    # repulsive: the force on a by b points from b to a
    assert np.median(np.einsum("ij,ij->i", force[gg], ca - cb)) > 0


def test_skip_scene_errors_are_one_line():
    with pytest.raises(SceneError, match="release_depth_d = 6 is larger"):
        parse_scene('[scene]\nkind = "avalanche"\n[skips]\nrelease_depth_d = 6.0\n')
    with pytest.raises(SceneError, match="release_speed = 0.01 is below"):
        parse_scene('[scene]\nkind = "heap"\n[skips]\nrelease_speed = 0.01\n')
    assert parse_scene('[scene]\nkind = "heap"\n[skips]\nrelease_speed = 0.1\n').skips.release_speed == 0.1
    with pytest.raises(SceneError, match=r"\[skips\] is not used by scene.kind = 'drum'"):
        parse_scene('[scene]\nkind = "drum"\n[skips]\nsleep = false\n')
    with pytest.raises(SceneError, match="not below avalanche.repose_angle_deg"):
        parse_scene('[scene]\nkind = "avalanche"\n[avalanche]\nbuild = "pour"\n'
                    'depth_d = 50\nrepose_angle_deg = 20\n')
    with pytest.raises(SceneError, match="did you mean 'freeze'"):
        parse_scene('[scene]\nkind = "heap"\n[skips]\nfreez = true\n')


@pytest.mark.slow
def test_freeze_while_fed_false_waits_for_the_feed_to_stop(tmp_path):
    """heap-small with freezing on: it freezes under its feed, and with freeze_while_fed = false never."""
    from dem.scene import load_scene
    from runs import SCENES

    base = load_scene(SCENES / "heap-small.toml")
    frozen = {}
    for fed in (True, False):
        scene = base.replace(skips={"freeze": True, "freeze_while_fed": fed})
        out = tmp_path / str(fed)
        dem.simulate(scene, out, progress=False)
        with TrajectoryReader(out / "trajectory.h5") as tr:
            frozen[fed] = tr.observable("frozen")[1]
    assert frozen[True].max() > 0            # a few (seed 1: up to 3 while recorded)
    assert frozen[False].max() == 0
