"""The slice view of the widgets: an ipympl canvas that reports the mouse, and the slice view's parameters.

:class:`SliceCanvas` draws a slice picture with square pixels in mm and gives
mouse presses, drags and releases in pixel coordinates; :class:`SliceParams`
is the mixin of every widget with a slice view (``plane``, ``index``,
``window``, ``opacity``).
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from .checks import check_fraction, check_slice, check_window
from .deps import require_ipympl

__all__ = ["SliceCanvas", "SliceParams", "canvas_class", "step_slice"]


def step_slice(slider, event) -> None:
    """The mouse wheel over a slice view: one slice per notch, kept within the slider's range."""
    step = int(np.sign(getattr(event, "step", 0) or 0))
    if step:
        slider.value = min(max(slider.value + step, 0), slider.max)


# --------------------------------------------------------------------------- the ipympl slice canvas

_CANVAS_CLASS = None


def canvas_class():
    """ipympl's Canvas with drawing serialised by a lock (updates may come from several threads)."""
    global _CANVAS_CLASS
    if _CANVAS_CLASS is None:
        backend = require_ipympl()

        class _LockedCanvas(backend.Canvas):
            def draw(self):
                lock = self.__dict__.get("_ctkit_lock")
                t0 = time.perf_counter()
                with lock if lock is not None else contextlib.nullcontext():
                    super().draw()
                times = self.__dict__.setdefault("_ctkit_draw_s", [])  # draw, encode and send, s
                times.append(time.perf_counter() - t0)
                del times[:-50]

            def get_diff_image(self):
                """The frame for the browser: the whole figure as PNG at compression level 1.

                matplotlib sends the difference to the last frame instead, but
                the browser drops a frame when the next one comes before it
                has loaded: after a diff that leaves the picture stale. Frames
                drawn at once in answer to a key or the mouse can come that
                fast. PIL's default level 6 takes about half again as long and
                saves only a few per cent of bytes, which do not matter between
                the kernel and a local browser.
                """
                from PIL import Image

                if not self._png_is_old:
                    return None
                pixels = np.asarray(self.get_renderer().buffer_rgba())
                self.set_image_mode("full")
                self._last_buff = pixels.view(np.uint32).squeeze(2).copy()
                self._force_full = False
                self._png_is_old = False
                with io.BytesIO() as png:
                    Image.fromarray(pixels).save(png, format="png", compress_level=1)
                    return png.getvalue()

        _CANVAS_CLASS = _LockedCanvas
    return _CANVAS_CLASS


