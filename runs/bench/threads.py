"""Solver threads: grain-steps/s of a scene with Chipmunk's threaded space against one thread.

``engine.threads = 2`` runs Chipmunk's threaded ("hasty") space, which has only
the baseline contact solver, so three settings are timed, interleaved, each
``--repeat`` times on the whole scene (no checkpoints):

- ``1 auto``: one thread, Pymunk's vectorised solver (the suite's default);
- ``1 baseline``: one thread, the baseline solver;
- ``2 baseline``: the threaded space with two threads.

It also reports whether the repeats of a setting end bit-identical (their last
frames compared). Results: a terminal table and ``threads.json`` under
``--out`` (default ``out/bench/threads/``; the stored results, ``runs/bench/results/threads/``,
only with ``--out runs/bench/results/threads --force``). Both cores must be free.

    python -m runs.bench.threads [--scene drum] [--repeat 3]
"""
from __future__ import annotations

import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from runs.argcheck import positive_int
from runs.bench import add_out_arguments, command_line, prepare_out, run_module, write_result

SETTINGS = {
    "1 auto": dict(threads=1, solver="auto"),
    "1 baseline": dict(threads=1, solver="baseline"),
    "2 baseline": dict(threads=2, solver="baseline"),
}
NAME = "threads"
RESULT = "threads.json"


def add_arguments(parser):
    parser.add_argument("--scene", default="drum",
                        help="bundled scene name or TOML path (default drum, the main job's)")
    parser.add_argument("--repeat", type=positive_int, default=3, metavar="N",
                        help="runs per setting (median reported; default 3)")
    add_out_arguments(parser, NAME, RESULT)


def _one(scene, engine):
    import dem
    from dem import TrajectoryReader

    sc = scene.replace(engine=engine, run={"checkpoint_interval": 0.0})
    tmp = tempfile.mkdtemp(prefix="bench-threads-")
    try:
        t0 = time.perf_counter()
        r = dem.simulate(sc, tmp, progress=False)
        wall = time.perf_counter() - t0
        with TrajectoryReader(Path(tmp) / "trajectory.h5") as tr:
            last = tr.frame(-1).position.copy()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dict(wall_time_s=wall, grain_steps_per_s=r.grain_steps_per_second,
                grains=r.n_grains, steps=r.steps), last


def run(args):
    import numpy as np

    from dem import load_scene
    from runs import scene_path

    out = prepare_out(args, NAME, RESULT)
    scene = load_scene(scene_path(args.scene))
    rows, last = [], {k: [] for k in SETTINGS}
    for rep in range(args.repeat):
        for name, engine in SETTINGS.items():
            row, pos = _one(scene, engine)
            rows.append(dict(setting=name, repeat=rep, **row))
            last[name].append(pos)
            print(f"  {name:10s} run {rep + 1}: {row['wall_time_s']:6.1f} s "
                  f"{row['grain_steps_per_s']:9.3g} grain-steps/s", flush=True)
    base = statistics.median(r["grain_steps_per_s"] for r in rows if r["setting"] == "1 auto")
    table = []
    for name in SETTINGS:
        gs = statistics.median(r["grain_steps_per_s"] for r in rows if r["setting"] == name)
        same = all(np.array_equal(last[name][0], p) for p in last[name][1:])
        table.append(dict(setting=name, grain_steps_per_s=gs, ratio=gs / base,
                          repeats_bit_identical=same if args.repeat > 1 else None))
    print(f"\n{scene.name}, {rows[0]['grains']} grains, {rows[0]['steps']} steps")
    print(f"{'setting':10s} {'grain-steps/s':>13s} {'x 1 auto':>8s}  repeats identical")
    for t in table:
        print(f"{t['setting']:10s} {t['grain_steps_per_s']:13.3g} {t['ratio']:8.2f}  "
              f"{t['repeats_bit_identical']}")
    path = write_result(out, RESULT,
                        dict(command=command_line("runs.bench.threads"), scene=scene.name,
                             repeat=args.repeat, runs=rows, table=table))
    print(f"\nwrote {path}")
    return 0


def main(argv=None):
    return run_module(sys.modules[__name__], argv)


if __name__ == "__main__":
    sys.exit(main())
