"""Continuum solvers: L1 error against the exact solutions and wall time, 50 to 6400 cells.

For each exact case, each model it applies to and each scheme: the L1 error of R
(and of h) at the final time against :mod:`continuum.analytic` (small-slope form),
the wall time and the cell-updates per second, on grids from 50 to 6400 cells;
the observed order (least-squares slope over the four finest grids); a table
(``table.txt``, ``results.json``) and a log-log plot of error against run time with
the Pareto front of each case (``pareto.png``), under ``--out`` (default
``out/bench/continuum/``; the stored results, ``runs/bench/results/continuum/``, only with
``--out runs/bench/results/continuum --force``). Then the throughput of
Saint-Venant at 6400 cells on one core.
"""
from __future__ import annotations

import math
import time

import numpy as np

from runs.bench import add_out_arguments, prepare_out

NAME = "continuum"
RESULT = "results.json"
GRIDS = (50, 100, 200, 400, 800, 1600, 3200, 6400)
QUICK_GRIDS = (50, 100, 200, 400, 800)


def add_arguments(parser):
    add_out_arguments(parser, NAME, RESULT)
    parser.add_argument("--quick", action="store_true",
                        help=f"smaller sweep: grids {QUICK_GRIDS[0]}-{QUICK_GRIDS[-1]} cells")
    import continuum

    # every case's name (no model is loaded for the parser); a case without an exact
    # solution for any registered model is in no configuration
    cases = list(continuum.CASES)
    parser.add_argument("--cases", nargs="+", default=None, choices=cases, metavar="CASE",
                        help="restrict to these cases (of: " + ", ".join(cases) + ")")


def exact_cases():
    """The cases with an exact solution for at least one model (the benchmark's cases)."""
    import continuum

    return [case for case in continuum.CASES if continuum.exact_models(case)]


def configurations(cases=None):
    """(case, model, kwargs) of every exact case in the benchmark."""
    import continuum

    out = []
    for case in continuum.CASES:
        if cases and case not in cases:
            continue
        for model in continuum.exact_models(case):
            if case == "homogeneous" and continuum.get_model(model).EXCHANGE != "bcre":
                continue  # exact to round-off for the other laws (a test, not a benchmark)
            kw = {}
            if case == "drum":
                kw.update(start="steady", steady=False)  # the transient from the exact state
            if case == "heap":  # the front half-way down: a shock (SV) or a contact (BCRE)
                c = continuum.build_case("heap", model=model, n_cells=8, small_slope=True)
                kw["t_end"] = 0.5 * c.info["L"] / c.info["front_speed"]
            out.append((case, model, kw))
    return out


def observed_order(errors, grids):
    e, n = np.asarray(errors[-4:]), np.asarray(grids[-4:])
    if np.any(e <= 0):
        return float("nan")
    return float(-np.polyfit(np.log(n), np.log(e), 1)[0])


def throughput(n_cells=6400, repeat=3):
    """Cell-updates per second (N·steps/wall) of the default model (Saint-Venant) at
    n_cells, per scheme."""
    import continuum
    from continuum import Solver

    out = {}
    case = continuum.build_case("avalanche", model=continuum.DEFAULT_MODEL, n_cells=n_cells,
                                small_slope=True)
    for scheme in continuum.SCHEMES:
        solver = Solver(case.model, case.params, case.boundary, scheme=scheme,
                        small_slope=True)
        solver.advance(case.initial, case.t_end, max_steps=2)  # compile / load cache
        best = 0.0
        for _ in range(repeat):
            t0 = time.perf_counter()
            s = solver.advance(case.initial, case.t_end, max_steps=2000)
            wall = time.perf_counter() - t0
            best = max(best, n_cells * s.steps / wall)
        out[scheme] = best
    return out


