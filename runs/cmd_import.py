"""``avalanche import DUMP --scene SCENE -o DIR``: a LAMMPS text dump becomes a suite trajectory."""
from __future__ import annotations

from pathlib import Path

from runs import scene_path
from runs.argcheck import check_in_file, check_out_dir, positive_float


def register(subparsers):
    p = subparsers.add_parser(
        "import", help="turn a LAMMPS text dump (dump custom) into DIR/trajectory.h5",
        description="Turn a LAMMPS text dump (dump custom with the columns id, radius or "
                    "diameter, x, y, vx, vy, omegaz; mass used when present) into "
                    "DIR/trajectory.h5, so that coarse-graining, calibration and comparison "
                    "run on it. The dump does not say what the grains are in: the scene gives "
                    "the geometry (the drum's centre, radius and rotation), d, the density and "
                    "g. Every snapshot must hold the same atoms (a drum).")
    p.add_argument("dump", type=Path, metavar="DUMP", help="LAMMPS text dump")
    p.add_argument("--scene", required=True, metavar="SCENE",
                   help="scene file or bundled scene name the dump was run from (geometry, "
                        "d, density, g, recorded fields)")
    p.add_argument("-o", "--out", required=True, type=Path, metavar="DIR",
                   help="output directory")
    p.add_argument("--units", choices=("grain", "si"), default="grain",
                   help="the dump's units: grain (d, τ = √(d/g), ρ·d³: LAMMPS units lj as the "
                        "suite's LAMMPS engine runs; default) or si")
    p.add_argument("--dt", type=positive_float, metavar="DT",
                   help="time per step in the dump's units, for snapshots without ITEM: TIME "
                        "(default: the suite's LAMMPS time step for the scene)")
    p.add_argument("--force", action="store_true", help="replace an existing trajectory")
    p.set_defaults(func=run)


def run(args):
    from dem import import_dump
    from dem import load_scene

    check_in_file(args.dump, "dump")
    scene = load_scene(scene_path(args.scene))
    out = check_out_dir(args.out)
    traj, n = import_dump(args.dump, scene, out, units=args.units, dt=args.dt, force=args.force)
    print(f"{traj}: {n} frames from {args.dump}")
    return 0
