"""The defects of the new-user audit of 2026-12-22 (audits/new-user-2026-12-22.md): one test per
audit id, named by it. Each reproduces the audit's row on a small input (a trajectory written
in code, a hand-made dump) and checks what should happen: one line naming the input, exit 2,
no output left behind."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, edited_scene

D = 0.002          # the bundled scenes' grain diameter (m)


def _main(argv, capsys):
    """``avalanche ARGV``: (exit status, stdout, stderr)."""
    from runs.cli import main

    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def small_trajectory(path, *, n=6, frames=3, fields=("position", "velocity", "angular_velocity"),
                     parameters=True, position=None):
    """A trajectory of ``n`` grains and ``frames`` frames written in code (a drum's geometry)."""
    from dem.h5md import TrajectoryWriter

    rng = np.random.default_rng(0)
    radius = np.full(n, 0.5 * D)
    geometry = dict(kind="drum", g=9.81, d=D, density=2500.0, flow_direction=-1, center_x=0.0,
                    center_y=0.0, radius=12 * D, omega=1.0)
    params = dict(kind="drum", geometry=geometry) if parameters else None
    with TrajectoryWriter(path, radius, 0.5 * radius**2, fields=fields, parameters=params) as w:
        for i in range(frames):
            pos = rng.uniform(-5 * D, 5 * D, (n, 2)) if position is None else position
            data = dict(position=pos, velocity=rng.normal(0, 0.01, (n, 2)),
                        angular_velocity=rng.normal(0, 1, n))
            w.write_frame(i * 10, 0.1 * i, **{k: v for k, v in data.items() if k in fields})
    return path


# --- S5: an atomic writer never renames over a device node or a FIFO ------------------------------

def test_S5_export_force_never_replaces_a_fifo_or_a_device(tmp_path, capsys):
    from dem.atomic import write_atomic, write_json_atomic
    from runs.stages import publish

    traj = small_trajectory(tmp_path / "t.h5")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    rc, _, err = _main(["export", traj, "-o", fifo, "--force"], capsys)
    assert rc == 2 and _one_line(err).endswith(f"{fifo}: not a regular file (never replaced)")
    assert fifo.is_fifo()
    # every writer of the suite goes through the same check, not only the command line's
    for write in (lambda: write_atomic(fifo, lambda fh: fh.write("x")),
                  lambda: write_json_atomic(fifo, {"a": 1})):
        with pytest.raises(OSError, match="not a regular file"):
            write()
        assert fifo.is_fifo()
    tmp = tmp_path / "tmpfile"
    tmp.write_text("x")
    with pytest.raises(OSError, match="not a regular file"):
        publish(tmp, fifo)
    assert fifo.is_fifo()
    # a symbolic link to a device is judged by what it points to
    link = tmp_path / "null"
    link.symlink_to("/dev/null")
    rc, _, err = _main(["export", traj, "-o", link, "--force"], capsys)
    assert rc == 2 and "not a regular file" in err and link.is_symlink()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


# --- S3: scene.name names out/NAME: only a file-name-safe label -----------------------------------

@pytest.mark.parametrize("name", ["../hx", "../../etc/x", "/tmp/abs", ".hidden", "a b/c", "x" * 300])
def test_S3_scene_name_that_leads_outside_out_is_refused(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    scene = edited_scene("drum-small", {"[scene]\n": f"[scene]\nname = {name!r}\n"},
                         tmp_path / "sc.toml")
    for argv in (["run", scene], ["simulate", scene, "-o", "o"]):
        rc, _, err = _main(argv, capsys)
        line = _one_line(err)
        assert rc == 2 and "sc.toml: scene.name = " in line, line
        assert "allowed: letters, digits and _ . + -" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sc.toml"]


def test_S3_a_scene_file_stem_that_is_not_a_name_is_not_used():
    from dem.scene import parse_scene

    assert parse_scene('[scene]\nkind = "drum"\n', "....toml").name == "drum"
    assert parse_scene('[scene]\nkind = "drum"\n', "d/ok-1.toml").name == "ok-1"


# --- T3: run.fields with a field twice is refused when the scene is read -------------------------

def test_T3_run_fields_duplicates_refused_at_load(tmp_path, capsys):
    scene = edited_scene("drum-small", {"[run]\n": '[run]\nfields = ["position", "position", '
                                                   '"velocity"]\n'}, tmp_path / "sc.toml")
    rc, _, err = _main(["simulate", scene, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and _one_line(err).endswith("sc.toml: run.fields lists 'position' twice; "
                                               "allowed: each of position, velocity, "
                                               "angular_velocity at most once")
    assert not (tmp_path / "o").exists()


# --- the LAMMPS dump import: S1, S2, T1, T2, M3 ----------------------------------------------------

def dump_text(n=4, steps=(0, 100, 200), edit=None):
    """A LAMMPS text dump of ``n`` grains inside drum-small (grain units), one snapshot per step;
    ``edit(k, step, rows)`` may change a snapshot's rows (lists of strings) or its header."""
    out = []
    for k, step in enumerate(steps):
        rows = [[str(i + 1), "0.5", f"{-3.0 + 1.5 * i}", "-5.0", "0.1", "0.0", "0.2"]
                for i in range(n)]
        head = {"atoms": str(n), "time": None}
        if edit:
            edit(k, step, rows, head)
        out += ["ITEM: TIMESTEP", str(step)]
        if head["time"] is not None:
            out += ["ITEM: TIME", head["time"]]
        out += ["ITEM: NUMBER OF ATOMS", head["atoms"], "ITEM: BOX BOUNDS ff ff pp",
                "-12 12", "-12 12", "-0.5 0.5", "ITEM: ATOMS id radius x y vx vy omegaz"]
        out += [" ".join(r) for r in rows]
    return "\n".join(out) + "\n"


def _import(tmp_path, capsys, text, name="d.dump"):
    dump = tmp_path / name
    if isinstance(text, bytes):
        dump.write_bytes(text)
    else:
        dump.write_text(text)
    out = tmp_path / "o"
    rc, stdout, err = _main(["import", dump, "--scene", "drum-small", "-o", out], capsys)
    return rc, (_one_line(err) if rc else stdout), out


def test_S1_a_valid_dump_imports(tmp_path, capsys):
    from dem.h5md import TrajectoryReader

    rc, line, out = _import(tmp_path, capsys, dump_text())
    assert rc == 0 and "3 frames from" in line
    with TrajectoryReader(out / "trajectory.h5") as tr:
        assert len(tr) == 3 and tr.parameters["summary"]["completed"]
    assert sorted(p.name for p in out.iterdir()) == ["trajectory.h5"]


def _set(row_col, value, snapshot=1):
    def edit(k, step, rows, head):
        if k == snapshot:
            r, c = row_col
            rows[r][c] = value
    return edit


@pytest.mark.parametrize("where, value, expect", [
    ((1, 2), "nan", "x = nan is not finite"),
    ((1, 4), "NaN", "vx = NaN is not finite"),
    ((1, 6), "inf", "omegaz = inf is not finite"),
    ((2, 1), "-0.5", "radius = -0.5 must be > 0"),
    ((2, 1), "0", "radius = 0 must be > 0"),
    ((2, 1), "50", "atom id 3 (radius 50 d) reaches"),
    ((3, 2), "1e6", "atom id 4 (radius 0.5 d) reaches 1e+06 d from the drum's centre, outside its "
                    "wall at 12 d"),
])
def test_S1_bad_values_are_refused_with_line_and_step(tmp_path, capsys, where, value, expect):
    rc, line, out = _import(tmp_path, capsys, dump_text(edit=_set(where, value)))
    # snapshot 1 starts at line 10 of the 2nd block (each block: 9 header lines + 4 rows)
    assert rc == 2 and f"d.dump:{13 + 10 + where[0]}: step 100: " in line and expect in line, line
    assert not out.exists()


@pytest.mark.parametrize("steps, times, expect", [
    ((300, 200, 100), None, "step 200: time"),
    ((0, 100, 100), None, "step 100: time"),
    ((0, 0, 0), None, "step 0: time"),
    ((0, 100, 200), ("2.8", "2.9", "2.7"), "step 200: time"),
])
def test_S1_times_must_increase(tmp_path, capsys, steps, times, expect):
    def edit(k, step, rows, head):
        if times:
            head["time"] = times[k]
    rc, line, out = _import(tmp_path, capsys, dump_text(steps=steps, edit=edit))
    assert rc == 2 and expect in line and "allowed: snapshots in increasing time, each once" in line
    assert not out.exists()


def test_S2_a_failed_import_leaves_no_trajectory(tmp_path, capsys):
    from dem.h5md import TrajectoryReader

    def late(k, step, rows, head):
        if k == 20:
            head["atoms"] = "many"
    text = dump_text(steps=range(0, 2500, 100), edit=late)
    rc, line, out = _import(tmp_path, capsys, text)
    assert rc == 2 and "NUMBER OF ATOMS must be an integer, got 'many'" in line
    assert not out.exists()
    # --force over a good trajectory: a refused dump leaves the old one as it was
    rc, _, out = _import(tmp_path, capsys, dump_text())
    assert rc == 0
    dump = tmp_path / "bad.dump"
    dump.write_text(dump_text(edit=lambda k, s, rows, h: rows.pop() if k == 1 else None))
    rc, _, err = _main(["import", dump, "--scene", "drum-small", "-o", out, "--force"], capsys)
    assert rc == 2
    with TrajectoryReader(out / "trajectory.h5") as tr:
        assert len(tr) == 3 and tr.parameters["summary"]["completed"]
    assert sorted(p.name for p in out.iterdir()) == ["trajectory.h5"]


def test_T1_binary_files_are_not_text_dumps(tmp_path, capsys):
    traj = small_trajectory(tmp_path / "t.h5")
    for text in (traj.read_bytes(), b"ITEM: TIMESTEP\n0\n\x00\x01\x02",
                 dump_text().encode() + b"\xff\xfe" * 5000):
        rc, line, out = _import(tmp_path, capsys, text)
        assert rc == 2 and line.endswith("d.dump: not a LAMMPS text dump (binary data)"), line
        assert not out.exists()


@pytest.mark.parametrize("n", ["0", "-3"])
def test_T2_number_of_atoms_below_one(tmp_path, capsys, n):
    def edit(k, step, rows, head):
        head["atoms"] = n
        rows.clear()
    rc, line, out = _import(tmp_path, capsys, dump_text(edit=edit))
    assert rc == 2 and line.endswith(f"d.dump:4: NUMBER OF ATOMS must be >= 1, got {n}"), line
    assert not out.exists()


def test_M3_truncated_snapshots_and_non_integer_ids(tmp_path, capsys):
    text = dump_text()
    rc, line, _ = _import(tmp_path, capsys, text.rsplit("\n", 3)[0] + "\n")   # 2 rows cut
    assert rc == 2 and line.endswith("the dump ends in the middle of a snapshot (step 200: 4 "
                                     "atoms announced, 2 rows)"), line
    rc, line, _ = _import(tmp_path, capsys, dump_text(edit=lambda k, s, rows, h: rows.pop()
                                                       if k == 0 else h.update(atoms="4")))
    assert rc == 2 and "step 0: 4 atoms announced, 3 rows before 'ITEM: TIMESTEP'" in line, line
    rc, line, out = _import(tmp_path, capsys, dump_text(edit=_set((1, 0), "1.5", 0)))
    assert rc == 2 and line.endswith("d.dump:11: step 0: id = 1.5 is not an integer"), line
    rc, line, out = _import(tmp_path, capsys, dump_text(edit=_set((1, 0), "1", 0)))
    assert rc == 2 and line.endswith("d.dump:11: step 0: atom id 1 appears twice"), line
    assert not out.exists()


def test_S1_a_grain_keeps_its_radius(tmp_path, capsys):
    rc, line, out = _import(tmp_path, capsys, dump_text(edit=_set((2, 1), "0.45", 2)))
    assert rc == 2 and "step 200: atom id 3 has radius 0.45 d, 0.5 d in the first snapshot" in line
    assert not out.exists()


# --- S7: a trajectory without /parameters is refused, not guessed --------------------------------

def test_S7_trajectory_without_parameters_is_refused(tmp_path, capsys):
    traj = small_trajectory(tmp_path / "t.h5", parameters=False)
    rc, _, err = _main(["coarse-grain", traj, "-o", tmp_path / "cg"], capsys)
    line = _one_line(err)
    assert rc == 2 and line.endswith(f"{traj}: no /parameters/geometry: d, g and the container "
                                     "(a drum's centre and ω) are unknown; write the trajectory "
                                     "with its parameters (avalanche import makes them from a "
                                     "scene)")
    assert not (tmp_path / "cg").exists()
    import h5py

    with h5py.File(traj, "a") as f:
        geo = f["parameters"].require_group("geometry")
        geo.attrs.update(dict(kind="drum", d=D, g=9.81))
    rc, _, err = _main(["coarse-grain", traj, "-o", tmp_path / "cg"], capsys)
    assert rc == 2 and "geometry has no center_x, center_y, omega: the drum" in _one_line(err)


# --- T12: a file or folder named `cal` in the working directory breaks no figure -----------------

T12_SCRIPT = r"""
import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt

# a figure made before the suite's figure module is imported, saved through it
fig, ax = plt.subplots()
ax.set_ylabel(r"$\mathcal{R}$ / d")
from runs.figures import save_figure_atomic
save_figure_atomic(fig, "early.png")

# the comparison's drum figure, the signatures' figure: as the commands draw them
from runs.compare.drum import _drum_figure
X = np.linspace(-10, 10, 21) * 0.002
_drum_figure(X, X * 0 + 0.01, (X * 0 + 0.009, X * 0 + 0.011), X * 0 + 0.4, X * 0 + 0.4,
             X, X * 0 + 0.01, X * 0 + 0.4, 0.01, 0.002, "drum.png")
from runs.validate.signatures import figure
res = dict(dem=dict(points=[dict(x=1.0, mean=2.0, sd=0.1), dict(x=2.0, mean=3.0, sd=None)],
                    seeds=[1], exponent=None, exponent_uncertainty=None),
           bands={}, models={}, x="froude", label=r"largest $\mathcal{R}$ / d", title="t")
figure(res, "signature.png")
print("ok")
"""


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_T12_a_cal_in_the_cwd_breaks_no_figure(tmp_path, kind):
    (tmp_path / "cal").mkdir() if kind == "folder" else (tmp_path / "cal").write_text("x")
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-c", T12_SCRIPT], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]
    for name in ("early.png", "drum.png", "signature.png"):
        assert (tmp_path / name).stat().st_size > 1000


# --- T4, S4, M9: a trajectory with only positions recorded ----------------------------------------

def test_M9_run_refuses_a_scene_without_velocities_before_simulating(tmp_path, capsys):
    scene = edited_scene("drum-small", {"[run]\n": '[run]\nfields = ["position"]\n'},
                         tmp_path / "novel.toml")
    rc, _, err = _main(["run", scene, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and _one_line(err).endswith(
        "novel.toml: run.fields = ['position']: avalanche run needs run.fields to include "
        "'velocity' (the coarse-graining reads it); add it, or use avalanche simulate")
    assert not (tmp_path / "o").exists()


# --- T8: an incline through avalanche run ----------------------------------------------------------

def test_T8_run_of_an_incline_with_a_calibration_is_one_line(tmp_path, capsys):
    """An incline now goes through avalanche run (simulate, then its flow's measurement:
    tests/test_incline.py); what it cannot take is refused in one line before any run."""
    cal = tmp_path / "calibration.json"
    cal.write_text("{}")
    rc, _, err = _main(["run", "incline-small", "-o", tmp_path / "o", "--calibration", cal],
                       capsys)
    assert rc == 2 and _one_line(err).endswith(
        "incline-small.toml: an incline is measured, not predicted: --calibration is not used")
    assert not (tmp_path / "o").exists()


# --- T6, S10: --scheduler without Dask; a single run ignoring --scheduler --------------------------

@pytest.mark.parametrize("argv", [["validate", "--quick"], ["sweep", "S.toml"],
                                  ["rheology", "--quick"], ["run", "drum-small", "--replicas", "2"]])
def test_T6_scheduler_without_dask_is_one_line_with_the_hint(tmp_path, capsys, monkeypatch, argv):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name.split(".")[0] in ("dask", "distributed")
                        else real(name, *a))
    with pytest.raises(SystemExit) as info:
        _main(argv + ["--scheduler", "tcp://127.0.0.1:1", "--out", tmp_path / "o"]
              if argv[0] != "run" else argv + ["--scheduler", "tcp://127.0.0.1:1"], capsys)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].endswith(
        "argument --scheduler: needs Dask: pip install -e '.[sweep]'")
    assert "Traceback" not in err


def test_S10_a_single_run_says_it_ignores_the_scheduler(tmp_path, capsys, monkeypatch):
    import runs.pipeline

    class Stop(Exception):
        pass

    def stub(scene, out, **kw):
        assert kw["scheduler"] == "tcp://127.0.0.1:1"
        raise Stop
    monkeypatch.setattr(runs.pipeline, "run_pipeline", stub)
    with pytest.raises(Stop):
        _main(["run", "drum-small", "--scheduler", "tcp://127.0.0.1:1", "-o", tmp_path / "o"],
              capsys)
    err = capsys.readouterr().err
    assert _one_line(err) == ("avalanche run: note: --scheduler tcp://127.0.0.1:1 is not used: a "
                              "single run (run.replicas = 1) runs here; pass --replicas N to run "
                              "N replicas there")


def test_T4_movie_of_positions_only_draws_one_colour(tmp_path, capsys):
    traj = small_trajectory(tmp_path / "t.h5", fields=("position",))
    rc, out, err = _main(["movie", traj, "-o", tmp_path / "m.gif"], capsys)
    assert rc == 0 and "wrote 3 frames" in out
    assert _one_line(err) == (f"{traj}: no velocities recorded (run.fields): the grains are "
                              "drawn in one colour")
    assert (tmp_path / "m.gif").stat().st_size > 100


def test_S4_export_of_positions_only_has_no_velo(tmp_path, capsys):
    traj = small_trajectory(tmp_path / "t.h5", fields=("position",))
    rc, out, _ = _main(["export", traj, "-o", tmp_path / "e.xyz"], capsys)
    assert rc == 0 and "wrote 3 frames" in out
    lines = (tmp_path / "e.xyz").read_text().splitlines()
    assert "Properties=species:S:1:pos:R:3:radius:R:1:id:I:1 " in lines[1]
    assert len(lines[2].split()) == 1 + 3 + 1 + 1        # X x y z radius id
    full = small_trajectory(tmp_path / "f.h5")
    assert _main(["export", full, "-o", tmp_path / "f.xyz"], capsys)[0] == 0
    line = (tmp_path / "f.xyz").read_text().splitlines()[1]
    assert "Properties=species:S:1:pos:R:3:velo:R:3:radius:R:1:id:I:1 " in line


# --- T5, S8: all-NaN and zero-frame trajectories ---------------------------------------------------

def test_T5_movie_of_all_nan_positions_is_refused(tmp_path, capsys):
    traj = small_trajectory(tmp_path / "nan_all.h5", position=np.full((6, 2), np.nan))
    rc, _, err = _main(["movie", traj, "-o", tmp_path / "m.gif"], capsys)
    assert rc == 2 and _one_line(err).endswith(f"{traj}: no present grain in any frame (no "
                                               "finite position)")
    assert not (tmp_path / "m.gif").exists()


def test_S8_export_refuses_zero_frames_and_all_nan(tmp_path, capsys):
    nan = small_trajectory(tmp_path / "nan_all.h5", position=np.full((6, 2), np.nan))
    zero = small_trajectory(tmp_path / "zero_frames.h5", frames=0)
    for traj, why in ((nan, "no present grain in any frame (no finite position)"),
                      (zero, "no committed frame (nothing to write)")):
        for cmd in ("export", "movie"):
            rc, _, err = _main([cmd, traj, "-o", tmp_path / f"e.{'gif' if cmd == 'movie' else 'xyz'}"],
                               capsys)
            assert rc == 2 and _one_line(err).endswith(f"{traj}: {why}"), err
    assert not list(tmp_path.glob("e.*")) and not list(tmp_path.glob(".e*"))
    # a frame with some NaN grains: only the finite ones are written
    pos = np.full((6, 2), 0.001)
    pos[2] = np.nan
    part = small_trajectory(tmp_path / "part.h5", position=pos)
    assert _main(["export", part, "-o", tmp_path / "p.xyz"], capsys)[0] == 0
    text = (tmp_path / "p.xyz").read_text()
    assert text.splitlines()[0] == "5" and "nan" not in text


# --- T7, S11: a report over a result file that is not a JSON object -------------------------------

@pytest.mark.parametrize("text, why", [
    ("{broken", "not valid JSON (Expecting property name enclosed in double quotes at line 1 "
                "column 2)"),
    ("[1,2]", "not a comparison (expected an object, got a list)"),
])
def test_T7_S11_report_with_a_bad_comparison_json(tmp_path, capsys, text, why):
    run = tmp_path / "fakerun"
    (run / "report").mkdir(parents=True)
    (run / "report" / "comparison.json").write_text(text)
    rc, _, err = _main(["report", run], capsys)
    assert rc == 2 and _one_line(err).endswith(f"{run}/report/comparison.json: {why}"), err
    assert not (run / "report.html").exists()


# --- T9: a sweep of an incline with stages = "run" -------------------------------------------------

def test_T9_sweep_of_an_incline_through_the_chain_is_one_line(tmp_path, capsys):
    sweep = tmp_path / "inc.toml"
    sweep.write_text('[sweep]\nbase = "incline-small"\nstages = "run"\n'
                     '[grid]\n"incline.angle_deg" = [24.0]\n')
    rc, _, err = _main(["sweep", sweep, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and _one_line(err).endswith(
        "inc.toml: sweep.stages = 'run' needs a drum, heap or avalanche base; an incline sweeps "
        "with stages = 'simulate'"), err
    assert not (tmp_path / "o").exists()


# --- T10: a file name longer than NAME_MAX ---------------------------------------------------------

@pytest.mark.parametrize("argv", [["continuum", "heap", "-o"], ["simulate", "drum-small", "-o"],
                                  ["coarse-grain", "t.h5", "-o"]])
def test_T10_file_name_too_long_is_one_line_before_any_work(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "o").mkdir()
    long = "x" * 300
    for out in (f"o/{long}", f"missing/{long}/deeper"):
        rc, _, err = _main(argv + [out], capsys)
        line = _one_line(err)
        assert rc == 2 and line.endswith(f"{out.split('x')[0]}{'x' * 40}…"
                                         + ("/deeper" if "deeper" in out else "")
                                         + ": file name too long"), line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"] and not list((tmp_path / "o").iterdir())


# --- T11: Ctrl-C during start-up ---------------------------------------------------------------------

def test_T11_interrupt_while_the_commands_are_imported(capsys, monkeypatch):
    import importlib

    import runs.cli

    def interrupted(name, *a):
        raise KeyboardInterrupt
    monkeypatch.setattr(importlib, "import_module", interrupted)
    assert runs.cli.main(["simulate", "sc/ck.toml", "-o", "o/ckC"]) == 130
    assert capsys.readouterr().err == "avalanche simulate: interrupted\n"
    assert runs.cli.main([]) == 130
    assert capsys.readouterr().err == "avalanche: interrupted\n"


def test_T11_sigint_early_in_a_real_process(tmp_path):
    import signal
    import time

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # at start-up (the imports of the parser, under 0.5 s) and once the command has started
    # its work (its own imports of numba and pymunk, then the run): one line, status 130
    for delay in (0.3, 0.8, 1.2):
        proc = subprocess.Popen([sys.executable, "-m", "runs.cli", "simulate", "drum-small",
                                 "-o", str(tmp_path / f"o{delay}")], cwd=tmp_path, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        assert "Traceback" not in err, err
        last = err.strip().splitlines()[-1]
        assert proc.returncode == 130 and last.startswith("avalanche simulate: interrupted"), err


# --- S6, H2: bench dem --parts; --report-only simulates nothing -------------------------------------

def test_S6_bench_dem_unknown_part_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        _main(["bench", "dem", "--parts", "nope", "--out", tmp_path / "b1"], capsys)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.endswith("argument --parts: no part nope (of size, knobs, averaging, checkpoint)")
    assert not (tmp_path / "b1").exists()


def test_H2_bench_dem_report_only_simulates_nothing(tmp_path, capsys, monkeypatch):
    import runs.bench.dem as bench_dem

    def no_run(*a, **k):
        raise AssertionError("--report-only started a simulation")
    monkeypatch.setattr(bench_dem, "_measure", no_run)
    monkeypatch.setattr(bench_dem, "_checkpoint_cost", no_run)
    rc, out, err = _main(["bench", "dem", "--report-only", "--quick", "--out", tmp_path / "e"],
                         capsys)
    assert rc == 0, err
    rc, _, err = _main(["bench", "dem", "--report-only", "--parts", "size", "--out",
                        tmp_path / "f"], capsys)
    assert rc == 2 and _one_line(err).endswith(
        "--report-only tabulates the knobs part; --parts size has none (give --parts knobs)")


# --- rheology: a fit its points cannot constrain is "not constrained", never the law ---------------

def test_rheology_not_constrained_fits_are_kept_out_of_the_laws():
    import math

    from continuum.errors import ContinuumError
    from continuum.params import rheology_from_dict
    from coarse_grain.rheology import fit_h_stop, fit_linear_mu, fit_mu_I
    from runs.rheology import not_constrained_entry

    rng = np.random.default_rng(0)
    # μ rising linearly with I, no plateau: μ(I)'s μ_2 and I_0 run to their bounds
    I = np.linspace(0.1, 0.5, 8)
    p, _ = fit_mu_I(I, 0.3 + 0.5 * I + rng.normal(0, 0.005, 8), np.full(8, 0.01))
    assert not p.constrained and "I_0" in p.not_constrained
    # θ_stop the same at every thickness: θ_2 and ℓ of Pouliquen's law are not constrained
    h = np.array([4.0, 8.0, 12.0, 16.0, 20.0])
    p, _ = fit_h_stop(h, np.radians([20.0, 20.1, 19.9, 20.0, 20.05]), np.full(5, math.radians(0.5)))
    assert not p.constrained and set(p.not_constrained) & {"theta_2", "ell"}
    # a fit that is a law stays one (weighted or not)
    q, _ = fit_h_stop(h, np.arctan(0.3 + 0.3 / (1 + h / 3.0)), np.full(5, math.radians(0.05)))
    assert q.constrained
    r, _ = fit_linear_mu(I, 0.26 + 0.9 * I + rng.normal(0, 0.003, 8))
    assert r.constrained
    # μ_s = 2.5e-15 ± 0.89 at its bound 0: its entry says so, and no reader takes it for the law
    values = dict(mu_s=dict(value=2.5e-15, uncertainty=0.89, unit="1"),
                  mu_2=dict(value=0.6, uncertainty=0.1, unit="1"),
                  I_0=dict(value=0.3, uncertainty=0.1, unit="1"))
    entry = not_constrained_entry(values, {"mu_s": "at its bound 0"}, 1.2, 9)
    assert entry["error"] == "not constrained by its points (mu_s = 2.5e-15 ± 0.89: at its bound 0)"
    assert "mu_s" not in entry and entry["estimate"]["mu_s"]["value"] == 2.5e-15
    data = dict(fits=dict(mu_I=entry, phi_I=dict(phi_max=dict(value=0.8), a=dict(value=0.1))))
    with pytest.raises(ContinuumError, match="fits.mu_I"):
        rheology_from_dict(data, "rheology.json")


# --- H3, M8, M7: calibrate's --profiles bound and its output directory; option names ---------------

@pytest.fixture(scope="module")
def small_cg(tmp_path_factory):
    """A coarse-grained directory of a small trajectory written in code (fields.h5 only)."""
    from runs.cli import main

    root = tmp_path_factory.mktemp("cg")
    traj = small_trajectory(root / "t.h5", n=40, frames=4)
    assert main(["coarse-grain", str(traj), "-o", str(root / "cg"), "--blocks", "2",
                 "--no-progress"]) == 0
    return root


def test_H3_calibrate_profiles_upper_bound(small_cg, capsys):
    rc, _, err = _main(["calibrate", small_cg / "cg", "--profiles", "100000"], capsys)
    assert rc == 2 and _one_line(err).endswith(
        f"--profiles 100000: more profile positions than the 109 grid columns of "
        f"{small_cg / 'cg' / 'fields.h5'}; allowed: 1..109")


def test_M8_calibrate_of_an_unwritable_directory_names_it_before_any_fit(small_cg, capsys,
                                                                        monkeypatch):
    import coarse_grain
    import runs.argcheck

    monkeypatch.setattr(runs.argcheck.os, "access", lambda *a: False)   # no DAC override
    monkeypatch.setattr(coarse_grain, "calibrate_directory",
                        lambda *a, **k: pytest.fail("fitted before checking the directory"))
    rc, _, err = _main(["calibrate", small_cg / "cg"], capsys)
    assert rc == 2 and _one_line(err).endswith(f"{small_cg / 'cg'}: permission denied")


def test_M7_messages_name_the_command_line_options(small_cg, tmp_path, capsys):
    rc, _, err = _main(["coarse-grain", small_cg / "t.h5", "-o", tmp_path / "c", "--stride",
                        "100000"], capsys)
    assert rc == 2 and _one_line(err).endswith("1 frames in the window cannot make 4 time "
                                               "blocks; lower --blocks or widen --window")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "trajectory.h5").write_text("x")
    rc, _, err = _main(["simulate", "drum-small", "-o", tmp_path / "d"], capsys)
    assert rc == 2 and "pass --force to start again" in err and "force=True" not in err


# --- M6: a directory where a file is expected -----------------------------------------------------

def test_M6_a_directory_given_for_a_file_says_so(small_cg, tmp_path, capsys):
    d = small_cg / "cg"
    for argv, what in ((["continuum", "drum", "--calibration", d, "-o", tmp_path / "o"],
                        "calibration"),
                       (["continuum", "drum", "--model", "mu_i", "--rheology", d, "-o",
                         tmp_path / "o"], "rheology"),
                       (["run", "drum-small", "--calibration", d, "-o", tmp_path / "o"],
                        "calibration"),
                       (["import", d, "--scene", "drum-small", "-o", tmp_path / "o"], "dump"),
                       (["coarse-grain", d, "-o", tmp_path / "o"], "trajectory"),
                       (["export", d, "-o", tmp_path / "e.xyz"], "trajectory")):
        rc, _, err = _main(argv, capsys)
        assert rc == 2 and _one_line(err).endswith(f"{d}: is a directory, not a {what} file"), err
    assert not (tmp_path / "o").exists()


# --- M4: an interrupt before the first frame does not speak of a trajectory -----------------------

def test_M4_interrupt_before_recording(tmp_path, capsys, monkeypatch):
    import dem

    def interrupted(scene, out, **kw):
        out.mkdir(parents=True, exist_ok=True)
        raise KeyboardInterrupt
    monkeypatch.setattr(dem, "simulate", interrupted)
    rc, _, err = _main(["simulate", "drum-small", "-o", tmp_path / "o", "--no-progress"], capsys)
    assert rc == 130
    line = _one_line(err)
    assert line.startswith("avalanche simulate: interrupted before recording (no trajectory.h5 "
                           "yet).") and "reads up to its last frame" not in line


# --- H1, H4, M1, M2, S9: the continuum command's run time and its geometry's bounds -----------------

def test_H1_mu_i_drum_warns_of_its_run_time(tmp_path, capsys, monkeypatch):
    import continuum

    class Stop(Exception):
        pass

    def no_run(*a, **k):
        raise Stop
    monkeypatch.setattr(continuum, "run_case", no_run)   # the command uses the stage's face
    with pytest.raises(Stop):
        _main(["continuum", "drum", "--model", "mu_i", "--quiet", "-o", tmp_path / "o"], capsys)
    err = capsys.readouterr().err
    assert "avalanche continuum: warning: this run may take" in err and "min or more" in err, err


def test_H4_continuum_times_upper_bound(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        _main(["continuum", "avalanche", "--times", "100000", "-o", tmp_path / "o"], capsys)
    assert info.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(
        "argument --times: must be in 2..1000, got 100000")


@pytest.mark.parametrize("argv, expect", [
    (["avalanche", "--dtheta-deg", "90"], "--dtheta-deg 90: θ_n + Δθ must stay below 90°; "
                                          "allowed: < 64.9"),
    (["drum", "--froude", "2"], "--froude 2: no steady layer (θ_n + ω·x/v_up reaches 90° at the "
                                "chord's ends); allowed: < 0.152"),
    (["drum", "--length", "1e9"], "--length 1e+09: no steady layer (the slope reaches 90° at the "
                                  "chord's ends); allowed: < 3.05"),
])
def test_M1_M2_geometry_beyond_its_bound_names_the_flag_and_its_range(tmp_path, capsys, argv,
                                                                      expect):
    rc, _, err = _main(["continuum", *argv, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and _one_line(err).endswith(expect), err      # and no numpy warning lines
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, expect", [
    (["heap", "--flux", "1e9"], "--flux 1e+09: its rolling layer (R_max = 4.17e+06 d) would be "
                                "thicker than its pile is high (46.4 d); allowed: < 0.123"),
    (["heap", "--length", "1e-9"], "--length 1e-09: a slope of 5e-07 d holds no continuum (it "
                                   "needs at least 5 d); allowed: >= 0.0216"),
])
def test_S9_implausible_heap_is_refused(tmp_path, capsys, argv, expect):
    rc, _, err = _main(["continuum", *argv, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and _one_line(err).endswith(expect), err
    assert not (tmp_path / "o").exists()


def test_T7_neighbour_a_damaged_rheology_cache_is_measured_again(tmp_path, monkeypatch):
    import runs.sweep
    from runs.rheology import FLOW_FILE, measure_task
    from runs.sweep import Task

    class Stop(Exception):
        pass

    def run_task(task):
        raise Stop
    monkeypatch.setattr(runs.sweep, "run_task", run_task)
    (tmp_path / FLOW_FILE).write_text("{broken")
    task = Task(name="t", scene_text="", scene_path="", changes={}, stages="simulate",
                out=str(tmp_path), collect={})
    with pytest.raises(Stop):          # not a JSONDecodeError: the task runs again
        measure_task(task)


def test_S7_calibrate_refuses_fields_of_a_trajectory_without_parameters(tmp_path, capsys):
    import coarse_grain

    traj = small_trajectory(tmp_path / "t.h5", n=40, frames=4, parameters=False)
    coarse_grain.coarse_grain_trajectory(traj, tmp_path / "cg", n_blocks=2, figures=False)
    rc, _, err = _main(["calibrate", tmp_path / "cg"], capsys)
    assert rc == 2 and _one_line(err).endswith(
        "cg/fields.h5: coarse-grained from a trajectory without /parameters/geometry (d guessed "
        "from the radii, no drum rotation): not calibrated; coarse-grain a trajectory with its "
        "parameters")
    assert not (tmp_path / "cg" / "calibration.json").exists()


def test_S1_radii_outside_the_scene_grain_sizes(tmp_path, capsys):
    rc, line, out = _import(tmp_path, capsys, dump_text(edit=_set((1, 1), "0.9", 0)))
    assert rc == 2 and line.endswith(
        "d.dump:11: step 0: atom id 2 has radius 0.9 d; the scene's grains have 0.45-0.55 d "
        "(grains.size_min, size_max): a dump of another scene, or in other --units?"), line
    assert not out.exists()


def test_S4_neighbour_write_dump_writes_only_recorded_fields(tmp_path, capsys):
    from dem.lammps_dump import read_snapshots, write_dump

    write_dump(small_trajectory(tmp_path / "p.h5", fields=("position",)), tmp_path / "p.dump")
    snap = next(read_snapshots(tmp_path / "p.dump"))
    assert list(snap.columns) == ["id", "radius", "mass", "x", "y"]
    # imported with a scene that records velocities: the missing columns are named
    rc, _, err = _main(["import", tmp_path / "p.dump", "--scene", "drum-small", "--units", "si",
                        "-o", tmp_path / "o"], capsys)
    assert rc == 2 and "the dump has no column vx, vy, omegaz" in _one_line(err)
    write_dump(small_trajectory(tmp_path / "f.h5"), tmp_path / "f.dump")
    assert list(next(read_snapshots(tmp_path / "f.dump")).columns) == [
        "id", "radius", "mass", "x", "y", "vx", "vy", "omegaz"]


def test_M5_one_seed_validation_says_nothing_is_judged(tmp_path, capsys, monkeypatch):
    """``validate --seeds 1``: no seed scatter, so no yardstick; the command and the page
    say so instead of a headline of 'no model within'."""
    import runs.validate
    from runs.validate.report import _headline_lines

    result = dict(provenance=dict(seeds=[1]), matrix=[], dem={})
    monkeypatch.setattr(runs.validate, "run_validation", lambda *a, **k: result)
    rc, out, _ = _main(["validate", "--quick", "--seeds", "1", "-o", tmp_path / "v",
                        "--no-progress"], capsys)
    assert rc == 0 and "one seed: no seed scatter, no yardstick: nothing is judged" in out
    assert "within the seed scatter" not in out
    assert _headline_lines(result) == ["- one seed: no seed scatter, no yardstick: nothing is "
                                       "judged"]


def test_H1_the_steady_progress_bar_moves_within_a_window(monkeypatch):
    """The steady drum's bar advances at every snapshot of a window, not once per window."""
    import continuum
    import continuum.runner as runner

    updates = []

    class Bar:
        n = 0.0

        def update(self, v):
            updates.append(v)

        def close(self):
            pass

    monkeypatch.setattr(runner, "_progress", lambda *a, **k: Bar())
    case = continuum.build_case("drum", model="saint_venant", n_cells=20)
    try:
        runner.solve_steady(case, max_windows=1, window=case.info["steady_window"] / 100)
    except continuum.ContinuumError:
        pass   # not steady within one short window: the bar's moves are what is checked
    assert len(updates) == runner.STEADY_SNAPSHOTS


def test_S5_continuum_writer_never_replaces_a_fifo(tmp_path):
    """continuum.io's solution writer (dem.atomic's atomic_file, the suite's one file
    policy) never renames over a FIFO."""
    from continuum import io

    fifo = tmp_path / "solution.h5"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match="not a regular file"):
        with io.atomic_file(fifo) as tmp:
            open(tmp, "w").close()
    import stat

    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert [p.name for p in tmp_path.iterdir()] == ["solution.h5"]   # no temporary file left
