"""Segmentation stage: threshold, region competition snake, clean-up, editing, evaluation.

The paper's section 2.2 (ITK-SNAP's block) as functions a notebook calls cell
by cell:

* :func:`threshold_hu`, :func:`suggest_threshold`, :func:`hu_histogram` and
  :func:`intensity_region`, :func:`threshold_speed` (HU -> speed in [-1, 1]) and
  :func:`edge_speed` (ITK-SNAP's edge mode, in [0, 1]);
* :func:`grow_from_seeds`: every seeded bone a solid label, cut from its
  neighbours in the joint space (real CT's vertebrae, one click each);
* :func:`region_competition`, the snake of Eq. 1 from :class:`Sphere` seeds,
  with several competing labels and locked ones;
* clean-up in mm: :func:`keep_largest_component`,
  :func:`keep_components_touching`, :func:`remove_islands`,
  :func:`fill_holes`, :func:`close`, :func:`open`;
* manual edits (:func:`paint`, :func:`erase`, :func:`fill_polygon`,
  :func:`interpolate_slices`, :func:`relabel`, :func:`merge`) and the
  replayable :class:`EditLog`;
* Segment-editor tools (:func:`paint_in_range`, :func:`islands`,
  :func:`scissors`), recorded in the log like the edits;
* several structures: :class:`LabelMap`, :func:`label_stats`,
  :func:`split_label`;
* evaluation: :func:`dice`, :func:`surface_distance`,
  :func:`volume_difference`;
* the default recipe :func:`segment_bone` with :class:`BoneRecipe` (named variants: :data:`RECIPE_PRESETS`).
"""

from ._common import Sphere
from .cleanup import close, fill_holes, keep_components_touching, keep_largest_component, open, remove_islands
from .edit import MANUAL_EDITS, EditLog, erase, fill_polygon, interpolate_slices, merge, paint, relabel
from .grow import GrowReport, fill_slice_holes, grow_from_seeds, sheetness
from .evaluate import SurfaceDistance, dice, surface_distance, volume_difference
from .labels import DEFAULT_COLORS, LabelMap, LabelStats, label_stats, label_volumes, split_label
from .recipe import RECIPE_PRESETS, BoneRecipe, segment_bone
from .snake import CONVERGENCE_WINDOW, FAST_SPEED, SnakeReport, region_competition
from .threshold import TISSUE_PRESETS, edge_speed, hu_histogram, intensity_region, suggest_threshold, threshold_hu, threshold_speed
from .tools import ISLAND_MODES, SCISSORS_MODES, islands, paint_in_range, scissors

__all__ = [
    "Sphere",
    "TISSUE_PRESETS",
    "threshold_hu",
    "suggest_threshold",
    "hu_histogram",
    "intensity_region",
    "threshold_speed",
    "edge_speed",
    "region_competition",
    "grow_from_seeds",
    "GrowReport",
    "fill_slice_holes",
    "sheetness",
    "SnakeReport",
    "CONVERGENCE_WINDOW",
    "FAST_SPEED",
    "keep_largest_component",
    "keep_components_touching",
    "remove_islands",
    "fill_holes",
    "close",
    "open",
    "paint",
    "erase",
    "fill_polygon",
    "interpolate_slices",
    "relabel",
    "merge",
    "EditLog",
    "MANUAL_EDITS",
    "paint_in_range",
    "islands",
    "scissors",
    "ISLAND_MODES",
    "SCISSORS_MODES",
    "LabelMap",
    "LabelStats",
    "label_stats",
    "label_volumes",
    "split_label",
    "DEFAULT_COLORS",
    "dice",
    "surface_distance",
    "volume_difference",
    "SurfaceDistance",
    "BoneRecipe",
    "RECIPE_PRESETS",
    "segment_bone",
]
