"""Regression of the small scenes: seed 1 to round-off on the recorded versions, else a band.

The stored values, their provenance and the command that regenerates them are
in ``tests/regression/reference.json`` (see :mod:`runs.regression`): per scene the
figures of six seeds (the statistical band) and seed 1's figures with the versions of
pymunk, numpy and numba they were made with (the exact entry). On those versions the
DEM and the stages after it are bit-reproducible, so a rerun of seed 1 must give the
stored figures to round-off; on others the test falls back to the band of a new seed
and warns, naming both sets of versions.
"""
from __future__ import annotations

import json
import math
import warnings

import pytest

from runs.regression import (ALPHA, EXACT_RTOL, EXACT_SEED, FIGURES, K_PREDICT, PINNED,
                             REFERENCE, band, check_figures, figures_of, merged_reference)


def _reference():
    return json.loads(REFERENCE.read_text())


def test_reference_file_states_its_provenance():
    ref = _reference()
    prov = ref["provenance"]
    for key in ("date", "commit", "suite_version", "pymunk_version", "command", "seeds"):
        assert prov[key]
    assert len(prov["seeds"]) >= 5  # a scatter from fewer seeds is not a scatter
    assert set(ref["scenes"]) == set(FIGURES) == set(ref["exact"])
    for scene, entry in ref["scenes"].items():
        assert set(entry) == set(FIGURES[scene])
        assert all(prov["scenes"][scene][k] for k in ("date", "commit", "command"))
        for name, e in entry.items():
            mean, tol, n = band(e["per_seed"])
            assert n == len(prov["seeds"])
            assert math.isclose(e["mean"], mean, rel_tol=1e-12)
            assert math.isclose(e["tolerance"], tol, rel_tol=1e-9)
        exact = ref["exact"][scene]
        assert exact["seed"] == EXACT_SEED and set(exact["figures"]) == set(FIGURES[scene])
        assert set(exact["versions"]) == set(PINNED) and all(exact["versions"].values())
        assert all(exact[k] for k in ("date", "commit", "command"))


def test_regenerating_some_scenes_keeps_the_others():
    a, b, c = list(FIGURES)[:3]     # drum-small, heap-small, avalanche-small
    old_prov = dict(date="2026-01-01", commit="old", command="python -m runs.regression")
    old = dict(provenance=old_prov, scenes={a: {"x": 1}, b: {"x": 2}, c: {"x": 3}},
               exact={a: {"seed": 1, "figures": {"x": 1.5}}})
    new_prov = dict(old_prov, date="2026-02-02", commit="new")
    ref = merged_reference(old, {b: {"x": 20}}, new_prov, {b: {"seed": 1, "figures": {"x": 21}}})
    assert ref["scenes"] == {a: {"x": 1}, b: {"x": 20}, c: {"x": 3}}
    assert list(ref["scenes"]) == [s for s in FIGURES if s in (a, b, c)]
    assert ref["exact"] == {a: {"seed": 1, "figures": {"x": 1.5}},
                            b: {"seed": 1, "figures": {"x": 21}}}
    made = ref["provenance"]["scenes"]
    assert made[b] == dict(date="2026-02-02", commit="new",
                           command=f"python -m runs.regression --scenes {b}")
    assert made[a]["commit"] == made[c]["commit"] == "old"
    # once recorded per scene, a later partial regeneration keeps that record
    again = merged_reference(ref, {a: {"x": 10}}, dict(new_prov, commit="newer"))
    assert again["provenance"]["scenes"][b]["commit"] == "new"
    assert again["provenance"]["scenes"][a]["commit"] == "newer"
    assert again["exact"] == ref["exact"]
    assert merged_reference(None, {a: {}}, new_prov)["scenes"] == {a: {}}


def test_band_is_the_prediction_interval_of_one_new_seed():
    """Seeds 1..6 with values 1..6: mean 3.5, s = √(17.5/5) = 1.870829, and the band of a new
    seed t(0.995, 5)·s·√(1 + 1/6) = 4.032143 × 1.870829 × 1.080123 = 8.147856 (by hand)."""
    mean, tol, n = band({str(k): float(k) for k in range(1, 7)})
    assert (mean, n) == (3.5, 6)
    assert math.isclose(tol, 8.147856, rel_tol=1e-6)
    assert math.isclose(K_PREDICT, 4.032143, rel_tol=1e-6) and ALPHA == 0.01
    # an unmeasured seed is left out: 5 values, t(0.995, 4) = 4.604095, s = √(10/4)
    mean, tol, n = band({"1": 1.0, "2": 2.0, "3": None, "4": 3.0, "5": 4.0, "6": 5.0})
    assert (mean, n) == (3.0, 5)
    assert math.isclose(tol, 4.604095 * math.sqrt(2.5) * math.sqrt(1.2), rel_tol=1e-6)


_VERSIONS = {"pymunk": "7.4.0", "numpy": "2.4.6", "numba": "0.68.1"}
_SCENE_REF = {"f": {"per_seed": {str(k): float(k) for k in range(1, 7)}}}


def test_exact_mode_fails_a_change_far_below_the_seed_scatter():
    exact = {"seed": 1, "figures": {"f": 1.0}, "versions": dict(_VERSIONS)}
    assert check_figures({"f": 1.0 + 1e-12}, _SCENE_REF, exact, _VERSIONS) == ("exact", {}, None)
    mode, off, _ = check_figures({"f": 1.0 + 1e-8}, _SCENE_REF, exact, _VERSIONS)
    assert mode == "exact" and set(off) == {"f"}            # well inside the band (±8.1)
    mode, off, _ = check_figures({"f": None}, _SCENE_REF, exact, _VERSIONS)
    assert set(off) == {"f"}


def test_other_versions_fall_back_to_the_band_and_say_so():
    exact = {"seed": 1, "figures": {"f": 1.0}, "versions": dict(_VERSIONS)}
    newer = dict(_VERSIONS, numba="0.70.0")
    mode, off, note = check_figures({"f": 1.0 + 1e-3}, _SCENE_REF, exact, newer)
    assert mode == "band" and not off
    assert "numba 0.70.0" in note and "numba 0.68.1" in note
    mode, off, _ = check_figures({"f": 3.5 + 8.2}, _SCENE_REF, exact, newer)
    assert set(off) == {"f"} and math.isclose(off["f"][2], 8.147856, rel_tol=1e-6)
    assert check_figures({"f": 3.5 - 8.1}, _SCENE_REF, None, _VERSIONS)[:2] == ("band", {})


def assert_matches_reference(scene, got):
    """``got`` (seed 1's figures) against the stored reference: exact on the recorded
    versions, else within the band of a new seed, with a warning naming both versions."""
    ref = _reference()
    mode, off, note = check_figures(got, ref["scenes"][scene], ref["exact"].get(scene))
    if mode == "exact":
        assert not off, (f"{scene}: seed {EXACT_SEED} is not its stored self to "
                         f"{EXACT_RTOL:g} (value, stored, tolerance): {off}")
    else:
        warnings.warn(f"{scene}: no exact comparison: {note}", stacklevel=2)
        assert not off, f"{scene}: outside the band of a new seed (value, mean, tolerance) {off}"
    return mode


# (incline-small's figures are checked by tests/test_incline.py, on its own run)
@pytest.mark.slow
@pytest.mark.parametrize("scene", sorted(s for s in FIGURES if s != "incline-small"))
def test_small_scene_matches_its_stored_figures(scene, shared_run):
    assert_matches_reference(scene, figures_of(shared_run(scene).out, scene))
