"""``avalanche rheology``: μ(I), φ(I) and h_stop(θ) of the grains from a sweep of rough inclines."""
from __future__ import annotations

from pathlib import Path

from runs.argcheck import add_pool_arguments, finish_pool_run, int_range, pool_run_options


def register(subparsers):
    p = subparsers.add_parser(
        "rheology", help="the grains' friction law μ(I), φ(I) and h_stop(θ) from steady flows "
                         "down a rough incline",
        description="Run the incline scene over a grid of angles θ and layer thicknesses H "
                    "(incline-small with --quick) on a process pool or a Dask cluster, measure "
                    "each steady flow's depth profiles (φ, v, shear rate, pressure, I) and "
                    "check the coarse-grained stress against the exact momentum balance, then "
                    "fit μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I), μ_min + b·I, φ(I) and "
                    "Pouliquen's h_stop law. Writes rheology.json, mu_I.png, phi_I.png, "
                    "h_stop.png and profiles.png into DIR; a rerun into the same DIR redoes "
                    "only the runs that had not finished.")
    p.add_argument("--quick", action="store_true", help="incline-small, a coarser grid (minutes)")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="output directory (default out/rheology, out/rheology-quick)")
    p.add_argument("--seeds", type=int_range(1, 50), default=None,
                   help="seeds 1..N of each grid point (default 2; 1 with --quick)")
    add_pool_arguments(p, what="products (rheology.json, the figures)", example="docs/rheology")
    p.set_defaults(func=run)


def run(args):
    from runs.rheology import PRODUCTS, run_rheology

    result = run_rheology(args.out, **pool_run_options(args))
    out = args.out or Path("out") / ("rheology-quick" if args.quick else "rheology")
    for name, fit in result["fits"].items():
        if isinstance(fit, dict) and "error" not in fit:
            vals = ", ".join(f"{k} = {v['value']:.4g} ± {v['uncertainty'] or float('nan'):.2g}"
                             for k, v in fit.items() if isinstance(v, dict) and v.get("value")
                             is not None)
            print(f"{name:>10}: {vals}")
        elif isinstance(fit, dict):
            print(f"{name:>10}: {fit['error']}")
    return finish_pool_run(result, out, args.publish, PRODUCTS, "rheology.json and figures")
