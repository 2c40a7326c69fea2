"""``avalanche signatures``: the review's signature predictions against the sweeps' grains."""
from __future__ import annotations

from pathlib import Path

from runs.argcheck import check_out_dir

DOCS = Path(__file__).resolve().parents[1] / "docs"


def register(subparsers):
    from runs.validate.signatures import SIGNATURES

    p = subparsers.add_parser(
        "signatures", help="the review's signature predictions (front speed, R_max(L), "
                           "the heap's and the drum's layer) against the sweeps' grains",
        description="Draw each signature prediction of the review against the DEM points of a "
                    "bundled sweep (mean and standard deviation over its seeds), with every "
                    "model's exact curve from the parameters `avalanche validate` fitted to "
                    "the grains (sources drum and heap), and the power-law exponent of each. "
                    "Writes signatures.json and one PNG per signature into DIR. No DEM or "
                    "continuum run: it reads finished sweeps and a finished validation.")
    p.add_argument("-o", "--out", type=Path, default=Path("out") / "signatures",
                   help="output directory (default out/signatures; docs/signatures for the "
                        "stored page)")
    p.add_argument("--sweeps", type=Path, default=DOCS / "sweeps", metavar="DIR",
                   help="the sweeps' results, DIR/NAME/results.json (default: the stored "
                        "docs/sweeps)")
    p.add_argument("--validation", type=Path, default=DOCS / "validation", metavar="DIR",
                   help="a validation's products: validation.json and calibrations/ (default: "
                        "the stored docs/validation)")
    p.add_argument("--only", nargs="+", choices=[s.name for s in SIGNATURES], metavar="NAME",
                   help="only these signatures (" + ", ".join(s.name for s in SIGNATURES) + ")")
    p.set_defaults(func=run)


def run(args):
    from runs.validate.signatures import curve_groups, run_signatures

    check_out_dir(args.out)
    summary = run_signatures(args.out, sweeps_dir=args.sweeps, validation_dir=args.validation,
                             names=args.only)
    for s in summary["signatures"]:
        dem = s["dem"]
        line = f"{s['name']:>17}: DEM exponent {_b(dem['exponent'], dem['exponent_uncertainty'])}"
        # one entry per curve: models with the same curve (the same model under two names
        # with this calibration) are joined by ≡
        models = [f"{' ≡ '.join(members)}/{src} {_b(m['exponent'])}"
                  for src, members, m in curve_groups(s["models"])]
        print(line + ("; " + ", ".join(models) if models else ""))
    print(f"\nsignatures in {args.out}/signatures.json and {args.out}/*.png")
    return 0


def _b(b, err=None):
    if b is None:
        return "-"
    return f"{b:.2f} ± {err:.2f}" if err is not None else f"{b:.2f}"
