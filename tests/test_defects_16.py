"""Issue 16, item 15 and its neighbours: messages that name the key at fault, checks made
when the input is read, no output directory for a run that cannot start, ``Scene.replace``
refusing another kind, and fields.h5 tied to its trajectory by an identity."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from dem.errors import SceneError
from dem.scene import load_scene, parse_scene

from conftest import SCENES

DRUM_SMALL = (SCENES / "drum-small.toml").read_text()


def _drum_small(diameter_d=24.0, fill_fraction=0.5):
    text = DRUM_SMALL.replace("diameter_d = 24.0", f"diameter_d = {diameter_d}")
    text = text.replace("fill_fraction = 0.5", f"fill_fraction = {fill_fraction}")
    return parse_scene(text, "d.toml")


def _allowed(msg, key):
    """The number after ``key >=`` or ``key <=`` in an error line."""
    return float(re.search(re.escape(key) + r" [<>]= ([0-9.e+-]+)", msg).group(1))


def _pours(scene):
    """Whether the drum builder finds a lattice site for each of the scene's grains."""
    from dem.drum import fill_positions
    from dem.scene import estimate_grain_count

    n = estimate_grain_count(scene)
    R = scene.drum.diameter_d / 2
    return n >= 1 and fill_positions(np.random.default_rng(0), R, n, scene.grains.size_max) is not None


# --- a. a drum too small for its grains: drum.diameter_d, when the scene is read ----------------

def test_small_drum_is_refused_when_read_naming_its_diameter():
    with pytest.raises(SceneError) as info:
        _drum_small(diameter_d=4.4)   # parse_scene: no build, no run
    msg = str(info.value)
    assert msg.startswith("d.toml: drum.diameter_d = 4.4 is too small to hold its grains")
    assert "1.1 d" in msg and "\n" not in msg
    assert "drum.fill_fraction = 0.5 needs" not in msg      # the old message blamed fill_fraction
    d_min = _allowed(msg, "drum.diameter_d")
    # the minimum it gives works, and every drum above it does (to 0.001 d); just below, it does not
    for D in np.arange(d_min, d_min + 3.0, 0.001):
        assert _pours(_drum_small(diameter_d=round(float(D), 3))), D
    assert not _pours(dataclass_replace(_drum_small(), diameter_d=d_min - 0.01))


def dataclass_replace(scene, **drum):
    """The scene with drum knobs changed without validation (to probe the builder)."""
    import dataclasses

    return dataclasses.replace(scene, drum=dataclasses.replace(scene.drum, **drum))


def test_overfilled_drum_names_the_fill_fraction_that_fits():
    with pytest.raises(SceneError) as info:
        _drum_small(fill_fraction=0.9)   # no drum diameter holds 0.9 of these grains
    msg = str(info.value)
    assert "drum.diameter_d >=" not in msg
    f_max = _allowed(msg, "drum.fill_fraction")
    assert _pours(_drum_small(fill_fraction=f_max))
    assert not _pours(dataclass_replace(_drum_small(), fill_fraction=f_max + 0.001))


def test_drum_without_a_grain_is_refused_when_read():
    with pytest.raises(SceneError, match="holds no grain") as info:
        _drum_small(diameter_d=5.0, fill_fraction=0.01)
    assert _pours(_drum_small(diameter_d=_allowed(str(info.value), "drum.diameter_d"),
                              fill_fraction=0.01))


def test_drum_builder_gives_the_same_message():
    """A Scene changed in code, past validation, is refused by the builder with the same line."""
    from dem.drum import build

    bad = dataclass_replace(_drum_small(), diameter_d=4.4)
    with pytest.raises(SceneError, match="drum.diameter_d = 4.4 is too small"):
        build(bad, np.random.default_rng(0))


@pytest.mark.parametrize("kind", ["heap", "avalanche"])
def test_pile_too_short_for_its_base_is_refused_when_read(kind):
    scene = load_scene(SCENES / f"{kind}-small.toml")
    changes = {kind: {"length_d": 5.0}, "walls": {"wall_grain_d": 3.0}}
    if kind == "heap":
        changes[kind].update(feed_gap_d=0.0, feed_width_d=1.1)
    with pytest.raises(SceneError, match=rf"{kind}.length_d = 5 is too short .*>= 6"):
        scene.replace(**changes)


# --- b. a grid too large because of the kernel's cutoff names the kernel width ---------------

class _GridMade(Exception):
    """Raised in place of the coarse graining once its grid is made (nodes: nx·nz)."""


@pytest.fixture(scope="module")
def shear_trajectory(tmp_path_factory):
    import cg_synthetic as S

    path = tmp_path_factory.mktemp("cg16") / "trajectory.h5"
    S.shear_layer(path, n_frames=4, n_x=40, n_flow=10)
    return path


