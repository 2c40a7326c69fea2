"""Engine-neutral grains: the bead constants, radii draws, overlap checks, slot counts.

What every DEM engine shares about the grains themselves (grain units: lengths in
d, times in τ = √(d/g), masses in ρ·d³): the bead's mass and moment factors, the
pour's damping, the draw of the radii, the check that the grains created do not
overlap, the kinetic energy, and the counts and capacity of a run's grain slots
(:class:`SlotCapacity`). Pure numpy (scipy for the overlap check); it imports no
Pymunk, so the LAMMPS engine (:mod:`dem.lammps_engine`) can use it without it.
:mod:`dem.engine` imports these names back: ``from dem.engine import draw_radii``
still works.
"""
from __future__ import annotations

import math

import numpy as np

from dem.errors import WatchdogError

BEAD_MASS_FACTOR = 4.0 / 3.0 * math.pi  # m = ρ·(4/3)π r³: beads between two plates
BEAD_MOMENT_FACTOR = 0.4                # I = (2/5)·m·r²: a solid sphere
#: fraction of velocity kept per τ while a scene is poured and settles: half lost
#: per τ, a terminal speed of g/ln 2 ≈ 1.4 √(g·d), so poured grains do not overlap
#: on impact; the scene's own damping returns when the measured phases start
POUR_DAMPING = 0.5


def draw_radii(rng, n, size_min, size_max):
    """Radii (d) uniform in diameter on [size_min, size_max]·d."""
    return 0.5 * rng.uniform(size_min, size_max, size=n)


def check_no_overlap(positions, radii, tol=1e-9):
    """Raise if two disks overlap (a KD-tree query, linear in N)."""
    from scipy.spatial import cKDTree

    if len(positions) < 2:
        return
    tree = cKDTree(positions)
    pairs = tree.query_pairs(2 * float(np.max(radii)), output_type="ndarray")
    if len(pairs):
        dist = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
        gap = dist - radii[pairs[:, 0]] - radii[pairs[:, 1]]
        if gap.min() < -tol:
            raise AssertionError(f"grains created with an overlap of {-gap.min():.3g} d")


def kinetic_energy(vel, ang, mass, radius):
    """Translational + rotational kinetic energy of the grains (grain units), NaN slots skipped."""
    inertia = BEAD_MOMENT_FACTOR * mass * radius**2
    return float(0.5 * np.nansum(mass * np.nansum(vel * vel, axis=1))
                 + 0.5 * np.nansum(inertia * ang * ang))


class SlotCapacity:
    """The counts and the trajectory's fixed capacity of a run's grain slots: the part that
    the Pymunk slots (:class:`dem.engine.GrainSlots`) and the LAMMPS heap's
    (:class:`dem.lammps_heap.Slots`) share, and :class:`dem.heap.SteadyDetector` reads.

    A subclass gives ``n_slots``, ``ids`` (−1: an empty slot), ``radius``, the counts
    ``inserted`` and ``removed``, and ``capacity`` (None until :meth:`_lock_capacity`).
    """

    @property
    def present(self):
        return self.ids >= 0

    @property
    def n_present(self):
        return self.inserted - self.removed

    def _check_capacity(self, need):
        if self.capacity is not None and need > self.capacity:
            raise WatchdogError(
                f"{need} grain slots needed, more than the trajectory's capacity of "
                f"{self.capacity}, fixed when recording started: the pile was not steady "
                "then; lengthen the build (heap.max_build_time, heap.steady_window) or "
                "tighten heap.steady_tolerance")

    def _lock_capacity(self, extra, draw):
        """Fix the capacity at the present slots plus ``extra``; the radii of the ``extra``
        slots still empty are drawn now with ``draw(n)`` (zeros without one), so that the
        trajectory's per-slot radius is known for every slot; the grains inserted later take
        them in order (:meth:`next_radius`)."""
        self.capacity = self.n_slots + int(extra)
        self.future_radii = (np.asarray(draw(int(extra)), dtype=float) if draw and extra
                             else np.zeros(int(extra)))
        return self.capacity

    @property
    def all_radii(self):
        """Radius of every slot up to the capacity (the future ones included), d."""
        if self.capacity is None:
            return self.radius
        return np.concatenate([self.radius, self.future_radii[: self.capacity - self.n_slots]])

    def next_radius(self):
        """Radius of the next slot: drawn in advance once the capacity is locked, else None."""
        if self.capacity is None:
            return None
        k = self.n_slots - (self.capacity - len(self.future_radii))
        if k >= len(self.future_radii):
            return float(self.future_radii[-1]) if len(self.future_radii) else None
        return float(self.future_radii[k])
