"""The accuracy a calibration is handed back with: statistics ⊕ the knobs' measured bias."""
import math

import pytest

from dem.scene import load_scene
from runs.accuracy import accuracy, knob_bias, total_error
from runs.compare.drum import drum_table

from conftest import SCENES


def test_the_bundled_drum_gets_the_bias_of_its_own_knobs():
    drum = load_scene(SCENES / "drum.toml")
    kb = knob_bias(drum)
    assert kb["setting"] == "default" and len(kb["seeds"]) >= 4
    assert "bench_knobs.json" in kb["source"]
    # another stored setting gets its own row; an unmeasured one, none
    assert knob_bias(drum.replace(engine={"dt": 0.04}))["setting"] == "dt0.04"
    assert knob_bias(drum.replace(engine={"dt": 0.03})) is None
    assert knob_bias(load_scene(SCENES / "drum-small.toml")) is None


def test_total_error_adds_the_unresolved_bias_and_its_error():
    assert total_error(0.3, (0.4, 0.0)) == pytest.approx(0.5)
    assert total_error(0.0, (0.0, 0.2)) == pytest.approx(0.2)
    assert total_error(None, (0.3, 0.4)) == pytest.approx(0.5)


def test_the_drum_table_prints_the_total_error_and_its_source():
    drum = load_scene(SCENES / "drum.toml")
    cal = {"gamma0": {"value": 30.0, "uncertainty": 1.5},
           "gamma0_dimensionless": {"value": 30.0 * math.sqrt(0.002 / 9.81), "uncertainty": 0.01},
           "theta_dyn": {"value": 22.0, "uncertainty": 0.4}, "v_up": {"value": 0.4}}
    acc = accuracy(drum, cal)
    kb = knob_bias(drum)
    assert acc["theta_dyn"]["total"] == pytest.approx(math.sqrt(0.4 ** 2 + kb["theta_dyn"][0] ** 2
                                                                + kb["theta_dyn"][1] ** 2))
    assert acc["gamma0"]["bias"] == pytest.approx(kb["gamma0"][0] * 30.0)
    result = {"R_perp_max": {"dem_d": 5.0, "model_d": 4.0}, "bend": {"dem": 5.0, "model": 0.5},
              "R_perp": {"l1_relative": 0.1, "max_relative": 0.3},
              "theta": {"mean_abs_deg": 1.0, "max_abs_deg": 2.0},
              "region": {"description": "|X| <= 0.8 L"}, "accuracy": acc}
    text = drum_table(result, cal, {})
    assert "θ_dyn total error" in text and "bench_knobs.json" in text
    small = accuracy(load_scene(SCENES / "drum-small.toml"), cal)
    assert not small["available"]
    assert "no knob bias measured" in drum_table(dict(result, accuracy=small), cal, {})
