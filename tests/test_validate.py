"""``avalanche validate``: the yardstick, the parameters it hands the models, a quick run
end to end against the stored regression figures, and a killed run that resumes."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import continuum
from runs.validate import (OBSERVABLES, ValidationError, all_sources, calibration_file,
                           model_names, run_validation, sources_of, verdict)
from runs.validate.models import _combine, _parameter

from test_regression import _reference


# --------------------------------------------------------------------------- the yardstick
def test_a_value_is_judged_in_seed_standard_deviations():
    dem = dict(kind="value", mean=10.0, sd=2.0)
    inside = verdict(dem, [13.0, 15.0])      # mean 14: z = +2, on the edge: within
    assert inside["value"] == 14.0 and inside["score"] == pytest.approx(2.0) and inside["within"]
    outside = verdict(dem, [5.0])
    assert outside["score"] == pytest.approx(-2.5) and outside["within"] is False
    assert verdict(dict(dem, sd=None), [1.0])["within"] is None      # one seed: no yardstick
    assert verdict(dem, [None, float("nan")])["value"] is None


def test_a_profile_is_judged_against_the_seeds_distance_to_each_other():
    dem = dict(kind="profile", seed_distance=0.1)
    assert verdict(dem, [0.05, 0.07])["score"] == pytest.approx(0.6)
    assert verdict(dem, [0.3])["within"] is False
    assert verdict(dict(dem, seed_distance=None), [0.3])["within"] is None


def test_seed_statistics_and_the_joint_source():
    p = _parameter([1.0, 2.0, 3.0], [0.3, 0.3, 0.3], "s-1", "x")
    assert p["value"] == 2.0 and p["seed_sd"] == pytest.approx(1.0)
    assert p["uncertainty"] == pytest.approx(1.0 / math.sqrt(3))   # the standard error
    assert p["fit_uncertainty"] == pytest.approx(0.3 / math.sqrt(3))
    one = _parameter([2.0], [0.4], "s-1", "x")
    assert one["uncertainty"] == 0.4 and one["seed_sd"] is None    # one seed: the fit's
    a = dict(value=1.0, uncertainty=1.0, n=2, unit="1")
    b = dict(value=4.0, uncertainty=2.0, n=2, unit="1")
    j = _combine(a, b, "both")
    # weights 1 and 1/4: (1 + 1)/(1.25) = 1.6, uncertainty 1/sqrt(1.25)
    assert j["value"] == pytest.approx(1.6) and j["uncertainty"] == pytest.approx(1.25 ** -0.5)


def test_calibration_file_is_consistent_and_carries_the_fits():
    def par(v, u):
        return dict(value=v, uncertainty=u, unit="")
    p = dict(gamma0=par(38.0, 2.0), theta_dyn=par(24.0, 0.8), v_d=par(0.032, 0.002),
             gamma=par(17.0, 9.0))
    cal = calibration_file(p, 0.002, 9.81)
    P = continuum.get_parameters(cal)           # the loader's consistency checks pass
    assert P.invented == () and P.v_d == 0.032 and P.gamma == 17.0
    assert P.v_up == pytest.approx(9.81 / (38.0 * math.cos(math.radians(24.0)) ** 2))
    cal = calibration_file(dict(p, gamma=par(-5.0, 9.0)), 0.002, 9.81)
    assert "gamma" not in cal and continuum.get_parameters(cal).invented == ("gamma",)


def test_bad_arguments_are_refused_before_any_work(tmp_path):
    with pytest.raises(ValidationError, match="seeds"):
        run_validation(tmp_path / "v", seeds=0)
    with pytest.raises(ValidationError, match="workers"):
        run_validation(tmp_path / "v", workers=0)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ValidationError, match="not a directory"):
        run_validation(tmp_path / "afile")
    with pytest.raises(ValidationError, match="--rheology: .*missing.json: no such rheology file"):
        run_validation(tmp_path / "v", rheology=tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text('{"fits": {"mu_I_thick": {"mu_s": {"value": 0.3}}}}')
    with pytest.raises(ValidationError, match="--rheology: .*bad.json: fits.mu_I_thick: missing "
                                              "key 'mu_2'"):
        run_validation(tmp_path / "v", rheology=tmp_path / "bad.json")
    assert not (tmp_path / "v").exists()


# --------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def quick_one_seed(shared_quick_validation):
    """``validate --quick --seeds 1`` on the shared -small runs (tests/conftest.py): no DEM
    is run; its own measures and every model cell are."""
    return shared_quick_validation


@pytest.mark.slow
def test_quick_validation_writes_the_whole_matrix(quick_one_seed):
    out, result = quick_one_seed
    for name in ("validation.json", "validation.md", "matrix.png", "drum.png",
                 "observables.png", "timings.json"):
        assert (out / name).is_file(), name
    assert (out / "matrix.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = {(r["model"], r["source"], r["observable"]) for r in result["matrix"]}
    assert rows == {(m, s, o) for m in model_names() for s in sources_of(m) for o in OBSERVABLES}
    assert {s for m in model_names() for s in sources_of(m)} == set(all_sources())
    # no parameter of a judged cell is an invented default
    for src in ("drum", "heap", "joint"):
        P = continuum.load_calibration(out / "calibrations" / f"{src}.json")
        ok = [r for r in result["matrix"] if r["source"] == src and r["status"] == "ok"
              and r["model"] == "bcre_saturated"]
        assert ok and "v_d" not in P.invented
    # the physics the review predicts exactly: modified BCRE calibrated by section 4.1 is
    # Saint-Venant, cell by cell
    sv = {(r["source"], r["observable"]): r["value"] for r in result["matrix"]
          if r["model"] == "saint_venant"}
    mb = {(r["source"], r["observable"]): r["value"] for r in result["matrix"]
          if r["model"] == "bcre_modified"}
    assert sv == mb
    # BCRE cannot start the avalanche from rest, and says so
    assert {r["status"] for r in result["matrix"]
            if r["model"] == "bcre" and r["scene"] == "avalanche"} <= {"cannot flow",
                                                                        "not calibrated"}
    md = (out / "validation.md").read_text()
    assert "## Headline" in md and "## Findings" in md
    # the values: one seed, so each source's Γ0 and θ_dyn are that seed's own fit (its seed
    # scatter undefined, its uncertainty the fit's), the joint source their inverse-variance
    # weighted mean, and each calibration file carries them with Γ = Γ0·cos²θ_dyn
    P = result["parameters"]
    for src in ("drum", "heap"):
        for key in ("gamma0", "theta_dyn"):
            e = P[src][key]
            assert e["n"] == 1 and e["per_seed"] == [e["value"]] and e["seed_sd"] is None
            assert e["uncertainty"] == e["fit_uncertainty"] and 0 < e["uncertainty"] < abs(e["value"])
    for key in ("gamma0", "theta_dyn"):
        a, b, j = P["drum"][key], P["heap"][key], P["joint"][key]
        wa, wb = a["uncertainty"] ** -2, b["uncertainty"] ** -2
        assert j["value"] == pytest.approx((wa * a["value"] + wb * b["value"]) / (wa + wb), rel=1e-12)
        assert j["uncertainty"] == pytest.approx((wa + wb) ** -0.5, rel=1e-12)
        assert min(a["value"], b["value"]) <= j["value"] <= max(a["value"], b["value"])
    for src in ("drum", "heap", "joint"):
        cal = continuum.load_calibration(out / "calibrations" / f"{src}.json")
        assert cal.gamma0 == pytest.approx(P[src]["gamma0"]["value"], rel=1e-12)
        assert math.degrees(cal.theta_dyn) == pytest.approx(P[src]["theta_dyn"]["value"], rel=1e-12)
        assert cal.Gamma == pytest.approx(cal.gamma0 * math.cos(cal.theta_dyn) ** 2, rel=1e-12)
    # the drum's is the session's drum-small calibration (the same grains and coarse-graining)
    own = json.loads((out / "grains" / "drum-small" / "seed-1" / "cg" / "calibration.json").read_text())
    assert P["drum"]["gamma0"]["value"] == pytest.approx(own["gamma0"]["value"], rel=1e-12)
    assert P["drum"]["theta_dyn"]["value"] == pytest.approx(own["theta_dyn"]["value"], rel=1e-12)


@pytest.mark.slow
def test_quick_validation_grains_agree_with_the_regression_reference(quick_one_seed):
    """Seed 1 of each -small scene, measured by the validation's own code, within the
    stored tolerance (the 99 % band of a new seed over six seeds) of the regression means:
    the validation sees the same grains as the rest of the suite."""
    out, result = quick_one_seed
    ref = _reference()["scenes"]
    d, g = 0.002, 9.81
    drum = result["parameters"]["drum"]
    got = {("drum-small", "gamma0_dimensionless"): drum["gamma0"]["value"] * math.sqrt(d / g),
           ("drum-small", "theta_dyn_deg"): drum["theta_dyn"]["value"],
           ("heap-small", "R_perp_mean_d"): result["dem"]["heap.R_perp_mean_d"]["mean"],
           ("heap-small", "theta_deg"): result["dem"]["heap.theta_deg"]["mean"],
           ("heap-small", "gamma0_dimensionless_own"):
               result["parameters"]["heap"]["gamma0"]["value"] * math.sqrt(d / g),
           ("avalanche-small", "R_max_d"): result["dem"]["avalanche.R_max_d"]["mean"]}
    for (scene, key), value in got.items():
        e = ref[scene][key]
        assert abs(value - e["mean"]) <= e["tolerance"], (scene, key, value, e)


@pytest.mark.slow
def test_a_killed_validation_resumes_to_the_same_result(quick_one_seed, tmp_path):
    """SIGKILL during the models' phase (the grains and most cells copied from the finished
    run, one coarse-graining and two models' cells dropped so that they must be redone),
    then a rerun: validation.json is the uninterrupted one's, to the byte, and the DEM is
    not run again."""
    done, _ = quick_one_seed
    out = tmp_path / "v"
    shutil.copytree(done / "grains", out / "grains")
    # the finished cells kept but for two models' (cheap ones: the run gets to the models'
    # phase, recomputes some and is killed there, then the rerun finishes the rest)
    shutil.copytree(done / "models", out / "models")
    dropped = [p for m in ("saint_venant", "bcre_saturated")
               for p in (out / "models").glob(f"*/{m}/*/cell-*.json")]
    assert len(dropped) >= 12
    for p in dropped:
        p.unlink()
    kept = len(list((out / "models").rglob("cell-*.json")))
    aval = out / "grains" / "avalanche-small" / "seed-1"
    for p in list(aval.glob("validation-measure-*.json")) + [aval / "cg" / "stage-coarse-grain.json"]:
        p.unlink()
    sim_record = (aval / "dem" / "stage-simulate.json").read_bytes()
    proc = subprocess.Popen([sys.executable, "-m", "runs.cli", "validate", "--quick", "--seeds",
                             "1", "-o", str(out), "--no-progress"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "models").rglob("cell-*.json"))) >= kept + 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "validation.json").exists()
    resumed = run_validation(out, quick=True, seeds=1, workers=2, progress=False)
    assert (out / "validation.json").read_text() == (done / "validation.json").read_text()
    assert resumed["matrix"] == json.loads((done / "validation.json").read_text())["matrix"]
    assert (aval / "dem" / "stage-simulate.json").read_bytes() == sim_record
    assert np.isfinite(json.loads((out / "timings.json").read_text())["total_s"])


@pytest.mark.slow
def test_publish_copies_the_products_not_the_runs(quick_one_seed, tmp_path):
    from runs.cmd_validate import publish

    out, _ = quick_one_seed
    publish(out, tmp_path / "pub")
    names = {p.relative_to(tmp_path / "pub").as_posix() for p in (tmp_path / "pub").rglob("*")
             if p.is_file()}
    assert {"validation.json", "validation.md", "matrix.png", "calibrations/drum.json"} <= names
    assert not any(n.startswith(("grains", "models")) for n in names)


def test_drum_asymmetry_of_known_profiles():
    from runs.validate.common import drum_asymmetry

    X = (np.arange(200) + 0.5) / 100 - 1.0    # cell centres, symmetric, none on a bound
    assert drum_asymmetry(X, 1.0 - X ** 2, 1.0) == pytest.approx(1.0)
    # a ramp 1 + X/2: means over [0.3, 0.8] and [-0.8, -0.3] are 1.275 and 0.725
    assert drum_asymmetry(X, 1.0 + 0.5 * X, 1.0) == pytest.approx(1.275 / 0.725, rel=1e-3)
    assert drum_asymmetry(X[X > 0], 1.0 + X[X > 0], 1.0) is None


def test_layer_inertial_number_is_the_depth_average_of_a_linear_profile():
    """I(Z) = Γ0·d/√(P(Z)/ρ), P = φ ρ g cos θ (R − Z): its mean over the layer, by quadrature
    (QUADPACK's algebraic weight takes the integrable (R − Z)^(-1/2) at the surface)."""
    from scipy.integrate import quad

    from runs.validate.report import layer_inertial_number

    g0, R, th, phi, d, g = 70.0, 0.012, 0.4, 0.8, 0.002, 9.81
    c = g0 * d / math.sqrt(phi * g * math.cos(th))
    num = quad(lambda Z: c, 0.0, R, weight="alg", wvar=(0.0, -0.5))[0] / R
    assert layer_inertial_number(g0, R, th, phi, d, g) == pytest.approx(num, rel=1e-10)
    # thicker layers at the same shear rate are under more pressure: I falls as R^(-1/2)
    assert layer_inertial_number(g0, 4 * R, th, phi, d, g) == pytest.approx(
        0.5 * layer_inertial_number(g0, R, th, phi, d, g), rel=1e-12)


def test_mu_i_against_saint_venant_counts_and_medians():
    from runs.validate.report import _own_sources_against_reference

    def row(model, src, within, score, note="z"):
        return dict(scene="heap", model=model, source=src, status="ok", within=within,
                    score=score, note=note)

    result = dict(matrix=[row("mu_i", "incline", False, -6.0), row("mu_i", "incline", True, 0.5),
                          row("saint_venant", "heap", True, 1.0),
                          row("saint_venant", "heap", True, 0.5, note="r")])
    (line,) = _own_sources_against_reference(result)
    # μ(I): |z|/2 = 3 and 0.25, median 1.62; Saint-Venant: 0.5 and r = 0.5
    assert "heap: μ(I) 1/2 within, median distance 1.62" in line
    assert "Saint-Venant (heap) 2/2, 0.50" in line and "drum" not in line


def test_timings_keep_the_run_from_scratch_beside_a_partial_rerun(tmp_path):
    """timings.json: a complete run is its own from_scratch; a rerun that computed some
    cells is the latest and keeps the complete one; a rerun that computed nothing leaves
    the file; the findings page reports the complete run and what the rerun computed."""
    from runs.docs import _validation_timings
    from runs.validate import write_timings

    def t(grains, cells, total):
        return dict(grain_tasks_computed=grains, grain_tasks=9, model_cells_computed=cells,
                    model_cells=39, grains_s=total / 2, fits_s=10.0, models_s=total / 3,
                    report_s=1.0, total_s=total, fits_share=10.0 / total)

    path = tmp_path / "timings.json"
    write_timings(path, t(3, 39, 100.0))         # a first run that found 6 grain runs done
    assert json.loads(path.read_text())["from_scratch"] is None
    write_timings(path, t(9, 39, 1800.0))
    full = json.loads(path.read_text())
    assert full["from_scratch"]["total_s"] == 1800.0 and full["total_s"] == 1800.0
    write_timings(path, t(0, 3, 200.0))
    part = json.loads(path.read_text())
    assert part["total_s"] == 200.0 and part["from_scratch"] == full["from_scratch"]
    write_timings(path, t(0, 0, 5.0))
    assert json.loads(path.read_text()) == part
    text = _validation_timings(part)[1]
    assert "30.0 min" in text and "computed 0 of 9 grain runs and 3 of 39 model cells" in text
    assert "rerun" not in _validation_timings(full)[1]
