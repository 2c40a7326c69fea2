"""The engine knobs' bias on the calibration, over seeds (``avalanche bench dem --parts knobs``).

For each setting of the contact physics (time step, solver iterations,
collision slop, bias and persistence) the default drum is run for several
seeds; each run is simulated, coarse-grained and calibrated as ``avalanche
run`` does it, and gives

    theta_dyn         interface angle of the calibration (deg)
    surface_angle     free-surface angle, mean over the recorded frames (deg)
    gamma0            Γ0·√(d/g) of the calibration (1)
    R_mean, R_max     mean and largest rolling thickness 𝓡 over the flowing columns (d)
    phi_bulk          bulk packing fraction of the coarse-grained fields (1)

A setting's value is the mean over its seeds ± the standard error; its *bias*
is that mean minus the reference's (the most accurate setting), with both
standard errors in quadrature as its error. The statistical error a user of
*one* run gets is the seed-to-seed standard deviation; the total error of one
run is |bias| ⊕ that standard deviation. Cost: CPU seconds per run (the worker's
``time.process_time`` around the task; wall time recorded too).

Each finished (setting, seed) is kept as its own JSON under
``OUT/knobs_tasks/`` (with the hash of its scene): a rerun into the same
``--out`` skips it, so a bench killed half-way goes on where it stopped, and a
finished one is extended with more seeds (``--seeds 6 --force``: ``--force``
rewrites the tables, the finished tasks are kept). Results: ``bench_knobs.json``, ``bench_knobs.txt``
and ``bench_knobs.png`` (total error of θ_dyn and Γ0 against CPU time per
run, with the lower front and the targets) under ``OUT``.
"""
from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

#: observables of one run: name -> (label, unit, relative bias?)
OBSERVABLES = {
    "theta_dyn": ("θ_dyn", "°", False),
    "surface_angle": ("surface", "°", False),
    "gamma0": ("Γ0√(d/g)", "", True),
    "R_mean": ("mean 𝓡/d", "", False),
    "R_max": ("max 𝓡/d", "", False),
    "phi_bulk": ("φ_bulk", "", False),
}

#: a single run's total error the user asks for, and the bias resolution wanted
#: (θ_dyn in degrees, Γ0 relative)
TARGETS = {"theta_dyn": 0.5, "gamma0": 0.04}
RESOLUTION = {"theta_dyn": 0.3, "gamma0": 0.03}

TASK_DIR = "knobs_tasks"
REFERENCE = "reference"


@dataclasses.dataclass(frozen=True)
class Setting:
    """A named set of ``[engine]`` changes to the scene."""
    name: str
    engine: dict

    def label(self, base_engine):
        """The changed knobs against ``base_engine``, e.g. ``dt=0.005 it=20``."""
        short = {"dt": "dt", "iterations": "it", "collision_slop": "slop",
                 "collision_bias": "bias", "collision_persistence": "pers"}
        parts = [f"{short.get(k, k)}={v:g}" for k, v in self.engine.items()
                 if getattr(base_engine, k) != v]
        return " ".join(parts) or "default"


def default_settings():
    """The settings of the full bench (the reference first; the scene's defaults are dt 0.02, 10 it)."""
    s = [Setting(REFERENCE, {"dt": 0.005, "iterations": 20}),
         Setting("dt0.01", {"dt": 0.01, "iterations": 10}),
         Setting("default", {"dt": 0.02, "iterations": 10}),
         Setting("dt0.04", {"dt": 0.04, "iterations": 10}),
         Setting("it5", {"dt": 0.02, "iterations": 5}),
         Setting("it20", {"dt": 0.02, "iterations": 20}),
         Setting("dt0.04-it20", {"dt": 0.04, "iterations": 20}),
         Setting("slop0.005", {"collision_slop": 0.005}),
         Setting("slop0.02", {"collision_slop": 0.02}),
         Setting("bias0.05", {"collision_bias": 0.05}),
         Setting("bias0.2", {"collision_bias": 0.2}),
         Setting("pers1", {"collision_persistence": 1}),
         Setting("pers10", {"collision_persistence": 10})]
    return s


def quick_settings():
    """``--quick``: a coarse reference and the default."""
    return [Setting(REFERENCE, {"dt": 0.01, "iterations": 20}),
            Setting("default", {"dt": 0.02, "iterations": 10})]


