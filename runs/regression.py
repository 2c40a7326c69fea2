"""Stored regression values of the small scenes: seed 1 exactly, and the seed-to-seed scatter.

The regression tests (``tests/test_regression.py``) run each ``-small`` scene
end to end once (seed ``EXACT_SEED`` = 1) and check its figures against
``tests/regression/reference.json`` in one of two ways (:func:`check_figures`):

* **exact**, when the installed pymunk, numpy and numba are the versions the
  file's ``exact`` entry of the scene was recorded with (:func:`installed_versions`):
  the DEM is single-threaded and bit-reproducible, and so is the rest of the
  pipeline, so the figures must equal the stored ones to round-off
  (``EXACT_RTOL``); any change of the physics, however small, fails;
* **statistical**, on other versions (the trajectory of a chaotic run differs
  bit by bit, so seed 1 is then a new, independent realisation): each figure
  within the prediction band of one new draw from the stored seeds,
  |x − mean| ≤ K_PREDICT·s·√(1 + 1/n) (:func:`band`), and the test says so.

The file records where its numbers come from (date, commit, versions, seeds,
command). Regenerate it — never in CI — with::

    python -m runs.regression               # every scene, 6 seeds
    python -m runs.regression --exact-only  # seed 1 only: the exact entries and their
                                            # versions (after a version change)

Measured 2026-12-22 on the 2 shared cores, one seed alone: drum-small 26 s, heap-small
33 s (with its drum), avalanche-small 25 s, incline-small 7 s; avalanche-small's 6 seeds
with 2 workers 140 s, incline-small's 90 s, ``--exact-only`` of drum-, heap- and
incline-small 97 s.

A DEM run is chaotic: two seeds give different grains, not slightly different
ones, so across seeds or versions only statistics are compared.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import datetime
import json
import math
import subprocess
import tempfile
from pathlib import Path

from dem import write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "regression" / "reference.json"
SEEDS = (1, 2, 3, 4, 5, 6)
#: the seed the tests rerun and compare exactly
EXACT_SEED = 1
#: the packages whose versions decide whether a stored run is reproduced bit for bit:
#: the DEM (pymunk's Chipmunk), the arrays and the compiled kernels of the
#: coarse-graining and the continuum
PINNED = ("pymunk", "numpy", "numba")
#: relative tolerance of the exact comparison: the figures are sums of thousands of
#: floats; on the same versions they are equal to ~1e-14 (drum-small's seed 1, rerun
#: at 058363c against its 2026-12-15 entry: largest relative difference 1.6e-14)
EXACT_RTOL = 1e-9
#: two-sided false-alarm probability per figure of the statistical band
ALPHA = 0.01
#: the band's factor for the stored n = 6 seeds: Student's t quantile of 1 − ALPHA/2 at
#: n − 1 = 5 degrees of freedom (4.03; :func:`band` computes it for the n at hand). A new
#: seed x against the mean m and sample s.d. s of n others: (x − m)/(s·√(1 + 1/n)) is
#: t-distributed with n − 1 degrees of freedom when the seeds are independent normal
#: draws; 1 % per figure, ~5 % for a scene's 4-5 (correlated) figures
K_PREDICT = 4.032142983555228
#: the band in seed standard deviations for n = len(SEEDS): K_PREDICT·√(1 + 1/6) = 4.36
K_SIGMA = K_PREDICT * (1.0 + 1.0 / len(SEEDS)) ** 0.5

#: scene -> figure name -> (file, key path) inside a run directory
FIGURES = {
    "drum-small": {
        "gamma0_dimensionless": ("cg/calibration.json", ("gamma0_dimensionless", "value")),
        "theta_dyn_deg": ("cg/calibration.json", ("theta_dyn", "value")),
        "R_perp_l1_relative": ("report/comparison.json", ("R_perp", "l1_relative")),
        "R_perp_max_d": ("report/comparison.json", ("R_perp_max", "dem_d")),
        "theta_mean_abs_deg": ("report/comparison.json", ("theta", "mean_abs_deg")),
    },
    # predicted with the calibration of drum-small (seed 1, run beside it): the
    # scatter is the heap's own
    "heap-small": {
        "R_perp_mean_d": ("report/comparison.json", ("R_perp_mean", "dem_d")),
        "theta_deg": ("report/comparison.json", ("theta", "dem")),
        "R_perp_l1_relative": ("report/comparison.json", ("R_perp", "l1_relative")),
        "gamma0_dimensionless_own": ("cg/calibration.json", ("gamma0_dimensionless", "value")),
    },
    # the transient, against Saint-Venant from the DEM's own pile (drum-small calibration)
    "avalanche-small": {
        "R_max_d": ("report/comparison.json", ("R_max", "dem_d")),
        "R_max_model_d": ("report/comparison.json", ("R_max", "model_d")),
        "R_l1_relative": ("report/comparison.json", ("R", "l1_relative")),
        "h_l1_relative": ("report/comparison.json", ("h", "l1_relative")),
    },
    # a steady flow of the rough incline (INCLINE_CHANGES), measured by
    # coarse_grain.rheology.InclineFlow (its summary in flow.json)
    "incline-small": {
        "I_bulk": ("flow.json", ("I_bulk", "value")),
        "phi_bulk": ("flow.json", ("phi_bulk", "value")),
        "v_surface": ("flow.json", ("v_surface", "value")),
        "h_d": ("flow.json", ("h_d", "value")),
        # the exact balance of the steady layer (P/P_exact, τ/τ_exact, τ/P in the bulk):
        # one run's 6 blocks give them to ±0.11 only, the seeds to their own scatter
        "P_ratio_bulk": ("flow.json", ("P_ratio_bulk", "value")),
        "tau_ratio_bulk": ("flow.json", ("tau_ratio_bulk", "value")),
        "mu_bulk": ("flow.json", ("mu_bulk", "value")),
    },
}
#: the incline-small flow that the regression and tests/test_incline.py run: a 6 d layer at
#: 22°, steady within 150 τ, 60 τ recorded
INCLINE_CHANGES = dict(run={"record_time": 60.0},
                       incline={"thickness_d": 6.0, "angle_deg": 22.0, "steady_window": 30.0,
                                "max_flow_time": 150.0})
#: time blocks of the incline's measurement
INCLINE_BLOCKS = 6


def measure_incline(scene, out):
    """Run ``scene`` (an incline) into ``out`` and write ``out/flow.json``, the summary of
    its :class:`coarse_grain.rheology.InclineFlow`; returns the InclineFlow."""
    from coarse_grain import InclineFlow
    from dem import simulate

    out = Path(out)
    simulate(scene, out, progress=False)
    flow = InclineFlow(n_blocks=INCLINE_BLOCKS).compute(out / "trajectory.h5")
    write_json_atomic(out / "flow.json", flow.summary())
    return flow


def installed_versions():
    """The installed versions of :data:`PINNED`: ``{"pymunk": "7.4.0", ...}``."""
    from importlib.metadata import version

    return {name: version(name) for name in PINNED}


def band(per_seed, alpha=ALPHA):
    """(mean, tolerance, n) of one new seed's prediction band from the stored seeds' values.

    ``per_seed``: seed -> value (None: not measured, left out). The tolerance is
    t_{1−α/2, n−1}·s·√(1 + 1/n), s the sample standard deviation of the n values.
    """
    import numpy as np
    from scipy import stats

    v = np.array([x for x in per_seed.values() if x is not None], dtype=float)
    n = len(v)
    if n < 3:
        return (float(v.mean()) if n else None), None, n
    k = float(stats.t.ppf(1.0 - alpha / 2.0, n - 1))
    return float(v.mean()), k * float(v.std(ddof=1)) * (1.0 + 1.0 / n) ** 0.5, n


def check_figures(got, scene_ref, exact, installed=None):
    """Compare a rerun of seed ``EXACT_SEED``'s figures ``got`` with the stored reference.

    ``scene_ref``: the scene's ``scenes`` entry (per-seed values); ``exact``: its
    ``exact`` entry (``figures``, ``versions``) or None; ``installed``: the versions
    (default :func:`installed_versions`). Returns ``(mode, off, note)``: ``mode`` is
    "exact" or "band", ``off`` maps each figure outside to (value, expected, tolerance),
    ``note`` says why the band was used (names both versions).
    """
    installed = installed_versions() if installed is None else installed
    recorded = (exact or {}).get("versions")
    if recorded is not None and all(recorded.get(k) == installed.get(k) for k in PINNED):
        off = {}
        for name, want in exact["figures"].items():
            v = got.get(name)
            same = (v is None and want is None) or (
                v is not None and want is not None
                and math.isclose(v, want, rel_tol=EXACT_RTOL, abs_tol=1e-300))
            if not same:
                off[name] = (v, want, None if want is None else EXACT_RTOL * abs(want))
        return "exact", off, None
    note = (f"installed {', '.join(f'{k} {installed.get(k)}' for k in PINNED)}; the exact "
            f"reference was recorded with " + (
                ", ".join(f"{k} {recorded.get(k)}" for k in PINNED) if recorded else "no versions")
            + f": seed {EXACT_SEED} compared with the {100 * (1 - ALPHA):g} % band of a new seed")
    off = {}
    for name, e in scene_ref.items():
        mean, tol, _ = band(e["per_seed"])
        v = got.get(name)
        if v is None or tol is None or not abs(v - mean) <= tol:
            off[name] = (v, mean, tol)
    return "band", off, note


def figures_of(run_dir, scene):
    """The regression figures of a finished run directory."""
    out = {}
    for name, (rel, keys) in FIGURES[scene].items():
        data = json.loads((Path(run_dir) / rel).read_text())
        for k in keys:
            data = data[k]
        out[name] = data
    return out


def _measure(scene, seed, workdir):
    from dem import load_scene
    from runs import scene_path
    from runs.kinds import kind_of
    from runs.pipeline import run_pipeline

    sc = load_scene(scene_path(scene)).replace(scene={"seed": seed})
    # each task in its own directory: a heap's drum calibration runs beside it
    out = Path(workdir) / f"{scene}-seed{seed}" / scene
    if not kind_of(sc).continuum:   # the incline: its flow measured
        measure_incline(sc.replace(**INCLINE_CHANGES), out)
    else:
        run_pipeline(sc, out, progress=False)
    return figures_of(out, scene)


def _provenance():
    import numpy
    import pymunk

    from runs import __version__

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return dict(date=datetime.date.today().isoformat(), commit=commit, suite_version=__version__,
                pymunk_version=pymunk.version, numpy_version=numpy.__version__,
                versions=installed_versions(),
                command="python -m runs.regression", seeds=list(SEEDS), k_sigma=K_SIGMA,
                band=dict(alpha=ALPHA, k_predict_n6=K_PREDICT,
                          tolerance="t(1 - alpha/2, n - 1) * seed_std * sqrt(1 + 1/n)"))


def merged_reference(old, entries, prov, exact=None):
    """The reference file's content: the new ``entries`` (scene -> figures), the others kept from ``old``.

    ``prov`` (:func:`_provenance`) describes this regeneration; its ``scenes``
    item says, per scene, the date, commit and command that made its entry.
    ``exact`` (scene -> :func:`exact_entry`) replaces those scenes' exact entries;
    the others are kept from ``old``.
    """
    scenes = list(entries)
    prov = dict(prov)
    prov["command"] = "python -m runs.regression" + (
        "" if set(scenes) == set(FIGURES) else " --scenes " + " ".join(scenes))
    made, kept = {}, {}
    if old is not None:
        old_prov = old.get("provenance", {})
        for s, entry in old.get("scenes", {}).items():
            if s in FIGURES and s not in entries:
                kept[s] = entry
                made[s] = old_prov.get("scenes", {}).get(
                    s, {k: old_prov.get(k) for k in ("date", "commit", "command")})
    for s in scenes:
        made[s] = {k: prov[k] for k in ("date", "commit", "command")}
    prov["scenes"] = {s: made[s] for s in FIGURES if s in made}
    both = {**kept, **entries}
    out = dict(provenance=prov, scenes={s: both[s] for s in FIGURES if s in both})
    ex = dict((old or {}).get("exact", {}), **(exact or {}))
    if ex:
        out["exact"] = {s: ex[s] for s in FIGURES if s in ex}
    return out


def scene_entry(per_seed):
    """A scene's figure entry from its per-seed values (seed -> value, None: not measured)."""
    mean, tol, n = band(per_seed)
    vals = [v for v in per_seed.values() if v is not None]
    std = float(__import__("numpy").std(vals, ddof=1)) if len(vals) > 1 else None
    return dict(per_seed={str(k): v for k, v in per_seed.items()}, mean=mean, seed_std=std,
                n=n, tolerance=tol)


