"""The whole chain on drum-small: its files, their numbers, the stage cache, and the report page."""
from __future__ import annotations

import json
import math
import shutil
import struct

import numpy as np
import pytest

from coarse_grain import read_fields
from continuum.io import read_solution
from dem.h5md import TrajectoryReader
from runs.cli import main
from runs.kinds import drum_chord_half_length
from runs.pipeline import run_pipeline
from runs.regression import K_SIGMA, figures_of

from conftest import SCENES
from test_regression import _reference

pytestmark = pytest.mark.slow


def test_chord_of_a_half_filled_drum_is_its_diameter():
    assert math.isclose(drum_chord_half_length(1.0, 0.5), 1.0, rel_tol=1e-9)
    # a quarter-filled drum: segment of area π/4 below the chord
    L = drum_chord_half_length(1.0, 0.25)
    phi = 2 * math.asin(L)
    assert math.isclose(0.5 * (phi - math.sin(phi)), math.pi / 4, rel_tol=1e-6)


@pytest.fixture(scope="module")
def drum_small_run(tmp_path_factory, shared_run):
    """The chain on drum-small in a directory of its own (the tests here write into it),
    from the session's shared simulation: its ``dem/`` copied in is current, so the
    simulation is skipped and every later stage runs."""
    out = tmp_path_factory.mktemp("run") / "drum-small"
    shutil.copytree(shared_run("drum-small").out / "dem", out / "dem")
    first = run_pipeline(SCENES / "drum-small.toml", out, progress=False)
    return out, first