#: ``--quick``: drum-small's schedule cut down to seconds per run (τ)
QUICK_RUN = {"settle_time": 20.0, "warmup_time": 40.0, "record_time": 80.0,
             "record_interval": 1.0, "checkpoint_interval": 0.0}


def relative_cost(setting, base_engine):
    """Steps × iterations against the base engine: the order of the tasks (longest first)."""
    e = dict(dataclasses.asdict(base_engine), **setting.engine)
    return (base_engine.dt / e["dt"]) * (e["iterations"] / base_engine.iterations)


# --------------------------------------------------------------------------- one task
def task_scene(base, setting, seed):
    """``base`` with the setting's engine knobs and ``seed``."""
    return base.replace(engine=setting.engine, scene={"seed": int(seed)})


def scene_digest(scene):
    """A hash of everything in the scene that the run depends on."""
    from runs.pipeline import _scene_settings
    from runs.stages import digest

    return digest(_scene_settings(scene))


def measure_run(scene, work):
    """Simulate, coarse-grain and calibrate ``scene`` in ``work`` (as ``avalanche run``); its numbers."""
    import coarse_grain
    import dem
    from dem import block_stats, free_surface_angle
    from dem import TrajectoryReader

    work = Path(work)
    res = dem.simulate(scene, work / "dem", progress=False, force=True)
    with TrajectoryReader(res.trajectory) as tr:
        R, d = tr.geometry["radius"], tr.geometry["d"]
        angle = np.degrees([free_surface_angle(fr.position, fr.radius, (0.0, 0.0), R)
                            for fr in tr.frames()])
        _, overlap = tr.observable("max_overlap")
    surface, surface_err = block_stats(angle, 5)
    cg_dir = work / "cg"
    coarse_grain.coarse_grain_trajectory(res.trajectory, cg_dir, force=True, figures=False)
    cal = coarse_grain.calibrate_directory(cg_dir, force=True, figures=False)
    v = cal.values
    layer = cal.layer
    Rp = np.asarray(layer.R_perp, float)
    Rp = Rp[np.isfinite(Rp)] / d
    return dict(theta_dyn=v["theta_dyn"][0], theta_dyn_block_err=v["theta_dyn"][1],
                gamma0=v["gamma0_dimensionless"][0],
                gamma0_block_err=v["gamma0_dimensionless"][1],
                surface_angle=surface, surface_angle_block_err=surface_err,
                R_mean=float(Rp.mean()) if Rp.size else math.nan,
                R_max=float(Rp.max()) if Rp.size else math.nan,
                phi_bulk=float(layer.phi_bulk),
                overlap=float(np.mean(overlap) / d),
                n_grains=int(res.n_grains), sim_wall_time=float(res.wall_time))


def run_task(base, setting, seed):
    """One (setting, seed) in a temporary directory: its record (numbers, CPU and wall time).

    A run the watchdog stops, or whose layer cannot be calibrated, is a result
    too (``status`` "stopped" or "failed" with the message).
    """
    from coarse_grain import CoarseGrainError
    from dem import DEMError

    scene = task_scene(base, setting, seed)
    rec = dict(setting=setting.name, engine=dict(setting.engine), seed=int(seed),
               scene=str(base.path), digest=scene_digest(scene))
    work = tempfile.mkdtemp(prefix="bench-knobs-")
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        rec.update(status="ok", **measure_run(scene, work))
    except DEMError as exc:      # the watchdog's WatchdogError is one
        rec.update(status="stopped", message=str(exc))
    except CoarseGrainError as exc:
        rec.update(status="failed", message=str(exc))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    rec.update(cpu_time=time.process_time() - c0, wall_time=time.perf_counter() - t0)
    return rec


# --------------------------------------------------------------------------- resumable task list
def task_path(out, setting, seed):
    return Path(out) / TASK_DIR / f"{setting.name}_seed{int(seed)}.json"


def load_finished(out, base, setting, seed):
    """The stored record of (setting, seed), or None when absent or made for another scene."""
    import json

    path = task_path(out, setting, seed)
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if rec.get("digest") == scene_digest(task_scene(base, setting, seed)) else None


