"""The slice view of the widgets: an ipympl canvas that reports the mouse, and the slice view's parameters.

:func:`canvas_class` is ipympl's canvas with drawing serialised by a lock, and
:func:`step_slice` the wheel's slice step, both used by
:class:`~widgets._base.slices.SliceViewer` (``SliceCanvas`` is its old name,
kept working); :class:`SliceParams`
is the mixin of every widget with a slice view (``plane``, ``index``,
``window``, ``opacity``).
"""

from __future__ import annotations

import contextlib
import io
import time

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


