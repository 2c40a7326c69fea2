"""``avalanche run [SCENE]``: the whole chain on one scene, ending with a table."""
from __future__ import annotations

from pathlib import Path

from runs import scene_path
from runs.argcheck import check_in_file, check_out_dir, positive_int, scheduler_address
from runs.kinds import kind_of


def register(subparsers):
    p = subparsers.add_parser(
        "run", help="simulate, coarse-grain, calibrate, solve the continuum model and compare",
        description="Run the whole chain on SCENE (default: the bundled drum): simulate → "
                    "coarse-grain → calibrate → continuum → compare; an incline (no continuum "
                    "counterpart): simulate → measure its flow (depth profiles, μ = τ/P and I "
                    "in the bulk, the stresses' exact balance, the stored law beside them). "
                    "Stages whose inputs, settings and the suite's version did not change are "
                    "skipped.")
    p.add_argument("scene", nargs="?", default="drum", metavar="SCENE",
                   help="scene file or bundled scene name (default: drum)")
    p.add_argument("-o", "--out", type=Path, help="output directory (default: out/<scene name>)")
    p.add_argument("--calibration", type=Path,
                   help="calibration.json from another run, used instead of this run's own")
    p.add_argument("--replicas", type=positive_int, metavar="N",
                   help="run N independent replicas (seeds SEED..SEED+N-1) in parallel and "
                        "combine them (default: the scene's run.replicas, 1 unless set)")
    p.add_argument("--workers", type=positive_int,
                   help="local worker processes for the replicas (default: min(N, CPUs))")
    p.add_argument("--scheduler", metavar="ADDRESS", type=scheduler_address,
                   help="run the replicas on a dask.distributed scheduler, e.g. tcp://host:8786 "
                        "(needs Dask: pip install -e '.[sweep]'; a single run runs here)")
    p.add_argument("--force", action="store_true", help="rerun every stage")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


#: what the chain's stages after the DEM read of each grain (coarse-graining: φ and u)
CHAIN_FIELDS = ("position", "velocity")


def check_chain_scene(scene):
    """Refuse, before any simulation, a scene the whole chain cannot run through.

    Coarse-graining (and an incline's measurement) needs the velocities (``run.fields``).
    """
    from dem import SceneError

    where = scene.path or "<scene>"
    missing = [f for f in CHAIN_FIELDS if f not in scene.run.fields]
    if missing:
        raise SceneError(f"{where}: run.fields = {list(scene.run.fields)}: avalanche run needs "
                         f"run.fields to include {', '.join(map(repr, missing))} (the "
                         "coarse-graining reads it); add it, or use avalanche simulate")


def run(args):
    import sys

    from dem import load_scene
    from runs.pipeline import run_pipeline

    check_out_dir(args.out)
    check_in_file(args.calibration, "calibration")
    scene = load_scene(scene_path(args.scene))
    if args.replicas is not None:
        scene = scene.replace(run={"replicas": args.replicas})
    check_chain_scene(scene)
    if not kind_of(scene).continuum:   # the incline: its flow measured
        return run_incline_chain(scene, args)
    if args.scheduler is not None and scene.run.replicas == 1:
        print(f"avalanche run: note: --scheduler {args.scheduler} is not used: a single run "
              "(run.replicas = 1) runs here; pass --replicas N to run N replicas there",
              file=sys.stderr)
    res = run_pipeline(scene, args.out, calibration=args.calibration, force=args.force,
                       progress=False if args.no_progress else None, workers=args.workers,
                       scheduler=args.scheduler)
    for name, ran in res.ran.items():
        print(f"{name:>13}: {'ran' if ran else 'skipped (up to date)'}")
    for r in res.replicas or ():
        done = [n for n, ran in r["ran"].items() if ran]
        print(f"  replica {r['replica']} (seed {r['seed']}): "
              + (f"ran {', '.join(done)}" if done else "skipped (up to date)"))
    print()
    print(res.table)
    print(f"\nresults in {res.out} ({res.wall_time:.1f} s)")
    return 0


def run_incline_chain(scene, args):
    """``avalanche run`` on an incline: simulate, then measure its flow (no continuum
    counterpart: the grains' rheology at one (θ, H); ``avalanche rheology`` runs the grid)."""
    from dem import SceneError
    from runs.incline import run_incline

    where = scene.path or "<scene>"
    if args.calibration is not None:
        raise SceneError(f"{where}: an incline is measured, not predicted: --calibration is "
                         "not used")
    if scene.run.replicas > 1:
        raise SceneError(f"{where}: an incline runs one seed (run.replicas = "
                         f"{scene.run.replicas}); its seeds over a grid of angles and "
                         "thicknesses are avalanche rheology --seeds N")
    res = run_incline(scene, args.out, force=args.force,
                      progress=False if args.no_progress else None)
    for name, ran in res.ran.items():
        print(f"{name:>13}: {'ran' if ran else 'skipped (up to date)'}")
    print()
    print(res.table)
    print(f"\nresults in {res.out} ({res.wall_time:.1f} s)")
    return 0
