"""DEM against continuum, the same case on both sides: error figures, a PNG and a table.

Each comparison reads the coarse-grained fields (``fields.h5``), the calibration
used by the continuum stage and the continuum solution (``solution.h5``), and
writes ``comparison.json`` (figures with units, the compared region and times),
``comparison.png`` and ``table.txt`` into the report directory.

The package's modules import one way: :mod:`runs.compare.common` (the error
figures, the calibration's values, the terminal table, the figure helpers, the
steady-state record of a solution) is imported by one module per scene kind,
:mod:`runs.compare.drum`, :mod:`runs.compare.heap` and
:mod:`runs.compare.avalanche` (which also holds the avalanche's continuum stage,
started from the DEM's own pile); this module only gathers their public names.
"""
from __future__ import annotations

from runs.compare import avalanche
from runs.compare.avalanche import (avalanche_table, continuum_stage, dem_fields, dem_pile,
                                    effective_length, front_positions, front_speed,
                                    initial_angle, rmax_straight_slope, running_median,
                                    solve_from_pile, space_time_errors, tilt_index)
from runs.compare.avalanche import compare as compare_avalanche
from runs.compare.common import NotSteadyError, model_steady_state, text_table
from runs.compare.drum import DRUM_REGION, compare_drum, drum_table
from runs.compare.heap import HEAP_REGION, compare_heap, heap_table

__all__ = ["DRUM_REGION", "HEAP_REGION", "NotSteadyError", "avalanche",
           "avalanche_table", "compare_avalanche", "compare_drum", "compare_heap",
           "continuum_stage", "dem_fields", "dem_pile", "drum_table", "effective_length",
           "front_positions", "front_speed", "heap_table", "initial_angle", "model_steady_state",
           "rmax_straight_slope", "running_median", "solve_from_pile", "space_time_errors",
           "text_table", "tilt_index"]
