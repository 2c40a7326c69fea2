"""``avalanche locality``: μ, I and φ depth by depth in the drum and the heap, against the
incline's law, and the non-local model's parameters from the incline."""
from __future__ import annotations

from pathlib import Path

from runs.argcheck import add_pool_arguments, finish_pool_run, int_range, pool_run_options


def register(subparsers):
    p = subparsers.add_parser(
        "locality", help="where the grains of the drum and the heap leave the incline's local "
                         "law μ(I): depth profiles of μ, I, φ and the creep tail",
        description="Run the drum and the heap (drum-small and heap-small with --quick) with "
                    "their contacts recorded, seeds 1..N, on a process pool or a Dask "
                    "cluster; measure μ = τ/P, I and φ depth by depth along the normals of "
                    "the flowing layer's interface, through the layer and the creeping bed, "
                    "against the incline's law (rheology.json, mu_I_thick), and the creep "
                    "tail's decay length; fit the non-local fluidity's threshold "
                    "tan θ_stop(h) = μ_s + (πA/2h)² to the incline's stop/flow outcomes. "
                    "Writes locality.json and locality.png into DIR; a rerun into the same "
                    "DIR redoes only the runs that had not finished.")
    p.add_argument("--quick", action="store_true", help="the -small scenes, one seed (a minute)")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="output directory (default out/locality, out/locality-quick)")
    p.add_argument("--seeds", type=int_range(1, 50), default=None,
                   help="seeds 1..N of each scene (default 2; 1 with --quick)")
    p.add_argument("--rheology", type=Path, default=None,
                   help="the incline's rheology.json (default: the suite's docs/rheology)")
    add_pool_arguments(p, what="products (locality.json, locality.png)", example="docs/locality")
    p.set_defaults(func=run)


def run(args):
    from runs.argcheck import check_in_file
    from runs.locality import PRODUCTS, run_locality

    options = pool_run_options(args)
    check_in_file(args.rheology, "rheology.json")
    result = run_locality(args.out, rheology=args.rheology, **options)
    out = args.out or Path("out") / ("locality-quick" if args.quick else "locality")
    for name, sc in result["scenes"].items():
        lc, off = sc["creep_length"], sc["leaves_the_law"]
        print(f"{name:>15}: θ = {sc['theta_deg']['value']:.2f}°, creep length "
              f"{_pm(lc)}; Δμ in the layer {_range(off['layer'])}, in the bed "
              f"{_range(off['bed'])}")
    for law, f in result["incline_thresholds"].items():
        if "error" in f:
            print(f"{law:>26}: {f['error']}")
            continue
        vals = ", ".join(f"{k} = {v['value']:.4g} ± {v['uncertainty'] or float('nan'):.2g}"
                         for k, v in f["parameters"].items())
        print(f"{law:>26}: {vals} (log-likelihood {f['log_likelihood']:.2f})")
    return finish_pool_run(result, out, args.publish, PRODUCTS, "locality.json and locality.png")


def _pm(v):
    if v.get("value") is None:
        return "not measured"
    return f"{v['value']:.2f} ± {v['uncertainty'] or float('nan'):.2f} d"


def _range(part):
    if part["delta_mu_min"] is None:
        return "(no dense node)"
    return (f"{part['delta_mu_min']:+.3f} to {part['delta_mu_max']:+.3f} "
            f"({part['off_law']} of {part['nodes']} nodes off the law by > 2 errors)")
