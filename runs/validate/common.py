"""What the validation compares: the scenes, models, sources, observables and the yardstick."""
from __future__ import annotations

SCENES = {"full": ("drum", "heap", "avalanche"),
          "quick": ("drum-small", "heap-small", "avalanche-small")}
MODELS = ("bcre", "bcre_saturated", "saint_venant", "bcre_modified")
SOURCES = ("drum", "heap", "joint")
#: |z| up to which a value is within the DEM's seed scatter (a 95 % band of one seed)
Z_WITHIN = 2.0
#: cells of the continuum heap (its steady layer is uniform: converged at far fewer)
HEAP_CELLS = 100
#: the heap's model run lasts this many fill times L/front speed (the steady layer)
HEAP_FILL_TIMES = 4.0

#: observable -> (scene kind, kind of verdict, unit, description)
OBSERVABLES = {
    "drum.R_perp_l1": ("drum", "profile", "1", "𝓡(X) along the chord, |X| <= 0.8 L"),
    "drum.R_perp_max_d": ("drum", "value", "d", "largest 𝓡 on the chord"),
    "drum.bend": ("drum", "value", "rad m-1", "dθ/dX of the interface"),
    "heap.R_perp_mean_d": ("heap", "value", "d", "mean 𝓡 on 0.2-0.8 L"),
    "heap.theta_deg": ("heap", "value", "deg", "interface slope on 0.2-0.8 L"),
    "avalanche.R_l1": ("avalanche", "profile", "1", "R(x, t) at the DEM's frames"),
    "avalanche.h_l1": ("avalanche", "profile", "1", "h(x, t) at the DEM's frames"),
    "avalanche.R_max_d": ("avalanche", "value", "d", "largest R"),
    "avalanche.front_speed": ("avalanche", "value", "sqrt(g d)", "speed of the uphill front"),
    "avalanche.final_slope_deg": ("avalanche", "value", "deg", "slope at the last frame"),
    "avalanche.outflow_d2": ("avalanche", "value", "d2", "∫(h + R)dx lost, first to last frame"),
}


class ValidationError(ValueError):
    """A bad argument of the validation (seeds, scenes, directory)."""


