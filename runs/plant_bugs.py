"""Plant known bugs one at a time in a copy of the suite and record which tests catch each.

A check of the tests, not of the code (never part of the test run)::

    python -m runs.plant_bugs --list                      # the bugs and their tests
    python -m runs.plant_bugs --bugs exchange-sign null-policy --out /tmp/bugs.json
    python -m runs.plant_bugs                             # every bug (minutes to an hour)

The tracked files of the working tree (``git ls-files``, as they are on disk) are copied
once into a temporary directory; each bug replaces one exact text of one file there
(the text must occur once), runs its tests there (``pytest -q -n 1``, that copy first on
``PYTHONPATH``) and restores the file. A bug is *caught* when at least one of its tests
fails; the result (JSON) lists, per bug, the failing tests, the counts and the time.
Numba's on-disk caches (``cache=True``) are removed before each run: numba invalidates a
cached function when its own file changes, not when a function it inlines from another
file does (the stepper of continuum/kernels.py inlines continuum/laws.py's exchange), so a
bug planted in laws.py and restored would live on in the stepper's cache and in the next
bug's run.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Bug:
    name: str
    kind: str          # sign, factor of 2, cos θ, normalisation, seed, null policy, fit form...
    path: str          # file, relative to the repository
    old: str           # exact text, occurring once
    new: str
    tests: tuple       # pytest arguments (files or node ids) that should catch it
    description: str


BUGS = (
    Bug("exchange-sign", "sign", "continuum/laws.py",
        "    return p[P_RATE] * R * (angle(s, small_slope) - p[P_THETA_N])",
        "    return p[P_RATE] * R * (p[P_THETA_N] - angle(s, small_slope))",
        ("tests/test_relations.py", "tests/test_exchange_behaviour.py"),
        "the exchange's sign: erosion below θ_n, deposition above"),
    Bug("flux-factor-2", "factor of 2", "continuum/laws.py",
        "    return -0.5 * p[P_A] * R * R",
        "    return -p[P_A] * R * R",
        ("tests/test_relations.py", "tests/test_continuum_exact.py"),
        "the quadratic flux −Γ R² instead of −Γ R²/2"),
    Bug("gamma-cos", "cos θ", "continuum/params.py",
        'fill("Gamma", self.gamma0 * math.cos(self.theta_dyn) ** 2)',
        'fill("Gamma", self.gamma0 * math.cos(self.theta_dyn))',
        ("tests/test_relations.py",),
        "Γ = Γ0·cos θ_dyn instead of Γ0·cos²θ_dyn"),
    Bug("drum-r-perp-cos", "cos θ", "runs/compare/drum.py",
        "    Rp_c = R_c * math.cos(theta_dyn)\n    dem = dem_profile",
        "    Rp_c = R_c\n    dem = dem_profile",
        ("tests/test_compare_synthetic.py",),
        "the drum's model 𝓡 taken as R (cos θ_dyn lost)"),
    Bug("heap-factor-2", "factor of 2", "runs/compare/heap.py",
        "    Rp_model = math.sqrt(2 * Q / gamma0)",
        "    Rp_model = math.sqrt(Q / gamma0)",
        ("tests/test_compare_synthetic.py",),
        "the heap's 𝓡 = √(Q/Γ0) instead of √(2Q/Γ0)"),
    Bug("screening-lost", "crossover", "continuum/laws.py",
        "        return p[P_RATE] * dth * (R / lam)",
        "        return p[P_RATE] * dth",
        ("tests/test_exchange_behaviour.py", "tests/test_continuum_naive.py"),
        "the exchange below λ not screened by R/λ"),
    Bug("lucy-normalisation", "kernel normalisation", "coarse_grain/kernels.py",
        "    return 5.0 / (math.pi * c * c) * (1.0 + 3.0 * q) * (1.0 - q) ** 3",
        "    return 5.0 / (2.0 * math.pi * c * c) * (1.0 + 3.0 * q) * (1.0 - q) ** 3",
        ("tests/test_cg_kernels.py",),
        "the Lucy kernel's integral 1/2 instead of 1"),
    Bug("seed-off-by-one", "seed handling", "dem/loop.py",
        "            self.rng = np.random.default_rng(scene.scene.seed)",
        "            self.rng = np.random.default_rng(scene.scene.seed + 1)",
        ("tests/test_regression.py::test_small_scene_matches_its_stored_figures[drum-small]",),
        "the DEM draws from seed + 1"),
    Bug("null-policy", "null policy", "continuum/io.py",
        "        return obj if math.isfinite(obj) else None\n    return obj",
        "        return obj\n    return obj",
        ("tests/test_atomic_json.py",),
        "continuum JSON keeps NaN (the writer then refuses it) instead of null"),
    Bug("mu-i-fit-form", "fit form", "coarse_grain/rheology.py",
        "    return mu_s + (mu_2 - mu_s) / (1.0 + I_0 / I)",
        "    return mu_s + (mu_2 - mu_s) / (1.0 + I / I_0)",
        ("tests/test_rheology.py",),
        "μ(I) = μ_s + Δμ/(1 + I/I_0) instead of Δμ/(1 + I_0/I)"),
    Bug("open-foot-bc", "boundary condition", "continuum/kernels.py",
        "        hg[1] = 2.0 * bcl_val - h[0]\n        hg[0] = 2.0 * bcl_val - h[1]",
        "        hg[1] = h[0]\n        hg[0] = h[1]",
        ("tests/test_continuum_naive.py", "tests/test_continuum_exact.py"),
        "the open foot's ghost cells mirror h (zero slope) instead of fixing h(0)"),
    Bug("heap-theta-unit", "unit", "runs/compare/heap.py",
        "                theta_deg=math.degrees(math.atan(slope)))",
        "                theta_deg=math.atan(slope))",
        ("tests/test_compare_synthetic.py",),
        "the heap's DEM slope in rad where degrees are meant"),
    Bug("theta-n-unit", "unit", "continuum/params.py",
        '        kw["theta_n"] = math.radians(get["theta_n"])',
        '        kw["theta_n"] = get["theta_n"] * 0.0175',
        ("tests/test_relations.py",),
        "θ_n read from the file with π/180 rounded to 0.0175"),
)


def tracked_files(root=ROOT):
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True)
    return [p for p in out.stdout.decode().split("\0") if p]


def copy_tree(dst, root=ROOT):
    """Copy the tracked files of ``root``'s working tree into ``dst``."""
    for rel in tracked_files(root):
        src = root / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


