"""``avalanche coarse-grain`` / ``avalanche calibrate``: files, formats and bad inputs."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

import cg_synthetic as S
from runs.cli import main

KEYS = ("gamma0", "gamma0_dimensionless", "theta_dyn", "mu_dyn", "Gamma", "v_up", "theta_n",
        "d", "g")


@pytest.fixture(scope="module")
def shear(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    info = S.shear_layer(d / "trajectory.h5", n_frames=4, n_x=40, n_flow=10)
    return d, info


def run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_coarse_grain_then_calibrate(shear, capsys):
    d, info = shear
    out = d / "cg"
    rc, o, e = run(["coarse-grain", str(d / "trajectory.h5"), "-o", str(out), "--blocks", "2",
                    "--no-progress"], capsys)
    assert rc == 0, e
    for name in ("fields.h5", "fields.png"):
        assert (out / name).stat().st_size > 0
    rc, o, e = run(["calibrate", str(out)], capsys)
    assert rc == 0, e
    assert "gamma0" in o
    for name in ("calibration.json", "profile.png", "h_R.png"):
        assert (out / name).stat().st_size > 0
    cal = json.loads((out / "calibration.json").read_text())
    for k in KEYS:
        assert set(cal[k]) == {"value", "uncertainty", "unit"}, k
    assert cal["gamma0"]["unit"] == "s-1" and cal["theta_dyn"]["unit"] == "deg"
    assert cal["gamma0"]["value"] == pytest.approx(info["gamma0"], rel=0.01)
    m = cal["method"]
    for k in ("kernel", "kernel_width_d", "grid_spacing_d", "interface_definition",
              "time_window_s", "fit_Z_range_m", "fit_r2", "n_frames"):
        assert k in m, k
    assert m["kernel"] == "gaussian" and m["n_frames"] == 4
    # no leftover temporary files from the atomic writes
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_fields_file_opens_with_xarray(shear, capsys):
    xr = pytest.importorskip("xarray")
    d, _ = shear
    out = d / "cg-xr"
    assert run(["coarse-grain", str(d / "trajectory.h5"), "-o", str(out), "--kernel", "lucy",
                "--width", "1.5", "--spacing", "0.5", "--blocks", "1", "--no-progress"],
               capsys)[0] == 0
    with xr.open_dataset(out / "fields.h5", engine="h5netcdf") as ds:
        assert ds["phi"].dims == ("t", "z", "x")
        assert ds["phi_mean"].dims == ("z", "x")
        assert ds["z_s"].dims == ("t", "x")
        for v in ("t", "x", "z", "phi", "u_rel_x_mean", "h", "R"):
            assert ds[v].attrs["units"] == ds[v].attrs["unit"]
        assert ds["x"].attrs["units"] == "m" and ds["t"].attrs["units"] == "s"
        assert ds.sizes["t"] == 4
        assert float(ds["phi_mean"].max()) == pytest.approx(np.pi / 4 / (np.sqrt(3) / 2), rel=0.02)
        meta = json.loads(ds.attrs["method"])
        assert meta["kernel"] == "lucy" and meta["kernel_width_d"] == 1.5


def test_refuses_to_overwrite_without_force(shear, capsys):
    d, _ = shear
    out = d / "cg-force"
    args = ["coarse-grain", str(d / "trajectory.h5"), "-o", str(out), "--blocks", "1",
            "--no-progress"]
    assert run(args, capsys)[0] == 0
    before = (out / "fields.h5").stat().st_mtime_ns
    rc, o, e = run(args, capsys)
    assert rc == 2 and "exists" in e and "--force" in e and len(e.strip().splitlines()) == 1
    assert (out / "fields.h5").stat().st_mtime_ns == before
    assert run(args + ["--force"], capsys)[0] == 0
    assert run(["calibrate", str(out)], capsys)[0] == 0
    rc, o, e = run(["calibrate", str(out)], capsys)
    assert rc == 2 and "calibration.json exists" in e
    assert run(["calibrate", str(out), "--force"], capsys)[0] == 0


def one_line_error(argv, capsys, *words):
    rc, o, e = run(argv, capsys)
    assert rc == 2, (o, e)
    lines = e.strip().splitlines()
    assert len(lines) == 1, e
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_bad_inputs_are_one_line_errors(shear, tmp_path, capsys):
    d, _ = shear
    traj = str(d / "trajectory.h5")
    out = str(tmp_path / "o")
    # a file that is not H5MD: plain text, then an HDF5 file without /h5md
    txt = tmp_path / "notes.h5"
    txt.write_text("not a trajectory\n")
    one_line_error(["coarse-grain", str(txt), "-o", out], capsys, "not a readable HDF5")
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["x"] = np.arange(3)
    one_line_error(["coarse-grain", str(plain), "-o", out], capsys, "not an H5MD")
    # a truncated file
    trunc = S.truncate(d / "trajectory.h5", tmp_path / "trunc.h5", 0.4)
    one_line_error(["coarse-grain", str(trunc), "-o", out], capsys, "trunc.h5")
    # a missing file
    one_line_error(["coarse-grain", str(tmp_path / "nope.h5"), "-o", out], capsys, "nope.h5")
    # a window outside the recorded times
    one_line_error(["coarse-grain", traj, "-o", out, "--window", "10", "20"], capsys,
                   "window", "recorded times")
    # a bad grid: refused by argparse (usage, then one error line), before any work
    for opt, value in (("--spacing", "0"), ("--width", "-1")):
        with pytest.raises(SystemExit) as exc:
            run(["coarse-grain", traj, "-o", out, opt, value], capsys)
        assert exc.value.code == 2
        assert f"argument {opt}: must be a finite number > 0" in capsys.readouterr().err
    # calibrate: not a directory, a directory without fields.h5
    one_line_error(["calibrate", str(tmp_path / "none")], capsys, "not a directory")
    empty = tmp_path / "empty"
    empty.mkdir()
    one_line_error(["calibrate", str(empty)], capsys, "no fields.h5")
    # a fields.h5 that is not one
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "fields.h5").write_text("garbage")
    one_line_error(["calibrate", str(bad)], capsys, "fields")


def test_empty_flowing_layer_is_a_one_line_error(tmp_path, capsys):
    S.shear_layer(tmp_path / "static.h5", gamma0=0.0, n_frames=2, n_x=30)
    out = tmp_path / "cg"
    assert run(["coarse-grain", str(tmp_path / "static.h5"), "-o", str(out), "--blocks", "1",
                "--no-progress"], capsys)[0] == 0
    one_line_error(["calibrate", str(out)], capsys, "empty flowing layer")
    assert not (out / "calibration.json").exists()


def test_bad_kernel_name_is_rejected(shear, tmp_path, capsys):
    d, _ = shear
    with pytest.raises(SystemExit) as exc:      # argparse choices
        main(["coarse-grain", str(d / "trajectory.h5"), "-o", str(tmp_path), "--kernel", "box"])
    assert exc.value.code == 2
    import coarse_grain
    from coarse_grain.errors import CoarseGrainError
    with pytest.raises(CoarseGrainError, match="unknown kernel"):
        coarse_grain.coarse_grain_trajectory(d / "trajectory.h5", tmp_path / "k", kernel="box")
