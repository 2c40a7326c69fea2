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
(``report/comparison.json``).

A sweep is checked whole when it is loaded, before any task runs (one
:class:`SweepError` line naming the file and the key): the ``set`` and ``grid``
keys against the scene's schema (a table of the base scene's kind), every task's
scene built with :meth:`~dem.scene.Scene.replace` so the scene's own range checks
run, the seeds (integers >= 0), distinct task names, the ``collect`` paths
against what the writers of those files put there for this scene kind
(:func:`output_schema`) and the ``fit`` columns. A heap or avalanche sweep is
calibrated on one drum for every task, the one chosen for the base scene with its
``set`` (:func:`runs.pipeline.calibration_scene`), so that the grid does not switch
calibrations half-way (an avalanche-length sweep would otherwise cross from the
small drum to the full one); its materials must match every task's. Tasks run through one code path: a
:class:`concurrent.futures.Executor`, a local process pool or the executor of a
``dask.distributed.Client``. Each finished task leaves ``task.json`` in its
directory, so a rerun skips it; a failed task is reported by name with its error
and does not lose the others. The results are gathered into ``results.csv``,
``results.json`` and one PNG per collected column.
"""
from __future__ import annotations

import ast
import csv
import dataclasses
import io
import itertools
import json
import math
import re
import tomllib
from pathlib import Path

from runs.executors import failure_line, run_tasks, write_failure
from runs.kinds import kind_of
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
    calibrate_on: str | None = None   # the drum scene calibrating a heap or an avalanche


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
    calibrate_on: Path | None = None   # see the module doc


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
    name = s.get("name", path.stem)
    if not isinstance(name, str) or not SAFE_NAME.fullmatch(name):
        raise SweepError(f"{path}: sweep.name = {name!r} cannot name the sweep's directory; "
                         "allowed: letters, digits and _ . + - (not starting with .)")
    sweep = Sweep(name=name, path=path, base=base, stages=stages, seeds=seeds,
                  fixed=data.get("set", {}), grid=grid, collect=collect, fit=data.get("fit"))
    check_sweep(sweep)
    return sweep


#: what may name a file or directory the sweep writes (nothing outside its directory)
SAFE_NAME = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]*")


def _scene_error(path, where, exc, scene):
    """A scene's error as the sweep's: the sweep file and the key first."""
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    for prefix in (f"{scene.path}: ", "<scene>: "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    return SweepError(f"{path}: {where}: {msg}")


def _check_key(path, where, key, scene):
    """``table.key`` of the scene's schema, in a table the base scene's kind uses."""
    from dem import TABLES, unused_table

    if not isinstance(key, str) or key.count(".") != 1:
        raise SweepError(f"{path}: {where} key {key!r} must be 'table.key', e.g. 'drum.froude'")
    table, _ = key.split(".")
    kind = scene.scene.kind
    if table not in TABLES or table == "changes":
        raise SweepError(f"{path}: {where} key {key!r}: no table [{table}] in a scene; "
                         f"known: {', '.join(t for t in TABLES if t != 'changes')}")
    if unused_table(table, kind):
        raise SweepError(f"{path}: {where} key {key!r}: [{table}] is not used by the base "
                         f"scene's kind {kind!r}")
    if key == "scene.kind":
        raise SweepError(f"{path}: {where} key 'scene.kind': a sweep cannot change the kind "
                         "of its base scene")


def _replaced(path, where, scene, changes):
    """``scene`` with ``changes`` ({"table.key": value}); its checks as a SweepError."""
    from dem import DEMError

    try:
        return scene.replace(**_changes_to_tables(changes)) if changes else scene
    except DEMError as exc:
        raise _scene_error(path, where, exc, scene) from None


def _check_seeds(path, seeds, scene):
    for seed in seeds:
        if seed is None:
            continue
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SweepError(f"{path}: sweep.seeds holds {seed!r}; allowed: integers >= 0")
        _replaced(path, "sweep.seeds", scene, {"scene.seed": seed})


def check_sweep(sweep: Sweep):
    """Every check of the module doc; sets ``sweep.calibrate_on``. Nothing runs."""
    from dem import DEMError
    from dem import load_scene

    path = sweep.path
    try:
        base = load_scene(sweep.base)
    except DEMError as exc:
        raise SweepError(f"{path}: sweep.base: {str(exc).splitlines()[0]}") from None
    if sweep.stages == "run" and not kind_of(base).continuum:   # the incline
        raise SweepError(f"{path}: sweep.stages = 'run' needs a drum, heap or avalanche base; "
                         "an incline sweeps with stages = 'simulate'")
    if not isinstance(sweep.fixed, dict):
        raise SweepError(f"{path}: [set] must be a table of 'table.key' = value")
    for key in sweep.fixed:
        _check_key(path, "set", key, base)
    if "scene.seed" in sweep.fixed or "scene.seed" in sweep.grid:
        raise SweepError(f"{path}: 'scene.seed' is set by sweep.seeds, not by [set] or [grid]")
    fixed = _replaced(path, "set", base, sweep.fixed)
    for key, values in sweep.grid.items():
        _check_key(path, "grid", key, base)
        for v in values:
            _replaced(path, f"grid {key!r} = {v!r}", fixed, {key: v})
    _check_seeds(path, sweep.seeds, fixed)
    if sweep.stages == "run" and not kind_of(base).calibrates_itself:
        from runs.pipeline import calibration_scene

        try:
            sweep.calibrate_on = calibration_scene(fixed)
        except DEMError as exc:
            raise _scene_error(path, "the calibration drum of the base scene", exc, fixed) \
                from None
    names = {}
    for task in tasks_of(sweep, Path(".")):   # every combination, with its cross-key checks
        where = f"grid point {task.name}"
        if "/" in task.name or task.name.startswith(".") or "\0" in task.name:
            raise SweepError(f"{path}: {where} cannot name a task directory")
        if task.name in names:
            raise SweepError(f"{path}: grid points {names[task.name]} and {task.changes} both "
                             f"name the task {task.name!r}; make the [grid] values distinct")
        names[task.name] = task.changes
        scene = _replaced(path, where, base, task.changes)
        if sweep.calibrate_on is not None:
            _check_calibration_drum(path, where, scene, sweep.calibrate_on)
    _check_collect(sweep, fixed)
    _check_fit(sweep)


def _check_calibration_drum(path, where, scene, drum_path):
    from dem import DEMError
    from dem import load_scene
    from runs.pipeline import check_same_materials

    try:
        check_same_materials(scene, load_scene(drum_path))
    except DEMError as exc:
        raise _scene_error(path, where, exc, scene) from None


def _check_collect(sweep, scene):
    schema = output_schema(scene, sweep.stages)
    for col, dotted in sweep.collect.items():
        if not isinstance(dotted, str):
            raise SweepError(f"{sweep.path}: collect.{col} = {dotted!r} must be a string "
                             "'file.key.path'")
        head, *keys = dotted.split(".")
        if head not in schema:
            why = ("the avalanche run writes no calibration.json (it is predicted with the "
                   "drum's)" if head == "calibration" and head in COLLECT_FILES else
                   f"the files of this sweep: {', '.join(schema)}")
            raise SweepError(f"{sweep.path}: collect.{col} = {dotted!r} cannot be read: {why}")
        node, at = schema[head], head
        for k in keys:
            if node is ANY:
                break
            if k not in node:
                import difflib

                close = difflib.get_close_matches(k, list(node), n=1, cutoff=0.6)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                known = ", ".join(node) if node else "none: it is a value"
                raise SweepError(f"{sweep.path}: collect.{col} = {dotted!r}: no key {k!r} "
                                 f"under {at}{hint}; known: {known}")
            node, at = node[k], f"{at}.{k}"


def _check_fit(sweep):
    fit = sweep.fit
    if fit is None:
        return
    if not isinstance(fit, dict):
        raise SweepError(f"{sweep.path}: [fit] must be a table (x, y, expected_exponent)")
    for k in fit:
        if k not in ("x", "y", "expected_exponent", "only_where"):
            raise SweepError(f"{sweep.path}: unknown key fit.{k}; known: x, y, "
                             "expected_exponent, only_where")
    columns = [*sweep.fixed, *sweep.grid, *sweep.collect] + (
        ["scene.seed"] if sweep.seeds != [None] else [])
    if "only_where" in fit and fit["only_where"] not in sweep.collect:
        raise SweepError(f"{sweep.path}: fit.only_where = {fit['only_where']!r} is not a "
                         f"collected column; collected: {', '.join(sweep.collect)}")
    for k in ("x", "y"):
        if fit.get(k) not in columns:
            raise SweepError(f"{sweep.path}: fit.{k} = {fit.get(k)!r} is not a column of the "
                             f"results; columns: {', '.join(columns)}")
    e = fit.get("expected_exponent")
    if e is not None and (isinstance(e, bool) or not isinstance(e, (int, float))
                          or not math.isfinite(e)):
        raise SweepError(f"{sweep.path}: fit.expected_exponent = {e!r} must be a number")


# -- what the output files hold -------------------------------------------------------------

#: below this node of a schema any key may follow (lists, free-form tables)
ANY = None


def output_schema(scene, stages="run"):
    """The keys a ``collect`` path may follow, per file: nested dicts, :data:`ANY`, ``{}`` (a value).

    Taken from the code that writes each file, for ``scene``'s kind:
    ``summary`` from the fields of :class:`dem.loop.SimulationResult`;
    ``calibration`` from :data:`continuum.CALIBRATION_KEYS` (which the loader
    refuses to go beyond) but the BCRE fits ``v_d`` and ``gamma`` (written by ``avalanche
    validate``), ``gamma0_flux`` for a heap and ``mu_stress`` with stresses only, as :class:`coarse_grain.Calibration` writes them; ``comparison``
    from the dictionary the kind's comparison builds (:func:`_written_dict`) and the
    pipeline's ``calibration_scene``.
    """
    from dem import SimulationResult

    summary = {f.name: ({} if f.name != "phases" else ANY)
               for f in dataclasses.fields(SimulationResult)}
    out = {"summary": summary}
    if stages == "simulate":
        return out
    kind = scene.scene.kind
    if not kind_of(kind).transient:   # a steady layer, calibrated
        from continuum import CALIBRATION_KEYS, ENTRY_FIELDS

        # v_d and gamma come from the model fits of avalanche validate, not from a run
        skip = {"v_d", "gamma"} | ({"gamma0_flux"} - set(kind_of(kind).calibration_extra))
        if not scene.run.stresses:
            skip.add("mu_stress")
        cal = {k: {f: {} for f in ENTRY_FIELDS} for k in CALIBRATION_KEYS if k not in skip}
        out["calibration"] = dict(cal, method=ANY)
    out["comparison"] = comparison_schema(kind)
    return out


def comparison_schema(kind):
    """The keys of ``comparison.json`` for a scene ``kind`` (see :func:`output_schema`)."""
    from types import SimpleNamespace

    from runs.pipeline import calibration_record

    writer = kind_of(kind).compare
    schema = _written_dict(writer)
    if schema is ANY:
        return ANY
    dry = calibration_record(SimpleNamespace(name="", path=""), "")
    return dict(schema, calibration_scene={k: {} for k in dry})


def _written_dict(func):
    """The nested keys of the dictionary ``func`` passes to ``write_json_atomic``.

    Read from its source (:mod:`ast`): ``dict(key=...)`` calls and ``{...}``
    literals, followed through local names, nested and module-level helpers that
    return them, and ``result["key"] = ...``; what cannot be followed is :data:`ANY`.
    """
    import inspect
    import textwrap

    try:
        module = ast.parse(inspect.getsource(inspect.getmodule(func)))
        body = ast.parse(textwrap.dedent(inspect.getsource(func))).body[0]
    except (OSError, TypeError, SyntaxError, IndexError):
        return ANY
    return _AstDicts(module, body).written()


def _imported_functions(module):
    """The functions a module imports by name at its top (``from pkg.mod import f``), as AST.

    A writer's helpers may live in a shared module (the comparisons' error figures in
    :mod:`runs.compare.common`): :class:`_AstDicts` follows them like its own.
    """
    import importlib
    import inspect
    import textwrap

    funcs = {}
    for node in module.body:
        if not (isinstance(node, ast.ImportFrom) and node.module and node.level == 0):
            continue
        try:
            mod = importlib.import_module(node.module)
        except ImportError:
            continue
        for alias in node.names:
            obj = getattr(mod, alias.name, None)
            if not inspect.isfunction(obj):
                continue
            try:
                tree = ast.parse(textwrap.dedent(inspect.getsource(obj))).body[0]
            except (OSError, TypeError, SyntaxError, IndexError):
                continue
            funcs[alias.asname or alias.name] = tree
    return funcs


class _AstDicts:
    """Follows a function's source to the keys of the dict it writes (see :func:`_written_dict`)."""

    LEAF_CALLS = {"float", "int", "str", "bool", "len", "round", "abs"}

    def __init__(self, module, func):
        self.funcs = _imported_functions(module)
        self.funcs.update({n.name: n for n in module.body if isinstance(n, ast.FunctionDef)})
        self.funcs.update({n.name: n for n in ast.walk(func) if isinstance(n, ast.FunctionDef)
                           and n is not func})
        self.func = func
        self.depth = 0

    def written(self):
        for node in ast.walk(self.func):
            if (isinstance(node, ast.Call) and getattr(node.func, "id", "") == "write_json_atomic"
                    and len(node.args) == 2 and isinstance(node.args[1], ast.Name)):
                name = node.args[1].id
                schema = self.name(name, self.func)
                if not isinstance(schema, dict):
                    return ANY
                for sub in ast.walk(self.func):   # result["key"] = ...
                    if (isinstance(sub, ast.Assign) and len(sub.targets) == 1
                            and isinstance(sub.targets[0], ast.Subscript)
                            and getattr(sub.targets[0].value, "id", "") == name
                            and isinstance(sub.targets[0].slice, ast.Constant)):
                        schema[sub.targets[0].slice.value] = self.expr(sub.value, self.func)
                return schema
        return ANY

    def name(self, name, scope):
        values = [n.value for n in ast.walk(scope) if isinstance(n, ast.Assign)
                  and len(n.targets) == 1 and getattr(n.targets[0], "id", None) == name]
        if not values:
            return ANY
        return self.union([self.expr(v, scope) for v in values])

    def union(self, schemas):
        if any(s is ANY for s in schemas):
            return ANY
        out = {}
        for s in schemas:
            for k, v in s.items():
                out[k] = self.union([out[k], v]) if k in out else v
        return out

    def expr(self, node, scope):
        self.depth += 1
        try:
            if self.depth > 30:
                return ANY
            if isinstance(node, ast.Dict):
                if not all(isinstance(k, ast.Constant) for k in node.keys):
                    return ANY
                return {k.value: self.expr(v, scope) for k, v in zip(node.keys, node.values)}
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                fname = node.func.id
                if fname == "dict":
                    parts = [self.expr(a, scope) for a in node.args]
                    if any(kw.arg is None for kw in node.keywords):
                        return ANY
                    parts.append({kw.arg: self.expr(kw.value, scope) for kw in node.keywords})
                    return self.union(parts)
                if fname in self.LEAF_CALLS:
                    return {}
                if fname in self.funcs:
                    f = self.funcs[fname]
                    returns = [r.value for r in ast.walk(f) if isinstance(r, ast.Return)
                               and r.value is not None]
                    return self.union([self.expr(r, f) for r in returns]) if returns else ANY
                return ANY
            if isinstance(node, ast.Name):
                return self.name(node.id, scope)
            if isinstance(node, ast.IfExp):
                return self.union([self.expr(node.body, scope), self.expr(node.orelse, scope)])
            if isinstance(node, (ast.Constant, ast.JoinedStr, ast.BinOp, ast.UnaryOp,
                                 ast.Compare, ast.BoolOp)):
                return {}
            return ANY
        finally:
            self.depth -= 1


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
                              collect=dict(sweep.collect),
                              calibrate_on=str(sweep.calibrate_on) if sweep.calibrate_on
                              else None))
    return tasks


