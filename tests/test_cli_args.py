"""Numbers and help texts of the command line: refused by argparse before any work; help without markup."""
from __future__ import annotations

import pytest

from runs.cli import build_parser, main


@pytest.mark.parametrize("argv,option", [
    (["movie", "t.h5", "--fps", "0"], "--fps"),
    (["movie", "t.h5", "--fps", "-5"], "--fps"),
    (["movie", "t.h5", "--stride", "0"], "--stride"),
    (["export", "t.h5", "--stride", "-1"], "--stride"),
    (["coarse-grain", "t.h5", "-o", "x", "--width", "nan"], "--width"),
    (["coarse-grain", "t.h5", "-o", "x", "--spacing", "-0.25"], "--spacing"),
    (["coarse-grain", "t.h5", "-o", "x", "--blocks", "0"], "--blocks"),
    (["calibrate", "x", "--band", "0.2", "inf"], "--band"),
    (["sweep", "s.toml", "--workers", "0"], "--workers"),
    (["bench", "continuum", "--cases", "nope"], "--cases"),
    (["bench", "threads", "--repeat", "0"], "--repeat"),
    (["bench", "dem-skips", "--heap-record-time", "-1"], "--heap-record-time"),
    (["bench", "restore-effect", "--interval", "0"], "--interval"),
    (["bench", "stability", "--parts", "drum,nope"], "--parts"),
])
def test_bad_numbers_are_usage_errors_before_any_work(tmp_path, monkeypatch, capsys, argv,
                                                      option):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.h5").write_text("not read: the arguments are refused first\n")
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert f"argument {option}" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [tmp_path / "t.h5"]     # nothing made


def _parsers(parser, prefix="avalanche"):
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action.choices, dict):          # the sub-commands
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{prefix} {name}")


def test_help_has_no_restructuredtext_markup():
    seen = 0
    for name, parser in _parsers(build_parser()):
        text = parser.format_help()
        assert "``" not in text and ":func:" not in text and ":mod:" not in text, name
        seen += 1
    assert seen > 15


def test_export_help_describes_export_only():
    parsers = dict(_parsers(build_parser()))
    text = parsers["avalanche export"].format_help()
    assert "extended XYZ" in text and "movie" not in text.lower()
