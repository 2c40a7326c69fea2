"""The grid, the boundary conditions and the state container of the solver.

A uniform 1D grid of ``n`` cells on [x0, x0 + length] (m); cell averages of the
static height ``h`` and the vertical rolling thickness ``R`` (m), shape (n,).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from continuum.errors import ContinuumError

# the boundary codes of the kernels (continuum.kernels), defined here so that a grid and
# its boundaries are made without loading numba
OPEN = 0
WALL = 1
INFLOW = 2
PERIODIC = 3

LEFT_KINDS = {"open": OPEN, "wall": WALL, "periodic": PERIODIC}
RIGHT_KINDS = {"wall": WALL, "inflow": INFLOW, "periodic": PERIODIC}


@dataclass(frozen=True)
class Grid:
    """Uniform grid: ``n`` cells of width ``dx = length/n`` (m) from ``x0`` (m)."""

    x0: float
    length: float
    n: int

    def __post_init__(self):
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 4:
            raise ContinuumError(f"the grid needs an integer number of cells >= 4, got {self.n!r}")
        if not (math.isfinite(self.length) and self.length > 0):
            raise ContinuumError(f"the grid length must be positive, got {self.length!r}")

    @property
    def dx(self) -> float:
        return self.length / self.n

    @property
    def x(self) -> np.ndarray:
        """Cell centres (m), shape (n,)."""
        return self.x0 + (np.arange(self.n) + 0.5) * self.dx


@dataclass(frozen=True)
class Boundary:
    """Boundary conditions.

    left: ``"open"`` (open foot, h fixed to ``left_value`` m at the face), ``"wall"``
    (no flux, rolling grains stop at it) or ``"periodic"``; right: ``"wall"``,
    ``"inflow"`` (bulk flux ``right_value`` = Q > 0, m²/s, fed downhill) or
    ``"periodic"``. With periodic ends, h(x + L) = h(x) + ``h_period`` (m).
    """

    left: str = "open"
    right: str = "wall"
    left_value: float = 0.0
    right_value: float = 0.0
    h_period: float = 0.0

    def __post_init__(self):
        if self.left not in LEFT_KINDS:
            raise ContinuumError(f"unknown left boundary {self.left!r}; choose one of {', '.join(LEFT_KINDS)}")
        if self.right not in RIGHT_KINDS:
            raise ContinuumError(f"unknown right boundary {self.right!r}; choose one of {', '.join(RIGHT_KINDS)}")
        if (self.left == "periodic") != (self.right == "periodic"):
            raise ContinuumError("periodic boundaries must be periodic on both ends")
        if self.right == "inflow" and not (math.isfinite(self.right_value) and self.right_value >= 0):
            raise ContinuumError(f"the inflow flux Q must be >= 0 m^2/s, got {self.right_value!r}")

    def codes(self):
        """(bcl, bcl_val, bcr, bcr_val, h_period) for the kernels."""
        return (LEFT_KINDS[self.left], float(self.left_value), RIGHT_KINDS[self.right],
                float(self.right_value), float(self.h_period))


@dataclass
class State:
    """Time ``t`` (s) and the cell averages ``h``, ``R`` (m, shape (n,)) on ``grid``."""

    grid: Grid
    h: np.ndarray
    R: np.ndarray
    t: float = 0.0
    steps: int = 0
    #: time integrals (m²) of the flux through the foot and the top faces (q < 0 downhill)
    flux_foot: float = 0.0
    flux_top: float = 0.0
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.h = np.array(self.h, dtype=float)
        self.R = np.array(self.R, dtype=float)
        n = self.grid.n
        if self.h.shape != (n,) or self.R.shape != (n,):
            raise ContinuumError(f"h and R must have shape ({n},), got {self.h.shape} and {self.R.shape}")
        if not (np.all(np.isfinite(self.h)) and np.all(np.isfinite(self.R))):
            raise ContinuumError("h and R must be finite")
        if np.any(self.R < 0):
            raise ContinuumError("the rolling thickness R must be >= 0")

    @property
    def mass(self) -> float:
        """Σ(h + R)·dx (m²), the conserved quantity."""
        return float(np.sum(self.h + self.R) * self.grid.dx)

    def copy(self) -> "State":
        return State(self.grid, self.h.copy(), self.R.copy(), self.t, self.steps,
                     self.flux_foot, self.flux_top, dict(self.meta))
