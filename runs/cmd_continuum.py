"""``avalanche continuum CASE [--calibration calibration.json] -o DIR``.

Runs one continuum case (drum, heap, closed-heap, avalanche, homogeneous, waves)
with the calibrated parameters and writes ``DIR/solution.h5`` (netCDF-4 compatible:
h, R, θ at the output times, with units) and ``DIR/solution.png`` (R(x) and h(x)
against the exact solution where one exists).
"""
from __future__ import annotations

#: the most output times (--times): each is a stored snapshot and a stop of the solver
MAX_TIMES = 1000


def register(subparsers):
    from runs.argcheck import float_range, int_range
    from continuum import CASES, DEFAULT_MODEL, DEFAULT_SCHEME, MODELS, RHEOLOGY_FITS, SCHEMES

    p = subparsers.add_parser(
        "continuum", help="solve a continuum case with one of the registered models",
        description=__doc__.splitlines()[0] + " Solve a case of the continuum models and "
        "write solution.h5 and solution.png.")
    p.add_argument("case", metavar="CASE", help="one of: " + ", ".join(CASES))
    p.add_argument("--calibration", metavar="JSON", default=None,
                   help="calibration.json from the coarse-graining stage (default: built-in "
                   "parameters, d = 2 mm, Gamma0 = 0.5 sqrt(g/d), theta_dyn = 25 deg)")
    p.add_argument("-o", "--out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--model", choices=list(MODELS), default=None,
                   help=f"continuum model, built in or plugged in through the entry points "
                   f"avalanche.continuum_models (default: {DEFAULT_MODEL}, the case's own for "
                   "waves)")
    p.add_argument("--rheology", metavar="JSON", default=None,
                   help="a model that reads the grains' law: rheology.json from "
                   "avalanche rheology (default: docs/rheology/rheology.json)")
    p.add_argument("--rheology-fit", choices=list(RHEOLOGY_FITS), default="mu_I",
                   help="a model that reads the grains' law: which mu(I) fit of the file "
                   "(default mu_I)")
    p.add_argument("--scheme", choices=list(SCHEMES), default=DEFAULT_SCHEME,
                   help=f"finite-volume scheme (default {DEFAULT_SCHEME})")
    p.add_argument("--cells", type=int, default=None, help="number of cells (default per case)")
    p.add_argument("--cfl", type=float, default=None,
                   help="CFL number in (0, 1], not above the scheme's limit (default 0.9 of it)")
    p.add_argument("--t-end", type=float, default=None, help="end time in s (default per case)")
    p.add_argument("--times", type=int_range(2, MAX_TIMES), default=6,
                   help=f"number of output times, 2 to {MAX_TIMES} (default 6)")
    p.add_argument("--small-slope", action="store_true",
                   help="use theta = dh/dx instead of arctan(dh/dx) (the exact solutions' form)")
    p.add_argument("--start", choices=["rest", "steady"], default=None,
                   help="drum only: start from rest or from the exact steady state (default: "
                   "steady when run to its steady state, rest with --t-end)")
    p.add_argument("--steady-tol", type=float_range(0, 1, lo_open=True), default=None,
                   help="drum only: run until the profile moves by less than this (relative "
                   "L1) within a window of 50/omega (default 0.005); the drum runs to its "
                   "steady state unless --t-end is given")
    g = p.add_argument_group(
        "geometry", "SI; default: for the drum, the DEM drum the calibration file was made "
        "on; else the case's defaults")
    g.add_argument("--length", type=float_range(0, lo_open=True), default=None, metavar="M",
                   help="the drum's chord half-length L, or the slope length of the other cases")
    g.add_argument("--omega", type=float_range(0, lo_open=True), default=None, metavar="RAD_S",
                   help="drum: rotation rate")
    g.add_argument("--froude", type=float_range(0, lo_open=True), default=None,
                   help="drum: Froude number omega^2 L/g (instead of --omega)")
    g.add_argument("--flux", type=float_range(0, lo_open=True), default=None, metavar="M2_S",
                   help="heap, closed-heap: bulk feed flux Q")
    g.add_argument("--dtheta-deg", type=float_range(0, lo_open=True), default=None,
                   help="avalanche, homogeneous: slope above the neutral angle (degrees)")
    p.add_argument("--force", action="store_true", help="overwrite an existing result in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import sys

    import numpy as np

    from continuum import ContinuumError, estimate_time, run_case
    from runs.argcheck import check_in_file, check_out_dir

    check_out_dir(args.out)  # a file in the way or an unwritable DIR: refused before solving
    check_in_file(args.calibration, "calibration")
    check_in_file(args.rheology, "rheology")
    from continuum import get_model, rheology_models

    reads_law = args.model is not None and get_model(args.model).RHEOLOGY
    if (args.rheology is not None or args.rheology_fit != "mu_I") and not reads_law:
        flag = "--rheology" if args.rheology is not None else "--rheology-fit"
        raise ContinuumError(f"{flag} is for --model {' or '.join(rheology_models())} only "
                             f"(got --model {args.model})")
    law = dict(rheology=args.rheology, rheology_fit=args.rheology_fit) if reads_law else {}
    geometry, source = case_geometry(args)
    if args.cells is not None and args.cells < 4:
        raise ContinuumError(f"--cells must be >= 4, got {args.cells}")
    if source:
        print(f"geometry from {source}: "
              + ", ".join(f"{k} = {v:.4g}" for k, v in geometry.items() if k != "start"))
    def build(**geo):   # refuses a grid that does not fit in memory, and implausible cases
        return plausible_case(args.case, args.calibration, model=args.model,
                              n_cells=args.cells, small_slope=args.small_slope,
                              t_end=args.t_end, n_out=args.times, **law, **geo)

    try:
        case = build(**geometry)
    except ContinuumError as exc:
        raise _flag_at_fault(args, geometry, build, exc) from None
    steady = "steady_window" in case.info and args.t_end is None
    seconds = max(estimate_time(case, scheme=args.scheme, cfl=args.cfl, steady=steady),
                  timed_estimate(case, scheme=args.scheme, cfl=args.cfl, steady=steady))
    if seconds > MAX_RUN_S:
        raise ContinuumError(
            f"this run would take about {_duration(seconds)} (extrapolated from its first "
            "steps), more than a day: use fewer --cells or a shorter --t-end")
    if seconds > LONG_RUN_S:
        print(f"avalanche continuum: warning: this run may take {_duration(seconds)}"
              f"{' or more (3 windows of the steady criterion)' if steady else ''}, "
              "extrapolated from its first steps; Ctrl-C stops it", file=sys.stderr)
    tol = {} if args.steady_tol is None else dict(steady_tol=args.steady_tol)
    res = run_case(case, args.out, force=args.force, scheme=args.scheme, cfl=args.cfl,
                   progress=not args.quiet, steady=steady, **tol)
    d = res.params.d
    print(f"{res.case}: {res.model}, {res.scheme}, {len(res.x)} cells, CFL {res.cfl:.3g}, "
          f"{res.steps} steps in {res.wall_time:.2f} s; t_end = {res.t[-1]:.4g} s")
    print(f"  R_max = {res.R[-1].max():.4g} m = {res.R[-1].max() / d:.3g} d; "
          f"mass budget error {res.mass_error:.2e} m^2")
    st = res.info.get("steady")
    when = "at t_end"
    if st:
        when = "at the steady state"
        print(f"  steady at t = {st['t']:.4g} s: the profile moved by {st['residual']:.2g} "
              f"(relative L1, < {st['tol']:g}) within its last {st['window']:.4g} s")
    if res.R_exact is not None:
        rel = res.l1_error("R") / float(np.sum(np.abs(res.R_exact[-1])) * res.dx)
        print(f"  L1 error {when}: R {res.l1_error('R'):.3e} m^2 ({rel:.2%} of the exact R), "
              f"h {res.l1_error('h'):.3e} m^2")
    else:
        print("  no exact solution for this case, model and slope form")
    print(f"  wrote {res.files['solution']} and {res.files['figure']}")
    return 0


#: wall time (s) of the timed probe of :func:`timed_estimate`
PROBE_WALL_S = 2.0
#: ... which stops earlier once it has run this fraction of the model time
PROBE_FRACTION = 0.02
#: steps of one batch of the probe (the wall clock is read between batches)
PROBE_STEPS = 500


def timed_estimate(case, *, scheme=None, cfl=None, steady=False, windows=3):
    """Seconds of wall time the run would take, from the model time a timed probe covers.

    :func:`continuum.estimate_time` extrapolates the first 20 steps' time step,
    which the μ(I) drum's shrinks by orders of magnitude as its layer starts to flow
    (7.6 s estimated for about 2 h); this probe runs the case itself for up to
    PROBE_WALL_S s of wall time (or PROBE_FRACTION of its model time) and extrapolates
    the model time it covered. Still a lower estimate when the step keeps shrinking.
    """
    import time

    from continuum import DEFAULT_SCHEME, make_solver

    solver = make_solver(case.model, case.params, case.boundary, scheme=scheme or DEFAULT_SCHEME,
                    cfl=cfl, small_slope=case.small_slope, source=case.source)
    t_end = windows * case.info["steady_window"] if steady else case.t_end
    state = case.initial.copy()
    solver.advance(state, t_end, max_steps=2)   # compile (the state is not advanced)
    t0, start = state.t, time.perf_counter()
    # in bounded batches of steps, toward at most PROBE_FRACTION of the model time: a batch
    # toward a far t_end (1e300 s) returns after its steps, not at t_end
    target = t0 + PROBE_FRACTION * (t_end - t0)
    while time.perf_counter() - start < PROBE_WALL_S and state.t < target:
        new = solver.advance(state, target, max_steps=PROBE_STEPS)
        if new.t <= state.t:
            break
        state = new
    wall = time.perf_counter() - start
    return 0.0 if state.t <= t0 else wall * (t_end - t0) / (state.t - t0)


#: a run estimated to take longer than this (s) is announced with its estimate
LONG_RUN_S = 60.0
#: and one estimated to take longer than this (s) is refused
MAX_RUN_S = 86400.0


def _duration(seconds):
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


#: a slope (or a drum's chord half-length) shorter than this many d holds no continuum
MIN_LENGTH_D = 5.0


def _implausible(message):
    """The ContinuumError of a case that builds but means nothing (its message says why
    plainly, so :func:`_flag_at_fault` keeps it)."""
    from continuum import ContinuumError

    exc = ContinuumError(message)
    exc.implausible = True
    return exc


def plausible_case(name, calibration, **kwargs):
    """:func:`continuum.build_case`, refused (ContinuumError) when the case has no
    meaning: a number that is not finite on the way (numpy's invalid and divide become
    errors, not warnings), a slope shorter than MIN_LENGTH_D d, or an exact rolling layer
    thicker than its pile is high."""
    import numpy as np

    from continuum import ContinuumError, build_case

    try:
        with np.errstate(invalid="raise", divide="raise"):
            case = build_case(name, calibration, **kwargs)
    except (FloatingPointError, ZeroDivisionError, OverflowError) as exc:
        raise ContinuumError(f"the case has no finite solution ({exc})") from None
    d, L = case.params.d, case.info.get("L")
    if L is not None and L < MIN_LENGTH_D * d:
        raise _implausible(f"a slope of {L / d:.3g} d holds no continuum (it needs at "
                           f"least {MIN_LENGTH_D:g} d)")
    if case.exact is not None:
        with np.errstate(all="ignore"):
            h, R = case.exact(case.grid.x, case.t_end)
        span = float(np.nanmax(h) - np.nanmin(h))
        if np.all(np.isfinite(R)) and np.all(np.isfinite(h)) and float(R.max()) > span:
            raise _implausible(f"its rolling layer (R_max = {R.max() / d:.3g} d) would be "
                               f"thicker than its pile is high ({span / d:.3g} d)")
    return case


#: why a geometry flag beyond its bound has no case (when the error there does not say it
#: plainly): (flag, too large) -> reason
BOUND_REASONS = {
    ("dtheta_deg", True): "θ_n + Δθ must stay below 90°",
    ("froude", True): "no steady layer (θ_n + ω·x/v_up reaches 90° at the chord's ends)",
    ("omega", True): "no steady layer (θ_n + ω·x/v_up reaches 90° at the chord's ends)",
    ("length", True): "no steady layer (the slope reaches 90° at the chord's ends)",
}


def _flag_at_fault(args, geometry, build, exc):
    """``exc`` as the error of the geometry flag that caused it, with its allowed range.

    A flag is at fault when the case builds without it; its bound is found by bisection
    (in log scale) between the given value and the nearest power-of-ten multiple of it
    with which the case builds. ``exc`` itself when no flag given is at fault.
    """
    import math

    from continuum import ContinuumError

    for flag, (key, _cases) in GEOMETRY_FLAGS.items():
        if getattr(args, flag) is None or key not in geometry:
            continue
        others = {k: v for k, v in geometry.items() if k != key}
        if not _builds(build, others):
            continue
        bad = float(geometry[key])
        good = next((bad * 10.0 ** (s * k) for k in range(1, 16) for s in (-1, 1)
                     if _builds(build, dict(others, **{key: bad * 10.0 ** (s * k)}))), None)
        if good is None:
            continue
        lo, hi = math.log(good), math.log(bad)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if _builds(build, dict(others, **{key: math.exp(mid)})):
                lo = mid
            else:
                hi = mid
        upper = good < bad
        bound = math.exp(lo)
        why = (str(exc).splitlines()[0] if getattr(exc, "implausible", False)
               else BOUND_REASONS.get((flag, upper)) or str(exc).splitlines()[0])
        shown = _round_inward(bound, upper)
        return ContinuumError(f"--{flag.replace('_', '-')} {bad:g}: {why}; allowed: "
                              f"{'<' if upper else '>='} {shown:.3g}")
    return exc


def _builds(build, geometry):
    from continuum import ContinuumError

    try:
        build(**geometry)
        return True
    except ContinuumError:
        return False


def _round_inward(x, upper):
    """``x`` to 3 significant digits, rounded into the allowed side (down for an upper bound)."""
    import math

    scale = 10.0 ** (math.floor(math.log10(abs(x))) - 2)
    return (math.floor if upper else math.ceil)(x / scale) * scale


#: geometry flag -> (builder keyword, cases it applies to)
GEOMETRY_FLAGS = {
    "length": ("L", ("drum", "heap", "closed-heap", "avalanche", "homogeneous", "waves")),
    "omega": ("omega", ("drum",)),
    "froude": ("froude", ("drum",)),
    "flux": ("Q", ("heap", "closed-heap")),
    "dtheta_deg": ("dtheta_deg", ("avalanche", "homogeneous")),
}


def case_geometry(args):
    """The case's geometry keywords from the flags, else from the calibration's scene.

    Returns (keywords, where they came from: a sentence, or None for the flags and the
    case's defaults). ContinuumError for a flag the case does not take.
    """
    from continuum import ContinuumError

    case = str(args.case).lower().replace("_", "-")
    given = {}
    for flag, (key, cases) in GEOMETRY_FLAGS.items():
        value = getattr(args, flag)
        if value is None:
            continue
        if case not in cases:
            raise ContinuumError(f"--{flag.replace('_', '-')} applies to "
                                 f"{', '.join(cases)}, not to {case!r}")
        given[key] = value
    if "omega" in given and "froude" in given:
        raise ContinuumError("give --omega or --froude, not both")
    if args.start is not None:
        if case != "drum":
            raise ContinuumError("--start applies to the drum case only")
        given["start"] = args.start
    if args.steady_tol is not None and case != "drum":
        raise ContinuumError("--steady-tol applies to the drum case only")
    source = None
    if args.calibration is not None and not (set(given) - {"start"}):
        scene = calibration_geometry(args.calibration, case)
        if scene:
            given.update(scene)
            source = f"the calibration's scene ({args.calibration})"
    return given, source


def calibration_geometry(path, case):
    """The drum case's geometry for the DEM drum a calibration file was made on (SI), or {}.

    ``method.scene_geometry`` of calibration.json (the coarse-grained fields' geometry)
    gives the drum's radius, fill fraction and ω, so the chord half-length L and ω. {}
    when the file does not say, or for another case or scene kind.
    """
    import json
    from pathlib import Path

    try:
        geo = json.loads(Path(path).read_text()).get("method", {}).get("scene_geometry") or {}
    except (OSError, ValueError, AttributeError):
        return {}  # the calibration's own loader gives the error
    if case != "drum" or geo.get("kind") != "drum":
        return {}
    from runs.kinds import drum_chord_half_length

    try:
        return dict(L=drum_chord_half_length(float(geo["drum_radius"]),
                                             float(geo["fill_fraction"])),
                    omega=float(geo["omega"]))
    except (KeyError, TypeError, ValueError):
        return {}
