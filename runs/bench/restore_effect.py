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

Runs the watchdog stops are counted and left out of the means.

``python -m runs.bench.restore_effect [--seeds 8] [--interval 100] [--iterations 10 30]``
writes ``restore_effect.json`` and ``restore_effect.txt`` under ``--out``.
"""
from __future__ import annotations

import argparse
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "restore_effect"


def _simulate(scene, tmp):
    """Run ``scene`` into a new directory; None if the watchdog stopped it."""
    import dem
    from dem.errors import WatchdogError

    out = Path(tempfile.mkdtemp(dir=tmp))
    try:
        dem.simulate(scene, out, progress=False)
    except WatchdogError:
        return None
    return out


def _avalanche(seed, interval, iterations, tmp):
    from dem.h5md import TrajectoryReader
    from dem.scene import load_scene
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
    from dem.diagnostics import pile_surface_angle
    from dem.h5md import TrajectoryReader
    from dem.scene import load_scene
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


def add_arguments(parser):
    parser.add_argument("--seeds", type=int, default=8, help="seeds 1..N (default 8)")
    parser.add_argument("--interval", type=float, default=100.0,
                        help="checkpoint interval of the restored runs (τ, default 100)")
    parser.add_argument("--iterations", type=int, nargs="+", default=[10],
                        help="solver iterations to compare at (default 10)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results directory")


def run(args):
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    from runs.stages import write_json_atomic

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
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "restore_effect.json",
                      dict(command="python -m runs.bench.restore_effect " + " ".join(
                          [f"--seeds {args.seeds}", f"--interval {args.interval:g}",
                           "--iterations " + " ".join(map(str, args.iterations))]), rows=rows))
    (args.out / "restore_effect.txt").write_text(text + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
