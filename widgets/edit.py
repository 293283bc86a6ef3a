"""EditWidget: paint and erase labels on a slice with the mouse, undo/redo, every edit in an EditLog.

The slice is drawn in the browser by :class:`~widgets._base.slices.SliceViewer`
(an anywidget canvas): its mouse events (press, drag, release, scroll) travel
from the browser to the kernel over the widget's comm, so no browser extension
is needed beyond anywidget's, which the ``widgets`` extra installs.
"""

from __future__ import annotations

import html
import json
import math
import threading
import time

import numpy as np
import SimpleITK as sitk

from ctkit.convert import array_to_image, geometry, image_to_array, index_to_world, same_grid, world_to_index
from ctkit.errors import CTKitError, ParameterError
from ctkit.render import (  # noqa: F401 - the plane geometry is also imported from here
    LABEL_COLOURS,
    PLANES,
    index_to_plane,
    plane_of,
    plane_spacing,
    plane_to_index,
    plane_voxel,
    slice_rgb,
    window_to_uint8,
)
from ctkit.segment import EditLog

from ._base.canvas import SliceCanvas, SliceParams, step_slice  # noqa: F401 - SliceCanvas was defined here first
from ._base.slices import SliceViewer
from ._base.checks import check_positive, check_window
from ._base.controls import QuietControls, close_all, flow, widen_to
from ._base.deps import require_ipywidgets
from ._base.pictures import mime_bundle, text_png, tiles_png
from .edit_tools import EditTools

__all__ = ["EditWidget", "SliceCanvas", "slice_rgb", "plane_to_index", "index_to_plane"]

MODES = ("paint", "erase")
BRUSHES = ("disc", "ball")


# --------------------------------------------------------------------------- edit widget

def _count_labels(image: sitk.Image) -> dict[int, int]:
    """Voxels per label value of a label image (in blocks: no int64 copy of the whole volume)."""
    view = sitk.GetArrayViewFromImage(image).reshape(-1)
    n = int(view.max()) + 1 if view.size else 1
    counts = np.zeros(n, np.int64)
    block = 1 << 22
    for a in range(0, view.size, block):
        counts += np.bincount(view[a:a + block], minlength=n)
    del view
    return {int(v): int(c) for v, c in enumerate(counts) if v > 0 and c > 0}


