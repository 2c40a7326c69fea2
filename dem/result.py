"""Engine-neutral run records: what a run returns (:class:`SimulationResult`) and the
versions it records (:func:`versions`).

Both engines' runs return a :class:`SimulationResult` and write it to
``summary.json``; :func:`versions` goes into the trajectory's ``/parameters`` and
into every checkpoint's header (a checkpoint of other versions is refused). This
module imports no Pymunk at its top: :func:`versions` imports it when called, for
``pymunk_version`` and ``chipmunk_version`` only (the latter is the C library's,
known only to the imported module), so that a LAMMPS run records the same keys as
before. :mod:`dem.loop` imports these names back.
"""
from __future__ import annotations

import dataclasses
import platform
from pathlib import Path

import numpy as np


@dataclasses.dataclass(frozen=True)
class SimulationResult:
    """What a finished run reports (also written to ``summary.json``)."""
    trajectory: Path
    n_grains: int
    steps: int
    frames: int
    simulated_time: float       # s
    simulated_time_tau: float   # τ
    wall_time: float            # s
    grain_steps_per_second: float
    wall_time_per_simulated_second: float
    max_overlap_d: float
    phases: tuple = ()          # ({name, steps, time_tau, ended_early, wall_time_s, grain_steps}, ...)
    inserted: int = 0           # grains added over the run (the initial fill included)
    removed: int = 0            # grains that left the domain
    checkpoints: int = 0        # checkpoints written over the run (all sessions)
    checkpoint_seconds: float = 0.0   # wall time this session spent on them (s)
    #: the pile: a heap's {key, kept}; an avalanche's {key, reused, path, build_wall_time_s,
    #: not_reused}; None for the others
    pile: dict | None = None

    def as_dict(self):
        d = dataclasses.asdict(self)
        d["trajectory"] = str(self.trajectory)
        d["phases"] = list(self.phases)
        return d

    def summary_lines(self):
        return [
            f"grains              {self.n_grains}",
            f"simulated time      {self.simulated_time:.4g} s ({self.simulated_time_tau:.4g} τ, "
            f"{self.steps} steps)",
            f"frames written      {self.frames}",
            f"wall time           {self.wall_time:.3g} s "
            f"({self.wall_time_per_simulated_second:.3g} s per simulated second)",
            f"throughput          {self.grain_steps_per_second:.3g} grain-steps/s",
            f"largest overlap     {self.max_overlap_d:.3g} d",
            *(f"  phase {p['name']:12s}{p['time_tau']:8.4g} τ {p['wall_time_s']:8.3g} s"
              for p in self.phases),
            f"trajectory          {self.trajectory}",
        ]


def versions():
    """Versions that decide whether a run can be reproduced."""
    from importlib.metadata import PackageNotFoundError, version

    import pymunk       # its versions only (the C library's is the module's own); no engine

    try:
        suite = version("granular-surface-flows")
    except PackageNotFoundError:  # a source tree that is not installed
        suite = "0.0.0+unknown"
    return dict(suite_version=suite, pymunk_version=pymunk.version,
                chipmunk_version=pymunk.chipmunk_version, numpy_version=np.__version__,
                python_version=platform.python_version())
