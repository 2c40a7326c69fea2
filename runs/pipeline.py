"""The whole chain: simulate → coarse-grain → calibrate → continuum → compare.

``run_pipeline(scene, out)`` lays its stages out as ::

    out/
     \\-- dem/          trajectory.h5, summary.json                 (avalanche simulate)
     \\-- cg/           fields.h5, fields.png                       (avalanche coarse-grain)
     |                 calibration.json, profile.png, h_R.png     (avalanche calibrate)
     \\-- continuum/    solution.h5, solution.png                   (avalanche continuum)
     \\-- report/       comparison.json, comparison.png, table.txt

Each stage is cached (:mod:`runs.stages`): rerunning with the same scene,
settings and suite version skips it. A ``calibration`` file from another run
replaces this run's own calibration for the continuum stage (calibrate on one
scene, predict another).
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from runs.stages import Stage

STAGE_NAMES = ("simulate", "coarse-grain", "calibrate", "continuum", "compare")

#: coarse-graining options per scene kind, under the caller's ``cg_options``
CG_DEFAULTS = {"avalanche": {"max_snapshots": 100000}}


def _scene_settings(scene):
    d = dataclasses.asdict(scene)
    d.pop("text", None)
    d.pop("path", None)
    return d


@dataclasses.dataclass
class PipelineResult:
    out: Path
    comparison: dict
    ran: dict           # stage -> bool (False: skipped, current)
    wall_time: float
    table: str


def build_stages(scene, out, *, calibration=None, cg_options=None, continuum_options=None,
                 progress=False):
    """The stages of ``scene`` under ``out`` (nothing runs yet)."""
    import coarse_grain
    import continuum
    import dem

    out = Path(out)
    kind = scene.scene.kind
    # the avalanche is a transient compared frame by frame: keep every frame's fields
    cg_options = dict(CG_DEFAULTS.get(kind, {}), **(cg_options or {}))
    continuum_options = dict(continuum_options or {})

    sim = Stage("simulate", out / "dem", _scene_settings(scene), ("trajectory.h5",),
                lambda d: dem.simulate(scene, d, force=True, resume=True,
                                             progress=progress).as_dict())

    def run_cg(d):
        cg = coarse_grain.coarse_grain_trajectory(sim.directory / "trajectory.h5", d, force=True,
                                                  progress=progress, **cg_options)
        return dict(kernel_evaluations=cg.n_kernel_evaluations, seconds=cg.cg_seconds)

    cg = Stage("coarse-grain", out / "cg", dict(cg_options), ("fields.h5",), run_cg, (sim,))

    def run_cal(d):
        if kind == "avalanche":  # a transient: no steady layer to calibrate on
            return {}
        cal = coarse_grain.calibrate_directory(d, force=True)
        return {k: v for k, v in cal.to_dict().items() if k != "method"}

    cal_settings = {"external": str(calibration) if calibration else None}
    cal_outputs = () if kind == "avalanche" else ("calibration.json",)
    cal = Stage("calibrate", out / "cg", cal_settings, cal_outputs, run_cal, (cg,))
    if calibration is None and kind != "drum":
        raise ValueError(f"a {kind} scene is predicted with a drum's calibration: pass one")
    cal_file = Path(calibration) if calibration else cal.directory / "calibration.json"

    geometry = _continuum_geometry(scene)

    def run_cont(d):
        if kind == "avalanche":  # started from the DEM's own pile, at the DEM's times
            from runs import compare_avalanche

            return compare_avalanche.continuum_stage(cg.directory, cal_file, d, scene=scene,
                                                     **continuum_options)
        res = continuum.run_case(kind, d, calibration=cal_file, force=True,
                                 **geometry, **continuum_options)
        return dict(steps=res.steps, wall_time=res.wall_time, mass_error=res.mass_error,
                    model=res.model, scheme=res.scheme)

    cont_settings = dict(continuum_options, geometry=geometry,
                         calibration=_file_digest(calibration) if calibration else None)
    cont = Stage("continuum", out / "continuum", cont_settings, ("solution.h5",), run_cont,
                 (cal, cg) if kind == "avalanche" else (cal,))

    def run_compare(d):
        from runs import compare

        return compare.COMPARISONS[kind](cg.directory, cont.directory, cal_file, d,
                                         scene=scene)

    cmp_ = Stage("compare", out / "report", {}, ("comparison.json", "comparison.png"),
                 run_compare, (cg, cal, cont))
    return [sim, cg, cal, cont, cmp_]


def _file_digest(path):
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def drum_chord_half_length(radius, fill_fraction):
    """Half-length of the free-surface chord of a drum of ``radius`` filled to ``fill_fraction``.

    The filled circular segment of area f·πR² lies below a chord at distance c from
    the centre: (φ − sin φ)/2 = f·π with φ the segment's central angle; L = R·sin(φ/2).
    """
    from scipy.optimize import brentq

    phi = brentq(lambda p: 0.5 * (p - math.sin(p)) - fill_fraction * math.pi, 1e-9,
                 2 * math.pi - 1e-9)
    return radius * math.sin(phi / 2)


def _continuum_geometry(scene):
    """The continuum case's geometry from the scene, in SI."""
    d = scene.grains.diameter
    if scene.scene.kind == "drum":
        from dem.drum import omega

        R = scene.drum.diameter_d / 2 * d
        return dict(L=drum_chord_half_length(R, scene.drum.fill_fraction),
                    omega=omega(scene) / scene.tau)
    if scene.scene.kind == "heap":
        # the scene's flux is a bulk flux in d·√(g·d); the continuum's in m²/s
        return dict(L=scene.heap.length_d * d,
                    Q=scene.heap.flux * d * math.sqrt(scene.run.g * d))
    if scene.scene.kind == "avalanche":
        return dict(L=scene.avalanche.length_d * d)
    raise NotImplementedError(f"no continuum counterpart for scene kind {scene.scene.kind!r}")


