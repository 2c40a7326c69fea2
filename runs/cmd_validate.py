"""``avalanche validate``: every model of the review, calibrated from the grains, against every scene."""
from __future__ import annotations

from pathlib import Path

from runs.argcheck import add_pool_arguments, int_range, pool_run_options


def register(subparsers):
    p = subparsers.add_parser(
        "validate", help="every continuum model, calibrated from the grains, against every "
                         "scene, with the seed scatter as the yardstick",
        description="Run the bundled drum, heap and avalanche for several seeds (the -small "
                    "scenes with --quick) on a process pool or a Dask cluster, fit every "
                    "parameter of the models to the grains (sources: drum, heap, both; the "
                    "models of the grains' law, as μ(I), take it from the rough incline: "
                    "--rheology, written by avalanche rheology), solve every scene with every "
                    "registered model (built in or plugged in, --models to choose) and source, "
                    "and judge each observable against the DEM's seed scatter. "
                    "Writes validation.json, validation.md, matrix.png, drum.png, "
                    "observables.png and timings.json into DIR. A rerun into the same DIR "
                    "redoes only what had not finished (the tables are made again).")
    p.add_argument("--quick", action="store_true",
                   help="the -small scenes, 2 seeds (minutes)")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="output directory (default out/validation, out/validation-quick)")
    p.add_argument("--seeds", type=int_range(1, 50), default=None,
                   help="seeds 1..N of each scene (default 3; 2 with --quick)")
    p.add_argument("--rheology", type=Path, default=None, metavar="FILE",
                   help="the grains' law for the models that read it (default the suite's, "
                        "docs/rheology/rheology.json, written by avalanche rheology)")
    p.add_argument("--engine", choices=("pymunk", "lammps"), default="pymunk",
                   help="the DEM engine of the grains (default pymunk; lammps runs the same "
                        "scenes, seeds and piles on LAMMPS, pip install -e '.[lammps]', into "
                        "its own default directory out/validation-lammps[-quick]; its runs "
                        "resume from their checkpoints)")
    p.add_argument("--models", metavar="NAME", nargs="+", default=None,
                   help="the models of the matrix, among the registered ones (default every "
                        "one: the built-in models and those of the entry points "
                        "avalanche.continuum_models)")
    add_pool_arguments(p, what="products (validation.json, validation.md, timings.json, the "
                       "figures, calibrations/)", example="docs/validation")
    p.set_defaults(func=run)


def run(args):
    from runs.validate import default_out, run_validation
    from runs.validate.report import headline

    result = run_validation(args.out, rheology=args.rheology, models=args.models,
                            engine=args.engine, **pool_run_options(args))
    out = args.out or default_out(args.quick, args.engine)
    if len(result["provenance"]["seeds"]) < 2:
        print("one seed: no seed scatter, no yardstick: nothing is judged (--seeds 2 or more)")
    else:
        for scene, h in headline(result).items():
            print(f"{scene:>10}: predictions within the seed scatter on every scored "
                  "observable: " + (", ".join(h["within"]) if h["within"] else "none"))
    print(f"\nmatrix in {out}/validation.md and {out}/validation.json")
    if args.publish is not None:
        publish(out, args.publish)
        print(f"copied to {args.publish}")
    return 0


#: what ``--publish`` copies: the products, not the runs they were made from
PRODUCTS = ("validation.json", "validation.md", "timings.json", "*.png", "calibrations/*.json",
            "changes.md", "changes.json")


def publish(out, target):
    """Copy the validation's products from ``out`` into ``target`` (made if missing).

    When ``target`` holds a validation whose verdicts differ, ``changes.md`` and
    ``changes.json`` (:func:`runs.validate.report.verdict_changes`) say which verdicts
    moved and why, against it; a republication of the same verdicts keeps them.
    """
    import json

    from dem import write_atomic, write_json_atomic
    from runs import copy_products
    from runs.validate.report import changes_markdown, verdict_changes

    old_file, new_file = Path(target) / "validation.json", Path(out) / "validation.json"
    if old_file.is_file():
        old, new = json.loads(old_file.read_text()), json.loads(new_file.read_text())
        if old.get("matrix") != new.get("matrix"):
            changes = verdict_changes(old, new)
            write_json_atomic(Path(out) / "changes.json", dict(
                previous=old.get("provenance"), changes=changes))
            text = changes_markdown(old, new, changes)
            write_atomic(Path(out) / "changes.md", lambda fh: fh.write(text))
        else:   # the same verdicts: the changes against the one before stay
            for name in ("changes.md", "changes.json"):
                if (Path(target) / name).is_file():
                    (Path(out) / name).write_bytes((Path(target) / name).read_bytes())
    copy_products(out, target, PRODUCTS)
