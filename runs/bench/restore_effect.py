"""What checkpoint restores do to the physics of the small open piles, over seeds.

A restore rebuilds Chipmunk's arrays in creation order; once grains were removed
the contact order then differs from the live run's, and the under-converged
solver's piles depend on that order. This measures, for seeds 1..N, with no
checkpoint and with one every ``--interval`` τ (and optionally at more solver
iterations):

- ``avalanche-small``, skips off: the free-surface angle of the stopped heap
  when it is tilted (``/parameters/geometry/pile_angle``);
- ``heap-small``: the mean surface angle over the record (column tops between
  0.2 L and 0.8 L) and the outflow rate.

Runs the watchdog stops are counted and left out of the means. With
``--drum``, also ``drum-small``'s regression figures (the whole chain) with a
checkpoint every ``--interval``, for the seeds of ``tests/regression/reference.json``,
against the stored means, which were made without checkpoints.

``python -m runs.bench.restore_effect [--seeds 8] [--interval 100] [--iterations 10 30]``
writes ``restore_effect.json`` and ``restore_effect.txt`` under ``--out`` (default
``out/bench/restore_effect/``; the stored results, ``runs/bench/results/restore_effect/``,
only with ``--out runs/bench/results/restore_effect --force``).
"""
from __future__ import annotations

import math
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from runs.argcheck import positive_float, positive_int
from runs.bench import add_out_arguments, prepare_out, run_module

NAME = "restore_effect"
RESULT = "restore_effect.json"


def _simulate(scene, tmp):
    """Run ``scene`` into a new directory; None if the watchdog stopped it."""
    import dem
    from dem import WatchdogError

    out = Path(tempfile.mkdtemp(dir=tmp))
    try:
        dem.simulate(scene, out, progress=False)
    except WatchdogError:
        return None
    return out


def _avalanche(seed, interval, iterations, tmp):
    from dem import TrajectoryReader
    from dem import load_scene
    from runs import SCENES

    sc = load_scene(SCENES / "avalanche-small.toml").replace(
        skips={"freeze": False, "sleep": False}, scene={"seed": seed},
        run={"checkpoint_interval": interval}, engine={"iterations": iterations})
    out = _simulate(sc, tmp)
    if out is None:
        return dict(rest_angle_deg=math.nan)
    with TrajectoryReader(out / "trajectory.h5") as tr:
        angle = math.degrees(tr.geometry["pile_angle"])
    shutil.rmtree(out)
    return dict(rest_angle_deg=angle)


def _heap(seed, interval, iterations, tmp):
    from dem import pile_surface_angle
    from dem import TrajectoryReader
    from dem import load_scene
    from runs import SCENES

    sc = load_scene(SCENES / "heap-small.toml").replace(
        scene={"seed": seed}, run={"checkpoint_interval": interval},
        engine={"iterations": iterations})
    out = _simulate(sc, tmp)
    if out is None:
        return dict(angle_deg=math.nan, outflow_per_s=math.nan)
    with TrajectoryReader(out / "trajectory.h5") as tr:
        L = tr.geometry["base_length"]
        angle = math.degrees(np.mean([pile_surface_angle(fr.position, fr.radius, 0.2 * L, 0.8 * L)
                                      for fr in tr.frames()]))
        t, removed = tr.observable("removed")
        rate = (removed[-1] - removed[0]) / (t[-1] - t[0])
    shutil.rmtree(out)
    return dict(angle_deg=angle, outflow_per_s=rate)


def _drum(seed, interval, tmp):
    from dem import load_scene
    from runs import SCENES
    from runs.pipeline import run_pipeline
    from runs.regression import figures_of

    sc = load_scene(SCENES / "drum-small.toml").replace(
        scene={"seed": seed}, run={"checkpoint_interval": interval})
    out = Path(tempfile.mkdtemp(dir=tmp)) / "drum-small"
    run_pipeline(sc, out, progress=False)
    figures = figures_of(out, "drum-small")
    shutil.rmtree(out.parent)
    return figures


