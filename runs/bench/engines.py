"""Engines: the same drum on Pymunk (rigid contacts) and LAMMPS (soft spheres), side by side.

One scene (default ``drum-small``) is run on both engines, each *run* (an engine
setting) as independent seeds (seed, seed+1, ...): ``--replicas`` of them per LAMMPS
run, ``--reference-replicas`` (default ``--replicas``) for the reference (below),
which every difference is taken against, and ``--pymunk-replicas`` (default
``--replicas``) per Pymunk run, which is 10-30 times cheaper:

- ``pymunk``: the scene's own Pymunk knobs;
- ``pymunk-pP``: the same with ``engine.collision_persistence`` = P, for each P of
  ``--persistence`` other than the scene's own (default: none); its distance from
  ``pymunk`` (the scene's persistence) is the persistence's effect;
- ``lammps-kK``: LAMMPS on one rank at each stiffness K of ``--stiffness`` (ρ·d²·g;
  the time step follows it: t_c/``engine.contact_steps`` of the lightest pair,
  :func:`dem.lammps_engine.time_step`);
- ``lammps-kK-rN``: LAMMPS on N ranks (each N > 1 of ``--ranks``, through
  ``avalanche simulate --ranks N``, i.e. ``mpiexec -n N``) at the stiffness of the
  list nearest, in log, to the scene's ``engine.stiffness`` (default 3000).

Each replica is simulated, coarse-grained and calibrated by the pipeline's own
stages (:func:`runs.pipeline.replica_stages`; without their figures, which are most of
the coarse-graining's time on a small drum) and the replicas are combined by its
rule (:func:`runs.pipeline.combined_stage`: :func:`coarse_grain.combine.combine_calibrations`),
so each run gives, with its uncertainty over the replicas' time blocks:

    theta_dyn      the interface angle of the calibration (deg)
    surface        the free surface's angle (deg): the line fitted to the
                   coarse-grained surface z_s(x) over the same central flowing columns
                   as the interface's, per time block
    gamma0         Γ0·√(d/g) of the calibration
    R_mean         the rolling layer's thickness 𝓡 (d), mean over the flowing columns,
                   per time block
    overlap        the grain-grain overlaps of the recorded frames (d): their mean over
                   every touching pair of every frame, and the largest

and its cost: the engine's wall time per simulated τ (its stepping loop, set-up left
out) and grain-steps per second (the steps differ: a soft contact needs ~50 steps).
The surface and 𝓡 are combined over the replicas as the calibration's quantities are
(:func:`coarse_grain.combine.combine_estimates`); each row also keeps the plain mean
and standard error of its replicas' values (``*_replicas``: the scatter between
seeds, blind to the time blocks).

The *reference* is the stiffest LAMMPS run on one rank: its contacts are the
stiffest, its overlaps the smallest and its step the shortest, so it is the nearest
of all runs to the hard-grain limit both engines approximate. Each run's *error* is
the distance of its θ_dyn (degrees) and Γ0 (relative) from the reference's, with
both uncertainties in quadrature (the reference against itself: zero). A difference
within two such uncertainties is not resolved by these replicas.

The *next step* (:func:`replicas_needed`): a combined uncertainty shrinks as 1/√R, so
one replica's scatter is σ1 = uncertainty·√R. For Pymunk against the reference to be
known to ``TARGET`` (0.3° on θ_dyn, 5 % on Γ0), the replicas of both runs that reach it
at the least machine time (n_i ∝ σ1_i/√c_i, c_i a replica's engine time; a run
already past its share is kept as it is) are written in the notes with the core-hours
still to run.

Caching: every stage is a :class:`runs.stages.Stage` under ``--runs DIR`` (default
``out/bench/engines/runs/`` in the current directory, whatever ``--out``), so a rerun
skips the finished replicas and a killed bench goes on where it stopped; ``--force``
only rewrites the result files. Timings are those of the session that ran each
replica: quote ratios of one bench run. Results under ``--out`` (default
``out/bench/engines/``): ``engines.json``, the table ``engines.md`` and the figure
``engines.png`` (error against wall time per simulated τ, per engine). The stored
results, ``runs/bench/results/engines/``, change only with
``--out runs/bench/results/engines --force``.

    avalanche bench engines [--quick] [--scene drum-small] [--replicas 4]
        [--reference-replicas N] [--pymunk-replicas N] [--persistence P,P,...] [--stiffness 1000,3000,10000]
        [--ranks 1,2] [--runs DIR] [--out DIR] [--force]

Only some runs: ``--stiffness 10000 --ranks 1`` runs Pymunk and LAMMPS at k_n = 10⁴
only; more replicas extend the cached ones (replica K is seed + K − 1 whatever R).

``--quick`` (the test's): drum-small for 55 τ recorded every 2 τ, 10 steps per
contact, stiffnesses 300 and 1000, 2 replicas; seconds per run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from runs.bench import add_out_arguments, prepare_out, run_module, write_result

NAME = "engines"
RESULT = "engines.json"
TABLE = "engines.md"
FIGURE = "engines.png"

#: ``--quick``: drum-small's schedule cut to seconds (τ), and a coarser LAMMPS step
QUICK_RUN = {"settle_time": 10.0, "warmup_time": 15.0, "record_time": 30.0,
             "record_interval": 2.0, "checkpoint_interval": 0.0}
QUICK_CONTACT_STEPS = 10
DEFAULT_STIFFNESS = (1000.0, 3000.0, 10000.0)
QUICK_STIFFNESS = (300.0, 1000.0)
#: the bump of this when the measurement below changes (the cached measures are redone)
MEASURE_VERSION = 2
#: a difference is resolved when it exceeds this many combined uncertainties
RESOLVED = 2.0
#: the issue's aim for Pymunk against the reference: θ_dyn (deg) and Γ0 (relative)
TARGET = {"theta_dyn": 0.3, "gamma0": 0.05}


# --------------------------------------------------------------------------- arguments
def number_list(kind, lo, hi):
    """An argparse type: comma-separated ``kind`` numbers in [lo, hi], sorted, without repeats."""

    def parse(text):
        values = []
        for item in text.split(","):
            try:
                v = kind(item)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"{item!r} is not {'an integer' if kind is int else 'a number'} "
                    f"(give a comma-separated list, e.g. {'1,2' if kind is int else '1000,3000'})"
                ) from None
            if not (math.isfinite(v) and lo <= v <= hi):
                raise argparse.ArgumentTypeError(f"{item} is outside {lo:g}..{hi:g}")
            values.append(v)
        return sorted(set(values))

    parse.__name__ = f"{kind.__name__} list"
    return parse


def add_arguments(parser):
    from runs.argcheck import int_range

    parser.add_argument("--quick", action="store_true",
                        help="tiny runs for the test: 55 τ, 10 steps per contact, stiffnesses "
                             "300,1000 (seconds per run)")
    parser.add_argument("--scene", default="drum-small",
                        help="bundled drum name or TOML path (default drum-small)")
    parser.add_argument("--replicas", type=int_range(2, 64), default=None, metavar="N",
                        help="seeds per run, seed..seed+N-1 (default 4, --quick 2; at least 2 "
                             "for an uncertainty over replicas); more extend a finished bench")
    parser.add_argument("--reference-replicas", type=int_range(2, 256), default=None,
                        metavar="N",
                        help="seeds of the reference, the stiffest LAMMPS run (default: "
                             "--replicas); every difference is taken against it")
    parser.add_argument("--pymunk-replicas", type=int_range(2, 512), default=None, metavar="N",
                        help="seeds per Pymunk run (default: --replicas); Pymunk is ~30 times "
                             "cheaper than LAMMPS")
    parser.add_argument("--persistence", type=number_list(int, 1, 1000), default=None,
                        metavar="P,P,...",
                        help="also run Pymunk at these engine.collision_persistence values "
                             "(runs pymunk-pP; the scene's own is the run pymunk)")
    parser.add_argument("--stiffness", type=number_list(float, 1.0, 1e9), default=None,
                        metavar="K,K,...",
                        help="LAMMPS stiffnesses k_n in ρ·d²·g (default 1000,3000,10000; "
                             "--quick 300,1000); the stiffest is the reference")
    parser.add_argument("--ranks", type=number_list(int, 1, 64), default=[1, 2],
                        metavar="N,N,...",
                        help="LAMMPS rank counts; 1 must be among them (default 1,2); N > 1 "
                             "runs at the listed stiffness nearest the scene's")
    parser.add_argument("--runs", type=Path, default=None, metavar="DIR",
                        help="where the runs are cached (default out/bench/engines/runs in the "
                             "current directory); a rerun skips the finished replicas")
    add_out_arguments(parser, NAME, RESULT)


@dataclasses.dataclass(frozen=True)
class Setting:
    """One engine setting of the bench: a run of ``--replicas`` seeds."""
    name: str
    engine: str                 # "pymunk" or "lammps"
    stiffness: float | None = None
    ranks: int = 1
    persistence: int | None = None      # Pymunk's collision_persistence; None: the scene's

    def changes(self, quick):
        """The ``[engine]`` keys this setting changes in the scene."""
        if self.engine == "pymunk":
            ch = {"name": "pymunk"}     # the scene's own run: its cache key unchanged
            if self.persistence is not None:
                ch["collision_persistence"] = int(self.persistence)
            return ch
        ch = {"name": "lammps", "stiffness": float(self.stiffness)}
        return dict(ch, contact_steps=QUICK_CONTACT_STEPS) if quick else ch


def settings_of(stiffness, ranks, scene_stiffness, persistence=(), scene_persistence=3):
    """(the settings in running order, the reference's name); see the module doc."""
    ks = sorted(stiffness)
    out = [Setting("pymunk", "pymunk")]
    out += [Setting(f"pymunk-p{p}", "pymunk", persistence=p)
            for p in sorted(set(persistence)) if p != scene_persistence]
    out += [Setting(f"lammps-k{k:g}", "lammps", k) for k in ks]
    k_mid = min(ks, key=lambda k: abs(math.log(k / scene_stiffness)))
    out += [Setting(f"lammps-k{k_mid:g}-r{n}", "lammps", k_mid, n) for n in ranks if n > 1]
    return out, f"lammps-k{ks[-1]:g}"


def plan(args):
    """(base scene, settings, reference, runs directory, out directory), all checked; nothing made.

    Raises
    ------
    SceneError
        not a drum, no 1 in ``--ranks``, a scene or a stiffness LAMMPS refuses, or
        LAMMPS not installed.
    FileExistsError, NotADirectoryError, PermissionError
        from :func:`runs.bench.prepare_out` and :func:`runs.argcheck.check_out_dir`.
    """
    from dem import lammps_engine
    from dem import SceneError
    from dem import load_scene
    from runs import scene_path
    from runs.argcheck import check_out_dir

    out = prepare_out(args, NAME, RESULT)
    runs = check_out_dir(Path(args.runs) if args.runs is not None
                         else Path("out") / "bench" / NAME / "runs")
    if args.replicas is None:
        args.replicas = 2 if args.quick else 4
    if args.pymunk_replicas is None:
        args.pymunk_replicas = args.replicas
    if args.reference_replicas is None:
        args.reference_replicas = args.replicas
    base = load_scene(scene_path(args.scene))
    where = base.path or args.scene
    if base.scene.kind != "drum":
        raise SceneError(f"{where}: scene.kind = {base.scene.kind!r}; bench engines runs a "
                         "drum (the only scene LAMMPS builds so far)")
    if 1 not in args.ranks:
        raise SceneError(f"--ranks {','.join(map(str, args.ranks))}: include 1 (the reference "
                         "is the stiffest run on one rank)")
    if args.quick:
        base = base.replace(run=QUICK_RUN)
    stiffness = args.stiffness or list(QUICK_STIFFNESS if args.quick else DEFAULT_STIFFNESS)
    settings, reference = settings_of(stiffness, args.ranks, base.engine.stiffness,
                                      args.persistence or (), base.engine.collision_persistence)
    for s in settings:         # every scene and its LAMMPS time step, before any run
        sc = setting_scene(base, s, args.quick, replicas_of(s, args, reference))
        if s.engine == "lammps":
            lammps_engine.check_scene(sc)
    lammps_engine.require_lammps(where)
    return base, settings, reference, runs, out


def replicas_of(setting, args, reference):
    """The seeds of ``setting``'s run: ``--pymunk-replicas`` on Pymunk,
    ``--reference-replicas`` for the reference, ``--replicas`` for the other LAMMPS runs."""
    if setting.engine == "pymunk":
        return args.pymunk_replicas
    return args.reference_replicas if setting.name == reference else args.replicas


def setting_scene(base, setting, quick, replicas):
    """``base`` with the setting's engine and ``replicas`` seeds."""
    return base.replace(engine=setting.changes(quick), run={"replicas": int(replicas)})


# --------------------------------------------------------------------------- several ranks
def scene_toml(scene):
    """The TOML text of ``scene``: its file's tables with its :meth:`~dem.scene.Scene.replace`
    changes merged in (what a process started under ``mpiexec`` reads)."""
    import tomllib

    tables = tomllib.loads(scene.text) if scene.text else {}
    for table, changes in scene.changes.items():
        tables.setdefault(table, {}).update(changes)

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v) if math.isfinite(v) else ("nan" if v != v else
                                                     ("inf" if v > 0 else "-inf"))
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"no TOML form for {v!r}")

    lines = []
    for table, keys in tables.items():
        lines += [f"[{table}]"] + [f"{k} = {value(v)}" for k, v in keys.items()] + [""]
    return "\n".join(lines)


