"""``avalanche sweep SWEEP.toml``: many scenes as independent tasks, locally or on Dask."""
from __future__ import annotations

from pathlib import Path

from runs.argcheck import add_pool_arguments, check_out_dir

BUNDLED = Path(__file__).resolve().parent / "sweeps"


def register(subparsers):
    p = subparsers.add_parser(
        "sweep", help="run many scenes as independent tasks (process pool or Dask)",
        description="Run every task of a sweep file on a local process pool (--workers) or a "
                    "Dask cluster (--scheduler ADDRESS), through the same code; gather the "
                    "results into results.csv, results.json and figures. Finished tasks are "
                    "skipped on a rerun; failed tasks are reported by name.")
    p.add_argument("sweep", type=Path, metavar="SWEEP", help="sweep file (TOML), or a bundled "
                   "sweep name (" + ", ".join(sorted(f.stem for f in BUNDLED.glob("*.toml"))) + ")")
    p.add_argument("-o", "--out", type=Path, help="output directory (default: out/sweeps/NAME)")
    add_pool_arguments(p, what="results (results.json, results.csv, the figures)",
                       example="docs/sweeps/NAME")
    p.set_defaults(func=run)


def run(args):
    from runs.sweep import run_sweep

    path = args.sweep
    if not path.exists() and path.suffix != ".toml":
        path = BUNDLED / f"{path}.toml"
    check_out_dir(args.out)
    if args.publish is not None:
        check_out_dir(args.publish)
    summary = run_sweep(path, args.out, workers=args.workers, scheduler=args.scheduler,
                        progress=False if args.no_progress else None)
    rows = summary["rows"]
    if rows:
        cols = list(rows[0])
        widths = [max(len(str(c)), *(len(_fmt(r.get(c))) for r in rows)) for c in cols]
        print("  ".join(f"{c:>{w}}" for c, w in zip(cols, widths)))
        for r in rows:
            print("  ".join(f"{_fmt(r.get(c)):>{w}}" for c, w in zip(cols, widths)))
    fit = summary.get("fit")
    if fit and fit.get("exponent") is not None:
        unc = fit.get("exponent_uncertainty")
        print(f"\nfit {fit['y']} ∝ {fit['x']}^b: b = {fit['exponent']:.3g}"
              + (f" ± {unc:.2g}" if unc is not None else "")
              + (f" (model: {fit['expected_exponent']:g})" if fit.get("expected_exponent") else ""))
    for name, err in summary["failures"].items():
        print(f"task {name} failed: {err}")
    out = args.out or Path("out") / "sweeps" / summary["sweep"]
    print(f"\n{summary['finished']}/{summary['tasks']} tasks finished; results in {out}")
    if args.publish is not None:
        from runs import copy_products

        copy_products(out, args.publish, ("results.json", "results.csv", "*.png"))
        print(f"copied to {args.publish}")
    return 1 if summary["failures"] else 0


def _fmt(v):
    return f"{v:.4g}" if isinstance(v, float) else str(v)
