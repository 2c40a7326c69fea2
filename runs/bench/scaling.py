"""Scaling: LAMMPS drums of 10⁴ and 10⁵ grains on 1 and 2 ranks (timing only), and a 10⁶-grain projection.

Each size is the scene (default ``drum-small``'s grains, walls and stiffness) with
its drum widened to hold the number of grains asked for
(:func:`dem.scene.estimate_grain_count`), run on LAMMPS through ``avalanche
simulate --ranks N`` (a new process each, under ``mpiexec -n N`` for N > 1) for
``--warm`` steps at rest (the first steps: neighbour lists, LAMMPS' set-up) and then
``--steps`` timed steps with the drum turning (two frames, at their start and end).
The timed part is the record phase of the run's own log (``summary.json``
``phases``): its wall time and grain-steps per second. Set-up (building the grains,
the LAMMPS instance, Python's start) is the rest of the process's wall time.

What is timed is the packing the drum starts from: a jittered triangular lattice
filling its lower part (:func:`dem.drum.fill_positions`), grains 0.05 size_max
apart, falling under gravity. Its neighbour lists are those of a pile of the same
density, but few of its pairs touch yet, so a step may cost less than in a settled,
flowing pile. The projection therefore takes the smaller of two per-core rates: the
largest drum's first steps on one rank, and drum-small's whole runs on one rank at
the same stiffness (settled and flowing, frames and watchdog checks included) from
the stored ``bench engines`` result (another run: it is named in the result).

Strong scaling: at each size the speed-up t(1)/t(N) and the parallel efficiency
t(1)/(N·t(N)). Projection: the wall time of the bundled ``drum`` scene's schedule
(settle + warm-up + record, in τ) for a 10⁶-grain pile at the scene's stiffness,
on P cores of a cluster, with the assumptions written into the result
(:func:`projection`).

Runs are cached as :class:`runs.stages.Stage` records under ``--runs DIR`` (default
``out/bench/scaling/runs/``), so a rerun skips the finished ones. Results under
``--out`` (default ``out/bench/scaling/``): ``scaling.json``, ``scaling.md`` and the
figure ``scaling.png``; the stored ones, ``runs/bench/results/scaling/``, only with
``--out runs/bench/results/scaling --force``. ``--quick``: 2000 grains, 100 steps.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

from runs.bench import add_out_arguments, prepare_out, run_module, write_result
from runs.bench.engines import number_list, scene_toml

NAME = "scaling"
RESULT = "scaling.json"
TABLE = "scaling.md"
FIGURE = "scaling.png"
#: the cluster sizes (cores, one rank each) of the projection
CORES = (16, 64, 256)
#: the grains of the projected pile
TARGET_GRAINS = 1_000_000


def add_arguments(parser):
    from runs.argcheck import int_range

    parser.add_argument("--quick", action="store_true",
                        help="one drum of 2000 grains, 100 timed steps (the test's)")
    parser.add_argument("--scene", default="drum-small",
                        help="bundled drum name or TOML path whose grains are used (default "
                             "drum-small)")
    parser.add_argument("--sizes", type=number_list(int, 100, 10**7), default=None,
                        metavar="N,N,...", help="grain counts (default 10000,100000)")
    parser.add_argument("--ranks", type=number_list(int, 1, 64), default=[1, 2],
                        metavar="N,N,...", help="rank counts; 1 must be among them (default 1,2)")
    parser.add_argument("--steps", type=int_range(10, 10**6), default=None, metavar="N",
                        help="timed steps (default 300; --quick 100)")
    parser.add_argument("--warm", type=int_range(1, 10**6), default=100, metavar="N",
                        help="steps before the timed ones (default 100)")
    parser.add_argument("--runs", type=Path, default=None, metavar="DIR",
                        help="where the runs are cached (default out/bench/scaling/runs)")
    add_out_arguments(parser, NAME, RESULT)


def diameter_for(base, n):
    """The drum diameter (d) that holds about ``n`` grains at ``base``'s fill (to 0.1 d)."""
    from dem import estimate_grain_count

    D = base.drum.diameter_d * math.sqrt(n / estimate_grain_count(base))
    for _ in range(4):       # the count is ∝ D² up to the wall's layer: a few corrections
        D *= math.sqrt(n / estimate_grain_count(base.replace(drum={"diameter_d": D})))
    return round(D, 1)


