"""The composition of the suite: the ``avalanche`` command, pipelines, benchmarks.

The bundled scene files live in ``runs/scenes/``; :func:`scene_path` resolves a
bundled scene by name.
"""
from pathlib import Path


def __getattr__(name):
    # __version__ on first use: importlib.metadata takes a noticeable part of the start-up,
    # before the command line can answer a Ctrl-C in one line (runs.cli)
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("granular-surface-flows")
        except PackageNotFoundError:  # running from a source tree that is not installed
            value = "0.0.0+unknown"
        globals()["__version__"] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

SCENES = Path(__file__).resolve().parent / "scenes"


def scene_path(name_or_path):
    """Return the path of a scene: an existing file, or a bundled scene name.

    A directory of the same name (a run's output, ``avalanche run drum-small -o
    drum-small``) does not hide the bundled scene.
    """
    p = Path(name_or_path)
    bundled = SCENES / f"{name_or_path}.toml"
    if p.is_file() or p.suffix == ".toml" or (p.exists() and not bundled.is_file()):
        return p
    return bundled


def copy_products(out, target, patterns):
    """Copy the files of ``out`` matching ``patterns`` (glob, relative) into ``target``."""
    import shutil

    target = Path(target)
    for pattern in patterns:
        for src in sorted(Path(out).glob(pattern)):
            dst = target / src.relative_to(out)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
