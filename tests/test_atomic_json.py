"""Every JSON writer of the suite: the same policy, the same file, written all or nothing.

The policy has one home, ``dem.atomic`` (standard library only), which every stage
writes with: ``coarse_grain.io.write_json``, ``continuum.io.write_json`` and
``runs.stages.write_json_atomic`` are it behind each stage's own name and argument
order; each is tested here as a user calls it. Policy: NaN and ±inf are written as ``null`` ("not measured /
undefined"), numpy values as plain numbers; a temporary file beside the target,
fsync, rename; on an error the temporary file is removed and an existing file
is left as it was.
"""
from __future__ import annotations

import json
import math
import os
import stat

import numpy as np
import pytest

from coarse_grain import io as cg_io
from continuum import io as cont_io
from dem import atomic
from runs import stages


def _cg_write(path, obj):
    return cg_io.write_json(obj, path)       # (obj, path): the stage's own order


WRITERS = {
    "dem.atomic": atomic.write_json_atomic,
    "coarse_grain.io": _cg_write,
    "continuum.io": cont_io.write_json,
    "runs.stages": stages.write_json_atomic,
}
#: the JSON text of HDF5 attributes (trajectory, fields, solution)
DUMPS = {"dem.atomic": atomic.dumps_json, "coarse_grain.io": cg_io.dumps_json,
         "continuum.io": cont_io._dumps}

DATA = {
    "nan": float("nan"), "inf": float("inf"), "minus_inf": -math.inf, "finite": 1.5,
    "numpy": {"f32": np.float32(0.25), "f64_nan": np.float64("nan"), "i64": np.int64(7),
              "flag": np.bool_(True), "scalar_array": np.array(2.5),
              "array": np.array([[1.0, np.nan], [np.inf, -2.0]]),
              "ints": np.arange(3, dtype=np.int32)},
    "nested": [{"a": (1, np.nan)}, [np.float64(-np.inf), None, "text", False]],
    3: "an integer key",
}
EXPECTED = {
    "nan": None, "inf": None, "minus_inf": None, "finite": 1.5,
    "numpy": {"f32": 0.25, "f64_nan": None, "i64": 7, "flag": True, "scalar_array": 2.5,
              "array": [[1.0, None], [None, -2.0]], "ints": [0, 1, 2]},
    "nested": [{"a": [1, None]}, [None, None, "text", False]],
    "3": "an integer key",
}


def _strict_load(text):
    """Parse JSON refusing the NaN/Infinity tokens that Python's json accepts."""
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(params=sorted(WRITERS))
def write(request):
    return WRITERS[request.param]


def test_non_finite_numbers_are_null_and_numpy_values_plain(write, tmp_path):
    path = tmp_path / "new" / "out.json"          # the folder is made
    assert write(path, DATA) == path
    text = path.read_text()
    assert _strict_load(text) == EXPECTED
    assert text.endswith("}\n")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.json"]


def test_every_writer_writes_the_same_bytes(tmp_path):
    texts = {name: w(tmp_path / f"{name}.json", DATA).read_bytes() for name, w in WRITERS.items()}
    assert len(set(texts.values())) == 1, texts


def test_attribute_text_follows_the_same_policy():
    texts = {name: dumps(DATA) for name, dumps in DUMPS.items()}
    assert len(set(texts.values())) == 1, texts
    assert _strict_load(texts["dem.atomic"]) == EXPECTED


class _Unwritable:
    """Not JSON: json.dump fails on it after writing what comes before."""


def _failing_data():
    return {"first": list(range(5000)), "then": _Unwritable()}


def _assert_untouched(directory, target, before):
    assert target.read_bytes() == before
    assert sorted(p.name for p in directory.iterdir()) == [target.name]


def test_failure_in_the_middle_leaves_no_temporary_and_the_old_file(write, tmp_path):
    target = tmp_path / "summary.json"
    write(target, {"old": 1})
    before = target.read_bytes()
    with pytest.raises(TypeError):
        write(target, _failing_data())
    _assert_untouched(tmp_path, target, before)


def test_a_failed_fsync_leaves_no_temporary_and_the_old_file(write, tmp_path, monkeypatch):
    """The data are synced before the rename: a disk that fails then keeps the old file."""
    target = tmp_path / "summary.json"
    write(target, {"old": 1})
    before = target.read_bytes()

    def broken(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", broken)
    with pytest.raises(OSError, match="Input/output"):
        write(target, {"new": 2})
    _assert_untouched(tmp_path, target, before)


def test_a_null_calibration_value_is_refused_not_taken_as_zero():
    """A reader of calibration.json: null (not measured) is no number for the model."""
    from continuum.errors import ContinuumError
    from continuum.params import from_calibration

    with pytest.raises(ContinuumError, match="gamma0"):
        from_calibration({"gamma0": {"value": None, "unit": "1/s"},
                          "theta_dyn": {"value": 24.0, "unit": "deg"}})