class EditWidget(EditTools, SliceParams, QuietControls):
    """Paint and erase a label map on a slice with a brush; scissors, islands; undo, redo, interpolate.

    Every change runs through an :class:`ctkit.segment.EditLog` (exposed as
    :attr:`log`): a mouse stroke is a series of ``paint``/``erase`` steps
    (one per brush dab), the interpolate button one ``interpolate_slices``
    step. Undo takes the last change's steps out of the log and its voxels
    back, so that replaying the log always gives :attr:`result`.

    Parameters
    ----------
    volume : SimpleITK.Image
        CT in HU.
    labels : SimpleITK.Image, ctkit.segment.EditLog or None
        Labels to start from (uint8/uint16, the volume's grid), or an edit log
        on ``volume`` to continue (its steps are copied; the log passed in is
        not changed), or None for an empty uint8 label map.
    label : int
        Label value the brush paints (1..255 for uint8 labels).
    radius_mm : float
        Brush radius in mm.
    mode : {"paint", "erase"}
        What the brush does; erasing clears any label.
    brush : {"disc", "ball"}
        ``"disc"``: a disc in the slice shown; ``"ball"``: a ball reaching
        into the neighbouring slices.
    plane : {"axial", "coronal", "sagittal"}
        Slice orientation.
    index : int, optional
        Slice shown (default the middle one).
    window : str or (level, width)
        Grey window: a preset of :data:`ctkit.render.WINDOWS` or HU values.
    opacity : float
        Opacity of the label colours, 0..1.
    canvas_px : int
        Size of the slice figure in pixels.
    max_undo : int
        Changes kept for undo.
    view_px : int
        Size of the 3-D view of the label in pixels.
    tool, hu_range, cut, outside, slab, island_click, min_voxels
        The Segment-Editor tools (:mod:`widgets.edit_tools`): what the left
        button does (``"brush"``, ``"scissors"``: drag an outline and release
        to cut through the slices, ``"islands"``: a click keeps or removes the
        piece under it); the brush's editable range ``hu_range=(lower,
        upper)`` HU (None: every HU); the scissors' ``cut`` (``"erase"`` /
        ``"fill"``), ``outside`` and ``slab`` (slices each side of the one
        shown; None, the "all slices" box: through every slice, as the older
        0); ``island_click`` (``"keep"`` / ``"remove"``) and the "remove
        small" button's ``min_voxels``.

    Attributes
    ----------
    log : ctkit.segment.EditLog
        The edits so far, replayable.
    widget : ipywidgets.VBox
        The controls and the slice.
    last_update : dict
        Timings (s) of the latest brush dab: ``dab_s`` (the library call),
        ``view_s`` (the slice redrawn) and ``total_s``.

    Notes
    -----
    The widget does not display itself: put it last in a cell. Mouse: press
    and drag to paint (or erase) with the brush; the wheel moves through the
    slices. Exported notebooks show a static PNG of the slice. Drawing uses
    matplotlib (no OpenGL), so the widget works from any comm thread.

    When ``labels`` is a plain label image, the log records the edits made
    here only: ``EditLog`` replays start from an empty label map, so use
    :meth:`replay` (which starts from ``labels``) to check a replay, or pass
    the log the labels came from.

    Examples
    --------
    >>> import SimpleITK as sitk
    >>> from ctkit import data
    >>> from widgets.edit import EditWidget
    >>> ph = data.sphere(size=(32, 32, 16))
    >>> w = EditWidget(ph.image, label=2, radius_mm=3.0)
    >>> w.paint((16.0, 16.0, 8.0))
    >>> int((sitk.GetArrayViewFromImage(w.result) == 2).sum()) > 0, w.log.n_edits
    (True, 1)
    >>> w.undo(), w.log.n_edits
    (True, 0)
    >>> w.close()
    """

    def __init__(self, volume: sitk.Image, labels=None, *, label: int = 1, radius_mm: float = 2.0,
                 mode: str = "paint", brush: str = "disc", plane: str = "axial", index: int | None = None,
                 window="bone", opacity: float = 0.45, canvas_px: int = 480, max_undo: int = 50,
                 view_px: int = 200, **tool_params):
        ipw = require_ipywidgets()
        self._geom = geometry(volume)
        if volume.GetNumberOfComponentsPerPixel() != 1:
            raise ParameterError(f"volume must hold one HU value per voxel, got {volume.GetPixelIDTypeAsString()}")
        if isinstance(max_undo, bool) or not isinstance(max_undo, (int, np.integer)) or max_undo < 0:
            raise ParameterError(f"max_undo must be a whole number >= 0, got {max_undo!r}")
        self.volume = volume
        self._arr = image_to_array(volume)
        self._start_log = None
        if isinstance(labels, EditLog):
            if not same_grid(labels.volume, volume):
                raise ParameterError("the edit log was recorded on another grid than volume; pass its own volume")
            log = EditLog(volume, names=labels.names)
            log.steps = json.loads(json.dumps(labels.steps))
            log.speed = labels.speed
            start = labels.labels
            self._start_log = True
        else:
            log = EditLog(volume)
            start = labels
            self._start_log = labels is None
        if start is None:
            start = array_to_image(np.zeros(self._geom.shape_zyx, np.uint8), reference=volume)
        else:
            if not isinstance(start, sitk.Image) or start.GetPixelID() not in (sitk.sitkUInt8, sitk.sitkUInt16):
                raise ParameterError("labels must be a uint8/uint16 SimpleITK label image, an EditLog or None")
            if not same_grid(start, volume):
                raise ParameterError(
                    f"the label map's grid (size {start.GetSize()}, spacing {start.GetSpacing()}) differs from the "
                    f"volume's (size {volume.GetSize()}, spacing {volume.GetSpacing()}); resample it first")
        log.labels = start
        self.log = log
        self._start = start
        self._max_value = 255 if start.GetPixelID() == sitk.sitkUInt8 else 65535
        log.max_undo = int(max_undo)
        self._lock = threading.RLock()
        self._tls = threading.local()
        self._observers: list = []
        self._stroke = None  # (labels before, last point mm, tool) while a stroke is on
        self._grey_cache: dict = {}
        self._counts = None
        self.last_update: dict = {}
        self._ready = False

        # controls
        self._w_mode = ipw.ToggleButtons(options=MODES, value="paint", description="brush")
        self._w_mode.add_class("ctkit-edit-mode")
        self._w_brush = ipw.ToggleButtons(options=BRUSHES, value="disc", description="shape",
                                          tooltips=["a disc in this slice", "a ball through the slices"])
        self._w_brush.add_class("ctkit-edit-brush")
        self._w_label = ipw.BoundedIntText(value=1, min=1, max=self._max_value, description="label")
        self._w_label.add_class("ctkit-edit-label")
        self._w_swatch = ipw.HTML()
        self._w_radius = ipw.FloatSlider(value=2.0, min=0.1, max=30.0, step=0.1, description="radius (mm)",
                                         continuous_update=True, readout_format=".1f")
        self._w_radius.add_class("ctkit-edit-radius")
        self._w_plane = ipw.ToggleButtons(options=PLANES, value="axial", description="plane")
        self._w_plane.add_class("ctkit-plane")
        self._w_slice = ipw.IntSlider(min=0, max=1, value=0, description="slice", continuous_update=True)
        self._w_slice.add_class("ctkit-slice-index")
        self._w_undo = ipw.Button(description="undo", icon="undo", layout=ipw.Layout(width="90px"))
        self._w_undo.add_class("ctkit-edit-undo")
        self._w_redo = ipw.Button(description="redo", icon="repeat", layout=ipw.Layout(width="90px"))
        self._w_redo.add_class("ctkit-edit-redo")
        self._w_interp = ipw.Button(description="interpolate slices", icon="arrows-v",
                                    tooltip="fill the slices between slices holding the label",
                                    layout=ipw.Layout(width="170px"))
        self._w_interp.add_class("ctkit-edit-interpolate")
        self._w_progress = ipw.IntProgress(value=0, min=0, max=1, layout=ipw.Layout(width="120px"))
        self._w_progress.add_class("ctkit-edit-progress")
        self._w_info = ipw.HTML()
        self._w_info.add_class("ctkit-edit-info")
        self._w_cursor = ipw.HTML()
        self._w_cursor.add_class("ctkit-edit-cursor")
        self._w_status = ipw.HTML()
        self._w_status.add_class("ctkit-edit-status")
        self._canvas = SliceViewer(size_px=canvas_px, css_class="ctkit-edit-canvas", readout=False)
        self._canvas.on_mouse(self._on_mouse)
        self._window = check_window("bone")
        self._opacity = 0.45
        self._canvas.bind(self._geom, volume=self._arr, plane=self._w_plane, index=self._w_slice,
                          render=self._render_slice, window=(lambda: self._window, lambda w: self.set_params(window=w)),
                          undo=lambda: self._guarded(self.undo))

        for w in (self._w_mode, self._w_brush, self._w_label, self._w_radius):
            w.observe(self._on_tool, names="value")
        self._w_plane.observe(self._on_plane, names="value")
        self._w_slice.observe(self._on_slice, names="value")
        self._w_undo.on_click(lambda _: self._guarded(self.undo))
        self._w_redo.on_click(lambda _: self._guarded(self.redo))
        self._w_interp.on_click(lambda _: self._guarded(self.interpolate))

        seg_tools, view3d = self._init_tools(ipw, view_px=view_px)  # scissors, islands, HU range, 3-D view
        tools = ipw.VBox([self._w_mode, self._w_brush, ipw.HBox([self._w_label, self._w_swatch]), self._w_radius,
                          seg_tools, self._w_plane, self._w_slice,
                          ipw.HBox([self._w_undo, self._w_redo]), ipw.HBox([self._w_interp, self._w_progress]),
                          self._w_info, self._w_cursor, self._w_status])
        left = ipw.VBox([self._canvas.panel, flow([view3d])], layout=ipw.Layout(flex="0 0 auto"))  # never shrunk
        self.widget = flow([left, tools], grow_min="320px")
        self.widget.add_class("ctkit-edit")
        self.set_params(label=label, radius_mm=radius_mm, mode=mode, brush=brush, plane=plane, index=index,
                        window=window, opacity=opacity, **tool_params)
        self._ready = True
        self._update_info()
        self._request_surface()

    # -- parameters ---------------------------------------------------------------------------
    def get_params(self) -> dict:
        """Brush (``label``, ``radius_mm``, ``mode``, ``brush``) and view (``plane``, ``index``, ``window``, ``opacity``)."""
        return {"label": int(self._w_label.value), "radius_mm": float(self._w_radius.value),
                "mode": self._w_mode.value, "brush": self._w_brush.value, "plane": self._w_plane.value,
                "index": int(self._w_slice.value), "window": tuple(self._window), "opacity": float(self._opacity),
                **self._tool_params()}

    def set_params(self, *, label=None, radius_mm=None, mode=None, brush=None, plane=None, index=None,
                   window=None, opacity=None, **tool_params) -> None:
        """Set any of the parameters :meth:`get_params` returns (all checked before any changes).

        Raises
        ------
        ctkit.errors.ParameterError
            A label outside 1..255 (uint8 labels) or 1..65535, a radius that
            is not positive, an unknown mode, brush, plane or window, a slice
            index out of range, an opacity outside 0..1.
        """
        if label is not None:
            if isinstance(label, bool) or not isinstance(label, (int, np.integer)) \
                    or not 1 <= int(label) <= self._max_value:
                raise ParameterError(f"label must be a whole number 1..{self._max_value}, got {label!r}")
        if radius_mm is not None:
            radius_mm = check_positive(radius_mm, "radius_mm")
        if mode is not None and mode not in MODES:
            raise ParameterError(f"mode {mode!r} unknown; use one of {MODES}")
        if brush is not None and brush not in BRUSHES:
            raise ParameterError(f"brush {brush!r} unknown; use one of {BRUSHES}")
        view = self._check_slice_params(plane, index, window, opacity)
        bad = sorted(set(tool_params) - set(self._tool_params()))
        if bad:
            raise ParameterError(f"unknown parameter(s) {bad}; EditWidget takes {sorted(self.get_params())}")
        tools = self._check_tool_params(**tool_params)
        with self._lock, self._quiet():
            if label is not None:
                self._w_label.value = int(label)
            if radius_mm is not None:
                widen_to(self._w_radius, radius_mm)
            if mode is not None:
                self._w_mode.value = mode
            if brush is not None:
                self._w_brush.value = brush
            self._set_slice_params(*view)
            self._set_tool_params(tools)
        self._update_swatch()
        self.refresh()

    def observe(self, handler) -> None:
        """Call ``handler(change)`` after each change of the labels.

        ``change`` is a dict: ``"op"`` (``"stroke"``, ``"undo"``, ``"redo"``,
        ``"interpolate"``, ``"scissors"``, ``"islands"``), ``"old"`` and ``"new"`` (label images),
        ``"n_edits"`` (manual edits in the log) and ``"owner"`` (this widget).
        Handlers may run on a widget callback thread.
        """
        self._observers.append(handler)

    def unobserve(self, handler) -> None:
        """Stop calling ``handler``."""
        self._observers.remove(handler)

    # -- results ------------------------------------------------------------------------------
    @property
    def result(self) -> sitk.Image:
        """The current label image (the volume's grid, the labels' pixel type)."""
        return self.log.labels

    def label_counts(self) -> dict[int, int]:
        """Voxels of each label present (label 0 not included)."""
        with self._lock:
            if self._counts is None:
                self._counts = _count_labels(self.log.labels)
            return {k: v for k, v in self._counts.items() if v > 0}

    def pipeline_params(self, log_path) -> dict:
        """Write :attr:`log` to ``log_path`` (JSON) and return the pipeline's parameter naming it.

        ``Pipeline(ct).set_params(**w.pipeline_params("edits.json"))`` then
        replays the edits in its edit stage (which replaces the segmentation
        by the log's labels). The widget's :meth:`get_params` holds the brush
        and the view, which are not pipeline parameters. Only a log that
        starts from the CT (a widget given no labels, or an edit log) is
        whole; a widget started from a label image records the edits only.

        Raises
        ------
        ctkit.errors.ParameterError
            The widget was given a label image: its log does not hold how
            those labels were made.
        """
        if not self._start_log:
            raise ParameterError("the widget started from a label image, which its edit log does not record; start "
                                 "it from the EditLog that made the labels (EditWidget(ct, log)) to hand it to the "
                                 "pipeline")
        path = self.log.save(log_path)
        return {"edit__log": str(path)}

    def to_toml(self, log_path) -> str:
        """:meth:`pipeline_params` as a TOML file ``ctkit run --config`` accepts (the log written to ``log_path``)."""
        from ctkit.pipeline import params_to_toml

        return params_to_toml({"edit": {"log": self.pipeline_params(log_path)["edit__log"]}},
                              header="ctkit pipeline parameters from EditWidget\n"
                                     "run with: ctkit run this.toml --input CT --out folder")

    def replay(self) -> sitk.Image:
        """Run the log again from the start and return its labels (should equal :attr:`result`).

        Without a starting log, the recorded edits are replayed onto the
        label image the widget started from.
        """
        if self._start_log:
            return EditLog.from_dict(self.log.to_dict()).replay(self.volume)
        log = EditLog(self.volume)
        log.labels = self._start
        for step in self.log.steps:
            log.apply(step["op"], **step["params"])
        return log.labels

    # -- editing ------------------------------------------------------------------------------
    def paint(self, center_mm, *, radius_mm=None, label=None) -> None:
        """Paint one dab of the brush at world ``center_mm`` (x, y, z) in mm (an undoable change)."""
        self.stroke([center_mm], mode="paint", radius_mm=radius_mm, label=label)

    def erase(self, center_mm, *, radius_mm=None) -> None:
        """Erase one dab of the brush at world ``center_mm`` (an undoable change)."""
        self.stroke([center_mm], mode="erase", radius_mm=radius_mm)

    def stroke(self, points_mm, *, mode=None, radius_mm=None, label=None, brush=None) -> None:
        """Drag the brush through world points ``points_mm`` (n, 3) mm: one undoable change.

        Dabs are placed at the points and between them, at most half a
        radius apart, as a mouse drag places them. Options default to the
        widget's current brush; a disc brush paints in the plane shown.
        """
        pts = np.asarray(points_mm, dtype=float)
        if pts.ndim == 1:
            pts = pts[None]
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise ParameterError(f"points_mm must be (n, 3) world points in mm, got shape {pts.shape}")
        tool = self._tool(mode=mode, radius_mm=radius_mm, label=label, brush=brush)
        with self._lock:
            self._begin_stroke(tool)
            try:
                for p in pts:
                    self._stroke_to(p)
            finally:
                self._end_stroke()

    def stroke_pixels(self, pixels, **tool) -> None:
        """Like :meth:`stroke` with (row, col) pixels of the slice shown (as the mouse gives them)."""
        pts = [self.pixel_to_world(r, c) for r, c in pixels]
        self.stroke(pts, **tool)

    def pixel_to_world(self, row: float, col: float) -> np.ndarray:
        """World (x, y, z) mm of the point at (row, col) pixels of the slice shown."""
        p = self.get_params()
        ijk = plane_to_index(self._geom.size, p["plane"], p["index"], row, col)
        return index_to_world(self._geom, ijk[None])[0]

    def interpolate(self) -> None:
        """Fill the slices between slices holding the label, across the plane shown (undoable).

        Raises
        ------
        ctkit.errors.InputError
            The label is in no slice.
        """
        p = self.get_params()
        with self._lock:
            before = self.log.labels
            self._w_progress.value = 0
            self._w_status.value = "interpolating ..."
            self.log.begin_change("interpolate")
            try:
                self.log.interpolate_slices(label=p["label"], axis=p["plane"])
            finally:
                self._w_progress.value = 1
                ch = self.log.end_change()
            self._w_status.value = ""
            self._committed(ch, before)

    def undo(self) -> bool:
        """Take the last change back (its steps leave the log); False when there is nothing to undo."""
        with self._lock:
            old = self.log.labels
            ch = self.log.undo()
            if ch is None:
                return False
            self._count_change(ch.after, ch.before)
            self._changed("undo", old)
            return True

    def redo(self) -> bool:
        """Make the last undone change again; False when there is nothing to redo."""
        with self._lock:
            old = self.log.labels
            ch = self.log.redo()
            if ch is None:
                return False
            self._count_change(ch.before, ch.after)
            self._changed("redo", old)
            return True

    @property
    def can_undo(self) -> bool:
        """True when there is a change to undo."""
        return self.log.can_undo

    @property
    def can_redo(self) -> bool:
        """True when there is an undone change to make again."""
        return self.log.can_redo

    # -- views --------------------------------------------------------------------------------
    def slice_rgb(self) -> np.ndarray:
        """The current slice as an (rows, cols, 3) uint8 picture with the labels in colour."""
        p = self.get_params()
        return self._render_slice(p["plane"], p["index"])

    def _render_slice(self, plane: str, index: int) -> np.ndarray:
        """Any slice as an (rows, cols, 3) uint8 picture with the labels in colour."""
        grey = self._grey(plane, index)
        img = self.log.labels
        view = sitk.GetArrayViewFromImage(img)
        lab = np.array(plane_of(view, plane, index))
        del view
        return slice_rgb(grey, lab, opacity=self._opacity)

    def slice_png(self) -> bytes:
        """PNG of the slice view (as zoomed, windowed and laid out in the page)."""
        return self._canvas.png()

    def png(self) -> bytes:
        """One static picture, laid out as the widget: the slice view, the 3-D view of the label below it
        (once the label has had voxels) and the 3-D view's line (label, triangles)."""
        import re

        with self._lock:
            rows = [[self.slice_png()]]
            if self._scene.actor("label") is not None:
                rows.append([self.surface_png()])
            info = re.sub(r"<[^>]+>", "", self._w_3d_info.value).strip()
        if info:
            rows.append([text_png(info, max(int(self._canvas.widget.width), 6 * len(info) + 12))])
        return tiles_png(rows)

    def refresh(self) -> None:
        """Redraw the slice."""
        p = self.get_params()
        self._canvas.show(self.slice_rgb(), plane_spacing(self._geom.spacing, p["plane"]))

    def close(self) -> None:
        """Close the ipywidgets, the figure and the 3-D view."""
        self._canvas.close()
        self._scene.close()
        close_all(self.widget)

    # -- internals ----------------------------------------------------------------------------
    def _tool(self, *, mode=None, radius_mm=None, label=None, brush=None) -> dict:
        p = self.get_params()
        mode = p["mode"] if mode is None else mode
        if mode not in MODES:
            raise ParameterError(f"mode {mode!r} unknown; use one of {MODES}")
        brush = p["brush"] if brush is None else brush
        if brush not in BRUSHES:
            raise ParameterError(f"brush {brush!r} unknown; use one of {BRUSHES}")
        r = p["radius_mm"] if radius_mm is None else check_positive(radius_mm, "radius_mm")
        lab = p["label"] if label is None else label
        if isinstance(lab, bool) or not isinstance(lab, (int, np.integer)) or not 1 <= int(lab) <= self._max_value:
            raise ParameterError(f"label must be a whole number 1..{self._max_value}, got {lab!r}")
        return {"mode": mode, "radius_mm": float(r), "label": int(lab),
                "plane": p["plane"] if brush == "disc" else None, "hu_range": self._brush_range()}

    def _begin_stroke(self, tool: dict) -> None:
        self._stroke = {"before": self.log.labels, "last": None, "tool": tool}
        self.log.begin_change("stroke")

    def _inside(self, p: np.ndarray) -> np.ndarray:
        """The point clamped into the volume (a drag may leave the picture)."""
        idx = world_to_index(self._geom, p[None])[0]
        idx = np.clip(idx, 0, np.asarray(self._geom.size) - 1)
        return index_to_world(self._geom, idx[None])[0]

    def _stroke_to(self, p) -> None:
        st = self._stroke
        if st is None:
            return
        p = self._inside(np.asarray(p, dtype=float))
        tool = st["tool"]
        last = st["last"]
        if last is None:
            dabs = [p]
        else:
            d = float(np.linalg.norm(p - last))
            n = max(1, int(math.ceil(d / (0.5 * tool["radius_mm"]))))
            dabs = [last + (p - last) * (k / n) for k in range(1, n + 1)]
        t0 = time.perf_counter()
        for c in dabs:
            self._dab([round(float(v), 4) for v in c], tool)  # paint/erase, within the HU range when it is on
        t1 = time.perf_counter()
        st["last"] = p
        self.refresh()
        t2 = time.perf_counter()
        self.last_update.update(dab_s=(t1 - t0) / max(len(dabs), 1), dabs=len(dabs), view_s=t2 - t1,
                                total_s=t2 - t0)

    def _end_stroke(self) -> None:
        st, self._stroke = self._stroke, None
        if st is None:
            return
        self._committed(self.log.end_change(), st["before"])

    def _committed(self, ch, before: sitk.Image) -> None:
        """Show a change the log recorded (None: nothing changed)."""
        if ch is None:
            return
        self._count_change(ch.before, ch.after)
        self._changed(ch.op, before)

    def _count_change(self, old_values: np.ndarray, new_values: np.ndarray) -> None:
        """Update the label counts from the voxels a change took from ``old_values`` to ``new_values``."""
        if self._counts is None:
            return
        for values, sign in ((old_values, -1), (new_values, 1)):
            v, c = np.unique(values, return_counts=True)
            for k, n in zip(v.tolist(), c.tolist()):
                if k:
                    self._counts[k] = self._counts.get(k, 0) + sign * n

    def _changed(self, op: str, old: sitk.Image) -> None:
        self.refresh()
        self._update_info()
        self._request_surface()
        change = {"op": op, "old": old, "new": self.log.labels, "n_edits": self.log.n_edits, "owner": self}
        for h in list(self._observers):
            h(change)

    def _update_swatch(self) -> None:
        r, g, b = (int(v) for v in LABEL_COLOURS[(int(self._w_label.value) - 1) % len(LABEL_COLOURS)])
        self._w_swatch.value = (f"<span style='display:inline-block;width:18px;height:18px;margin-top:6px;"
                                f"background:rgb({r},{g},{b});border:1px solid #444'></span>")

    def _update_info(self) -> None:
        lab = int(self._w_label.value)
        counts = self.label_counts()
        n = counts.get(lab, 0)
        ml = n * self._geom.voxel_volume / 1000.0
        others = ", ".join(f"{k}: {v:,}" for k, v in sorted(counts.items()) if k != lab)
        self._w_info.value = (
            f"label {lab}: {n:,} voxels ({ml:.2f} mL)" + (f"<br>other labels {others}" if others else "")
            + f"<br>{self.log.n_edits} edits in the log; undo {self.log.n_undo}, redo {self.log.n_redo}")
        self._w_undo.disabled = not self.log.can_undo
        self._w_redo.disabled = not self.log.can_redo

    def _guarded(self, fn) -> None:
        try:
            fn()
        except CTKitError as exc:
            self._w_status.value = f"<span style='color:#b00'>{html.escape(str(exc))}</span>"

    # -- callbacks (any thread) -----------------------------------------------------------------
    def _on_tool(self, change) -> None:
        if self._updating:
            return
        if change["owner"] is self._w_label:
            self._update_swatch()
            self._update_info()

    def _on_plane(self, change) -> None:
        if not self._updating:
            self.set_params(plane=change["new"], index=self._n_slices(change["new"]) // 2)

    def _on_slice(self, change) -> None:
        if not self._updating:
            self.refresh()

    def _on_mouse(self, kind, row, col, event) -> None:
        try:
            with self._lock:
                self._mouse(kind, row, col, event)
        except CTKitError as exc:
            if self._stroke is not None:
                self._end_stroke()  # the dabs made before the error stay one undoable change
            self._w_status.value = f"<span style='color:#b00'>{html.escape(str(exc))}</span>"

    def _mouse(self, kind, row, col, event) -> None:
        if kind == "scroll":
            step_slice(self._w_slice, event)
            return
        if kind == "leave":
            self._canvas.set_cursor(None)
            self._w_cursor.value = ""
            return
        if self._tool_mouse(kind, row, col, event):  # scissors and islands (edit_tools)
            return
        if kind == "release":
            if self._stroke is not None:
                self._end_stroke()
            return
        tool_r = float(self._w_radius.value)
        colour = "yellow" if self._w_mode.value == "paint" else "red"
        self._canvas.set_cursor(row, col, tool_r, colour=colour, redraw=False)
        self._show_cursor_hu(row, col)
        if kind == "press":
            if event is not None and getattr(event, "button", 1) != 1:  # left button only
                return
            self._begin_stroke(self._tool())
            self._stroke_to(self.pixel_to_world(row, col))
        elif kind == "drag" and self._stroke is not None:
            self._stroke_to(self.pixel_to_world(row, col))
        else:
            self._canvas.redraw()

    def _show_cursor_hu(self, row, col) -> None:
        p = self.get_params()
        i, j, k = plane_voxel(self._geom.size, p["plane"], p["index"], row, col)
        self._w_cursor.value = f"voxel ({i}, {j}, {k}): {int(self._arr[k, j, i])} HU"

    def _repr_mimebundle_(self, **kwargs):
        p = self.get_params()
        text = f"EditWidget(label={p['label']}, radius_mm={p['radius_mm']:g}, edits={self.log.n_edits})"
        return mime_bundle(self, text, **kwargs)
