"""From the trajectory's coordinates to the fixed frame of docs/design.md.

The fixed frame has x horizontal, z upward, gravity along −z and the surface
flowing toward −x (uphill is +x). A trajectory whose gravity is turned by
``gravity_angle`` a (gravity = g·(sin a, −cos a)) is rotated by −a; one whose
surface flows toward +x (``flow_direction = +1``) is mirrored x → −x (which
also reverses the sense of rotation of a drum, ω → −ω).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from coarse_grain.errors import CoarseGrainError


@dataclasses.dataclass(frozen=True)
class FixedFrame:
    """The map from trajectory coordinates to the fixed frame, and the static phase.

    Attributes
    ----------
    angle : float
        Gravity angle a (rad) of the trajectory, undone by a rotation of −a.
    mirror : bool
        Whether x is mirrored (the scene flows toward +x).
    omega : float
        Rotation rate of the static phase in the fixed frame (rad/s, CCW > 0).
    center : tuple of float
        Centre of that rotation in the fixed frame (m).
    """

    angle: float = 0.0
    mirror: bool = False
    omega: float = 0.0
    center: tuple = (0.0, 0.0)

    @classmethod
    def from_geometry(cls, geometry):
        """Build the map from a trajectory's ``/parameters/geometry`` dict (SI)."""
        angle = float(geometry.get("gravity_angle", 0.0) or 0.0)
        fd = geometry.get("flow_direction", -1)
        try:
            fd = int(fd)
        except (TypeError, ValueError):
            raise CoarseGrainError(f"geometry flow_direction must be -1 or +1, got {fd!r}") from None
        if fd not in (-1, 1):
            raise CoarseGrainError(f"geometry flow_direction must be -1 or +1, got {fd}")
        mirror = fd == 1
        omega, center = 0.0, (0.0, 0.0)
        if geometry.get("kind") == "drum" or "omega" in geometry:
            omega = float(geometry.get("omega", 0.0))
            c = np.array([float(geometry.get("center_x", 0.0)), float(geometry.get("center_y", 0.0))])
            frame = cls(angle=angle, mirror=mirror)
            center = tuple(frame.positions(c[None, :])[0])
            omega = -omega if mirror else omega
        return cls(angle=angle, mirror=mirror, omega=omega, center=center)

    def _rotate(self, v):
        if self.angle == 0.0:
            out = np.array(v, dtype=np.float64, copy=True)
        else:
            c, s = math.cos(-self.angle), math.sin(-self.angle)
            v = np.asarray(v, dtype=np.float64)
            out = np.empty_like(v)
            out[:, 0] = c * v[:, 0] - s * v[:, 1]
            out[:, 1] = s * v[:, 0] + c * v[:, 1]
        if self.mirror:
            out[:, 0] *= -1.0
        return out

    def positions(self, r):
        """Positions (n, 2) in the fixed frame (a new array)."""
        return self._rotate(np.asarray(r, dtype=np.float64).reshape(-1, 2))

    def vectors(self, v):
        """Velocities or forces (n, 2) in the fixed frame (a new array)."""
        return self._rotate(np.asarray(v, dtype=np.float64).reshape(-1, 2))

    def static_velocity(self, r_fixed):
        """Velocity of the static phase at fixed-frame positions: ω ẑ × (r − c)."""
        r = np.asarray(r_fixed, dtype=np.float64).reshape(-1, 2)
        out = np.zeros_like(r)
        if self.omega != 0.0:
            out[:, 0] = -self.omega * (r[:, 1] - self.center[1])
            out[:, 1] = self.omega * (r[:, 0] - self.center[0])
        return out
