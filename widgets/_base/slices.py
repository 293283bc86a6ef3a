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

Every change updates artists (``set_data``, limits, line positions) and asks
the browser for one frame (``draw_idle``); no axes are made again.
"""

from __future__ import annotations

import contextlib
import functools
import io
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from ctkit.render import PLANES, WINDOWS, index_to_plane, plane_spacing, plane_voxel

from .canvas import canvas_class
from .deps import require_ipympl, require_ipywidgets
from .viewgeom import (
    NORMAL,
    crosshair_from_pixel,
    drag_window,
    full_range_window,
    orientation_labels,
    pan_limits,
    screen_flips,
    zoom_limits,
)

__all__ = ["SliceViewer", "WINDOW_PRESETS"]

#: Window presets of the viewer's menu: (level, width) HU; "full range" is the volume's.
WINDOW_PRESETS = {"bone": WINDOWS["bone"], "soft tissue": WINDOWS["soft"], "lung": WINDOWS["lung"]}
_FULL = "full range"
_ZOOM_STEP = 1.25
_MIN_FRAME_S = 0.03  # frames drawn at once during a drag come no closer than this
_CLICK_PX = 4  # a right press and release closer than this is a click, not a window drag
_MARKER_STYLE = {"color": "#ffc040", "fontsize": 11, "fontweight": "bold", "zorder": 8}
_KEYS_UP, _KEYS_DOWN = {"up", "pageup", "arrowup"}, {"down", "pagedown", "arrowdown"}
_PLANE_KEYS = {"1": "axial", "2": "coronal", "3": "sagittal", "a": "axial", "c": "coronal", "s": "sagittal"}


class _Pane:
    """One view: its axes, picture, letters and crosshair lines, and what it shows."""

    def __init__(self, figure, rect, *, cross_colour: str):
        self.ax = figure.add_axes(rect)
        self.ax.set_axis_off()
        self.ax.set_facecolor("black")
        self.image = None
        self.plane = None
        self.index = None
        self.shape = None
        self.pixel_mm = (1.0, 1.0)
        self.full = None  # (xlim, ylim) showing the whole picture in radiological orientation
        t = self.ax.transAxes
        self.letters = {
            "left": self.ax.text(0.01, 0.5, "", transform=t, ha="left", va="center", **_MARKER_STYLE),
            "right": self.ax.text(0.99, 0.5, "", transform=t, ha="right", va="center", **_MARKER_STYLE),
            "top": self.ax.text(0.5, 0.99, "", transform=t, ha="center", va="top", **_MARKER_STYLE),
            "bottom": self.ax.text(0.5, 0.01, "", transform=t, ha="center", va="bottom", **_MARKER_STYLE),
        }
        kw = {"color": cross_colour, "lw": 0.8, "alpha": 0.7, "ls": "--", "visible": False, "zorder": 3}
        self.hline = self.ax.axhline(0.0, **kw)
        self.vline = self.ax.axvline(0.0, **kw)

    def set_visible(self, on: bool) -> None:
        self.ax.set_visible(on)


class SliceViewer:
    """Slice views in an ipympl figure: the widget's plane (and the two others), zoom, pan, window and markers.

    Parameters
    ----------
    size_px : int
        Height of the figure in pixels; the large view is square, the
        three-view layout adds half as much to the right.
    css_class : str
        CSS class of the canvas widget (a stable selector for browser tests).
    panes : {1, 3}
        One view, or three linked views.
    readout : bool
        Show the HU read-out line under the views.

    Attributes
    ----------
    widget : ipympl Canvas
        The canvas (its mouse and keys are the viewer's).
    panel : ipywidgets.VBox
        The viewer's bar (layout, window preset, reset view), the canvas and the read-out.
    lock : threading.RLock
        Held while the figure is changed or drawn.
    draws : int
        Frames drawn for the browser so far.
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
        backend = require_ipympl()
        ipw = require_ipywidgets()
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle

        if panes not in (1, 3):
            from ctkit.errors import ParameterError

            raise ParameterError(f"panes must be 1 or 3, got {panes!r}")
        self.lock = threading.RLock()
        self._size_px = int(size_px)
        dpi = 100
        self.figure = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi, facecolor="black")
        canvas = canvas_class()(self.figure)
        canvas.__dict__["_ctkit_lock"] = self.lock
        self._manager = backend.FigureManager(canvas, id(self) & 0xFFFF)
        if getattr(self._manager, "key_press_handler_id", None) is not None:  # matplotlib's keys (s: save...)
            canvas.mpl_disconnect(self._manager.key_press_handler_id)
        canvas.toolbar_visible = False
        canvas.header_visible = False
        canvas.footer_visible = False
        canvas.resizable = False
        canvas.capture_scroll = True
        canvas.add_class(css_class)
        self.widget = canvas
        self._main = _Pane(self.figure, (0, 0, 1, 1), cross_colour="#40c0ff")
        self.ax = self._main.ax
        self._sides = [_Pane(self.figure, (2 / 3, 0.5, 1 / 3, 0.5), cross_colour="#40c0ff"),
                       _Pane(self.figure, (2 / 3, 0.0, 1 / 3, 0.5), cross_colour="#40c0ff")]
        for p in self._sides:
            p.set_visible(False)
        self._circles: list = []
        self._cursor = Circle((0, 0), 1.0, fill=False, color="yellow", lw=1.2, visible=False, zorder=5)
        self.ax.add_patch(self._cursor)
        self._handlers: list[Callable] = []
        self._limits: dict = {}  # plane -> (xlim, ylim) as zoomed and panned
        self._gesture = None
        self._hovering_main = False
        self._events = threading.local()  # ``busy``: this thread handles a browser event
        self._drawn_at = 0.0
        self.draws = 0
        self.crosshair = None
        self.readout = None
        self._geom = self._arr = self._render = self._plane_w = self._slice_w = None
        self._get_window = self._set_window = self._undo = None
        self._hu_range = (-1024.0, 3071.0)
        self._panes = 1
        for name in ("button_press_event", "motion_notify_event", "button_release_event", "scroll_event"):
            canvas.mpl_connect(name, self._browser(self._on_event))
        canvas.mpl_connect("key_press_event", self._browser(self._on_key))
        canvas.mpl_connect("draw_event", self._on_draw)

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
        if plane is not None:
            plane.observe(self._clear_readout, names="value")

    @property
    def panes(self) -> int:
        """1 or 3 views."""
        return self._panes

    @property
    def views(self) -> tuple:
        """The large view and the two small ones (each with ``plane``, ``index``, ``image``, ``ax``)."""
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
        s = self._size_px
        with self.lock:
            if n == 3:
                self.figure.set_size_inches(1.5 * s / 100, s / 100, forward=True)
                self._main.ax.set_position((0, 0, 2 / 3, 1))
            else:
                self.figure.set_size_inches(s / 100, s / 100, forward=True)
                self._main.ax.set_position((0, 0, 1, 1))
            for p in self._sides:
                p.set_visible(n == 3)
            self._update_sides()
            self._update_crosshair()
        self.redraw()

    # -- content (the SliceCanvas face) ------------------------------------------------------------
    def show(self, rgb: np.ndarray, pixel_mm, *, redraw: bool = True) -> None:
        """Show the widget's (rows, cols, 3) uint8 picture of its plane; pixels are ``pixel_mm`` = (row, col) mm."""
        plane, index = self._main_slice()
        with self.lock:
            self._set_pane(self._main, plane, index, rgb, pixel_mm)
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
        from matplotlib.patches import Circle

        with self.lock:
            for c in self._circles:
                c.remove()
            self._circles = []
            rmm, cmm = self._main.pixel_mm
            for row, col, r_mm, colour, style in circles:
                patch = Circle((col * cmm, row * rmm), r_mm, fill=False, color=colour, lw=1.5, ls=style, zorder=4)
                self.ax.add_patch(patch)
                self._circles.append(patch)
        if redraw:
            self.redraw()

    def set_cursor(self, row: float | None, col: float | None = None, radius_mm: float = 1.0, *,
                   colour="yellow", redraw: bool = True) -> None:
        """Show the brush ring at (row, col) pixels with ``radius_mm`` (``row=None`` hides it)."""
        with self.lock:
            if row is None:
                if not self._cursor.get_visible():
                    return
                self._cursor.set_visible(False)
            else:
                rmm, cmm = self._main.pixel_mm
                self._cursor.set_center((col * cmm, row * rmm))
                self._cursor.set_radius(radius_mm)
                self._cursor.set_color(colour)
                self._cursor.set_visible(True)
        if redraw:
            self.redraw()

    def redraw(self) -> None:
        """A new frame for the browser.

        While the viewer handles the browser's mouse or keys the frame is
        drawn and sent at once (one round trip less); otherwise, and when the
        last frame is younger than :data:`_MIN_FRAME_S` (a fast drag), the
        browser is asked to fetch one (nothing happens without a browser).
        """
        if getattr(self._events, "busy", False) and time.perf_counter() - self._drawn_at > _MIN_FRAME_S:
            self.widget.draw()
            self._drawn_at = time.perf_counter()
        else:
            self.widget.draw_idle()

    def png(self) -> bytes:
        """The figure as PNG bytes (drawn with Agg here, whether or not a browser shows it)."""
        buf = io.BytesIO()
        with self.lock:
            self.figure.savefig(buf, format="png", facecolor=self.figure.get_facecolor())
        return buf.getvalue()

    def on_mouse(self, handler: Callable) -> None:
        """Call ``handler(kind, row, col, event)`` on mouse events over the large view.

        ``kind`` is ``"press"``, ``"drag"`` (moved with a button down),
        ``"move"`` (no button), ``"release"``, ``"scroll"`` or ``"leave"``
        (row and col None). Zoom, pan and window drags are the viewer's and
        are not passed on; a right click is (on its release).
        """
        self._handlers.append(handler)

    def pixel_of(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """(row, col) pixel of a point in the large view's mm coordinates."""
        rmm, cmm = self._main.pixel_mm
        return y_mm / rmm, x_mm / cmm

    @property
    def draw_seconds(self) -> list[float]:
        """Kernel time of the latest frames (at most 50): Agg drawing, PNG encoding and sending, s each."""
        return list(self.widget.__dict__.get("_ctkit_draw_s", ()))

    # -- zoom, pan, window -------------------------------------------------------------------------
    def view_limits(self, pane: int = 0) -> tuple[tuple[float, float], tuple[float, float]]:
        """(xlim, ylim) of a view in mm (0: the large one; 1, 2: the small ones); flipped axes run backwards."""
        ax = (self._main, *self._sides)[pane].ax
        return tuple(float(v) for v in ax.get_xlim()), tuple(float(v) for v in ax.get_ylim())

    def zoom(self, factor: float, centre_mm=None, *, pane: int = 0, redraw: bool = True) -> None:
        """Zoom a view by ``factor`` (> 1: closer) about ``centre_mm`` (x, y) (default: the view's centre)."""
        p = (self._main, *self._sides)[pane]
        if p.full is None:
            return
        with self.lock:
            (x0, x1), (y0, y1) = p.ax.get_xlim(), p.ax.get_ylim()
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
            xl = pan_limits(p.ax.get_xlim(), dx_mm, full=p.full[0])
            yl = pan_limits(p.ax.get_ylim(), dy_mm, full=p.full[1])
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
    def _browser(self, handler):
        """``handler`` of the browser's events, during which :meth:`redraw` draws at once."""

        @functools.wraps(handler)
        def run(event):
            self._events.busy = True
            try:
                handler(event)
            finally:
                self._events.busy = False

        return run

    def _main_slice(self):
        if self._plane_w is None or self._slice_w is None:
            return None, None
        return self._plane_w.value, int(self._slice_w.value)

    def _set_pane(self, p: _Pane, plane, index, rgb, pixel_mm) -> None:
        rows, cols = rgb.shape[:2]
        rmm, cmm = float(pixel_mm[0]), float(pixel_mm[1])
        extent = (-0.5 * cmm, (cols - 0.5) * cmm, (rows - 0.5) * rmm, -0.5 * rmm)
        new_grid = (rows, cols) != p.shape or (rmm, cmm) != p.pixel_mm or plane != p.plane
        if p.image is None:
            p.image = p.ax.imshow(rgb, extent=extent, interpolation="nearest", origin="upper", aspect="equal",
                                  zorder=1)
        else:
            p.image.set_data(rgb)
            if new_grid:
                p.image.set_extent(extent)
        p.index = index
        if new_grid:
            fc, fr = (False, False) if self._geom is None or plane is None else screen_flips(self._geom.direction,
                                                                                             plane)
            xl = (extent[1], extent[0]) if fc else (extent[0], extent[1])
            yl = (extent[3], extent[2]) if fr else (extent[2], extent[3])
            p.shape, p.pixel_mm, p.plane, p.full = (rows, cols), (rmm, cmm), plane, (xl, yl)
            letters = ({} if self._geom is None or plane is None
                       else orientation_labels(self._geom.direction, plane, (fc, fr)))
            for side, text in p.letters.items():
                text.set_text(letters.get(side, ""))
            self._set_limits(p, *self._limits.get(plane, p.full), remember=False)
            p.ax.apply_aspect()  # mouse positions map right before the first draw too

    def _set_limits(self, p: _Pane, xl, yl, *, remember: bool = True) -> None:
        p.ax.set_xlim(*xl)
        p.ax.set_ylim(*yl)
        if remember and p.plane is not None:
            if (tuple(xl), tuple(yl)) == p.full:
                self._limits.pop(p.plane, None)
            else:
                self._limits[p.plane] = (tuple(xl), tuple(yl))

    def _side_planes(self):
        plane, _ = self._main_slice()
        return [q for q in PLANES if q != plane] if plane is not None else []

    def _update_sides(self) -> None:
        """Draw the two small views at the crosshair (nothing in the one-view layout)."""
        if self._panes != 3 or self._render is None or self.crosshair is None:
            return
        for p, plane in zip(self._sides, self._side_planes()):
            index = self.crosshair[NORMAL[plane]]
            self._set_pane(p, plane, index, self._render(plane, index),
                           plane_spacing(self._geom.spacing, plane))

    def _update_crosshair(self) -> None:
        if self.crosshair is None or self._geom is None:
            return
        for p in (self._main, *self._sides):
            on = p.plane is not None and p.full is not None and (self._panes == 3 or p is not self._main)
            if on:
                row, col, _ = index_to_plane(self._geom.size, p.plane, self.crosshair)
                rmm, cmm = p.pixel_mm
                p.hline.set_ydata([row * rmm, row * rmm])
                p.vline.set_xdata([col * cmm, col * cmm])
            p.hline.set_visible(on)
            p.vline.set_visible(on)

    def _pane_of(self, event):
        if event.inaxes is None:
            return None
        for n, p in enumerate((self._main, *self._sides)):
            if event.inaxes is p.ax and p.ax.get_visible() and p.shape is not None:
                return n
        return None

    def _pixel(self, p: _Pane, event):
        if event.xdata is None:
            return None
        rmm, cmm = p.pixel_mm
        row, col = event.ydata / rmm, event.xdata / cmm
        rows, cols = p.shape
        if not (-0.5 <= row <= rows - 0.5 and -0.5 <= col <= cols - 0.5):
            return None
        return row, col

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

    def _on_event(self, event) -> None:
        if self._main.shape is None:
            return
        name = event.name
        n = self._pane_of(event)
        g = self._gesture
        if g is not None and name in ("motion_notify_event", "button_release_event"):
            self._gesture_step(g, event, done=name == "button_release_event")
            return
        p = None if n is None else (self._main, *self._sides)[n]
        rc = None if p is None else self._pixel(p, event)
        mods = set(getattr(event, "modifiers", None) or ())
        if name == "scroll_event":
            if rc is None:
                return
            if mods & {"ctrl", "alt", "cmd", "meta"}:
                self.zoom(_ZOOM_STEP ** float(np.sign(event.step or 0)), (event.xdata, event.ydata), pane=n)
            elif n == 0:
                self._emit("scroll", rc, event)
            else:
                self._step_side(n, int(np.sign(event.step or 0)))
            return
        if name == "button_press_event":
            if rc is None:
                return
            button = int(getattr(event, "button", 1) or 1)
            if button == 2 or (button == 1 and "ctrl" in mods):
                self._gesture = {"kind": "pan", "pane": n, "start": (event.x, event.y),
                                 "inv": p.ax.transData.inverted().frozen(),
                                 "lims": (p.ax.get_xlim(), p.ax.get_ylim())}
                return
            if button == 3:
                self._gesture = {"kind": "window", "pane": n, "start": (event.x, event.y), "moved": False,
                                 "window": self.window(), "press": (rc, event)}
                return
            if button == 1 and self._geom is not None and p.plane is not None:
                ijk = crosshair_from_pixel(self._geom.size, p.plane, p.index, *rc)
                if n == 0:
                    self._move_in_plane(ijk)
                else:
                    self.move_crosshair(ijk)
                    return
            if n == 0:
                self._emit("press", rc, event)
            return
        if name == "button_release_event":
            if n == 0:
                self._emit("release", rc, event)
            return
        # motion without a gesture of the viewer
        self._read_out(p, rc) if p is not None else self._read_out(self._main, None)
        dragging = bool(getattr(event, "buttons", None))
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

    def _gesture_step(self, g: dict, event, *, done: bool) -> None:
        n = g["pane"]
        p = (self._main, *self._sides)[n]
        if g["kind"] == "pan":
            if event.x is not None:
                a = g["inv"].transform(g["start"])
                b = g["inv"].transform((event.x, event.y))
                (x0, x1), (y0, y1) = g["lims"]
                dx, dy = a[0] - b[0], a[1] - b[1]
                with self.lock:
                    self._set_limits(p, pan_limits((x0, x1), dx, full=p.full[0]), pan_limits((y0, y1), dy,
                                                                                              full=p.full[1]))
                self.redraw()
        else:
            dx, dy = event.x - g["start"][0], event.y - g["start"][1]
            if abs(dx) > _CLICK_PX or abs(dy) > _CLICK_PX:
                g["moved"] = True
            if g["moved"] and g["window"] is not None:
                hu_per_px = max(1.0, (self._hu_range[1] - self._hu_range[0]) / 400.0)
                with contextlib.suppress(Exception):
                    self._w_preset.value = "window"
                self._set_window(drag_window(g["window"], dx, -dy, hu_per_px=hu_per_px))
            if done and not g["moved"] and n == 0:  # a right click: the widget's
                rc, press = g["press"]
                self._emit("press", rc, press)
                self._emit("release", rc, event)
        if done:
            self._gesture = None

    def _on_key(self, event) -> None:
        key = (event.key or "").lower()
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

    def _on_draw(self, event) -> None:
        self.draws += 1

    def close(self) -> None:
        """Close the canvas and the viewer's controls."""
        with contextlib.suppress(Exception):
            self._manager.toolbar.close()
        for w in (self.widget, self._w_layout, self._w_preset, self._w_reset, self._w_readout, self.bar,
                  self.panel):
            w.close()
