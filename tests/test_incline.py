"""The rough incline (dem/incline.py): its scene checks, the periodic seam, steady flow and h_stop."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import SCENES
from dem.errors import SceneError
from dem.scene import load_scene, parse_scene

SMALL = (SCENES / "incline-small.toml").read_text()


@pytest.mark.parametrize("changes, expected", [
    ({"incline": {"length_d": 20.5}}, "incline.length_d = 20.5 is not a multiple of the base's pitch"),
    ({"incline": {"base_spacing": 1.5}}, "incline.length_d = 20 is not a multiple of the base's pitch"),
    ({"incline": {"base_spacing": 1.95, "length_d": 19.5}},
     "incline.base_spacing = 1.95 leaves gaps of 0.95 d"),
    ({"incline": {"seam_margin_d": 1.2}}, "incline.seam_margin_d = 1.2 is narrower than a grain"),
    ({"incline": {"angle_deg": 60.0}}, "incline.angle_deg = 60.0 is out of range"),
    ({"incline": {"thickness_d": 0.5}}, "incline.thickness_d = 0.5 is out of range"),
    ({"engine": {"sleep_time_threshold": 5.0}}, "an incline must not sleep"),
])
def test_bad_incline_scene(changes, expected):
    scene = load_scene(SCENES / "incline-small.toml")
    with pytest.raises(SceneError, match=expected.replace("(", r"\(").replace(".", r"\.")):
        scene.replace(**changes)


def test_skips_table_is_refused():
    with pytest.raises(SceneError, match=r"table \[skips\] is not used by scene.kind = 'incline'"):
        parse_scene(SMALL + "\n[skips]\nfreeze = false\n", "s.toml")


def _two_grains(L=20.0):
    """Two grains in zero gravity, A moving at +1 toward the seam, B just beyond it."""
    from dem.engine import GrainSlots, ShapeCoefficients, make_space
    from dem.incline import Seam
    from dem.loop import _Loop
    from dem.scene import Engine, Grains, Walls

    eng = Engine()
    coeffs = ShapeCoefficients.from_scene(Grains(), Walls())
    space = make_space(eng, gravity=(0.0, 0.0))
    slots = GrainSlots(space, coeffs)
    slots.add([[L - 2.0, 5.0], [1.0, 5.2]], [0.5, 0.5], velocities=[[1.0, 0.0], [0.0, 0.0]])
    loop = _Loop(space, slots, eng.dt)
    loop.attach()
    return space, slots, loop, Seam(space, slots, coeffs, L, 1.5), eng.dt


def test_collision_across_the_seam_conserves_momentum():
    """A grain meets another across x = 0 ≡ L through its ghost: momentum kept, restitution 0.5."""
    space, slots, loop, seam, dt = _two_grains()
    p0 = np.sum([b.mass * np.array(b.velocity) for b in slots.bodies], axis=0)
    ghosts_seen = 0
    for _ in range(300):
        space.step(dt)
        loop.step += 1
        seam(loop)
        ghosts_seen = max(ghosts_seen, len(seam.ghosts))
    pos, vel, _ = loop.read()
    assert ghosts_seen == 1 and seam.wraps == 1       # A got a ghost, then crossed the seam
    assert not seam.ghosts
    masses = np.array([b.mass for b in slots.bodies])
    p1 = (masses[:, None] * vel).sum(axis=0)
    assert np.allclose(p1, p0, atol=1e-6)
    # B was hit (a head-on-ish collision of equal masses): it moves on toward +x
    assert vel[1, 0] > 0.3 and 0.0 <= pos[0, 0] < 20.0


def test_settled_layer_on_the_seam_rests_without_overlap():
    """A layer poured across the seam comes to rest, overlapping no more than the bulk does."""
    from dem.engine import max_overlap
    from dem.loop import RunState

    st = RunState(load_scene(SCENES / "incline-small.toml"))
    st.loop.attach()
    st.setup.phases[0].start()
    for _ in range(1500):           # 30 τ of pouring and settling, gravity normal to the base
        st.space.step(st.dt)
        st.loop.step += 1
        for h in st.hooks:
            h.func(st.loop)
    pos, vel, _ = st.loop.read()
    assert float(np.nanmax(np.hypot(vel[:, 0], vel[:, 1]))) < 0.02
    # measured 0.009 d (the same pour without the seam: 0.010 d); an unpinned ghost gave 0.06-0.16 d
    assert max_overlap(st.space) < 0.02
    seam = st.setup.hooks[0].func
    assert seam.ghosts                                        # grains sit on the seam
    assert np.all((pos[:, 0] >= -0.25) & (pos[:, 0] < 20.25))
    # every ghost is where its grain's image is (the pinning joints hold)
    for j, (ghost, carrier, _) in seam.ghosts.items():
        assert math.dist(ghost.position, (pos[j, 0] - 20.0, pos[j, 1])) < 1e-3


def _t99(n_blocks):
    """Two-sided 99 % quantile of Student's t for the mean of ``n_blocks`` time blocks."""
    from scipy.stats import t

    return float(t.ppf(0.995, n_blocks - 1))