def _step(scene):
    """The LAMMPS step (τ) of ``scene``, rounded only to its whole record time (< 1e-5)."""
    from dem import time_step

    return time_step(scene.replace(run={"record_interval": scene.run.record_time}))


def size_scene(base, n, steps, warm):
    """``base`` on LAMMPS, its drum holding ~``n`` grains, ``warm`` steps at rest and ``steps`` timed."""
    sc = base.replace(engine={"name": "lammps"}, drum={"diameter_d": diameter_for(base, n)},
                      run={"checkpoint_interval": 0.0, "replicas": 1})
    dt = _step(sc)
    return sc.replace(run={"settle_time": warm * dt, "warmup_time": 0.0,
                           "record_time": steps * dt, "record_interval": steps * dt})


def timed_stage(scene, ranks, directory):
    """A cached stage: ``avalanche simulate SCENE --ranks N`` in a new process; its timings."""
    import subprocess

    from runs.pipeline import _scene_settings
    from runs.stages import Stage

    def run(d):
        d = Path(d)
        d.mkdir(parents=True, exist_ok=True)
        path = d / f"{scene.name}.toml"
        path.write_text(scene_toml(scene))
        argv = [sys.executable, "-m", "runs.cli", "simulate", str(path), "-o", str(d),
                "--force", "--no-progress", "--ranks", str(ranks)]
        t0 = time.perf_counter()
        proc = subprocess.run(argv, capture_output=True, text=True)
        elapsed = time.perf_counter() - t0
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            raise RuntimeError(f"{' '.join(argv)} exited with {proc.returncode}: {tail}")
        s = json.loads((d / "summary.json").read_text())
        rec = s["phases"][-1]
        (d / "trajectory.h5").unlink(missing_ok=True)        # timing only: not kept
        return dict(n_grains=s["n_grains"], ranks=ranks, timed_steps=rec["steps"],
                    timed_wall_s=rec["wall_time_s"],
                    grain_steps_per_s=rec["grain_steps"] / rec["wall_time_s"],
                    loop_wall_s=s["wall_time"], process_wall_s=elapsed,
                    setup_s=elapsed - s["wall_time"], dt_tau=s["simulated_time_tau"] / s["steps"],
                    load_average=list(os.getloadavg()),
                    measured=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))

    return Stage("bench-scaling", Path(directory), dict(_scene_settings(scene), ranks=ranks),
                 ("summary.json",), run)


def stored_rate(stiffness):
    """(grain-steps/s, its source) of the stored ``bench engines`` whole runs on one rank at
    ``stiffness``; (None, None) when there is none."""
    from runs.bench import RESULTS

    path = RESULTS / "engines" / "engines.json"
    if not path.exists():
        return None, None
    res = json.loads(path.read_text())
    rows = [r for r in res["rows"] if r["engine"] == "lammps" and r["ranks"] == 1
            and r["stiffness"] == stiffness]
    if not rows:
        return None, None
    return (rows[0]["grain_steps_per_s"],
            f"runs/bench/results/engines/engines.json ({res['scene']}, {rows[0]['setting']}, "
            "whole runs)")


