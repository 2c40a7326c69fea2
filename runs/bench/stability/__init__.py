"""Stability map: DEM time step and iterations to the watchdog stop; continuum CFL, grids, extremes.

DEM (``drum-small`` and ``avalanche-small``, shortened records): the time step is
raised at the default iterations, and the iterations lowered at the default time
step, each scan stopping at the first run the watchdog stops
(:class:`dem.errors.WatchdogError`); a few combined points follow, among them
dt = 0.0025 τ to check that the reference is itself converged. Near the limit a
stop is a rare event (one overlap spike in a long run), so the last stable time
step is re-run with two more seeds, stepping down until every seed runs through:
the robust limit. The full-size ``drum`` and ``avalanche`` are then run (shortened)
at the small scenes' limits, watchdog only. Every run that finishes gives three
observables:

* the free-surface angle (°): the drum's per-frame
  :func:`dem.diagnostics.free_surface_angle`, mean and block error
  (:func:`dem.diagnostics.block_stats`, 5 blocks); the avalanche's final surface
  angle with its tilted gravity (:func:`dem.diagnostics.pile_surface_angle` on
  0.15-0.85 L of the last frame);
* Γ0·√(d/g) from :func:`coarse_grain.coarse_grain_trajectory` and
  :func:`coarse_grain.calibrate_directory` (its uncertainty from time blocks);
  a :class:`coarse_grain.errors.CoarseGrainError` is recorded as "no value";
* the grain overlap: the mean of the ``max_overlap`` observable (d), block error.

The converged value of each is the finest setting (dt = 0.005 τ, 20 iterations),
averaged over seeds (three for the drum, five for the avalanche, a single
transient); the statistical error of one run is the larger of its block error
and the seed scatter (a block error misses the slow drift between seeds). A
setting leaves the converged value when |value − converged| > 5 % of the
converged value; the mark says whether that difference is also larger than twice
the combined statistical error (``*``: a real departure) or not (``~``: within
the scatter of a finite run).

Continuum (the Saint-Venant avalanche on 200 cells, small slopes, against the
exact solution of :mod:`continuum.analytic`), for each scheme: the CFL number from
0.1 to beyond the scheme's limit (the solver refuses it; a probe then runs past
the check to show what the limit protects against), grids of 25 to 6400 cells,
and parameter extremes (Γ0 ×0.1 and ×10, θ_dyn 5° and 60°, very thin and very
thick R, a heap fed much faster than the default). Stable: it finishes, finite,
R ≥ 0, mass h + R conserved to 1e-9; accurate: L1 error of R ≤ 5 % of ‖R_exact‖₁.

Writes ``stability.json``, ``stability.txt``, ``stability.png`` and
``README-section.md`` under ``--out`` (default ``out/bench/stability/``; the stored
results, ``runs/bench/results/stability/``, only with ``--out runs/bench/results/stability
--force``).
The full map takes about 20 minutes on 2 cores, ``--quick`` about 4.

The code: :mod:`~runs.bench.stability.dem_part` (the DEM map),
:mod:`~runs.bench.stability.continuum_part` (the continuum map), both importing
:mod:`~runs.bench.stability.report` (the tolerances, tables, figure and files they
share); this module is the command (``avalanche bench stability``, or
``python -m runs.bench.stability``).
"""
from __future__ import annotations

import math
import sys
import tempfile
import time

from runs.bench import add_out_arguments, prepare_out, provenance, run_module
from runs.bench.stability.continuum_part import continuum_map, continuum_point, extremes
from runs.bench.stability.dem_part import (FULL_SIZE, Plan, converged, deviation, full_size_check,
                                           measure, plans, scan_scene)
from runs.bench.stability.dem_part import _limits  # noqa: F401 (the tests read it here)
from runs.bench.stability.report import (N_SIGMA, NAME, OBSERVABLES, RESULT, TOL, _publish,
                                         continuum_lines, dem_lines, full_size_lines, obs_limits,
                                         readme_section)

def add_arguments(parser):
    parser.add_argument("--quick", action="store_true",
                        help="fewer points and shorter records (about 4 minutes)")
    add_out_arguments(parser, NAME, RESULT)
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite the tables, figure and README section from --out's "
                             "stability.json without running anything (it rewrites DIR: "
                             "needs --force)")
    parser.add_argument("--parts", default=",".join(PARTS), type=_parts,
                        help="comma-separated parts to run (drum, avalanche, full-size: the "
                             "full drum and avalanche at the small scenes' limits, continuum)")


#: the parts of the map (--parts)
PARTS = ("drum", "avalanche", "full-size", "continuum")


def _parts(text):
    """argparse type of --parts: comma-separated names of :data:`PARTS`."""
    from runs.bench import parts_type

    return parts_type(PARTS)(text)


def run(args):
    out = prepare_out(args, NAME, RESULT)
    if args.report_only:
        import json
        report = json.loads((out / RESULT).read_text(), parse_constant=lambda c: math.nan)
        return _publish(report, out)
    parts = set(args.parts.split(","))
    t0 = time.perf_counter()
    report = dict(quick=bool(args.quick), tolerance=TOL, n_sigma=N_SIGMA, dem=[],
                  provenance=provenance("runs.bench.stability"))
    with tempfile.TemporaryDirectory(prefix="bench-stability-") as tmp:
        for plan in plans(args.quick):
            if plan.scene.split("-")[0] not in parts:
                continue
            print(f"{plan.scene}:", flush=True)
            report["dem"].append(scan_scene(plan, tmp, log=lambda s: print(s, flush=True)))
        if not args.quick and "full-size" in parts:
            report["full_size"] = []
            for name, small, changes in FULL_SIZE:
                part = next((p for p in report["dem"] if p["scene"] == small), None)
                if part is None:
                    continue
                lim = part["limits"]
                dts = [part["default"]["dt"]] + [v for v in (lim["dt_last_stable"],
                                                             lim["dt_first_stopped"]) if v]
                print(f"{name} (full size, watchdog only):", flush=True)
                report["full_size"] += full_size_check(name, list(dict.fromkeys(dts)), changes,
                                                       tmp, log=lambda s: print(s, flush=True))
    if "continuum" in parts:
        print("continuum:", flush=True)
        report["continuum"] = continuum_map(args.quick, log=lambda s: print(s, flush=True))
    report["total_wall_time"] = time.perf_counter() - t0
    return _publish(report, out)


def main(argv=None):
    """``python -m runs.bench.stability [options]``: the same as ``avalanche bench stability``."""
    return run_module(sys.modules[__name__], argv)


__all__ = ["FULL_SIZE", "NAME", "N_SIGMA", "OBSERVABLES", "PARTS", "Plan", "RESULT", "TOL",
           "add_arguments", "continuum_lines", "continuum_map", "continuum_point", "converged",
           "dem_lines", "deviation", "extremes", "full_size_check", "full_size_lines", "main",
           "measure", "obs_limits", "plans", "readme_section", "run", "scan_scene"]