@pytest.mark.slow
def test_incline_small_steady_flow_obeys_the_exact_balance(tmp_path):
    """incline-small, a 6 d layer at 22° (runs.regression.INCLINE_CHANGES): steady; the
    coarse-grained P and τ in the bulk equal g cos θ ∫ρ dz and g sin θ ∫ρ dz, μ = τ/P equals
    tan θ, and the flow near the seam is the flow far from it, each within the 99 %
    confidence interval of the mean over 6 time blocks (measured: P/P_exact = 1.05 ± 0.11,
    τ/τ_exact = 1.13 ± 0.12, μ = 0.436 ± 0.023 against tan θ = 0.404; 1.13 and 1.21 before
    the contact forces and the exact balance were corrected; ~20 s of CPU); and I,
    φ, the surface speed and the thickness those of the stored reference
    (tests/regression/reference.json: seed 1 exactly on its recorded versions, else within
    the band of a new seed over 6 seeds; python -m runs.regression)."""
    from runs.regression import (FIGURES, INCLINE_BLOCKS, INCLINE_CHANGES, figures_of,
                                 measure_incline)

    scene = load_scene(SCENES / "incline-small.toml").replace(**INCLINE_CHANGES)
    flow = measure_incline(scene, tmp_path)
    s, k = flow.summary(), _t99(INCLINE_BLOCKS)
    assert s["steady"] and not s["stopped"]
    # quasi-steady over the whole record by the fits' own criterion (runs.rheology; measured
    # +0.25: the kinetic energy still rises slowly after the 30 τ window said steady)
    from runs.rheology import MAX_RECORD_DRIFT

    assert abs(s["ke_drift_record"]["value"]) <= MAX_RECORD_DRIFT
    assert 5.0 < s["h_d"]["value"] < 8.0 and s["v_surface"]["value"] > 1.0
    # The physics, within what this run's own error allows: the 99 % interval of a mean over
    # 6 time blocks, t(0.995, 5)·e = 4.03 e, about ±0.45 for P and τ (e = 0.11, 0.12). It
    # cannot honestly be narrower: over the 6 stored seeds P/P_exact scatters by 0.13
    # (s.d.), τ/τ_exact by 0.14, as the block errors say. The tight check is the exact one
    # below: P_ratio_bulk, tau_ratio_bulk and mu_bulk are regression figures, equal to seed
    # 1's stored values to 1e-9 on the reference's versions (runs.regression.FIGURES).
    for key, expected in (("P_ratio_bulk", 1.0), ("tau_ratio_bulk", 1.0),
                          ("mu_bulk", math.tan(math.radians(22.0))),
                          ("seam_dv_relative", 0.0), ("seam_dphi", 0.0)):
        v, e = s[key]["value"], s[key]["uncertainty"]
        assert e < 0.15 * max(abs(expected), 0.1), key          # the check is not vacuous
        assert abs(v - expected) <= k * e, (key, v, e)
    r = flow.results
    bulk = (r["z"] > 0.25 * r["h"]) & (r["z"] < 0.75 * r["h"])
    assert np.all(np.diff(r["v"][bulk]) > 0)                   # sheared: faster upward
    assert np.all(r["I"][bulk] > 0)
    # against the stored reference: seed 1 to round-off on the recorded versions, else the
    # band of a new seed (tests/test_regression.py, runs.regression.check_figures)
    from test_regression import assert_matches_reference

    got = figures_of(tmp_path, "incline-small")
    assert set(got) == set(FIGURES["incline-small"])
    assert_matches_reference("incline-small", got)


@pytest.mark.slow
def test_thin_layer_below_h_stop_stops(tmp_path):
    """A 4 d layer set flowing at 26° and then held at 14° stops: a result, not an error."""
    from coarse_grain.rheology import InclineFlow
    from dem.h5md import TrajectoryReader
    from dem.loop import simulate

    scene = load_scene(SCENES / "incline-small.toml").replace(
        incline={"thickness_d": 4.0, "angle_deg": 14.0})
    res = simulate(scene, tmp_path, progress=False)
    with TrajectoryReader(res.trajectory) as tr:
        g = tr.geometry
        assert bool(g["stopped"]) and not bool(g["steady_reached"])
        assert tr.n_frames <= 3                                   # the record ended at once
        assert g["stop_time"] > g["tilt_time"]
    flow = InclineFlow().compute(res.trajectory)
    assert flow.summary()["stopped"] is True


