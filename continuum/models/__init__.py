"""The models: one module each, found by name in one registry.

Every model is the same pair of conservation laws (docs/design.md, "continuum/"; the
paper's eqs. (1), (5), (13)):

    ∂R/∂t + ∂q/∂x = E          ∂h/∂t = −E + S

with q the downhill (−x) flux of rolling grains (q ≤ 0, m²/s) and E the exchange
(erosion > 0, m/s), a source term. A model is a module that says what q and E are; the
one finite-volume stepper of :mod:`continuum.kernels` does the rest:

============== ============== ===================================== =========================
model           q              E                                     module
============== ============== ===================================== =========================
bcre            −v_d·R         γ·R·(θ − θ_n)                         :mod:`.bcre`
bcre_saturated  −v_d·R         v_up·(θ − θ_n)·f                      :mod:`.bcre_saturated`
saint_venant    −Γ·R²/2        (g/Γ)·(θ − θ_dyn)·f                   :mod:`.saint_venant`
bcre_modified   −Γ·R²/2        v_up·(θ − θ_n)·f                      :mod:`.bcre_modified`
mu_i            −k·𝓡^(5/2)     (g/Γ_μ)·(tan θ − tan θ_stop)·f        :mod:`.mu_i`
============== ============== ===================================== =========================

(f = min(1, R/λ), the crossover below the screening length λ.) The paper's four share
their laws (:mod:`continuum.laws`).

A model module (a plug-in)
--------------------------
Required:

``NAME``, ``LABEL``, ``DESCRIPTION``
    its key (a Python identifier), its name in figures and tables, one line.
``vector(params) -> ndarray``
    the kernels' parameter vector ``p`` (float64) from a
    :class:`continuum.params.Parameters`.
``theta_n(params)``, ``rate(params)``
    the angle (rad) a static bed of the model rests at (the cases' initial slopes) and
    its exchange speed ∂E/∂θ (m/s) there (the cases' time scales); for the paper's laws
    (``FLUX`` set) ``vector(params)[2]`` and ``[1]``.
five numba kernels (``@njit(inline="always")``, scalars, slopes as tangents)::

    face_flux(RL, RR, sf, sb, small_slope, p) -> q       [m²/s]  numerical flux at a face
    face_speed(RL, R0, RR, sf, sb, small_slope, p, dx)   [m/s]   a bound of the waves at a
                                                                 face (0 if none)
    exchange(R, s, small_slope, p) -> E                  [m/s]   the source term
    cell_speed(R, s, small_slope, p)                     [m/s]   wave speed in a cell
    exchange_rate(R, s, small_slope, p) -> |∂E/∂R|       [1/s]

  with RL, RR the reconstructed states on the downhill and uphill sides of the face,
  R0 the face's uphill cell, sf and sb the face's free-surface and bed slopes, s the
  cell's downhill-upwinded bed slope.

Optional (default):

``COLOR`` (from a cycle)
    its colour in figures.
``FLUX``, ``EXCHANGE`` (None)
    "linear"/"quadratic" and "bcre"/"saturated" when the model is one of the paper's
    laws, whose exact solutions :mod:`continuum.analytic` has; with them
    ``flux_constant(params)`` (v_d or Γ) defaults to ``vector(params)[0]``.
``STARTS_FROM_REST`` (True)
    whether its exchange can set a static pile at rest into motion.
``NEEDS`` (())
    the :class:`~continuum.params.Parameters` fields it must not take as invented
    defaults (``Parameters.invented``): fitted to the grains, or no comparison.
``RHEOLOGY`` (False), ``prepare(params, rheology=None, **options)``
    the model reads the grains' measured law (``rheology.json``); ``prepare`` returns
    the parameters with it (:attr:`Parameters.rheology`).
``SOURCES`` (None: the calibration's drum, heap and joint), ``SOURCE_RUNS``
    the validation's sources of its parameters, name -> options for ``prepare``, and
    the scene kinds those are fitted on.
``FITTED_ON`` (())
    scene kinds a parameter is fitted on whatever the source (BCRE's γ: the avalanche).
``Solver`` (None: the finite-volume stepper)
    a solver class of its own, for a model that is not a flux and an exchange (say a
    depth-resolved or a 2D one, which keeps its own state and gives the (h, R) of the
    case's grid): called as ``Solver(model, params, boundary, scheme=..., cfl=...,
    small_slope=..., source=...)`` (:func:`continuum.solver.make_solver`), it has
    ``advance(state, t_end, max_steps) -> State``, ``theta(state)``,
    ``mass_budget(state0, state)``, ``scheme`` (with a ``name``) and ``cfl``. A module
    with it needs none of the five kernels.
``uniform_layer(Q, p, small_slope)``, ``homogeneous(x, t, *, R0, slope, p, small_slope)``
    the heap's steady uniform layer (R, tan θ) or None, and the exact solution of the
    homogeneous case, where the model has them.

Models from outside the repository register through the entry-point group
:data:`ENTRY_POINT_GROUP` (``[project.entry-points."avalanche.continuum_models"]``,
``name = "package.module"``): the module is imported when the registry is first read.
"""
from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from continuum.errors import ContinuumError

