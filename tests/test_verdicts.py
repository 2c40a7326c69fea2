"""The validation's verdicts carry their evidence: a scored cell is a converged model on a
measured observable, and predictions are kept apart from fits of a scene to itself.

No DEM and no model run here: the matrix is built from cells and statistics typed in, so
that each rule is checked on its own (runs/validate/common.py, models.py, report.py).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from runs.validate.common import (OBSERVABLES, SEED_AGREEMENT, fitted_on, is_prediction,
                                  model_names, seed_agreement, sources_of)
from runs.validate.models import build_matrix, dem_statistics, verdict
from runs.validate.report import (_headline_lines, cell_text, headline, law_readings,
                                  verdict_changes)


# --------------------------------------------------------------------------- predictions
def test_a_source_is_never_a_prediction_of_its_own_scene():
    for model in model_names():
        for src in sources_of(model):
            for scene in ("drum", "heap", "avalanche"):
                own = scene in fitted_on(model, src)
                assert is_prediction(model, src, scene) is (not own)
    # the cells the review's reading counted as passes are fits
    for model in ("bcre", "bcre_saturated", "saint_venant", "bcre_modified"):
        assert not is_prediction(model, "heap", "heap")
        assert not is_prediction(model, "drum", "drum")
        assert not is_prediction(model, "joint", "heap")
        assert is_prediction(model, "drum", "heap") and is_prediction(model, "heap", "drum")
    # BCRE's γ is fitted on the avalanche's own growing layer, whatever the source
    assert not is_prediction("bcre", "drum", "avalanche")
    assert is_prediction("saint_venant", "joint", "avalanche")
    assert all(is_prediction("mu_i", "incline", s) for s in ("drum", "heap", "avalanche"))


# --------------------------------------------------------------------------- measurements
def test_an_observable_whose_seeds_disagree_is_not_measured():
    # the stored avalanche front speed: 0.524 ± 0.71 over 3 seeds (docs/validation, before)
    measured, note = seed_agreement("value", dict(mean=0.524, sd=0.71))
    assert measured is False and note.startswith("not measured")
    assert seed_agreement("value", dict(mean=10.3, sd=0.57)) == (True, None)
    # the edge itself is a measurement; a negative mean is judged by its size
    assert seed_agreement("value", dict(mean=-2.0, sd=SEED_AGREEMENT * 2.0))[0] is True
    assert seed_agreement("value", dict(mean=-2.0, sd=1.01))[0] is False
    assert seed_agreement("value", dict(mean=1.0, sd=None))[0] is None      # one seed
    assert seed_agreement("profile", dict(seed_distance=0.43))[0] is True
    assert seed_agreement("profile", dict(seed_distance=0.51))[0] is False
    dem = dict(kind="value", mean=0.524, sd=0.71, measured=False,
               measured_note="not measured: seed s.d. 0.71 > 0.5 × |mean| 0.52")
    v = verdict(dem, [14.2, 14.2])
    assert v["within"] is None and v["score"] is None and v["value"] == pytest.approx(14.2)


def test_dem_statistics_mark_each_observable():
    ms = [dict(kind="heap", R_perp_mean_d=r, theta_deg=t, surface_theta_deg=s)
          for r, t, s in ((10.0, 14.0, 1.0), (11.0, 15.0, -1.0), (10.5, 13.0, 3.0))]
    st = dem_statistics({"heap": ms})
    assert st["heap.R_perp_mean_d"]["measured"] is True
    assert st["heap.theta_deg"]["measured"] is True
    assert st["heap.surface_theta_deg"]["measured"] is False     # mean 1, s.d. 2


# --------------------------------------------------------------------------- the matrix
def _dem():
    return {"heap.R_perp_mean_d": dict(kind="value", mean=10.0, sd=1.0, measured=True),
            "heap.theta_deg": dict(kind="value", mean=14.0, sd=1.0, measured=True),
            "heap.surface_theta_deg": dict(kind="value", mean=1.0, sd=2.0, measured=False,
                                           measured_note="not measured: seed s.d. 2 > 0.5 × "
                                                         "|mean| 1")}


def _cell(R, theta, status="ok", reached=True):
    return dict(status=status, per_seed=[dict(R_perp_mean_d=R, theta_deg=theta,
                                              surface_theta_deg=5.0)] * 2,
                convergence=dict(reached=reached, criterion="outflow = inflow", figure=0.001
                                 if reached else 0.4, tolerance=0.01, t=1.0),
                message=None if status == "ok" else "outflow/inflow - 1: 0.4 reached")


def test_a_cell_that_did_not_converge_or_an_unmeasured_observable_is_not_scored():
    cells = {("heap", "saint_venant", "drum"): _cell(10.5, 14.5),               # prediction
             ("heap", "saint_venant", "heap"): _cell(10.0, 14.0),               # a fit
             ("heap", "mu_i", "incline"): _cell(2.7, 12.1, "not steady", False)}
    rows = build_matrix(_dem(), cells)
    by = {(r["model"], r["source"], r["observable"]): r for r in rows}
    sv = by[("saint_venant", "drum", "heap.R_perp_mean_d")]
    assert sv["within"] is True and sv["prediction"] is True and sv["converged"] is True
    assert by[("saint_venant", "drum", "heap.surface_theta_deg")]["within"] is None
    assert "not measured" in cell_text(by[("saint_venant", "drum", "heap.surface_theta_deg")])
    mu = by[("mu_i", "incline", "heap.R_perp_mean_d")]
    # the not-steady value is kept for the record, never scored
    assert mu["within"] is None and mu["value"] == pytest.approx(2.7) and mu["converged"] is False
    assert cell_text(mu).startswith("not steady")
    assert by[("saint_venant", "heap", "heap.theta_deg")]["prediction"] is False
    h = headline(dict(matrix=rows))["heap"]
    # the prediction within on both scored observables; the fit and the unconverged cell
    # are not among the predictions' counts
    assert h["within"] == ["Saint-Venant (drum)"]
    assert h["scores"]["Saint-Venant (drum)"] == (2, 2, 3)
    assert h["scores"]["μ(I) (incline)"] == (0, 0, 3)
    assert "Saint-Venant (heap)" not in h["scores"]
    fits = headline(dict(matrix=rows), prediction=False)["heap"]
    assert fits["within"] == ["Saint-Venant (heap)"]


def test_the_headline_counts_predictions_and_says_what_was_not_scored():
    cells = {("heap", "saint_venant", "drum"): _cell(20.0, 20.0),
             ("heap", "saint_venant", "heap"): _cell(10.0, 14.0),
             ("heap", "mu_i", "incline"): _cell(2.7, 12.1, "not steady", False)}
    result = dict(matrix=build_matrix(_dem(), cells), dem=_dem(),
                  provenance=dict(seeds=[1, 2, 3]))
    text = "\n".join(_headline_lines(result))
    assert "**heap** (predictions only): no prediction within" in text
    assert "0 of 2 scored prediction cells within" in text
    assert "heap.surface_theta_deg (not measured" in text
    assert "not steady: μ(I) (incline) on the heap" in text
    assert "fits of a scene to itself" in text and "Saint-Venant (heap) 2/2" in text
    one = dict(result, provenance=dict(seeds=[1]))
    assert _headline_lines(one) == ["- one seed: no seed scatter, no yardstick: nothing is judged"]


def test_verdict_changes_name_the_reason():
    dem = _dem()
    old_dem = {k: dict(v, measured=True) for k, v in dem.items()}
    old = dict(matrix=[dict(r, prediction=True) for r in build_matrix(old_dem, {
        ("heap", "saint_venant", "heap"): _cell(10.0, 14.0),
        ("heap", "mu_i", "incline"): _cell(2.7, 12.1)})], provenance=dict(command="old"))
    new = dict(matrix=build_matrix(dem, {
        ("heap", "saint_venant", "heap"): _cell(10.0, 14.0),
        ("heap", "mu_i", "incline"): _cell(2.7, 12.1, "not steady", False)}),
        provenance=dict(command="new"))
    ch = {(c["model"], c["observable"]): c for c in verdict_changes(old, new)}
    assert ch[("saint_venant", "heap.R_perp_mean_d")]["reason"].startswith("a fit of the scene")
    assert ch[("saint_venant", "heap.R_perp_mean_d")]["old"] == "within"
    assert ch[("mu_i", "heap.theta_deg")]["reason"].startswith("the model did not converge")
    assert ch[("saint_venant", "heap.surface_theta_deg")]["new"].startswith("not measured")
    assert verdict_changes(new, new) == []
    from runs.validate.report import changes_markdown

    md = changes_markdown(old, new, verdict_changes(old, new))
    # ✓ before: Saint-Venant's three, μ(I)'s θ and surface slope; now two fits, the
    # unmeasured surface slope and μ(I)'s two unconverged cells no longer within
    assert "5 of those a ✓: 2 are now fits of their scene to itself" in md
    assert "3 no longer within" in md
    assert "| heap | Saint-Venant (heap) | R_perp_mean_d ✓, theta_deg ✓ |" in md


# --------------------------------------------------------------------------- μ(I) readings
def test_law_readings_from_numbers_typed_in():
    """drum-size's 24 d drum (seed 1 of docs/sweeps/drum-size): Γ0·√(d/g) = 0.1493,
    θ_dyn = 24.81°, 𝓡 = 4.123 d, Fr = 2e-3, so ω·√(d/g) = √(2·Fr/24) = 0.012910 and the
    flux through the middle of the chord q = ω·L²/2 = 0.92952 d·√(g d) (L = 12 d). With
    μ_s = 0.214, μ_2 = 0.803, I_0 = 0.302, φ_max = 0.814: √(φ cos θ) = 0.85958 and
    √(φ cos θ 𝓡) = 1.74538, so I_base = 0.1493/1.74538 = 0.085540 (μ 0.34401, 18.98°), the
    depth average twice that (μ 0.42700, 23.12°), and the Bagnold flux
    I = q/(0.4·0.85958·𝓡^2.5) = 0.92952/11.868 = 0.078321 (μ 0.33530, 18.54°)."""
    d, g = 0.002, 9.81
    tau = math.sqrt(d / g)
    law = dict(mu_s=0.214, mu_2=0.803, I_0=0.302, phi_max=0.814)
    omega = math.sqrt(2 * 2e-3 / 24) / tau
    L = 12 * d
    r = law_readings(law, gamma0=0.1493 / tau, theta=math.radians(24.81), R_perp=4.123 * d,
                     q=0.5 * omega * L * L, d=d, g=g)
    assert r["base"][0] == pytest.approx(0.085540, rel=1e-4)
    assert r["base"][2] == pytest.approx(18.98, abs=0.01)
    assert r["depth_average"][0] == pytest.approx(2 * 0.085540, rel=1e-4)
    assert r["depth_average"][2] == pytest.approx(23.12, abs=0.01)
    assert r["bagnold_flux"][0] == pytest.approx(0.078321, rel=1e-4)
    assert r["bagnold_flux"][2] == pytest.approx(18.54, abs=0.01)
    assert "bagnold_flux" not in law_readings(law, gamma0=1.0, theta=0.3, R_perp=d, q=None,
                                              d=d, g=g)


# --------------------------------------------------------------------------- free surfaces
def test_surface_curvature_of_a_circle_and_a_tilted_parabola():
    from runs.compare.drum import surface_curvature

    # an arc of a circle of radius 0.5 m bulging upwards, seen in a tilted frame: −1/ρ at
    # its top (a parabola fitted to an arc of ±0.1 rad departs from the circle at order
    # 0.1²/3: measured 0.14 %)
    phi = np.linspace(-0.1, 0.1, 201)
    x, z = 0.5 * np.sin(phi), 0.5 * np.cos(phi)
    a = math.radians(20)
    xr, zr = x * math.cos(a) - z * math.sin(a), x * math.sin(a) + z * math.cos(a)
    assert surface_curvature(xr, zr) == pytest.approx(-2.0, rel=5e-3)
    # a straight surface has none, whatever its slope; noise of 1e-4 m moves it by < 0.05/m
    xs = np.linspace(-0.04, 0.04, 161)
    rng = np.random.default_rng(3)
    assert abs(surface_curvature(xs, 0.4 * xs + 1e-4 * rng.standard_normal(xs.size))) < 0.05
    assert surface_curvature(xs[:4], xs[:4]) is None


def test_heap_surface_slope():
    from runs.compare.heap import slope_deg

    x = np.linspace(0, 0.1, 50)
    z = math.tan(math.radians(17.0)) * x
    z[3] = np.nan
    assert slope_deg(x, z) == pytest.approx(17.0, abs=1e-9)


def test_every_observable_has_a_scene_and_a_kind():
    for name, (scene, kind, unit, desc) in OBSERVABLES.items():
        assert name.startswith(scene + ".") and kind in ("value", "profile") and unit and desc
    assert "avalanche.front_speed" not in OBSERVABLES


def test_drum_surface_end_slopes_of_a_bulge_and_a_plane():
    """A plane at 25° has that slope at both ends; the parabola z = tan(25°)·x − x²/(2ρ)
    (ρ = 0.1 m, L = 0.04 m) has slopes atan(tan 25° ∓ x̄/ρ) at the ends' mean positions
    x̄ = ±0.55 L (a line through a parabola on a symmetric interval has its slope at the
    interval's middle, exactly)."""
    from runs.compare.drum import surface_end_slopes

    L, rho = 0.04, 0.1
    x = ((np.arange(320) + 0.5) / 160 - 1) * L     # cell centres: no point on an end
    t = math.tan(math.radians(25.0))
    plane = surface_end_slopes(x, x, t * x, L)
    assert plane["surface_theta_up_deg"] == pytest.approx(25.0, abs=1e-9)
    assert plane["surface_theta_down_deg"] == pytest.approx(25.0, abs=1e-9)
    bulge = surface_end_slopes(x, x, t * x - x * x / (2 * rho), L)
    assert bulge["surface_theta_up_deg"] == pytest.approx(
        math.degrees(math.atan(t - 0.55 * L / rho)), abs=1e-6)
    assert bulge["surface_theta_down_deg"] == pytest.approx(
        math.degrees(math.atan(t + 0.55 * L / rho)), abs=1e-6)


def test_a_model_still_flowing_at_the_record_end_has_a_lower_bound():
    """The grains stop at 100 ± 17 τ; a model whose layer still flows at the last frame
    (150 τ) stops after it: z > (150 − 100)/17 = 2.9, outside the scatter. A record that
    ends at 110 τ bounds nothing (z > 0.6): not judged."""
    dem = dict(kind="value", mean=100.0, sd=17.0, measured=True)
    v = verdict(dem, [None, None], lower=[150.0, 150.0])
    assert v["within"] is False and v["note"] == "z >"
    assert v["score"] == pytest.approx(50 / 17) and v["lower"] == 150.0
    assert cell_text(dict(v, status="ok")) == "> 150 (z > +2.9 ✗)"
    short = verdict(dem, [None], lower=[110.0])
    assert short["within"] is None and short["score"] is None
    assert verdict(dem, [120.0], lower=[None])["score"] == pytest.approx(20 / 17)
