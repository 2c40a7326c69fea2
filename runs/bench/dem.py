"""DEM drum: run time against error for grain count, time step, iterations and averaging time.

Three parts, measured in one run (so their ratios are comparable):

1. **Size**: wall time per simulated second and grain-steps per second for drums
   of about 500, 2000 and 8000 grains (default knobs).
2. **Knobs** (:mod:`runs.bench.knobs`): the default drum at several time steps,
   iteration counts, collision slops, biases and persistences, over several
   seeds each (in parallel, resumable), through the whole calibration: the bias
   of θ_dyn, the free-surface angle, Γ0, the layer thickness and φ_bulk against
   the most accurate setting (dt = 0.005 τ, 20 iterations), with its error from
   the seeds' standard errors, against CPU seconds per run. Writes
   ``bench_knobs.{json,txt,png}``; each finished (setting, seed) is kept under
   ``knobs_tasks/`` and skipped by a rerun.
3. **Averaging time**: the statistical error of the angle for shorter
   averaging windows, cut from the default setting's record, against their cost.
4. **Checkpoint**: the cost of one checkpoint (pickle, write, restore) for the
   drums of part 1, against Pymunk's own space pickling (quadratic in N), and
   what it adds to a run at the default ``run.checkpoint_interval``.

Writes ``bench_dem.json``, ``bench_dem.txt`` and ``bench_dem.png`` (run time
against error, with the lower envelope: the best setting for a budget) under
``--out``. The skips of the heap and avalanche scenes have their own benchmark,
``avalanche bench dem-skips``.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np


#: the parts of the benchmark (--parts)
PARTS = ("size", "knobs", "averaging", "checkpoint")


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true",
                        help="small drum and short runs (a couple of minutes)")
    from runs.bench import add_out_arguments

    add_out_arguments(parser, "dem", "bench_dem.json")
    from runs.bench import parts_type

    parser.add_argument("--parts", default=",".join(PARTS), type=parts_type(PARTS),
                        help="comma-separated parts to run (size, knobs, averaging, checkpoint)")
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="knobs: N (seeds 1..N) or a list of seeds (default 4; 2 with --quick); "
                             "finished tasks in DIR/knobs_tasks are kept, so more seeds extend "
                             "an earlier run (with --force)")
    parser.add_argument("--workers", type=int, default=2,
                        help="knobs: parallel runs (default 2)")
    parser.add_argument("--knob-settings", nargs="+", default=None, metavar="NAME",
                        help="knobs: only these settings (and the reference); names in "
                             "runs/bench/knobs.py")
    parser.add_argument("--report-only", action="store_true",
                        help="knobs: tabulate the finished tasks stored in DIR, run none (a "
                             "setting then has the seeds it has); no other part runs")


def _diameter_for(n, base):
    """Drum diameter (d) that holds about ``n`` grains at ``base``'s fill fraction."""
    from dem import estimate_grain_count

    n1 = estimate_grain_count(base.replace(drum={"diameter_d": 40.0}))
    return round(40.0 * math.sqrt(n / n1), 1)


def _measure(scene, tmp):
    """Run ``scene``; return wall time, throughput and per-frame angle/overlap (or the error)."""
    import dem
    from dem import free_surface_angle
    from dem import WatchdogError
    from dem import TrajectoryReader

    out = Path(tempfile.mkdtemp(dir=tmp))
    try:
        res = dem.simulate(scene, out, progress=False)
    except WatchdogError as exc:
        return dict(stopped=str(exc))
    with TrajectoryReader(res.trajectory) as tr:
        R, d = tr.geometry["radius"], tr.geometry["d"]
        angle = np.degrees([free_surface_angle(fr.position, fr.radius, (0.0, 0.0), R)
                            for fr in tr.frames()])
        _, overlap = tr.observable("max_overlap")
        times = (tr.times - tr.times[0]) / scene.tau
    return dict(wall_time=res.wall_time, n_grains=res.n_grains,
                grain_steps_per_s=res.grain_steps_per_second,
                wall_per_sim_s=res.wall_time_per_simulated_second,
                wall_per_tau=res.wall_time / res.simulated_time_tau,
                angle=angle, overlap=overlap / d, times=times, trajectory=res.trajectory)