def exact_entry(figures, command, seed=EXACT_SEED):
    """A scene's exact entry: seed ``seed``'s figures, the versions and commit they were
    made with, and the ``command`` that made them."""
    prov = _provenance()
    return dict(seed=seed, figures=figures, versions=installed_versions(), date=prov["date"],
                commit=prov["commit"], command=command)


def _run_all(tasks, workers):
    import multiprocessing as mp

    with tempfile.TemporaryDirectory(prefix="regression-") as tmp, \
            cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        jobs = {(s, seed): pool.submit(_measure, s, seed, tmp) for s, seed in tasks}
        return {k: f.result() for k, f in jobs.items()}


def regenerate(scenes=tuple(FIGURES), workers=2, path=REFERENCE):
    """Run every scene for every seed and store the per-seed figures, mean, scatter and band.

    Seed ``EXACT_SEED``'s figures are stored as the scene's exact entry too, with the
    installed versions. Regenerating some of the scenes keeps the stored entries of the
    others; the provenance then says, per scene, which commit and command made its entry.
    """
    values = _run_all([(s, seed) for s in scenes for seed in SEEDS], workers)
    entries = {s: {name: scene_entry({seed: values[(s, seed)][name] for seed in SEEDS})
                   for name in FIGURES[s]} for s in scenes}
    old = json.loads(path.read_text()) if path.exists() else None
    ref = merged_reference(old, entries, _provenance())
    exact = {s: exact_entry(values[(s, EXACT_SEED)], ref["provenance"]["command"]) for s in scenes}
    ref = merged_reference(old, entries, _provenance(), exact)
    write_json_atomic(path, ref)          # a figure no seed measured: null
    return ref


