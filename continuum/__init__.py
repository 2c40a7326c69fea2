"""Continuum models of granular surface flows on one finite-volume solver.

The BCRE, saturated BCRE, Saint-Venant and modified (v_d = Γ·R) BCRE models of
Aradian, Raphaël & de Gennes (C. R. Physique 2002), and a depth-averaged μ(I) model
with the grains' measured law (:mod:`~continuum.models.mu_i`, parameters from
``rheology.json``), in the fixed frame (uphill +x, q the downhill flux):

    ∂R/∂t + ∂q/∂x = E          ∂h/∂t = −E + S

Parts (pyro2 layout): :mod:`~continuum.models` (one module per model, the registry,
entry points for models from outside), :mod:`~continuum.laws` (the paper's flux and
exchange kernels), :mod:`~continuum.kernels` (the one finite-volume stepper, compiled
per model), :mod:`~continuum.solver` (the solver and the scheme registry),
:mod:`~continuum.state` (grid, boundaries, state), :mod:`~continuum.cases` (the ready
cases), :mod:`~continuum.analytic` (exact solutions), :mod:`~continuum.runner` (time and
output), :mod:`~continuum.io` (``solution.h5``). Pure numerics: no DEM, no trajectories.

    >>> import continuum
    >>> res = continuum.solve("avalanche", model="saint_venant", n_cells=200)
    >>> res.R.shape, res.l1_error("R")
"""

#: the files of numba kernels whose on-disk caches depend on one another: the stepper of
#: kernels.py inlines each model module's kernels, the paper's models those of laws.py
#: (and every built-in model module, continuum/models/*.py)
KERNEL_SOURCES = ("kernels.py", "laws.py")


def drop_stale_kernel_caches(directory=None, sources=None):
    """Remove numba's cached kernels of ``directory`` (default this package's) when any of
    ``sources`` changed since they were written.

    numba keys a function's cache on the file that defines it only, so a kernel that
    inlines another file's function keeps the old code after that file changes (found by
    runs/plant_bugs.py: a bug planted in models.py and removed again lived on in
    kernels.py's cache). A digest of all the sources, stamped beside the caches, drops
    them all at once instead. Does nothing when ``NUMBA_CACHE_DIR`` moves the caches
    elsewhere, or when the folder cannot be written (an installed, read-only package).
    """
    import hashlib
    import os
    from pathlib import Path

    if directory is None and os.environ.get("NUMBA_CACHE_DIR"):
        return False
    here = Path(__file__).parent if directory is None else Path(directory)
    if sources is None:
        sources = KERNEL_SOURCES + tuple(sorted(str(p.relative_to(here))
                                                for p in here.glob("models/*.py")))
    try:
        digest = hashlib.sha256(b"".join((here / s).read_bytes() for s in sources)).hexdigest()
        cache = here / "__pycache__"
        stamp = cache / "numba-sources.sha256"
        if stamp.is_file() and stamp.read_text() == digest:
            return False
        for folder in {(here / s).parent / "__pycache__" for s in sources}:
            for f in [*folder.glob("*.nbi"), *folder.glob("*.nbc")]:
                f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
        return True
    except OSError:
        return False


drop_stale_kernel_caches()   # before any kernel is loaded from its cache

from continuum.errors import ContinuumError  # noqa: E402

#: the public names and the module of each, imported when first used (PEP 562): the
#: command line's start-up and ``avalanche --help`` do not pay for numba and the kernels
_LAZY = {
    **dict.fromkeys(("CASES", "Case", "build_case", "case_names", "exact_models"), "cases"),
    **dict.fromkeys(("MODELS", "Model", "get_model", "rheology_models"), "models"),
    "DEFAULT_MODEL": "models:DEFAULT",
    **dict.fromkeys(("Parameters", "Rheology", "get_parameters", "get_rheology",
                     "load_calibration", "load_rheology", "CALIBRATION_KEYS", "ENTRY_FIELDS",
                     "RHEOLOGY_FITS", "DEFAULT_RHEOLOGY"), "params"),
    **dict.fromkeys(("Result", "run_case", "solve", "solve_case", "solve_steady",
                     "estimate_time"), "runner"),
    **dict.fromkeys(("SCHEMES", "DEFAULT_SCHEME", "Solver", "get_scheme", "make_solver"),
                  "solver"),
    **dict.fromkeys(("Boundary", "Grid", "State"), "state"),
    **dict.fromkeys(("write_solution", "read_solution", "write_json", "save_figure"), "io"),
    "plot_result": "plot",
    **dict.fromkeys(("steady_fluidity", "local_fluidity", "layer_profile"), "fluidity"),
}
#: the submodules that are part of the public face: the exact solutions and the models'
#: registry and plug-in interface (continuum.models, docs/plugins.md)
PUBLIC_SUBMODULES = ("analytic", "models")


def __getattr__(name):
    import importlib

    target = _LAZY.get(name)
    if target is None:
        if name in _SUBMODULES:   # continuum.models, continuum.cases, ... as attributes
            return importlib.import_module(f"continuum.{name}")
        raise AttributeError(f"module 'continuum' has no attribute {name!r}")
    module, _, attr = target.partition(":")
    value = getattr(importlib.import_module(f"continuum.{module}"), attr or name)
    globals()[name] = value
    return value


_SUBMODULES = ("analytic", "cases", "fluidity", "io", "kernels", "laws", "models", "params",
               "plot", "runner", "solver", "state")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(_SUBMODULES))


#: the public face: what the other parts of the suite (runs/) may use of this stage
__all__ = ["ContinuumError", *_LAZY, *PUBLIC_SUBMODULES]
