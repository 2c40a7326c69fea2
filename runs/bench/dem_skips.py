"""Skips of the open-pile DEM scenes (heap, avalanche): wall time and grain-steps/s with each skip on and off.

For each scene (``heap.toml``, ``avalanche.toml``: L = 100 d, about 20 d deep on
average; ``--quick``: the ``-small`` scenes) the benchmark runs

- ``all on``: both skips (deep grains frozen into the base, sleeping), with
  the scene's thresholds (``heap.toml`` itself switches freezing off: this
  benchmark is why);
- ``no freeze``, ``no sleep``: one skip off;
- ``all off``: neither;
- ``contacts``: all off, and the contact forces recorded every frame
  (``run.stresses``: the skip "collect contacts only when asked", measured by
  its cost);

each with ``--repeat`` timing runs, and ``all on`` and ``all off`` with each
of ``--seeds`` (medians of grain-steps/s over all the runs of a variant) to measure the run-to-run scatter of the
observables against which the change a skip makes is judged: the free-surface
angle (relative to gravity, mean over the record for the heap, at the end for
the avalanche: its final slope) and the outflow (grains per second leaving at
the foot while recording; for the avalanche, grains lost after the tilt).

Speed is compared as grain-steps per second, by the wall clock and by the
process CPU time (the latter is less disturbed by other jobs on a shared
machine), (the same number of steps of
different lengths of chaotic runs: a heap reaches its steady state at a
different time with each setting, so raw wall times of whole runs differ for
reasons that are not the skip); the wall time of each run is reported too.

Results: a terminal table, ``dem_skips.json`` and ``dem_skips.png`` under
``--out`` (default ``out/bench/dem_skips/``; the stored results,
``runs/bench/results/dem_skips/``, only with ``--out runs/bench/results/dem_skips --force``). Run one benchmark at a time: the
timings assume an otherwise idle core.

    python -m runs.bench.dem_skips [--quick] [--repeat N] [--seeds 1 2 3] [--variants ...]
"""
from __future__ import annotations

import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

from runs.argcheck import nonnegative_int, positive_float, positive_int
from runs.bench import add_out_arguments, command_line, prepare_out, run_module, write_result

VARIANTS = {
    "all on": {"skips": {"freeze": True, "sleep": True}},
    "no freeze": {"skips": {"freeze": False}},
    "no sleep": {"skips": {"freeze": True, "sleep": False}},
    "all off": {"skips": {"freeze": False, "sleep": False}},
    "contacts": {"skips": {"freeze": False, "sleep": False}, "run": {"stresses": True}},
}
NAME = "dem_skips"
RESULT = "dem_skips.json"


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true",
                        help="the -small scenes (L = 30 d), one seed pair: a minute or two")
    parser.add_argument("--repeat", type=positive_int, default=1, metavar="N",
                        help="timing runs per variant (median reported; default 1)")
    parser.add_argument("--seeds", type=nonnegative_int, nargs="+", default=None, metavar="SEED",
                        help="seeds of the scatter runs (default 1 2 3; --quick 1 2)")
    parser.add_argument("--scenes", nargs="+", default=["heap", "avalanche"],
                        choices=["heap", "avalanche"], help="which scenes")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS),
                        metavar="VARIANT",
                        help="which variants to time (default all; 'all on' and 'all off' are "
                             "always run, with every seed)")
    parser.add_argument("--heap-record-time", type=positive_float, default=200.0, metavar="TAU",
                        help="record time of the heap runs (τ; default 200, the scene says 1000)")
    parser.add_argument("--heap-build-time", type=positive_float, default=600.0, metavar="TAU",
                        help="longest build of the heap runs (τ; default 600, the scene says "
                             "3000; the build ends earlier at steady state)")
    add_out_arguments(parser, NAME, RESULT)


def _scene(name, quick, heap_record_time, seed, changes, heap_build_time=None):
    from dem import load_scene
    from runs import SCENES

    scene = load_scene(SCENES / f"{name}{'-small' if quick else ''}.toml")
    merged = {"scene": {"seed": seed}}
    if name == "heap" and not quick:
        merged["run"] = {"record_time": heap_record_time}
        if heap_build_time is not None:
            merged["heap"] = {"max_build_time": heap_build_time}
    for table, kv in changes.items():
        merged.setdefault(table, {}).update(kv)
    return scene.replace(**merged)


