"""runs.validate.engines: two validations side by side, on hand-made validation.json contents
whose differences, errors and verdict flips are known."""
from __future__ import annotations

import json
import math

import pytest

from runs.validate import ValidationError
from runs.validate.engines import compare, figure


def _validation(engine, gamma0, u, bend_mean, bend_sd, within):
    prov = dict(engine=engine, command=f"avalanche validate --engine {engine}",
                scenes=["drum", "heap", "avalanche"], seeds=[1, 2, 3])
    params = {src: dict(gamma0=dict(value=gamma0, uncertainty=u),
                        theta_dyn=dict(value=21.0, uncertainty=0.3))
              for src in ("drum", "heap", "joint")}
    dem = {"drum.bend": dict(kind="value", unit="rad m-1", mean=bend_mean, sd=bend_sd, n=3,
                             measured=True),
           "drum.R_perp_l1": dict(kind="profile", seed_distance=0.05, measured=True)}
    matrix = [dict(scene="drum", model="bcre", source="heap", observable="drum.bend",
                   prediction=True, status="ok", within=within, score=1.0),
              dict(scene="drum", model="bcre", source="drum", observable="drum.bend",
                   prediction=False, status="ok", within=not within, score=9.0),
              dict(scene="drum", model="mu_i", source="incline", observable="drum.bend",
                   prediction=True, status="ok" if engine == "pymunk" else "not steady",
                   within=True if engine == "pymunk" else None, score=0.5)]
    return dict(provenance=prov, parameters=params, dem=dem, matrix=matrix)


def test_differences_errors_and_flips_are_the_arithmetic_of_the_two():
    a = _validation("pymunk", 10.0, 0.3, 5.0, 0.6, True)
    b = _validation("lammps", 11.0, 0.4, 7.0, 0.6 * math.sqrt(2), False)
    cmp = compare(a, b)
    g = next(r for r in cmp["parameters"] if r["name"] == "drum.gamma0")
    assert g["difference"] == pytest.approx(1.0)
    assert g["error"] == pytest.approx(0.5)            # √(0.3² + 0.4²)
    assert g["z"] == pytest.approx(2.0) and g["resolved"] is False   # |z| > 2 only
    assert g["relative"] == pytest.approx(0.1)
    theta = next(r for r in cmp["parameters"] if r["name"] == "heap.theta_dyn")
    assert theta["difference"] == 0.0 and theta["resolved"] is False
    # a parameter missing from both (v_d here) is listed without numbers
    vd = next(r for r in cmp["parameters"] if r["name"] == "joint.v_d")
    assert vd["difference"] is None and vd["z"] is None
    # the observable's error from the two seed standard errors sd/√n
    bend = cmp["observables"][0]
    assert bend["name"] == "drum.bend"
    assert bend["error"] == pytest.approx(math.sqrt(0.36 / 3 + 0.72 / 3))
    assert bend["z"] == pytest.approx(2.0 / 0.6)
    # 3 seeds a side: ν = 0.36² / (0.12²/2 + 0.24²/2) = 3.6, so |z| must pass t(3.6) ≈ 2.9
    assert bend["dof"] == pytest.approx(3.6) and 2.8 < bend["threshold"] < 3.0
    assert bend["resolved"] is True
    assert [p["name"] for p in cmp["profiles"]] == ["drum.R_perp_l1"]
    # the fit (prediction False) is no flip; mu_i scored on one engine only
    assert [(f["model"], f["source"]) for f in cmp["verdict_flips"]] == [("bcre", "heap")]
    assert cmp["verdict_flips"][0]["a"]["within"] is True
    assert cmp["verdict_flips"][0]["b"]["within"] is False
    assert [(f["model"], f["b"]["status"]) for f in cmp["scored_on_one_only"]] == \
        [("mu_i", "not steady")]
    json.dumps(cmp, allow_nan=False)


def test_two_validations_of_other_seeds_are_refused():
    a = _validation("pymunk", 10.0, 0.3, 5.0, 0.6, True)
    b = _validation("lammps", 11.0, 0.4, 6.2, 0.6, False)
    b["provenance"]["seeds"] = [1, 2]
    with pytest.raises(ValidationError, match="differ in their seeds"):
        compare(a, b)


