"""The LAMMPS engine (dem.lammps_engine): its contact law, and a drum through the coarse-graining.

The head-on collision is compared with the exact damped linear spring: restitution
e and contact time t_c = π / (ω₀ √(1 − ζ²)), ω₀ = √(k_n/m_eff), ζ = −ln e / √(π² +
ln² e). LAMMPS' velocity Verlet evaluates the dashpot with the half-step velocity,
a first-order error in the step: at 50 steps per contact it was measured at +1.4 %
on e and −0.68 % on t_c, halved at 100 steps (+0.69 %, −0.33 %). The tests ask for
that order: errors below 2 % and 1 % at the default 50 steps, a ratio of the errors
at 50 and 100 steps between 1.8 and 2.2, and the Richardson extrapolation 2·x(100)
− x(50) within 1e-3 of the exact value (the remaining second-order error of Verlet
for a harmonic oscillator is (ω₀·dt)²/24 = 1.6e-4 at 50 steps).

Tests that need LAMMPS are skipped when the extra is not installed
(``pip install -e '.[lammps]'``; ``.ci/run`` installs it).
"""
from __future__ import annotations

import ctypes
import importlib.util
import math

import numpy as np
import pytest

from dem.errors import SceneError
from dem.scene import load_scene, parse_scene
from conftest import SCENES, kill_at_checkpoint, resume_run

HAVE_LAMMPS = all(importlib.util.find_spec(m) is not None for m in ("lammps", "mpi4py"))
needs_lammps = pytest.mark.skipif(
    not HAVE_LAMMPS, reason="the lammps extra is not installed (pip install -e '.[lammps]')")


def collide(scene, steps, kinds=(1, 1), radii=(0.5, 0.5), v0=1.0):
    """Two spheres touching at t = 0, approaching at 2·v0; returns (e, contact time, exact t_c, e)."""
    from dem import lammps_engine as le

    scene = scene.replace(engine={"name": "lammps", "contact_steps": steps})
    m = le.bead_mass(np.array(radii))
    if kinds[1] == 2:
        m[1] *= le.WALL_MASS_FACTOR
    meff = m[0] * m[1] / (m[0] + m[1])
    e_exact = scene.grains.restitution if kinds[1] == 1 else scene.walls.restitution
    tc = le.contact_time(scene.engine.stiffness, meff, e_exact)
    dt = tc / steps
    lmp = le.Lammps(scene, dt, ((-5.0, 5.0), (-5.0, 5.0)))
    try:
        lmp.create(np.array([[-radii[0], 0.0]]), np.array(radii[:1]), m[:1], kinds[0])
        lmp.create(np.array([[radii[1], 0.0]]), np.array(radii[1:]), m[1:], kinds[1])
        lmp.contacts()
        if kinds[1] == 2:
            lmp.commands("fix integrate_wall wall nve/sphere")   # a free (very heavy) sphere
        lmp.lmp.scatter_atoms("v", 1, 3, (ctypes.c_double * 6)(v0, 0, 0, -v0, 0, 0))
        prev = 0.0
        for k in range(1, 10 * steps):
            lmp.run(1)
            x, _, _ = lmp.state()
            ov = radii[0] + radii[1] - (x[1, 0] - x[0, 0])
            if ov < 0:          # separated during this step: interpolate the crossing
                t_end = (k - 1) * dt + dt * prev / (prev - ov)
                break
            prev = ov
        else:
            raise AssertionError("the spheres never separated")
        _, v, w = lmp.state()
    finally:
        lmp.close()
    assert np.allclose(w, 0.0) and np.allclose(v[:, 1], 0.0)   # head on: no spin, no shear
    return (v[1, 0] - v[0, 0]) / (2 * v0), t_end, tc, e_exact


@needs_lammps
@pytest.mark.parametrize("kinds, radii", [((1, 1), (0.5, 0.5)), ((1, 1), (0.45, 0.55)),
                                           ((1, 2), (0.5, 0.5))],
                         ids=["equal grains", "unequal grains", "grain on wall grain"])
