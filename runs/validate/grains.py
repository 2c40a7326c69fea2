"""The grains' side of the validation: one DEM run per scene and seed, and its measures."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from runs.kinds import kind_of
from runs.validate.common import MEASURES_VERSION, drum_asymmetry

@dataclasses.dataclass(frozen=True)
class GrainTask:
    """One DEM run of the validation: a bundled scene at a seed, on an engine, into ``out``."""

    scene: str
    seed: int
    out: str
    engine: str = "pymunk"

    @property
    def name(self):
        return f"{self.scene} seed {self.seed}"


def task_scene(task: GrainTask):
    """The bundled scene of ``task`` at its seed. The file's own seed is not a change: the
    run is then the one ``avalanche run SCENE`` makes (the same stage hashes, so a run
    of either is current for the other). ``engine`` other than the file's: the same scene
    on that engine (``[engine] name``; the LAMMPS engine reads its own knobs, stiffness,
    contact_steps and damping, at their defaults, and ignores Pymunk's)."""
    from dem import load_scene
    from runs import scene_path

    scene = load_scene(scene_path(task.scene))
    if task.seed != scene.scene.seed:
        scene = scene.replace(scene={"seed": task.seed})
    if task.engine != scene.engine.name:
        scene = scene.replace(engine={"name": task.engine})
    return scene


# --------------------------------------------------------------------------- the grains
def grain_task(task: GrainTask) -> dict:
    """Run (or skip, when cached) the grains' stages of ``task``; return its measures.

    Runs in a worker process. The measures (JSON-able, SI unless the key says) are what
    the later phases need of this run: its calibration, its DEM observables, its fits.
    """
    from runs.pipeline import grain_stages

    scene = task_scene(task)
    out = Path(task.out)
    # out is DIR/grains/SCENE/seed-K: the scenes' piles are kept in DIR/grains/piles, where
    # an avalanche takes the pile of the heap of its seed (dem.loop: the same key)
    stages = grain_stages(scene, out, piles=out.parents[1] / "piles")
    ran = [stage.execute()[0] for stage in stages]
    measures = kind_of(scene).measure(out, scene)
    # whether this task ran the DEM, and the DEM run's own wall time (its summary's, also
    # when it was cached): the validation's timings say what a run from nothing costs
    return dict(measures, dem_ran=bool(ran[0]),
                dem_wall_time_s=stages[0].summary().get("wall_time"))


def _entry(cal, key):
    e = cal.get(key) or {}
    return dict(value=e.get("value"), uncertainty=e.get("uncertainty"))


def _fit_entry(fit):
    return dict(value=fit.value, uncertainty=fit.uncertainty, residual_rms=fit.residual_rms,
                n=fit.n_points, method=fit.method)


def measure_drum(out, scene):
    """The drum's calibration, its layer along the chord and v_d from its steady flux."""
    from coarse_grain import read_fields
    from coarse_grain import fit_vd
    from runs.compare.drum import dem_profile
    from runs.kinds import continuum_geometry

    cal = json.loads((out / "cg" / "calibration.json").read_text())
    fields = read_fields(out / "cg")
    geo = continuum_geometry(scene)
    L, omega = geo["L"], geo["omega"]
    theta = math.radians(cal["theta_dyn"]["value"])
    prof = dem_profile(fields, theta, L)
    sel = prof["sel"] & np.isfinite(prof["R_perp"])
    X, Rp = prof["X"][sel], prof["R_perp"][sel]
    # the steady drum carries the bed's feed back: q(X) = -ω(L² − X²)/2 through every
    # section, so saturated BCRE's constant velocity is v_d = -q/R (R = 𝓡/cos θ)
    q = -0.5 * omega * (L * L - X * X)
    vd = fit_vd(Rp / math.cos(theta), q, x=X, residual="R",
                data=f"{out / 'cg'}: time-averaged 𝓡(X) on |X| <= 0.8 L against the "
                     "steady flux -omega (L^2 - X^2)/2")
    d = scene.grains.diameter
    return dict(kind="drum", d=d, g=scene.run.g, L=L, omega=omega,
                gamma0=_entry(cal, "gamma0"), theta_dyn=_entry(cal, "theta_dyn"),
                v_d=_fit_entry(vd), X=X.tolist(), R_perp=Rp.tolist(),
                R_perp_max_d=prof["R_perp_max"] / d if prof["R_perp_max"] else None,
                bend=prof["bend"], asymmetry=drum_asymmetry(X, Rp, L),
                surface_curvature=prof["surface_curvature"],
                surface_theta_up_deg=prof["surface_theta_up_deg"],
                surface_theta_down_deg=prof["surface_theta_down_deg"])


def measure_heap(out, scene):
    """The heap's own calibration, its steady layer and v_d from its rolling flux."""
    from coarse_grain import read_fields
    from coarse_grain import fit_directory
    from runs.compare.common import _trajectory_geometry
    from runs.compare.heap import dem_layer
    from runs.kinds import continuum_geometry

    cal = json.loads((out / "cg" / "calibration.json").read_text())
    geo, _ = _trajectory_geometry(out / "cg")
    layer = dem_layer(read_fields(out / "cg"), geo)
    fits = fit_directory(out / "cg", "heap")
    cg = continuum_geometry(scene)
    d = scene.grains.diameter
    return dict(kind="heap", d=d, g=scene.run.g, L=cg["L"], Q=cg["Q"],
                gamma0=_entry(cal, "gamma0"), theta_dyn=_entry(cal, "theta_dyn"),
                v_d=_fit_entry(fits["v_d"]), R_perp_mean_d=layer["R_perp_mean"] / d,
                theta_deg=layer["theta_deg"], surface_theta_deg=layer["surface_theta_deg"])


def avalanche_observables(x, t, h, R, L, theta0, d, g):
    """:func:`runs.compare.avalanche.avalanche_observables` (the DEM's and every model's)."""
    from runs.compare.avalanche import avalanche_observables

    return avalanche_observables(x, t, h, R, L, theta0, d, g)


def _smooth(f, t, x, d, g):
    from runs.compare.avalanche import smooth_dem

    return smooth_dem(f, t, x, d, g)


def measure_avalanche(out, scene):
    """The avalanche's pile at the tilt, its smoothed h, R after it and their observables
    (:func:`runs.compare.avalanche.dem_measures`).

    The arrays go to ``out/validation-dem.npz`` (the models are started from the pile
    and compared with the fields), the rest is returned.
    """
    from runs.compare.avalanche import dem_measures

    arrays, obs = dem_measures(out / "cg")
    np.savez(out / "validation-dem.npz", **arrays)
    return dict(kind="avalanche", arrays=str(out / "validation-dem.npz"), **obs)


def _measure_file(task):
    """The record of a grain task's measures, named by the hash of its stages (their
    scene, settings and the suite's version): a changed input is measured again."""
    from runs.pipeline import grain_stages

    cal = grain_stages(task_scene(task), task.out)[2]
    return Path(task.out) / f"validation-measure-v{MEASURES_VERSION}-{cal.hash}.json"