def mpi_simulate(scene, ranks):
    """A simulate stage's ``run``: ``avalanche simulate SCENE --ranks N`` in a new process.

    The scene is written beside the trajectory as ``<name>.toml`` (checked to read
    back as the same scene); the summary is the run's ``summary.json``.
    """
    import subprocess

    from dem import parse_scene

    def run(directory):
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / f"{scene.name}.toml"
        text = scene_toml(scene)
        if parse_scene(text, str(path)) != scene:
            raise RuntimeError(f"{path}: the scene written for mpiexec reads back differently")
        path.write_text(text)
        argv = [sys.executable, "-m", "runs.cli", "simulate", str(path), "-o", str(directory),
                "--force", "--no-progress", "--ranks", str(ranks)]
        proc = subprocess.run(argv, capture_output=True, text=True)
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            raise RuntimeError(f"{' '.join(argv)} exited with {proc.returncode}: {tail}")
        return json.loads((directory / "summary.json").read_text())

    return run


# --------------------------------------------------------------------------- one replica's measures
def _line_angle(x, z):
    """The angle (deg) of the least-squares line through (x, z); NaN with fewer than 2 points."""
    ok = np.isfinite(x) & np.isfinite(z)
    if ok.sum() < 2:
        return math.nan
    return math.degrees(math.atan(np.polyfit(x[ok], z[ok], 1)[0]))