def test_head_on_collision_gives_the_restitution_and_contact_time(kinds, radii):
    scene = load_scene(SCENES / "drum-small.toml").replace(walls={"restitution": 0.8})
    errs = {}
    for steps in (50, 100):
        e, t, tc, e_exact = collide(scene, steps, kinds, radii)
        errs[steps] = (e / e_exact - 1, t / tc - 1)
    (de50, dt50), (de100, dt100) = errs[50], errs[100]
    assert abs(de50) < 0.02 and abs(dt50) < 0.01
    assert 1.8 < de50 / de100 < 2.2 and 1.8 < dt50 / dt100 < 2.2
    assert abs(2 * de100 - de50) < 1e-3 and abs(2 * dt100 - dt50) < 1e-3


@needs_lammps
def test_time_step_is_the_contact_time_over_contact_steps():
    from dem import lammps_engine as le

    scene = load_scene(SCENES / "drum-small.toml").replace(
        engine={"name": "lammps", "stiffness": 1e4, "contact_steps": 40})
    m = le.bead_mass(0.5 * scene.grains.size_min)
    zeta = le.damping_ratio(0.5)
    assert math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta)) == pytest.approx(0.5, rel=1e-12)
    tc = math.pi / math.sqrt(1e4 / (m / 2) * (1 - zeta * zeta))
    dt = le.time_step(scene)
    # the record interval (1 τ) is a whole number of steps, the step at most t_c / 40
    steps = scene.run.record_interval / dt
    assert steps == pytest.approx(round(steps), abs=1e-9)
    assert tc / 40 * (1 - 1 / steps) <= dt <= tc / 40