def test_the_figure_is_written(tmp_path):
    cmp = compare(_validation("pymunk", 10.0, 0.3, 5.0, 0.6, True),
                  _validation("lammps", 11.0, 0.4, 6.2, 0.6, False))
    figure(cmp, tmp_path / "engines.png")
    assert (tmp_path / "engines.png").stat().st_size > 5000


def test_incline_runs_are_set_against_the_rheology_points_and_its_law():
    """Two seeds of a steady incline at 20° against a rheology point at the same θ and H:
    their mean and error, the difference, and the law's I at μ = tan 20°."""
    from runs.rheology import law_inertial_number
    from runs.validate.engines import incline_against

    def flow(I, uI, steady=True):
        e = lambda v, u: dict(value=v, uncertainty=u)   # noqa: E731
        # the angle as a run reads it back from its radians
        return dict(summary=dict(theta_deg=e(20.000000000000004, 0.0), thickness_asked_d=e(16.0, 0.0),
                                 steady=steady, stopped=False, I_bulk=e(I, uI),
                                 phi_bulk=e(0.78, 0.002), mu_bulk=e(0.364, 0.006)))

    law = dict(mu_s=dict(value=0.2), mu_2=dict(value=0.8), I_0=dict(value=0.3))
    rheo = dict(fits=dict(mu_I_thick=law),
                points=[dict(theta_deg=20.0, thickness_d=16.0, steady=2,
                             I_bulk=dict(value=0.100, uncertainty=0.004),
                             phi_bulk=dict(value=0.785, uncertainty=0.001))])
    out = incline_against([flow(0.11, 0.003), flow(0.13, 0.003), flow(9.0, 0.1, steady=False)],
                          rheo)
    I = next(r for r in out["rows"] if r["quantity"] == "I")
    assert I["runs"] == 2 and I["b"] == pytest.approx(0.12)
    # the seeds' standard error (0.01) is larger than their own errors over √2 (0.0021)
    assert I["b_error"] == pytest.approx(0.01)
    assert I["difference"] == pytest.approx(0.02)
    assert I["error"] == pytest.approx(math.hypot(0.004, 0.01))
    assert I["law_I"] == pytest.approx(law_inertial_number(math.tan(math.radians(20.0)),
                                                           0.2, 0.8, 0.3))
    phi = next(r for r in out["rows"] if r["quantity"] == "phi")
    assert phi["difference"] == pytest.approx(-0.005)


def test_the_threshold_is_students_at_the_welch_degrees_of_freedom():
    """Two seeds a side: ν = 2 for equal errors (each u²/(n−1) = u²), so |z| must pass
    t_0.975(2) = 4.30; many seeds: Z_WITHIN; an unknown count: Z_WITHIN."""
    from scipy import stats

    from runs.validate.common import Z_WITHIN
    from runs.validate.engines import threshold

    t, nu = threshold(1.0, 1.0, 2, 2)
    assert nu == pytest.approx(2.0) and t == pytest.approx(stats.t.ppf(0.975, 2.0))
    assert t == pytest.approx(4.303, abs=1e-3)
    t1, nu1 = threshold(1.0, 1e-6, 2, 50)      # one side's error dominates: ν -> n_a − 1
    assert nu1 == pytest.approx(1.0, rel=1e-6) and t1 == pytest.approx(12.706, abs=1e-3)
    assert threshold(1.0, 1.0, 200, 200)[0] == Z_WITHIN
    assert threshold(1.0, 1.0, None, 3) == (Z_WITHIN, None)


def test_a_two_seed_difference_of_four_errors_is_not_resolved():
    """z = 4 between two 2-seed validations (the quick heap's θ_dyn, 17.5 ± 1.1 against
    22.4 ± 0.5) is below Student's threshold at their degrees of freedom."""
    a = _validation("pymunk", 10.0, 0.3, 5.0, 0.6, True)
    b = _validation("lammps", 11.0, 0.4, 6.5, 0.6, False)
    for v, (val, u) in ((a, (17.5, 1.1)), (b, (22.4, 0.5))):
        v["parameters"]["heap"]["theta_dyn"] = dict(value=val, uncertainty=u, n=2)
    row = next(r for r in compare(a, b)["parameters"] if r["name"] == "heap.theta_dyn")
    assert row["z"] == pytest.approx(4.9 / math.hypot(1.1, 0.5))
    assert row["threshold"] > 6 and row["resolved"] is False
