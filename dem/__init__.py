"""The DEM stage: grains, scenes (drum, heap, avalanche), the Pymunk engine loop, H5MD I/O.

``import dem.h5md`` does not import Pymunk, so readers of trajectories (the
coarse-graining stage) do not need it; :func:`simulate`, :func:`resume` and :func:`load_scene`
are imported on first use.
"""

__all__ = ["simulate", "resume", "load_scene", "Scene"]


def __getattr__(name):
    if name in ("simulate", "resume"):
        from dem import loop
        return getattr(loop, name)
    if name in ("load_scene", "Scene"):
        from dem import scene
        return getattr(scene, name)
    raise AttributeError(f"module 'dem' has no attribute {name!r}")