def _lookup(out, path):
    head, *keys = path.split(".")
    file = Path(out) / COLLECT_FILES[head]
    data = json.loads(file.read_text())
    for k in keys:
        try:
            data = data[int(k)] if isinstance(data, list) else data[k]
        except (KeyError, IndexError, ValueError, TypeError):
            raise SweepError(f"{file}: collect path {path!r}: no {k!r} there") from None
    return data


def run_task(task: Task) -> dict:
    """Run one task (in a worker process); returns its row. Exceptions propagate."""
    from dem import parse_scene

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

        run_pipeline(scene, out, progress=False, calibrate_on=task.calibrate_on)
    row = dict(task=task.name, **task.changes)
    for col, path in task.collect.items():
        row[col] = _lookup(out, path)
    write_json_atomic(done, dict(key=key, row=row))
    return row


def run_sweep(sweep, out=None, *, workers=2, scheduler=None, progress=None):
    """Run every task of ``sweep``; write the table and figures; return (rows, failures)."""
    import sys

    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    out = Path(out) if out is not None else Path("out") / "sweeps" / sweep.name
    out.mkdir(parents=True, exist_ok=True)
    tasks = tasks_of(sweep, out)
    rows, failures = {}, {}
    show = sys.stderr.isatty() if progress is None else progress
    for t, row, exc in run_tasks(run_task, tasks, workers=workers, scheduler=scheduler,
                                 desc=sweep.name, progress=show):
        if exc is None:
            rows[t.name] = row
        else:  # reported by name; the others are kept
            failures[t.name] = failure_line(exc)
            write_failure(t.out, exc)
    ordered = [rows[t.name] for t in tasks if t.name in rows]
    summary = dict(sweep=sweep.name, file=str(sweep.path), base=str(sweep.base),
                   calibration_scene=str(sweep.calibrate_on) if sweep.calibrate_on else None,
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

    # ``only_where``: a collected column that must be true for a row to be fitted (a heap
    # that is not at steady state is left out, and named)
    flag = fit.get("only_where")
    left_out = [r.get("task") for r in rows if flag and r.get(flag) is not True]
    rows = [r for r in rows if not flag or r.get(flag) is True]
    x = np.array([r[fit["x"]] for r in rows], dtype=float)
    y = np.array([r[fit["y"]] if r[fit["y"]] is not None else np.nan for r in rows], dtype=float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    res = dict(x=fit["x"], y=fit["y"], points=int(ok.sum()),
               expected_exponent=fit.get("expected_exponent"))
    if flag:
        res.update(only_where=flag, left_out=left_out)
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
        # a flag (true/false) is a column of the table, not a figure
        pts = [(r[xkey], r[col]) for r in rows
               if isinstance(r.get(col), (int, float)) and not isinstance(r.get(col), bool)
               and isinstance(r.get(xkey), (int, float))]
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
