"""``avalanche simulate SCENE -o DIR``: run a DEM scene and write its H5MD trajectory."""
from __future__ import annotations

import os
from pathlib import Path

from runs import scene_path
from runs.argcheck import check_out_dir, int_range

#: set in the processes that ``--ranks N`` starts under mpiexec
MPI_CHILD = "AVALANCHE_MPI_CHILD"


def register(subparsers):
    p = subparsers.add_parser(
        "simulate", help="run a DEM scene (drum, heap, avalanche) and write DIR/trajectory.h5",
        description="Run a DEM scene with Pymunk (or LAMMPS: --engine lammps) and write DIR/trajectory.h5 (H5MD 1.1) and "
                    "DIR/summary.json. SCENE is a TOML file or the name of a bundled scene "
                    "(drum, heap, avalanche, and their -small variants). A run writes "
                    "DIR/checkpoint.pickle every run.checkpoint_interval; a killed run goes on "
                    "with --resume DIR, the same, bit for bit, as if it had not stopped.")
    p.add_argument("scene", metavar="SCENE", nargs="?",
                   help="scene file or bundled scene name")
    p.add_argument("--from", dest="from_trajectory", metavar="TRAJECTORY",
                   help="reproduce the run that wrote TRAJECTORY, from the scene text, seed and "
                        "knobs it records (instead of SCENE)")
    p.add_argument("--resume", metavar="DIR",
                   help="continue the run killed or interrupted in DIR from its last checkpoint "
                        "(instead of SCENE; written every run.checkpoint_interval)")
    p.add_argument("-o", "--out", metavar="DIR", help="output directory")
    p.add_argument("--force", action="store_true",
                   help="start again over an existing trajectory or checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--engine", choices=("pymunk", "lammps"),
                   help="the DEM engine, instead of the scene's engine.name: pymunk (rigid "
                        "contacts) or lammps (soft spheres; pip install -e '.[lammps]')")
    p.add_argument("--ranks", type=int_range(1, 4096), default=1, metavar="N",
                   help="run LAMMPS on N MPI ranks: the command starts itself again under "
                        "mpiexec -n N (the mpiexec beside this Python, the mpich wheel's, or "
                        "on PATH); engine lammps only (default: 1, no mpiexec)")
    p.set_defaults(func=run)


def run(args):
    import sys

    import dem
    from dem import SceneError

    scene = None
    given = [x for x in (args.scene, args.from_trajectory, args.resume) if x is not None]
    if len(given) != 1:
        raise SceneError("give one of SCENE, --from TRAJECTORY or --resume DIR")
    if args.resume is not None:
        if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
            raise SceneError("--resume DIR writes into DIR: leave out -o")
        out = Path(args.resume)
    elif args.out is None:
        raise SceneError("give the output directory: -o DIR")
    else:
        out = check_out_dir(Path(args.out))
    if args.from_trajectory is not None:
        import pymunk

        from dem import TrajectoryReader
        from dem import load_scene_from_trajectory

        scene = load_scene_from_trajectory(args.from_trajectory)
        with TrajectoryReader(args.from_trajectory) as tr:
            recorded = tr.parameters.get("pymunk_version")
        if recorded and recorded != pymunk.version:
            print(f"avalanche simulate: warning: {args.from_trajectory} was made with Pymunk "
                  f"{recorded}, this is {pymunk.version}: the run will differ in detail",
                  file=sys.stderr)
    elif args.scene is not None:
        scene = scene_path(args.scene)
    if args.engine is not None:
        if args.resume is not None:
            raise SceneError("--resume DIR goes on with the engine of its run: leave out --engine")
        if not isinstance(scene, dem.Scene):
            scene = dem.load_scene(scene)
        if scene.engine.name != args.engine:
            scene = scene.replace(engine={"name": args.engine})
    if scene is not None and not isinstance(scene, dem.Scene):
        scene = dem.load_scene(scene)
    lammps = (scene.engine.name == "lammps" if scene is not None
              else _checkpoint_engine(out) == "lammps")
    if lammps:
        from dem import require_lammps

        require_lammps(scene.path if scene is not None else str(out))  # before any output
    if args.ranks > 1 and not os.environ.get(MPI_CHILD):
        if not lammps:
            raise SceneError(f"--ranks {args.ranks} runs LAMMPS under mpiexec: it needs "
                             "engine.name = 'lammps' (or --engine lammps)")
        return _under_mpiexec(args)
    progress = False if args.no_progress else None
    try:
        if args.resume is not None:
            result = dem.resume(out, progress=progress)
        else:
            result = dem.simulate(scene, out, force=args.force, progress=progress)
    except KeyboardInterrupt:
        print(f"avalanche simulate: {_interrupted_state(out)} {_how_to_go_on(out)}",
              file=sys.stderr)
        return 130
    if lammps:
        from dem import mpi_world

        if mpi_world()[0] != 0:
            return 0                    # under mpiexec, rank 0 speaks for all
    for line in result.summary_lines():
        print(line)
    return 0


def _checkpoint_engine(out):
    """The engine of the run whose checkpoint is in ``out`` (None when there is none)."""
    from dem import checkpoint

    try:
        return checkpoint.read_header(Path(out) / checkpoint.FILENAME).get("engine", "pymunk")
    except ValueError:
        return None


def _under_mpiexec(args):
    """Start this command again under ``mpiexec -n N``; its exit status is the command's."""
    import shutil
    import subprocess
    import sys

    from dem import SceneError

    here = str(Path(sys.executable).parent)
    launcher = shutil.which("mpiexec", path=here + os.pathsep + os.environ.get("PATH", ""))
    if launcher is None:
        raise SceneError(f"--ranks {args.ranks}: no mpiexec beside {sys.executable} or on PATH; "
                         "install the extra: pip install -e '.[lammps]' (the mpich wheel)")
    argv = [launcher, "-n", str(args.ranks), sys.executable, "-m", "runs.cli", "simulate"]
    if args.resume is not None:
        argv += ["--resume", str(args.resume)]
    else:
        argv += [args.scene] if args.scene is not None else ["--from", str(args.from_trajectory)]
        argv += ["-o", str(args.out)]
    argv += ["--force"] * args.force + ["--no-progress"] * args.no_progress
    if args.engine is not None:
        argv += ["--engine", args.engine]
    return subprocess.call(argv, env=dict(os.environ, **{MPI_CHILD: "1"}))


def _interrupted_state(out):
    """What an interrupted run left: a trajectory that reads up to its last frame, or none
    yet (interrupted while the scene was built, before the first recorded frame)."""
    traj = out / "trajectory.h5"
    if traj.is_file():
        return f"interrupted; {traj} is closed and reads up to its last frame."
    return "interrupted before recording (no trajectory.h5 yet)."


def _how_to_go_on(out):
    from dem import checkpoint

    path = out / checkpoint.FILENAME
    try:
        head = checkpoint.read_header(path)
    except ValueError:
        return "There is no checkpoint (run.checkpoint_interval = 0): rerun with --force."
    return (f"Continue it from its last checkpoint (t = {head.get('time_tau', float('nan')):.6g} "
            f"τ) with: avalanche simulate --resume {out}")
