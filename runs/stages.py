"""Cached stages: a stage is skipped when its inputs, settings and the suite's version are unchanged.

Each stage writes its outputs into a directory with a ``stage-<name>.json``
recording the hash of (stage name, settings, suite version, the hashes of the
stages it reads). A stage whose record holds the same hash and whose
outputs all exist is skipped; ``force`` reruns it. The record is written
last and atomically, so a stage killed half-way is rerun.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

# the suite's JSON writer for the composition layer: the DEM stage's (all or nothing,
# synced; NaN and ±inf written as null, "not measured / undefined")
from dem import replace, write_json_atomic  # noqa: F401  (re-exported)


def stage_file(name):
    """The record a stage leaves beside its outputs (stages may share a directory)."""
    return f"stage-{name}.json"


def suite_version():
    from runs import __version__

    return __version__


def digest(obj) -> str:
    """A stable hash of a JSON-able object."""
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def publish(tmp, path):
    """Give a finished temporary file the usual permissions and rename it to ``path``."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    replace(tmp, path)     # never over a device or a FIFO (dem.atomic.check_replaceable)


@dataclasses.dataclass
class Stage:
    """One cached step of a pipeline.

    ``run(directory)`` does the work and returns a JSON-able summary; ``outputs``
    are file names inside ``directory`` that must exist for a skip. A stage that is not
    current removes its outputs before it runs, but those that ``resumes(directory)``
    names: what its run goes on from (a killed simulation's trajectory, which its
    checkpoint needs; the run itself decides whether the checkpoint is of this scene).
    """
    name: str
    directory: Path
    settings: dict
    outputs: tuple
    run: object
    upstream: tuple = ()          # Stage objects read by this one
    resumes: object = None        # directory -> outputs kept for the run to go on from

    @property
    def hash(self) -> str:
        return digest(dict(stage=self.name, settings=self.settings, version=suite_version(),
                           upstream=[s.hash for s in self.upstream]))

    def is_current(self) -> bool:
        meta = self.directory / stage_file(self.name)
        if not meta.exists():
            return False
        try:
            recorded = json.loads(meta.read_text())
        except (OSError, json.JSONDecodeError):
            return False
        return (recorded.get("hash") == self.hash
                and all((self.directory / o).exists() for o in self.outputs))

    def summary(self):
        meta = self.directory / stage_file(self.name)
        return json.loads(meta.read_text()).get("summary", {}) if meta.exists() else {}

    def execute(self, force=False):
        """Run the stage unless it is current; returns (ran: bool, summary)."""
        if not force and self.is_current():
            return False, self.summary()
        self.directory.mkdir(parents=True, exist_ok=True)
        (self.directory / stage_file(self.name)).unlink(missing_ok=True)
        kept = set(self.resumes(self.directory)) if self.resumes is not None else set()
        for o in self.outputs:
            if o not in kept:
                (self.directory / o).unlink(missing_ok=True)
        summary = self.run(self.directory)
        write_json_atomic(self.directory / stage_file(self.name),
                          dict(stage=self.name, hash=self.hash, version=suite_version(),
                               settings=self.settings, summary=summary or {}))
        return True, summary
