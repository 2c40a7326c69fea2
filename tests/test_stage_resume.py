"""A pipeline's simulate stage killed mid-run goes on from its checkpoint when rerun.

The stage removes its outputs before it runs, but not the trajectory a checkpoint needs
(``Stage.resumes``): without that, a validation, a sweep or ``avalanche run`` killed in its
DEM run lost the run (found on a LAMMPS heap of the validation: "trajectory.h5: missing;
the checkpoint needs its first 15 frames to go on"). Here a tiny drum with checkpoints
every 5 τ is killed (SIGKILL) after its checkpoint at 30 τ of its 40 (recording from 20 τ:
the checkpoint needs the frames before it); the stage's rerun
goes on from it, and its trajectory is that of the uninterrupted run, frame by frame.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import TINY_DRUM, kill_at_checkpoint


@pytest.mark.slow
def test_a_killed_simulate_stage_goes_on_from_its_checkpoint(tmp_path):
    from dem import checkpoint, load_scene
    from dem.h5md import TrajectoryReader
    from runs.pipeline import grain_stages

    scene_file = tmp_path / "tiny-drum.toml"
    scene_file.write_text(TINY_DRUM.format(seed=3).replace(
        "record_interval = 2.0", "record_interval = 2.0\ncheckpoint_interval = 5.0"))
    scene = load_scene(scene_file)
    whole = grain_stages(scene, tmp_path / "whole")[0]
    assert whole.execute()[0]
    killed = grain_stages(scene, tmp_path / "killed")[0]
    kill_at_checkpoint(scene_file, killed.directory, 30.0)
    head = checkpoint.read_header(killed.directory / checkpoint.FILENAME)
    assert 30.0 <= head["time_tau"] < 40.0 and head["frames"] > 0
    assert (killed.directory / "trajectory.h5").exists()
    ran, summary = killed.execute()
    assert ran and not (killed.directory / checkpoint.FILENAME).exists()
    with TrajectoryReader(whole.directory / "trajectory.h5") as a, \
            TrajectoryReader(killed.directory / "trajectory.h5") as b:
        assert a.n_frames == b.n_frames > head["frames"]
        for k in (0, head["frames"] - 1, a.n_frames - 1):
            np.testing.assert_array_equal(a.frame(k).position, b.frame(k).position)
    assert killed.is_current()


@pytest.mark.slow
def test_a_checkpoint_whose_frames_are_gone_is_started_again(tmp_path):
    """A checkpoint left without its trajectory (removed by the stage before the fix above,
    or by hand) cannot be gone on from: the stage's run (force and resume) starts the run
    again instead of failing on every rerun, and gives the uninterrupted run's frames."""
    from dem import checkpoint, load_scene
    from dem.h5md import TrajectoryReader
    from runs.pipeline import grain_stages

    scene_file = tmp_path / "tiny-drum.toml"
    scene_file.write_text(TINY_DRUM.format(seed=4).replace(
        "record_interval = 2.0", "record_interval = 2.0\ncheckpoint_interval = 5.0"))
    scene = load_scene(scene_file)
    whole = grain_stages(scene, tmp_path / "whole")[0]
    whole.execute()
    killed = grain_stages(scene, tmp_path / "killed")[0]
    kill_at_checkpoint(scene_file, killed.directory, 30.0)
    assert checkpoint.read_header(killed.directory / checkpoint.FILENAME)["frames"] > 0
    (killed.directory / "trajectory.h5").unlink()
    ran, _ = killed.execute()
    assert ran and not (killed.directory / checkpoint.FILENAME).exists()
    with TrajectoryReader(whole.directory / "trajectory.h5") as a, \
            TrajectoryReader(killed.directory / "trajectory.h5") as b:
        assert a.n_frames == b.n_frames
        np.testing.assert_array_equal(a.frame(a.n_frames - 1).position,
                                      b.frame(b.n_frames - 1).position)
