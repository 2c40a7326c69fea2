"""The DEM stage: grains, scenes (drum, heap, avalanche), the Pymunk engine loop, H5MD I/O.

``import dem.h5md`` does not import Pymunk, so readers of trajectories (the
coarse-graining stage) do not need it; :func:`load_scene` and the other names of ``__all__`` are imported on first use.
:func:`simulate` and :func:`resume` are the engine switch: a scene (or a checkpoint)
of ``engine.name = "lammps"`` goes to :mod:`dem.lammps_engine` without importing the
Pymunk loop (:mod:`dem.loop`) nor its scenes, any other to :func:`dem.loop.simulate`
and :func:`dem.loop.resume`.
"""

#: the public names and the module of each, imported when first used (PEP 562): ``import
#: dem`` loads no engine, so the command line's start-up and the readers of trajectories do
#: not pay for Pymunk
_LAZY = {
    **dict.fromkeys(("atomic_file", "check_replaceable", "replace", "write_atomic",
                     "write_json_atomic", "dumps_json", "json_ready"), "atomic"),
    **dict.fromkeys(("block_stats", "count_rate", "free_surface_angle", "pile_surface_angle"),
                    "diagnostics"),
    "CONTACTS_REVISION": "engine",
    **dict.fromkeys(("DEMError", "SceneError", "TrajectoryError", "WatchdogError",
                     "CheckpointError"), "errors"),
    "omega": "geometry",
    "TrajectoryReader": "h5md",
    "import_dump": "lammps_dump",
    **dict.fromkeys(("grain_overlaps", "mpi_world", "require_lammps", "time_step"),
                    "lammps_engine"),
    "RunState": "loop",
    **dict.fromkeys(("SimulationResult", "versions"), "result"),
    **dict.fromkeys(("KINDS", "Scene", "TABLES", "estimate_grain_count", "load_scene",
                     "load_scene_from_trajectory", "parse_scene", "unused_table"), "scene"),
    "surface_depth": "skips",
}
#: the submodules that are part of the public face: the checkpoint format, the scene
#: files, the second engine (its availability and MPI world)
PUBLIC_SUBMODULES = ("checkpoint", "lammps_engine", "scene")

#: the public face: what the other parts of the suite (runs/) may use of this stage
__all__ = ["simulate", "resume", *_LAZY, *PUBLIC_SUBMODULES]


def simulate(scene, out, *, force=False, progress=None, resume=False,
             piles=None) -> "SimulationResult":
    """Run a scene and write ``out/trajectory.h5`` and ``out/summary.json``.

    The arguments are :func:`dem.loop.simulate`'s (``piles`` is the Pymunk engine's
    only); a scene of ``engine.name = "lammps"`` runs in :mod:`dem.lammps_engine`
    (:func:`dem.lammps_engine.simulate`), any other in the Pymunk loop.
    """
    from dem.scene import Scene, load_scene

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    if scene.engine.name == "lammps":       # the second engine: no Pymunk loop imported
        from dem import lammps_engine
        from dem.result import SimulationResult, versions

        return lammps_engine.simulate(scene, out, force=force, progress=progress, resume=resume,
                                      versions=versions(), result=SimulationResult)
    from dem import loop

    return loop.simulate(scene, out, force=force, progress=progress, resume=resume, piles=piles)


def resume(out, *, progress=None) -> "SimulationResult":
    """Continue the run killed or interrupted in ``out`` from its last checkpoint.

    :func:`dem.loop.resume`'s; the checkpoint's header names the engine
    (``engine = "lammps"``: :func:`dem.lammps_engine.resume`, without the Pymunk loop).
    """
    from pathlib import Path

    from dem import checkpoint
    from dem.errors import CheckpointError

    ck_path = Path(out) / checkpoint.FILENAME
    try:
        engine = checkpoint.read_header(ck_path).get("engine")
    except CheckpointError:
        engine = None               # none there, or not one: the loop says which, in one line
    if engine == "lammps":          # a run of the second engine (dem.lammps_engine)
        from dem import lammps_engine
        from dem.result import SimulationResult, versions

        head, payload = checkpoint.load(ck_path, versions())
        return lammps_engine.resume(Path(out), payload, versions=versions(),
                                    result=SimulationResult, progress=progress)
    from dem import loop

    return loop.resume(out, progress=progress)


def __getattr__(name):
    import importlib

    module = _LAZY.get(name)
    if module is None:
        if name in PUBLIC_SUBMODULES:
            return importlib.import_module(f"dem.{name}")
        raise AttributeError(f"module 'dem' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"dem.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(PUBLIC_SUBMODULES))
