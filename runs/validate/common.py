"""What the validation compares: the scenes, models, sources, observables and the yardstick."""
from __future__ import annotations

#: cells of the validation's drum solutions. Measured on drum-small's calibration (seed 1):
#: the steady 𝓡(X) at 50 cells is within 0.08 % (Saint-Venant) and 0.10 % (saturated BCRE)
#: L1 of the 200-cell one, its largest 𝓡 within 0.1 % and its bend within 0.02 %, while
#: the models stand 18-22 % from the DEM: 50 cells cost a third of the pipeline's 100
#: (:data:`runs.kinds.DRUM_CELLS`) for an error 200 times below the models'
DRUM_CELLS = 50

#: the DEM engines a validation's grains can come from, with their names in its pages
ENGINE_NAMES = {"pymunk": "Pymunk (Chipmunk2D, rigid disks, impulses)",
                "lammps": "LAMMPS (GRANULAR, soft spheres)"}

SCENES = {"full": ("drum", "heap", "avalanche"),
          "quick": ("drum-small", "heap-small", "avalanche-small")}
#: the sources of the paper's models: Γ0, θ_dyn, v_d and γ fitted to the drum, the heap or
#: both; a model that reads the grains' law declares its own (``SOURCES`` of its module,
#: continuum.models: the μ(I) model's are the rough incline's, none of whose runs is a scene
#: it predicts)
CALIBRATION_SOURCES = ("drum", "heap", "joint")
#: the fit of rheology.json that the law's table reports (continuum.params.RHEOLOGY_FITS)
RHEOLOGY_FIT = "mu_I_thick"


def _model(name):
    from continuum import get_model

    return get_model(name)


def model_names(selected=None):
    """The validation's rows: every registered model (built in, then the entry points'), or
    those of ``selected`` (names; ValidationError for one not registered)."""
    from continuum import MODELS

    if selected is None:
        return tuple(MODELS)
    unknown = [m for m in selected if m not in MODELS]
    if unknown:
        raise ValidationError(f"--models: unknown model {', '.join(map(repr, unknown))}; "
                              f"choose among {', '.join(MODELS)}")
    return tuple(dict.fromkeys(selected))


def sources_of(model):
    """The sources of ``model``'s parameters: its own (``SOURCES``), else the calibration's."""
    own = _model(model).SOURCES
    return tuple(own) if own else CALIBRATION_SOURCES


def source_options(model, source):
    """What ``model``'s ``prepare`` takes for ``source`` (its ``SOURCES`` entry), or {}."""
    own = _model(model).SOURCES
    return dict(own[source]) if own else {}


def reads_rheology(model):
    return bool(_model(model).RHEOLOGY)


def all_sources(models=None):
    """Every source of ``models`` (default every registered one), in order."""
    return tuple(dict.fromkeys(s for m in model_names(models) for s in sources_of(m)))


def label(model):
    """The model's name in tables and figures (its module's LABEL)."""
    return _model(model).label


def color(model):
    return _model(model).color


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

#: the runs each calibration source is fitted on (the scenes' kinds); a model's own sources
#: are fitted on its ``SOURCE_RUNS``, and a model that takes a parameter from another
#: scene's runs whatever its source names them in ``FITTED_ON``
SOURCE_RUNS = {"drum": ("drum",), "heap": ("heap",), "joint": ("drum", "heap")}


def fitted_on(model, source):
    """The scene kinds whose runs the parameters of ``model`` with ``source`` come from."""
    m = _model(model)
    runs = tuple(m.SOURCE_RUNS) if m.SOURCES else SOURCE_RUNS[source]
    return runs + tuple(m.FITTED_ON)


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


