"""The app's 2-D previews: a CT slice with the labels over it (:class:`SliceView`) and the colours
and colour bars of the material and FE previews (public within ``widgets.app``)."""

from __future__ import annotations

import io

import numpy as np
import SimpleITK as sitk

from ctkit.convert import geometry, image_to_array
from ctkit.render import PLANES, WINDOWS, render_png

from .._base.controls import hidden_while_empty

__all__ = ["SliceView", "colour", "colour_bar_png"]


class SliceView:
    """A CT slice (with the label map over it) and its plane / slice controls.

    The slice is drawn in radiological orientation from the volume's direction
    (anterior up in axial views, as the slice viewer shows it).
    """

    def __init__(self, ipw, stage: str, max_size: int):
        self.stage = stage
        self.max_size = max_size
        self.key = None
        self._arr = self._labels = None
        self._spacing = (1.0, 1.0, 1.0)
        self._direction = None
        self.plane = ipw.ToggleButtons(options=PLANES, value="axial", style={"button_width": "72px"})
        self.plane.add_class("ctkit-plane")
        self.index = ipw.IntSlider(min=0, max=0, value=0, description="slice", continuous_update=True)
        self.index.add_class("ctkit-slice-index")
        self.image = hidden_while_empty(ipw.Image(format="png"))  # until the stage has run
        self.image.add_class("ctkit-app-view")
        self.image.add_class(f"ctkit-app-{stage}-view")
        self.widget = ipw.VBox([self.image, self.plane, self.index])
        self.frames = 0

    def n_slices(self, plane: str) -> int:
        if self._arr is None:
            return 1
        nz, ny, nx = self._arr.shape
        return {"axial": nz, "coronal": ny, "sagittal": nx}[plane]

    def set_data(self, key, volume: sitk.Image, labels: sitk.Image | None) -> bool:
        """Show new data (returns False when ``key`` is the one shown)."""
        if key == self.key:
            return False
        old_shape = None if self._arr is None else self._arr.shape
        self._arr = image_to_array(volume)
        self._labels = image_to_array(labels) if labels is not None else None
        g = geometry(volume)
        self._spacing, self._direction = g.spacing, g.direction
        self.key = key
        n = self.n_slices(self.plane.value)
        self.index.max = n - 1
        if old_shape != self._arr.shape:
            self.index.value = n // 2
        self.draw()
        return True

    def set_plane(self, plane: str) -> None:
        n = self.n_slices(plane)
        self.index.max = n - 1
        self.index.value = n // 2

    def draw(self) -> None:
        if self._arr is None:
            return
        level, width = WINDOWS["bone"]
        plane, index = self.plane.value, int(self.index.value)
        index = min(index, self.n_slices(plane) - 1)
        self.image.value = render_png(self._arr, self._spacing, plane, index, level=level, width=width,
                                      labels_arr=self._labels, opacity=0.45, max_size=self.max_size,
                                      direction=self._direction)
        self.frames += 1


def colour(values: np.ndarray, cmap: str, lo: float, hi: float) -> np.ndarray:
    """uint8 RGB of ``values`` through a matplotlib colour map over lo..hi."""
    from matplotlib import colormaps

    v = np.asarray(values, float)
    t = np.clip((v - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.zeros_like(v)
    t = np.where(np.isfinite(t), t, 0.0)
    return (colormaps[cmap](t)[:, :3] * 255).astype(np.uint8)


def colour_bar_png(cmap: str, lo: float, hi: float, label: str, width: int) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colorbar import ColorbarBase
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / 100, 0.62), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.06, 0.55, 0.88, 0.3))
    ColorbarBase(ax, cmap=cmap, norm=Normalize(lo, hi if hi > lo else lo + 1.0), orientation="horizontal")
    ax.set_xlabel(label, fontsize=8, labelpad=1)
    ax.tick_params(labelsize=7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", facecolor="white")
    return buf.getvalue()
