"""The generated pages of docs/ are what `python -m runs.docs` gives now (runs/docs.py).

After a change of a scene key, a stored benchmark result, or a public docstring,
regenerate them with ``python -m runs.docs`` and commit them.
"""
from __future__ import annotations

import dataclasses
import re

import pytest

from runs import docs


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("docs")
    docs.generate(out)
    return out


@pytest.mark.parametrize("name", docs.GENERATED)
def test_committed_page_is_the_generated_one(generated, name):
    committed = docs.DOCS / name
    assert committed.exists(), f"{committed} is missing: run python -m runs.docs"
    assert committed.read_text() == (generated / name).read_text(), (
        f"docs/{name} is stale: run python -m runs.docs and commit it")


def test_generation_is_deterministic(generated, tmp_path):
    docs.generate(tmp_path)
    for name in docs.GENERATED:
        assert (tmp_path / name).read_text() == (generated / name).read_text()
    assert docs.main(["--check", "--out", str(tmp_path)]) == 0
    (tmp_path / "api.md").write_text("edited by hand\n")
    assert docs.main(["--check", "--out", str(tmp_path)]) == 1


def test_every_scene_key_is_listed_with_its_default(generated):
    from dem import scene as sc

    text = (generated / "scenes.md").read_text()
    for table, cls in sc._TABLE_TYPES.items():
        section = text.split(f"## `[{table}]`", 1)[1].split("\n## ", 1)[0]
        for f in dataclasses.fields(cls):
            row = next((ln for ln in section.splitlines() if ln.startswith(f"| `{f.name}` |")),
                       None)
            assert row is not None, f"[{table}] {f.name} missing from scenes.md"
            assert f"`{docs._toml(f.default)}`" in row


def test_every_stored_figure_is_linked_and_resolves(generated):
    text = (generated / "benchmarks.md").read_text()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    pngs = sorted(docs.RESULTS.glob("*/*.png"))
    assert pngs and len(links) == len(pngs)
    for link in links:
        assert (docs.DOCS / link).resolve().is_file(), link
    assert "/tmp/" not in "".join(links) and str(docs.ROOT) not in text


def test_scene_units_from_suffix_and_doc():
    assert docs._unit("length_d", "base length (d)") == "d"
    assert docs._unit("delta_deg", "tilt") == "°"
    assert docs._unit("flux", "bulk feed flux Q (d·√(g·d))") == "d·√(g·d)"
    assert docs._unit("checkpoint_interval", "between checkpoints (τ; 0 = none)") == "τ"
    assert docs._unit("friction", "grain-grain friction coefficient") == "—"