def layer_measures(fields):
    """Surface angle (deg) and mean 𝓡 (d) of the whole window and of each time block.

    The layer is :class:`coarse_grain.surface.FlowingLayer` with the calibration's
    defaults (``interface="fit"``, band 0.2-0.8); the surface line is fitted to z_s
    over the layer's central flowing columns, those of the interface's line.
    Returns {name: (value, standard error over the blocks, usable blocks)}.
    """
    from coarse_grain import FlowingLayer

    geo = fields.geometry
    d = float(geo["d"])

    def one(b):
        phi, ux, uz, _ = fields.block(b)
        layer = FlowingLayer(interface="fit", band=(0.2, 0.8)).compute(
            fields.x, fields.z, phi, ux, uz, geo, require_flow=b is None)
        c = np.asarray(layer.central, bool)
        Rp = np.asarray(layer.R_perp, float)
        Rp = Rp[np.isfinite(Rp)] / d
        return dict(surface=_line_angle(fields.x[c], layer.z_s[c]) if c.sum() >= 2 else math.nan,
                    R_mean=float(Rp.mean()) if Rp.size else math.nan)

    whole = one(None)
    blocks = [one(b) for b in range(fields.n_blocks)]
    out = {}
    for key, value in whole.items():
        v = np.array([m[key] for m in blocks], float)
        v = v[np.isfinite(v)]
        err = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size >= 2 else math.nan
        out[key] = (value, err, int(v.size))
    return out