class SliceCanvas:
    """A slice picture in an ipympl figure that reports mouse presses, drags and releases.

    The picture is an (rows, cols, 3) uint8 array drawn with square pixels in
    mm; circles (seed bubbles, the brush) are drawn over it in mm. Mouse
    events are given to the handlers in the picture's (row, col) pixel
    coordinates (fractional; row 0 at the top).

    Parameters
    ----------
    size_px : int
        Width and height of the figure in pixels.
    css_class : str
        CSS class of the canvas widget (a stable selector for browser tests).

    Attributes
    ----------
    widget : ipympl Canvas
        The ipywidget to place in a layout.
    lock : threading.RLock
        Held while the figure is changed or drawn.
    draws : int
        Frames drawn for the browser so far.

    Examples
    --------
    >>> import numpy as np
    >>> c = SliceCanvas(size_px=120)
    >>> c.show(np.zeros((10, 20, 3), np.uint8), (1.0, 0.5))
    >>> c.png()[:4] == b"\\x89PNG"
    True
    >>> c.close()
    """

    def __init__(self, *, size_px: int = 420, css_class: str = "ctkit-slice-canvas"):
        backend = require_ipympl()
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle

        self.lock = threading.RLock()
        dpi = 100
        self.figure = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi, facecolor="black")
        canvas = canvas_class()(self.figure)
        canvas.__dict__["_ctkit_lock"] = self.lock
        self._manager = backend.FigureManager(canvas, id(self) & 0xFFFF)
        canvas.toolbar_visible = False
        canvas.header_visible = False
        canvas.footer_visible = False
        canvas.resizable = False
        canvas.capture_scroll = True
        canvas.add_class(css_class)
        self.widget = canvas
        self.ax = self.figure.add_axes((0, 0, 1, 1))
        self.ax.set_axis_off()
        self.ax.set_facecolor("black")
        self._image = None
        self._shape = None
        self._pixel_mm = (1.0, 1.0)
        self._circles: list = []
        self._cursor = Circle((0, 0), 1.0, fill=False, color="yellow", lw=1.2, visible=False, zorder=5)
        self.ax.add_patch(self._cursor)
        self._handlers: list[Callable] = []
        self.draws = 0
        for name in ("button_press_event", "motion_notify_event", "button_release_event", "scroll_event"):
            canvas.mpl_connect(name, self._on_event)
        canvas.mpl_connect("draw_event", self._on_draw)

    # -- content
    def show(self, rgb: np.ndarray, pixel_mm, *, redraw: bool = True) -> None:
        """Show an (rows, cols, 3) uint8 picture whose pixels are ``pixel_mm`` = (row, col) mm."""
        rows, cols = rgb.shape[:2]
        rmm, cmm = float(pixel_mm[0]), float(pixel_mm[1])
        with self.lock:
            extent = (-0.5 * cmm, (cols - 0.5) * cmm, (rows - 0.5) * rmm, -0.5 * rmm)
            if self._image is None:
                self._image = self.ax.imshow(rgb, extent=extent, interpolation="nearest", origin="upper",
                                             aspect="equal", zorder=1)
            else:
                self._image.set_data(rgb)
                if (rows, cols) != self._shape or (rmm, cmm) != self._pixel_mm:
                    self._image.set_extent(extent)
            if (rows, cols) != self._shape or (rmm, cmm) != self._pixel_mm:
                self.ax.set_xlim(extent[0], extent[1])
                self.ax.set_ylim(extent[2], extent[3])
                self.ax.apply_aspect()  # mouse positions map right before the first draw too
            self._shape, self._pixel_mm = (rows, cols), (rmm, cmm)
        if redraw:
            self.redraw()

    def set_circles(self, circles: Sequence[tuple], *, redraw: bool = True) -> None:
        """Draw circles ``(row, col, radius_mm, colour, linestyle)`` (row/col in pixels) over the picture."""
        from matplotlib.patches import Circle

        with self.lock:
            for c in self._circles:
                c.remove()
            self._circles = []
            rmm, cmm = self._pixel_mm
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
                rmm, cmm = self._pixel_mm
                self._cursor.set_center((col * cmm, row * rmm))
                self._cursor.set_radius(radius_mm)
                self._cursor.set_color(colour)
                self._cursor.set_visible(True)
        if redraw:
            self.redraw()

    def redraw(self) -> None:
        """Ask the browser for a new frame (drawn when it asks back; nothing happens without a browser)."""
        self.widget.draw_idle()

    def png(self) -> bytes:
        """The figure as PNG bytes (drawn with Agg here, whether or not a browser shows it)."""
        buf = io.BytesIO()
        with self.lock:
            self.figure.savefig(buf, format="png", facecolor=self.figure.get_facecolor())
        return buf.getvalue()

    # -- mouse
    def on_mouse(self, handler: Callable) -> None:
        """Call ``handler(kind, row, col, event)`` on mouse events over the picture.

        ``kind`` is ``"press"``, ``"drag"`` (moved with a button down),
        ``"move"`` (no button), ``"release"``, ``"scroll"`` or ``"leave"``
        (row and col None). ``event`` is matplotlib's event (``button``,
        ``step``, ``modifiers``...).
        """
        self._handlers.append(handler)

    def pixel_of(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """(row, col) pixel of a point in the axes' mm coordinates."""
        rmm, cmm = self._pixel_mm
        return y_mm / rmm, x_mm / cmm

    def _on_event(self, event) -> None:
        if self._shape is None:
            return
        kind = {"button_press_event": "press", "button_release_event": "release",
                "scroll_event": "scroll"}.get(event.name)
        if kind is None:
            kind = "drag" if getattr(event, "buttons", None) else "move"
        inside = event.inaxes is self.ax and event.xdata is not None
        row = col = None
        if inside:
            row, col = self.pixel_of(event.xdata, event.ydata)
            rows, cols = self._shape
            if not (-0.5 <= row <= rows - 0.5 and -0.5 <= col <= cols - 0.5):
                inside = False
        if not inside:
            if kind in ("press", "scroll"):
                return
            if kind == "move":
                kind = "leave"
            if kind == "drag":
                return
        for h in list(self._handlers):
            h(kind, row, col, event)

    def _on_draw(self, event) -> None:
        self.draws += 1

    def close(self) -> None:
        """Close the canvas widget (and its toolbar)."""
        with contextlib.suppress(Exception):
            self._manager.toolbar.close()
        self.widget.close()


# --------------------------------------------------------------------------- slice view parameters


class SliceParams:
    """Mixin of the widgets with a slice view: its ``plane``, ``index``, ``window`` and ``opacity`` parameters.

    The widget has ``_geom`` (the volume's geometry), ``_w_plane`` (the plane
    control), ``_w_slice`` (the slice slider), ``_window``, ``_opacity`` and
    ``_ready`` (False until its constructor has set the parameters).
    """

    @property
    def slice_viewer(self):
        """The :class:`~widgets._base.slices.SliceViewer` drawing the slices (None where the widget has none)."""
        return getattr(self, "_canvas", None)

    def _n_slices(self, plane: str) -> int:
        nx, ny, nz = self._geom.size
        return {"axial": nz, "coronal": ny, "sagittal": nx}[plane]

    def _check_slice_params(self, plane, index, window, opacity):
        """(plane, its slice count, slice index, window, opacity) of ``set_params``, checked; None: unchanged."""
        new_plane, n, index = check_slice(plane, index, shown=self._w_plane.value, ready=self._ready,
                                          n_slices=self._n_slices)
        if window is not None:
            window = check_window(window)
        if opacity is not None:
            opacity = check_fraction(opacity, "opacity")
        return new_plane, n, index, window, opacity

    def _set_slice_params(self, plane, n, index, window, opacity) -> None:
        """Set what :meth:`_check_slice_params` gave (in the widget's quiet block)."""
        self._w_plane.value = plane
        self._w_slice.max = n - 1
        if index is not None:
            self._w_slice.value = int(index)
        if window is not None:
            self._window = window
            self._window_changed()
        if opacity is not None:
            self._opacity = opacity

    def _window_changed(self) -> None:
        """Forget the grey slices drawn with the old window."""
        self._grey_cache.clear()


