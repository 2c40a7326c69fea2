"""``avalanche coarse-grain TRAJECTORY -o DIR`` and ``avalanche calibrate DIR``."""
from __future__ import annotations

from pathlib import Path

from runs.argcheck import check_out_dir, finite_float, fraction, positive_float, positive_int


def _kernels():
    """The kernel shapes (coarse_grain.DEFAULT_WIDTH_D has one width for each; the package
    is light, its numba kernels are not loaded for the parser)."""
    from coarse_grain import DEFAULT_WIDTH_D

    return list(DEFAULT_WIDTH_D)


def register(subparsers):
    p = subparsers.add_parser(
        "coarse-grain", help="coarse-grain a trajectory into DIR/fields.h5",
        description="Coarse-grain an H5MD trajectory on a regular (x, z) grid in the fixed "
                    "frame (kernel fields φ, ρ, u, σ; free surface, interface, h, R, θ per "
                    "frame) and write DIR/fields.h5 (netCDF-4) and DIR/fields.png.")
    p.add_argument("trajectory", metavar="TRAJECTORY", help="trajectory.h5 (H5MD)")
    p.add_argument("-o", "--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--kernel", choices=_kernels(), default="gaussian",
                   help="kernel shape (default: gaussian, cut at 3 w)")
    p.add_argument("--width", type=positive_float, default=None, metavar="W_IN_D",
                   help="kernel width in grain diameters (default: 0.5 gaussian, 1.5 lucy)")
    p.add_argument("--spacing", type=positive_float, default=0.25, metavar="DX_IN_D",
                   help="grid spacing in grain diameters (default: 0.25)")
    p.add_argument("--window", type=finite_float, nargs=2, default=None, metavar=("T0", "T1"),
                   help="time window averaged over, in s (default: the whole record)")
    p.add_argument("--stride", type=positive_int, default=1, help="use every N-th frame (default: 1)")
    p.add_argument("--blocks", type=positive_int, default=4,
                   help="time blocks for the uncertainties (default: 4)")
    p.add_argument("--interface", choices=["fit", "threshold"], default="fit",
                   help="interface definition for h, R per frame (default: fit)")
    p.add_argument("--snapshots", type=positive_int, default=200, metavar="N",
                   help="at most N frames keep their own fields in fields.h5 (the means use "
                        "every frame; default: 200)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_coarse_grain)

    c = subparsers.add_parser(
        "calibrate", help="calibrate Γ0, θ_dyn, μ_dyn from DIR/fields.h5",
        description="Fit the velocity profiles of DIR/fields.h5 in the tangent frame and "
                    "write DIR/calibration.json (Γ0, θ_dyn, μ_dyn, Γ, v_up, θ_n with "
                    "uncertainties from time blocks) and the figures profile.png, h_R.png.")
    c.add_argument("directory", metavar="DIR", help="output directory of coarse-grain")
    c.add_argument("--interface", choices=["fit", "threshold"], default="fit",
                   help="interface definition (default: fit, the zero of the linear fit)")
    c.add_argument("--band", type=fraction, nargs=2, default=(0.2, 0.8), metavar=("LO", "HI"),
                   help="fitted speed band, fractions of the largest speed (default: 0.2 0.8)")
    c.add_argument("--profiles", type=positive_int, default=5,
                   help="number of profile positions along the slope (default: 5)")
    c.add_argument("--force", action="store_true", help="overwrite existing outputs")
    c.set_defaults(func=run_calibrate)


def run_coarse_grain(args):
    import coarse_grain

    from dem import TrajectoryReader

    check_out_dir(args.out)
    if Path(args.trajectory).exists():
        with TrajectoryReader(args.trajectory) as tr:   # no guessing of d or of the frame
            tr.require_geometry()
    cg = coarse_grain.coarse_grain_trajectory(
        args.trajectory, args.out, kernel=args.kernel, width_d=args.width,
        spacing_d=args.spacing, window=args.window, stride=args.stride, n_blocks=args.blocks,
        interface=args.interface, max_snapshots=args.snapshots, force=args.force,
        progress=not args.no_progress)
    m = cg.fields.method
    print(f"{args.out}/fields.h5: {m['n_frames']} frames in {m['time_window_s'][0]:.4g}–"
          f"{m['time_window_s'][1]:.4g} s, grid {m['grid_shape_zx'][1]} x {m['grid_shape_zx'][0]}"
          f" (dx = {m['grid_spacing_d']:g} d), {m['kernel']} w = {m['kernel_width_d']:g} d, "
          f"{cg.cg_seconds:.2f} s")
    return 0


def fields_header(fields_file):
    """(grid columns, geometry) of a fields.h5, or (None, None) if it cannot be read (the
    calibration's own reader then says why)."""
    import json

    import h5netcdf

    try:
        with h5netcdf.File(fields_file, "r") as f:
            return int(f.dimensions["x"].size), json.loads(f.attrs["geometry"])
    except (OSError, KeyError, ValueError, TypeError):
        return None, None


def run_calibrate(args):
    import coarse_grain
    from coarse_grain import CoarseGrainError

    directory = Path(args.directory)
    if directory.is_dir():
        check_out_dir(directory)    # calibration.json goes there: writable, before any fit
        fields_file = directory / coarse_grain.FIELDS_FILE
        n_x, geometry = fields_header(fields_file)
        if isinstance(geometry, dict) and geometry.get("kind") == "unknown":
            raise CoarseGrainError(f"{fields_file}: coarse-grained from a trajectory without "
                                   "/parameters/geometry (d guessed from the radii, no drum "
                                   "rotation): not calibrated; coarse-grain a trajectory "
                                   "with its parameters")
        if n_x is not None and args.profiles > n_x:
            raise CoarseGrainError(f"--profiles {args.profiles}: more profile positions than "
                                   f"the {n_x} grid columns of {directory / coarse_grain.FIELDS_FILE}; "
                                   f"allowed: 1..{n_x}")
    cal = coarse_grain.calibrate_directory(args.directory, interface=args.interface,
                                           band=tuple(args.band), n_profiles=args.profiles,
                                           force=args.force)
    print(f"{args.directory}/calibration.json ({cal.method['interface_definition']} interface, "
          f"fit R² ≥ {cal.method['fit_r2_min']:.3f}):")
    for key, (v, u, unit) in cal.values.items():
        unc = "n/a" if u != u else f"{u:.3g}"
        print(f"  {key:22s} {v:12.5g} ± {unc:8s} {unit}")
    return 0
