"""``avalanche continuum``: files, units, refusal to overwrite, one-line errors (exit 2)."""
import json

import numpy as np
import pytest
import xarray as xr

import continuum
from runs.cli import main


def test_command_writes_netcdf_and_figure(tmp_path, capsys):
    out = tmp_path / "av"
    assert main(["continuum", "avalanche", "-o", str(out), "--cells", "60", "--quiet",
                 "--small-slope"]) == 0
    ds = xr.open_dataset(out / "solution.h5", engine="h5netcdf")
    assert set(ds.dims) == {"t", "x"}
    for v in ("h", "R", "theta", "h_exact", "R_exact", "t", "x"):
        assert "unit" in ds[v].attrs
    assert ds["theta"].attrs["unit"] == "rad" and ds["t"].attrs["unit"] == "s"
    assert ds["R"].shape == (6, 60) and float(ds["R"].min()) >= 0
    assert json.loads(ds.attrs["parameters"])["Gamma"]["unit"] == "1/s"
    assert (out / "solution.png").stat().st_size > 1000
    ds.close()
    # refuses to overwrite without --force, then overwrites with it
    assert main(["continuum", "avalanche", "-o", str(out), "--quiet"]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["continuum", "avalanche", "-o", str(out), "--quiet", "--force"]) == 0


@pytest.mark.parametrize("argv,needle", [
    (["continuum", "nope"], "unknown case"),
    (["continuum", "drum", "--cfl", "1.5"], "(0, 1]"),
    (["continuum", "drum", "--cfl", "0.9", "--scheme", "muscl-vanleer"], "stable limit"),
    (["continuum", "drum", "--cells", "-4"], "cells"),
    (["continuum", "drum", "--calibration", "/no/such/calibration.json"], "no such calibration file"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, needle):
    assert main(argv + ["-o", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_calibration_file(tmp_path):
    cal = {"gamma0": {"value": 40.0, "uncertainty": 2.0, "unit": "1/s"},
           "gamma0_dimensionless": {"value": 0.57, "uncertainty": 0.03, "unit": "1"},
           "theta_dyn": {"value": 24.0, "uncertainty": 0.5, "unit": "deg"},
           "mu_dyn": {"value": 0.445, "uncertainty": 0.01, "unit": "1"},
           "Gamma": {"value": 33.4, "uncertainty": 2.0, "unit": "1/s"},
           "v_up": {"value": 0.29, "uncertainty": 0.02, "unit": "m/s"},
           "theta_n": {"value": 24.0, "uncertainty": 0.5, "unit": "deg"},
           "method": {"fit": "linear"}}
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(cal))
    P = continuum.load_calibration(path)
    assert P.gamma0 == 40.0 and P.Gamma == 33.4 and P.v_up == 0.29
    assert P.theta_n == pytest.approx(np.radians(24.0)) and P.d == 0.002
    assert main(["continuum", "heap", "--calibration", str(path), "-o", str(tmp_path / "o"),
                 "--cells", "40", "--quiet"]) == 0
    bad = dict(cal)
    del bad["gamma0"], bad["gamma0_dimensionless"]
    path.write_text(json.dumps(bad))
    with pytest.raises(continuum.ContinuumError, match="gamma0"):
        continuum.load_calibration(path)
    path.write_text("{not json")
    with pytest.raises(continuum.ContinuumError, match="JSON"):
        continuum.load_calibration(path)


def test_python_api_result():
    r = continuum.solve("closed-heap", model="bcre_saturated", n_cells=50, small_slope=True)
    assert r.R.shape == (6, 50) and r.h_exact is not None
    assert r.l1_error("R") < 1e-5 and abs(r.mass_error) < 1e-15
    with pytest.raises(continuum.ContinuumError):
        continuum.solve("drum", model="nope")
    with pytest.raises(continuum.ContinuumError):
        continuum.solve("drum", n_cells=-3)