def _observables(path):
    """Free-surface angle (rad, relative to gravity) and outflow of a finished run."""
    import numpy as np

    from dem import count_rate, pile_surface_angle
    from dem import TrajectoryReader

    with TrajectoryReader(path) as tr:
        geo = tr.geometry
        L, a = geo["base_length"], geo.get("gravity_angle", 0.0)
        t, removed = tr.observable("removed")
        if geo["kind"] == "heap":
            angles = [pile_surface_angle(f.position, f.radius, 0.15 * L, 0.85 * L) - a
                      for f in tr.frames()]
            return dict(angle=float(np.nanmean(angles)), outflow=count_rate(t, removed),
                        outflow_unit="grains/s", feed=geo["feed_rate"])
        fr = tr.frame(-1)
        tf, frozen = tr.observable("frozen")
        early = tf <= tf[0] + 10.0 * math.sqrt(geo["d"] / geo["g"])
        return dict(frozen_at_tilt=int(frozen[0]), frozen_min_10tau=int(frozen[early].min()),
                    present_at_tilt=int(tr.observable("present")[1][0]),angle=pile_surface_angle(fr.position, fr.radius, 0.15 * L, 0.85 * L) - a,
                    outflow=float(removed[-1] - removed[0]), outflow_unit="grains",
                    duration=float(t[-1] - t[0]))


def _rest_analysis(path, freeze_speed, rest_time, bin_d=2.0):
    """What freezing could give at most, read from the recorded frames of a run without skips.

    A grain-frame is *freezable* when the grain was slower than ``freeze_speed``
    (√(g·d), the freezer's speed ``|v| + |ω|·r``) in that frame and in every
    frame of the ``rest_time`` (τ) before it. The frames sample the speed once
    per interval and the freezer also asks for depth and distance to moving
    grains, so the freezable fraction f bounds what the freezer can take out of
    the solver from above. If a frozen grain cost nothing and a step cost in
    proportion to its dynamic grains, the skip would run ``1/(1 - f)`` times as
    fast (``speedup_bound``: an estimate, not a strict bound, since the deep,
    denser grains have more contacts than the average). Also returned: the median speed per depth bin below the free
    surface (``bin_d`` d; middle 70 % of the base and never within 6 d of the
    wall, where the grains falling in the feed zone would be taken for the
    surface), and the depth below which two thirds of those grains lie (what a
    ×3 would have to freeze).
    """
    import numpy as np

    from dem import TrajectoryReader
    from dem import surface_depth

    with TrajectoryReader(path) as tr:
        geo = tr.geometry
        d, L = geo["d"], geo["base_length"]
        v_unit = math.sqrt(geo["g"] * d)
        frames = list(tr.frames())
    if len(frames) < 2:
        raise ValueError(f"{path}: fewer than two frames, no rest can be measured")
    interval = (frames[1].time - frames[0].time) / math.sqrt(d / geo["g"])
    need = max(1, int(math.ceil(rest_time / interval - 1e-9))) + 1   # frames slow in a row
    still_run = np.zeros(0, dtype=np.int64)
    freezable = total = 0
    depths, speeds = [], []
    for f in frames:
        ang = f.angular_velocity if f.angular_velocity is not None else 0.0
        speed = (np.hypot(f.velocity[:, 0], f.velocity[:, 1]) + np.abs(ang) * f.radius) / v_unit
        if f.id.max(initial=-1) >= len(still_run):
            still_run = np.concatenate([still_run, np.zeros(f.id.max() + 1 - len(still_run),
                                                             dtype=np.int64)])
        slow = speed < freeze_speed
        run = np.where(slow, still_run[f.id] + 1, 0)
        keep = np.zeros(len(still_run), dtype=bool)
        keep[f.id] = True
        still_run[~keep] = 0                      # a grain that left starts again
        still_run[f.id] = run
        freezable += int((run >= need).sum())
        total += len(f.id)
        depth = surface_depth(f.position / d, f.radius / d)
        mid = (f.position[:, 0] > 0.15 * L) & (f.position[:, 0] < min(0.85 * L, L - 6 * d))
        depths.append(depth[mid])
        speeds.append(speed[mid])
    depth, speed = np.concatenate(depths), np.concatenate(speeds)
    edges = np.arange(0.0, np.nanmax(depth) + bin_d, bin_d)
    k = np.digitize(depth, edges) - 1
    profile = [dict(depth_d=float(edges[i] + 0.5 * bin_d),
                    median_speed=float(np.median(speed[k == i])),
                    p90_speed=float(np.percentile(speed[k == i], 90)), count=int((k == i).sum()))
               for i in range(len(edges) - 1) if (k == i).sum() >= 20]
    frac = freezable / max(total, 1)
    return dict(freeze_speed=freeze_speed, rest_time_tau=rest_time, frames=len(frames),
                freezable_fraction=frac, speedup_bound=1.0 / max(1.0 - frac, 1e-12),
                depth_for_x3_d=float(np.quantile(depth, 1.0 / 3.0)), profile=profile)