def test_missing_extra_is_one_line(monkeypatch, tmp_path, capsys):
    import builtins

    real_import = builtins.__import__

    def no_lammps(name, *args, **kwargs):
        if name in ("lammps", "mpi4py"):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_lammps)
    from dem import lammps_engine as le
    from runs.cli import main

    with pytest.raises(SceneError, match=r"pip install -e '\.\[lammps\]'"):
        le.require_lammps("x.toml")
    out = tmp_path / "run"
    assert main(["simulate", "drum-small", "--engine", "lammps", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "engine.name = 'lammps'" in err
    assert not out.exists()


def test_lammps_refuses_what_it_cannot_build():
    from dem import lammps_engine as le

    drum = load_scene(SCENES / "drum-small.toml")
    with pytest.raises(SceneError, match=r"grains.restitution = 0 with engine.name = 'lammps'"):
        le.check_scene(drum.replace(grains={"restitution": 0.0}, walls={"restitution": 0.0}))
    with pytest.raises(SceneError, match=r"engine.name = 'bullet' is out of range"):
        parse_scene('[scene]\nkind = "drum"\n[engine]\nname = "bullet"\n', "e.toml")


SHORT_DRUM = (SCENES / "drum-small.toml").read_text().replace(
    "settle_time = 40.0", "settle_time = 8.0").replace(
    "warmup_time = 150.0", "warmup_time = 4.0").replace(
    "record_time = 300.0", "record_time = 10.0")


@needs_lammps
@pytest.mark.slow
def test_lammps_drum_end_to_end_through_coarse_graining(tmp_path):
    import xarray as xr

    from dem import drum
    from dem.h5md import TrajectoryReader
    from runs.cli import main

    path = tmp_path / "drum-short.toml"
    path.write_text(SHORT_DRUM)
    out, cg = tmp_path / "dem", tmp_path / "cg"
    assert main(["simulate", str(path), "--engine", "lammps", "-o", str(out),
                 "--no-progress"]) == 0
    traj = out / "trajectory.h5"
    scene = load_scene(path)
    pym = drum.build(scene, np.random.default_rng(scene.scene.seed))   # the Pymunk drum
    with TrajectoryReader(traj) as tr:
        assert tr.geometry == pytest.approx(pym.geometry)
        assert tr.parameters["engine"] == "lammps"
        assert np.array_equal(tr.radius, pym.radius * scene.grains.diameter)  # same draws
        assert len(tr) == 11
        omega = tr.geometry["omega"]
        R = tr.geometry["radius"]
        speeds = []
        for i in range(len(tr)):
            fr = tr.frame(i)
            x, z = fr.position.T
            r = np.hypot(x, z)
            # the bed near the wall, below the centre, turns with the drum (solid rotation)
            bed = (r > R - 4 * scene.grains.diameter) & (z < -0.5 * R)
            vt = (x * fr.velocity[:, 1] - z * fr.velocity[:, 0]) / r
            speeds.append(np.mean(vt[bed] / (omega * r[bed])))
            assert np.all(r < R)
    assert np.mean(speeds) == pytest.approx(1.0, abs=0.1)
    assert main(["coarse-grain", str(traj), "-o", str(cg), "--no-progress"]) == 0
    with xr.open_dataset(cg / "fields.h5", engine="h5netcdf") as ds:
        phi = ds["phi_mean"].values
    # the bed's packing fraction (of disks of the beads' diameters): a dense 2D packing
    assert 0.70 < np.nanmax(phi) < 0.92


def test_import_round_trips_a_trajectory_exactly(tmp_path, capsys):
    import dem
    from dem.h5md import TrajectoryReader
    from dem.lammps_dump import write_dump
    from runs.cli import main
    from conftest import TINY_DRUM

    scene_file = tmp_path / "tiny.toml"
    scene_file.write_text(TINY_DRUM.format(seed=3))
    dem.simulate(scene_file, tmp_path / "a", progress=False)
    a = tmp_path / "a" / "trajectory.h5"
    write_dump(a, tmp_path / "a.dump", units="si")
    assert main(["import", str(tmp_path / "a.dump"), "--scene", str(scene_file), "--units", "si",
                 "-o", str(tmp_path / "b")]) == 0
    with TrajectoryReader(a) as ta, TrajectoryReader(tmp_path / "b" / "trajectory.h5") as tb:
        assert len(ta) == len(tb) == 11
        assert tb.geometry == ta.geometry
        assert np.array_equal(ta.radius, tb.radius) and np.array_equal(ta.mass, tb.mass)
        assert np.array_equal(ta.times, tb.times) and np.array_equal(ta.steps, tb.steps)
        for i in range(len(ta)):
            fa, fb = ta.frame(i), tb.frame(i)
            for name in ("position", "velocity", "angular_velocity", "id"):
                assert np.array_equal(getattr(fa, name), getattr(fb, name)), (i, name)
    # a dump without a needed column: one line naming it, exit 2, nothing written
    text = (tmp_path / "a.dump").read_text().replace(" omegaz\n", "\n")
    text = "\n".join(" ".join(line.split()[:-1]) if line[:1].isdigit() and len(line.split()) == 8
                     else line for line in text.splitlines())
    (tmp_path / "c.dump").write_text(text)
    capsys.readouterr()
    assert main(["import", str(tmp_path / "c.dump"), "--scene", str(scene_file),
                 "-o", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no column omegaz" in err
    assert not (tmp_path / "c").exists()


CHECKPOINTED_DRUM = SHORT_DRUM.replace("settle_time = 8.0", "settle_time = 1.0").replace(
    "warmup_time = 4.0", "warmup_time = 1.0").replace(
    "record_time = 10.0", "record_time = 3.0").replace(
    "checkpoint_interval = 0.0", "checkpoint_interval = 1.0").replace(
    "[engine]\n", '[engine]\nname = "lammps"\n')


@needs_lammps
@pytest.mark.slow
def test_killed_lammps_run_resumes_bit_identical(tmp_path):

    import dem
    from dem import checkpoint
    from dem.h5md import TrajectoryReader

    assert "checkpoint_interval = 1.0" in CHECKPOINTED_DRUM
    scene_file = tmp_path / "drum-ck.toml"
    scene_file.write_text(CHECKPOINTED_DRUM)
    ref = tmp_path / "ref"
    res = dem.simulate(scene_file, ref, progress=False)
    assert res.checkpoints == 1 + int(res.simulated_time_tau // 1.0 + 1e-9) == 6
    assert sorted(p.name for p in ref.iterdir()) == ["summary.json", "trajectory.h5"]
    out = tmp_path / "killed"
    kill_at_checkpoint(scene_file, out, 2.0)
    head = checkpoint.read_header(out / checkpoint.FILENAME)
    assert head["engine"] == "lammps" and (out / head["restart"]).exists()
    resume_run(out)
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trajectory.h5"]
    with TrajectoryReader(ref / "trajectory.h5") as a, TrajectoryReader(out / "trajectory.h5") as b:
        assert a.n_frames == b.n_frames == 4
        np.testing.assert_array_equal(a.steps, b.steps)
        for name in ("position", "velocity", "angular_velocity"):
            for i in range(a.n_frames):
                np.testing.assert_array_equal(a.read(name, i, i + 1), b.read(name, i, i + 1))
        for name in a.observable_names:
            np.testing.assert_array_equal(a.observable(name)[1], b.observable(name)[1])
        assert b.parameters["summary"]["completed"]


@needs_lammps
@pytest.mark.slow
def test_two_ranks_give_the_one_rank_run_to_rounding(tmp_path, capsys):
    import dem
    from dem.h5md import TrajectoryReader
    from runs.cli import main

    path = tmp_path / "drum-2.toml"
    path.write_text(CHECKPOINTED_DRUM.replace("record_time = 3.0", "record_time = 2.0")
                    .replace("checkpoint_interval = 1.0", "checkpoint_interval = 0.0"))
    dem.simulate(path, tmp_path / "one", progress=False)
    capsys.readouterr()
    assert main(["simulate", str(path), "--ranks", "2", "-o", str(tmp_path / "two"),
                 "--no-progress"]) == 0
    with TrajectoryReader(tmp_path / "one" / "trajectory.h5") as a, \
            TrajectoryReader(tmp_path / "two" / "trajectory.h5") as b:
        assert (a.parameters["ranks"], b.parameters["ranks"]) == (1, 2)
        assert a.n_frames == b.n_frames == 3 and b.parameters["summary"]["completed"]
        np.testing.assert_array_equal(a.steps, b.steps)
        # two ranks sum the forces in another order: the runs part by rounding errors
        # (3e-9 d after 22 τ of drum-small, measured); 1e-6 d leaves a wide margin
        for i in range(a.n_frames):
            diff = np.abs(a.read("position", i, i + 1) - b.read("position", i, i + 1)).max()
            assert diff / a.geometry["d"] < 1e-6
    with pytest.raises(SystemExit):
        main(["simulate", str(path), "--ranks", "0", "-o", str(tmp_path / "x")])
    assert main(["simulate", str(SCENES / "drum-small.toml"), "--ranks", "2",
                 "-o", str(tmp_path / "p")]) == 2
    assert "needs engine.name = 'lammps'" in capsys.readouterr().err


@needs_lammps
def test_recorded_contacts_are_the_forces_on_each_grain():
    """Every grain's recorded contacts plus its weight and drag are LAMMPS' force on it (exact).

    After ``run 0`` LAMMPS' per-atom force is the contact law at the current
    positions and velocities, as the recorded contacts are: they agree to
    rounding (1.4e-14 m·g measured) while grains still fall onto the bed (3 τ
    into the pour, grain-grain and grain-wall contacts). The force of a contact
    is the force on a (the grain) by b, counted once: +f on a, −f on b.
    """
    from dem import lammps_engine as le

    scene = load_scene(SCENES / "drum-small.toml").replace(
        engine={"name": "lammps"}, run={"stresses": True})
    dt = le.time_step(scene)
    drum = le.build_setup(scene, dt)            # dem.lammps_drum.Drum, the scene's draws
    try:
        drum.lmp.run(int(round(3.0 / dt)))
        drum.lmp.lmp.command("run 0 post no")
        x, v, _ = drum.lmp.state()
        a, b, f, point = le.suite_contacts(*drum.lmp.contact_forces(), x, drum.all_radius,
                                           len(drum.radius))
        total_force = drum.lmp.gather("f", 3)[:, :2]
    finally:
        drum.lmp.close()
    n, m = len(drum.radius), drum.mass
    wall = b < 0
    assert wall.sum() >= 10 and (~wall).sum() >= 100 and np.all(a >= 0) and np.all(a < n)
    on_grain = np.zeros((n, 2))
    np.add.at(on_grain, a, f)
    np.add.at(on_grain, b[~wall], -f[~wall])
    weight = np.column_stack([np.zeros(n), -m])
    drag = math.log(drum.keep) * m[:, None] * v[:n]          # the pour's damping force
    err = np.abs(on_grain + weight + drag - total_force[:n]).max() / m.min()
    assert err < 1e-12
    # the contact point lies between the two centres, on the surface of each (to the overlap)
    xa = x[a]
    xb = np.where(wall[:, None], point, x[np.maximum(b, 0)])
    ra = drum.all_radius[a]
    gap = np.linalg.norm(point - xa, axis=1) - ra
    assert np.all(gap <= 1e-12) and np.all(gap > -0.1)
    inner = ~wall
    assert np.allclose(np.linalg.norm(point[inner] - xa[inner], axis=1)
                       + np.linalg.norm(point[inner] - xb[inner], axis=1),
                       np.linalg.norm(xa[inner] - xb[inner], axis=1), atol=1e-12)


SETTLED_DRUM = SHORT_DRUM.replace("settle_time = 8.0", "settle_time = 15.0").replace(
    "warmup_time = 4.0", "warmup_time = 0.0").replace(
    "record_time = 10.0", "record_time = 2.0").replace(
    "froude = 2e-3", "froude = 1e-9").replace(
    "record_interval = 1.0", "record_interval = 1.0\nstresses = true").replace(
    "[engine]\n", '[engine]\nname = "lammps"\n')


@needs_lammps
@pytest.mark.slow
def test_settled_lammps_drum_walls_carry_the_weight_on_one_and_two_ranks(tmp_path):
    """A drum at rest (Fr = 1e-9): the contacts with the wall grains carry the bed's weight.

    Grain-grain contacts cancel in the total force on the grains, so at rest
    the wall contacts' vertical force is the weight. The bed still vibrates
    elastically after 15 τ (kinetic energy 3e-9 M·g·d, measured): its centre of
    mass accelerates by up to ω₀·v_rms ≈ 100/τ × 8e-5 √(g·d) ≈ 9e-3 g, and by
    4.3e-4 g at worst in the frames (measured); 2e-3 leaves a margin without
    hiding a lost wall contact (one of 30 carries about 3 %). Two ranks record
    the same contacts: they sum the forces in another order, and the runs part
    by rounding errors (2.5e-8 of the weight on a contact's force after 17 τ,
    measured; 1e-6 leaves a wide margin).
    """
    from dem.h5md import TrajectoryReader
    from runs.cli import main

    assert "stresses = true" in SETTLED_DRUM and "froude = 1e-9" in SETTLED_DRUM
    path = tmp_path / "settled.toml"
    path.write_text(SETTLED_DRUM)
    for ranks in (1, 2):
        assert main(["simulate", str(path), "--ranks", str(ranks), "-o", str(tmp_path / str(ranks)),
                     "--no-progress"]) == 0
    with TrajectoryReader(tmp_path / "1" / "trajectory.h5") as one, \
            TrajectoryReader(tmp_path / "2" / "trajectory.h5") as two:
        assert one.n_frames == two.n_frames == 3 and two.parameters["ranks"] == 2
        weight = one.mass.sum() * one.geometry["g"]
        for i in range(one.n_frames):
            a, b, f, point = one.contacts(i)
            wall = b < 0
            assert 20 <= wall.sum() and len(a) > len(one.frame(i).position)
            assert f[wall, 1].sum() / weight == pytest.approx(1.0, abs=2e-3)
            assert abs(f[wall, 0].sum()) / weight < 2e-3
            # the same contacts on two ranks, in another order
            a2, b2, f2, point2 = two.contacts(i)
            k1, k2 = np.lexsort((b, a)), np.lexsort((b2, a2))
            np.testing.assert_array_equal(a[k1], a2[k2])
            np.testing.assert_array_equal(b[k1], b2[k2])
            assert np.abs(f[k1] - f2[k2]).max() / weight < 1e-6
            assert np.abs(point[k1] - point2[k2]).max() / one.geometry["d"] < 1e-6


def test_every_scene_kind_has_a_lammps_builder():
    """The kinds are defined once (dem.scene.KINDS); the engine's table of builders covers
    them all, and a kind it lacked would be refused in one line before any work."""
    from dem.lammps_engine import BUILDERS
    from dem.scene import KINDS

    assert tuple(BUILDERS) == KINDS


#: the modules of the LAMMPS engine (a scene of engine.name = "lammps" is built and run by them)
LAMMPS_PATH = ("dem.lammps_engine", "dem.lammps_drum", "dem.lammps_heap", "dem.lammps_incline")
#: the Pymunk engine's modules: none of them is imported by a LAMMPS run
PYMUNK_ENGINE = ("dem.loop", "dem.engine", "dem.drum", "dem.heap", "dem.incline",
                 "dem.avalanche", "dem.skips")
#: a subprocess's start: records the stack (the files) of whoever first imports Pymunk
WATCH_PYMUNK = """
import json, sys, traceback

class Watch:
    importers = []

    def find_spec(self, name, path=None, target=None):
        if name == "pymunk":
            self.importers.append([f.filename for f in traceback.extract_stack()])
        return None

sys.meta_path.insert(0, Watch())
"""


def _in_subprocess(code, timeout=120):
    """Run ``WATCH_PYMUNK`` + ``code`` in a fresh interpreter (the repository's root as its
    directory); the JSON of its last line of output."""
    import json
    import subprocess
    import sys

    from conftest import ROOT

    r = subprocess.run([sys.executable, "-c", WATCH_PYMUNK + code], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_lammps_path_imports_no_pymunk():
    """Importing the LAMMPS engine (and dem, and a checkpoint's pickling) loads no Pymunk:
    the engine-neutral parts it shares with the Pymunk scenes are dem.grains and dem.geometry."""
    got = _in_subprocess(f"""
import dem, {", ".join(LAMMPS_PATH)}
from dem import checkpoint
checkpoint.loads(checkpoint.dumps({{"state": 1}}))
print(json.dumps(dict(pymunk="pymunk" in sys.modules, importers=Watch.importers,
                      engine=[m for m in {PYMUNK_ENGINE!r} if m in sys.modules])))
""")
    assert got == dict(pymunk=False, importers=[], engine=[])


@needs_lammps
def test_a_lammps_run_imports_no_pymunk_engine(tmp_path):
    """``dem.simulate`` of a LAMMPS scene (a tiny drum, a few steps, checkpoints) switches
    engines before the Pymunk loop: no module of the Pymunk engine is imported, and Pymunk
    itself only by :func:`dem.result.versions` (the version strings every run records)."""
    from conftest import TINY_DRUM

    text = TINY_DRUM.format(seed=3)
    for old, new in (("settle_time = 10.0", "settle_time = 0.5"),
                     ("warmup_time = 10.0", "warmup_time = 0.0"),
                     ("record_time = 20.0", "record_time = 1.0"),
                     ("record_interval = 2.0", "record_interval = 0.5\ncheckpoint_interval = 0.5")):
        assert old in text
        text = text.replace(old, new)
    scene_file = tmp_path / "tiny-lammps.toml"
    scene_file.write_text(text + '[engine]\nname = "lammps"\n')
    got = _in_subprocess(f"""
import dem
res = dem.simulate({str(scene_file)!r}, {str(tmp_path / "out")!r}, progress=False)
print(json.dumps(dict(frames=res.frames, checkpoints=res.checkpoints, importers=Watch.importers,
                      engine=[m for m in {PYMUNK_ENGINE!r} if m in sys.modules])))
""")
    assert got["frames"] == 3 and got["checkpoints"] >= 2
    assert got["engine"] == []
    assert len(got["importers"]) == 1           # the first import of pymunk, by versions()
    stack = [f.replace("\\", "/") for f in got["importers"][0]]
    assert any(f.endswith("dem/result.py") for f in stack), stack
    assert not any(f.endswith(("dem/loop.py", "dem/engine.py")) for f in stack), stack
