"""Errors of the DEM stage.

:class:`SceneError` is a bad scene file (one line naming the file, the key and
what is allowed); :class:`TrajectoryError` a bad or unreadable trajectory file;
:class:`WatchdogError` a run stopped by a watchdog (blow-up, overlap, escape),
with the likely cause and the knob to change; :class:`CheckpointError` a
checkpoint that cannot be resumed (missing, damaged, from other versions). The command line prints any of
them as one line and exits with status 2.
"""


class DEMError(ValueError):
    """Base of the DEM stage's user-facing errors."""


class SceneError(DEMError):
    """A scene file that cannot be used as it is."""


class TrajectoryError(DEMError):
    """A trajectory file that is missing, not H5MD, or not in the suite's layout."""


class WatchdogError(DEMError):
    """A simulation stopped because it blew up or left its container."""


class CheckpointError(DEMError):
    """A checkpoint that is missing, damaged, or was written by other versions."""