def _one(name, variant, seed, args):
    import dem

    scene = _scene(name, args.quick, args.heap_record_time, seed, VARIANTS[variant],
                   args.heap_build_time)
    with tempfile.TemporaryDirectory(prefix="dem-skips-") as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        r = dem.simulate(scene, tmp, progress=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        obs = _observables(Path(tmp) / "trajectory.h5")
        if name == "heap" and variant == "all off":
            obs["rest"] = _rest_analysis(Path(tmp) / "trajectory.h5", scene.skips.freeze_speed,
                                         scene.skips.freeze_rest_time)
    grain_steps = r.grain_steps_per_second * r.wall_time
    row = dict(scene=name, variant=variant, seed=seed, wall_time_s=wall, cpu_time_s=cpu,
               steps=r.steps, grains=r.n_grains, grain_steps_per_s=r.grain_steps_per_second,
               grain_steps_per_cpu_s=grain_steps / max(cpu, 1e-9),
               simulated_time_tau=r.simulated_time_tau,
               phases={p["name"]: dict(time_tau=p["time_tau"], wall_time_s=p["wall_time_s"],
                                       grain_steps=p["grain_steps"]) for p in r.phases},
               **obs)
    print(f"  {name:9s} {variant:9s} seed {seed}: {wall:7.1f} s  "
          f"{r.grain_steps_per_second:9.3g} grain-steps/s  angle "
          f"{math.degrees(obs['angle']):5.2f}°  outflow {obs['outflow']:.4g} {obs['outflow_unit']}",
          flush=True)
    return row


def _table(rows, seeds):
    """Summaries per scene and variant: medians, ratios to 'all off', changes against scatter."""
    out = []
    for name in dict.fromkeys(r["scene"] for r in rows):
        rs = [r for r in rows if r["scene"] == name]
        off_seeds = [r for r in rs if r["variant"] == "all off"]
        scatter = {}
        for key in ("angle", "outflow"):
            vals = [r[key] for r in off_seeds if r["seed"] in seeds]
            on_vals = [r[key] for r in rs if r["variant"] == "all on" and r["seed"] in seeds]
            scatter[key] = statistics.stdev(vals) if len(vals) > 1 else math.nan
            scatter[key + "_on_mean"] = statistics.fmean(on_vals) if on_vals else math.nan
            scatter[key + "_off_mean"] = statistics.fmean(vals) if vals else math.nan
        seed0 = seeds[0]
        base = [r for r in rs if r["variant"] == "all off" and r["seed"] == seed0]
        # medians over every run of a variant (repeats and seeds: grain-steps/s of one
        # scene do not depend on the seed beyond the timing noise)
        base_gs = statistics.median(r["grain_steps_per_s"] for r in off_seeds)
        base_one = base[0]["grain_steps_per_s"]
        for variant in VARIANTS:
            v = [r for r in rs if r["variant"] == variant and r["seed"] == seed0]
            if not v:
                continue
            gs = statistics.median(r["grain_steps_per_s"] for r in rs if r["variant"] == variant)
            gc = statistics.median(r["grain_steps_per_cpu_s"] for r in rs
                                   if r["variant"] == variant)
            base_gc = statistics.median(r["grain_steps_per_cpu_s"] for r in off_seeds)
            out.append(dict(
                scene=name, variant=variant,
                runs=sum(1 for r in rs if r["variant"] == variant),
                wall_time_s=statistics.median(r["wall_time_s"] for r in v),
                grain_steps_per_s=gs, speedup_median=gs / base_gs,
                cpu_time_s=statistics.median(r["cpu_time_s"] for r in v),
                grain_steps_per_cpu_s=gc, cpu_speedup_median=gc / base_gc,
                speedup_one_run=v[0]["grain_steps_per_s"] / base_one,
                d_angle_deg=math.degrees(v[0]["angle"] - base[0]["angle"]),
                d_outflow=v[0]["outflow"] - base[0]["outflow"],
                seed_scatter_angle_deg=math.degrees(scatter["angle"]),
                seed_scatter_outflow=scatter["outflow"],
                on_minus_off_mean_angle_deg=math.degrees(scatter["angle_on_mean"]
                                                         - scatter["angle_off_mean"]),
                on_minus_off_mean_outflow=scatter["outflow_on_mean"] - scatter["outflow_off_mean"],
                outflow_unit=v[0]["outflow_unit"],
                phase_speedup=_phase_speedups(rs, variant), phase_wall_share=_phase_shares(v[0]),
                **_bound(rs, variant)))
    return out


def _phase_gs(row, phase):
    p = row["phases"].get(phase)
    return p["grain_steps"] / max(p["wall_time_s"], 1e-9) if p else math.nan


def _phase_speedups(rows, variant):
    """Per phase: median grain-steps/s of ``variant`` over that of 'all off' (all runs)."""
    out = {}
    for phase in rows[0]["phases"]:
        on = [_phase_gs(r, phase) for r in rows if r["variant"] == variant]
        off = [_phase_gs(r, phase) for r in rows if r["variant"] == "all off"]
        out[phase] = statistics.median(on) / statistics.median(off)
    return out


def _phase_shares(row):
    total = sum(p["wall_time_s"] for p in row["phases"].values())
    return {k: p["wall_time_s"] / max(total, 1e-9) for k, p in row["phases"].items()}


def _bound(rows, variant):
    """The freezing bound of the 'all off' runs (heap only), median over seeds."""
    rest = [r["rest"] for r in rows if r["variant"] == "all off" and "rest" in r]
    if variant != "all on" or not rest:
        return {}
    return dict(freezable_fraction=statistics.median(x["freezable_fraction"] for x in rest),
                speedup_bound=statistics.median(x["speedup_bound"] for x in rest),
                depth_for_x3_d=statistics.median(x["depth_for_x3_d"] for x in rest))


def _print(table, file=sys.stdout):
    head = (f"{'scene':9s} {'variant':9s} {'wall s':>8s} {'grain-steps/s':>13s} "
            f"{'x median':>8s} {'x 1 run':>7s} {'x cpu':>6s} {'dθ °':>6s} {'±seeds':>6s} "
            f"{'d outflow':>10s} {'±seeds':>8s}")
    print(head, file=file)
    print("-" * len(head), file=file)
    for t in table:
        print(f"{t['scene']:9s} {t['variant']:9s} {t['wall_time_s']:8.1f} "
              f"{t['grain_steps_per_s']:13.3g} {t['speedup_median']:8.2f} "
              f"{t['speedup_one_run']:7.2f} {t['cpu_speedup_median']:6.2f} {t['d_angle_deg']:6.2f} "
              f"{t['seed_scatter_angle_deg']:6.2f} {t['d_outflow']:10.3g} "
              f"{t['seed_scatter_outflow']:8.3g}", file=file)
    print("x median: median grain-steps/s (wall clock) over that of 'all off'; x 1 run: seed "
          "1 only; x cpu: the same with process CPU time (less sensitive to other jobs on "
          "the machine); dθ, d outflow: this variant minus "
          "'all off' (same seed); ±seeds: standard deviation of 'all off' over the seeds. "
          "Outflow: grains/s (heap), grains lost after the tilt (avalanche).", file=file)
    print(file=file)
    for t in table:
        if t["variant"] != "all on":
            continue
        parts = ", ".join(f"{k} ×{t['phase_speedup'][k]:.2f} ({100 * share:.0f} % of the "
                          f"wall time)" for k, share in t["phase_wall_share"].items())
        print(f"{t['scene']}, all on, by phase: {parts}", file=file)
        if "speedup_bound" in t:
            print(f"{t['scene']}: {100 * t['freezable_fraction']:.0f} % of the grain-frames of "
                  f"'all off' rest long enough to be frozen: about ×{t['speedup_bound']:.2f} "
                  f"if a step costs in proportion to its dynamic grains, in which ×3 would "
                  f"need every grain deeper than "
                  f"{t['depth_for_x3_d']:.1f} d frozen", file=file)


def _plot(table, rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(t["scene"] for t in table))
    fig, axes = plt.subplots(3, len(scenes), figsize=(5.5 * len(scenes), 10.5), squeeze=False)
    for j, name in enumerate(scenes):
        ts = [t for t in table if t["scene"] == name]
        labels = [t["variant"] for t in ts]
        ax = axes[0, j]
        ax.bar(labels, [t["speedup_median"] for t in ts], color="tab:blue")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.axhline(3.0, color="tab:red", lw=0.8, ls="--", label="target ×3")
        ax.set_ylabel("grain-steps/s ÷ all off")
        ax.set_title(name)
        ax.legend()
        ax = axes[1, j]
        sc = ts[0]["seed_scatter_angle_deg"]
        ax.bar(labels, [t["d_angle_deg"] for t in ts], color="tab:green", zorder=2)
        if math.isfinite(sc):
            ax.axhspan(-sc, sc, color="0.85", label="± seed scatter", zorder=0)
        ax.set_ylabel("change of the surface angle (°)")
        ax.legend()
        for a in axes[:2, j]:
            a.tick_params(axis="x", rotation=30)
        ax = axes[2, j]
        rest = [r for r in rows if r["scene"] == name and "rest" in r]
        if rest:          # the heap: where the grains rest, from the runs without skips
            for r in rest:
                prof = r["rest"]["profile"]
                ax.semilogy([q["depth_d"] for q in prof], [q["median_speed"] for q in prof],
                            marker=".", label=f"median, seed {r['seed']}")
            ax.axhline(rest[0]["rest"]["freeze_speed"], color="tab:red", ls="--",
                       label="freeze speed")
            on = [t for t in ts if "depth_for_x3_d" in t]
            if on:
                ax.axvline(on[0]["depth_for_x3_d"], color="k", ls=":",
                           label="×3 needs all deeper frozen")
            ax.set_xlabel("depth below the free surface (d)")
            ax.set_ylabel("speed, all off (√(g d))")
            ax.legend(fontsize=8)
        else:             # where the wall time goes, phase by phase (first seed)
            bottom = {}
            for t in ts:
                v = [r for r in rows if r["scene"] == name and r["variant"] == t["variant"]][0]
                b = 0.0
                for i, (k, ph) in enumerate(v["phases"].items()):
                    ax.bar(t["variant"], ph["wall_time_s"], bottom=b, color=f"C{i}",
                           label=k if not bottom else None)
                    b += ph["wall_time_s"]
                bottom[t["variant"]] = b
            ax.set_ylabel(f"wall time, seed {rows[0]['seed']} (s)")
            ax.legend(fontsize=8)
            ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args):
    seeds = args.seeds or ([1, 2] if args.quick else [1, 2, 3])
    out = prepare_out(args, NAME, RESULT)
    rows = []
    t0 = time.perf_counter()
    for name in args.scenes:
        variants = [v for v in VARIANTS if v in args.variants or v in ("all on", "all off")]
        for variant in variants:
            for _ in range(max(1, args.repeat)):
                rows.append(_one(name, variant, seeds[0], args))
        for seed in seeds[1:]:
            for variant in ("all on", "all off"):
                rows.append(_one(name, variant, seed, args))
    table = _table(rows, seeds)
    print()
    _print(table)
    command = command_line("runs.bench.dem_skips")
    result = dict(command=command, quick=args.quick, repeat=args.repeat, seeds=seeds,
                  heap_record_time_tau=args.heap_record_time,
                  heap_build_time_tau=args.heap_build_time, runs=rows, table=table,
                  total_wall_time_s=time.perf_counter() - t0)
    out.mkdir(parents=True, exist_ok=True)
    _plot(table, rows, out / "dem_skips.png")
    path = write_result(out, RESULT, result)       # last: the result that --force guards
    print(f"\nwrote {path} and {out / 'dem_skips.png'}")
    return 0


def main(argv=None):
    return run_module(sys.modules[__name__], argv)


if __name__ == "__main__":
    sys.exit(main())
