"""The base the stage widgets stand on; no stage widget imports another one.

========== ==========================================================================
module     what it holds
========== ==========================================================================
canvas     the slice viewer's browser canvas (an anywidget drawn by ``slices.js``),
           the wheel's slice step and the :class:`SliceParams` mixin (plane, index,
           window, opacity)
checks     validation of widget parameters (``ParameterError`` naming the parameter)
controls   :class:`QuietControls`, :func:`close_all`, :func:`widen_to`
cuts       cut views of volume meshes: :class:`Cutter`, :class:`CutControls`, the camera
deps       the optional UI dependencies (``MissingDependencyError`` with the remedy)
jobs       :class:`JobWidget`: long runs in a thread, progress, cancel, errors shown
hu         :class:`HURange`: an HU range slider with typed bounds and a fine mode
params     :class:`PipelineParams`: a stage widget's parameters as a TOML file ``ctkit run`` accepts
pictures   PNG pictures and MIME bundles of widgets (exported notebooks, tests)
scene      :class:`Scene`: the rotatable 3-D view (vtk.js, static PNG, live trame)
slicepng   the slice viewer's static PNG (its views and overlays drawn with PIL)
slices     :class:`SliceViewer`, the slice view of every 2-D widget (one or three linked
           views, zoom, pan, window/level, letters; ``SliceCanvas`` is its old name)
viewgeom   the viewer's geometry without UI: orientation letters, zoom, pan, window
========== ==========================================================================

The plane geometry and windowing of slices live in :mod:`ctkit.render`.
"""