def frame_overlaps(trajectory):
    """Mean and largest grain-grain overlap (d) over every touching pair of every recorded frame."""
    from dem import TrajectoryReader
    from dem import grain_overlaps

    total, count, largest = 0.0, 0, 0.0
    with TrajectoryReader(trajectory) as tr:
        d = float(tr.geometry["d"])
        for fr in tr.frames():
            ov = grain_overlaps(np.asarray(fr.position) / d, np.asarray(fr.radius) / d,
                                len(fr.radius))
            total += float(ov.sum())
            count += int(ov.size)
            largest = max(largest, float(ov.max()) if ov.size else 0.0)
    return dict(mean=total / count if count else math.nan, max=largest, pairs=count)


def measure_stage(sim, cg, cal, directory):
    """The stage measuring one replica (after its calibration): ``measures.json``."""
    from runs.stages import Stage, write_json_atomic

    def run(d):
        from coarse_grain import read_fields

        summary = json.loads((sim.directory / "summary.json").read_text())
        layer = layer_measures(read_fields(cg.directory))
        calib = json.loads((cal.directory / "calibration.json").read_text())
        res = dict(
            layer={k: dict(value=v, uncertainty=e, n_blocks=n) for k, (v, e, n) in layer.items()},
            overlap=frame_overlaps(sim.directory / "trajectory.h5"),
            n_blocks=int(calib["method"].get("n_blocks_usable", 0)),
            n_grains=int(summary["n_grains"]), steps=int(summary["steps"]),
            simulated_time_tau=float(summary["simulated_time_tau"]),
            wall_time_s=float(summary["wall_time"]),
            grain_steps_per_s=float(summary["grain_steps_per_second"]),
            engine_max_overlap_d=summary.get("max_overlap_d"),
            # when the simulation that was timed ended (its summary's time)
            simulated=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(
                (sim.directory / "summary.json").stat().st_mtime)))
        write_json_atomic(Path(d) / "measures.json", res)
        return res

    return Stage("bench-engines-measure", Path(directory), dict(version=MEASURE_VERSION),
                 ("measures.json",), run, (sim, cal))


# --------------------------------------------------------------------------- one setting
def _calibrate_without_figures(directory):
    """The pipeline's calibrate stage without its figures (the bench shows none)."""
    import coarse_grain

    cal = coarse_grain.calibrate_directory(directory, force=True, figures=False)
    return {k: v for k, v in cal.to_dict().items() if k != "method"}


def setting_stages(scene, setting, directory):
    """([(seed, simulate, coarse-grain, calibrate, measure)], combined calibrate stage)."""
    from runs.pipeline import combined_stage, replica_stages

    reps = replica_stages(scene, directory, cg_options={"figures": False})
    out = []
    for k, sc, (sim, cg, cal) in reps:
        cal.settings = dict(cal.settings, figures=False)     # its own cache key
        cal.run = _calibrate_without_figures
        if setting.ranks > 1:   # the same run (to rounding) on N ranks: its own cache key
            sim.settings = dict(sim.settings, ranks=setting.ranks)
            sim.run = mpi_simulate(sc, setting.ranks)
        out.append((sc.scene.seed, sim, cg, cal,
                    measure_stage(sim, cg, cal, Path(directory) / "measure" / f"replica-{k}")))
    return out, combined_stage(scene, directory, reps)


def run_setting(scene, setting, directory):
    """Run (or skip, when cached) every stage of ``setting``; its numbers."""
    reps, combined = setting_stages(scene, setting, directory)
    ran, measures = [], []
    for seed, *stages in reps:
        t0 = time.perf_counter()
        flags = {st.name: st.execute()[0] for st in stages}
        measures.append(stages[-1].summary())
        ran.append(flags["simulate"])       # the timings are the simulation's
        done = [name for name, f in flags.items() if f]
        print(f"  {setting.name} seed {seed}: "
              + (f"{', '.join(done)} ran in {time.perf_counter() - t0:.0f} s" if done
                 else "cached"), flush=True)
    combined.execute()
    calib = json.loads((combined.directory / "calibration.json").read_text())
    return summarize(scene, setting, calib, measures, ran)


def _entry(calib, key):
    e = calib.get(key) or {}
    v, u = e.get("value"), e.get("uncertainty")
    return (math.nan if v is None else float(v)), (math.nan if u is None else float(u))


