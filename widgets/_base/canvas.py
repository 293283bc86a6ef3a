"""The slice view of the widgets: the browser canvas of the slice viewer, the wheel's slice step, the slice parameters.

:func:`canvas_class` is the viewer's canvas, an anywidget whose front end
(``slices.js`` next to this module) draws the pictures the kernel sends as raw
RGB bytes, with their overlays, and zooms and pans in the browser;
:func:`step_slice` is the wheel's slice step. Both are used by
:class:`~widgets._base.slices.SliceViewer` (``SliceCanvas`` is its old name,
kept working); :class:`SliceParams` is the mixin of every widget with a slice
view (``plane``, ``index``, ``window``, ``opacity``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctkit.render import plane_of, window_to_uint8

from .checks import check_fraction, check_slice, check_window
from .deps import require_anywidget

__all__ = ["SliceCanvas", "SliceParams", "canvas_class", "step_slice"]


def step_slice(slider, event) -> None:
    """The mouse wheel over a slice view: one slice per notch, kept within the slider's range."""
    step = int(np.sign(getattr(event, "step", 0) or 0))
    if step:
        slider.value = min(max(slider.value + step, 0), slider.max)


# --------------------------------------------------------------------------- the browser canvas

_CANVAS_CLASS = None
_ESM = Path(__file__).with_name("slices.js")


def canvas_class():
    """The slice viewer's canvas widget (an anywidget; its state is what the browser draws).

    Traits, all synced: ``width``, ``height`` (CSS pixels), ``n_panes`` (1
    or 3), ``panes`` (per view: ``plane``, ``index``, ``rows``, ``cols``,
    ``rmm``, ``cmm`` (pixel size, mm), ``full`` (limits of the whole picture),
    ``letters``, ``cross`` (crosshair row, col or None); None for a view not
    shown), ``pic0``..``pic2`` (each view's picture, rows x cols x 3 uint8
    bytes), ``limits`` (per view (x0, x1), (y0, y1) mm; the browser sets them
    when it zooms or pans), ``circles``, ``cursor``, ``outline`` (over the
    large view, in its pixels), ``volume_size`` (i, j, k voxels) and the
    slices either side of the large view's, rendered ahead (``ahead``:
    ``plane``, ``lo`` and ``hi`` slice index or None; ``ahead_lo``,
    ``ahead_hi`` their pictures), which the browser shows at once when a key
    or the wheel steps the slice, until the kernel's frame comes.
    """
    global _CANVAS_CLASS
    if _CANVAS_CLASS is None:
        anywidget = require_anywidget()
        import traitlets as t

        class _SliceCanvasWidget(anywidget.AnyWidget):
            _esm = _ESM
            width = t.Int(420).tag(sync=True)
            height = t.Int(420).tag(sync=True)
            n_panes = t.Int(1).tag(sync=True)
            panes = t.List([None, None, None]).tag(sync=True)
            pic0 = t.Bytes(b"").tag(sync=True)
            pic1 = t.Bytes(b"").tag(sync=True)
            pic2 = t.Bytes(b"").tag(sync=True)
            limits = t.List([None, None, None]).tag(sync=True)
            circles = t.List([]).tag(sync=True)
            cursor = t.List(None, allow_none=True).tag(sync=True)
            outline = t.List([]).tag(sync=True)
            volume_size = t.List(None, allow_none=True).tag(sync=True)
            ahead = t.Dict({}).tag(sync=True)
            ahead_lo = t.Bytes(b"").tag(sync=True)
            ahead_hi = t.Bytes(b"").tag(sync=True)

        _CANVAS_CLASS = _SliceCanvasWidget
    return _CANVAS_CLASS


def __getattr__(name):
    # SliceCanvas, the one-view canvas of the first widgets, is now the SliceViewer (same face, one view by
    # default); imported lazily because the viewer module builds on this one
    if name == "SliceCanvas":
        from .slices import SliceViewer

        return SliceViewer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------- slice view parameters


class SliceParams:
    """Mixin of the widgets with a slice view: its ``plane``, ``index``, ``window`` and ``opacity`` parameters.

    The widget has ``_geom`` (the volume's geometry), ``_arr`` (its HU array),
    ``_w_plane`` (the plane control), ``_w_slice`` (the slice slider),
    ``_window``, ``_opacity``, ``_grey_cache`` (a dict) and ``_ready`` (False
    until its constructor has set the parameters).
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

    def _cached_slice(self, key, make):
        """``make()`` kept under ``key`` in ``_grey_cache`` (at most 64 pictures, then the cache starts again)."""
        picture = self._grey_cache.get(key)
        if picture is None:
            picture = make()
            if len(self._grey_cache) > 64:
                self._grey_cache.clear()
            self._grey_cache[key] = picture
        return picture

    def _grey(self, plane: str, index: int) -> np.ndarray:
        """The windowed grey slice (cached: a range, label or overlay change redraws only what lies over it)."""
        return self._cached_slice((plane, index, tuple(self._window)),
                                  lambda: window_to_uint8(plane_of(self._arr, plane, index), *self._window))


