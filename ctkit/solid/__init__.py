"""Solid models: watertight solids of B-spline patches fitted to bone surfaces, as STEP files.

The paper's fourth block turned the adjusted surface into a solid of freeform
patches (SolidWorks ScanTo3D) for CAD and FE work. Here:

- :func:`fit_nurbs` lays quads over a closed surface (Instant Meshes), makes
  each quad a bicubic B-spline patch fitted to the surface, and sews the
  patches into an OpenCascade ``TopoDS_Solid`` (one per part); touching parts
  that share sheets (:func:`ctkit.surface.label_surfaces`) are fitted as their
  union and cut by one B-spline face per sheet, so their solids share those
  faces (:mod:`ctkit.solid.interfaces`);
- :func:`write_step` / :func:`read_step` write and read STEP (AP214/AP242,
  mm, one named body per part);
- :func:`solid_report` checks validity and closedness and measures volume,
  area, deviation from the surface and the angle at patch seams.

Needs the optional extra ``[cad]`` (``pip install ctkit-fe[cad]``:
``cadquery-ocp-novtk``, OpenCascade's LGPL-2.1 kernel, and
``pyinstantmeshes``, BSD); without it these functions raise
:class:`ctkit.errors.MissingDependencyError` when called, and the import
itself works.
"""

from .model import FitCancelled, SolidModel, fit_nurbs
from .report import SolidReport, solid_report
from .step import read_step, write_step

__all__ = ["fit_nurbs", "SolidModel", "FitCancelled", "write_step", "read_step", "solid_report", "SolidReport"]
