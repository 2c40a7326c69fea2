"""Scene files: TOML read with :mod:`tomllib` into frozen dataclasses.

A scene is data; the builders in :mod:`dem.drum`, :mod:`dem.heap`,
:mod:`dem.avalanche` and :mod:`dem.incline` are functions of it. The tables: ``[scene]`` (kind:
drum, heap, avalanche or incline), ``[grains]``, ``[walls]``, the kind's own table
(``[drum]``, ``[heap]``, ``[avalanche]`` or ``[incline]``; another kind's table is an error),
``[skips]`` (heap and avalanche: freezing and sleeping, :mod:`dem.skips`),
``[engine]``, ``[run]``, ``[watchdog]``. Every key is validated: an unknown key (with the closest known
one), a wrong type, a value out of range or a missing file gives one
:class:`~dem.errors.SceneError` line naming the file, the key and what is
allowed.

Units. Physical quantities are SI (``diameter`` in m, ``density`` in kg/m³,
``g`` in m/s²). Sizes of the geometry are given in grain diameters d and
engine knobs in grain units (lengths in d, times in τ = √(d/g), speeds in
√(g·d)), as the key's suffix or the table's docstring says, because Pymunk's
defaults are tuned for games at 1/60 s and metres would make them meaningless.
The engine integrates in these grain units; files are written in SI.

Example (``runs/scenes/drum.toml`` is the reference)::

    [scene]
    kind = "drum"
    seed = 1
    [grains]
    diameter = 0.002
    [drum]
    diameter_d = 40.0
    froude = 2e-3
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import tomllib
import typing
from pathlib import Path

import numpy as np

from dem.errors import SceneError

KINDS = ("drum", "heap", "avalanche", "incline")


#: what may name a file or directory an output is written to (the run's directory is
#: ``out/<scene.name>``): nothing that leads outside it; the sweeps' rule too
SAFE_NAME = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]{0,199}")
SAFE_NAME_RULE = "letters, digits and _ . + - (not starting with ., at most 200)"


def _f(default, *, lo=None, hi=None, lo_open=False, hi_open=False, choices=None, pattern=None,
       doc=""):
    """A dataclass field with its allowed range (or ``pattern``: ``(regex, rule)``), used by
    the validator."""
    return dataclasses.field(default=default, metadata=dict(
        lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices, pattern=pattern,
        doc=doc))


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """``[scene]``: what is simulated."""
    kind: str = _f("drum", choices=KINDS, doc="scene builder")
    name: str = _f("", pattern=(SAFE_NAME, SAFE_NAME_RULE),
                   doc="label, names the run's directory out/NAME (defaults to the file's stem)")
    seed: int = _f(1, lo=0, hi=2**63 - 1, doc="seed of every random choice")


@dataclasses.dataclass(frozen=True)
class Grains:
    """``[grains]``: the beads (SI)."""
    diameter: float = _f(0.002, lo=0.0, lo_open=True, hi=1.0, doc="mean diameter d (m)")
    size_min: float = _f(0.9, lo=0.0, lo_open=True, hi=1.0, doc="smallest diameter (d)")
    size_max: float = _f(1.1, lo=1.0, hi=3.0, doc="largest diameter (d)")
    density: float = _f(7800.0, lo=0.0, lo_open=True, hi=1e5, doc="solid density (kg/m³)")
    friction: float = _f(0.5, lo=0.0, hi=10.0, doc="grain-grain friction coefficient")
    restitution: float = _f(0.5, lo=0.0, hi=1.0, doc="grain-grain restitution")


@dataclasses.dataclass(frozen=True)
class Walls:
    """``[walls]``: the grain-wall pair coefficients."""
    friction: float = _f(0.5, lo=0.0, hi=10.0, doc="grain-wall friction coefficient")
    restitution: float = _f(0.5, lo=0.0, hi=1.0, doc="grain-wall restitution")
    wall_grain_d: float = _f(1.0, lo=0.2, hi=3.0,
                             doc="diameter of the wall grains of a rough wall (d)")


@dataclasses.dataclass(frozen=True)
class Drum:
    """``[drum]``: a drum rotating counter-clockwise."""
    diameter_d: float = _f(40.0, lo=4.0, hi=1000.0, doc="inner diameter D (d)")
    fill_fraction: float = _f(0.5, lo=0.0, lo_open=True, hi=0.9, doc="filled area fraction")
    froude: float = _f(2e-3, lo=0.0, lo_open=True, hi=1.0, doc="ω²·(D/2)/g")


@dataclasses.dataclass(frozen=True)
class Heap:
    """``[heap]``: an open pile against a wall at x = L, fed near the wall, open foot at x = 0.

    Lengths in d, times in τ, the feed as a bulk flux Q in d·√(g·d) (= d²/τ:
    the area of pile, voids included, fed per unit time in 2D).
    """
    length_d: float = _f(100.0, lo=5.0, hi=2000.0, doc="base length L from the foot to the wall (d)")
    wall_height_d: float = _f(0.0, lo=0.0, hi=4000.0,
                              doc="wall height (d; 0 = L·tan 45°, above any 2D disk heap)")
    flux: float = _f(1.0, lo=0.0, lo_open=True, hi=100.0, doc="bulk feed flux Q (d·√(g·d))")
    packing_fraction: float = _f(0.82, lo=0.3, hi=0.91,
                                 doc="bulk packing fraction that turns Q into grains per τ")
    feed_gap_d: float = _f(1.0, lo=0.0, hi=100.0, doc="gap between the wall and the feed zone (d)")
    feed_width_d: float = _f(4.0, lo=1.0, hi=100.0, doc="width of the feed zone (d)")
    drop_height_d: float = _f(1.0, lo=0.0, hi=100.0,
                              doc="grains are released this far above the pile (d)")
    initial_angle_deg: float = _f(20.0, lo=0.0, hi=40.0,
                                  doc="the pile starts as a wedge at this angle (0 = empty base)")
    steady_window: float = _f(100.0, lo=1.0, hi=1e6,
                              doc="window over which outflow must match inflow (τ)")
    steady_tolerance: float = _f(0.15, lo=0.0, lo_open=True, hi=1.0,
                                 doc="allowed |outflow/inflow - 1| over the window")
    max_build_time: float = _f(3000.0, lo=0.0, hi=1e7,
                               doc="longest build before recording (τ); recording starts anyway")
    removal_margin_d: float = _f(1.0, lo=0.0, hi=50.0,
                                 doc="grains are removed this far beyond the foot (d)")


@dataclasses.dataclass(frozen=True)
class Avalanche:
    """``[avalanche]``: a pile at rest, then gravity turned by Δ above the repose angle.

    The pile lies on a rough base from its open foot x = 0 to a wall at x = L:
    a heap fed near the wall to its steady state whose feed then stops
    (``build = "heap"``: it comes to rest at its repose angle), or a wedge
    rising to ``depth_d`` at the wall, poured and settled (``"pour"``; a
    compacted wedge holds up to its maximum angle of stability, several degrees
    above the repose angle). After ``run.settle_time`` at rest, gravity is
    turned so that the surface makes ``repose_angle + delta_deg`` with the new
    horizontal.
    """
    length_d: float = _f(100.0, lo=5.0, hi=2000.0, doc="base length L from the foot to the wall (d)")
    build: str = _f("heap", choices=("heap", "pour"),
                    doc="how the pile is made: a heap fed to steady state whose feed then "
                        "stops, or a wedge poured and settled")
    depth_d: float = _f(20.0, lo=1.0, hi=2000.0, doc="pour: height of the wedge at the wall (d)")
    flux: float = _f(3.0, lo=0.0, lo_open=True, hi=100.0, doc="heap: bulk feed flux Q (d·√(g·d))")
    build_time: float = _f(2000.0, lo=0.0, lo_open=True, hi=1e7,
                           doc="heap: longest feed before it stops (τ)")
    steady_window: float = _f(100.0, lo=1.0, hi=1e6, doc="heap: steady-state window (τ)")
    steady_tolerance: float = _f(0.15, lo=0.0, lo_open=True, hi=1.0,
                                 doc="heap: allowed |outflow/inflow - 1| over the window")
    repose_angle_deg: float = _f(0.0, lo=0.0, hi=60.0,
                                 doc="repose angle θ_r (degrees; 0 = the built pile's own "
                                     "surface angle at rest, measured before the tilt)")
    delta_deg: float = _f(5.0, lo=0.0, lo_open=True, hi=30.0,
                          doc="tilt Δ above the repose angle (degrees)")
    flow_record_interval: float = _f(0.5, lo=0.0, lo_open=True, hi=1e6,
                                     doc="between frames while grains flow (τ)")
    flow_speed: float = _f(0.05, lo=0.0, lo_open=True, hi=100.0,
                           doc="grains faster than this flow (√(g·d))")
    stop_time: float = _f(10.0, lo=0.0, lo_open=True, hi=1e6,
                          doc="the avalanche ends when no grain has flowed for this long (τ)")
    removal_margin_d: float = _f(1.0, lo=0.0, hi=50.0,
                                 doc="grains are removed this far beyond the foot (d)")


@dataclasses.dataclass(frozen=True)
class Incline:
    """``[incline]``: a layer of thickness H on a rough base, periodic in x, gravity turned by θ.

    The base of glued wall grains runs along x over the period L (a multiple
    of ``walls.wall_grain_d``); a grain crossing x = L re-enters at x = 0 (and
    back), and the grains within ``seam_margin_d`` of x = L act across the seam
    through ghost copies (:mod:`dem.incline`). Lengths in d, times in τ, speeds
    in √(g·d).
    """
    thickness_d: float = _f(20.0, lo=1.0, hi=500.0,
                            doc="layer thickness H (d): packing_fraction·H·L of grain area")
    angle_deg: float = _f(22.0, lo=0.0, hi=60.0, hi_open=True,
                          doc="inclination θ (degrees): gravity turned by θ toward −x")
    length_d: float = _f(40.0, lo=5.0, hi=2000.0,
                         doc="period L along the slope (d; a multiple of walls.wall_grain_d)")
    packing_fraction: float = _f(0.82, lo=0.3, hi=0.91,
                                 doc="packing fraction that turns H into a grain count")
    base_spacing: float = _f(1.0, lo=1.0, hi=2.0,
                             doc="centre spacing of the base's wall grains over walls.wall_grain_d "
                                 "(1 = touching; wider gaps are deeper pockets, a rougher base; "
                                 "the gap must stay narrower than grains.size_min)")
    seam_margin_d: float = _f(1.5, lo=1.0, hi=10.0,
                              doc="grains this close to x = L get a ghost at x − L (d; at least "
                                  "grains.size_max + 0.25)")
    start_angle_deg: float = _f(0.0, lo=0.0, hi=60.0, hi_open=True,
                                doc="the settled layer is first tilted to this angle for "
                                    "start_time, to set it flowing (degrees; 0 = straight to θ): "
                                    "θ_stop is the angle at which a flow stops, below the angle at "
                                    "which a layer at rest starts")
    start_time: float = _f(0.0, lo=0.0, hi=1e6, doc="how long the start angle is held (τ)")
    max_flow_time: float = _f(1000.0, lo=0.0, hi=1e7,
                              doc="longest flow after the tilt before recording (τ); recording "
                                  "starts anyway")
    steady_window: float = _f(100.0, lo=1.0, hi=1e6,
                              doc="window over which the kinetic energy must be flat (τ)")
    steady_tolerance: float = _f(0.05, lo=0.0, lo_open=True, hi=1.0,
                                 doc="allowed change of the kinetic energy's linear trend over the "
                                     "window, relative to its mean")
    flow_speed: float = _f(0.05, lo=0.0, lo_open=True, hi=100.0,
                           doc="grains faster than this flow (√(g·d))")
    stop_time: float = _f(10.0, lo=0.0, lo_open=True, hi=1e6,
                          doc="the layer has stopped when no grain has flowed for this long (τ)")


@dataclasses.dataclass(frozen=True)
class Skips:
    """``[skips]``: what the open-pile scenes (heap, avalanche) skip; speeds in √(g·d), times in τ.

    On by default where safe: freezing keeps ``freeze_depth_d`` of grains dynamic
    under the free surface and around anything that moves (5 d; the bundled
    avalanche scenes use 8 d, deeper than their avalanches fail), and sleeping
    starts only once the whole pile rests (never while the freezer acts). The
    bundled heap scenes switch freezing off: a fed heap creeps under its
    flowing layer, so it freezes too few grains to pay and its outflow fell
    below the feed with it (measured by ``runs/bench/dem_skips.py``). A drum
    scene has no ``[skips]`` table (its bed rotates: nothing is at rest).
    """
    freeze: bool = _f(True, doc="freeze deep grains at rest into the static base")
    freeze_speed: float = _f(0.02, lo=0.0, lo_open=True, hi=10.0,
                             doc="a grain slower than this is at rest (√(g·d))")
    release_speed: float = _f(0.0, lo=0.0, hi=10.0,
                              doc="a grain faster than this releases the frozen grains near it "
                                  "(√(g·d); 0: freeze_speed)")
    freeze_rest_time: float = _f(10.0, lo=0.0, lo_open=True, hi=1e6,
                                 doc="time at rest before a grain may be frozen (τ)")
    freeze_depth_d: float = _f(5.0, lo=1.0, hi=1000.0,
                               doc="never freeze within this distance of the surface or of a "
                                   "moving grain (d)")
    release_depth_d: float = _f(3.0, lo=0.5, hi=1000.0,
                                doc="release frozen grains within this distance of a moving grain (d)")
    freeze_interval: float = _f(0.5, lo=0.0, lo_open=True, hi=1e4,
                                doc="between freeze/release passes (τ)")
    freeze_while_fed: bool = _f(True, doc="freeze while the feed runs too (false: only once "
                                          "it stops)")
    sleep: bool = _f(True, doc="let piles at rest sleep (Pymunk sleeping)")
    sleep_speed: float = _f(0.02, lo=0.0, lo_open=True, hi=10.0,
                            doc="Pymunk idle speed threshold (√(g·d))")
    sleep_time: float = _f(2.0, lo=0.0, lo_open=True, hi=1e6,
                           doc="idle time before a contact group sleeps (τ)")


@dataclasses.dataclass(frozen=True)
class Engine:
    """``[engine]``: which DEM engine, and its knobs, in grain units (d, τ = √(d/g), √(g·d)).

    ``name = "pymunk"`` (rigid contacts, Chipmunk's impulse solver) uses the keys
    from ``dt`` on; ``name = "lammps"`` (soft spheres, LAMMPS' GRANULAR package,
    ``pip install -e '.[lammps]'``; :mod:`dem.lammps_engine`) uses ``stiffness``,
    ``contact_steps`` and ``damping`` and takes its time step from the contact time.
    """
    name: str = _f("pymunk", choices=("pymunk", "lammps"), doc="DEM engine")
    stiffness: float = _f(
        3000.0, lo=1.0, hi=1e9, doc="lammps: normal spring constant k_n (ρ·d²·g: force per "
        "overlap in grain units; a bead of diameter d has mass π/6 ρ·d³); 3000 gives a mean "
        "grain-grain overlap of 1.19e-3 d in drum-small, Pymunk's default knobs 1.27e-3 d")
    contact_steps: int = _f(50, lo=10, hi=10000,
                            doc="lammps: time steps per contact time of the lightest pair")
    dt: float = _f(0.02, lo=0.0, lo_open=True, hi=1.0, doc="time step (τ)")
    iterations: int = _f(10, lo=1, hi=1000, doc="solver iterations per step")
    collision_slop: float = _f(0.01, lo=0.0, hi=0.5, doc="allowed overlap (d)")
    collision_bias: float = _f(0.1, lo=0.0, lo_open=True, hi=1.0,
                               doc="fraction of overlap left after one τ")
    collision_persistence: int = _f(3, lo=1, hi=1000, doc="steps a contact is kept")
    damping: float = _f(1.0, lo=0.0, lo_open=True, hi=1.0,
                        doc="fraction of velocity kept after one τ (1 = none)")
    idle_speed_threshold: float = _f(0.0, lo=0.0, hi=10.0,
                                     doc="speed below which a body is idle (√(g·d); 0 = Pymunk's)")
    sleep_time_threshold: float = _f(math.inf, lo=0.0, lo_open=True,
                                     doc="idle time before sleeping (τ; inf = never)")
    threads: int = _f(1, lo=1, hi=2, doc="solver threads (1 is deterministic; 2 needs "
                                         "solver = 'baseline')")
    solver: str = _f("auto", choices=("auto", "baseline"), doc="Pymunk SolverMode")
    spatial_index: str = _f("bbtree", choices=("bbtree", "spatial_hash"), doc="broad phase")


@dataclasses.dataclass(frozen=True)
class Run:
    """``[run]``: the schedule, in τ = √(d/g), and what is recorded."""
    g: float = _f(9.81, lo=0.0, lo_open=True, hi=1000.0, doc="gravity (m/s²)")
    settle_time: float = _f(60.0, lo=0.0, hi=1e6, doc="pour and settle, drum at rest (τ)")
    warmup_time: float = _f(300.0, lo=0.0, hi=1e7, doc="rotation before recording (τ)")
    record_time: float = _f(1000.0, lo=0.0, lo_open=True, hi=1e8, doc="recorded time (τ)")
    record_interval: float = _f(1.0, lo=0.0, lo_open=True, hi=1e6, doc="between frames (τ)")
    fields: tuple = _f(("position", "velocity", "angular_velocity"),
                       choices=("position", "velocity", "angular_velocity"),
                       doc="recorded per-grain fields")
    stresses: bool = _f(False, doc="record the contact forces of every frame (for stresses)")

    @classmethod
    def fields_choices(cls):
        """The per-grain fields a run can record (``run.fields``' choices)."""
        return next(f for f in dataclasses.fields(cls) if f.name == "fields").metadata["choices"]
    checkpoint_interval: float = _f(
        500.0, lo=0.0, hi=1e8, doc="simulated time between checkpoints (τ; 0 = none); a run "
        "goes on from its restored checkpoint, so this value is part of the trajectory")
    replicas: int = _f(
        1, lo=1, hi=1000, doc="independent runs of the scene as one run (seeds seed, seed+1, "
        "..., seed+replicas-1), simulated in parallel and combined by the calibration "
        "(runs.pipeline; `avalanche run --replicas`)")


@dataclasses.dataclass(frozen=True)
class Watchdog:
    """``[watchdog]``: stop a run that blew up, with the knob to change."""
    max_overlap: float = _f(0.1, lo=0.0, lo_open=True, hi=1.0,
                            doc="largest allowed grain overlap (d)")
    speed_factor: float = _f(3.0, lo=1.0, hi=1e3,
                             doc="largest speed, in units of the free-fall speed over the container")
    check_interval: int = _f(50, lo=1, hi=10**6, doc="steps between checks")


@dataclasses.dataclass(frozen=True)
class Scene:
    """A whole scene; ``text`` and ``path`` keep the file it came from."""
    scene: SceneInfo = dataclasses.field(default_factory=SceneInfo)
    grains: Grains = dataclasses.field(default_factory=Grains)
    walls: Walls = dataclasses.field(default_factory=Walls)
    drum: Drum = dataclasses.field(default_factory=Drum)
    heap: Heap = dataclasses.field(default_factory=Heap)
    avalanche: Avalanche = dataclasses.field(default_factory=Avalanche)
    incline: Incline = dataclasses.field(default_factory=Incline)
    skips: Skips = dataclasses.field(default_factory=Skips)
    engine: Engine = dataclasses.field(default_factory=Engine)
    run: Run = dataclasses.field(default_factory=Run)
    watchdog: Watchdog = dataclasses.field(default_factory=Watchdog)
    text: str = dataclasses.field(default="", repr=False, compare=False)
    path: str = dataclasses.field(default="", compare=False)
    #: knobs changed by :meth:`replace` after the text was read ({table: {key: value}});
    #: the trajectory records them beside the text, so ``--from`` rebuilds this scene
    changes: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    @property
    def name(self):
        """``scene.name``, else the file's stem (else the kind): it names ``out/NAME``."""
        stem = Path(self.path).stem
        if not SAFE_NAME.fullmatch(stem):    # "..", ".hidden", a stem too long: not a name
            stem = ""
        return self.scene.name or stem or self.scene.kind

    @property
    def tau(self):
        """The time unit √(d/g) (s)."""
        return math.sqrt(self.grains.diameter / self.run.g)

    def replace(self, **tables):
        """A copy with some knobs changed: ``scene.replace(engine={"dt": 0.01})``.

        The kind stays: a table the kind does not use, ``scene.kind`` changed or an
        unknown table is a :class:`SceneError` naming it.
        """
        new = {}
        recorded = {t: dict(c) for t, c in self.changes.items()}
        where = self.path or "<scene>"
        for table, changes in tables.items():
            _check_replaced_table(table, changes, self.scene.kind, where)
            current = getattr(self, table)
            merged = {f.name: getattr(current, f.name) for f in dataclasses.fields(current)}
            merged.update(changes)
            new[table] = _build(type(current), merged, self.path or "<scene>", table)
            recorded.setdefault(table, {}).update(changes)
        out = dataclasses.replace(self, **new, changes=recorded)
        _check_scene(out, self.path or "<scene>")
        return out


TABLES = {f.name: f.type for f in dataclasses.fields(Scene) if f.name not in ("text", "path")}
_TABLE_TYPES = {"scene": SceneInfo, "grains": Grains, "walls": Walls, "drum": Drum,
                "heap": Heap, "avalanche": Avalanche, "incline": Incline, "skips": Skips,
                "engine": Engine, "run": Run, "watchdog": Watchdog}


def unused_table(table, kind):
    """Why a scene of ``kind`` has no table ``table`` (None when it uses it)."""
    if table in KINDS and table != kind:
        return f"table [{table}] is not used by scene.kind = {kind!r}"
    if table == "skips" and kind == "drum":
        return ("table [skips] is not used by scene.kind = 'drum' (its bed rotates: nothing "
                "freezes or sleeps)")
    if table == "skips" and kind == "incline":
        return ("table [skips] is not used by scene.kind = 'incline' (its layer flows "
                "everywhere: nothing freezes or sleeps)")
    return None


def _check_replaced_table(table, changes, kind, where):
    """Refuse what :meth:`Scene.replace` cannot change: unknown or unused tables, the kind."""
    if table not in _TABLE_TYPES:
        raise SceneError(f"{where}: unknown table [{table}]{_closest(table, _TABLE_TYPES)}; "
                         f"known tables: {', '.join(_TABLE_TYPES)}")
    if not isinstance(changes, dict):
        raise SceneError(f"{where}: [{table}] changes must be a table of keys, got {changes!r}")
    why = unused_table(table, kind)
    if why:
        raise SceneError(f"{where}: {why}; "
                         + ("a replaced scene keeps its kind" if table in KINDS else "remove it"))
    if table == "scene" and changes.get("kind", kind) != kind:
        raise SceneError(f"{where}: scene.kind = {changes['kind']!r}: a replaced scene keeps its "
                         f"kind {kind!r}; read a scene of that kind instead")


def _closest(key, known):
    match = difflib.get_close_matches(key, list(known), n=1, cutoff=0.5)
    return f" (did you mean {match[0]!r}?)" if match else ""


def _allowed(meta):
    if meta.get("pattern"):
        return meta["pattern"][1]
    if meta["choices"]:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    parts = []
    if lo is not None:
        parts.append(f"{'>' if meta['lo_open'] else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if meta['hi_open'] else '<='} {hi:g}")
    return " and ".join(parts) if parts else "any value"


def _convert(value, ftype, where, meta):
    """Check the TOML value's type against the field's annotation."""
    ftype = {"float": float, "int": int, "str": str, "tuple": tuple, "bool": bool}.get(ftype, ftype)
    if ftype is bool:
        if not isinstance(value, bool):
            raise SceneError(f"{where}: expected true or false, got {type(value).__name__} {value!r}")
    elif ftype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if math.isnan(value):
            raise SceneError(f"{where}: NaN is not allowed; allowed: {_allowed(meta)}")
    elif ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer() and math.isfinite(value):
                value = int(value)
            else:
                raise SceneError(f"{where}: expected an integer, got {type(value).__name__} {value!r}")
    elif ftype is str:
        if not isinstance(value, str):
            raise SceneError(f"{where}: expected a string, got {type(value).__name__} {value!r}")
    elif ftype is tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise SceneError(f"{where}: expected a list of strings, got {value!r}")
        value = tuple(value)
    return value


def _in_range(value, meta):
    if isinstance(value, bool):
        return True
    if meta.get("pattern"):     # the empty string: the default (the file's stem)
        return value == "" or meta["pattern"][0].fullmatch(value) is not None
    if meta["choices"]:
        vals = value if isinstance(value, tuple) else (value,)
        return all(v in meta["choices"] for v in vals)
    lo, hi = meta["lo"], meta["hi"]
    if lo is not None and (value < lo or (meta["lo_open"] and value == lo)):
        return False
    if hi is not None and (value > hi or (meta["hi_open"] and value == hi)):
        return False
    if isinstance(value, float) and math.isinf(value) and hi is not None:
        return False
    return True


def _build(cls, data, path, table):
    if not isinstance(data, dict):
        raise SceneError(f"{path}: [{table}] must be a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            raise SceneError(f"{path}: unknown key {table}.{key}{_closest(key, fields)}; "
                             f"known keys of [{table}]: {', '.join(fields)}")
        meta = fields[key].metadata
        where = f"{path}: {table}.{key}"
        value = _convert(value, hints[key], where, meta)
        if not _in_range(value, meta):
            what = "cannot name a file or directory" if meta.get("pattern") else "is out of range"
            raise SceneError(f"{where} = {value!r} {what}; allowed: {_allowed(meta)}")
        kwargs[key] = value
    return cls(**kwargs)


def _check_scene(scene, path):
    """Checks that involve several keys."""
    g = scene.grains
    if abs(g.size_min + g.size_max - 2.0) > 1e-9:
        raise SceneError(f"{path}: grains.size_min + grains.size_max = "
                         f"{g.size_min + g.size_max:g}; allowed: 2, so that the mean "
                         "diameter is grains.diameter")
    if g.friction == 0.0 and scene.walls.friction > 0.0:
        raise SceneError(f"{path}: walls.friction = {scene.walls.friction:g} needs "
                         "grains.friction > 0 (Pymunk multiplies the shapes' coefficients)")
    if g.restitution == 0.0 and scene.walls.restitution > 0.0:
        raise SceneError(f"{path}: walls.restitution = {scene.walls.restitution:g} needs "
                         "grains.restitution > 0 (Pymunk multiplies the shapes' coefficients)")
    r = scene.run
    if r.record_interval > r.record_time:
        raise SceneError(f"{path}: run.record_interval = {r.record_interval:g} is longer than "
                         f"run.record_time = {r.record_time:g}: no frame would be written")
    if r.record_interval < scene.engine.dt:
        raise SceneError(f"{path}: run.record_interval = {r.record_interval:g} τ is shorter than "
                         f"engine.dt = {scene.engine.dt:g} τ")
    n_frames = r.record_time / r.record_interval
    if n_frames > 1e6:
        raise SceneError(f"{path}: run.record_time / run.record_interval = {n_frames:.3g} "
                         "frames; allowed: at most 1e6")
    if "position" not in r.fields:
        raise SceneError(f"{path}: run.fields must include 'position'")
    twice = next((f for k, f in enumerate(r.fields) if f in r.fields[:k]), None)
    if twice is not None:       # each names a group of the trajectory: one of each
        raise SceneError(f"{path}: run.fields lists {twice!r} twice; allowed: each of "
                         f"{', '.join(Run.fields_choices())} at most once")
    if scene.engine.threads > 1 and scene.engine.solver != "baseline":
        raise SceneError(f"{path}: engine.threads = {scene.engine.threads} runs Chipmunk's "
                         "threaded space, which has only the baseline contact solver; set "
                         "engine.solver = \"baseline\" with it")
    if scene.scene.kind == "drum":
        n = estimate_grain_count(scene)
        if n > 200_000:
            raise SceneError(f"{path}: the drum would hold about {n:.3g} grains; "
                             "allowed: at most 200000 (drum.diameter_d)")
        check_drum_holds(scene, path)
        steps = (r.settle_time + r.warmup_time + r.record_time) / scene.engine.dt
        if steps * max(n, 1) > 1e13:
            raise SceneError(f"{path}: {steps:.3g} steps of {n} grains would run for years; "
                             "shorten run.*_time or raise engine.dt")


    if scene.scene.kind in ("heap", "avalanche"):
        _check_open_pile(scene, path)
    if scene.scene.kind == "incline":
        _check_incline(scene, path)


def _check_incline(scene, path):
    """Checks of the incline scene."""
    inc, r, eng, wall_d = scene.incline, scene.run, scene.engine, scene.walls.wall_grain_d
    pitch = inc.base_spacing * wall_d
    n_base = inc.length_d / pitch
    if abs(n_base - round(n_base)) > 1e-9 or round(n_base) < 4:
        raise SceneError(f"{path}: incline.length_d = {inc.length_d:g} is not a multiple of "
                         f"the base's pitch incline.base_spacing × walls.wall_grain_d = {pitch:g} d "
                         "of at least 4 base grains (the base must repeat across the seam); "
                         f"allowed: incline.length_d = k·{pitch:g} with k >= 4")
    gap = pitch - wall_d
    if gap >= scene.grains.size_min:
        raise SceneError(f"{path}: incline.base_spacing = {inc.base_spacing:g} leaves gaps of "
                         f"{gap:g} d between the base's grains, through which grains of "
                         f"grains.size_min = {scene.grains.size_min:g} d fall; allowed: "
                         f"incline.base_spacing < {1 + scene.grains.size_min / wall_d:g}")
    reach = scene.grains.size_max + 0.25     # a grain, and dem.incline.WRAP_HYSTERESIS
    if inc.seam_margin_d < reach:
        raise SceneError(f"{path}: incline.seam_margin_d = {inc.seam_margin_d:g} is narrower than "
                         f"a grain ({scene.grains.size_max:g} d) and the wrap's 0.25 d: contacts "
                         f"across the seam would be missed; allowed: >= {reach:g}")
    if inc.length_d < 4 * inc.seam_margin_d:
        raise SceneError(f"{path}: incline.length_d = {inc.length_d:g} is shorter than 4 × "
                         f"incline.seam_margin_d = {4 * inc.seam_margin_d:g} d")
    if math.isfinite(eng.sleep_time_threshold):
        raise SceneError(f"{path}: engine.sleep_time_threshold = {eng.sleep_time_threshold:g}: an "
                         "incline must not sleep (its ghosts copy grains across the seam); "
                         "allowed: inf")
    n = estimate_grain_count(scene)
    if n > 200_000:
        raise SceneError(f"{path}: the incline would hold about {n:.3g} grains; allowed: at most "
                         "200000 (incline.thickness_d, incline.length_d)")
    if (inc.start_time > 0) != (inc.start_angle_deg > 0):
        raise SceneError(f"{path}: incline.start_angle_deg = {inc.start_angle_deg:g} and "
                         f"incline.start_time = {inc.start_time:g}: set both (a start) or neither")
    total = (r.settle_time + inc.start_time + inc.max_flow_time + r.warmup_time
             + r.record_time)
    if total / eng.dt * max(n, 1) > 1e13:
        raise SceneError(f"{path}: {total / eng.dt:.3g} steps of {n} grains would run for years; "
                         "shorten run.*_time or raise engine.dt")


def _check_open_pile(scene, path):
    """Checks of the heap and avalanche scenes."""
    kind, r, sk, eng = scene.scene.kind, scene.run, scene.skips, scene.engine
    if r.stresses and (sk.freeze or sk.sleep):
        on = " and ".join(k for k, v in (("skips.freeze", sk.freeze), ("skips.sleep", sk.sleep)) if v)
        raise SceneError(f"{path}: run.stresses = true needs {on} = false (frozen and sleeping "
                         "grains carry no contact impulses, so their stresses would be missing)")
    if sk.release_depth_d > sk.freeze_depth_d:
        raise SceneError(f"{path}: skips.release_depth_d = {sk.release_depth_d:g} is larger than "
                         f"skips.freeze_depth_d = {sk.freeze_depth_d:g}: grains would be frozen and "
                         "released at once")
    if 0 < sk.release_speed < sk.freeze_speed:
        raise SceneError(f"{path}: skips.release_speed = {sk.release_speed:g} is below "
                         f"skips.freeze_speed = {sk.freeze_speed:g}: a grain at rest would count "
                         "as flowing")
    if math.isfinite(eng.sleep_time_threshold) or eng.idle_speed_threshold > 0:
        raise SceneError(f"{path}: engine.sleep_time_threshold and engine.idle_speed_threshold are "
                         f"set by [skips] in a {kind} scene (skips.sleep, skips.sleep_speed, "
                         "skips.sleep_time); remove them from [engine]")
    size_max = scene.grains.size_max
    length, wall_d = getattr(scene, kind).length_d, scene.walls.wall_grain_d
    if math.floor(length / wall_d) < 2:   # dem.heap.build_base: floor(L / wall_grain_d) base grains
        raise SceneError(f"{path}: {kind}.length_d = {length:g} is too short for a rough base of "
                         f"walls.wall_grain_d = {wall_d:g} d grains; allowed: {kind}.length_d >= "
                         f"{2 * wall_d:g}")
    if kind == "heap":
        h = scene.heap
        if h.feed_gap_d + h.feed_width_d > 0.5 * h.length_d:
            raise SceneError(f"{path}: heap.feed_gap_d + heap.feed_width_d = "
                             f"{h.feed_gap_d + h.feed_width_d:g} d is more than half of "
                             f"heap.length_d = {h.length_d:g} d; allowed: a narrower feed zone")
        if h.feed_width_d < size_max:
            raise SceneError(f"{path}: heap.feed_width_d = {h.feed_width_d:g} is narrower than a "
                             f"grain ({size_max:g} d)")
        if 0 < h.wall_height_d < h.length_d * math.tan(math.radians(h.initial_angle_deg)):
            raise SceneError(f"{path}: heap.wall_height_d = {h.wall_height_d:g} is lower than the "
                             f"initial wedge at heap.initial_angle_deg = {h.initial_angle_deg:g}")
        total = h.max_build_time + r.warmup_time + r.record_time + r.settle_time
    else:
        a = scene.avalanche
        alpha = math.degrees(math.atan2(a.depth_d, a.length_d))
        if a.build == "pour" and a.repose_angle_deg > 0 and alpha >= a.repose_angle_deg:
            raise SceneError(f"{path}: avalanche.depth_d / avalanche.length_d gives a pile at "
                             f"{alpha:.3g}°, not below avalanche.repose_angle_deg = "
                             f"{a.repose_angle_deg:g}°; allowed: a lower depth_d or a longer length_d")
        if a.repose_angle_deg + a.delta_deg >= 60.0:
            raise SceneError(f"{path}: avalanche.repose_angle_deg + avalanche.delta_deg = "
                             f"{a.repose_angle_deg + a.delta_deg:g}°; allowed: < 60°")
        if a.flow_record_interval < eng.dt:
            raise SceneError(f"{path}: avalanche.flow_record_interval = {a.flow_record_interval:g} τ "
                             f"is shorter than engine.dt = {eng.dt:g} τ")
        total = r.settle_time + r.record_time + (a.build_time if a.build == "heap" else 0.0)
    n = estimate_grain_count(scene)
    if n > 200_000:
        raise SceneError(f"{path}: the {kind} would hold about {n:.3g} grains; allowed: at most "
                         f"200000 (shorten {kind}.length_d)")
    if total / eng.dt * max(n, 1) > 1e13:
        raise SceneError(f"{path}: {total / eng.dt:.3g} steps of {n} grains would run for years; "
                         "shorten run.*_time or raise engine.dt")


def mean_disk_area(grains):
    """Mean area of a grain (d²) for diameters uniform in [size_min, size_max]·d."""
    lo, hi = grains.size_min, grains.size_max
    mean_d2 = (hi**3 - lo**3) / (3 * (hi - lo)) if hi > lo else lo * lo
    return math.pi * mean_d2 / 4


def estimate_grain_count(scene):
    """Number of grains that fill the drum to ``fill_fraction`` at a random packing.

    2D random close packing of slightly polydisperse disks, φ ≈ 0.82
    (e.g. O'Hern et al., PRE 68, 011306, 2003, φ_J ≈ 0.84 for bidisperse disks;
    frictional packings settle a little looser).
    """
    g = scene.grains
    if scene.scene.kind == "incline":
        inc = scene.incline
        return max(1, int(round(inc.packing_fraction * inc.thickness_d * inc.length_d
                                / mean_disk_area(g))))
    if scene.scene.kind == "heap" or (scene.scene.kind == "avalanche"
                                      and scene.avalanche.build == "heap"):
        # a steady 2D heap below 30° (wider than any measured band)
        L = getattr(scene, scene.scene.kind).length_d
        return int(round(0.82 * 0.5 * L * L * math.tan(math.radians(30.0)) / mean_disk_area(g)))
    if scene.scene.kind == "avalanche":
        a = scene.avalanche
        return int(round(0.82 * 0.5 * a.length_d * a.depth_d / mean_disk_area(g)))
    return _drum_count(scene.drum.diameter_d, scene.drum.fill_fraction, g)


def _mean_r2(g):
    """Mean squared radius (d²) of diameters uniform in [size_min, size_max]."""
    if g.size_max > g.size_min:
        return (g.size_max**3 - g.size_min**3) / (3 * (g.size_max - g.size_min)) / 4
    return g.size_min**2 / 4


def _drum_count(diameter_d, fill_fraction, g):
    """Grains that fill a drum of ``diameter_d`` (d) to ``fill_fraction`` (:func:`estimate_grain_count`)."""
    R = diameter_d / 2
    return int(round(0.82 * fill_fraction * math.pi * R * R / (math.pi * _mean_r2(g))))


def drum_lattice(R, size_max):
    """Sites (d) of the lattice the drum's grains are poured from, inside a drum of radius ``R`` (d).

    A triangular lattice of spacing s = 1.05·size_max leaves a gap of at least
    0.05·size_max between any two grains; a site is kept when a grain on it,
    jittered by a quarter of the gap, stays a gap away from the wall.
    """
    s = 1.05 * size_max
    gap = s - size_max
    rows = np.arange(-R, R + s, s * math.sqrt(3) / 2)
    shift = np.where(np.arange(len(rows)) % 2 == 1, s / 2, 0.0)
    x = np.arange(-R, R + s, s)[None, :] + shift[:, None]
    y = np.broadcast_to(rows[:, None], x.shape)
    keep = np.hypot(x, y) < R - 0.5 * size_max - gap
    return np.column_stack([x[keep], y[keep]])


def _drum_holds(diameter_d, fill_fraction, g):
    """Whether the drum holds a grain and its pouring lattice has a site for every grain."""
    n = _drum_count(diameter_d, fill_fraction, g)
    return n >= 1 and len(drum_lattice(diameter_d / 2, g.size_max)) >= n


def _drum_surely_holds(fill_fraction, g):
    """A diameter (d) from which every larger drum holds its grains, or None when none does.

    The Voronoi cells (circumradius s/√3, area s²·√3/2) of the sites inside the
    keep radius r = R − 0.55·size_max cover the disk of radius r − s/√3, so there
    are at least π(r − s/√3)²/(s²·√3/2) sites; the grains are at most c·R² + 1/2.
    The difference is a convex quadratic in R once the lattice is the denser.
    """
    s = 1.05 * g.size_max
    offset = 0.55 * g.size_max + s / math.sqrt(3)
    a = math.pi / (s * s * math.sqrt(3) / 2)
    c = 0.82 * fill_fraction / _mean_r2(g)
    if a <= c:
        return None
    # a (R - offset)^2 - c R^2 - 1/2 = 0, larger root
    A, B, C = a - c, -2 * a * offset, a * offset * offset - 0.5
    R = (-B + math.sqrt(B * B - 4 * A * C)) / (2 * A)
    return 2 * max(R, math.sqrt(0.5 / c))  # and at least one grain: c·R² >= 1/2


def _min_drum_diameter(fill_fraction, g, step=0.01):
    """The smallest diameter (d, on a grid of ``step``) from which every larger drum holds its grains.

    None when no drum up to the largest allowed diameter does (too high a ``fill_fraction``).
    """
    top = _drum_surely_holds(fill_fraction, g)
    hi = Drum.__dataclass_fields__["diameter_d"].metadata["hi"]
    if top is None or top > hi:
        return None
    low = 4 * g.size_max
    D = max(low, math.ceil(top / step) * step)
    while D - step >= low and _drum_holds(D - step, fill_fraction, g):
        D -= step
    return round(D, 6)


def _max_fill_fraction(diameter_d, g):
    """The largest fill fraction (to 0.001) whose grains the drum's lattice holds, or None."""
    f = math.floor(1000 * Drum.__dataclass_fields__["fill_fraction"].metadata["hi"]) / 1000
    while f > 0 and not _drum_holds(diameter_d, f, g):
        f = round(f - 0.001, 3)
    return f if f > 0 else None


def check_drum_holds(scene, path):
    """Refuse a drum too small for its grains (the builder pours them from a lattice)."""
    d, g = scene.drum, scene.grains
    n = estimate_grain_count(scene)
    if d.diameter_d >= 4 * g.size_max and n >= 1:
        top = _drum_surely_holds(d.fill_fraction, g)
        if (top is not None and d.diameter_d >= top) or _drum_holds(d.diameter_d, d.fill_fraction, g):
            return
    what = (f"{path}: drum.diameter_d = {d.diameter_d:g} is too small to hold its grains "
            f"({n} of up to {g.size_max:g} d at drum.fill_fraction = {d.fill_fraction:g})")
    if n < 1:
        what = (f"{path}: the drum holds no grain (drum.diameter_d = {d.diameter_d:g}, "
                f"drum.fill_fraction = {d.fill_fraction:g}, grains of up to {g.size_max:g} d)")
    options = []
    d_min = _min_drum_diameter(d.fill_fraction, g)
    if d_min is not None:
        options.append(f"drum.diameter_d >= {d_min:g}")
    f_max = _max_fill_fraction(d.diameter_d, g) if d.diameter_d >= 4 * g.size_max else None
    if f_max is not None and n >= 1:
        options.append(f"drum.fill_fraction <= {f_max:g}")
    if n < 1:
        options.append("a larger drum.fill_fraction")
    raise SceneError(f"{what}; allowed: {' or '.join(options)}")


def load_scene(path) -> Scene:
    """Read and validate a scene file; raises :class:`SceneError` with one line."""
    path = Path(path)
    if not path.exists():
        raise SceneError(f"{path}: no such scene file")
    if path.is_dir():
        raise SceneError(f"{path}: is a directory, not a scene file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: cannot read the scene file ({exc})") from None
    return parse_scene(text, str(path))


def parse_scene(text, path="<scene>") -> Scene:
    """Validate scene text (TOML)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None
    tables = {}
    for table, value in data.items():
        if table not in _TABLE_TYPES:
            raise SceneError(f"{path}: unknown table [{table}]{_closest(table, _TABLE_TYPES)}; "
                             f"known tables: {', '.join(_TABLE_TYPES)}")
        tables[table] = _build(_TABLE_TYPES[table], value, path, table)
    if "scene" not in tables:
        raise SceneError(f"{path}: missing table [scene] (with kind = one of {', '.join(KINDS)})")
    if "kind" not in data["scene"]:
        raise SceneError(f"{path}: missing key scene.kind; allowed: one of {', '.join(KINDS)}")
    kind = tables["scene"].kind
    for table in tables:
        why = unused_table(table, kind)
        if why:
            raise SceneError(f"{path}: {why}; remove it"
                             + (f" (or set scene.kind = {table!r})" if table in KINDS else ""))
    scene = Scene(**tables, text=text, path=str(path))
    _check_scene(scene, path)
    return scene


def load_scene_from_trajectory(path) -> Scene:
    """The scene a trajectory was made with, from the text its ``/parameters`` keep.

    Together with the seed and the versions recorded beside it, this is all a run
    needs to be reproduced (bit for bit on one thread with the same versions).
    """
    from dem.h5md import TrajectoryReader

    with TrajectoryReader(path) as tr:
        params = tr.parameters
    text = params.get("scene_text")
    if not text:
        raise SceneError(f"{path}: the trajectory keeps no scene text in /parameters")
    scene = parse_scene(text, f"{path}:/parameters/scene_text")
    changes = json.loads(params.get("scene_changes") or "{}")
    return scene.replace(**changes) if changes else scene
