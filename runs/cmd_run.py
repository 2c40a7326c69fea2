"""``avalanche run [SCENE]``: the whole chain on one scene, ending with a table."""
from __future__ import annotations

from pathlib import Path

from runs import scene_path
from runs.argcheck import check_out_dir


def register(subparsers):
    p = subparsers.add_parser(
        "run", help="simulate, coarse-grain, calibrate, solve the continuum model and compare",
        description="Run the whole chain on SCENE (default: the bundled drum): simulate → "
                    "coarse-grain → calibrate → continuum → compare. Stages whose inputs, "
                    "settings and the suite's version did not change are skipped.")
    p.add_argument("scene", nargs="?", default="drum", metavar="SCENE",
                   help="scene file or bundled scene name (default: drum)")
    p.add_argument("-o", "--out", type=Path, help="output directory (default: out/<scene name>)")
    p.add_argument("--calibration", type=Path,
                   help="calibration.json from another run, used instead of this run's own")
    p.add_argument("--force", action="store_true", help="rerun every stage")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args):
    from runs.pipeline import run_pipeline

    check_out_dir(args.out)
    res = run_pipeline(scene_path(args.scene), args.out, calibration=args.calibration,
                       force=args.force, progress=False if args.no_progress else None)
    for name, ran in res.ran.items():
        print(f"{name:>13}: {'ran' if ran else 'skipped (up to date)'}")
    print()
    print(res.table)
    print(f"\nresults in {res.out} ({res.wall_time:.1f} s)")
    return 0