def calibration_scene(scene):
    """The drum whose calibration predicts ``scene`` (heap, avalanche): same size class."""
    from runs import scene_path

    return scene_path("drum-small" if scene.name.endswith("-small") else "drum")


class _locked:
    """An exclusive advisory lock on ``path`` (POSIX ``flock``) for a ``with`` block."""

    def __init__(self, path):
        self.path = path

    def __enter__(self):
        import fcntl

        self._fh = open(self.path, "w")
        fcntl.flock(self._fh, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        import fcntl

        fcntl.flock(self._fh, fcntl.LOCK_UN)
        self._fh.close()


def run_pipeline(scene, out=None, *, calibration=None, force=False, progress=None,
                 cg_options=None, continuum_options=None) -> PipelineResult:
    """Run (or skip, when current) every stage of ``scene``; return the comparison."""
    import sys

    from tqdm import tqdm

    from dem.scene import Scene, load_scene

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    out = Path(out) if out is not None else Path("out") / scene.name
    if calibration is not None and not Path(calibration).is_file():
        raise FileNotFoundError(2, "no such calibration file", str(calibration))
    show = sys.stderr.isatty() if progress is None else progress
    if calibration is None and scene.scene.kind != "drum":
        # calibrate on the drum, predict this scene (DESIGN.md): the drum's own run,
        # beside this one and cached like any run
        drum = load_scene(calibration_scene(scene))
        drum_out = out.parent / drum.name
        drum_out.parent.mkdir(parents=True, exist_ok=True)
        # tasks of a sweep share it: the first runs it, the others wait and skip it
        with _locked(drum_out.parent / f".{drum.name}.lock"):
            drum_run = run_pipeline(drum, drum_out, force=False, progress=progress)
        calibration = drum_run.out / "cg" / "calibration.json"
    stages = build_stages(scene, out, calibration=calibration, cg_options=cg_options,
                          continuum_options=continuum_options, progress=show)
    ran = {}
    t0 = time.perf_counter()
    with tqdm(total=len(stages), unit="stage", disable=not show, desc=scene.name,
              position=0) as bar:
        for st in stages:
            bar.set_description(f"{scene.name}: {st.name}")
            ran[st.name], _ = st.execute(force=force)
            bar.update(1)
    import json

    comparison = json.loads((out / "report" / "comparison.json").read_text())
    table = (out / "report" / "table.txt").read_text()
    return PipelineResult(out=out, comparison=comparison, ran=ran,
                          wall_time=time.perf_counter() - t0, table=table)
