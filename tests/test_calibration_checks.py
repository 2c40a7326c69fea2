"""calibration.json is checked when it is loaded: every value used, none contradicted.

The continuum takes Γ and v_up from the file before Γ0 (continuum/params.py), so a
Γ0 that disagrees with them would be silently ignored; the checks refuse it.
"""
from __future__ import annotations

import json
import math

import pytest

import cg_synthetic as S
from coarse_grain import Calibration, KernelFields
from continuum import ContinuumError, load_calibration
from continuum.params import check_calibration, from_calibration


def _real(tmp_path_factory, name, **layer):
    path = tmp_path_factory.mktemp(name) / "shear.h5"
    S.shear_layer(path, theta_deg=22.0, n_frames=4, jitter=0.02, **layer)
    fields = KernelFields("gaussian", 0.5, 0.25, n_blocks=2).compute(path).fields
    return Calibration().compute(fields).to_dict()


@pytest.fixture(scope="module")
def heap_cal(tmp_path_factory):
    """The content of a calibration.json made by coarse_grain.Calibration (a heap: gamma0_flux)."""
    return _real(tmp_path_factory, "heap", kind="heap")


@pytest.fixture(scope="module")
def drum_cal(tmp_path_factory):
    return _real(tmp_path_factory, "drum", kind="drum", flow_direction=1)


def _write(tmp_path, cal):
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(cal))  # as the project writes it: every digit kept
    return path


def test_calibrations_the_project_writes_pass(heap_cal, drum_cal, tmp_path):
    assert "gamma0_flux" in heap_cal and "d" in heap_cal and "g" in heap_cal
    for cal in (heap_cal, drum_cal):
        P = load_calibration(_write(tmp_path, cal))
        assert P.gamma0 == cal["gamma0"]["value"]
        assert P.Gamma == cal["Gamma"]["value"]


def test_hand_rounded_file_passes_within_its_own_rounding():
    # Γ0 = 40, θ = 24°: Γ = 33.383, v_up = 0.29386, μ = 0.44523, Γ0·√(d/g) = 0.57113
    cal = dict(gamma0=40.0, theta_dyn=24.0, Gamma=33.4, v_up=0.29, mu_dyn=0.445,
               gamma0_dimensionless=0.57, theta_n=24.0)
    assert from_calibration(cal).Gamma == 33.4
    assert from_calibration(dict(cal, v_up=0.294)).v_up == 0.294    # g/Γ = 0.29371
    # three digits written: 0.292 is not g/Γ rounded (0.294 ± 0.0005, Γ's rounding 0.0004)
    with pytest.raises(ContinuumError, match=r"v_up = 0.292 contradicts g/Gamma = 0.2937"):
        from_calibration(dict(cal, v_up=0.292))


@pytest.mark.parametrize("key, change, needle", [
    # the case: Γ and v_up take precedence, so Γ0 = 1e300 changed nothing
    ("gamma0", 1e300, "gamma0·sqrt(d/g) = "),
    ("gamma0", 2.0, "gamma0·sqrt(d/g) = "),     # a factor 2 is not rounding
    ("Gamma", 1.001, "Gamma = "),
    ("v_up", 0.999, "v_up = "),
    ("mu_dyn", 1.01, "mu_dyn = "),
    ("theta_n", 1.01, "theta_n = "),
    ("gamma0_dimensionless", 1.5, "gamma0_dimensionless = "),
    ("g", 1.02, "gamma0_dimensionless = "),      # d and g take part in the relations
])
def test_a_contradiction_is_refused_naming_both_keys(heap_cal, tmp_path, key, change, needle):
    cal = json.loads(json.dumps(heap_cal))
    cal[key]["value"] = change if change > 100 else cal[key]["value"] * change
    path = _write(tmp_path, cal)
    with pytest.raises(ContinuumError) as info:
        load_calibration(path)
    msg = str(info.value)
    assert needle in msg and str(path) in msg and len(msg.splitlines()) == 1
    assert "contradicts" in msg


@pytest.mark.parametrize("key, value, needle", [
    ("theta_dyn", 95.0, "0 < theta_dyn < 90"),
    ("theta_dyn", -20.0, "0 < theta_dyn < 90"),
    ("theta_n", 0.0, "0 < theta_n < 90"),
    ("gamma0", -3.0, "gamma0 = -3.0; allowed: > 0"),
    ("v_up", 0.0, "v_up = 0.0; allowed: > 0"),
    ("d", -0.002, "d = -0.002; allowed: > 0"),
    ("Gamma", None, "'Gamma' has no finite numeric 'value'"),
])
def test_out_of_range_values_are_refused(heap_cal, key, value, needle):
    cal = json.loads(json.dumps(heap_cal))
    cal[key]["value"] = value
    with pytest.raises(ContinuumError, match="^calibration: .*" + needle.replace("(", r"\(")):
        check_calibration(cal)


def test_unknown_key_and_bad_uncertainty_are_refused(heap_cal):
    cal = json.loads(json.dumps(heap_cal))
    cal["Gama"] = cal.pop("Gamma")
    with pytest.raises(ContinuumError, match="unknown key 'Gama' \\(did you mean 'Gamma'\\?\\)"):
        check_calibration(cal)
    cal = json.loads(json.dumps(heap_cal))
    cal["gamma0"]["uncertainty"] = -1.0
    with pytest.raises(ContinuumError, match="gamma0.uncertainty = -1.0"):
        check_calibration(cal)
    cal = json.loads(json.dumps(heap_cal))
    cal["gamma0_flux"]["value"] = None   # not measured: allowed, the continuum does not use it
    check_calibration(cal)
    cal["gamma0_flux"]["value"] = "fast"
    with pytest.raises(ContinuumError, match="gamma0_flux"):
        check_calibration(cal)


def test_gamma0_against_gamma_and_v_up(heap_cal):
    # without gamma0_dimensionless, Γ is the one that contradicts Γ0 = 1e300
    cal = json.loads(json.dumps(heap_cal))
    del cal["gamma0_dimensionless"]
    cal["gamma0"]["value"] = 1e300
    with pytest.raises(ContinuumError, match=r"Gamma = \S+ contradicts gamma0·cos²\(theta_dyn\)"):
        check_calibration(cal)
    del cal["Gamma"]   # then v_up
    with pytest.raises(ContinuumError, match=r"v_up = \S+ contradicts g/\(gamma0·cos²"):
        check_calibration(cal)


def test_relations_hold_exactly_on_a_consistent_file():
    g0, th, d, g = 41.7, 23.3, 0.003, 9.7
    G = g0 * math.cos(math.radians(th)) ** 2
    cal = dict(gamma0=g0, theta_dyn=th, d=d, g=g, Gamma=G, v_up=g / G, theta_n=th,
               mu_dyn=math.tan(math.radians(th)), gamma0_dimensionless=g0 * math.sqrt(d / g))
    P = from_calibration(cal)
    assert P.v_up == g / G and P.d == d and P.g == g