def run_tasks(base, settings, seeds, out, *, workers=2, task=None, progress=None, run=True):
    """Every (setting, seed) record: the stored ones, and the missing ones run on ``workers``.

    Each finished task is written to ``OUT/knobs_tasks/`` as it arrives. ``task``
    (default :func:`run_task`) is called as ``task(base, setting, seed)``;
    ``run=False`` runs none (the stored ones only). Returns {(setting name, seed): record}.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    from runs.stages import write_json_atomic

    task = run_task if task is None else task
    records, todo = {}, []
    for seed in seeds:
        for s in sorted(settings, key=lambda s: -relative_cost(s, base.engine)):
            rec = load_finished(out, base, s, seed)
            if rec is None:
                todo.append((s, seed))
            else:
                records[(s.name, seed)] = rec
    print(f"knobs: {len(records)} tasks stored, {len(todo)} "
          + (f"to run on {workers} workers" if run else "missing (not run: --report-only)"),
          flush=True)
    if not todo or not run:
        return records
    failures = []
    with ProcessPoolExecutor(workers) as pool, \
            tqdm(total=len(todo), unit="run", disable=progress is False) as bar:
        futures = {pool.submit(task, base, s, seed): (s, seed) for s, seed in todo}
        for fut in as_completed(futures):
            s, seed = futures[fut]
            bar.update(1)
            try:
                rec = fut.result()
            except Exception as exc:  # not stored: a rerun tries again
                failures.append(f"{s.name} seed {seed}: {type(exc).__name__}: {exc}")
                bar.write(f"knobs: {failures[-1]}")
                continue
            write_json_atomic(task_path(out, s, seed), rec)
            records[(s.name, seed)] = rec
            bar.set_postfix_str(f"{s.name} s{seed} {rec['cpu_time']:.0f} cpu-s")
    if failures:
        print(f"knobs: {len(failures)} tasks raised (not stored; rerun to retry)", flush=True)
    return records


# --------------------------------------------------------------------------- statistics
def seed_stats(values):
    """Mean, seed-to-seed standard deviation, standard error and count of the finite ``values``."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    n = int(v.size)
    mean = float(v.mean()) if n else math.nan
    std = float(v.std(ddof=1)) if n > 1 else math.nan
    return dict(mean=mean, std=std, se=std / math.sqrt(n) if n > 1 else math.nan, n=n)


def bias(stats, ref):
    """(bias, its error): the difference of the means, both standard errors in quadrature."""
    return stats["mean"] - ref["mean"], math.hypot(stats["se"], ref["se"])


def total_error(b, b_err, std, n):
    """A single run's total error |b| ⊕ σ and its uncertainty.

    The uncertainty propagates the bias's error and that of the standard
    deviation of ``n`` seeds, σ/√(2(n−1)).
    """
    if not (math.isfinite(b) and math.isfinite(std)):
        return math.nan, math.nan
    tot = math.hypot(b, std)
    d_std = std / math.sqrt(2 * (n - 1)) if n > 1 else math.nan
    err = math.hypot(b * b_err, std * d_std) / tot if tot > 0 else math.nan
    return tot, err


def lower_front(points):
    """The lower envelope (Pareto front) of (cost, error) points: each point cheaper than
    every better one, sorted by cost. Points with a non-finite coordinate are left out."""
    pts = sorted((float(x), float(y)) for x, y in points
                 if math.isfinite(x) and math.isfinite(y))
    front, best = [], math.inf
    for x, y in pts:
        if y < best:
            front.append((x, y))
            best = y
    return front


def aggregate(records, settings, seeds, reference=REFERENCE):
    """One row per setting: statistics of every observable, biases, total errors and costs."""
    by = {s.name: [records[(s.name, k)] for k in seeds if (s.name, k) in records]
          for s in settings}
    stats = {name: {obs: seed_stats([r.get(obs, math.nan) for r in recs if r["status"] == "ok"])
                    for obs in OBSERVABLES} for name, recs in by.items()}
    ref = stats.get(reference)
    rows = []
    for s in settings:
        recs = by[s.name]
        cpu = [r["cpu_time"] for r in recs if r["status"] == "ok"]
        wall = [r["wall_time"] for r in recs if r["status"] == "ok"]
        row = dict(setting=s.name, engine=dict(s.engine), n_tasks=len(recs),
                   n_ok=sum(r["status"] == "ok" for r in recs),
                   not_ok=[dict(seed=r["seed"], status=r["status"], message=r.get("message"))
                           for r in recs if r["status"] != "ok"],
                   cpu_time=seed_stats(cpu), wall_time=seed_stats(wall), obs={})
        for obs, (_, _, relative) in OBSERVABLES.items():
            st = dict(stats[s.name][obs])
            if ref is not None and ref[obs]["n"]:
                b, be = bias(st, ref[obs])
                if relative:
                    b, be = b / ref[obs]["mean"], be / abs(ref[obs]["mean"])
                    std = st["std"] / abs(ref[obs]["mean"])
                else:
                    std = st["std"]
                st.update(bias=b, bias_err=be)
                if s.name == reference:
                    st.update(bias=0.0, bias_err=math.nan)
                    b, be = 0.0, 0.0
                st["total"], st["total_err"] = total_error(b, be, std, st["n"])
                st["std_used"] = std
            row["obs"][obs] = st
        row["verdict"] = verdict(row) if s.name != reference and row["n_ok"] else {}
        rows.append(row)
    return rows


