"""Surface stage: marching cubes, smoothing, decimation, metrics and export.

This is the paper's surface-adjustment step (section 2.3, Eq. 2): a marching
cubes surface is smoothed, decimated and smoothed again, and every step's
geometric effect is measured in millimetres instead of judged by eye.

* :func:`marching_cubes` extracts one surface from a label image or from a CT
  volume at an iso-level in HU, in world mm (spacing, origin and direction
  honoured), closed at the volume border. :func:`marching_cubes_labels`
  extracts every label at once with the interfaces between neighbouring labels
  shared (same vertices on both sides); :func:`split_labels` cuts it into one
  closed surface per label. :func:`label_surfaces` makes the conformal
  multi-label surface for meshing several parts: thin background pockets
  between two labels closed (:func:`close_label_gaps`) so that touching labels
  share one interface sheet, smoothed, split, and checked that no two labels'
  surfaces cross (:func:`crossing_labels`).
* :func:`smooth_laplacian` is the paper's umbrella operator (Eq. 2);
  :func:`smooth_taubin` and :func:`smooth_windowed_sinc` do not shrink.
  :func:`laplacian_operator` builds the operator once so that a slider
  re-running the smoothing pays no set-up again.
* :func:`decimate` is fast-simplification's quadric edge collapse with its
  worst cases repaired: small components are kept, non-manifold edges and
  vertices and places farther than ``max_error_mm`` from the input are found
  after the collapse and re-decimated locally.
* :func:`adjust_surface` runs a recipe (smooth, decimate, smooth again by
  default; see :data:`PRESETS`) and records it.
* :func:`surface_report` measures a surface (area, volume, topology, triangle
  quality) and its distance to a reference surface or to the truth
  (:class:`Ellipsoid`, a phantom, or a label image).
* :func:`remove_small_components`, :func:`fill_holes` and
  :func:`make_normals_consistent` repair; :func:`write_surface` exports STL,
  OBJ, PLY or VTP atomically.

Every function returns a new :class:`pyvista.PolyData` of triangles in world
mm and never modifies its input. Each step appends a record (its parameters,
the triangle count and the area and enclosed volume before and after) to the
surface's history, which :func:`surface_history` returns.

The stage is a package, one concept a module: :mod:`~ctkit.surface.extraction`
(marching cubes), :mod:`~ctkit.surface.smoothing`,
:mod:`~ctkit.surface.decimation`, :mod:`~ctkit.surface.recipe`
(:func:`adjust_surface` and its presets), :mod:`~ctkit.surface.measure`
(:func:`surface_report`, :class:`Ellipsoid`),
:mod:`~ctkit.surface.intersections`, :mod:`~ctkit.surface.repair`,
:mod:`~ctkit.surface.output` (:func:`write_surface`),
:mod:`~ctkit.surface.history`, and :mod:`~ctkit.surface.triangles` (the
geometry and topology helpers they share). Import the public names from
``ctkit.surface``.
"""

from __future__ import annotations

from .extraction import marching_cubes, marching_cubes_labels, split_labels
from .labels import close_label_gaps, crossing_labels, label_surfaces
from .smoothing import LaplacianOperator, laplacian_operator, smooth_laplacian, smooth_taubin, smooth_windowed_sinc
from .decimation import decimate
from .recipe import adjust_surface, DEFAULT_RECIPE, PRESETS
from .measure import Ellipsoid, SurfaceReport, surface_report
from .repair import remove_small_components, fill_holes, make_normals_consistent
from .output import write_surface
from .history import surface_history

__all__ = [
    "marching_cubes",
    "marching_cubes_labels",
    "split_labels",
    "close_label_gaps",
    "crossing_labels",
    "label_surfaces",
    "LaplacianOperator",
    "laplacian_operator",
    "smooth_laplacian",
    "smooth_taubin",
    "smooth_windowed_sinc",
    "decimate",
    "adjust_surface",
    "DEFAULT_RECIPE",
    "PRESETS",
    "Ellipsoid",
    "SurfaceReport",
    "surface_report",
    "remove_small_components",
    "fill_holes",
    "make_normals_consistent",
    "write_surface",
    "surface_history",
]
