"""Imports run one way (STYLE.md principle 16, docs/design.md "What each folder owns").

Read from the source with :mod:`ast`, never by importing: the stages (``dem``,
``coarse_grain``, ``continuum``) never import the composition (``runs``) nor what
their folder must not know about, and the modules of the repository import no
module that imports them back, directly or through others.

Imports inside functions count. They are how the suite keeps heavy modules (numba
kernels, matplotlib, h5netcdf) out of the CLI's start, not a licence to import in a
circle: a cycle through a function-level import still ties two modules together
(each needs the other to work, and neither can move or be tested alone), so it is
reported like any other. ``importlib.import_module`` by a computed name (the CLI's
and the benches' registries) is not an import statement and is not followed.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dem", "coarse_grain", "continuum", "runs")
#: what each stage must not import (top-level names; docs/design.md)
FORBIDDEN = {
    "dem": {"runs", "coarse_grain", "continuum"},
    "coarse_grain": {"runs", "continuum", "pymunk"},
    "continuum": {"runs", "dem", "coarse_grain", "pymunk", "h5py"},
}
#: the one exception: the suite's file policy has its home in dem.atomic (standard library
#: only), which every stage writes with
FILE_POLICY = "dem.atomic"


def repo_modules(root=ROOT):
    """Dotted name -> path of every module of the repository's packages."""
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = path
    return mods


