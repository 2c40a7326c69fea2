"""The rotating drum: a rough wall of grains fixed to a kinematic body turning counter-clockwise.

The drum of inner diameter D (in d) is centred on the origin. Its wall is a
ring of wall grains fixed to one kinematic body, touching each other, with
their inner edge on the circle of radius D/2: grains cannot slip on it as they
would on a smooth polygon. It is filled to ``fill_fraction`` of its area by
pouring grains from a loose lattice and letting them settle with the drum at
rest, then spun up to ω = √(Fr·g/(D/2)) (the Froude number Fr = ω²·(D/2)/g)
and run through a warm-up before recording. Counter-clockwise rotation carries
the bed up on the +x side, so the free surface rises toward +x and grains flow
toward −x: the frame of docs/design.md, ``flow_direction = -1``.
"""
from __future__ import annotations

import math

import pymunk

from dem.engine import (BEAD_MASS_FACTOR, POUR_DAMPING, Phase, Setup, ShapeCoefficients, add_grains,
                        check_no_overlap, draw_radii, make_space)
# the engine-neutral part (dem.geometry), imported back so that ``from dem.drum import ...`` works
from dem.geometry import fill_positions, omega  # noqa: F401
from dem.scene import check_drum_holds, estimate_grain_count


class _Schedule:
    """What the drum's phases do: pour with the drum at rest, then turn it (picklable, for checkpoints)."""

    def __init__(self, space, drum, omega, damping, limit):
        self.space, self.drum, self.omega, self.damping, self.limit = (
            space, drum, omega, damping, limit)

    def pour(self):
        # Grains fall from a loose lattice; in a large drum they would hit the bed
        # at several √(g·d) and overlap on impact. Pouring through a viscous medium
        # (half the velocity lost per τ: terminal speed g/ln 2 ≈ 1.4 √(g·d)) keeps
        # the packing gentle; the scene's damping returns with the rotation.
        self.space.damping = min(self.damping, POUR_DAMPING)

    def spin_up(self):
        self.space.damping = self.damping
        self.drum.angular_velocity = self.omega

    def inside(self, p):
        """Which grains are still within the drum's wall (the watchdog's test)."""
        return p[:, 0] ** 2 + p[:, 1] ** 2 < self.limit * self.limit


def build(scene, rng) -> Setup:
    """Build the drum scene (grain units); the schedule is settle, spin-up and warm-up, record."""
    g, dr, w = scene.grains, scene.drum, scene.walls
    R = dr.diameter_d / 2
    coeffs = ShapeCoefficients.from_scene(g, w)
    space = make_space(scene.engine)

    drum = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    space.add(drum)
    rw = w.wall_grain_d / 2
    n_wall = int(math.floor(2 * math.pi * (R + rw) / (2 * rw)))
    for k in range(n_wall):
        a = 2 * math.pi * k / n_wall
        c = pymunk.Circle(drum, rw, ((R + rw) * math.cos(a), (R + rw) * math.sin(a)))
        c.friction = coeffs.wall_friction
        c.elasticity = coeffs.wall_elasticity
        space.add(c)

    check_drum_holds(scene, scene.path)  # done when the scene is read; a Scene made in code too
    n = estimate_grain_count(scene)
    pos = fill_positions(rng, R, n, g.size_max)
    radius = draw_radii(rng, n, g.size_min, g.size_max)
    check_no_overlap(pos, radius)
    bodies = add_grains(space, pos, radius, coeffs)
    mass = BEAD_MASS_FACTOR * radius**3

    schedule = _Schedule(space, drum, omega(scene), scene.engine.damping, R + 2 * rw)
    r_run = scene.run
    phases = [Phase("settle", r_run.settle_time, start=schedule.pour),
              Phase("warm-up", r_run.warmup_time, start=schedule.spin_up),
              Phase("record", r_run.record_time, record=True)]
    if r_run.warmup_time == 0:
        phases[2].start = schedule.spin_up

    d, tau = g.diameter, scene.tau
    geometry = dict(kind="drum", g=r_run.g, d=d, density=g.density, flow_direction=-1,
                    center_x=0.0, center_y=0.0, radius=R * d, omega=schedule.omega / tau,
                    froude=dr.froude, fill_fraction=dr.fill_fraction,
                    wall_grain_diameter=w.wall_grain_d * d, n_wall_grains=n_wall)
    return Setup(space=space, bodies=bodies, radius=radius, mass=mass, phases=phases,
                 inside=schedule.inside,
                 max_speed=scene.watchdog.speed_factor * math.sqrt(2 * 2 * R), geometry=geometry)
