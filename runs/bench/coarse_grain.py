"""Coarse-graining: kernel evaluations per second, cost against the simulation, Γ0 and θ_dyn plateaus.

Three parts:

1. **Throughput**: grain-node kernel evaluations per second of the numba
   spreading loop (Gaussian and Lucy), for 500 to 8000 random grains: the cost
   per grain stays constant (linear in N).
2. **Cost**: coarse-graining a drum trajectory (fields, per-frame surface and
   interface, fields.h5) and calibrating it, as a fraction of the wall time the
   DEM took to simulate it (``/parameters/summary/wall_time_s``; target < 10 %).
   Timed warm (numba's cache loaded); the first, cold call is reported too.
3. **Plateau**: Γ0·√(d/g) and θ_dyn (with their block uncertainties) against
   the kernel width (both kernels, at the default spacing) and the grid spacing
   (at the default width): the calibration must not depend on these choices
   within its uncertainty.

Writes ``bench_coarse_grain.json``, ``bench_coarse_grain.txt`` and
``bench_coarse_grain.png`` under ``--out`` (default ``out/bench/coarse_grain/``; the
stored results, ``runs/bench/results/coarse_grain/``, only with ``--out
runs/bench/results/coarse_grain --force``). Without ``--trajectory`` it first
simulates the bundled scene ``--scene`` (drum-small by default).
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from runs.bench import add_out_arguments, prepare_out

NAME = "coarse_grain"
RESULT = "bench_coarse_grain.json"
WIDTHS = {"gaussian": (0.25, 0.5, 0.75, 1.0), "lucy": (0.75, 1.5, 2.25, 3.0)}
SPACINGS = (0.125, 0.25, 0.5)


def add_arguments(parser):
    parser.add_argument("--trajectory", type=Path, default=None,
                        help="drum trajectory.h5 to coarse-grain (default: simulate --scene)")
    parser.add_argument("--scene", default="drum-small",
                        help="bundled scene simulated when no trajectory is given")
    add_out_arguments(parser, NAME, RESULT)
    parser.add_argument("--quick", action="store_true",
                        help="fewer widths and grain counts (under a minute after the DEM run)")


def _throughput(quick):
    from coarse_grain import kernels

    rng = np.random.default_rng(0)
    d = 1.0
    rows = []
    for kernel, w in (("gaussian", 0.5), ("lucy", 1.5)):
        for n in ((500, 2000) if quick else (500, 2000, 8000)):
            side = math.sqrt(n / 0.8) * d            # a dense square patch
            pos = rng.uniform(0, side, size=(n, 2))
            vel = rng.normal(size=(n, 2))
            mass = np.ones(n)
            radius = np.full(n, 0.5 * d)
            x = np.arange(-2, side + 2, 0.25 * d)
            kernels.spread_grains(x, x, kernel, w, pos[:10], vel[:10], mass[:10], radius[:10])
            reps, n_eval, t0 = 0, 0, time.perf_counter()
            while time.perf_counter() - t0 < (0.3 if quick else 1.0):
                _, ne = kernels.spread_grains(x, x, kernel, w, pos, vel, mass, radius)
                n_eval += ne
                reps += 1
            dt = time.perf_counter() - t0
            rows.append({"kernel": kernel, "width_d": w, "spacing_d": 0.25, "n_grains": n,
                         "evaluations_per_s": n_eval / dt,
                         "seconds_per_grain": dt / (reps * n)})
    return rows


def _simulate(scene, tmp):
    import dem
    from runs import scene_path

    out = Path(tmp) / "dem"
    dem.simulate(scene_path(scene), out, progress=False)
    return out / "trajectory.h5"


def _cost(traj, tmp):
    import coarse_grain
    from dem import TrajectoryReader

    with TrajectoryReader(traj) as tr:
        summary = tr.parameters.get("summary", {})
        n_frames, n_grains = tr.n_frames, tr.capacity
    wall = summary.get("wall_time_s")
    t0 = time.perf_counter()
    coarse_grain.coarse_grain_trajectory(traj, Path(tmp) / "cold", force=True, figures=False)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    cg = coarse_grain.coarse_grain_trajectory(traj, Path(tmp) / "warm", force=True,
                                              figures=False)
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    coarse_grain.calibrate_directory(Path(tmp) / "warm", force=True, figures=False)
    cal = time.perf_counter() - t0
    frac = (lambda s: s / wall if wall else float("nan"))
    return {"trajectory": str(traj), "n_frames": n_frames, "n_grains": n_grains,
            "simulation_wall_time_s": wall, "fields_compute_s": cg.cg_seconds,
            "coarse_grain_stage_s": warm, "coarse_grain_stage_cold_s": cold,
            "calibrate_s": cal, "kernel_evaluations": cg.n_kernel_evaluations,
            "fraction_fields": frac(cg.cg_seconds), "fraction_coarse_grain": frac(warm),
            "fraction_coarse_grain_and_calibrate": frac(warm + cal),
            "fraction_cold": frac(cold + cal), "target_fraction": 0.10}


def _calibrate(traj, tmp, kernel, width, spacing):
    import coarse_grain
    from coarse_grain import CoarseGrainError

    out = Path(tempfile.mkdtemp(dir=tmp))
    row = {"kernel": kernel, "width_d": width, "spacing_d": spacing,
           "std_per_direction_d": coarse_grain.kernels.std_per_direction(kernel, width)}
    try:
        coarse_grain.coarse_grain_trajectory(traj, out, kernel=kernel, width_d=width,
                                             spacing_d=spacing, force=True, figures=False)
        cal = coarse_grain.calibrate_directory(out, force=True, figures=False)
    except CoarseGrainError as exc:
        row["error"] = str(exc)
        return row
    v = cal.values
    row.update(gamma0_dimensionless=v["gamma0_dimensionless"][0],
               gamma0_dimensionless_unc=v["gamma0_dimensionless"][1],
               theta_dyn_deg=v["theta_dyn"][0], theta_dyn_unc=v["theta_dyn"][1],
               fit_r2_min=cal.method["fit_r2_min"])
    return row


def _table(report):
    lines = ["coarse-graining benchmark", "", "kernel throughput (spacing 0.25 d)",
             f"  {'kernel':9s} {'w/d':>5s} {'grains':>7s} {'evaluations/s':>14s} {'µs/grain':>9s}"]
    for r in report["throughput"]:
        lines.append(f"  {r['kernel']:9s} {r['width_d']:5.2f} {r['n_grains']:7d} "
                     f"{r['evaluations_per_s']:14.3e} {1e6 * r['seconds_per_grain']:9.2f}")
    c = report["cost"]
    wall = c["simulation_wall_time_s"]
    lines += ["", f"cost on {c['trajectory']} ({c['n_grains']} grains, {c['n_frames']} frames; "
              f"simulation {wall:.2f} s)" if wall else "", ]
    for key, label in (("fields_compute_s", "kernel fields"),
                       ("coarse_grain_stage_s", "coarse-grain stage (warm)"),
                       ("calibrate_s", "calibrate")):
        lines.append(f"  {label:28s} {c[key]:7.3f} s")
    lines += [f"  fraction of simulation time: fields {c['fraction_fields']:.1%}, "
              f"coarse-grain {c['fraction_coarse_grain']:.1%}, coarse-grain + calibrate "
              f"{c['fraction_coarse_grain_and_calibrate']:.1%} (cold {c['fraction_cold']:.1%}; "
              "target < 10 %)", "",
              "plateau: Γ0·√(d/g) and θ_dyn against the kernel and the grid",
              f"  {'kernel':9s} {'w/d':>5s} {'σ/d':>5s} {'dx/d':>6s} {'Γ0·√(d/g)':>16s} "
              f"{'θ_dyn (deg)':>15s} {'R² min':>7s}"]
    for r in report["plateau"]:
        head = (f"  {r['kernel']:9s} {r['width_d']:5.2f} {r['std_per_direction_d']:5.2f} "
                f"{r['spacing_d']:6.3f}")
        if "error" in r:
            lines.append(f"{head}  error: {r['error']}")
            continue
        lines.append(f"{head} {r['gamma0_dimensionless']:8.3f} ± {r['gamma0_dimensionless_unc']:5.3f}"
                     f" {r['theta_dyn_deg']:7.2f} ± {r['theta_dyn_unc']:4.2f} "
                     f"{r['fit_r2_min']:7.3f}")
    return "\n".join(lines) + "\n"


def _plot(report, path):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from coarse_grain import save_figure as _save

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    thr = report["throughput"]
    for kernel in WIDTHS:
        rr = [r for r in thr if r["kernel"] == kernel]
        axes[0].loglog([r["n_grains"] for r in rr], [r["seconds_per_grain"] * r["n_grains"]
                                                     for r in rr], "o-", label=kernel)
    axes[0].set_xlabel("grains")
    axes[0].set_ylabel("spreading time per frame (s)")
    axes[0].set_title("cost linear in N")
    axes[0].legend()
    rows = [r for r in report["plateau"] if "error" not in r]
    for kernel, marker in (("gaussian", "o"), ("lucy", "s")):
        for sp, color in zip(SPACINGS, ("C0", "C1", "C2")):
            rr = [r for r in rows if r["kernel"] == kernel and r["spacing_d"] == sp]
            if not rr:
                continue
            xs = [r["std_per_direction_d"] for r in rr]
            label = f"{kernel}, dx = {sp:g} d"
            axes[1].errorbar(xs, [r["gamma0_dimensionless"] for r in rr],
                             [r["gamma0_dimensionless_unc"] for r in rr], fmt=marker,
                             color=color, label=label, capsize=3)
            axes[2].errorbar(xs, [r["theta_dyn_deg"] for r in rr],
                             [r["theta_dyn_unc"] for r in rr], fmt=marker, color=color,
                             capsize=3)
    axes[1].set_xlabel("kernel standard deviation per direction / d")
    axes[1].set_ylabel("Γ0·√(d/g)")
    axes[1].legend(fontsize=7)
    axes[2].set_xlabel("kernel standard deviation per direction / d")
    axes[2].set_ylabel("θ_dyn (deg)")
    fig.suptitle("coarse-graining: cost and the plateau of the calibration")
    _save(fig, path)


def run(args):
    from coarse_grain import write_json
    from dem import write_atomic

    from runs import scene_path

    out = prepare_out(args, NAME, RESULT)
    if args.trajectory is not None and not Path(args.trajectory).is_file():
        raise FileNotFoundError(2, "no such trajectory", str(args.trajectory))
    if args.trajectory is None and not scene_path(args.scene).is_file():
        raise FileNotFoundError(2, "no such scene", str(args.scene))
    with tempfile.TemporaryDirectory() as tmp:
        traj = args.trajectory or _simulate(args.scene, tmp)
        report = {"throughput": _throughput(args.quick), "cost": _cost(traj, tmp)}
        plateau = []
        widths = {k: (v[1], v[3]) for k, v in WIDTHS.items()} if args.quick else WIDTHS
        for kernel, ws in widths.items():
            for w in ws:
                plateau.append(_calibrate(traj, tmp, kernel, w, 0.25))
        for sp in SPACINGS:
            if sp != 0.25:
                plateau.append(_calibrate(traj, tmp, "gaussian", 0.5, sp))
        report["plateau"] = plateau
    text = _table(report)
    print(text, end="")
    out.mkdir(parents=True, exist_ok=True)
    _plot(report, out / "bench_coarse_grain.png")
    write_atomic(out / "bench_coarse_grain.txt", lambda fh: fh.write(text))
    write_json(report, out / RESULT)       # last: the result that --force guards
    return 0