def _png_size(path):
    """(width, height) of a PNG file whose signature and header chunk are valid."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", path
    return struct.unpack(">II", head[16:24])


def test_chain_end_to_end(drum_small_run):
    out, first = drum_small_run
    assert list(first.ran) == ["simulate", "coarse-grain", "calibrate", "continuum", "compare"]
    # the copied simulation is recognised as current; everything after it ran
    assert first.ran == {"simulate": False, "coarse-grain": True, "calibrate": True,
                         "continuum": True, "compare": True}
    cmp_ = json.loads((out / "report" / "comparison.json").read_text())
    assert cmp_["case"] == "drum"
    # the region and the times are stated with the error figures
    assert cmp_["region"]["X_max"] > 0 and cmp_["times"]["dem_window"][1] > 0
    assert "Γ0·√(d/g)" in first.table


def test_drum_keeps_every_grain_inside(drum_small_run):
    """A closed drum: every frame holds the grains of the fill, all inside the wall."""
    out, _ = drum_small_run
    summary = json.loads((out / "dem" / "summary.json").read_text())
    with TrajectoryReader(out / "dem" / "trajectory.h5") as tr:
        geo = tr.geometry
        _, count = tr.observable("grain_count")
        pos = tr.read("position")
        radius = tr.frame(0).radius
    assert tr.n_frames == summary["frames"] > 10 and len(pos) == tr.n_frames
    assert np.all(count == summary["n_grains"]) and pos.shape[1] == summary["n_grains"]
    assert summary["removed"] == 0 and summary["inserted"] == summary["n_grains"]
    reach = np.hypot(pos[..., 0] - geo["center_x"], pos[..., 1] - geo["center_y"]) + radius
    # the wall's beads (1 d) have their inner edge on the circle and grains nest
    # between them, up to 0.13 d beyond it (measured); one through the wall is >= 1 d out
    assert np.all(np.isfinite(pos)) and reach.max() <= geo["radius"] + 0.5 * geo["d"]


def test_regression_figures_within_the_seed_scatter(drum_small_run):
    """drum-small's figures within K_SIGMA (4.36) seed standard deviations of the stored
    means (tests/regression/reference.json, six seeds; see runs/regression.py)."""
    out, _ = drum_small_run
    ref = _reference()["scenes"]["drum-small"]
    got = figures_of(out, "drum-small")
    off = {name: (got[name], e["mean"], e["tolerance"]) for name, e in ref.items()
           if got[name] is None or abs(got[name] - e["mean"]) > e["tolerance"]}
    assert not off, f"outside {K_SIGMA:g}σ of the seed scatter: (value, mean, tolerance) {off}"


def test_comparison_numbers_come_from_the_files_of_the_run(drum_small_run):
    """comparison.json restates the calibration, the solution and the fields it read.

    The tolerances are rounding only (the same arithmetic on the same numbers):
    a wrong file, frame, angle or region moves them by far more.
    """
    out, _ = drum_small_run
    cmp_ = json.loads((out / "report" / "comparison.json").read_text())
    cal = json.loads((out / "cg" / "calibration.json").read_text())
    assert cmp_["calibration"] == str(out / "cg" / "calibration.json")
    for key in ("gamma0", "theta_dyn"):
        assert cmp_[key]["value"] == cal[key]["value"], key
    theta_dyn = math.radians(cal["theta_dyn"]["value"])
    sol = read_solution(out / "continuum" / "solution.h5")
    fields = read_fields(out / "cg")
    d = fields.geometry["d"]
    rmax = cmp_["R_perp_max"]
    # the model's 𝓡 = R·cos θ_dyn of the last (steady) frame of solution.h5
    assert rmax["model"] == pytest.approx(np.max(sol["R"][-1]) * math.cos(theta_dyn), rel=1e-12)
    assert rmax["model_d"] == pytest.approx(rmax["model"] / d, rel=1e-12)
    assert cmp_["times"]["model"] == pytest.approx(sol["t"][-1], rel=1e-12)
    # the DEM's: the time-averaged 𝓡 of fields.h5 within the region |X| <= X_max
    X = (fields.x - fields.geometry["center_x"]) / math.cos(theta_dyn)
    inside = np.abs(X) <= cmp_["region"]["X_max"]
    assert rmax["dem"] == pytest.approx(np.nanmax(fields.layer["R_perp_mean"][inside]),
                                        rel=1e-12)
    assert rmax["dem_d"] == pytest.approx(rmax["dem"] / d, rel=1e-12)
    assert cmp_["times"]["dem_window"] == pytest.approx([fields.t[0], fields.t[-1]], rel=1e-12)


def test_fields_file_is_compressed_per_frame_and_opens_in_xarray(drum_small_run):
    import h5py
    import xarray as xr

    out, _ = drum_small_run
    path = out / "cg" / "fields.h5"
    fields = read_fields(path)
    with h5py.File(path, "r") as f:
        for name in ("phi", "u_rel_x", "u_rel_z"):
            v = f[name]
            assert v.chunks == (1, *v.shape[1:]) and v.compression == "gzip", name
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        np.testing.assert_array_equal(ds["phi"].values, fields.phi)
        np.testing.assert_array_equal(ds["R_perp_mean"].values, fields.layer["R_perp_mean"])
        assert ds["u_rel_x"].attrs["units"] == "m s-1"


#: figure -> (width, height) in pixels, figsize x 120 dpi (runs/compare/,
#: continuum/plot.py, coarse_grain/figures.py), and whether it is cut to a tight
#: bounding box (coarse_grain/figures.py), which trims its margins only: on drum-small
#: to 86-98 % of the nominal size (measured), so 75-100 % bounds it
FIGURES = {"report/comparison.png": ((768, 744), False),
           "continuum/solution.png": ((840, 780), False),
           "cg/fields.png": ((1320, 540), True), "cg/profile.png": ((720, 600), True),
           "cg/h_R.png": ((840, 480), True)}


def test_figures_are_whole_pngs_of_their_size(drum_small_run):
    import matplotlib.image

    out, _ = drum_small_run
    for rel, (nominal, tight) in FIGURES.items():
        size = _png_size(out / rel)
        if tight:
            assert all(0.75 * n <= s <= n for s, n in zip(size, nominal)), (rel, size)
        else:
            assert size == nominal, rel
        img = matplotlib.image.imread(out / rel)     # decodes every row: not cut short
        assert img.shape[:2] == size[::-1], rel


def test_second_run_skips_every_stage(drum_small_run):
    out, _ = drum_small_run
    again = run_pipeline(SCENES / "drum-small.toml", out, progress=False)
    assert not any(again.ran.values()), again.ran


def test_other_calibration_reruns_only_what_depends_on_it(drum_small_run, tmp_path):
    out, _ = drum_small_run
    cal = json.loads((out / "cg" / "calibration.json").read_text())
    # twice the relaxation rate: Γ0 and what is derived from it (Γ = Γ0·cos²θ_dyn,
    # v_up = g/Γ), so the file stays self-consistent
    for key, factor in (("gamma0", 2), ("gamma0_dimensionless", 2), ("Gamma", 2),
                        ("v_up", 0.5)):
        cal[key]["value"] *= factor
    other = tmp_path / "calibration.json"
    other.write_text(json.dumps(cal))
    res = run_pipeline(SCENES / "drum-small.toml", out, calibration=other, progress=False)
    assert res.ran == {"simulate": False, "coarse-grain": False, "calibrate": True,
                       "continuum": True, "compare": True}
    assert res.comparison["calibration"] == str(other)
    # back to the run's own calibration: the continuum stage runs again
    res = run_pipeline(SCENES / "drum-small.toml", out, progress=False)
    assert res.ran["continuum"] and not res.ran["simulate"]


def test_report_page_embeds_the_figures(drum_small_run, capsys):
    out, _ = drum_small_run
    page = out / "report.html"
    assert main(["report", str(out), "--force"]) == 0
    text = page.read_text()
    assert text.count("data:image/png;base64,") >= 3
    assert "gamma0_dimensionless" in text and "R_perp.l1_relative" in text
    assert main(["report", str(out)]) == 2  # never overwritten without --force


def test_missing_calibration_file_is_one_line(tmp_path, capsys):
    code = main(["run", "drum-small", "-o", str(tmp_path / "o"),
                 "--calibration", str(tmp_path / "nope.json")])
    assert code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_the_compared_model_profile_is_steady(drum_small_run):
    """The drum is compared at the model's steady state: continuing the stored solution
    for one more window of the criterion moves it by less than the stated tolerance."""
    import continuum
    from continuum.solver import Solver

    out, _ = drum_small_run
    cmp_ = json.loads((out / "report" / "comparison.json").read_text())
    st = cmp_["model_steady"]
    assert st["residual"] < st["tol"] and st["t"] == cmp_["times"]["model"]
    sol = read_solution(out / "continuum" / "solution.h5")
    info = json.loads(sol["attrs"]["info"])
    case = continuum.build_case("drum", out / "cg" / "calibration.json",
                                n_cells=len(sol["x"]), L=info["L"], omega=info["omega"])
    solver = Solver(case.model, case.params, case.boundary, source=case.source)
    end = continuum.State(case.grid, sol["h"][-1], sol["R"][-1], float(sol["t"][-1]))
    state, worst = end, 0.0
    for k in range(1, 26):
        state = solver.advance(state, end.t + st["window"] * k / 25)
        move = np.sum(np.abs(state.R - end.R)) + np.sum(np.abs(state.h - end.h))
        worst = max(worst, move / np.sum(end.R))
    assert worst < st["tol"]