def _checkpoint_cost(scene, tmp, pymunk_own=True):
    """Seconds to pickle, write and restore one checkpoint of ``scene`` after 40 τ of pouring."""
    import pickle

    from dem import checkpoint
    from dem import RunState, versions

    st = RunState(scene)
    st.setup.phases[0].start()
    for _ in range(int(round(40.0 / st.dt))):
        st.space.step(st.dt)
    t0 = time.perf_counter()
    payload = checkpoint.dumps(st)
    t1 = time.perf_counter()
    path = Path(tempfile.mkdtemp(dir=tmp)) / checkpoint.FILENAME
    checkpoint.save(path, payload, versions=versions())
    t2 = time.perf_counter()
    checkpoint.loads(checkpoint.load(path, versions())[1]).restored()
    t3 = time.perf_counter()
    row = dict(n_grains=st.slots.n_present, contacts=len(st.space._get_arbiters()),
               dump_s=t1 - t0, write_s=t2 - t1, restore_s=t3 - t2, total_s=t3 - t0,
               size_mb=len(payload) / 1e6)
    if pymunk_own:
        t0 = time.perf_counter()
        pickle.dumps(st.space, protocol=5)
        row["pymunk_dump_s"] = time.perf_counter() - t0
    return row


def run(args):
    from runs.stages import write_json_atomic
    from dem import load_scene
    from runs import SCENES

    parts = set(args.parts.split(","))
    if args.report_only:          # tabulates stored knobs tasks: nothing is simulated
        if "knobs" not in parts:
            from dem import DEMError

            raise DEMError(f"--report-only tabulates the knobs part; --parts {args.parts} "
                             "has none (give --parts knobs)")
        parts = {"knobs"}
    base = load_scene(SCENES / ("drum-small.toml" if args.quick else "drum.toml"))
    if "knobs" in parts:
        from runs.bench import knobs

        knobs.plan(args)   # a bad setting name or seed: the error before any work
    from runs.bench import prepare_out

    args.out = prepare_out(args, "dem", "bench_dem.json")
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="bench-dem-")
    report = dict(scene=str(base.path), quick=bool(args.quick), size=[], knobs=[], averaging=[],
                  checkpoint=[])
    lines = []
    t0 = time.perf_counter()

    if "size" in parts:
        sizes = (500, 2000) if args.quick else (500, 2000, 8000)
        lines.append("Size (default knobs; settle 30 τ, warm-up 20 τ, record 20 τ)")
        lines.append(f"{'N':>6} {'D/d':>6} {'wall/sim s':>11} {'grain-steps/s':>14}")
        for n in sizes:
            D = _diameter_for(n, base)
            sc = base.replace(drum={"diameter_d": D},
                              run={"settle_time": 30.0, "warmup_time": 20.0,
                                   "record_time": 20.0, "record_interval": 5.0})
            m = _measure(sc, tmp)
            row = dict(target=n, diameter_d=D, **{k: m.get(k) for k in
                       ("n_grains", "wall_time", "wall_per_sim_s", "grain_steps_per_s",
                        "stopped")})
            report["size"].append(row)
            lines.append(f"{m.get('n_grains', 0):>6} {D:>6.1f} {m.get('wall_per_sim_s', np.nan):>11.3g} "
                         f"{m.get('grain_steps_per_s', np.nan):>14.3g}")
            print(lines[-1], flush=True)

    record = base.run.record_time
    if "knobs" in parts:
        rows, knob_lines = knobs.run_knobs(args, base)
        report["knobs"] = rows
        lines.append("")
        lines += knob_lines

    default_run = None
    if "averaging" in parts:
        m = _measure(base, tmp)
        if "stopped" in m:
            lines.append(f"Averaging: the default drum was stopped by the watchdog: {m['stopped']}")
        else:
            default_run = m
    if default_run is not None:
        m = default_run
        wall_per_tau = m["wall_per_tau"]
        fixed = (base.run.settle_time + base.run.warmup_time) * wall_per_tau
        lines.append("")
        lines.append(f"Averaging time (dt = {base.engine.dt:g} τ; windows cut from its record; "
                     f"cost = settle + warm-up + window)")
        lines.append(f"{'window τ':>9} {'windows':>8} {'scatter °':>10} {'cost s':>7}")
        for T in (25, 50, 100, 250, 500, 1000):
            if T > record / 2 and T != record:
                continue
            edges = np.arange(0, record + 1e-9, T)
            means = [np.mean(m["angle"][(m["times"] >= a) & (m["times"] < b)])
                     for a, b in zip(edges[:-1], edges[1:])]
            means = np.array([v for v in means if np.isfinite(v)])
            scatter = float(np.std(means, ddof=1)) if len(means) > 1 else np.nan
            cost = fixed + T * wall_per_tau
            report["averaging"].append(dict(window_tau=T, windows=len(means),
                                            angle_scatter=scatter, cost=cost))
            lines.append(f"{T:>9g} {len(means):>8} {scatter:>10.2f} {cost:>7.1f}")
            print(lines[-1], flush=True)

    if "checkpoint" in parts:
        interval = base.run.checkpoint_interval or 500.0
        lines.append("")
        lines.append(f"Checkpoint (one pickle + write + restore after 40 τ of pouring; share of "
                     f"a run at one per {interval:g} τ, from part 1's wall time)")
        lines.append(f"{'N':>6} {'contacts':>8} {'total s':>8} {'dump s':>7} {'write s':>7} "
                     f"{'restore s':>9} {'MB':>6} {'Pymunk dump s':>13} {'share':>7}")
        sizes = (500, 2000) if args.quick else (500, 2000, 8000)
        wall_per_tau = {r["target"]: r["wall_time"] / 70.0 for r in report["size"]
                        if r.get("wall_time")}   # part 1 runs 70 τ
        for n in sizes:
            sc = base.replace(drum={"diameter_d": _diameter_for(n, base)})
            # Pymunk's own pickling takes 36 s at 8000 grains (measured): shown up to 2000
            row = dict(target=n, **_checkpoint_cost(sc, tmp, pymunk_own=n <= 2000))
            w = wall_per_tau.get(n)
            row["share"] = row["total_s"] / (row["total_s"] + interval * w) if w else None
            report["checkpoint"].append(row)
            share = f"{100 * row['share']:>6.2f}%" if row["share"] is not None else f"{'-':>7}"
            lines.append(f"{row['n_grains']:>6} {row['contacts']:>8} {row['total_s']:>8.3f} "
                         f"{row['dump_s']:>7.3f} {row['write_s']:>7.3f} {row['restore_s']:>9.3f} "
                         f"{row['size_mb']:>6.2f} {row.get('pymunk_dump_s', np.nan):>13.3f} "
                         f"{share}")
            print(lines[-1], flush=True)

    report["total_wall_time"] = time.perf_counter() - t0
    text = "\n".join(lines)
    print()
    print(text)
    write_json_atomic(args.out / "bench_dem.json", report)
    (args.out / "bench_dem.txt").write_text(text + "\n")
    if report["averaging"]:
        _plot(report, args.out / "bench_dem.png")
    print(f"\nwrote {args.out}/bench_dem.{{json,txt,png}} in {report['total_wall_time']:.0f} s")
    return 0


def _plot(report, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.bench.knobs import lower_front
    from runs.figures import save_figure_atomic

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    pts = []
    for r in report["averaging"]:
        if np.isfinite(r["angle_scatter"]):
            ax.plot(r["cost"], r["angle_scatter"], "s", color="C1")
            ax.annotate(f"{r['window_tau']:g} τ", (r["cost"], r["angle_scatter"]), fontsize=7,
                        xytext=(3, -9), textcoords="offset points")
            pts.append((r["cost"], r["angle_scatter"]))
    front = lower_front(pts)
    if front:
        ax.plot(*zip(*front), "-", color="k", lw=1, label="lower envelope")
    ax.plot([], [], "s", color="C1", label="averaging window: scatter")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("error on the free-surface angle (°)")
    ax.set_title("DEM drum: run time against error")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)
