"""Sweeps: many scenes, each an independent task, on a process pool or a Dask cluster.

A sweep file (TOML)::

    [sweep]
    name = "drum-speed"
    base = "drum"                 # bundled scene name, or a path relative to this file
    stages = "run"                # "run" (the whole chain) or "simulate"
    seeds = [1]                   # each point of the grid is run once per seed

    [set]                         # changes applied to every task
    "run.record_time" = 500.0

    [grid]                        # the swept keys: every combination is a task
    "drum.froude" = [1e-3, 2e-3, 5e-3]

    [collect]                     # column name -> file.key.path inside the task's output
    gamma0_dimensionless = "calibration.gamma0_dimensionless.value"

    [fit]                         # optional: a power law y = a·x^b fitted to the results
    x = "drum.froude"
    y = "gamma0_dimensionless"
    expected_exponent = 0.5       # optional, reported beside the fit

Files a ``collect`` path can start with: ``summary`` (``dem/summary.json``),
``calibration`` (``cg/calibration.json``), ``comparison``
(``report/comparison.json``). Tasks run through one code path: a
:class:`concurrent.futures.Executor`, a local process pool or the executor of a
``dask.distributed.Client``. Each finished task leaves ``task.json`` in its
directory, so a rerun skips it; a failed task is reported by name with its error
and does not lose the others. The results are gathered into ``results.csv``,
``results.json`` and one PNG per collected column.
"""
from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import io
import itertools
import json
import math
import re
import tomllib
import traceback
from pathlib import Path

from runs.stages import digest, publish, write_json_atomic

COLLECT_FILES = {"summary": "dem/summary.json", "calibration": "cg/calibration.json",
                 "comparison": "report/comparison.json"}


class SweepError(ValueError):
    """A bad sweep file; one line naming the file and the key."""


@dataclasses.dataclass(frozen=True)
class Task:
    name: str
    scene_text: str
    scene_path: str
    changes: dict
    stages: str
    out: str
    collect: dict


@dataclasses.dataclass
class Sweep:
    name: str
    path: Path
    base: Path
    stages: str
    seeds: list
    fixed: dict
    grid: dict
    collect: dict
    fit: dict | None


def load_sweep(path) -> Sweep:
    """Read and check a sweep file (one-line :class:`SweepError` on a bad one)."""
    from runs import scene_path

    path = Path(path)
    if not path.is_file():
        raise SweepError(f"{path}: no such sweep file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})") from None
    known = {"sweep", "set", "grid", "collect", "fit"}
    for k in data:
        if k not in known:
            raise SweepError(f"{path}: unknown table [{k}]; known: {', '.join(sorted(known))}")
    s = data.get("sweep", {})
    for k in s:
        if k not in ("name", "base", "stages", "seeds"):
            raise SweepError(f"{path}: unknown key sweep.{k}; known: name, base, stages, seeds")
    if "base" not in s:
        raise SweepError(f"{path}: missing key sweep.base (a scene file or bundled scene name)")
    base = Path(s["base"])
    base = (path.parent / base) if base.suffix == ".toml" and not base.is_absolute() else \
        scene_path(s["base"])
    if not base.exists():
        raise SweepError(f"{path}: sweep.base = {s['base']!r}: no such scene")
    stages = s.get("stages", "run")
    if stages not in ("run", "simulate"):
        raise SweepError(f"{path}: sweep.stages = {stages!r}; allowed: 'run', 'simulate'")
    seeds = s.get("seeds", [None])
    if not isinstance(seeds, list) or not seeds:
        raise SweepError(f"{path}: sweep.seeds must be a non-empty list of integers")
    grid = data.get("grid", {})
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise SweepError(f"{path}: grid.{k} must be a non-empty list of values")
        if k.count(".") != 1:
            raise SweepError(f"{path}: grid key {k!r} must be 'table.key', e.g. 'drum.froude'")
        for x in v:   # grid values name the task directories: none may lead outside
            if isinstance(x, str) and not SAFE_NAME.fullmatch(x):
                raise SweepError(f"{path}: grid.{k} value {x!r} cannot name a task directory; "
                                 "allowed: letters, digits and _ . + - (not starting with .)")
    collect = data.get("collect", {})
    for k, v in collect.items():
        if not SAFE_NAME.fullmatch(k):   # a column names a figure file in the sweep directory
            raise SweepError(f"{path}: collect column {k!r} cannot name a file; allowed: "
                             "letters, digits and _ . + - (not starting with .)")
        head = str(v).split(".")[0]
        if head not in COLLECT_FILES:
            raise SweepError(f"{path}: collect.{k} = {v!r} must start with one of "
                             f"{', '.join(COLLECT_FILES)}")
        if stages == "simulate" and head != "summary":
            raise SweepError(f"{path}: collect.{k} reads {head}, which sweep.stages = "
                             "'simulate' does not produce")
    return Sweep(name=s.get("name", path.stem), path=path, base=base, stages=stages,
                 seeds=seeds, fixed=data.get("set", {}), grid=grid, collect=collect,
                 fit=data.get("fit"))