def _failures(junit):
    failed, total = [], 0
    for case in ET.parse(junit).getroot().iter("testcase"):
        total += 1
        if case.find("failure") is not None or case.find("error") is not None:
            failed.append(f"{case.get('classname')}::{case.get('name')}")
    return failed, total


def clear_numba_cache(copy):
    """Remove numba's cache files (index .nbi, data .nbc) under ``copy``."""
    for pattern in ("*.nbi", "*.nbc"):
        for f in copy.rglob(pattern):
            f.unlink()


def run_tests(copy, tests, timeout):
    """Run ``tests`` in ``copy``; (return code, failing tests, number of tests, seconds)."""
    clear_numba_cache(copy)
    junit = copy / "plant-bugs-junit.xml"
    junit.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=str(copy), MPLBACKEND="Agg")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "1", "-p", "no:cacheprovider",
                           f"--junitxml={junit}", *tests], cwd=copy, env=env,
                          capture_output=True, text=True, timeout=timeout)
    seconds = time.perf_counter() - t0
    failed, total = _failures(junit) if junit.exists() else ([], 0)
    return proc.returncode, failed, total, seconds, proc.stdout[-1500:]


def plant(bug, copy, timeout=1800):
    """Plant ``bug`` in ``copy``, run its tests, restore the file; the record of the run."""
    path = copy / bug.path
    text = path.read_text()
    if text.count(bug.old) != 1:
        return dict(bug=bug.name, error=f"{bug.path}: the text to replace occurs "
                                        f"{text.count(bug.old)} times, not once")
    try:
        path.write_text(text.replace(bug.old, bug.new))
        rc, failed, total, seconds, tail = run_tests(copy, bug.tests, timeout)
    finally:
        path.write_text(text)
    return dict(bug=bug.name, kind=bug.kind, file=bug.path, description=bug.description,
                tests=list(bug.tests), caught=bool(failed), failed=failed, n_tests=total,
                returncode=rc, seconds=round(seconds, 1),
                output_tail=None if failed else tail)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m runs.plant_bugs", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bugs", nargs="+", choices=[b.name for b in BUGS],
                   help="plant these only (default: every bug)")
    p.add_argument("--list", action="store_true", help="list the bugs and exit")
    p.add_argument("--out", type=Path, help="write the results (JSON) here")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per bug's tests")
    p.add_argument("--baseline", action="store_true",
                   help="first run every chosen bug's tests unplanted (they must pass)")
    args = p.parse_args(argv)
    if args.list:
        for b in BUGS:
            print(f"{b.name:>20}  [{b.kind}] {b.path}: {b.description}\n{'':>22}tests: "
                  + " ".join(b.tests))
        return 0
    chosen = [b for b in BUGS if not args.bugs or b.name in args.bugs]
    results = []
    with tempfile.TemporaryDirectory(prefix="plant-bugs-") as tmp:
        copy = copy_tree(Path(tmp))
        if args.baseline:
            tests = sorted({t for b in chosen for t in b.tests})
            rc, failed, total, seconds, tail = run_tests(copy, tests, args.timeout)
            results.append(dict(bug=None, baseline=True, failed=failed, n_tests=total,
                                seconds=round(seconds, 1)))
            print(f"baseline: {total} tests, {len(failed)} failing, {seconds:.0f} s")
            if failed:
                print("the unplanted tests fail already:", *failed, sep="\n  ")
                return 1
        for b in chosen:
            r = plant(b, copy, args.timeout)
            results.append(r)
            if "error" in r:
                print(f"{b.name}: {r['error']}")
                continue
            print(f"{b.name:>20}: {'caught' if r['caught'] else 'NOT CAUGHT'} "
                  f"({len(r['failed'])}/{r['n_tests']} failing, {r['seconds']:.0f} s)")
            for f in r["failed"]:
                print(f"{'':>22}{f}")
    if args.out:
        args.out.write_text(json.dumps(dict(root=str(ROOT), results=results), indent=2) + "\n")
    return 0 if all(r.get("caught", True) for r in results) else 2


if __name__ == "__main__":
    raise SystemExit(main())