def _coarse_grain(path, capsys, monkeypatch, *args):
    """``avalanche coarse-grain`` stopped after its grid: (status, stderr) or the grid's node count."""
    from coarse_grain import fields
    from runs.cli import main

    grid = fields.KernelFields._grid

    def made(self, *a):
        x, z = grid(self, *a)
        raise _GridMade(len(x) * len(z))

    monkeypatch.setattr(fields.KernelFields, "_grid", made)
    try:
        rc = main(["coarse-grain", str(path), "-o", str(path.parent / "cg"), "--no-progress", *args])
    except _GridMade as made_:
        return made_.args[0]
    return rc, capsys.readouterr().err.strip()


def test_a_kernel_too_wide_for_the_grid_names_the_width(shear_trajectory, capsys, monkeypatch):
    from coarse_grain.fields import MAX_NODES

    rc, err = _coarse_grain(shear_trajectory, capsys, monkeypatch, "--width", "1e6")
    assert rc == 2 and "\n" not in err
    assert "kernel width 1e+06 d" in err and "spacing 0.25 d is too fine" not in err
    w_max = _allowed(err, "kernel width (--width)")
    assert _coarse_grain(shear_trajectory, capsys, monkeypatch, "--width", f"{w_max:g}") <= MAX_NODES
    rc, err = _coarse_grain(shear_trajectory, capsys, monkeypatch, "--width", f"{w_max * 1.01:g}")
    assert rc == 2 and "kernel width (--width) <=" in err


def test_a_spacing_too_fine_names_the_spacing(shear_trajectory, capsys, monkeypatch):
    from coarse_grain.fields import MAX_NODES

    rc, err = _coarse_grain(shear_trajectory, capsys, monkeypatch, "--spacing", "1e-4")
    assert rc == 2 and "spacing 0.0001 d is too fine" in err and "kernel width 0.5 d (" not in err
    s_min = _allowed(err, "spacing (--spacing)")
    assert _coarse_grain(shear_trajectory, capsys, monkeypatch, "--spacing", f"{s_min:g}") <= MAX_NODES
    rc, err = _coarse_grain(shear_trajectory, capsys, monkeypatch, "--spacing", f"{s_min * 0.99:g}")
    assert rc == 2 and "spacing (--spacing) >=" in err


# --- c. dem.simulate makes its output directory only once the run can start -----------------

def test_simulate_leaves_no_directory_for_a_scene_it_cannot_run(tmp_path):
    import dem

    bad_file = tmp_path / "d44.toml"
    bad_file.write_text(DRUM_SMALL.replace("diameter_d = 24.0", "diameter_d = 4.4"))
    with pytest.raises(SceneError, match="drum.diameter_d = 4.4"):
        dem.simulate(bad_file, tmp_path / "from-file", progress=False)
    assert not (tmp_path / "from-file").exists()
    # a Scene changed in code past its checks: refused by the builder, still no directory
    bad = dataclass_replace(_drum_small(), diameter_d=4.4)
    with pytest.raises(SceneError, match="drum.diameter_d = 4.4"):
        dem.simulate(bad, tmp_path / "a" / "b", progress=False)
    assert not (tmp_path / "a").exists()


# --- d. Scene.replace keeps the scene's kind ------------------------------------------------

@pytest.mark.parametrize("changes, named", [
    (dict(heap={"length_d": 50.0}), "table [heap] is not used by scene.kind = 'drum'"),
    (dict(avalanche={}), "table [avalanche] is not used by scene.kind = 'drum'"),
    (dict(skips={"freeze": False}), "table [skips] is not used by scene.kind = 'drum'"),
    (dict(scene={"kind": "heap"}), "scene.kind = 'heap': a replaced scene keeps its kind 'drum'"),
    (dict(hep={"length_d": 50.0}), "unknown table [hep] (did you mean 'heap'?)"),
])
def test_replace_refuses_another_kind(changes, named):
    scene = load_scene(SCENES / "drum-small.toml")
    with pytest.raises(SceneError) as info:
        scene.replace(**changes)
    msg = str(info.value)
    assert msg.startswith(f"{scene.path}: {named}") and "\n" not in msg


def test_replace_keeps_changes_within_the_kind():
    scene = load_scene(SCENES / "heap-small.toml")
    out = scene.replace(scene={"kind": "heap", "seed": 3}, heap={"flux": 0.2})
    assert (out.scene.kind, out.scene.seed, out.heap.flux) == ("heap", 3, 0.2)
    with pytest.raises(SceneError, match=r"table \[drum\] is not used by scene.kind = 'heap'"):
        scene.replace(drum={"froude": 0.01})


# --- e. calibration.json keeps the identity of the trajectory it was calibrated from --------

def test_calibration_records_the_trajectory_id(drum_small_trajectory, tmp_path):
    import coarse_grain
    from coarse_grain.io import trajectory_id

    out = tmp_path / "cg"
    coarse_grain.coarse_grain_trajectory(drum_small_trajectory, out, figures=False)
    coarse_grain.calibrate_directory(out, figures=False)
    method = json.loads((out / "calibration.json").read_text())["method"]
    assert method["trajectory_id"] == trajectory_id(drum_small_trajectory)
