"""VolumeViewer: axial / coronal / sagittal slices of a CT with window presets and label overlay."""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from ctkit.convert import geometry, index_to_world, same_grid
from ctkit.errors import MissingDependencyError, ParameterError
from ctkit.render import (  # noqa: F401 - the plane geometry was defined here first; old imports keep working
    LABEL_COLOURS,
    PLANES,
    WINDOWS,
    index_to_plane,
    plane_of,
    plane_shape,
    plane_spacing,
    plane_to_index,
    plane_voxel,
    render_png,
    render_rgb,
    slice_rgb,
    sphere_circles,
    window_to_uint8,
)

from ._base.canvas import step_slice
from ._base.controls import flow
from ._base.deps import require_anywidget, require_ipywidgets
from ._base.pictures import mime_bundle


class VolumeViewer:
    """Slices of a CT volume with a slice slider, window presets and a label overlay.

    Parameters
    ----------
    volume : SimpleITK.Image
        CT in HU.
    labels : SimpleITK.Image, optional
        Label map on the same grid, drawn in label colours.
    plane : {"axial", "coronal", "sagittal"}
    window : str or (level, width)
        A preset of :data:`ctkit.render.WINDOWS` or HU values.
    index : int, optional
        Slice index (default: the middle slice).
    readout : bool, optional
        Show the slice in an ipympl canvas that reads out, under the mouse,
        the voxel index, its position in mm, its HU and its label (the
        mouse wheel steps through the slices). ``None`` (default): when
        ipympl is installed (the ``widgets`` extra installs it), else a
        plain picture; ``True`` requires ipympl.
    canvas_px : int
        Size in pixels of the read-out canvas.

    Attributes
    ----------
    cursor : dict or None
        What the read-out shows: ``ijk`` (voxel index), ``world_mm``
        (voxel centre in mm), ``HU`` and ``label`` (None without a label
        map) of the voxel under the mouse; None when the mouse is off the
        slice.

    Notes
    -----
    The viewer does not display itself: put it last in a cell, or call
    ``display(viewer)``. Exported notebooks show a static PNG of the current
    slice (``_repr_mimebundle_``).

    Examples
    --------
    >>> from ctkit import data
    >>> from widgets import VolumeViewer
    >>> ph = data.sphere(size=(32, 32, 16))
    >>> v = VolumeViewer(ph.image, labels=ph.labels)
    >>> v.set_params(plane="coronal", window="bone")
    >>> v.get_params()["plane"]
    'coronal'
    """

    def __init__(self, volume: sitk.Image, *, labels: sitk.Image | None = None, plane: str = "axial",
                 window="bone", index: int | None = None, readout: bool | None = None, canvas_px: int = 480):
        ipw = require_ipywidgets()
        self._canvas = None
        self.cursor = None
        self._cursor_px = (0.0, 0.0)
        if readout is None:
            try:
                require_anywidget()
                readout = True
            except MissingDependencyError:
                readout = False
        self._geom = geometry(volume)
        self._arr = sitk.GetArrayFromImage(volume)
        if readout:
            from ._base.slices import SliceViewer

            self._canvas = SliceViewer(size_px=int(canvas_px), css_class="ctkit-viewer-canvas", readout=False)
            self._canvas.on_mouse(self._on_mouse)
        self._labels = None
        self.volume = volume
        self._w_plane = ipw.ToggleButtons(options=PLANES, value="axial", description="plane")
        self._w_slice = ipw.IntSlider(min=0, max=1, value=0, description="slice", continuous_update=True)
        self._w_window = ipw.Dropdown(options=list(WINDOWS) + ["custom"], value="bone", description="window")
        self._w_level = ipw.FloatText(value=WINDOWS["bone"][0], description="level (HU)")
        self._w_width = ipw.BoundedFloatText(value=WINDOWS["bone"][1], min=1, max=10000, description="width (HU)")
        self._w_opacity = ipw.FloatSlider(value=0.45, min=0, max=1, step=0.05, description="labels")
        self._w_image = ipw.Image(format="png") if self._canvas is None else None
        if self._w_image is not None:
            self._w_image.add_class("ctkit-viewer-image")
        self._w_info = ipw.HTML()
        self._w_readout = ipw.HTML(value="" if self._canvas is None else "point at the slice for HU")
        self._w_readout.add_class("ctkit-viewer-readout")
        self._updating = False
        for w in (self._w_plane, self._w_slice, self._w_level, self._w_width, self._w_opacity):
            w.observe(self._on_change, names="value")
        self._w_window.observe(self._on_window, names="value")
        controls = ipw.VBox([self._w_plane, self._w_slice, self._w_window, self._w_level, self._w_width,
                             self._w_opacity, self._w_info, self._w_readout])
        if self._canvas is not None:
            self._canvas.bind(self._geom, volume=self._arr, plane=self._w_plane, index=self._w_slice,
                              render=self._render, window=(lambda: self.get_params()["window"],
                                                           lambda lw: self.set_params(window=lw)))
        view = self._w_image if self._canvas is None else self._canvas.panel
        self.widget = flow([view, controls], grow_min="300px")
        self.set_labels(labels)
        self.set_params(plane=plane, window=window, index=index)

    # -- parameters ---------------------------------------------------------------------------

    @property
    def slice_viewer(self):
        """The :class:`~widgets._base.slices.SliceViewer` drawing the slices (None without ipympl)."""
        return self._canvas

    def get_params(self) -> dict:
        """Current plane, slice index, window (level, width) and overlay opacity."""
        return {"plane": self._w_plane.value, "index": int(self._w_slice.value),
                "window": (float(self._w_level.value), float(self._w_width.value)),
                "opacity": float(self._w_opacity.value)}

    def set_params(self, *, plane=None, index=None, window=None, opacity=None) -> None:
        """Set any of the parameters :meth:`get_params` returns (``window`` may be a preset name)."""
        self._updating = True
        try:
            if plane is not None:
                if plane not in PLANES:
                    raise ParameterError(f"plane {plane!r} unknown; use one of {PLANES}")
                self._w_plane.value = plane
            n = self._n_slices(self._w_plane.value)
            self._w_slice.max = n - 1
            if index is None and plane is not None:
                index = n // 2
            if index is not None:
                if not 0 <= int(index) < n:
                    raise ParameterError(f"slice index {index} outside 0..{n - 1} for the {self._w_plane.value} plane")
                self._w_slice.value = int(index)
            if window is not None:
                if isinstance(window, str):
                    if window not in WINDOWS:
                        raise ParameterError(f"window {window!r} unknown; use one of {sorted(WINDOWS)} or (level, width)")
                    self._w_window.value = window
                    window = WINDOWS[window]
                else:
                    self._w_window.value = "custom"
                level, width = (float(v) for v in window)
                if width <= 0:
                    raise ParameterError(f"window width must be positive, got {width}")
                self._w_level.value, self._w_width.value = level, width
            if opacity is not None:
                self._w_opacity.value = float(opacity)
        finally:
            self._updating = False
        self.refresh()

    def set_labels(self, labels: sitk.Image | None) -> None:
        """Show a label map over the slices (``None`` removes it)."""
        if labels is not None:
            if not same_grid(labels, self.volume):
                raise ParameterError(
                    f"the label map's grid (size {labels.GetSize()}, spacing {labels.GetSpacing()}) differs "
                    f"from the volume's (size {self.volume.GetSize()}, spacing {self.volume.GetSpacing()}); "
                    "resample it onto the volume first"
                )
            self._labels = sitk.GetArrayFromImage(labels)
        else:
            self._labels = None
        if hasattr(self, "_w_info"):
            self.refresh()

    @property
    def result(self) -> dict:
        """The current view: plane, index and the HU plane shown ([rows, cols] array)."""
        p = self.get_params()
        return {**p, "plane_hu": plane_of(self._arr, p["plane"], p["index"])}

    # -- drawing -----------------------------------------------------------------------------
    def _n_slices(self, plane: str) -> int:
        nx, ny, nz = self._geom.size
        return {"axial": nz, "coronal": ny, "sagittal": nx}[plane]

    def png(self) -> bytes:
        """PNG bytes of the current view."""
        p = self.get_params()
        level, width = p["window"]
        return render_png(self._arr, self._geom.spacing, p["plane"], p["index"], level=level, width=width,
                          labels_arr=self._labels, opacity=p["opacity"], direction=self._geom.direction)

    def _render(self, plane: str, index: int) -> np.ndarray:
        """(rows, cols, 3) uint8 picture of any slice with the current window and labels."""
        level, width = self.get_params()["window"]
        return render_rgb(self._arr, plane, index, level=level, width=width, labels_arr=self._labels,
                          opacity=float(self._w_opacity.value))

    def refresh(self) -> None:
        """Redraw the current view."""
        p = self.get_params()
        if self._canvas is None:
            self._w_image.value = self.png()
        else:
            self._canvas.show(self._render(p["plane"], p["index"]), plane_spacing(self._geom.spacing, p["plane"]))
            if self.cursor is not None:
                self._read_out(*self._cursor_px)
        hu = plane_of(self._arr, p["plane"], p["index"])
        self._w_info.value = (f"{p['plane']} slice {p['index']} / {self._n_slices(p['plane']) - 1}; "
                              f"HU {int(hu.min())} .. {int(hu.max())}")

    def _on_window(self, change) -> None:
        if self._updating or change["new"] == "custom":
            return
        self.set_params(window=change["new"])

    def _on_change(self, change) -> None:
        if self._updating:
            return
        if change["owner"] is self._w_plane:
            self.set_params(plane=change["new"])
            return
        if change["owner"] in (self._w_level, self._w_width):
            self._updating = True
            self._w_window.value = "custom"
            self._updating = False
        self.refresh()

    # -- the read-out under the mouse -------------------------------------------------------------
    def _on_mouse(self, kind, row, col, event) -> None:
        if kind == "scroll":
            step_slice(self._w_slice, event)
            return
        if kind == "leave" or row is None:
            self.cursor = None
            self._w_readout.value = ""
            return
        if kind in ("move", "drag", "press"):
            self._read_out(row, col)

    def _read_out(self, row: float, col: float) -> None:
        """Show (and keep in :attr:`cursor`) the voxel at pixel (row, col) of the current slice."""
        p = self.get_params()
        i, j, k = plane_voxel(self._geom.size, p["plane"], p["index"], row, col)
        world = index_to_world(self._geom, np.array([[i, j, k]], float))[0]
        hu = int(self._arr[k, j, i])
        label = None if self._labels is None else int(self._labels[k, j, i])
        self._cursor_px = (row, col)
        self.cursor = {"ijk": (i, j, k), "world_mm": tuple(round(float(v), 3) for v in world), "HU": hu,
                       "label": label}
        x, y, z = self.cursor["world_mm"]
        text = f"voxel ({i}, {j}, {k}) &middot; ({x:.1f}, {y:.1f}, {z:.1f}) mm: <b>{hu} HU</b>"
        if label is not None:
            text += f" &middot; label {label}"
        self._w_readout.value = text

    def close(self) -> None:
        """Close the viewer's widgets."""
        from ._base.controls import close_all

        if self._canvas is not None:
            self._canvas.close()
        close_all(self.widget)

    def _repr_mimebundle_(self, **kwargs):
        return mime_bundle(self, f"VolumeViewer({self.get_params()})", **kwargs)
