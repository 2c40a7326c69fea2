"""What the validation compares: the scenes, models, sources, observables and the yardstick."""
from __future__ import annotations

#: cells of the validation's drum solutions. Measured on drum-small's calibration (seed 1):
#: the steady 𝓡(X) at 50 cells is within 0.08 % (Saint-Venant) and 0.10 % (saturated BCRE)
#: L1 of the 200-cell one, its largest 𝓡 within 0.1 % and its bend within 0.02 %, while
#: the models stand 18-22 % from the DEM: 50 cells cost a third of the pipeline's 100
#: (:data:`runs.pipeline.DRUM_CELLS`) for an error 200 times below the models'
DRUM_CELLS = 50

SCENES = {"full": ("drum", "heap", "avalanche"),
          "quick": ("drum-small", "heap-small", "avalanche-small")}
MODELS = ("bcre", "bcre_saturated", "saint_venant", "bcre_modified", "mu_i")
SOURCES = ("drum", "heap", "joint", "incline", "incline-h_stop", "incline-mu_s")
#: the sources of each model: the review's four take Γ0, θ_dyn, v_d and γ from the drum,
#: the heap or both; the μ(I) model takes its law only from the rough incline
#: (rheology.json, :mod:`runs.rheology`), none of whose runs is a scene it predicts
MODEL_SOURCES = {"mu_i": ("incline", "incline-h_stop", "incline-mu_s")}
#: the μ(I) model's exchange threshold of each of its sources (continuum.load_rheology's
#: ``threshold``): ``incline`` is the model's default (θ_1 of the measured θ_stop(h)); the
#: other two are the alternatives its docstring weighs, so the matrix shows how the verdict
#: moves with the choice
MU_I_THRESHOLDS = {"incline": "theta_1", "incline-h_stop": "h_stop", "incline-mu_s": "mu_s"}
#: the fit of rheology.json that the μ(I) model takes (continuum.params.RHEOLOGY_FITS)
RHEOLOGY_FIT = "mu_I_thick"


def sources_of(model):
    """The calibration sources of ``model`` (:data:`MODEL_SOURCES`, else drum, heap, joint)."""
    return MODEL_SOURCES.get(model, ("drum", "heap", "joint"))
#: |z| up to which a value is within the DEM's seed scatter (a 95 % band of one seed)
Z_WITHIN = 2.0
#: cells of the continuum heap (its steady layer is uniform: converged at far fewer)
HEAP_CELLS = 100
#: the heap's model runs until its outflow at the open foot matches its inflow to this
#: fraction (continuum.solve(..., steady=True)); a heap that does not get there within its
#: budget is ``not steady`` and is not scored
HEAP_STEADY_TOL = 0.01

#: observable -> (scene kind, kind of verdict, unit, description)
OBSERVABLES = {
    "drum.R_perp_l1": ("drum", "profile", "1", "𝓡(X) along the chord, |X| <= 0.8 L"),
    "drum.R_perp_max_d": ("drum", "value", "d", "largest 𝓡 on the chord"),
    "drum.bend": ("drum", "value", "rad m-1", "dθ/dX of the interface"),
    "drum.asymmetry": ("drum", "value", "1", "mean 𝓡 on 0.3-0.8 L over mean 𝓡 on −0.8-−0.3 L"),
    "drum.surface_curvature": ("drum", "value", "m-1", "curvature of the free surface, "
                               "z''/(1 + z'²)^(3/2) of a parabola fitted on |X| <= 0.8 L, "
                               "< 0 where it bulges"),
    "drum.surface_theta_up_deg": ("drum", "value", "deg", "free-surface slope on 0.3-0.8 L "
                                  "(uphill)"),
    "drum.surface_theta_down_deg": ("drum", "value", "deg", "free-surface slope on −0.8-−0.3 L "
                                    "(downhill)"),
    "heap.R_perp_mean_d": ("heap", "value", "d", "mean 𝓡 on 0.2-0.8 L"),
    "heap.theta_deg": ("heap", "value", "deg", "interface slope on 0.2-0.8 L"),
    "heap.surface_theta_deg": ("heap", "value", "deg", "free-surface slope on 0.2-0.8 L"),
    "avalanche.R_l1": ("avalanche", "profile", "1", "R(x, t) at the DEM's frames"),
    "avalanche.h_l1": ("avalanche", "profile", "1", "h(x, t) at the DEM's frames"),
    "avalanche.R_max_d": ("avalanche", "value", "d", "largest R"),
    "avalanche.onset_slowness": ("avalanche", "value", "tau/d", "dt_on/dx of the line through "
                                 "the onset times (R first above 1 d); 1/it the onset front's "
                                 "speed in √(g d), + uphill"),
    "avalanche.stop_slowness": ("avalanche", "value", "tau/d", "dt_off/dx of the line through "
                                "the stop times (R last above 1 d); < 0: the stop runs downhill"),
    "avalanche.stop_time_tau": ("avalanche", "value", "tau", "stop time at mid-slope, from "
                                "that line"),
    "avalanche.final_slope_deg": ("avalanche", "value", "deg", "slope at the last frame"),
    "avalanche.outflow_d2": ("avalanche", "value", "d2", "∫(h + R)dx lost, first to last frame"),
}