def verdict(row):
    """Per target observable (θ_dyn, Γ0), what the bias's estimate allows one to say.

    within        |bias| < target (the point estimate)
    shown_within  |bias| + 2 errors < target (within at about 95 %)
    resolution    "fine" (error ≤ RESOLUTION), "coarse" (≤ target) or "no" (error above
                  the target, or unknown: the bias is not resolved)
    significant   |bias| > 2 errors
    single_run_ok the total error of one run, |bias| ⊕ σ1, is below the target
    """
    out = {}
    for obs, target in TARGETS.items():
        st = row["obs"][obs]
        b, be = st.get("bias", math.nan), st.get("bias_err", math.nan)
        ok_b, ok_e = math.isfinite(b), math.isfinite(be)
        resolution = ("no" if not ok_e or be > target else
                      "fine" if be <= RESOLUTION[obs] else "coarse")
        out[obs] = dict(within=bool(ok_b and abs(b) < target),
                        shown_within=bool(ok_b and ok_e and abs(b) + 2 * be < target),
                        resolution=resolution,
                        significant=bool(ok_e and abs(b) > 2 * be),
                        single_run_ok=bool(math.isfinite(st.get("total", math.nan))
                                           and st["total"] < target))
    return out


def cheapest_within(rows, key="within"):
    """The cheapest setting (CPU per run) whose biases of θ_dyn and Γ0 are both ``key``
    (``"within"`` or ``"shown_within"``, see :func:`verdict`); the reference counts as within.
    A setting with a run the watchdog stopped (or that could not be calibrated) does not count."""
    ok = [r for r in rows if (r["setting"] == REFERENCE or r["verdict"] and all(
          v[key] for v in r["verdict"].values())) and math.isfinite(r["cpu_time"]["mean"])
          and not r["not_ok"]]
    return min(ok, key=lambda r: r["cpu_time"]["mean"]) if ok else None


# --------------------------------------------------------------------------- report
def _fmt_pm(m, e, spec):
    if not math.isfinite(m):
        return "-"
    return f"{m:{spec}}±{e:{spec.lstrip('+')}}" if math.isfinite(e) else f"{m:{spec}}"


#: number format of each observable's mean in the table
SPECS = {"theta_dyn": ".2f", "surface_angle": ".2f", "gamma0": ".4f", "R_mean": ".2f",
         "R_max": ".2f", "phi_bulk": ".4f"}


def _obs_lines(rows, base, obs):
    """One observable's block of the table: n, mean ± s.e., σ1, bias ± error, total of one run."""
    label, unit, relative = OBSERVABLES[obs]
    k, spec = (100.0, ".2f") if relative else (1.0, SPECS[obs])
    lines = ["", f"{label}{' (' + unit + ')' if unit else ''}"
                 f"{'; bias, σ1 and total in % of the reference' if relative else ''}",
             f"{'setting':>12} {'knobs':>18} {'n':>2} {'mean±se':>16} {'σ1':>8} {'bias':>16} "
             f"{'total 1 run':>16}"]
    for r in rows:
        st = r["obs"][obs]
        bias_text = ("reference" if r["setting"] == REFERENCE else
                     _fmt_pm(st.get("bias", math.nan) * k, st.get("bias_err", math.nan) * k,
                             "+" + spec))
        lines.append(f"{r['setting']:>12} {Setting(r['setting'], r['engine']).label(base.engine):>18} "
                     f"{st['n']:>2} {_fmt_pm(st['mean'], st['se'], SPECS[obs]):>16} "
                     f"{st.get('std_used', st['std']) * k:>8.3g} {bias_text:>16} "
                     f"{_fmt_pm(st.get('total', math.nan) * k, st.get('total_err', math.nan) * k, spec):>16}")
    return lines


