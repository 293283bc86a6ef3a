"""The slice viewer of every 2-D widget: one or three linked views with zoom, pan, window/level and markers.

:class:`SliceViewer` has the face the one-view ``SliceCanvas`` had (and is
that name now: ``show``, ``set_circles``, ``set_cursor``, ``on_mouse``, ``png``...), so a
widget draws its plane as before and its mouse handlers get the same
(row, col) pixels; :meth:`SliceViewer.bind` links it to the widget's volume,
plane and slice controls, its window and its undo. Then it also gives:

- a three-view layout: the widget's plane large, the two other planes beside
  it, linked by a crosshair (a click in a small view moves the crosshair and
  the other views' slices; a left click in the large view moves the crosshair
  too and is the widget's as well);
- zoom (wheel with Ctrl or Alt, centred at the mouse), pan (middle drag, or
  Ctrl + left drag) and a reset button (or the key ``r``);
- window/level by right drag (right: wider, up: higher level; a right click
  without a drag stays the widget's) and presets (bone, soft tissue, full
  range);
- radiological orientation honouring the image's direction matrix, with the
  A/P/L/R/S/I letters at the edges (:mod:`widgets._base.viewgeom`);
- the HU read-out of the voxel under the mouse (voxel index and mm);
- keys: up/down arrows and page up/down step the slice, ``1``/``2``/``3``
  (or ``a``/``c``/``s``) choose the plane, ``3`` views toggle with ``v``,
  ``ctrl+z`` is the widget's undo.

The browser draws (:func:`~widgets._base.canvas.canvas_class`, ``slices.js``):
the kernel sends each view's picture once, as raw RGB bytes, and the overlays
as numbers; zoom, pan and the crosshair's lines are drawn in the browser at
once, which tells the kernel the new view limits. :meth:`SliceViewer.png` draws
the same state with PIL for static pictures (exported notebooks, reports).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from ctkit.render import PLANES, WINDOWS, index_to_plane, plane_spacing, plane_voxel

from .canvas import canvas_class
from .deps import require_ipywidgets
from .viewgeom import (
    NORMAL,
    crosshair_from_pixel,
    drag_window,
    full_range_window,
    orientation_labels,
    pan_limits,
    pane_rects,
    screen_flips,
    view_transform,
    zoom_limits,
)

__all__ = ["SliceViewer", "ViewerEvent", "WINDOW_PRESETS"]

#: Window presets of the viewer's menu: (level, width) HU; "full range" is the volume's.
WINDOW_PRESETS = {"bone": WINDOWS["bone"], "soft tissue": WINDOWS["soft"], "lung": WINDOWS["lung"]}
_FULL = "full range"
_CLICK_PX = 4  # a right press and release closer than this is a click, not a window drag
_KEYS_UP, _KEYS_DOWN = {"up", "pageup", "arrowup"}, {"down", "pagedown", "arrowdown"}
_PLANE_KEYS = {"1": "axial", "2": "coronal", "3": "sagittal", "a": "axial", "c": "coronal", "s": "sagittal"}
_CROSS_COLOUR = (64, 192, 255)
_LETTER_COLOUR = "#ffc040"


@dataclasses.dataclass(frozen=True)
class ViewerEvent:
    """A mouse event of the browser over the viewer, as the widgets' mouse handlers get it.

    ``button`` is matplotlib's numbering (1 left, 2 middle, 3 right; 0 for the
    wheel), ``buttons`` the browser's mask of the buttons held (1 left, 2
    right, 4 middle), ``step`` the wheel's notches (+1 away from the user),
    ``x``, ``y`` canvas pixels from the top left, ``pane`` the view (0 the
    large one; None off the views).
    """

    kind: str
    button: int = 0
    buttons: int = 0
    step: float = 0.0
    modifiers: tuple = ()
    x: float = 0.0
    y: float = 0.0
    pane: int | None = None


class _Pane:
    """One view: what it shows (plane, slice, picture) and how (limits, letters, crosshair)."""

    def __init__(self):
        self.rgb = None  # (rows, cols, 3) uint8 picture
        self.plane = None
        self.index = None
        self.shape = None
        self.pixel_mm = (1.0, 1.0)
        self.full = None  # (xlim, ylim) showing the whole picture in radiological orientation
        self.limits = None  # (xlim, ylim) as zoomed and panned
        self.letters = {}
        self.cross = None  # (row, col) of the crosshair, when drawn in this view
        self.visible = True
        self.sent = False  # the browser has this picture

    @property
    def image(self):
        """The picture shown, (rows, cols, 3) uint8 (None before the first)."""
        return self.rgb

    def state(self) -> dict | None:
        if self.rgb is None or not self.visible:
            return None
        rmm, cmm = self.pixel_mm
        return {"plane": self.plane, "index": self.index, "rows": self.shape[0], "cols": self.shape[1],
                "rmm": rmm, "cmm": cmm, "full": [list(v) for v in self.full], "letters": self.letters,
                "cross": None if self.cross is None else [float(self.cross[0]), float(self.cross[1])]}


class SliceViewer:
    """Slice views drawn in the browser: the widget's plane (and the two others), zoom, pan, window and markers.

    Parameters
    ----------
    size_px : int
        Height of the canvas in pixels; the large view is square, the
        three-view layout adds half as much to the right.
    css_class : str
        CSS class of the canvas widget (a stable selector for browser tests).
    panes : {1, 3}
        One view, or three linked views.
    readout : bool
        Show the HU read-out line under the views.

    Attributes
    ----------
    widget : anywidget
        The canvas (:func:`~widgets._base.canvas.canvas_class`; its mouse and keys are the viewer's).
    panel : ipywidgets.VBox
        The viewer's bar (layout, window preset, reset view), the canvas and the read-out.
    lock : threading.RLock
        Held while the views are changed or sent.
    draws : int
        Frames sent to the browser so far.
    crosshair : (int, int, int) or None
        Voxel (i, j, k) where the three planes cross (after :meth:`bind`).
    readout : dict or None
        The voxel under the mouse: ``ijk``, ``world_mm`` and ``HU`` (None off the views).

    Examples
    --------
    >>> import numpy as np
    >>> v = SliceViewer(size_px=120)
    >>> v.show(np.zeros((10, 20, 3), np.uint8), (1.0, 0.5))
    >>> v.zoom(2.0); v.view_limits()
    ((2.25, 7.25), (7.0, 2.0))
    >>> v.reset_view(); v.png()[:4] == b"\\x89PNG"
    True
    >>> v.close()
    """

    def __init__(self, *, size_px: int = 420, css_class: str = "ctkit-slice-canvas", panes: int = 1,
                 readout: bool = True):
        ipw = require_ipywidgets()
        if panes not in (1, 3):
            from ctkit.errors import ParameterError

            raise ParameterError(f"panes must be 1 or 3, got {panes!r}")
        self.lock = threading.RLock()
        self._size_px = int(size_px)
        canvas = canvas_class()(width=self._size_px, height=self._size_px)
        canvas.add_class(css_class)
        canvas.on_msg(self._on_msg)
        canvas.observe(self._on_limits, names="limits")
        self.widget = canvas
        self._main = _Pane()
        self._sides = [_Pane(), _Pane()]
        for p in self._sides:
            p.visible = False
        self._circles: list = []
        self._cursor = None
        self._outline: list = []
        self._handlers: list[Callable] = []
        self._limits: dict = {}  # plane -> (xlim, ylim) as zoomed and panned
        self._gesture = None
        self._hovering_main = False
        self._draw_s: list[float] = []
        self.draws = 0
        self.crosshair = None
        self.readout = None
        self._geom = self._arr = self._render = self._plane_w = self._slice_w = None
        self._get_window = self._set_window = self._undo = None
        self._hu_range = (-1024.0, 3071.0)
        self._panes = 1
        self._ahead_due = self._ahead_stale = False

        self._w_layout = ipw.ToggleButtons(options=[("1 view", 1), ("3 views", 3)], value=1,
                                           style={"button_width": "76px"})
        self._w_layout.add_class("ctkit-viewer-layout")
        self._w_preset = ipw.Dropdown(options=["window", *WINDOW_PRESETS, _FULL], value="window",
                                      layout=ipw.Layout(width="120px"))
        self._w_preset.add_class("ctkit-viewer-window")
        self._w_reset = ipw.Button(description="reset view", icon="expand", layout=ipw.Layout(width="110px"))
        self._w_reset.add_class("ctkit-viewer-reset")
        self._w_readout = ipw.HTML(value="")
        self._w_readout.add_class("ctkit-viewer-hu")
        if not readout:
            self._w_readout.layout.display = "none"
        self._w_layout.observe(lambda ch: self.set_panes(ch["new"]), names="value")
        self._w_preset.observe(self._on_preset, names="value")
        self._w_reset.on_click(lambda _: self.reset_view())
        self.bar = ipw.HBox([self._w_layout, self._w_preset, self._w_reset])
        self.panel = ipw.VBox([self.bar, canvas, self._w_readout])
        self.panel.add_class("ctkit-slice-viewer")
        if panes == 3:
            self._w_layout.value = 3

    # -- linking to the widget ---------------------------------------------------------------------
    def bind(self, geom, *, volume=None, plane=None, index=None, render=None, window=None, undo=None) -> None:
        """Link the viewer to a widget's volume and controls.

        Parameters
        ----------
        geom : ctkit.convert.Geometry
            The volume's grid (size, spacing, direction).
        volume : numpy.ndarray, optional
            HU voxels [z, y, x] for the read-out (and the full-range window).
        plane, index : ipywidgets controls, optional
            The widget's plane choice and slice slider: keys and the crosshair set them.
        render : callable, optional
            ``render(plane, index) -> (rows, cols, 3) uint8`` picture of any
            slice, as the widget draws it (the small views need it).
        window : (callable, callable), optional
            ``get() -> (level, width)`` and ``set((level, width))`` of the widget's window.
        undo : callable, optional
            What ``ctrl+z`` calls.
        """
        self._geom = geom
        self._arr = volume
        self._plane_w, self._slice_w, self._render, self._undo = plane, index, render, undo
        if window is not None:
            self._get_window, self._set_window = window
        if volume is not None and volume.size:
            self._hu_range = (float(volume.min()), float(volume.max()))
        self.crosshair = tuple(int(n) // 2 for n in geom.size)
        self.widget.volume_size = [int(n) for n in geom.size]
        if plane is not None:
            plane.observe(self._clear_readout, names="value")

    @property
    def panes(self) -> int:
        """1 or 3 views."""
        return self._panes

    @property
    def views(self) -> tuple:
        """The large view and the two small ones (each with ``plane``, ``index``, ``image``: its picture)."""
        return (self._main, *self._sides)

    def on_undo(self, handler: Callable | None) -> None:
        """Call ``handler()`` on Ctrl+Z (replaces the one given to :meth:`bind`)."""
        self._undo = handler

    def set_panes(self, n: int) -> None:
        """Show one view or three linked views (three need :meth:`bind` with ``render``)."""
        n = 3 if int(n) == 3 and self._render is not None else 1
        self._w_layout.value = n
        if n == self._panes:
            return
        self._panes = n
        with self.lock:
            for p in self._sides:
                p.visible = n == 3
            self._update_sides()
            self._update_crosshair()
        self.redraw()

    # -- content (the SliceCanvas face) ------------------------------------------------------------
    def show(self, rgb: np.ndarray, pixel_mm, *, redraw: bool = True) -> None:
        """Show the widget's (rows, cols, 3) uint8 picture of its plane; pixels are ``pixel_mm`` = (row, col) mm."""
        plane, index = self._main_slice()
        with self.lock:
            before = (self._main.plane, self._main.index)
            self._set_pane(self._main, plane, index, rgb, pixel_mm)
            if (plane, index) != before:
                self._ahead_due = True  # a new slice: its neighbours go after its frame
            elif not self._main.sent:
                self._ahead_stale = True  # the slice's picture changed (edit, window): so may its neighbours'
            if self.crosshair is not None and plane is not None:
                ijk = list(self.crosshair)
                ijk[NORMAL[plane]] = int(index)
                self.crosshair = tuple(ijk)
            if self._panes == 3:
                self._update_sides()
            self._update_crosshair()
        if redraw:
            self.redraw()

    def set_circles(self, circles: Sequence[tuple], *, redraw: bool = True) -> None:
        """Draw circles ``(row, col, radius_mm, colour, linestyle)`` (row/col in pixels) over the large view."""
        with self.lock:
            self._circles = [[float(r), float(c), float(rad), str(colour), str(style)]
                             for r, c, rad, colour, style in circles]
        if redraw:
            self.redraw()

    def set_cursor(self, row: float | None, col: float | None = None, radius_mm: float = 1.0, *,
                   colour="yellow", redraw: bool = True) -> None:
        """Show the brush ring at (row, col) pixels with ``radius_mm`` (``row=None`` hides it)."""
        with self.lock:
            if row is None:
                if self._cursor is None:
                    return
                self._cursor = None
            else:
                self._cursor = [float(row), float(col), float(radius_mm), str(colour)]
        if redraw:
            self.redraw()

    def set_outline(self, points: Sequence[tuple], *, redraw: bool = True) -> None:
        """Draw the closed outline through ``points`` ((row, col) pixels) over the large view (``[]`` hides it)."""
        with self.lock:
            pts = [[float(r), float(c)] for r, c in points]
            self._outline = pts + pts[:1] if pts else []
        if redraw:
            self.redraw()

    @property
    def cursor(self) -> tuple | None:
        """The brush ring shown: (row, col, radius_mm, colour), or None."""
        return None if self._cursor is None else tuple(self._cursor)

    def redraw(self) -> None:
        """Send the browser what changed since the last frame (pictures only when new), in one message."""
        t0 = time.perf_counter()
        c = self.widget
        with self.lock, c.hold_sync():
            views = (self._main, *self._sides)
            for n, p in enumerate(views):
                if p.rgb is not None and p.visible and not p.sent:
                    setattr(c, f"pic{n}", p.rgb.tobytes())
                    p.sent = True
            c.n_panes = self._panes
            c.width = int(round(1.5 * self._size_px)) if self._panes == 3 else self._size_px
            c.panes = [p.state() for p in views]
            c.limits = [None if p.limits is None or not p.visible else [list(p.limits[0]), list(p.limits[1])]
                        for p in views]
            c.circles = list(self._circles)
            c.cursor = None if self._cursor is None else list(self._cursor)
            c.outline = list(self._outline)
            if self._ahead_stale:
                c.ahead, c.ahead_lo, c.ahead_hi = {}, b"", b""
                self._ahead_stale = False
        self.draws += 1
        self._draw_s.append(time.perf_counter() - t0)
        del self._draw_s[:-50]
        if self._ahead_due:
            self._send_ahead()

    def _send_ahead(self) -> None:
        """Render the slices either side of the large view's and send them, after its frame has gone.

        The browser shows one of them at once when a key or the wheel steps
        the slice (the widgets step by one), until the kernel's own frame of
        that slice comes; the seed circles wait for it.
        """
        with self.lock:
            self._ahead_due = False
            plane, index = self._main.plane, self._main.index
            if self._render is None or plane is None or index is None or self._slice_w is None:
                return
            lo = index - 1 if index > int(self._slice_w.min) else None
            hi = index + 1 if index < int(self._slice_w.max) else None
            pics = [b"" if i is None else np.ascontiguousarray(self._render(plane, i), dtype=np.uint8).tobytes()
                    for i in (lo, hi)]
            c = self.widget
            with c.hold_sync():
                c.ahead_lo, c.ahead_hi = pics
                c.ahead = {"plane": plane, "lo": lo, "hi": hi}

    def png(self) -> bytes:
        """The views as the browser shows them, as PNG bytes (drawn with PIL here, with or without a browser)."""
        from .slicepng import views_picture

        with self.lock:
            views = [p for p in (self._main, *self._sides)]
            w = int(round(1.5 * self._size_px)) if self._panes == 3 else self._size_px
            img = views_picture(views, self._panes, (w, self._size_px), circles=self._circles,
                                cursor=self._cursor, outline=self._outline)
        buf = io.BytesIO()
        img.save(buf, format="PNG")
        return buf.getvalue()

    def on_mouse(self, handler: Callable) -> None:
        """Call ``handler(kind, row, col, event)`` on mouse events over the large view.

        ``kind`` is ``"press"``, ``"drag"`` (moved with a button down),
        ``"move"`` (no button), ``"release"``, ``"scroll"`` or ``"leave"``
        (row and col None); ``event`` a :class:`ViewerEvent`. Zoom, pan and
        window drags are the viewer's and are not passed on; a right click is
        (on its release).
        """
        self._handlers.append(handler)

    def pixel_of(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """(row, col) pixel of a point in the large view's mm coordinates."""
        rmm, cmm = self._main.pixel_mm
        return y_mm / rmm, x_mm / cmm

    def screen_of(self, row: float, col: float, *, pane: int = 0) -> tuple[float, float]:
        """(x, y) canvas pixels (from the top left) of pixel (row, col) of a view's picture."""
        p = (self._main, *self._sides)[pane]
        rect = pane_rects(self._panes, self.widget.width, self.widget.height)[pane]
        _, (a, d, e, f) = view_transform(rect, p.limits)
        rmm, cmm = p.pixel_mm
        return a * col * cmm + e, d * row * rmm + f

    @property
    def draw_seconds(self) -> list[float]:
        """Kernel time of the latest frames (at most 50): the state and pictures packed and sent, s each."""
        return list(self._draw_s)

    # -- zoom, pan, window -------------------------------------------------------------------------
    def view_limits(self, pane: int = 0) -> tuple[tuple[float, float], tuple[float, float]]:
        """(xlim, ylim) of a view in mm (0: the large one; 1, 2: the small ones); flipped axes run backwards."""
        lim = (self._main, *self._sides)[pane].limits
        return tuple(float(v) for v in lim[0]), tuple(float(v) for v in lim[1])

    def zoom(self, factor: float, centre_mm=None, *, pane: int = 0, redraw: bool = True) -> None:
        """Zoom a view by ``factor`` (> 1: closer) about ``centre_mm`` (x, y) (default: the view's centre).

        The browser zooms the same way at the mouse (Ctrl or Alt + wheel).
        """
        p = (self._main, *self._sides)[pane]
        if p.full is None:
            return
        with self.lock:
            (x0, x1), (y0, y1) = p.limits
            cx, cy = ((x0 + x1) / 2, (y0 + y1) / 2) if centre_mm is None else centre_mm
            smallest = min(abs(x1 - x0), abs(y1 - y0))
            factor = float(factor)
            if factor > 1:  # at least 4 pixels across
                factor = max(1.0, min(factor, smallest / (4.0 * max(p.pixel_mm))))
            xl = zoom_limits((x0, x1), cx, factor, full=p.full[0])
            yl = zoom_limits((y0, y1), cy, factor, full=p.full[1])
            if xl == p.full[0] or yl == p.full[1]:
                xl, yl = p.full
            self._set_limits(p, xl, yl)
        if redraw:
            self.redraw()

    def pan(self, dx_mm: float, dy_mm: float, *, pane: int = 0, redraw: bool = True) -> None:
        """Move a view's window over the picture by (dx, dy) mm (the picture moves the other way)."""
        p = (self._main, *self._sides)[pane]
        if p.full is None:
            return
        with self.lock:
            xl = pan_limits(p.limits[0], dx_mm, full=p.full[0])
            yl = pan_limits(p.limits[1], dy_mm, full=p.full[1])
            self._set_limits(p, xl, yl)
        if redraw:
            self.redraw()

    def reset_view(self) -> None:
        """Show every view's whole picture again (zoom 1, no pan)."""
        with self.lock:
            self._limits.clear()
            for p in (self._main, *self._sides):
                if p.full is not None:
                    self._set_limits(p, *p.full)
        self.redraw()

    def window(self) -> tuple[float, float] | None:
        """The widget's (level, width) HU, when :meth:`bind` was given it."""
        return None if self._get_window is None else tuple(float(v) for v in self._get_window())

    def set_window(self, window) -> None:
        """Set the widget's window: (level, width) HU, a name of :data:`WINDOW_PRESETS` or ``"full range"``."""
        if self._set_window is None:
            return
        if isinstance(window, str):
            window = full_range_window(*self._hu_range) if window == _FULL else WINDOW_PRESETS[window]
        self._set_window((float(window[0]), float(window[1])))

    # -- the crosshair -----------------------------------------------------------------------------
    def move_crosshair(self, ijk, *, redraw: bool = True) -> None:
        """Put the crosshair at voxel (i, j, k): the large view's slice follows (through its slider)."""
        if self._geom is None:
            return
        ijk = tuple(int(np.clip(v, 0, n - 1)) for v, n in zip(ijk, self._geom.size))
        plane, index = self._main_slice()
        self.crosshair = ijk
        if plane is not None and self._slice_w is not None and ijk[NORMAL[plane]] != index:
            self._slice_w.value = ijk[NORMAL[plane]]  # the widget redraws its slice, and show() the rest
            return
        with self.lock:
            if self._panes == 3:
                self._update_sides()
            self._update_crosshair()
        if redraw:
            self.redraw()

    # -- internals ---------------------------------------------------------------------------------
    def _main_slice(self):
        if self._plane_w is None or self._slice_w is None:
            return None, None
        return self._plane_w.value, int(self._slice_w.value)

    def _set_pane(self, p: _Pane, plane, index, rgb, pixel_mm) -> None:
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        rows, cols = rgb.shape[:2]
        rmm, cmm = float(pixel_mm[0]), float(pixel_mm[1])
        new_grid = (rows, cols) != p.shape or (rmm, cmm) != p.pixel_mm or plane != p.plane
        if not (p.sent and p.rgb is not None and p.rgb.shape == rgb.shape and np.array_equal(p.rgb, rgb)):
            p.rgb, p.sent = rgb, False  # a new picture for the browser
        p.index = index
        if new_grid:
            x = (-0.5 * cmm, (cols - 0.5) * cmm)
            y = ((rows - 0.5) * rmm, -0.5 * rmm)  # row 0 at the top
            fc, fr = (False, False) if self._geom is None or plane is None else screen_flips(self._geom.direction,
                                                                                             plane)
            xl = (x[1], x[0]) if fc else x
            yl = (y[1], y[0]) if fr else y
            p.shape, p.pixel_mm, p.plane, p.full = (rows, cols), (rmm, cmm), plane, (xl, yl)
            p.letters = ({} if self._geom is None or plane is None
                         else orientation_labels(self._geom.direction, plane, (fc, fr)))
            self._set_limits(p, *self._limits.get(plane, p.full), remember=False)

    def _set_limits(self, p: _Pane, xl, yl, *, remember: bool = True) -> None:
        p.limits = ((float(xl[0]), float(xl[1])), (float(yl[0]), float(yl[1])))
        if remember and p.plane is not None:
            if p.limits == p.full:
                self._limits.pop(p.plane, None)
            else:
                self._limits[p.plane] = p.limits

    def _on_limits(self, change) -> None:
        """The browser zoomed or panned a view."""
        with self.lock:
            for p, lim in zip((self._main, *self._sides), change["new"] or ()):
                if lim is not None and p.full is not None and p.visible:
                    (x0, x1), (y0, y1) = lim
                    if ((float(x0), float(x1)), (float(y0), float(y1))) != p.limits:
                        self._set_limits(p, (x0, x1), (y0, y1))

    def _side_planes(self):
        plane, _ = self._main_slice()
        return [q for q in PLANES if q != plane] if plane is not None else []

    def _update_sides(self) -> None:
        """Draw the two small views at the crosshair (nothing in the one-view layout)."""
        if self._panes != 3 or self._render is None or self.crosshair is None:
            return
        for p, plane in zip(self._sides, self._side_planes()):
            index = self.crosshair[NORMAL[plane]]
            self._set_pane(p, plane, index, self._render(plane, index), plane_spacing(self._geom.spacing, plane))

    def _update_crosshair(self) -> None:
        if self.crosshair is None or self._geom is None:
            return
        for p in (self._main, *self._sides):
            on = p.plane is not None and p.full is not None and (self._panes == 3 or p is not self._main)
            on = on and p.visible
            if on:
                row, col, _ = index_to_plane(self._geom.size, p.plane, self.crosshair)
                p.cross = (row, col)
            else:
                p.cross = None

    def _pixel(self, p: _Pane, row, col):
        if row is None or col is None or p.shape is None:
            return None
        rows, cols = p.shape
        if not (-0.5 <= row <= rows - 0.5 and -0.5 <= col <= cols - 0.5):
            return None
        return float(row), float(col)

    def _read_out(self, p: _Pane, rc) -> None:
        if rc is None or self._geom is None or p.plane is None:
            if self.readout is not None:
                self.readout = None
                self._w_readout.value = ""
            return
        from ctkit.convert import index_to_world

        i, j, k = plane_voxel(self._geom.size, p.plane, p.index, *rc)
        x, y, z = index_to_world(self._geom, np.array([[i, j, k]], float))[0]
        hu = None if self._arr is None else float(self._arr[k, j, i])
        self.readout = {"ijk": (i, j, k), "world_mm": (round(float(x), 3), round(float(y), 3), round(float(z), 3)),
                        "HU": hu}
        value = "" if hu is None else f": <b>{hu:.0f} HU</b>"
        self._w_readout.value = (f"{p.plane} &middot; voxel ({i}, {j}, {k}) &middot; "
                                 f"({x:.1f}, {y:.1f}, {z:.1f}) mm{value}")

    def _clear_readout(self, change=None) -> None:
        self.readout = None
        self._w_readout.value = ""

    def _emit(self, kind, rc, event) -> None:
        row, col = (None, None) if rc is None else rc
        for h in list(self._handlers):
            h(kind, row, col, event)

    def _on_msg(self, widget, content, buffers) -> None:
        """A message of the browser: the mouse over the views or a key."""
        if content.get("type") == "key":
            self._on_key(str(content.get("key") or ""))
        elif content.get("type") == "mouse":
            n = content.get("pane")
            event = ViewerEvent(kind=str(content.get("kind")), button=int(content.get("button") or 0),
                                buttons=int(content.get("buttons") or 0), step=float(content.get("step") or 0),
                                modifiers=tuple(content.get("modifiers") or ()), x=float(content.get("x") or 0),
                                y=float(content.get("y") or 0), pane=None if n is None else int(n))
            self._on_event(event, content.get("row"), content.get("col"))

    def _on_event(self, event: ViewerEvent, row, col) -> None:
        if self._main.shape is None:
            return
        kind, n = event.kind, event.pane
        p = None
        if n is not None and 0 <= n < 3 and (n == 0 or self._panes == 3):
            p = (self._main, *self._sides)[n]
        rc = None if p is None else self._pixel(p, row, col)
        g = self._gesture
        if g is not None and kind == "move" and not event.buttons & 2:
            self._gesture = g = None  # the right button came up outside the canvas: the drag ended there
        if g is not None and kind in ("move", "release"):
            self._gesture_step(g, event, done=kind == "release")
            return
        if kind == "scroll":
            if rc is None:
                return
            if n == 0:
                self._emit("scroll", rc, event)
            else:
                self._step_side(n, int(np.sign(event.step)))
            return
        if kind == "press":
            if rc is None:
                return
            if event.button == 3:
                self._gesture = {"kind": "window", "pane": n, "start": (event.x, event.y), "moved": False,
                                 "window": self.window(), "press": (rc, event)}
                return
            if event.button == 1 and self._geom is not None and p.plane is not None:
                ijk = crosshair_from_pixel(self._geom.size, p.plane, p.index, *rc)
                if n == 0:
                    self._move_in_plane(ijk)
                else:
                    self.move_crosshair(ijk)
                    return
            if n == 0:
                self._emit("press", rc, event)
            return
        if kind == "release":
            if n == 0:
                self._emit("release", rc, event)
            return
        if kind == "leave":
            self._read_out(self._main, None)
            if self._hovering_main:
                self._hovering_main = False
                self._emit("leave", None, event)
            return
        # a move without a gesture of the viewer
        self._read_out(p, rc) if p is not None else self._read_out(self._main, None)
        dragging = bool(event.buttons)
        if n == 0 and rc is not None:
            self._hovering_main = True
            self._emit("drag" if dragging else "move", rc, event)
        elif self._hovering_main and not dragging:
            self._hovering_main = False
            self._emit("leave", None, event)

    def _move_in_plane(self, ijk) -> None:
        """A left click in the large view: the crosshair moves within its slice, the small views follow."""
        self.crosshair = tuple(ijk)
        with self.lock:
            if self._panes == 3:
                self._update_sides()
            self._update_crosshair()
        self.redraw()

    def _step_side(self, n: int, step: int) -> None:
        if not step or self.crosshair is None:
            return
        plane = (self._main, *self._sides)[n].plane
        ijk = list(self.crosshair)
        a = NORMAL[plane]
        ijk[a] = ijk[a] + step
        self.move_crosshair(ijk)

    def _gesture_step(self, g: dict, event: ViewerEvent, *, done: bool) -> None:
        dx, dy = event.x - g["start"][0], event.y - g["start"][1]  # canvas pixels, y down
        if abs(dx) > _CLICK_PX or abs(dy) > _CLICK_PX:
            g["moved"] = True
        if g["moved"] and g["window"] is not None and self._set_window is not None:
            hu_per_px = max(1.0, (self._hu_range[1] - self._hu_range[0]) / 400.0)
            with contextlib.suppress(Exception):
                self._w_preset.value = "window"
            self._set_window(drag_window(g["window"], dx, dy, hu_per_px=hu_per_px))
        if done and not g["moved"] and g["pane"] == 0:  # a right click: the widget's
            rc, press = g["press"]
            self._emit("press", rc, press)
            self._emit("release", rc, event)
        if done:
            self._gesture = None

    def _on_key(self, key: str) -> None:
        key = key.lower()
        if key in ("ctrl+z", "cmd+z", "meta+z"):
            if self._undo is not None:
                self._undo()
            return
        if key == "r":
            self.reset_view()
            return
        if key == "v":
            self.set_panes(1 if self._panes == 3 else 3)
            return
        if key in _PLANE_KEYS and self._plane_w is not None:
            self._plane_w.value = _PLANE_KEYS[key]
            return
        step = 1 if key in _KEYS_UP else -1 if key in _KEYS_DOWN else 0
        if step and self._slice_w is not None:
            w = self._slice_w
            w.value = min(max(int(w.value) + step, int(w.min)), int(w.max))

    def _on_preset(self, change) -> None:
        if change["new"] != "window":
            self.set_window(change["new"])

    def close(self) -> None:
        """Close the canvas and the viewer's controls."""
        for w in (self.widget, self._w_layout, self._w_preset, self._w_reset, self._w_readout, self.bar,
                  self.panel):
            w.close()