#: what may name a file or directory the sweep writes (nothing outside its directory)
SAFE_NAME = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]*")


def _changes_to_tables(changes):
    tables = {}
    for key, value in changes.items():
        table, name = key.split(".")
        tables.setdefault(table, {})[name] = value
    return tables


def tasks_of(sweep: Sweep, out: Path):
    """Every (grid point × seed) as a :class:`Task`, with a stable, readable name."""
    keys = list(sweep.grid)
    text = sweep.base.read_text()
    tasks = []
    for values in itertools.product(*(sweep.grid[k] for k in keys)):
        for seed in sweep.seeds:
            changes = dict(sweep.fixed)
            changes.update(zip(keys, values))
            if seed is not None:
                changes["scene.seed"] = seed
            label = "_".join(f"{k.split('.')[1]}={v:g}" if isinstance(v, (int, float))
                             else f"{k.split('.')[1]}={v}" for k, v in zip(keys, values))
            if seed is not None:
                label += f"_seed={seed}"
            name = label or "base"
            tasks.append(Task(name=name, scene_text=text, scene_path=str(sweep.base),
                              changes=changes, stages=sweep.stages, out=str(out / name),
                              collect=dict(sweep.collect)))
    return tasks


def _lookup(out, path):
    head, *keys = path.split(".")
    data = json.loads((Path(out) / COLLECT_FILES[head]).read_text())
    for k in keys:
        data = data[k]
    return data


def run_task(task: Task) -> dict:
    """Run one task (in a worker process); returns its row. Exceptions propagate."""
    from dem.scene import parse_scene

    scene = parse_scene(task.scene_text, task.scene_path)
    scene = scene.replace(**_changes_to_tables(task.changes)) if task.changes else scene
    out = Path(task.out)
    key = digest(dict(scene=task.scene_text, changes=task.changes, stages=task.stages))
    done = out / "task.json"
    if done.exists():
        rec = json.loads(done.read_text())
        if rec.get("key") == key:
            return rec["row"]
    if task.stages == "simulate":
        import dem

        dem.simulate(scene, out / "dem", force=True, resume=True, progress=False)
    else:
        from runs.pipeline import run_pipeline

        run_pipeline(scene, out, progress=False)
    row = dict(task=task.name, **task.changes)
    for col, path in task.collect.items():
        row[col] = _lookup(out, path)
    write_json_atomic(done, dict(key=key, row=row))
    return row


def make_executor(workers=2, scheduler=None):
    """A process pool, or the executor of a Dask client connected to ``scheduler``."""
    if scheduler is None:
        import multiprocessing as mp

        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")), None
    from dask.distributed import Client

    client = Client(scheduler) if isinstance(scheduler, str) else scheduler
    return client.get_executor(pure=False), client