def summarize(scene, setting, calib, measures, ran):
    """One row of the table: the combined numbers and costs of a setting's replicas."""
    from coarse_grain import combine_estimates
    from dem import lammps_engine

    row = dict(setting=setting.name, engine=setting.engine, stiffness=setting.stiffness,
               ranks=setting.ranks, persistence=(scene.engine.collision_persistence
                                                 if setting.engine == "pymunk" else None),
               replicas=len(measures),
               seeds=[int(scene.scene.seed) + k for k in range(len(measures))],
               dt_tau=(lammps_engine.time_step(scene) if setting.engine == "lammps"
                       else scene.engine.dt),
               simulated_now=list(ran))
    for key, name in (("theta_dyn", "theta_dyn"), ("gamma0_dimensionless", "gamma0")):
        row[name], row[name + "_err"] = _entry(calib, key)
    for key in ("surface", "R_mean"):
        est = combine_estimates([m["layer"][key]["value"] for m in measures],
                                [m["layer"][key]["uncertainty"] for m in measures],
                                [m["layer"][key]["n_blocks"] for m in measures])
        row[key], row[key + "_err"] = est["value"], est["uncertainty"]
    per = calib.get("method", {}).get("per_replica", {})
    row["per_replica"] = {
        "theta_dyn": list(per.get("theta_dyn", {}).get("value", [])),
        "gamma0": list(per.get("gamma0_dimensionless", {}).get("value", [])),
        "surface": [m["layer"]["surface"]["value"] for m in measures],
        "R_mean": [m["layer"]["R_mean"]["value"] for m in measures]}
    for key, values in row["per_replica"].items():
        row[key + "_replicas"], row[key + "_replicas_err"] = mean_and_error(values)
    ov = np.array([m["overlap"]["mean"] for m in measures], float)
    row["overlap_mean"] = float(ov.mean())
    row["overlap_mean_err"] = float(ov.std(ddof=1) / math.sqrt(ov.size)) if ov.size > 1 else math.nan
    row["overlap_max"] = max(m["overlap"]["max"] for m in measures)
    row["engine_max_overlap"] = max((m["engine_max_overlap_d"] or 0.0) for m in measures)
    per_tau = np.array([m["wall_time_s"] / m["simulated_time_tau"] for m in measures])
    row["wall_s_per_tau"] = float(per_tau.mean())
    row["grain_steps_per_s"] = float(np.mean([m["grain_steps_per_s"] for m in measures]))
    row["steps"] = int(measures[0]["steps"])
    row["n_grains"] = int(measures[0]["n_grains"])
    row["wall_s_per_run"] = float(np.mean([m["wall_time_s"] for m in measures]))
    row["simulated"] = [m["simulated"] for m in measures]
    return row


