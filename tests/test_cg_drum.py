"""Coarse-graining a real drum-small run (Pymunk DEM): the physics must be that of 2D drums.

Bands, and where they come from:

* Linear profile. Over the fitted stretch (speeds between 20 % and 80 % of the
  largest) a linear profile gives R² = 1 up to noise, while a pure exponential
  (the creep tail, Komatsu et al., PRL 86, 1757, 2001) fitted over the same
  factor of 4 in speed gives R² = 0.968. We ask R² > 0.975 at every position:
  the fit must be better than a creep profile would allow.
* Γ0·√(d/g). Aradian, Raphaël & de Gennes (C. R. Physique 3, 187, 2002, sec. 3)
  quote Γ0 ≃ √(g/d) for the linear profiles of 2D piles of beads (Rajchenbach
  2000; Bonamy et al. 2002); GDR MiDi (Eur. Phys. J. E 14, 341, 2004, heap and
  drum flows) report surface-flow shear rates of a fraction of √(g/d). We take
  the order-of-magnitude band 0.1 ≤ Γ0·√(d/g) ≤ 1.
* θ_dyn. Dynamic angles of 2D packings of frictional disks (friction 0.5) in
  rotating drums at low Froude number lie between about 20° and 30° (GDR MiDi
  2004; the DEM drums of Oba & Otsuki, arXiv:2407.19466). We take 15°–35°, wide
  because drum-small (24 d) is small and its surface is S-shaped.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from runs.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def drum_cg(drum_small_trajectory, tmp_path_factory):
    out = tmp_path_factory.mktemp("drum-cg")
    assert main(["coarse-grain", str(drum_small_trajectory), "-o", str(out), "--no-progress"]) == 0
    assert main(["calibrate", str(out)]) == 0
    return out, json.loads((out / "calibration.json").read_text())


def test_drum_profile_is_linear(drum_cg):
    out, cal = drum_cg
    r2 = cal["method"]["fit_r2"]
    assert len(r2) == 5
    assert min(r2) > 0.975
    # the fitted stretch spans at least a grain diameter of the layer
    for lo, hi in cal["method"]["fit_Z_range_d"]:
        assert hi - lo >= 1.0


def test_drum_gamma0_and_theta_dyn_within_the_literature(drum_cg):
    """Within the literature's bands (module doc), and the stored reference's own values:
    the session's drum-small is seed 1 and the command line's coarse-graining and
    calibration are the pipeline's (measured identical), so on the versions of the
    reference's exact entry Γ0·√(d/g) and θ_dyn are seed 1's stored ones to 1e-9
    (0.1705002 and 24.08222°); on other versions within the 99 % band of a new seed over
    the 6 stored seeds (runs.regression.check_figures: 0.140 ± 0.068, 24.65 ± 3.07°),
    the literature's 0.1-1 and 15-35° being 13 and 6.5 times wider."""
    import warnings

    from runs.regression import check_figures
    from test_regression import _reference

    out, cal = drum_cg
    g0 = cal["gamma0_dimensionless"]
    assert 0.1 <= g0["value"] <= 1.0
    assert g0["uncertainty"] is not None and 0 < g0["uncertainty"] < 0.5 * g0["value"]
    th = cal["theta_dyn"]
    assert 15.0 <= th["value"] <= 35.0
    ref = _reference()
    names = ("gamma0_dimensionless", "theta_dyn_deg")
    exact = dict(ref["exact"]["drum-small"])
    exact["figures"] = {k: exact["figures"][k] for k in names}
    mode, off, note = check_figures(dict(zip(names, (g0["value"], th["value"]))),
                                    {k: ref["scenes"]["drum-small"][k] for k in names}, exact)
    if mode == "band":
        warnings.warn(f"drum-small calibration: no exact comparison: {note}")
    assert not off, (mode, off)
    assert cal["mu_dyn"]["value"] == pytest.approx(math.tan(math.radians(th["value"])), rel=1e-9)
    assert cal["Gamma"]["value"] == pytest.approx(
        cal["gamma0"]["value"] * math.cos(math.radians(th["value"])) ** 2, rel=1e-9)
    assert cal["d"]["value"] == pytest.approx(0.002) and cal["g"]["value"] == pytest.approx(9.81)