def _drum_rows(args, tmp, pool):
    import json

    from runs.regression import REFERENCE

    ref = json.loads(Path(REFERENCE).read_text())["scenes"]["drum-small"]
    seeds = [int(k) for k in next(iter(ref.values()))["per_seed"]]
    futures = [pool.submit(_drum, seed, args.interval, tmp) for seed in seeds]
    per_seed = [f.result() for f in futures]
    rows, lines = [], ["", f"drum-small regression figures with a checkpoint every "
                           f"{args.interval:g} τ (seeds {seeds[0]}-{seeds[-1]}) against the "
                           "stored means (no checkpoint)",
                       f"{'figure':>24} {'with checkpoints':>18} {'stored':>18} {'z':>6}"]
    for name, stored in ref.items():
        v = np.array([p[name] for p in per_seed])
        m, sd = float(v.mean()), float(v.std(ddof=1))
        # the difference of two means of len(v) seeds, in its standard error
        z = (m - stored["mean"]) / (math.hypot(sd, stored["seed_std"]) / math.sqrt(len(v)))
        rows.append(dict(scene="drum-small", checkpoint_interval=args.interval, figure=name,
                         per_seed=v.tolist(), mean=m, seed_std=sd,
                         stored_mean=stored["mean"], stored_seed_std=stored["seed_std"], z=z))
        lines.append(f"{name:>24} {m:>9.4g} ± {sd:<6.2g} {stored['mean']:>9.4g} ± "
                     f"{stored['seed_std']:<6.2g} {z:>+6.2f}")
    return rows, lines


def add_arguments(parser):
    parser.add_argument("--seeds", type=positive_int, default=8, help="seeds 1..N (default 8)")
    parser.add_argument("--interval", type=positive_float, default=100.0,
                        help="checkpoint interval of the restored runs (τ, default 100)")
    parser.add_argument("--iterations", type=positive_int, nargs="+", default=[10],
                        help="solver iterations to compare at (default 10)")
    parser.add_argument("--drum", action="store_true",
                        help="also drum-small's regression figures with checkpoints (3 min)")
    parser.add_argument("--workers", type=positive_int, default=2,
                        help="worker processes (default 2)")
    add_out_arguments(parser, NAME, RESULT)


def run(args):
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    from dem import write_atomic
    from runs.stages import write_json_atomic

    out = prepare_out(args, NAME, RESULT)
    tmp = tempfile.mkdtemp(prefix="bench-restore-")
    cases = [(kind, it, ci, seed) for kind in ("avalanche-small", "heap-small")
             for it in args.iterations for ci in (0.0, args.interval)
             for seed in range(1, args.seeds + 1)]
    funcs = {"avalanche-small": _avalanche, "heap-small": _heap}
    results = {}
    with ProcessPoolExecutor(args.workers) as pool:
        futures = {c: pool.submit(funcs[c[0]], c[3], c[2], c[1], tmp) for c in cases}
        for c in tqdm(cases, unit="run", disable=None):
            results[c] = futures[c].result()
        drum_rows, drum_lines = _drum_rows(args, tmp, pool) if args.drum else ([], [])
    rows, lines = [], [f"Restores and the physics (seeds 1-{args.seeds}; mean ± seed std)"]
    lines.append(f"{'scene':>16} {'it':>3} {'checkpoint τ':>12} {'figure':>16} {'value':>16}")
    for kind in ("avalanche-small", "heap-small"):
        for it in args.iterations:
            for ci in (0.0, args.interval):
                per_seed = [results[(kind, it, ci, s)] for s in range(1, args.seeds + 1)]
                for name in per_seed[0]:
                    v = np.array([r[name] for r in per_seed])
                    ok = v[np.isfinite(v)]          # runs the watchdog stopped are left out
                    row = dict(scene=kind, iterations=it, checkpoint_interval=ci, figure=name,
                               per_seed=[x if math.isfinite(x) else None for x in v.tolist()],
                               mean=float(ok.mean()) if ok.size else math.nan,
                               seed_std=float(ok.std(ddof=1)) if ok.size > 1 else math.nan,
                               stopped=int(v.size - ok.size))
                    rows.append(row)
                    lines.append(f"{kind:>16} {it:>3} {ci or 'none':>12} {name:>16} "
                                 f"{row['mean']:>8.3g} ± {row['seed_std']:<6.2g}"
                                 + (f" ({row['stopped']} stopped by the watchdog)"
                                    if row["stopped"] else ""))
    rows += drum_rows
    lines += drum_lines
    text = "\n".join(lines)
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "restore_effect.txt", lambda fh: fh.write(text + "\n"))
    write_json_atomic(out / RESULT,                  # last: the result that --force guards
                      dict(command="python -m runs.bench.restore_effect " + " ".join(
                          [f"--seeds {args.seeds}", f"--interval {args.interval:g}",
                           "--iterations " + " ".join(map(str, args.iterations))]
                          + (["--drum"] if args.drum else [])), rows=rows))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


def main(argv=None):
    return run_module(sys.modules[__name__], argv)


if __name__ == "__main__":
    raise SystemExit(main())