def mean_and_error(values):
    """(mean, standard error) of the finite ``values``: NaN error below two of them."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan)


# --------------------------------------------------------------------------- errors
#: the compared quantities: (key, whether its difference is relative)
COMPARED = (("theta_dyn", False), ("surface", False), ("gamma0", True), ("R_mean", True))


def difference(r, ref, key, relative):
    """(X − X_ref, both uncertainties in quadrature); relative: (X/X_ref − 1, its error)."""
    v, u, v0, u0 = r[key], r[key + "_err"], ref[key], ref[key + "_err"]
    if relative:
        return v / v0 - 1.0, math.hypot(u / v0, v * u0 / v0**2)
    return v - v0, math.hypot(u, u0)


def add_errors(rows, reference):
    """Each row's distance from the reference (θ_dyn, surface in degrees; Γ0, 𝓡 relative).

    ``d_X`` = X − X_ref (relative: X/X_ref − 1), ``d_X_err`` both uncertainties in
    quadrature (zero for the reference itself), ``resolved_X``: |d| > 2 errors.
    A Pymunk run at another ``collision_persistence`` also gets ``p_X``, ``p_X_err``
    and ``p_resolved_X``: the same against the run ``pymunk`` (the scene's own).
    """
    ref = next(r for r in rows if r["setting"] == reference)
    own = next((r for r in rows if r["setting"] == "pymunk"), None)
    for r in rows:
        me = r["setting"] == reference
        for key, relative in COMPARED:
            d, e = (0.0, 0.0) if me else difference(r, ref, key, relative)
            r["d_" + key], r["d_" + key + "_err"] = d, e
            r["resolved_" + key] = bool(math.isfinite(e) and abs(d) > RESOLVED * e)
            if own is not None and r["setting"].startswith("pymunk-p"):
                d, e = difference(r, own, key, relative)
                r["p_" + key], r["p_" + key + "_err"] = d, e
                r["p_resolved_" + key] = bool(math.isfinite(e) and abs(d) > RESOLVED * e)
    return rows


def replicas_needed(sigma, cost, have, target):
    """The replicas of two runs that know their difference to ``target`` at the least cost.

    The difference's uncertainty is √(σ1²/n1 + σ2²/n2) (σ_i one replica's scatter,
    n_i its replicas); at a fixed total cost Σ c_i·n_i it is smallest for
    n_i = σ_i·(Σ_j σ_j·√c_j)/(target²·√c_i). A run already past that keeps its
    replicas. In whole replicas: each run's count rounded down and up (never below
    what it has), the other's the fewest that then reach the target, the cheapest pair.

    Parameters
    ----------
    sigma, cost, have : pair of float
        One replica's scatter (the difference's unit), one replica's machine time
        (any unit) and the replicas already run, of each run.
    target : float
        The uncertainty wanted (the difference's unit).

    Returns
    -------
    (n1, n2) : the replicas each run needs in all (ints, at least ``have``).
    """
    s = [float(x) for x in sigma]
    c = [float(x) for x in cost]
    have = [int(x) for x in have]
    T2 = float(target) ** 2
    if sum(si**2 / h for si, h in zip(s, have)) <= T2 * (1 + 1e-12):
        return tuple(have)
    total = sum(si * math.sqrt(ci) for si, ci in zip(s, c))
    best = None
    for i in (0, 1):
        o = 1 - i
        x = max(float(have[i]), s[i] * total / (T2 * math.sqrt(c[i])))
        for ni in {max(have[i], math.floor(x)), max(have[i], math.ceil(x))}:
            left = T2 - s[i]**2 / ni
            if left <= 0:
                continue
            n = [0, 0]
            n[i], n[o] = ni, max(have[o], math.ceil(s[o]**2 / left * (1 - 1e-12)))
            spent = n[0] * c[0] + n[1] * c[1]
            if best is None or spent < best[0]:
                best = (spent, tuple(n))
    return best[1]


# --------------------------------------------------------------------------- report
def _pm(v, e, spec):
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:{spec}} ± {e:{spec.lstrip('+')}}" if e is not None and math.isfinite(e) else f"{v:{spec}}"


def table_lines(rows, reference):
    """The Markdown table: one row per setting."""
    head = ("| run | engine | k_n (ρd²g) | ranks | replicas | dt (τ) | θ_dyn interface (°) "
            "| θ surface (°) | Γ0√(d/g) | 𝓡 mean (d) | overlap mean (d) | overlap max (d) | wall s/τ "
            "| grain-steps/s | Δθ_dyn (°) | ΔΓ0 (%) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        ref = " (reference)" if r["setting"] == reference else ""
        mark = {k: "" if not r["resolved_" + k] else " *" for k in ("theta_dyn", "gamma0")}
        lines.append(
            f"| {r['setting']}{ref} | {r['engine']} | "
            f"{'—' if r['stiffness'] is None else format(r['stiffness'], 'g')} | {r['ranks']} | "
            f"{r['replicas']} | "
            f"{r['dt_tau']:.3g} | {_pm(r['theta_dyn'], r['theta_dyn_err'], '.2f')} | "
            f"{_pm(r['surface'], r['surface_err'], '.2f')} | "
            f"{_pm(r['gamma0'], r['gamma0_err'], '.4f')} | {_pm(r['R_mean'], r['R_mean_err'], '.2f')} | "
            f"{_pm(r['overlap_mean'], r['overlap_mean_err'], '.2e')} | {r['overlap_max']:.3f} | "
            f"{r['wall_s_per_tau']:.3g} | {r['grain_steps_per_s']:.3g} | "
            f"{_pm(r['d_theta_dyn'], r['d_theta_dyn_err'], '+.2f')}{mark['theta_dyn']} | "
            f"{_pm(100 * r['d_gamma0'], 100 * r['d_gamma0_err'], '+.1f')}{mark['gamma0']} |")
    return lines


def verdict_lines(rows, reference):
    """The closing sentences: Pymunk against the reference, and the cost at equal error."""
    by = {r["setting"]: r for r in rows}
    p, ref = by["pymunk"], by[reference]

    def sig(r, key):
        e = r[f"d_{key}_err"]
        return f"{abs(r['d_' + key]) / e:.1f} σ" if e > 0 and math.isfinite(e) else "—"

    lines = [
        f"Reference: {reference}, the stiffest LAMMPS run on one rank (the smallest overlaps, "
        f"mean {ref['overlap_mean']:.2e} d, and the shortest step, {ref['dt_tau']:.3g} τ: the "
        "nearest to hard grains of all runs). Uncertainties: the replicas' time blocks "
        "combined (coarse_grain.combine); Δ: against the reference, both uncertainties in "
        f"quadrature; * marks |Δ| > {RESOLVED:g} of them.",
        "",
        f"Pymunk against soft spheres: θ_dyn {_pm(p['theta_dyn'], p['theta_dyn_err'], '.2f')}° "
        f"against {_pm(ref['theta_dyn'], ref['theta_dyn_err'], '.2f')}° "
        f"(Δ {_pm(p['d_theta_dyn'], p['d_theta_dyn_err'], '+.2f')}°, {sig(p, 'theta_dyn')}); "
        f"free surface {_pm(p['surface'], p['surface_err'], '.2f')}° against "
        f"{_pm(ref['surface'], ref['surface_err'], '.2f')}° ({sig(p, 'surface')}); "
        f"Γ0√(d/g) {_pm(p['gamma0'], p['gamma0_err'], '.4f')} against "
        f"{_pm(ref['gamma0'], ref['gamma0_err'], '.4f')} "
        f"(Δ {_pm(100 * p['d_gamma0'], 100 * p['d_gamma0_err'], '+.1f')} %, {sig(p, 'gamma0')}); "
        f"𝓡 {_pm(p['R_mean'], p['R_mean_err'], '.2f')} d against "
        f"{_pm(ref['R_mean'], ref['R_mean_err'], '.2f')} d.",
        "",
        f"Cost: Pymunk {p['wall_s_per_tau']:.3g} s per simulated τ, {reference} "
        f"{ref['wall_s_per_tau']:.3g} s (× {ref['wall_s_per_tau'] / p['wall_s_per_tau']:.0f}).",
    ]
    equal = [r for r in rows if r["engine"] == "lammps" and r["setting"] != reference
             and abs(r["d_theta_dyn"]) <= abs(p["d_theta_dyn"])
             and abs(r["d_gamma0"]) <= abs(p["d_gamma0"])]
    if equal:
        best = min(equal, key=lambda r: r["wall_s_per_tau"])
        lines.append(
            f"The cheapest LAMMPS run whose Δθ_dyn and ΔΓ0 are both within Pymunk's is "
            f"{best['setting']}, {best['wall_s_per_tau']:.3g} s/τ: "
            f"× {best['wall_s_per_tau'] / p['wall_s_per_tau']:.0f} Pymunk's cost for the same "
            "error (point estimates; see * for what is resolved).")
    else:
        lines.append("No LAMMPS run but the reference is within Pymunk's distance on both θ_dyn "
                     "and Γ0: at equal error the cost ratio is the reference's.")
    when = sorted(t for r in rows for t in r["simulated"])
    fresh = sum(sum(r["simulated_now"]) for r in rows)
    lines += ["", f"Timings: each replica's engine loop, timed by the session that ran it "
                  f"({when[0]} to {when[-1]}; {fresh} of {len(when)} replicas ran in the "
                  "invocation that wrote this table, the others came from its cache), on a "
                  "shared 2-core machine: ratios within this table are the figures to trust."]
    by_ranks = [r for r in rows if r["ranks"] > 1]
    for r in by_ranks:
        one = by.get(f"lammps-k{r['stiffness']:g}")
        if one is not None:
            lines.append(f"{r['ranks']} ranks at k_n = {r['stiffness']:g}: "
                         f"{r['grain_steps_per_s']:.3g} grain-steps/s against "
                         f"{one['grain_steps_per_s']:.3g} on one rank "
                         f"(× {r['grain_steps_per_s'] / one['grain_steps_per_s']:.2f}; a shared "
                         "2-core machine).")
    return lines


def persistence_lines(rows):
    """Each Pymunk run at another ``collision_persistence`` against the scene's own."""
    by = {r["setting"]: r for r in rows}
    own = by.get("pymunk")
    lines = []
    for r in rows:
        if own is None or not r["setting"].startswith("pymunk-p"):
            continue

        def one(key, label, spec, unit, k=1.0):     # k = 100: the Δ relative, in %
            star = " *" if r["p_resolved_" + key] else ""
            return (f"{label} {_pm(r[key], r[key + '_err'], spec)} against "
                    f"{_pm(own[key], own[key + '_err'], spec)} (Δ "
                    f"{_pm(k * r['p_' + key], k * r['p_' + key + '_err'], '+.2f')}{unit}{star})")

        lines.append(
            f"collision_persistence {r['persistence']} ({r['setting']}, {r['replicas']} "
            f"replicas) against the scene's {own['persistence']} (pymunk, {own['replicas']}): "
            + "; ".join([one("theta_dyn", "θ_dyn", ".2f", "°"),
                         one("surface", "free surface", ".2f", "°"),
                         one("gamma0", "Γ0√(d/g)", ".4f", " %", 100.0),
                         one("R_mean", "𝓡 (d)", ".2f", " %", 100.0)])
            + f"; * marks |Δ| > {RESOLVED:g} combined uncertainties (Γ0 and 𝓡 relative).")
    return lines


def next_step_lines(rows, reference):
    """What Pymunk against the reference is known to, and the replicas that would reach TARGET."""
    by = {r["setting"]: r for r in rows}
    p, ref = by["pymunk"], by[reference]
    lines = []
    for key, label, unit, k in (("theta_dyn", "θ_dyn", "°", 1.0), ("gamma0", "Γ0", " %", 100.0)):
        e, target = p[f"d_{key}_err"], TARGET[key]
        if not math.isfinite(e):
            continue
        if key == "gamma0":     # one replica's scatter of the relative difference
            s = (p[key + "_err"] / ref[key], p[key] * ref[key + "_err"] / ref[key] ** 2)
        else:
            s = (p[key + "_err"], ref[key + "_err"])
        have = (p["replicas"], ref["replicas"])
        sigma = tuple(si * math.sqrt(h) for si, h in zip(s, have))
        cost = (p["wall_s_per_run"], ref["wall_s_per_run"])
        if e <= target:
            lines.append(f"Pymunk − {reference} on {label}: known to ±{k * e:.2f}{unit} "
                         f"(target {k * target:g}{unit}): reached.")
            continue
        n = replicas_needed(sigma, cost, have, target)
        more = sum((ni - hi) * ci for ni, hi, ci in zip(n, have, cost)) / 3600.0
        lines.append(
            f"Pymunk − {reference} on {label}: known to ±{k * e:.2f}{unit} (target "
            f"{k * target:g}{unit}); one replica's scatter σ1 = {k * sigma[0]:.2f}{unit} "
            f"(Pymunk), {k * sigma[1]:.2f}{unit} ({reference}); the target at least cost: "
            f"{n[0]} Pymunk and {n[1]} {reference} replicas in all, "
            f"{more:.1f} core-hours more of engine time ({cost[0]:.0f} s and "
            f"{cost[1]:.0f} s a replica).")
    return lines


def _panel(ax, rows, key, k, unit, reference):
    import matplotlib.ticker
    markers = {("pymunk", 1): ("o", "C0", "Pymunk"), ("lammps", 1): ("s", "C1", "LAMMPS, 1 rank")}
    seen = set()
    for r in rows:
        m, c, label = markers.get((r["engine"], min(r["ranks"], 1)), ("s", "C1", "LAMMPS"))
        if r["ranks"] > 1:
            m, c, label = "^", "C2", f"LAMMPS, {r['ranks']} ranks"
        if r["setting"] == reference:
            c = "C3"
        x, y, e = r["wall_s_per_tau"], abs(r["d_" + key]) * k, r["d_" + key + "_err"] * k
        ax.errorbar(x, y, yerr=e if math.isfinite(e) else None, fmt=m, color=c, capsize=3,
                    label=None if label in seen else label)
        seen.add(label)
        ax.annotate(r["setting"].replace("lammps-", ""), (x, y), fontsize=7, xytext=(4, 3),
                    textcoords="offset points")
    ref = next(r for r in rows if r["setting"] == reference)
    noise = ref[key + "_err"] * (k / abs(ref[key]) if key == "gamma0" else k)
    if math.isfinite(noise):
        ax.axhline(RESOLVED * noise, color="C7", ls="--", lw=1,
                   label=f"{RESOLVED:g} × the reference's own uncertainty")
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())   # labels would overlap
    ax.set_ylim(bottom=0)
    ax.set_xlabel("wall time per simulated τ (s)")
    ax.set_ylabel(f"|Δ| from the reference ({unit})")
    ax.legend(fontsize=7)


