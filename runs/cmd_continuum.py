"""``avalanche continuum CASE [--calibration calibration.json] -o DIR``.

Runs one continuum case (drum, heap, closed-heap, avalanche, homogeneous, waves)
with the calibrated parameters and writes ``DIR/solution.h5`` (netCDF-4 compatible:
h, R, θ at the output times, with units) and ``DIR/solution.png`` (R(x) and h(x)
against the exact solution where one exists).
"""
from __future__ import annotations


def register(subparsers):
    from continuum.cases import CASES
    from continuum.models import MODELS
    from continuum.solver import DEFAULT_SCHEME, SCHEMES

    p = subparsers.add_parser(
        "continuum", help="solve a continuum case (BCRE, saturated BCRE, Saint-Venant)",
        description=__doc__.splitlines()[0] + " Solve a case of the continuum models and "
        "write solution.h5 and solution.png.")
    p.add_argument("case", metavar="CASE", help="one of: " + ", ".join(CASES))
    p.add_argument("--calibration", metavar="JSON", default=None,
                   help="calibration.json from the coarse-graining stage (default: built-in "
                   "parameters, d = 2 mm, Gamma0 = 0.5 sqrt(g/d), theta_dyn = 25 deg)")
    p.add_argument("-o", "--out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--model", choices=list(MODELS), default=None,
                   help="continuum model (default: saint_venant; bcre_saturated for waves)")
    p.add_argument("--scheme", choices=list(SCHEMES), default=DEFAULT_SCHEME,
                   help=f"finite-volume scheme (default {DEFAULT_SCHEME})")
    p.add_argument("--cells", type=int, default=None, help="number of cells (default per case)")
    p.add_argument("--cfl", type=float, default=None,
                   help="CFL number in (0, 1], not above the scheme's limit (default 0.9 of it)")
    p.add_argument("--t-end", type=float, default=None, help="end time in s (default per case)")
    p.add_argument("--times", type=int, default=6, help="number of output times (default 6)")
    p.add_argument("--small-slope", action="store_true",
                   help="use theta = dh/dx instead of arctan(dh/dx) (the exact solutions' form)")
    p.add_argument("--start", choices=["rest", "steady"], default=None,
                   help="drum only: start from rest (default) or from the exact steady state")
    p.add_argument("--force", action="store_true", help="overwrite an existing result in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from continuum.errors import ContinuumError
    from continuum.runner import run_case
    from runs.argcheck import check_out_dir

    check_out_dir(args.out)  # a file in the way or an unwritable DIR: refused before solving
    geometry = {}
    if args.start is not None:
        if args.case != "drum":
            raise ContinuumError("--start applies to the drum case only")
        geometry["start"] = args.start
    if args.cells is not None and args.cells < 4:
        raise ContinuumError(f"--cells must be >= 4, got {args.cells}")
    res = run_case(args.case, args.out, args.calibration, force=args.force, model=args.model,
                   scheme=args.scheme, n_cells=args.cells, cfl=args.cfl,
                   small_slope=args.small_slope, t_end=args.t_end, n_out=args.times,
                   progress=not args.quiet, **geometry)
    d = res.params.d
    print(f"{res.case}: {res.model}, {res.scheme}, {len(res.x)} cells, CFL {res.cfl:.3g}, "
          f"{res.steps} steps in {res.wall_time:.2f} s; t_end = {res.t[-1]:.4g} s")
    print(f"  R_max = {res.R[-1].max():.4g} m = {res.R[-1].max() / d:.3g} d; "
          f"mass budget error {res.mass_error:.2e} m^2")
    if res.R_exact is not None:
        print(f"  L1 error at t_end: R {res.l1_error('R'):.3e} m^2, h {res.l1_error('h'):.3e} m^2"
              + ("" if res.small_slope or res.case != "waves" else ""))
    else:
        print("  no exact solution for this case, model and slope form")
    print(f"  wrote {res.files['solution']} and {res.files['figure']}")
    return 0
