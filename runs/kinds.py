"""What the commands know of each scene kind, in one place: one :class:`Kind` per kind.

dem/ knows how to build and run a kind (``dem.KINDS``, :mod:`dem.scene`'s tables); this
module holds what runs/ does with it afterwards, each kind's entry in :data:`KINDS`:

============ ========= ================ ============================ =====================
kind          transient calibrates itself continuum case (geometry)   validation
============ ========= ================ ============================ =====================
drum          no        yes              drum to its steady state:    measure_drum,
                                         L (chord), ω; 100 cells      predict_drum
heap          no        no (a drum's)    heap fed at Q: L, Q          measure_heap,
                                                                      predict_heap
avalanche     yes       no (a drum's)    from the DEM's pile: L       measure_avalanche,
                                                                      predict_avalanche
incline       no        no               none: its flow is measured   none
                                         (runs.incline)
============ ========= ================ ============================ =====================

A *transient* has no steady layer to calibrate on, keeps every frame's fields
(``cg_defaults``), is compared frame by frame and, replicated, each replica against the
model from its own pile. A kind that does not *calibrate itself* is predicted with a
drum's calibration (:func:`runs.pipeline.calibration_scene`) unless given one. The
functions an entry names (its comparison, its validation's measure and prediction) are
``"module:name"`` strings, imported when first used (``avalanche --help`` imports none
of them).
"""
from __future__ import annotations

import dataclasses
import importlib
import math
from types import MappingProxyType

#: cells of the drum's continuum solution: its steady profile is within 0.3 % (L1) of the
#: exact one on drum-small's calibration (0.13 % at 200 cells)
DRUM_CELLS = 100
#: the height of a heap's replica grid above its base, in L (a 2D disk heap stands below 30°)
HEAP_GRID_SLOPE = math.tan(math.radians(35.0))


def drum_chord_half_length(radius, fill_fraction):
    """Half-length of the free-surface chord of a drum of ``radius`` filled to ``fill_fraction``.

    The filled circular segment of area f·πR² lies below a chord at distance c from
    the centre: (φ − sin φ)/2 = f·π with φ the segment's central angle; L = R·sin(φ/2).
    """
    from scipy.optimize import brentq

    phi = brentq(lambda p: 0.5 * (p - math.sin(p)) - fill_fraction * math.pi, 1e-9,
                 2 * math.pi - 1e-9)
    return radius * math.sin(phi / 2)


def _drum_geometry(scene):
    from dem import omega

    R = scene.drum.diameter_d / 2 * scene.grains.diameter
    return dict(L=drum_chord_half_length(R, scene.drum.fill_fraction),
                omega=omega(scene) / scene.tau)


def _heap_geometry(scene):
    d = scene.grains.diameter   # the scene's flux is a bulk flux in d·√(g·d); the case's m²/s
    return dict(L=scene.heap.length_d * d, Q=scene.heap.flux * d * math.sqrt(scene.run.g * d))


def _avalanche_geometry(scene):
    return dict(L=scene.avalanche.length_d * scene.grains.diameter)


def _heap_replica_extent(scene):
    """The heap's replica grid: x from the removal line to the wall, z from the base to
    L·tan 35°, padded by 1.5 d (the Gaussian kernel's cutoff of 3·0.5 d)."""
    h, d, pad = scene.heap, scene.grains.diameter, 1.5
    return (-(h.removal_margin_d + pad) * d, (h.length_d + pad) * d,
            -pad * d, (h.length_d * HEAP_GRID_SLOPE + pad) * d)


def _resolve(ref):
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclasses.dataclass(frozen=True)
class Kind:
    """What runs/ does with one scene kind (the module doc's table)."""

    name: str
    #: a transient (the avalanche): no steady layer to calibrate on, compared frame by frame
    transient: bool = False
    #: its own run's calibration predicts it (the drum); else a drum's
    calibrates_itself: bool = False
    #: coarse-graining options under the caller's
    cg_defaults: MappingProxyType = dataclasses.field(
        default_factory=lambda: MappingProxyType({}))
    #: calibration keys that only this kind's calibration writes (the heap's Γ0 from its flux)
    calibration_extra: tuple = ()
    #: the continuum case's geometry in SI from the scene, or None: no continuum counterpart
    geometry: object = None
    #: the continuum solution's cells (None: the case's default)
    continuum_cells: int | None = None
    #: the replicas' common grid box from the scene (None: each replica's grid is its own
    #: box, or the kind's replicas are compared one by one)
    replica_extent: object = None
    #: ``f(cg_dir, cont_dir, cal_file, out_dir, *, scene=None)``: the comparison's writer
    compare_ref: str | None = None
    #: the validation's ``f(out, scene) -> measures`` of a grain task, and
    #: ``f(model, params, measures) -> (per seed, convergence)`` of a model cell
    measure_ref: str | None = None
    predict_ref: str | None = None
    #: ``f(measures, key) -> [distance]``: the seeds' pair distances of a profile
    #: observable of the validation (𝓡(X) of the drum, R(x, t), h(x, t) of the avalanche)
    profile_distance_ref: str | None = None

    @property
    def continuum(self) -> bool:
        """Whether a continuum case predicts the kind (the incline's flow is only measured)."""
        return self.geometry is not None

    @property
    def compare(self):
        return _resolve(self.compare_ref)

    @property
    def measure(self):
        return _resolve(self.measure_ref)

    @property
    def predict(self):
        return _resolve(self.predict_ref)

    @property
    def profile_distance(self):
        return _resolve(self.profile_distance_ref)


KINDS = MappingProxyType({k.name: k for k in (
    Kind("drum", calibrates_itself=True, geometry=_drum_geometry, continuum_cells=DRUM_CELLS,
         compare_ref="runs.compare:compare_drum", measure_ref="runs.validate.grains:measure_drum",
         predict_ref="runs.validate.models:predict_drum",
         profile_distance_ref="runs.validate.models:_pair_distance_drum"),
    Kind("heap", calibration_extra=("gamma0_flux",), geometry=_heap_geometry, replica_extent=_heap_replica_extent,
         compare_ref="runs.compare:compare_heap", measure_ref="runs.validate.grains:measure_heap",
         predict_ref="runs.validate.models:predict_heap"),
    Kind("avalanche", transient=True, cg_defaults=MappingProxyType({"max_snapshots": 100000}),
         geometry=_avalanche_geometry, compare_ref="runs.compare:compare_avalanche",
         measure_ref="runs.validate.grains:measure_avalanche",
         predict_ref="runs.validate.models:predict_avalanche",
         profile_distance_ref="runs.validate.models:_pair_distance_avalanche"),
    Kind("incline"),
)})
#: the kinds a continuum case predicts, in the order of tables and figures
PREDICTED = tuple(k for k, v in KINDS.items() if v.continuum)


def kind_of(scene) -> Kind:
    """The :class:`Kind` of a scene (or of a kind's name)."""
    return KINDS[scene if isinstance(scene, str) else scene.scene.kind]


def continuum_geometry(scene) -> dict:
    """The continuum case's geometry of ``scene``, in SI; NotImplementedError for a kind
    with no continuum counterpart."""
    k = kind_of(scene)
    if not k.continuum:
        raise NotImplementedError(f"no continuum counterpart for scene kind {k.name!r}")
    return k.geometry(scene)