def _verdict_text(row):
    v = row["verdict"]
    if not v:
        return "reference" if row["setting"] == REFERENCE else "no runs"
    stopped = (f" [{len(row['not_ok'])} of {row['n_tasks']} runs stopped/failed: not usable]"
               if row["not_ok"] else "")
    res = {"fine": ", resolved", "coarse": ", coarsely resolved", "no": ", NOT resolved"}
    return "; ".join(f"{o}: {'shown within' if x['shown_within'] else 'within' if x['within'] else 'OUTSIDE'}"
                     f"{res[x['resolution']]}{', significant' if x['significant'] else ''}"
                     for o, x in v.items()) + stopped


def _cost_lines(rows):
    """CPU and wall seconds per run, runs not ok, and each setting's verdict."""
    lines = ["", f"Verdict: targets |bias| < {TARGETS['theta_dyn']}° (θ_dyn) and "
                 f"{100 * TARGETS['gamma0']:g} % (Γ0); shown within: |bias| + 2 errors below; "
                 f"resolved: error ≤ {RESOLUTION['theta_dyn']}° / {100 * RESOLUTION['gamma0']:g} %, "
                 "coarsely: error ≤ target, NOT: error above the target; significant: "
                 "|bias| > 2 errors",
             f"{'setting':>12} {'CPU s/run':>10} {'wall s/run':>10} {'stopped/failed':>14}  verdict"]
    for r in rows:
        lines.append(f"{r['setting']:>12} "
                     f"{_fmt_pm(r['cpu_time']['mean'], r['cpu_time']['se'], '.0f'):>10} "
                     f"{r['wall_time']['mean']:>10.0f} {len(r['not_ok']):>14}  "
                     f"{_verdict_text(r)}")
    return lines


def _best_line(rows, key, what):
    best = cheapest_within(rows, key)
    head = f"cheapest setting with both biases {what}: "
    if best is None:
        return head + "none"
    if best["setting"] == REFERENCE:
        return head + f"only the reference ({best['cpu_time']['mean']:.0f} CPU s/run)"
    v = best["verdict"]
    unresolved = [o for o, x in v.items() if x["resolution"] == "no"]
    return head + (f"{best['setting']} ({best['cpu_time']['mean']:.0f} CPU s/run"
                   + (f"; NOT resolved for {', '.join(unresolved)})" if unresolved else ")"))


def table_lines(rows, base, seeds):
    """The text table: per observable and setting, mean ± s.e., seed std, bias ± error, total."""
    run = base.run
    lines = [f"Knobs ({base.name}, {run.settle_time + run.warmup_time + run.record_time:g} τ per "
             f"run of which {run.record_time:g} τ recorded; seeds {', '.join(map(str, seeds))}; "
             "mean ± standard error over seeds; bias against the reference ± both standard "
             "errors in quadrature; σ1 = seed-to-seed standard deviation of one run; total = "
             "|bias| ⊕ σ1, the error of one run)"]
    for obs in OBSERVABLES:
        lines += _obs_lines(rows, base, obs)
    lines += _cost_lines(rows)
    return lines + ["", _best_line(rows, "within", "within the targets"),
                    _best_line(rows, "shown_within", "within the targets by 2 errors")]