def regenerate_exact(scenes=tuple(FIGURES), workers=2, path=REFERENCE):
    """Rerun seed ``EXACT_SEED`` of ``scenes`` and store its figures and the installed
    versions as their exact entries (the statistical entries are kept).

    Returns (reference, differences): per scene and figure, the relative difference of
    the rerun from the stored per-seed value of that seed (0 to round-off when the
    code and the versions are those that made the statistical entry).
    """
    values = _run_all([(s, EXACT_SEED) for s in scenes], workers)
    old = json.loads(path.read_text())
    diffs = {}
    for s in scenes:
        stored = old["scenes"].get(s, {})
        diffs[s] = {}
        for name, v in values[(s, EXACT_SEED)].items():
            w = stored.get(name, {}).get("per_seed", {}).get(str(EXACT_SEED))
            diffs[s][name] = None if v is None or w is None else (v - w) / (abs(w) or 1.0)
    command = "python -m runs.regression --exact-only" + (
        "" if set(scenes) == set(FIGURES) else " --scenes " + " ".join(scenes))
    ex = dict(old.get("exact", {}), **{s: exact_entry(values[(s, EXACT_SEED)], command)
                                       for s in scenes})
    ref = dict(old, exact={s: ex[s] for s in FIGURES if s in ex})
    write_json_atomic(path, ref)
    return ref, diffs


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m runs.regression", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scenes", nargs="+", default=list(FIGURES), choices=list(FIGURES),
                   help="regenerate these scenes only (the others' entries are kept)")
    p.add_argument("--exact-only", action="store_true",
                   help=f"rerun seed {EXACT_SEED} only and store its figures and the installed "
                        "versions as the exact entries (the seed statistics are kept)")
    args = p.parse_args(argv)
    if args.exact_only:
        ref, diffs = regenerate_exact(tuple(args.scenes), workers=args.workers)
        for s in args.scenes:
            print(s, ref["exact"][s]["versions"])
            for name, v in ref["exact"][s]["figures"].items():
                dv = diffs[s][name]
                print(f"  {name:>24} = {v!r}; against the stored seed {EXACT_SEED}: "
                      + ("—" if dv is None else f"{dv:+.2g} relative"))
        print(f"wrote {REFERENCE}")
        return 0
    ref = regenerate(tuple(args.scenes), workers=args.workers)
    for s in args.scenes:
        entry = ref["scenes"][s]
        print(s)
        for name, e in entry.items():
            print(f"  {name:>24} = {e['mean']:.4g} ± {e['seed_std']:.2g} (seed scatter); "
                  f"band {e['tolerance']:.2g}")
    print(f"wrote {REFERENCE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