def projection(rows, base, stored):
    """The projected wall time of a 10⁶-grain pile on P cores, and the assumptions behind it."""
    from dem import load_scene
    from runs import scene_path

    big = max(r["n_grains"] for r in rows)
    one = next(r for r in rows if r["n_grains"] == big and r["ranks"] == 1)
    many = [r for r in rows if r["n_grains"] == big and r["ranks"] > 1]
    top = max(many, key=lambda r: r["ranks"]) if many else None
    eff = min(1.0, one["timed_wall_s"] / (top["ranks"] * top["timed_wall_s"])) if top else 1.0
    drum = load_scene(scene_path("drum"))
    schedule = drum.run.settle_time + drum.run.warmup_time + drum.run.record_time
    dt = _step(base.replace(engine={"name": "lammps"}))
    steps = schedule / dt
    stored_rate_, source = stored
    rate = min(one["grain_steps_per_s"], stored_rate_ or math.inf)      # per core
    grain_steps = TARGET_GRAINS * steps
    out = [dict(cores=P, grains_per_core=TARGET_GRAINS // P,
                wall_hours=grain_steps / (rate * eff * P) / 3600.0,
                core_hours=grain_steps / (rate * eff) / 3600.0) for P in CORES]
    assumptions = [
        f"the pile runs the bundled drum's schedule, {schedule:g} τ, at the scene's stiffness "
        f"({base.engine.stiffness:g} ρ·d²·g) and {base.engine.contact_steps} steps per contact: "
        f"dt = {dt:.3g} τ, {steps:.3g} steps, {grain_steps:.3g} grain-steps",
        f"one core steps {rate:.3g} grain-steps/s, the smaller of the {big}-grain drum's first "
        f"steps on one rank ({one['grain_steps_per_s']:.3g}) and "
        + (f"{source}: {stored_rate_:.3g}" if stored_rate_ else
           "(no stored bench engines result: the first steps alone, an optimistic rate)"),
        f"the parallel efficiency stays at {eff:.2f}, measured at {big} grains on "
        f"{top['ranks'] if top else 1} ranks (on this shared 2-core machine), out to P cores; it holds only while each core keeps a large block of grains "
        "(the communication grows with a block's perimeter, the work with its area), so the "
        "smaller blocks of the largest P are the least sure",
        "a cost per grain-step that does not grow with the number of grains beyond these sizes "
        "(the first steps on one rank: "
        + ", ".join(f"{r['grain_steps_per_s']:.3g} grain-steps/s at {r['n_grains']} grains"
                    for r in sorted(rows, key=lambda r: r["n_grains"]) if r["ranks"] == 1)
        + "), and no time for output, checkpoints or the coarse-graining",
        "the timed pile is a drum: a heap of as many grains (which LAMMPS builds too) adds "
        "the feed and the removal every 0.1 τ, not timed here",
    ]
    return dict(grains=TARGET_GRAINS, efficiency=eff, per_core_rate=rate, steps=steps,
                schedule_tau=schedule, cores=out, assumptions=assumptions)


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    sizes = sorted({r["n_grains"] for r in rows})
    ranks = sorted({r["ranks"] for r in rows})
    for k, n in enumerate(sizes):
        rs = sorted((r for r in rows if r["n_grains"] == n), key=lambda r: r["ranks"])
        t1 = next(r["timed_wall_s"] for r in rs if r["ranks"] == 1)
        axes[0].plot([r["ranks"] for r in rs], [t1 / r["timed_wall_s"] for r in rs], "o-",
                     color=f"C{k}", label=f"{n} grains")
        axes[1].plot([r["ranks"] for r in rs], [r["grain_steps_per_s"] / r["ranks"] for r in rs],
                     "o-", color=f"C{k}", label=f"{n} grains")
    axes[0].plot(ranks, ranks, "k--", lw=1, label="ideal")
    axes[0].set_xlabel("MPI ranks")
    axes[0].set_ylabel("speed-up t(1)/t(N)")
    axes[0].set_title("strong scaling (timed steps)")
    axes[1].set_xlabel("MPI ranks")
    axes[1].set_ylabel("grain-steps/s per rank")
    axes[1].set_ylim(bottom=0)
    for ax in axes:
        ax.set_xticks(ranks)
        ax.legend(fontsize=8)
    fig.suptitle("LAMMPS drum, first steps after set-up (a shared 2-core machine)")
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def table_lines(rows, proj):
    lines = ["| grains | ranks | dt (τ) | timed steps | timed wall (s) | grain-steps/s "
             "| speed-up | efficiency | set-up (s) | load (1 min) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        one = next(x for x in rows if x["n_grains"] == r["n_grains"] and x["ranks"] == 1)
        s = one["timed_wall_s"] / r["timed_wall_s"]
        lines.append(f"| {r['n_grains']} | {r['ranks']} | {r['dt_tau']:.3g} | {r['timed_steps']} "
                     f"| {r['timed_wall_s']:.2f} | {r['grain_steps_per_s']:.3g} | {s:.2f} "
                     f"| {s / r['ranks']:.2f} | {r['setup_s']:.1f} | {r['load_average'][0]:.1f} |")
    lines += ["", f"Projected: {proj['grains']:.0e} grains, the bundled drum's "
                  f"{proj['schedule_tau']:g} τ ({proj['steps']:.3g} steps):", "",
              "| cores | grains per core | wall (h) | core-hours |", "|---|---|---|---|"]
    lines += [f"| {c['cores']} | {c['grains_per_core']} | {c['wall_hours']:.3g} | "
              f"{c['core_hours']:.3g} |" for c in proj["cores"]]
    return lines + ["", "Assumptions:", ""] + [f"- {a}" for a in proj["assumptions"]]


def run(args):
    from dem import lammps_engine
    from dem import write_atomic
    from dem import SceneError
    from dem import load_scene
    from runs import scene_path
    from runs.argcheck import check_out_dir
    from runs.bench import provenance

    out = prepare_out(args, NAME, RESULT)
    runs = check_out_dir(Path(args.runs) if args.runs is not None
                         else Path("out") / "bench" / NAME / "runs")
    base = load_scene(scene_path(args.scene))
    if base.scene.kind != "drum":
        raise SceneError(f"{base.path}: scene.kind = {base.scene.kind!r}; bench scaling runs a drum")
    if 1 not in args.ranks:
        raise SceneError(f"--ranks {','.join(map(str, args.ranks))}: include 1 (the speed-up "
                         "is against one rank)")
    sizes = args.sizes or ([2000] if args.quick else [10_000, 100_000])
    steps = args.steps or (100 if args.quick else 300)
    plan = [(n, r) for n in sizes for r in args.ranks]
    scenes = {n: size_scene(base, n, steps, args.warm) for n in sizes}
    for sc in scenes.values():
        lammps_engine.check_scene(sc)
    lammps_engine.require_lammps(base.path)
    rows = []
    for n, r in plan:
        st = timed_stage(scenes[n], r, runs / f"n{n}-r{r}")
        ran, res = st.execute()
        rows.append(res)
        print(f"  {res['n_grains']} grains, {r} rank(s): {res['grain_steps_per_s']:.3g} "
              f"grain-steps/s ({'ran' if ran else 'cached'})", flush=True)
    proj = projection(rows, base, stored_rate(base.engine.stiffness))
    lines = [f"LAMMPS drums of {base.name}'s grains, {args.warm} steps at rest then {steps} "
             "timed steps, each size on 1 and more ranks (one process at a time). Load: the "
             "machine's 1-minute load average after each run (2 cores, shared): above 2, "
             "the ranks did not have a core each, and the speed-up is likely understated.", ""]
    lines += table_lines(rows, proj)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / TABLE, lambda fh: fh.write(("\n".join(lines) + "\n").encode()),
                 binary=True)
    plot(rows, out / FIGURE)
    path = write_result(out, RESULT, dict(scene=base.name, steps=steps, warm=args.warm,
                                          rows=rows, projection=proj, provenance=provenance(
                                              "runs.bench.scaling")))
    print("\n".join(lines))
    print(f"\nwrote {path}, {out / TABLE}, {out / FIGURE}")
    return 0


def main(argv=None):
    return run_module(sys.modules[__name__], argv)


if __name__ == "__main__":
    sys.exit(main())