def _panel(ax, rows, obs, k, unit):
    """One observable: each setting's total error (filled) and |bias| (open) against CPU time."""
    pts = []
    for r in rows:
        st, cpu = r["obs"][obs], r["cpu_time"]
        x = cpu["mean"]
        xerr = cpu["se"] if math.isfinite(cpu["se"]) else None
        color = "C3" if r["setting"] == REFERENCE else "C0"
        y = st.get("total", math.nan) * k
        if math.isfinite(x) and math.isfinite(y):
            stopped = bool(r["not_ok"])   # not usable: left out of the front, drawn as x
            ax.errorbar(x, y, xerr=xerr, yerr=st["total_err"] * k, fmt="x" if stopped else "o",
                        color="C7" if stopped else color, ms=5 if stopped else 4, capsize=2)
            ax.annotate(r["setting"] + (f" ({len(r['not_ok'])} stopped)" if stopped else ""),
                        (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
            if not stopped:
                pts.append((x, y))
        b = abs(st.get("bias", math.nan)) * k
        if r["setting"] != REFERENCE and math.isfinite(x) and math.isfinite(b):
            ax.errorbar(x, b, yerr=st["bias_err"] * k if math.isfinite(st["bias_err"]) else None,
                        fmt="o", mfc="none", color="C1", ms=4, capsize=2, alpha=0.7)
    front = lower_front(pts)
    if front:
        ax.step(*zip(*front), where="post", color="k", lw=1, label="lower front (total)")
    ax.errorbar([], [], fmt="o", color="C0", ms=4, label="total error of one run, |bias| ⊕ σ1")
    ax.errorbar([], [], fmt="o", mfc="none", color="C1", ms=4, label="|bias| ± its error")
    ax.errorbar([], [], fmt="x", color="C7", ms=5, label="runs stopped by the watchdog")
    ax.axhline(TARGETS[obs] * k, color="C2", ls="-", lw=1,
               label=f"target, one run: {TARGETS[obs] * k:g} {unit}")
    ax.axhline(RESOLUTION[obs] * k, color="C2", ls="--", lw=1,
               label=f"bias resolution wanted: {RESOLUTION[obs] * k:g} {unit}")
    if any(math.isfinite(r["cpu_time"]["mean"]) for r in rows):
        ax.set_xscale("log")
    ax.set_xlabel("CPU time per run (s)")
    ax.set_ylabel(f"error ({unit})")
    ax.set_title(OBSERVABLES[obs][0] + (" (relative)" if OBSERVABLES[obs][2] else ""))
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7)


def plot(rows, path):
    """Total error of one run (θ_dyn, Γ0) and |bias| against CPU seconds per run, the lower front."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    _panel(axes[0], rows, "theta_dyn", 1.0, "°")
    _panel(axes[1], rows, "gamma0", 100.0, "%")
    fig.suptitle("DEM drum: the engine knobs' error against cost (over seeds; reference in red)")
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


# --------------------------------------------------------------------------- entry point
def seeds_of(spec):
    """``--seeds``: N (seeds 1..N) or an explicit list."""
    spec = [int(v) for v in spec]
    return list(range(1, spec[0] + 1)) if len(spec) == 1 else sorted(set(spec))


def plan(args):
    """(settings, seeds) asked for by ``--quick``, ``--knob-settings`` and ``--seeds``.

    Raises
    ------
    DEMError
        an unknown setting name, or no seed / a negative one.
    """
    from dem import DEMError

    settings = quick_settings() if args.quick else default_settings()
    if getattr(args, "knob_settings", None):
        known = {s.name: s for s in settings}
        unknown = [n for n in args.knob_settings if n not in known]
        if unknown:
            raise DEMError(f"unknown knob setting {', '.join(map(repr, unknown))}; known: "
                           f"{', '.join(known)}")
        settings = [known[REFERENCE]] + [known[n] for n in args.knob_settings if n != REFERENCE]
    spec = getattr(args, "seeds", None)
    if spec and (min(spec) < 0 or (len(spec) == 1 and spec[0] < 1)):
        raise DEMError(f"--seeds {' '.join(map(str, spec))}: give N >= 1 (seeds 1..N) or seeds >= 0")
    seeds = seeds_of(spec) if spec else ([1, 2] if args.quick else [1, 2, 3, 4])
    return settings, seeds


def run_knobs(args, base):
    """The knobs part of ``bench dem``: run the missing tasks, aggregate, write the results."""
    from runs.bench import command_line
    from runs.stages import write_json_atomic

    if args.quick:
        base = base.replace(run=QUICK_RUN)
    settings, seeds = plan(args)
    out = Path(args.out)
    records = run_tasks(base, settings, seeds, out, workers=args.workers,
                        run=not getattr(args, "report_only", False))
    rows = aggregate(records, settings, seeds)
    lines = table_lines(rows, base, seeds)
    best, shown = cheapest_within(rows), cheapest_within(rows, "shown_within")
    report = dict(command=command_line("runs.bench.dem"), scene=str(base.path),
                  quick=bool(args.quick), seeds=seeds, reference=REFERENCE,
                  targets=TARGETS, resolution=RESOLUTION, rows=rows,
                  cheapest_within=best["setting"] if best else None,
                  cheapest_shown_within=shown["setting"] if shown else None,
                  tasks=[records[k] for k in sorted(records)])
    write_json_atomic(out / "bench_knobs.json", report)
    (out / "bench_knobs.txt").write_text("\n".join(lines) + "\n")
    plot(rows, out / "bench_knobs.png")
    return rows, lines
