"""``avalanche compare-engines``: two validations' grains and verdicts side by side."""
from __future__ import annotations

from pathlib import Path


def register(subparsers):
    p = subparsers.add_parser(
        "compare-engines", help="the Pymunk and the LAMMPS validations side by side: every "
                                "calibrated parameter and DEM observable, its difference and "
                                "combined error, the verdicts that flip",
        description="Read two validations (avalanche validate, avalanche validate --engine "
                    "lammps) of the same scenes and seeds and set side by side the calibrated "
                    "parameters (Γ0, θ_dyn, v_d, γ of each source) and every DEM observable "
                    "that is a value: both values, their difference with its combined error "
                    "and z = difference/error; and every prediction cell whose verdict flips "
                    "between the engines. Writes engines.json and engines.png into DIR.")
    p.add_argument("--quick", action="store_true",
                   help="the quick validations (default directories out/validation-quick and "
                        "out/validation-lammps-quick)")
    p.add_argument("--pymunk", type=Path, default=None, metavar="DIR",
                   help="the first validation's directory (default out/validation[-quick])")
    p.add_argument("--lammps", type=Path, default=None, metavar="DIR",
                   help="the second's (default out/validation-lammps[-quick])")
    p.add_argument("--inclines", type=Path, nargs="+", default=(), metavar="DIR",
                   help="runs of avalanche run on a rough incline (say on LAMMPS) whose steady "
                        "bulk I and φ are set against --rheology's points at the same θ and H "
                        "and its law's I at μ = tan θ")
    p.add_argument("--rheology", type=Path, default=None, metavar="FILE",
                   help="the rheology.json the inclines are set against (default the suite's, "
                        "docs/rheology/rheology.json, from Pymunk)")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="output directory (default out/engines, out/engines-quick)")
    p.add_argument("--publish", type=Path, metavar="DIR", default=None,
                   help="also copy engines.json and engines.png into DIR (e.g. docs/engines)")
    p.set_defaults(func=run)


def run(args):
    import json

    from dem import write_json_atomic
    from runs import copy_products
    from runs.argcheck import check_in_file, check_out_dir
    from runs.validate import ValidationError, default_out
    from runs.validate.engines import compare, figure, incline_against

    dirs = (args.pymunk or default_out(args.quick, "pymunk"),
            args.lammps or default_out(args.quick, "lammps"))
    results = []
    for d in dirs:
        f = check_in_file(Path(d) / "validation.json", "validation.json")
        try:
            results.append(json.loads(f.read_text()))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValidationError(f"{f}: not a validation.json ({exc})") from None
        if not isinstance(results[-1], dict) or "matrix" not in results[-1]:
            raise ValidationError(f"{f}: not a validation.json (no matrix)")
    cmp = compare(*results)
    cmp["a"]["directory"], cmp["b"]["directory"] = str(dirs[0]), str(dirs[1])
    if args.inclines:
        import continuum

        rheology = check_in_file(args.rheology or continuum.DEFAULT_RHEOLOGY, "rheology.json")
        flows = [json.loads(check_in_file(Path(d) / "flow" / "flow.json", "flow.json")
                            .read_text()) for d in args.inclines]
        cmp["incline"] = dict(incline_against(flows, json.loads(rheology.read_text())),
                              rheology=str(rheology), runs=[str(d) for d in args.inclines])
    out = args.out or Path("out") / ("engines-quick" if args.quick else "engines")
    check_out_dir(out)
    write_json_atomic(out / "engines.json", cmp)
    figure(cmp, out / "engines.png")
    for r in cmp["parameters"] + cmp["observables"] + cmp.get("incline", {}).get("rows", []):
        if r["z"] is not None:
            print(f"{r['name']:>32}: {r['a']:.4g} against {r['b']:.4g} ({r['unit']}), "
                  f"difference {r['difference']:+.3g} ± {r['error']:.2g}, z = {r['z']:+.1f}")
    print(f"{len(cmp['verdict_flips'])} verdicts flip between the engines; "
          f"{len(cmp['scored_on_one_only'])} cells scored on one engine only")
    print(f"\nengines.json and engines.png in {out}")
    if args.publish is not None:
        copy_products(out, args.publish, ("engines.json", "engines.png"))
        print(f"copied to {args.publish}")
    return 0