def import_statements(name, path, known):
    """(imported name, line, inside a function) of every import statement of a module.

    ``from a import b`` names ``a.b`` when that is a module of ``known``, else ``a``;
    relative imports are made absolute.
    """
    is_pkg = path.name == "__init__.py"
    found = []

    def visit(node, lazy):
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                found.extend((a.name, child.lineno, inner) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = name.split(".") if is_pkg else name.split(".")[:-1]
                    parts = parts[:len(parts) - child.level + 1]
                    base = ".".join(parts + ([child.module] if child.module else []))
                for a in child.names:
                    full = f"{base}.{a.name}"
                    found.append((full if full in known else base, child.lineno, inner))
            visit(child, inner)

    visit(ast.parse(path.read_text(), filename=str(path)), False)
    return found


def _owner(target, known):
    """The repository module an imported name loads (its longest known prefix), or None."""
    while target and target not in known:
        target = target.rpartition(".")[0]
    return target or None


def import_graph(root=ROOT):
    """Module -> {imported repository module: (line, inside a function)}, all imports."""
    mods = repo_modules(root)
    graph = {}
    for name, path in mods.items():
        edges = graph.setdefault(name, {})
        for target, line, lazy in import_statements(name, path, mods):
            owner = _owner(target, mods)
            if owner and owner != name:
                edges.setdefault(owner, (line, lazy))
    return graph


def cycles(graph):
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def connect(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on.discard(comp[-1])
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return sorted(out)


def test_cycle_finder_finds_a_cycle_through_others():
    graph = {"a": {"b": 0}, "b": {"c": 0}, "c": {"a": 0}, "d": {"a": 0}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b": 0}, "b": {}}) == []


def test_graph_sees_function_level_and_relative_imports(tmp_path):
    pkg = tmp_path / "runs"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "x.py").write_text("def f():\n    from . import y\n")
    (pkg / "y.py").write_text("from runs.x import f\n")
    for other in PACKAGES[:-1]:
        (tmp_path / other).mkdir()
    graph = import_graph(tmp_path)
    assert graph["runs.x"] == {"runs.y": (2, True)}
    assert cycles(graph) == [["runs.x", "runs.y"]]


@pytest.mark.parametrize("stage", sorted(FORBIDDEN))
def test_stage_imports_nothing_it_must_not_know(stage):
    mods = repo_modules()
    bad = [f"{path.relative_to(ROOT)}:{line} imports {target}"
           + (" (inside a function)" if lazy else "")
           for name, path in mods.items() if name.split(".")[0] == stage
           for target, line, lazy in import_statements(name, path, mods)
           if target.split(".")[0] in FORBIDDEN[stage] and target != FILE_POLICY]
    assert not bad, "\n".join(bad)


def test_no_two_modules_import_each_other():
    graph = import_graph()
    lines = []
    for comp in cycles(graph):
        lines.append("cycle: " + ", ".join(comp))
        lines += [f"  {m} -> {t} (line {line}{', inside a function' if lazy else ''})"
                  for m in comp for t, (line, lazy) in sorted(graph[m].items()) if t in comp]
    assert not lines, "\n".join(lines)


#: the LAMMPS engine's modules and the engine-neutral ones they share with the Pymunk
#: scenes (docs/design.md, dem/): none of them, nor any repository module they import (at
#: the top or in a function), imports Pymunk, so the LAMMPS engine runs without it
NO_PYMUNK = ("dem.grains", "dem.geometry", "dem.result", "dem.lammps_engine", "dem.lammps_drum",
             "dem.lammps_heap", "dem.lammps_incline")
#: the Pymunk imports the rule allows, both inside a function: the version strings a run
#: records (dem.result.versions) and the checkpoint's pickling patch (only when Pymunk is
#: imported already: there is a space to pickle)
PYMUNK_ALLOWED = {("dem.result", "pymunk"), ("dem.checkpoint", "pymunk.space")}


def test_the_lammps_engine_and_the_neutral_modules_import_no_pymunk():
    graph, mods = import_graph(), repo_modules()
    reach, todo = set(), list(NO_PYMUNK)
    while todo:
        name = todo.pop()
        if name not in reach:
            reach.add(name)
            todo += graph.get(name, {})
    assert {"dem.scene", "dem.grains", "dem.geometry"} <= reach
    bad = [f"{mods[name].relative_to(ROOT)}:{line} imports {target}"
           + (" (inside a function)" if lazy else "")
           for name in sorted(reach)
           for target, line, lazy in import_statements(name, mods[name], mods)
           if target.split(".")[0] == "pymunk" and not (lazy and (name, target) in PYMUNK_ALLOWED)]
    assert not bad, "\n".join(bad)


#: the stages whose public face runs/ is held to (the names of their ``__all__``)
FACED = ("continuum", "coarse_grain", "dem")


def _face(pkg):
    """The names of a stage's ``__all__`` (the package is imported: its face is computed
    from its table of lazy names; importing it loads no submodule)."""
    import importlib

    return set(importlib.import_module(pkg).__all__)


@pytest.mark.parametrize("pkg", FACED)
def test_runs_uses_only_the_public_face(pkg):
    """runs/ is the wiring: of a faced stage it uses only the names of its ``__all__``
    (``from pkg import name``, ``pkg.name``): no ``from pkg.sub import``, no ``import
    pkg.sub``, no ``pkg.sub.name`` past the face."""
    face, bad = _face(pkg), []
    for path in sorted((ROOT / "runs").rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        where = path.relative_to(ROOT)
        # ``pkg.name`` is the stage's only where the file imports it as that name (a local
        # ``dem`` holding the DEM's measures is not the package)
        imported = any(isinstance(n, ast.Import) and any(a.name == pkg and a.asname is None
                                                          for a in n.names)
                       for n in ast.walk(tree))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                if node.module.startswith(pkg + "."):
                    bad.append(f"{where}:{node.lineno}: from {node.module} import ...")
                elif node.module == pkg:
                    bad += [f"{where}:{node.lineno}: from {pkg} import {a.name}"
                            for a in node.names if a.name not in face]
            elif isinstance(node, ast.Import):
                bad += [f"{where}:{node.lineno}: import {a.name}" for a in node.names
                        if a.name.startswith(pkg + ".")]
            elif imported and isinstance(node, ast.Attribute) and \
                    isinstance(node.value, ast.Name) and node.value.id == pkg and \
                    node.attr not in face:
                bad.append(f"{where}:{node.lineno}: {pkg}.{node.attr}")
    assert not bad, "past the public face:\n" + "\n".join(bad)


@pytest.mark.parametrize("pkg", FACED)
def test_the_face_resolves(pkg):
    """Every name of a faced stage's face is there (its lazy table points at real names)."""
    import importlib

    mod = importlib.import_module(pkg)
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, missing


def test_every_scene_kind_has_one_entry_of_what_runs_does_with_it():
    """runs.kinds holds one entry per kind of dem.KINDS; the functions each names exist;
    a kind a continuum case predicts has its comparison and its validation's measure and
    prediction, and one that does not (the incline) has none."""
    import dem
    from runs.kinds import KINDS, PREDICTED

    assert tuple(KINDS) == tuple(dem.KINDS)
    for name, k in KINDS.items():
        refs = (k.compare_ref, k.measure_ref, k.predict_ref)
        if k.continuum:
            assert all(refs), name
            assert callable(k.compare) and callable(k.measure) and callable(k.predict)
        else:
            assert not any(refs) and name not in PREDICTED
        if k.profile_distance_ref:
            assert callable(k.profile_distance)
    assert [k for k in KINDS if KINDS[k].calibrates_itself] == ["drum"]
    assert [k for k in KINDS if KINDS[k].transient] == ["avalanche"]


def test_the_file_policy_is_a_leaf_of_the_standard_library():
    """dem.atomic, which every stage imports for its files, imports nothing of the
    repository and no third-party package (loading it loads no numpy, no engine)."""
    import subprocess
    import sys

    code = ("import sys, dem.atomic; print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('dem', 'numpy', 'pymunk', 'h5py', 'coarse_grain', 'continuum')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert out.strip() == "['dem', 'dem.atomic']"