#: the entry-point group of out-of-tree models (docs/plugins.md)
ENTRY_POINT_GROUP = "avalanche.continuum_models"
#: the paper's four, first in tables and figures; every other module of this package is a
#: built-in model too (found without importing it), in the order of its name
PAPER = ("bcre", "bcre_saturated", "saint_venant", "bcre_modified")


def _builtin():
    import pkgutil

    found = sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))
    return tuple(PAPER) + tuple(n for n in found if n not in PAPER)


#: the built-in models, in the order of tables and figures
BUILTIN = _builtin()
#: the default model of the cases and of the command line
DEFAULT = "saint_venant"
_CYCLE = ("tab:green", "tab:brown", "tab:pink", "tab:olive", "tab:gray")
_REQUIRED = ("NAME", "LABEL", "DESCRIPTION", "vector", "face_flux", "face_speed", "exchange",
             "cell_speed", "exchange_rate")


@dataclass(frozen=True, eq=False)
class Model:
    """A registered model: its module, read once (the module doc lists what it holds)."""

    module: object
    color: str
    origin: str = "built in"
    _stepper: list = field(default_factory=list, repr=False, init=False)

    def __getattr__(self, name):   # the module's optional names, with their defaults
        defaults = dict(FLUX=None, EXCHANGE=None, STARTS_FROM_REST=True, NEEDS=(),
                        RHEOLOGY=False, SOURCES=None, SOURCE_RUNS=(), FITTED_ON=())
        if name.isupper() and name in defaults:
            return getattr(self.module, name, defaults[name])
        raise AttributeError(name)

    @property
    def name(self) -> str:
        return self.module.NAME

    @property
    def label(self) -> str:
        return self.module.LABEL

    @property
    def description(self) -> str:
        return self.module.DESCRIPTION

    @property
    def linear_flux(self) -> bool:
        return self.FLUX == "linear"

    def vector(self, params):
        """The kernels' parameter vector ``p`` (the module's ``vector``)."""
        return self.module.vector(params)

    def theta_n(self, params) -> float:
        """The angle (rad) a static bed of the model rests at."""
        return float(self.module.theta_n(params) if hasattr(self.module, "theta_n")
                     else self.vector(params)[2])

    def rate(self, params) -> float:
        """The exchange speed ∂E/∂θ (m/s) at the resting angle."""
        return float(self.module.rate(params) if hasattr(self.module, "rate")
                     else self.vector(params)[1])

    def a(self, params) -> float:
        """The flux constant of the paper's laws, v_d (m/s) or Γ (1/s); NaN for others."""
        if hasattr(self.module, "flux_constant"):
            return float(self.module.flux_constant(params))
        return float(self.vector(params)[0]) if self.FLUX else math.nan

    def prepare(self, params, rheology=None, **options):
        """``params`` with what the model reads besides the calibration (its ``prepare``);
        ContinuumError for a law given to a model that reads none."""
        if hasattr(self.module, "prepare"):
            return self.module.prepare(params, rheology, **options)
        if rheology is not None or options:
            raise ContinuumError(f"model {self.name!r} reads no rheology (rheology= and its "
                                 f"options are for {', '.join(rheology_models()) or 'none'})")
        return params

    def hook(self, name):
        """The module's optional function ``name``, or None."""
        return getattr(self.module, name, None)

    @property
    def kernels(self):
        """The stepper compiled for this model (:func:`continuum.kernels.stepper`)."""
        if not self._stepper:
            from continuum.kernels import stepper

            self._stepper.append(stepper(self.module))
        return self._stepper[0]