@pytest.mark.slow
def test_base_carries_the_weight_of_a_flowing_layer(tmp_path):
    """Momentum balance of incline-small's steady flow (INCLINE_CHANGES): over the record's
    3000 steps the recorded contact forces with the base sum to M·g·(sin θ, cos θ), M the
    layer's mass, within 4 standard errors over 10 blocks of steps (measured 0.990 ± 0.014
    along x and 1.001 ± 0.012 along z; Chipmunk's total impulses, which count a re-formed
    contact's seed, gave 1.12 and 1.13 of the same run: dem.engine.ContactReader); and the
    frames of the trajectory hold the same forces as the reader of every step."""
    from dem.engine import ContactReader, Hook
    from dem.h5md import TrajectoryReader
    from dem.loop import BUILDERS, simulate
    from runs.regression import INCLINE_CHANGES

    sums, at_step, mass = [], {}, []
    orig = BUILDERS["incline"]

    def build(scene, rng):
        setup = orig(scene, rng)
        reader = ContactReader(setup.space)
        mass.append(float(np.sum(setup.slots.mass)))

        def hook(loop):
            if loop.phase == "record":
                _, b, f, p = reader.read(setup.slots.bodies, loop.dt, step=loop.step)
                sums.append(f[(b < 0) & (p[:, 1] < 0.15)].sum(axis=0))   # the base's, not ghosts'
                at_step[loop.step] = f
            reader.remember(loop.step)          # after the read: it drops the oldest step
        setup.hooks.append(Hook(1, hook))
        return setup

    scene = load_scene(SCENES / "incline-small.toml").replace(**INCLINE_CHANGES)
    BUILDERS["incline"] = build
    try:
        simulate(scene, tmp_path, progress=False)
    finally:
        BUILDERS["incline"] = orig
    theta = math.radians(scene.incline.angle_deg)
    weight = mass[0] * np.array([math.sin(theta), math.cos(theta)])   # grain units, g = 1
    sums = np.array(sums)
    assert len(sums) >= 2000
    blocks = sums[: len(sums) // 10 * 10].reshape(10, -1, 2).mean(axis=1) / weight
    mean, err = blocks.mean(axis=0), blocks.std(axis=0, ddof=1) / math.sqrt(10)
    assert np.all(err < 0.03)                                  # the check is not vacuous
    assert np.all(np.abs(mean - 1.0) <= 4 * err), (mean, err)
    with TrajectoryReader(tmp_path / "trajectory.h5") as tr:
        unit = scene.grains.density * scene.grains.diameter**3 * scene.run.g
        steps = np.asarray(tr.steps)
        n_checked = 0
        for i in range(tr.n_frames):
            _, _, force, _ = tr.contacts(i)
            if int(steps[i]) in at_step:
                ref = at_step[int(steps[i])]
                bad = ~np.isclose(force / unit, ref, rtol=1e-12, atol=1e-12)
                assert not bad.any(), (i, np.argwhere(bad), (force / unit)[bad], ref[bad])
                n_checked += 1
        assert n_checked >= tr.n_frames - 1


def test_avalanche_run_on_an_incline_measures_its_flow(tmp_path, capsys):
    """``avalanche run incline-small``: simulate, then the flow's measurement (no continuum
    counterpart). Its steady bulk holds the exact balance within three of its own errors
    (μ = τ/P = tan θ, P = P_exact); a rerun skips both stages; replicas are refused in one
    line (the seeds of a grid are avalanche rheology's)."""
    import json as _json

    from runs.cli import main

    out = tmp_path / "inc"
    assert main(["run", "incline-small", "-o", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "simulate: ran" in text and "measure: ran" in text and "μ = τ/P, bulk" in text
    flow = _json.loads((out / "flow" / "flow.json").read_text())
    s = flow["summary"]
    assert not s["stopped"] and s["steady"]
    mu, tan = s["mu_bulk"], s["tan_theta"]["value"]
    assert abs(mu["value"] - tan) < 3 * mu["uncertainty"]
    P = s["P_ratio_bulk"]
    assert abs(P["value"] - 1.0) < 3 * P["uncertainty"]
    assert (out / "flow" / "profiles.png").stat().st_size > 0
    assert main(["run", "incline-small", "-o", str(out), "--no-progress"]) == 0
    assert capsys.readouterr().out.count("skipped (up to date)") == 2
    assert main(["run", "incline-small", "-o", str(out), "--replicas", "2"]) != 0
    err = capsys.readouterr().err
    assert "avalanche rheology --seeds" in err and "Traceback" not in err