def run_sweep(sweep, out=None, *, workers=2, scheduler=None, progress=None):
    """Run every task of ``sweep``; write the table and figures; return (rows, failures)."""
    import sys

    from tqdm import tqdm

    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    out = Path(out) if out is not None else Path("out") / "sweeps" / sweep.name
    out.mkdir(parents=True, exist_ok=True)
    tasks = tasks_of(sweep, out)
    executor, client = make_executor(workers, scheduler)
    rows, failures = {}, {}
    show = sys.stderr.isatty() if progress is None else progress
    try:
        futures = {executor.submit(run_task, t): t for t in tasks}
        with tqdm(total=len(tasks), unit="task", desc=sweep.name, disable=not show) as bar:
            for fut in cf.as_completed(futures):
                t = futures[fut]
                try:
                    rows[t.name] = fut.result()
                except Exception as exc:  # reported by name; the others are kept
                    failures[t.name] = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                    (Path(t.out)).mkdir(parents=True, exist_ok=True)
                    (Path(t.out) / "error.txt").write_text(
                        "".join(traceback.format_exception(exc)))
                bar.update(1)
    finally:
        executor.shutdown(wait=True)
        if client is not None and isinstance(scheduler, str):
            client.close()
    ordered = [rows[t.name] for t in tasks if t.name in rows]
    summary = dict(sweep=sweep.name, file=str(sweep.path), base=str(sweep.base),
                   tasks=len(tasks), finished=len(ordered), failures=failures, rows=ordered)
    if sweep.fit and ordered:
        summary["fit"] = fit_power_law(ordered, sweep.fit)
    write_json_atomic(out / "results.json", summary)
    _write_csv(out / "results.csv", ordered)
    _figures(sweep, ordered, summary.get("fit"), out)
    return summary


def fit_power_law(rows, fit):
    """Least-squares fit of log y = log a + b·log x; b's standard error from the covariance."""
    import numpy as np

    x = np.array([r[fit["x"]] for r in rows], dtype=float)
    y = np.array([r[fit["y"]] if r[fit["y"]] is not None else np.nan for r in rows], dtype=float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    res = dict(x=fit["x"], y=fit["y"], points=int(ok.sum()),
               expected_exponent=fit.get("expected_exponent"))
    if len(np.unique(x[ok])) < 2:
        return dict(res, exponent=None, exponent_uncertainty=None)
    lx, ly = np.log(x[ok]), np.log(y[ok])
    if ok.sum() > 2:
        (b, la), cov = np.polyfit(lx, ly, 1, cov=True)
        err = float(math.sqrt(cov[0, 0]))
    else:
        b, la = np.polyfit(lx, ly, 1)
        err = None
    return dict(res, exponent=float(b), exponent_uncertainty=err, prefactor=float(math.exp(la)))


def _write_csv(path, rows):
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow(r)
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as fh:
        fh.write(buf.getvalue())
    publish(tmp, path)


def _figures(sweep, rows, fit, out):
    if not rows or not sweep.grid:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from runs.figures import save_figure_atomic

    xkey = sweep.fit["x"] if sweep.fit else next(iter(sweep.grid))
    for col in sweep.collect:
        pts = [(r[xkey], r[col]) for r in rows
               if isinstance(r.get(col), (int, float)) and isinstance(r.get(xkey), (int, float))]
        if not pts:
            continue
        fig, ax = plt.subplots(figsize=(5.5, 4))
        x, y = np.array(pts, dtype=float).T
        ax.plot(x, y, "o", label="tasks")
        if fit and fit["y"] == col and fit.get("exponent") is not None:
            xs = np.geomspace(x.min(), x.max(), 50)
            lab = f"fit: exponent {fit['exponent']:.3g}"
            if fit.get("exponent_uncertainty") is not None:
                lab += f" ± {fit['exponent_uncertainty']:.2g}"
            ax.plot(xs, fit["prefactor"] * xs ** fit["exponent"], "k-", label=lab)
            if fit.get("expected_exponent") is not None:
                e = fit["expected_exponent"]
                ax.plot(xs, fit["prefactor"] * xs.mean() ** (fit["exponent"] - e) * xs ** e,
                        "k--", label=f"exponent {e:g} (model)")
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlabel(xkey)
        ax.set_ylabel(col)
        ax.set_title(f"sweep {sweep.name}")
        ax.legend(fontsize=8)
        fig.tight_layout()
        save_figure_atomic(fig, out / f"{col}.png")
        plt.close(fig)