def run(args) -> int:
    import continuum
    from continuum import save_figure, write_json
    from dem import write_atomic

    out = prepare_out(args, NAME, RESULT)
    grids = QUICK_GRIDS if args.quick else GRIDS
    configs = configurations(args.cases)
    if not configs:
        from continuum import ContinuumError

        raise ContinuumError(f"no exact case among {args.cases}: nothing to benchmark")
    rows = []
    continuum.solve("avalanche", n_cells=8, n_out=2)  # warm the numba cache
    for case, model, kw in configs:
        for scheme in continuum.SCHEMES:
            errs, errs_h, walls, rates = [], [], [], []
            for n in grids:
                r = continuum.solve(case, model=model, scheme=scheme, n_cells=n,
                                    small_slope=True, n_out=2, **kw)
                errs.append(r.l1_error("R"))
                errs_h.append(r.l1_error("h"))
                walls.append(r.wall_time)
                rates.append(r.cell_updates_per_second)
            rows.append(dict(case=case, model=model, scheme=scheme, grids=list(grids),
                             error_R=errs, error_h=errs_h, wall_time=walls,
                             cell_updates_per_s=rates, order_R=observed_order(errs, grids),
                             order_h=observed_order(errs_h, grids)))
            print(f"  {case:11s} {model:15s} {scheme:14s} order(R) {rows[-1]['order_R']:5.2f}"
                  f"  error {errs[-1]:.2e} m^2 in {walls[-1]:.3f} s", flush=True)
    tp = throughput()
    lines = [f"continuum benchmark: L1 error of R at t_end against the exact solution, "
             f"grids {grids[0]}-{grids[-1]} cells; order = LSQ slope over the 4 finest grids",
             f"{'case':11s} {'model':15s} {'scheme':14s} {'order R':>7s} {'order h':>7s} "
             f"{'err R @' + str(grids[-1]):>13s} {'wall (s)':>9s} {'Mcell-upd/s':>11s}"]
    for r in rows:
        lines.append(f"{r['case']:11s} {r['model']:15s} {r['scheme']:14s} {r['order_R']:7.2f} "
                     f"{r['order_h']:7.2f} {r['error_R'][-1]:13.3e} {r['wall_time'][-1]:9.3f} "
                     f"{r['cell_updates_per_s'][-1] / 1e6:11.1f}")
    lines.append("")
    lines.append("Saint-Venant avalanche at 6400 cells, one core, cell-updates per second "
                 "(steps x cells / wall; target >= 1e7):")
    for scheme, v in tp.items():
        lines.append(f"  {scheme:14s} {v:.3e}  {'OK' if v >= 1e7 else 'BELOW TARGET'}")
    text = "\n".join(lines)
    print(text)
    fig = pareto_figure(rows)     # everything made before the first file is written
    out.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out / "pareto.png")
    write_atomic(out / "table.txt", lambda fh: fh.write(text + "\n"))
    write_json(out / RESULT, {"grids": list(grids), "rows": rows,
                              "throughput_6400_cell_updates_per_s": tp,
                              "units": {"error": "m^2", "wall_time": "s"}})
    print(f"wrote {out / 'table.txt'}, {out / RESULT}, {out / 'pareto.png'}")
    return 0


def pareto_front(times, errors):
    """Indices of the non-dominated (time, error) points, sorted by time."""
    order = np.argsort(times)
    front, best = [], math.inf
    for i in order:
        if errors[i] < best:
            front.append(i)
            best = errors[i]
    return front


def pareto_figure(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    ncol = 3
    nrow = math.ceil(len(cases) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 4 * nrow), squeeze=False)
    markers = {"upwind": "o", "muscl-minmod": "s", "muscl-vanleer": "^"}
    for ax, case in zip(axes.flat, cases):
        pts_t, pts_e = [], []
        for r in (r for r in rows if r["case"] == case):
            t = np.maximum(r["wall_time"], 1e-6)
            e = np.maximum(r["error_R"], 1e-300)
            ax.loglog(t, e, marker=markers[r["scheme"]], ms=4, lw=1,
                      label=f"{r['model']}, {r['scheme']} (p={r['order_R']:.2f})")
            pts_t += list(t)
            pts_e += list(e)
        f = pareto_front(np.array(pts_t), np.array(pts_e))
        ax.loglog(np.array(pts_t)[f], np.array(pts_e)[f], "k--", lw=2, alpha=0.5,
                  label="Pareto front")
        ax.set_title(case)
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("L1 error of R (m$^2$)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(cases):]:
        ax.axis("off")
    fig.tight_layout()
    return fig