def test_drum_fields_and_layer(drum_cg):
    xr = pytest.importorskip("xarray")
    out, cal = drum_cg
    with xr.open_dataset(out / "fields.h5", engine="h5netcdf") as ds:
        phi = ds["phi_mean"].values
        # a dense 2D packing of polydisperse disks: bulk φ between 0.75 and 0.88
        bulk = np.median(phi[phi > 0.5 * np.percentile(phi, 99)])
        assert 0.75 < bulk < 0.88
        R = ds["R_mean"].values
        assert np.nanmax(R) / 0.002 > 1.5          # a flowing layer of a few grains
        h = ds["h_mean"].values
        assert np.nanmin(h) > 0


@pytest.fixture(scope="module")
def drum_with_stresses(tmp_path_factory):
    """drum-small run again with its contact forces recorded (run.stresses = true)."""
    import dem

    from conftest import SCENES

    tmp = tmp_path_factory.mktemp("drum-stress")
    text = (SCENES / "drum-small.toml").read_text()
    assert "\n[run]\n" in text
    scene = tmp / "drum-small-stresses.toml"
    scene.write_text(text.replace("\n[run]\n", "\n[run]\nstresses = true\n"))
    dem.simulate(scene, tmp / "dem", progress=False)
    out = tmp / "cg"
    assert main(["coarse-grain", str(tmp / "dem" / "trajectory.h5"), "-o", str(out),
                 "--no-progress"]) == 0
    assert main(["calibrate", str(out)]) == 0
    return out, json.loads((out / "calibration.json").read_text())


def test_drum_stress_balance_and_friction(drum_with_stresses):
    """With the DEM's contact forces: ∂_β σ_zβ = ρ g in the dense pile, and σ_XZ/σ_ZZ ≈ μ_dyn.

    The balance holds grain by grain for the line-integral stress (up to the
    kernels' finite differences), so its median over the dense nodes must be 1
    within 2 %. The stress ratio at the interface is the paper's μ_dyn (eq.
    FrictionForce); it must agree with tan θ_dyn within three combined standard
    errors.
    """
    import coarse_grain

    out, cal = drum_with_stresses
    f = coarse_grain.read_fields(out)
    s = f.stress
    div_z = np.gradient(s["zz"], f.z, axis=0) + np.gradient(s["zx"], f.x, axis=1)
    div_x = np.gradient(s["xz"], f.z, axis=0) + np.gradient(s["xx"], f.x, axis=1)
    dense = f.phi_mean > 0.7
    rg = f.rho_mean[dense] * f.geometry["g"]
    assert np.median(div_z[dense] / rg) == pytest.approx(1.0, abs=0.02)
    assert abs(np.median(div_x[dense] / rg)) < 0.02
    mu, ms = cal["mu_dyn"], cal["mu_stress"]
    assert ms["value"] > 0
    assert abs(ms["value"] - mu["value"]) < 3 * math.hypot(ms["uncertainty"], mu["uncertainty"])


def test_locality_profile_meets_the_calibrations_stress_ratio(drum_with_stresses):
    """The locality measurement's μ at the interface (Z = 0) is the calibration's cross-check
    σ_XZ/σ_ZZ there (the same frame and positions, averaged in another order: within three
    combined errors), its ρ_g is the beads' mass per disk area, and the creeping bed's speed
    falls with depth."""
    import coarse_grain
    from coarse_grain.locality import Locality

    out, cal = drum_with_stresses
    f = coarse_grain.read_fields(out)
    loc = Locality().compute(f)
    r = loc.results
    k = int(np.argmin(np.abs(r["Z"])))
    assert abs(r["Z"][k]) < 1e-12
    mu, err = r["profiles"]["mu_avg"][k], r["profiles"]["mu_avg_err"][k]
    ms = cal["mu_stress"]
    assert abs(mu - ms["value"]) < 3 * math.hypot(err, ms["uncertainty"])
    # a bead's mass over its disk's area is (4/3)πr³ρ/(πr²) = (4/3)·r·ρ; over radii uniform in
    # [0.45, 0.55] d, <r³>/<r²> is d/2 within 0.3 %, and ρ/φ varies by up to 2 % where the
    # sizes segregate (coarse_grain.rheology): 3 %
    assert r["rho_g"] == pytest.approx(4.0 / 3.0 * 0.001 * 7800.0, rel=0.03)
    s = r["profiles"]["speed_avg"]
    bed = (r["Z"] < -0.5 * f.geometry["d"]) & np.isfinite(s)
    assert np.all(np.diff(s[bed]) > -3 * r["profiles"]["speed_avg_err"][bed][1:])
