"""ThresholdWidget: pick the bone's HU range with a live slice overlay, histogram and 3-D preview."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import SimpleITK as sitk

from ctkit.convert import array_to_image, geometry, image_to_array, image_to_local_grid, local_to_world
from ctkit.errors import ParameterError
from ctkit.render import LABEL_COLOURS, PLANES, WINDOWS, plane_of, plane_spacing, slice_rgb
from ctkit.segment import TISSUE_PRESETS, hu_histogram, suggest_threshold, threshold_hu

from ._base.canvas import SliceParams, step_slice
from ._base.checks import check_downsample
from ._base.controls import QuietControls, flow
from ._base.deps import require_ipywidgets
from ._base.hu import HURange
from ._base.params import PipelineParams
from ._base.pictures import mime_bundle, tiles_png
from ._base.scene import Scene, png_bytes
from ._base.slices import SliceViewer

__all__ = ["ThresholdWidget"]

#: Colour of the selected range, in the slice overlay (label 1) and the histogram.
RANGE_COLOUR = LABEL_COLOURS[0]
_OTSU = "bone (Otsu)"


def _whole_hu(value, name: str) -> int:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a whole number of HU, got {value!r}") from None
    if not math.isfinite(v) or v != int(v):
        raise ParameterError(f"{name} must be a whole number of HU (the slider moves in 1 HU steps), got {value!r}")
    return int(v)


def band_surface(grid, lower: float, upper: float, *, name: str = "values", integer: bool = True,
                 data_range=None):
    """Boundary of ``lower <= value <= upper`` on a local grid, as a triangle surface.

    The boundary of the band is the union of the two isosurfaces at the
    thresholds (they never meet), so one flying-edges pass over both levels
    gives it. For integer voxels the levels sit half an HU outside the
    inclusive range, between the last value out and the first value in.
    A side whose threshold lies beyond ``data_range`` (min, max) adds nothing.
    """
    import pyvista as pv

    off = 0.5 if integer else 0.0
    lo_v, hi_v = data_range if data_range is not None else (-np.inf, np.inf)
    levels = []
    if lower > lo_v:
        levels.append(lower - off)
    if upper < hi_v:
        levels.append(upper + off)
    if not levels or lower > hi_v or upper < lo_v:
        return pv.PolyData()
    return grid.contour(levels, scalars=name, method="flying_edges", compute_normals=True)


class ThresholdWidget(PipelineParams, SliceParams, QuietControls):
    """Global HU threshold with a range slider, histogram, slice overlay and 3-D preview.

    The slices are shown in the slice viewer every 2-D widget shares
    (:class:`~widgets._base.slices.SliceViewer`, :attr:`slice_viewer`): one or
    three linked views, zoom, pan, window/level by right drag and presets, the
    HU under the mouse; the voxels in range are drawn over the grey slices in
    :data:`RANGE_COLOUR`.

    Parameters
    ----------
    volume : SimpleITK.Image
        CT in HU (any real scalar pixel type; int16 usually).
    lower, upper : int
        Inclusive HU range of the tissue (226-3071 HU: the usual CT bone preset).
    preview_downsample : int
        The live 3-D preview contours every n-th voxel along each axis (n = 2:
        an eighth of the voxels); the "apply" button contours all of them.
    plane : {"axial", "coronal", "sagittal"}
        Plane of the slice view.
    index : int, optional
        Slice shown (default: the middle one).
    window : str or (level, width)
        Grey window of the slice view: a preset of :data:`ctkit.render.WINDOWS` or HU values.
    opacity : float
        Opacity of the overlay of the selected voxels, 0..1.
    view_size : (int, int)
        Size of the 3-D view in pixels.
    canvas_px : int
        Size of the slice viewer's figure in pixels (default the 3-D view's height).

    Attributes
    ----------
    widget : ipywidgets.VBox
        The range slider and presets, the slice viewer and 3-D view, the
        histogram with the slice controls, and the apply button.
    last_update : dict
        Timings (s) of the latest update: ``overlay_s`` (slice overlay and
        histogram), ``preview_s`` (3-D: contour, move to world, render),
        ``contour_s``, ``render_s`` and ``triangles``.

    Notes
    -----
    The widget does not display itself: put it last in a cell, or call
    ``display(w)``. Moving the slider redraws the slice overlay (one slice is
    thresholded, not the volume) and the histogram's shading at once; the 3-D
    preview is rendered on the kernel's main thread and only for the latest
    range when the slider moves faster than it renders (see
    :mod:`widgets._base.scene`). Exported notebooks show a static PNG of the
    slice, the 3-D view and the histogram (``_repr_mimebundle_``).

    Examples
    --------
    >>> from ctkit import data
    >>> from widgets.threshold import ThresholdWidget
    >>> ph = data.sphere(size=(32, 32, 16))
    >>> w = ThresholdWidget(ph.image, lower=200, upper=3071)
    >>> w.set_params(lower=300)
    >>> w.get_params()["segment__lower"], w.result.GetPixelIDTypeAsString()
    (300.0, '8-bit unsigned integer')
    >>> w.close()
    """

    _PIPELINE_NAMES = {"segment__lower": ("lower", None), "segment__upper": ("upper", None)}
    _FIXED = {"segment__method": "threshold", "segment__close_mm": 0.0, "segment__fill": "none",
              "segment__largest": False}

    def __init__(self, volume: sitk.Image, *, lower=226, upper=3071, preview_downsample: int = 2,
                 plane: str = "axial", index: int | None = None, window="bone", opacity: float = 0.45,
                 view_size=(400, 400), canvas_px: int | None = None):
        ipw = require_ipywidgets()
        self._geom = geometry(volume)
        if volume.GetNumberOfComponentsPerPixel() != 1 or volume.GetPixelID() in (
                sitk.sitkComplexFloat32, sitk.sitkComplexFloat64):
            raise ParameterError(f"volume must hold one real HU value per voxel, got {volume.GetPixelIDTypeAsString()}")
        preview_downsample = check_downsample(preview_downsample)
        # our own image: a shallow copy made unique by the view, so the voxels cannot change under us
        self._image = sitk.Image(volume)
        self._arr = image_to_array(self._image, copy=False)
        self.preview_downsample = preview_downsample
        self._integer = bool(np.issubdtype(self._arr.dtype, np.integer))
        self._vmin, self._vmax = float(self._arr.min()), float(self._arr.max())
        exact = self._integer and self._vmax - self._vmin < 2**16
        if exact:  # 1-HU bins centred on the integers: exact voxel counts for any range
            counts, edges = hu_histogram(self._image, bins=int(self._vmax - self._vmin) + 1,
                                         range=(self._vmin - 0.5, self._vmax + 0.5))
        else:
            counts, edges = hu_histogram(self._image)
        self._hist = _Histogram(counts, edges, exact=exact)
        self._lock = threading.RLock()  # controls and 2-D views
        self._cache_lock = threading.RLock()  # full-resolution result and surface
        self._tls = threading.local()  # "updating" flag of the thread setting the controls
        self._ready = False
        self._observers: list = []
        self._result_cache: dict = {}
        self._surface_cache: dict = {}
        self._full_grid = None
        self.last_update: dict = {}

        # controls
        lo_s, hi_s = math.floor(min(self._vmin, -1024.0)), math.ceil(max(self._vmax, 3071.0))
        # the whole-range slider, typed bounds and a fine mode (widgets._base.hu); the slider holds the range
        self._hu = HURange((lo_s, hi_s), limits=(lo_s, hi_s), description="HU range", css_class="ctkit-threshold-range")
        self._w_range = self._hu.slider
        self._w_preset = ipw.Dropdown(options=["custom", *TISSUE_PRESETS, _OTSU], value="custom",
                                      description="preset")
        self._w_preset.add_class("ctkit-threshold-preset")
        self._w_plane = ipw.ToggleButtons(options=PLANES, value="axial", description="plane")
        self._w_plane.add_class("ctkit-plane")
        self._w_slice = ipw.IntSlider(min=0, max=1, value=0, description="slice", continuous_update=True)
        self._w_slice.add_class("ctkit-slice-index")
        self._grey_cache: dict = {}
        self._canvas = SliceViewer(size_px=int(canvas_px or view_size[1]), css_class="ctkit-threshold-canvas")
        self._canvas.on_mouse(self._on_mouse)
        self._canvas.bind(self._geom, volume=self._arr, plane=self._w_plane, index=self._w_slice,
                          render=self._render_slice,
                          window=(lambda: self._window, lambda w: self.set_params(window=w)))
        self._w_hist = ipw.Image(format="png")
        self._w_hist.add_class("ctkit-histogram")
        self._w_info = ipw.HTML()
        self._w_info.add_class("ctkit-threshold-info")
        self._w_apply = ipw.Button(description="apply (full resolution)", icon="check",
                                   layout=ipw.Layout(width="220px"))
        self._w_apply.add_class("ctkit-threshold-apply")
        self._w_progress = ipw.IntProgress(value=0, min=0, max=4, description="", layout=ipw.Layout(width="160px"))
        self._w_progress.add_class("ctkit-threshold-progress")
        self._w_status = ipw.HTML()
        self._w_status.add_class("ctkit-3d-status")
        self._scene = Scene(window_size=view_size,
                            styles={"bone": {"color": "ivory", "specular": 0.3, "smooth_shading": True}})
        self._scene.on_error = self._show_error
        self._window = WINDOWS["bone"]
        self._opacity = 0.45

        # the preview grid: every n-th voxel, same first voxel and direction
        n = self.preview_downsample
        small = np.ascontiguousarray(self._arr[::n, ::n, ::n])
        g = self._geom
        small_img = array_to_image(small, spacing=tuple(s * n for s in g.spacing), origin=g.origin,
                                   direction=g.direction)
        self._preview_geom = geometry(small_img)
        self._preview_grid = image_to_local_grid(small_img)
        del small, small_img

        self._w_range.observe(self._on_range, names="value")
        self._w_preset.observe(self._on_preset, names="value")
        self._w_plane.observe(self._on_plane, names="value")
        self._w_slice.observe(self._on_slice, names="value")
        self._w_apply.on_click(lambda _: self.apply())

        views = flow([self._canvas.panel, self._scene.widget])
        slice_box = ipw.VBox([self._w_plane, self._w_slice])
        apply_box = ipw.HBox([self._w_apply, self._w_progress, self._w_status])
        hu_row = self._hu.widget.children[0]  # the preset wraps with the range's entries, not on a line of its own
        self._w_preset.layout.flex = "0 0 auto"
        hu_row.children = (*hu_row.children, self._w_preset)
        self.widget = ipw.VBox([self._hu.widget, views,
                                ipw.HBox([self._w_hist, ipw.VBox([slice_box, self._w_info])]), apply_box])
        self.widget.add_class("ctkit-threshold")
        self._set(lower=lower, upper=upper, plane=plane, index=index, window=window, opacity=opacity)
        self._ready = True

    # -- parameters ---------------------------------------------------------------------------
    def get_params(self) -> dict:
        """The segmentation in the pipeline's names: ``Pipeline.set_params(**w.get_params())`` labels alike.

        Keys: ``segment__method`` (``"threshold"``), ``segment__lower`` and
        ``segment__upper`` (HU, inclusive) and the clean-up the widget does
        not do (``segment__close_mm`` 0, ``segment__fill`` ``"none"``,
        ``segment__largest`` False): the pipeline then labels exactly the
        voxels :attr:`result` holds. :meth:`to_toml` writes them as a file
        ``ctkit run`` accepts.
        """
        lo, hi = self._w_range.value
        return self._params_dict({"segment__method": "threshold", "segment__lower": float(lo),
                                  "segment__upper": float(hi), **self._FIXED})

    def _all_params(self) -> dict:
        return {"lower": self.lower, "upper": self.upper, **self.get_view()}

    def get_view(self) -> dict:
        """The slice view: ``plane``, ``index``, ``window`` (level, width HU) and ``opacity``."""
        return {"plane": self._w_plane.value, "index": int(self._w_slice.value),
                "window": tuple(float(v) for v in self._window), "opacity": float(self._opacity)}

    @property
    def lower(self) -> int:
        """Lower bound of the range, HU (inclusive)."""
        return int(self._w_range.value[0])

    @property
    def upper(self) -> int:
        """Upper bound of the range, HU (inclusive)."""
        return int(self._w_range.value[1])

    def set_params(self, **params) -> None:
        """Set any of the parameters :meth:`get_params` and :meth:`get_view` return.

        ``lower`` and ``upper`` (the widget's own names of ``segment__lower``
        and ``segment__upper``) work too; ``window`` may be a preset name.

        Everything is checked before anything changes; the views are redrawn
        once, the 3-D preview included (synchronously on the main thread).

        Raises
        ------
        ctkit.errors.ParameterError
            A threshold that is not a whole number of HU, ``lower > upper``, an
            unknown plane or window, a slice index out of range, an opacity
            outside 0..1.
        """
        self._set(**self._own_names(params))

    def _set(self, *, lower=None, upper=None, plane=None, index=None, window=None, opacity=None) -> None:
        old = tuple(int(v) for v in self._w_range.value)
        lo = _whole_hu(lower, "lower") if lower is not None else old[0]
        hi = _whole_hu(upper, "upper") if upper is not None else old[1]
        if lo > hi:
            raise ParameterError(f"lower ({lo} HU) is above upper ({hi} HU); swap them")
        view = self._check_slice_params(plane, index, window, opacity)
        with self._lock, self._quiet():
            self._hu.set((lo, hi))
            self._set_slice_params(*view)
            self._sync_preset()
        self._refresh_2d()
        if (lo, hi) != old or not self._ready:
            self._request_preview()
        if (lo, hi) != old:
            self._notify(old, (lo, hi))

    def observe(self, handler) -> None:
        """Call ``handler(change)`` after each change of the range.

        ``change`` is a dict with ``"old"`` and ``"new"`` ((lower, upper) in
        HU) and ``"owner"`` (this widget). Handlers may run on a widget
        callback thread.
        """
        self._observers.append(handler)

    def unobserve(self, handler) -> None:
        """Stop calling ``handler``."""
        self._observers.remove(handler)

    # -- results ------------------------------------------------------------------------------
    @property
    def result(self) -> sitk.Image:
        """Label image (uint8 0/1, the volume's grid): 1 where ``lower <= HU <= upper``.

        Computed at full resolution on first access for the current range
        (:func:`ctkit.segment.threshold_hu`, which raises
        :class:`ctkit.errors.InputError` when no voxel is in range).
        """
        key = tuple(int(v) for v in self._w_range.value)
        with self._cache_lock:
            if key not in self._result_cache:
                self._result_cache.clear()
                self._result_cache[key] = threshold_hu(self._image, lower=key[0], upper=key[1])
            return self._result_cache[key]

    @property
    def surface(self):
        """Boundary of the selected voxels at full resolution (pyvista.PolyData, world mm; may be empty)."""
        key = tuple(int(v) for v in self._w_range.value)
        with self._cache_lock:
            if key not in self._surface_cache:
                self._surface_cache.clear()
                self._surface_cache[key] = self._full_surface(key, None)
            return self._surface_cache[key]

    def apply(self) -> None:
        """Show the full-resolution surface of the current range in the 3-D view (and compute :attr:`result`).

        Called in a cell it runs at once; from the "apply" button it runs on
        the kernel's main thread. The progress bar and the status line follow
        its steps. A later slider move brings the preview back.
        """
        self._scene.submit(self._apply_job)

    # -- views --------------------------------------------------------------------------------
    def overlay_png(self) -> bytes:
        """PNG of the slice viewer: the current slice with the voxels in range overlaid (as zoomed and windowed)."""
        with self._lock:
            return self._canvas.png()

    def histogram_png(self) -> bytes:
        """PNG of the HU histogram (log counts) with the current range shaded."""
        lo, hi = self._w_range.value
        return self._hist.png(lo, hi)

    def preview_png(self) -> bytes:
        """PNG of the 3-D view as last rendered."""
        return self._scene.png()

    def png(self) -> bytes:
        """One static picture: slice overlay and 3-D view side by side, the histogram below."""
        return tiles_png([[self.overlay_png(), self.preview_png()], [self.histogram_png()]])

    def close(self) -> None:
        """Free the 3-D view's plotter and close the ipywidgets."""
        self._canvas.close()
        self._scene.close()
        stack = [self.widget]
        while stack:
            w = stack.pop()
            stack.extend(getattr(w, "children", ()))
            w.close()

    # -- internals ----------------------------------------------------------------------------
    def _window_changed(self) -> None:
        self._grey_cache.clear()

    def _render_slice(self, plane: str, index: int) -> np.ndarray:
        """Any slice as an (rows, cols, 3) uint8 picture: the grey CT, the voxels in range in :data:`RANGE_COLOUR`."""
        lo, hi = self._w_range.value
        hu = plane_of(self._arr, plane, index)
        return slice_rgb(self._grey(plane, index), ((hu >= lo) & (hu <= hi)).view(np.uint8), opacity=self._opacity)

    def _sync_preset(self) -> None:
        lo, hi = self._w_range.value
        match = [k for k, (a, b) in TISSUE_PRESETS.items() if (a, b) == (lo, hi)]
        cur = self._w_preset.value
        if cur in TISSUE_PRESETS and TISSUE_PRESETS[cur] == (lo, hi):
            return
        if cur == _OTSU and getattr(self, "_otsu_range", None) == (lo, hi):
            return
        self._w_preset.value = match[0] if match else "custom"

    def _refresh_2d(self) -> None:
        t0 = time.perf_counter()
        with self._lock:
            p = self._all_params()
            self._canvas.show(self._render_slice(p["plane"], p["index"]), plane_spacing(self._geom.spacing, p["plane"]))
            self._w_hist.value = self.histogram_png()
            n_in = self._hist.count(p["lower"], p["upper"])
            vol_ml = n_in * self._geom.voxel_volume / 1000.0
            exact = "" if self._hist.exact else "about "
            self._w_info.value = (
                f"{p['plane']} slice {p['index']} / {self._n_slices(p['plane']) - 1}<br>"
                f"{p['lower']} .. {p['upper']} HU: {exact}{n_in:,} voxels, {vol_ml:.2f} mL")
        self.last_update["overlay_s"] = time.perf_counter() - t0
        self.last_update["overlay_done"] = time.perf_counter()

    def _request_preview(self) -> None:
        self._scene.submit(self._preview_job)

    def _preview_job(self) -> None:
        t0 = time.perf_counter()
        lo, hi = (int(v) for v in self._w_range.value)  # the latest range, whenever this runs
        surf = band_surface(self._preview_grid, lo, hi, integer=self._integer, data_range=(self._vmin, self._vmax))
        t1 = time.perf_counter()
        if surf.n_points:
            surf = local_to_world(surf, self._preview_geom)
        self._scene.update({"bone": surf})
        t2 = time.perf_counter()
        n = self.preview_downsample
        nth = {1: "", 2: "2nd ", 3: "3rd "}.get(n, f"{n}th ")
        what = f"preview (every {nth}voxel)"
        self._w_status.value = f"{what}: {surf.n_cells:,} triangles"
        self.last_update.update(preview_s=t2 - t0, contour_s=t1 - t0, render_s=self._scene.last_render_s,
                                triangles=int(surf.n_cells), preview_range=(lo, hi), preview_done=t2)

    def _full_surface(self, key, step):
        if self._full_grid is None:
            if step:
                step("building the full-resolution grid")
            self._full_grid = image_to_local_grid(self._image)
        if step:
            step("contouring at full resolution")
        surf = band_surface(self._full_grid, key[0], key[1], integer=self._integer,
                            data_range=(self._vmin, self._vmax))
        return local_to_world(surf, self._geom) if surf.n_points else surf

    def _apply_job(self) -> None:
        key = tuple(int(v) for v in self._w_range.value)
        done = [0]

        def step(text):
            done[0] += 1
            self._w_progress.value = min(done[0], self._w_progress.max)
            self._w_status.value = f"{text} ..."

        self._w_apply.disabled = True
        self._w_progress.value = 0
        try:
            step("thresholding")
            self.result  # noqa: B018 - computes and caches the label image
            with self._cache_lock:
                if key not in self._surface_cache:
                    self._surface_cache.clear()
                    self._surface_cache[key] = self._full_surface(key, step)
                surf = self._surface_cache[key]
            step("rendering")
            self._scene.update({"bone": surf})
            self._w_progress.value = self._w_progress.max
            self._w_status.value = f"full resolution: {surf.n_cells:,} triangles"
        except Exception as exc:
            self._show_error(exc)
            raise
        finally:
            self._w_apply.disabled = False

    def _show_error(self, exc: BaseException) -> None:
        import html

        self._w_status.value = f"<span style='color:#b00'>{html.escape(str(exc))}</span>"

    def _notify(self, old, new) -> None:
        for h in list(self._observers):
            h({"old": old, "new": new, "owner": self})

    # -- callbacks (any thread) ------------------------------------------------------------------
    def _on_range(self, change) -> None:
        if self._updating:
            return
        with self._lock, self._quiet():
            self._sync_preset()
        self._refresh_2d()
        self._request_preview()
        self._notify(tuple(change["old"]), tuple(change["new"]))

    def _on_preset(self, change) -> None:
        if self._updating or change["new"] == "custom":
            return
        if change["new"] == _OTSU:
            lo, hi = suggest_threshold(self._image, "bone", method="otsu")
            lo, hi = math.ceil(lo), math.floor(hi)
            self._otsu_range = (lo, hi)
        else:
            lo, hi = TISSUE_PRESETS[change["new"]]
        self.set_params(lower=int(lo), upper=int(hi))

    def _on_plane(self, change) -> None:
        if not self._updating:  # a new plane starts in its middle slice
            self.set_params(plane=change["new"], index=self._n_slices(change["new"]) // 2)

    def _on_slice(self, change) -> None:
        if not self._updating:
            self._refresh_2d()

    def _on_mouse(self, kind, row, col, event) -> None:
        if kind == "scroll":  # the wheel steps the slice (with Ctrl or Alt the viewer zooms)
            step_slice(self._w_slice, event)

    def _repr_mimebundle_(self, **kwargs):
        p = self._all_params()
        return mime_bundle(self, f"ThresholdWidget(lower={p['lower']}, upper={p['upper']})", **kwargs)


class _Histogram:
    """The HU histogram drawn once with matplotlib (Agg); only the shading is redrawn.

    With ``exact`` the counts are 1-HU bins centred on the integers, so that
    :meth:`count` is exact for any integer range; the plot regroups the bins
    into at most 256 bars.
    """

    def __init__(self, counts, edges, *, exact: bool, size=(480, 170)):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self._counts = np.asarray(counts, np.int64)
        self._edges = np.asarray(edges, float)
        self._cum = np.concatenate([[0], np.cumsum(self._counts)])
        self.exact = bool(exact)
        self._first = float(self._edges[0]) + 0.5  # HU of the first 1-HU bin (exact mode)
        k = max(1, int(math.ceil(len(self._counts) / 256)))
        m = len(self._counts) // k * k
        c = self._counts[:m].reshape(-1, k).sum(1)
        e = self._edges[:m + 1:k]
        if m < len(self._counts):
            c = np.append(c, self._counts[m:].sum())
            e = np.append(e, self._edges[-1])
        dpi = 100
        fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.1, 0.25, 0.87, 0.68))
        floor = 0.8
        ax.stairs(np.where(c > 0, c, floor), e, baseline=floor, fill=True, color="0.45")
        ax.set_yscale("log")
        ax.set_ylim(floor, max(float(c.max()), 1.0) * 2.0)
        ax.set_xlim(e[0], e[-1])
        ax.set_xlabel("HU", labelpad=1, fontsize=8)
        ax.set_ylabel("voxels", labelpad=1, fontsize=8)
        ax.tick_params(labelsize=7)
        canvas.draw()
        self._base = np.asarray(canvas.buffer_rgba())[..., :3].copy()
        h = self._base.shape[0]
        x0, y0, x1, y1 = ax.bbox.extents
        self._cols = (int(math.ceil(x0)), int(math.floor(x1)))
        self._rows = (int(math.ceil(h - y1)), int(math.floor(h - y0)))
        (px0, _), (px1, _) = ax.transData.transform([(e[0], 1.0), (e[-1], 1.0)])
        self._a = (px1 - px0) / (e[-1] - e[0])
        self._b = px0 - self._a * e[0]

    def count(self, lower: float, upper: float) -> int:
        """Voxels with ``lower <= HU <= upper`` (exact for 1-HU bins, else whole bins overlapping)."""
        e = self._edges
        if self.exact:
            i0 = int(round(math.ceil(lower) - self._first))
            i1 = int(round(math.floor(upper) - self._first)) + 1
        else:
            i0 = max(int(np.searchsorted(e, lower, side="right")) - 1, 0)
            i1 = int(np.searchsorted(e, upper, side="right"))
        i0, i1 = min(max(i0, 0), len(self._counts)), min(max(i1, 0), len(self._counts))
        return int(self._cum[i1] - self._cum[max(i0, 0)]) if i1 > i0 else 0

    def png(self, lower: float, upper: float) -> bytes:
        img = self._base.copy()
        c0, c1 = self._cols
        r0, r1 = self._rows
        x_lo = int(round(self._a * lower + self._b))
        x_hi = int(round(self._a * upper + self._b))
        a, b = max(x_lo, c0), min(x_hi, c1)
        colour = RANGE_COLOUR.astype(np.float32)
        if b > a:
            region = img[r0:r1, a:b].astype(np.float32)
            img[r0:r1, a:b] = (region * 0.65 + colour * 0.35).astype(np.uint8)
        for x in (x_lo, x_hi):
            if c0 <= x < c1:
                img[r0:r1, max(x - 1, c0):x + 1] = RANGE_COLOUR
        return png_bytes(img)
