"""``avalanche signatures``: the models' curves are the review's closed forms, the DEM's
points and exponents are those of the sweep's rows, and bad inputs are one-line errors."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from runs import docs
from runs.validate import signatures as sg

VALIDATION = docs.VALIDATION


@pytest.fixture(scope="module")
def sources():
    return sg.load_sources(VALIDATION)


def _rows(x, key, values, seeds=(1, 2), extra=None):
    rows = []
    for xv, vals in zip(x, values):
        for s, v in zip(seeds, vals):
            rows.append({key: xv, "scene.seed": s, **(extra or {}), "y": v})
    return rows


def test_power_exponent_recovers_a_power_law():
    rng = np.random.default_rng(3)
    x = np.geomspace(1, 100, 12)
    y = 2.5 * x ** 0.73 * np.exp(rng.normal(0, 0.02, x.size))
    b, err = sg.power_exponent(x, y)
    assert abs(b - 0.73) < 3 * err and err < 0.02
    assert sg.power_exponent([1, 1], [2, 3]) == (None, None)


def test_dem_points_are_mean_and_seed_sd():
    rows = _rows([1.0, 2.0], "k", [[1.0, 3.0], [5.0, None]])
    pts = sg.dem_points(rows, "k", "y", factor=2.0)
    # seeds 2 and 6: s.d. 2.83 > half the mean 4, so the point is no measurement
    assert pts[0] == dict(x=1.0, mean=4.0, sd=pytest.approx(2 * math.sqrt(2)), n=2,
                          values=[2.0, 6.0], measured=False,
                          measured_note="not measured: seed s.d. 2.8 > 0.5 × |mean| 4")
    assert pts[1]["n"] == 1 and pts[1]["sd"] is None


def test_heap_curves_are_the_closed_forms(sources):
    """Saint-Venant's layer is √(2Q/Γ)·cos θ_n, the BCREs' Q/v_d·cos θ_n: b = 1/2 and 1."""
    sig = next(s for s in sg.SIGNATURES if s.name == "heap-flux")
    Q = [1.5, 3.0, 6.0, 10.0]
    rows = [{"heap.flux": q, "scene.seed": 1, "R_perp_mean_d": 5.0 + 0.1 * q} for q in Q]
    res = sg.signature(sig, rows, sources)
    p, _ = sources["heap"]
    sqgd = p.d * math.sqrt(p.g * p.d)
    sv = res["models"]["saint_venant/heap"]
    want = [math.sqrt(2 * q * sqgd / p.Gamma) * math.cos(p.theta_n) / p.d for q in Q]
    assert sv["y"] == pytest.approx(want, rel=1e-12)
    assert sv["exponent"] == pytest.approx(0.5, abs=1e-9)
    sb = res["models"]["bcre_saturated/heap"]
    assert sb["y"] == pytest.approx([q * sqgd / p.v_d * math.cos(p.theta_n) / p.d for q in Q],
                                    rel=1e-12)
    assert sb["exponent"] == pytest.approx(1.0, abs=1e-9)
    # the drum's γ < 0 is not a fit BCRE can use: never an invented default
    assert res["models"]["bcre/drum"]["status"] == "not calibrated"
    groups = sg.curve_groups(res["models"])
    assert any(set(m) == {"saint_venant", "bcre_modified"} for _, m, _ in groups)


def test_drum_bend_is_omega_over_v_up(sources):
    """The steady drum's static interface: θ − θ_n = ω·X/v_up, the same for every model."""
    sig = next(s for s in sg.SIGNATURES if s.name == "drum-speed-bend")
    fr = [1e-3, 4e-3]
    rows = [{"drum.froude": f, "scene.seed": 1, "bend_dem": 5.0} for f in fr]
    res = sg.signature(sig, rows, sources)
    for src, (p, _) in sources.items():
        for f, bend in zip(fr, res["models"][f"saint_venant/{src}"]["y"]):
            ctx = sg._context(sig, f, rows)
            assert ctx["omega"] == pytest.approx(math.sqrt(f * p.g / (20 * p.d)), rel=0.05)
            assert bend == pytest.approx(ctx["omega"] / p.v_up, rel=0.02)


def test_avalanche_rmax_saturated_is_linear_in_L(sources):
    sig = next(s for s in sg.SIGNATURES if s.name == "avalanche-rmax")
    L = [20.0, 40.0, 80.0]
    rows = [{"avalanche.length_d": v, "scene.seed": 1, "R_max_d": 0.3 * v,
             "theta0_deg": 30.0, "L_eff": 0.9 * v * 0.002} for v in L]
    res = sg.signature(sig, rows, sources)
    p, _ = sources["drum"]
    dth = math.radians(30.0) - p.theta_n
    sat = res["models"]["bcre_saturated/drum"]
    want = [p.v_up * dth * 0.9 * v * 0.002 / (p.v_up + p.v_d) / p.d for v in L]
    assert sat["y"] == pytest.approx(want, rel=1e-9) and sat["exponent"] == pytest.approx(1.0)
    assert res["models"]["saint_venant/drum"]["exponent"] < 1.0
    assert res["dem"]["exponent"] == pytest.approx(1.0)
    assert res["models"]["bcre/heap"]["status"] == "no curve"


def test_run_and_page(tmp_path):
    sweeps = tmp_path / "sweeps"
    (sweeps / "heap-flux").mkdir(parents=True)
    rows = [{"heap.flux": q, "scene.seed": s, "R_perp_mean_d": 5.0 + s * 0.1 + q * 0.01}
            for q in (1.5, 3.0, 6.0) for s in (1, 2)]
    (sweeps / "heap-flux" / "results.json").write_text(json.dumps({"rows": rows}))
    out = tmp_path / "sig"
    summary = sg.run_signatures(out, sweeps_dir=sweeps, validation_dir=VALIDATION,
                                names=["heap-flux"])
    assert (out / "heap-flux.png").stat().st_size > 10_000
    saved = json.loads((out / "signatures.json").read_text())
    assert saved["signatures"][0]["dem"]["points"][0]["mean"] == pytest.approx(5.165)
    assert summary["signatures"][0]["dem"]["seeds"] == [1, 2]
    page = docs.signatures_page(out)
    assert "## heap-flux" in page and "| Saint-Venant (heap) | 0.5 |" in page
    with pytest.raises(sg.ValidationError, match="avalanche sweep drum-size"):
        sg.run_signatures(out, sweeps_dir=sweeps, validation_dir=VALIDATION,
                          names=["drum-size-rmax"])


def test_cli_errors_are_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "runs.cli", "signatures", "--sweeps",
                        str(tmp_path), "--only", "heap-flux", "-o", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "results.json: no such file" in r.stderr
    r = subprocess.run([sys.executable, "-m", "runs.cli", "signatures", "--only", "nope"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