def plot(rows, reference, path, scene_name):
    """|Δθ_dyn| and |ΔΓ0| from the reference against wall time per simulated τ."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    _panel(axes[0], rows, "theta_dyn", 1.0, "°", reference)
    axes[0].set_title("θ_dyn (interface)")
    _panel(axes[1], rows, "gamma0", 100.0, "%", reference)
    axes[1].set_title("Γ0 (relative)")
    fig.suptitle(f"{scene_name}: error against cost per engine (reference {reference}, red)")
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


# --------------------------------------------------------------------------- entry point
def run(args):
    from dem import write_atomic
    from runs.bench import provenance

    base, settings, reference, runs, out = plan(args)
    load0 = list(os.getloadavg())
    rows = []
    print(f"bench engines: {base.name}, {len(settings)} runs × {args.replicas} replicas "
          f"({args.pymunk_replicas} on Pymunk, {args.reference_replicas} for the reference), "
          f"cached in {runs}", flush=True)
    for s in settings:
        scene = setting_scene(base, s, args.quick, replicas_of(s, args, reference))
        rows.append(run_setting(scene, s, runs / s.name))
    add_errors(rows, reference)
    table = table_lines(rows, reference)
    notes = verdict_lines(rows, reference)
    notes += [""] + next_step_lines(rows, reference)
    extra = persistence_lines(rows)
    notes += [""] + extra if extra else []
    out.mkdir(parents=True, exist_ok=True)
    result = dict(scene=base.name, quick=bool(args.quick), replicas=args.replicas,
                  pymunk_replicas=args.pymunk_replicas,
                  reference_replicas=args.reference_replicas, target=TARGET,
                  schedule_tau=dict(settle=base.run.settle_time, warmup=base.run.warmup_time,
                                    record=base.run.record_time),
                  reference=reference,
                  reference_why="the stiffest LAMMPS run on one rank: the smallest overlaps and "
                                "the shortest step, the nearest to hard grains of all runs",
                  rows=rows, notes=notes, runs_directory=str(runs),
                  load_average=dict(start=load0, end=list(os.getloadavg())),
                  provenance=provenance("runs.bench.engines"))
    md = [f"Engines on {base.name} ({args.replicas} replicas per LAMMPS run, "
          f"{args.reference_replicas} for the reference, {args.pymunk_replicas} per Pymunk run; "
          f"{base.run.settle_time + base.run.warmup_time + base.run.record_time:g} τ per run of "
          f"which {base.run.record_time:g} τ recorded; uncertainties from the replicas' time "
          "blocks).", ""] + table + [""] + notes
    write_atomic(out / TABLE, lambda fh: fh.write(("\n".join(md) + "\n").encode()), binary=True)
    plot(rows, reference, out / FIGURE, base.name)
    path = write_result(out, RESULT, result)
    print("\n".join(table + [""] + notes))
    print(f"\nwrote {path}, {out / TABLE}, {out / FIGURE}")
    return 0


def main(argv=None):
    return run_module(sys.modules[__name__], argv)


if __name__ == "__main__":
    sys.exit(main())