#: the version of what the tasks measure and predict: a change of either writes new task
#: records (the DEM's stages stay cached: they do not depend on it)
MEASURES_VERSION = 5

#: a value observable is a measurement when its seeds agree: seed s.d. <= this × |mean|;
#: a profile when the seeds' mean L1 distance to each other is <= this. Beyond it the
#: observable is ``not measured`` and no cell is scored on it (the seeds themselves do not
#: say what the grains do)
SEED_AGREEMENT = 0.5

#: the runs each calibration source is fitted on (the scenes' kinds); a model that takes a
#: parameter from another scene's runs adds that scene (:data:`MODEL_RUNS`)
SOURCE_RUNS = {"drum": ("drum",), "heap": ("heap",), "joint": ("drum", "heap"),
               "incline": ("incline",), "incline-h_stop": ("incline",),
               "incline-mu_s": ("incline",)}
#: the runs a model takes a parameter from, whatever its source: BCRE's γ is fitted on the
#: avalanche's growing layer (:func:`runs.validate.models.fit_gamma_per_source`)
MODEL_RUNS = {"bcre": ("avalanche",)}


def fitted_on(model, source):
    """The scene kinds whose runs the parameters of ``model`` with ``source`` come from."""
    return tuple(SOURCE_RUNS[source]) + tuple(MODEL_RUNS.get(model, ()))


def is_prediction(model, source, scene):
    """A cell predicts ``scene`` when none of its parameters was fitted on the scene's own
    runs; otherwise it is a fit of the scene to itself (a consistency check)."""
    return scene not in fitted_on(model, source)


def seed_agreement(kind, stats):
    """(measured, reason) of a DEM observable's statistics (:data:`SEED_AGREEMENT`)."""
    if kind == "profile":
        dist = stats.get("seed_distance")
        if dist is None:
            return None, "one seed: no seed scatter"
        if dist > SEED_AGREEMENT:
            return False, (f"not measured: the seeds' mean L1 distance to each other is "
                           f"{dist:.2g} > {SEED_AGREEMENT:g}")
        return True, None
    mean, sd = stats.get("mean"), stats.get("sd")
    if mean is None:
        return None, "no DEM value"
    if sd is None:
        return None, "one seed: no seed scatter"
    if sd > SEED_AGREEMENT * abs(mean):
        return False, (f"not measured: seed s.d. {sd:.2g} > {SEED_AGREEMENT:g} × |mean| "
                       f"{abs(mean):.2g}")
    return True, None


def drum_asymmetry(X, R_perp, L):
    """Mean 𝓡 on the uphill part of the chord (0.3 L <= X <= 0.8 L) over the downhill
    part (−0.8 L <= X <= −0.3 L); 1 for a profile symmetric in X. None without both."""
    import numpy as np

    X, R = np.asarray(X, dtype=float), np.asarray(R_perp, dtype=float)
    up = (X >= 0.3 * L) & (X <= 0.8 * L) & np.isfinite(R)
    down = (X <= -0.3 * L) & (X >= -0.8 * L) & np.isfinite(R)
    if not up.any() or not down.any():
        return None
    return float(R[up].mean() / R[down].mean())


class ValidationError(ValueError):
    """A bad argument of the validation (seeds, scenes, directory)."""