def _check(module, origin):
    required = _REQUIRED[:4] if hasattr(module, "Solver") else _REQUIRED   # its own stepper
    missing = [k for k in required if not hasattr(module, k)]
    if getattr(module, "FLUX", None) is None:   # the paper's vector layout gives these
        missing += [k for k in ("theta_n", "rate") if not hasattr(module, k)]
    if missing:
        raise ContinuumError(f"model module {module.__name__} ({origin}) lacks "
                             f"{', '.join(missing)} (see continuum.models)")
    name = module.NAME
    if not (isinstance(name, str) and name.isidentifier() and name == name.lower()):
        raise ContinuumError(f"model module {module.__name__}: NAME must be a lower-case "
                             f"identifier, got {name!r}")


class Registry(Mapping):
    """name -> :class:`Model`: the built-in models, then the entry points'. The names are
    known without importing anything (``avalanche --help`` lists them); a model's module
    is imported when it is first looked up. An entry point that fails to load, whose
    module's NAME is not the entry point's name, or that takes a built-in name is an
    error naming it."""

    def __init__(self):
        self._names = None     # name -> entry point (None: built in)
        self._models = {}

    def _index(self):
        if self._names is None:
            from importlib.metadata import entry_points

            names = {k: None for k in BUILTIN}
            for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
                if ep.name in names:
                    raise ContinuumError(f"model plug-in entry point {ep.name} = {ep.value}: "
                                         f"the name {ep.name!r} is taken by a built-in model")
                names[ep.name] = ep
            self._names = names
        return self._names

    def _color(self, module):
        return getattr(module, "COLOR", None) or _CYCLE[len(self._models) % len(_CYCLE)]

    def __getitem__(self, key):
        if key in self._models:
            return self._models[key]
        names = self._index()
        if key not in names:
            raise KeyError(key)
        ep = names[key]
        if ep is None:
            mod, origin = importlib.import_module(f"continuum.models.{key}"), "built in"
        else:
            origin = f"entry point {ep.name} = {ep.value}"
            try:
                mod = ep.load()
            except Exception as exc:   # a broken plug-in is named, not a traceback
                raise ContinuumError(f"model plug-in {origin} does not load: "
                                     f"{type(exc).__name__}: {exc}") from None
        _check(mod, origin)
        if mod.NAME != key:
            raise ContinuumError(f"model plug-in {origin}: its module's NAME is {mod.NAME!r}, "
                                 f"not {key!r}")
        self._models[key] = Model(mod, self._color(mod), origin)
        return self._models[key]

    def register(self, module, origin="registered"):
        """Add a model module at run time (tests, notebooks); returns its :class:`Model`."""
        _check(module, origin)
        names = self._index()
        if module.NAME in names:
            raise ContinuumError(f"model {module.NAME!r} is already registered")
        names[module.NAME] = None
        self._models[module.NAME] = Model(module, self._color(module), origin)
        return self._models[module.NAME]

    def unregister(self, name):
        """Remove a model registered at run time (built-in ones stay)."""
        if name in BUILTIN:
            raise ContinuumError(f"the built-in model {name!r} cannot be removed")
        self._index().pop(name, None)
        self._models.pop(name, None)

    def __iter__(self):
        return iter(list(self._index()))

    def __len__(self):
        return len(self._index())

    def __contains__(self, key):
        return key in self._index()


#: every model, built in and plugged in
MODELS = Registry()


def get_model(name) -> Model:
    """The :class:`Model` of a name ("saint-venant" and "Saint_Venant" too), or a Model."""
    if isinstance(name, Model):
        return name
    key = str(name).replace("-", "_").lower()
    if key not in MODELS:
        raise ContinuumError(f"unknown model {name!r}; choose one of {', '.join(MODELS)}")
    return MODELS[key]


def model_names() -> list:
    return list(MODELS)


def rheology_models() -> list:
    """The models that read the grains' law."""
    return [k for k, m in MODELS.items() if m.RHEOLOGY]
