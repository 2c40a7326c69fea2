"""``avalanche report DIR``: one HTML page with a run's figures (embedded) and numbers.

It gathers what the stages left under DIR (any depth): every PNG, the
``calibration.json`` and ``comparison.json`` figures as tables, the terminal
table, and each stage's ``stage-<name>.json`` (hash, settings, when it ran). The page
is self-contained: images are embedded as base64, so it can be mailed or
archived on its own.
"""
from __future__ import annotations

import base64
import datetime
import errno
import html
import json
from pathlib import Path

from dem import write_atomic
from runs.argcheck import check_out_file


def register(subparsers):
    p = subparsers.add_parser("report", help="gather a run's figures and numbers into one HTML page",
                              description=__doc__.splitlines()[0])
    p.add_argument("directory", type=Path, metavar="DIR", help="a run directory (avalanche run -o DIR)")
    p.add_argument("-o", "--out", type=Path, help="HTML file (default: DIR/report.html)")
    p.add_argument("--force", action="store_true", help="overwrite an existing page")
    p.set_defaults(func=run)


def _flatten(obj, prefix=""):
    rows = []
    if isinstance(obj, dict):
        if set(obj) >= {"value"} and not any(isinstance(v, dict) for v in obj.values()):
            unc = obj.get("uncertainty")
            val = obj.get("value")
            text = _num(val) + (f" ± {_num(unc)}" if unc is not None else "")
            return [(prefix, text, obj.get("unit", ""))]
        for k, v in obj.items():
            rows += _flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(obj, list) and all(not isinstance(v, (dict, list)) for v in obj):
        rows.append((prefix, ", ".join(_num(v) for v in obj), ""))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            rows += _flatten(v, f"{prefix}[{i}]")
    else:
        rows.append((prefix, _num(obj), ""))
    return rows


def _num(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return "—" if v is None else str(v)


def _table(rows):
    body = "".join(f"<tr><td>{html.escape(a)}</td><td>{html.escape(b)}</td>"
                   f"<td>{html.escape(c)}</td></tr>" for a, b, c in rows)
    return f"<table><tr><th>quantity</th><th>value</th><th>unit</th></tr>{body}</table>"


def _run_directory(directory):
    """``directory`` if it is a directory; else the reason it is not, as an OSError."""
    directory = Path(directory)
    if directory.is_dir():
        return directory
    if directory.exists():
        raise NotADirectoryError(errno.ENOTDIR, "exists and is not a directory (give a run "
                                 "directory)", str(directory))
    raise FileNotFoundError(errno.ENOENT, "no such run directory", str(directory))


class ReportError(ValueError):
    """A result file of the run directory that the page cannot show (one line, exit 2)."""


def _json_object(p, what):
    """The JSON object of the result file ``p`` (a ``what``), refused in one line when the
    file is not JSON text or not an object."""
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ReportError(f"{p}: not valid JSON (binary data)") from None
    except json.JSONDecodeError as exc:
        raise ReportError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno} column "
                          f"{exc.colno})") from None
    if not isinstance(data, dict):
        raise ReportError(f"{p}: not a {what} (expected an object, got a "
                          f"{type(data).__name__})")
    return data


def _image(p, directory):
    b64 = base64.b64encode(p.read_bytes()).decode()
    return (f"<h2>{html.escape(str(p.relative_to(directory)))}</h2>"
            f'<img alt="{html.escape(p.name)}" src="data:image/png;base64,{b64}">')


def _validation_parts(directory):
    """A validation directory (``avalanche validate``): its tables, then its own figures
    (not those of the runs below it)."""
    parts = [f"<h2>Validation</h2><pre>{html.escape((directory / 'validation.md').read_text())}"
             "</pre>"]
    return parts + [_image(p, directory) for p in sorted(directory.glob("*.png"))]


def build_report(directory: Path) -> str:
    directory = _run_directory(directory)
    parts = [f"<h1>Run report: {html.escape(directory.name)}</h1>",
             f"<p>Directory <code>{html.escape(str(directory.resolve()))}</code>, page made "
             f"{datetime.datetime.now().isoformat(timespec='seconds')}.</p>"]
    if (directory / "validation.md").is_file():
        return _page(directory, parts + _validation_parts(directory))
    found = False
    for name, title in (("table.txt", "Measured against predicted"),):
        for p in sorted(directory.rglob(name)):
            found = True
            parts.append(f"<h2>{title}</h2><pre>{html.escape(p.read_text())}</pre>")
    for name, title in (("comparison.json", "Comparison"), ("calibration.json", "Calibration"),
                        ("summary.json", "Simulation summary")):
        for p in sorted(directory.rglob(name)):
            found = True
            data = _json_object(p, title.lower().replace("simulation ", ""))
            parts.append(f"<h2>{title} <small>({html.escape(str(p.relative_to(directory)))})"
                         f"</small></h2>{_table(_flatten(data))}")
    for p in sorted(directory.rglob("*.png")):
        found = True
        parts.append(_image(p, directory))
    stages = sorted(directory.rglob("stage-*.json"))
    if stages:
        rows = []
        for p in stages:
            s = _json_object(p, "stage record")
            rows.append((s.get("stage", "?"), s.get("hash", ""), f"version {s.get('version', '')}"))
        parts.append("<h2>Stages</h2>" + _table(rows))
    if not found:
        raise FileNotFoundError(2, "no figures or results in the run directory", str(directory))
    return _page(directory, parts)


def _page(directory, parts):
    style = ("body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
             "padding:2px 8px;text-align:left}img{max-width:100%}pre{background:#f6f6f6;"
             "padding:1em;overflow:auto}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(directory.name)}"
            f"</title><style>{style}</style></head><body>{''.join(parts)}</body></html>\n")


def run(args):
    _run_directory(args.directory)
    out = check_out_file(args.out or args.directory / "report.html", args.force)
    page = build_report(args.directory)
    write_atomic(out, lambda fh: fh.write(page.encode("utf-8")), binary=True)
    print(f"wrote {out}")
    return 0
