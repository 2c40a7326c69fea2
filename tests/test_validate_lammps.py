"""``avalanche validate --engine lammps``: the grains' side of the validation on LAMMPS.

The three -small scenes at seed 1 run on LAMMPS through the validation's own grain task
(:func:`runs.validate.grain_task`), shortened so that the three cost about a minute on
one core (the drum recorded 80 τ instead of 300, the heap 40 τ instead of 100, the
avalanche's heap pile fed at most 150 τ): every measure the Pymunk validation writes of
a scene, the LAMMPS one writes too, finite where Pymunk's is, and a rerun finds the
finished runs current and runs no DEM. That a killed LAMMPS run resumes from its
checkpoint bit-identically is tests/test_lammps.py's and tests/test_lammps_heap.py's.
"""
from __future__ import annotations

import json
import math

import pytest

from test_lammps import needs_lammps

#: the shortened runs (the scenes' changes, :meth:`dem.Scene.replace`)
SHORT = {"drum-small": {"run": {"warmup_time": 50.0, "record_time": 80.0}},
         "heap-small": {"run": {"record_time": 40.0}},
         "avalanche-small": {"avalanche": {"build_time": 150.0}}}


def _finite(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@pytest.fixture(scope="module")
def lammps_grains(tmp_path_factory, monkeypatch_module):
    """The LAMMPS grain tasks of the shortened -small scenes: {scene: (task, measures)}."""
    import runs.validate.grains as grains

    scene_of = grains.task_scene
    monkeypatch_module.setattr(grains, "task_scene",
                               lambda task: scene_of(task).replace(**SHORT[task.scene]))
    root = tmp_path_factory.mktemp("validate-lammps")
    out = {}
    for scene in SHORT:   # in-process: the patched scenes; a heap's pile is its own on LAMMPS
        task = grains.GrainTask(scene, 1, str(root / "grains" / scene / "seed-1"), "lammps")
        out[scene] = task, grains.grain_task(task)
    return out


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@needs_lammps
@pytest.mark.slow
def test_lammps_grains_write_every_observable_of_pymunk(lammps_grains, shared_quick_validation):
    """The same measures as the Pymunk validation's, scene by scene, finite where its are;
    the runs are LAMMPS' (the trajectory says so) and live in their own cache (another
    stage hash than the Pymunk run of the same scene and seed)."""
    import h5py

    from runs.validate.grains import GrainTask, _measure_file

    done, _ = shared_quick_validation
    for scene, (task, lmp) in lammps_grains.items():
        assert lmp["dem_ran"] is True
        with h5py.File(f"{task.out}/dem/trajectory.h5", "r") as f:
            assert f["parameters"].attrs["engine"] == "lammps"
        files = list((done / "grains" / scene / "seed-1").glob("validation-measure-*.json"))
        assert len(files) == 1, files
        pym = json.loads(files[0].read_text())
        assert set(lmp) == set(pym), (scene, set(lmp) ^ set(pym))
        not_finite = [k for k, v in pym.items() if _finite(v) and not _finite(lmp[k])]
        assert not not_finite, (scene, not_finite)
        assert lmp["kind"] == pym["kind"]
        pym_task = GrainTask(scene, 1, task.out)   # the same directory, Pymunk's engine
        assert _measure_file(pym_task) != _measure_file(task)


@needs_lammps
@pytest.mark.slow
def test_lammps_grains_rerun_runs_no_dem(lammps_grains):
    """A rerun of a finished LAMMPS grain task finds its stages current: no DEM run, the
    same measures."""
    from runs.validate.grains import grain_task

    task, first = lammps_grains["drum-small"]
    again = grain_task(task)
    assert again["dem_ran"] is False
    assert {k: v for k, v in again.items() if k != "dem_ran"} == \
        {k: v for k, v in first.items() if k != "dem_ran"}


def test_an_unknown_engine_is_refused_before_any_run(tmp_path):
    from runs.validate import ValidationError, run_validation

    with pytest.raises(ValidationError, match="--engine must be one of pymunk, lammps"):
        run_validation(tmp_path / "v", quick=True, seeds=1, engine="chrono")
    assert not (tmp_path / "v").exists()


def test_a_missing_lammps_is_refused_in_one_line_before_any_run(tmp_path, monkeypatch):
    """Without LAMMPS (its import fails) ``--engine lammps`` stops at once with the
    engine's own message, naming the extra to install, and makes no directory."""
    from dem import SceneError, lammps_engine
    from runs.validate import ValidationError, run_validation

    def missing(where="<scene>"):
        raise SceneError(f"{where}: engine.name = 'lammps' needs LAMMPS, which is not installed "
                         "(No module named 'lammps'); install the extra: pip install -e '.[lammps]'")

    monkeypatch.setattr(lammps_engine, "require_lammps", missing)
    with pytest.raises(ValidationError, match=r"--engine lammps: .*pip install -e '\.\[lammps\]'"):
        run_validation(tmp_path / "v", quick=True, seeds=1, engine="lammps")
    assert not (tmp_path / "v").exists()
