"""GrowWidget's views: the label colours, the slice with the seeds' circles and the 3-D view of the labels."""

from __future__ import annotations

import math

import numpy as np

from ctkit.errors import CTKitError
from ctkit.render import LABEL_COLOURS, plane_spacing, render_rgb, sphere_circles
from ctkit.surface import marching_cubes, smooth_windowed_sinc

from .._base.jobs import view_job

__all__ = ["BACKGROUND", "GrowViews", "label_colour", "label_rgb"]

#: The label of background seeds.
BACKGROUND = 0


def label_colour(label: int) -> str:
    """The colour (``#rrggbb``) label ``label`` has in the slice overlay and the 3-D view (background white)."""
    if int(label) == BACKGROUND:
        return "#ffffff"
    r, g, b = (int(v) for v in LABEL_COLOURS[(int(label) - 1) % len(LABEL_COLOURS)])
    return f"#{r:02x}{g:02x}{b:02x}"


def label_rgb(label: int) -> np.ndarray:
    return np.array([int(label_colour(label)[i:i + 2], 16) for i in (1, 3, 5)], np.uint8)


class GrowViews:
    """The slice and 3-D views of a :class:`~widgets.grow.GrowWidget` (a mixin; the widget holds the state
    and the controls)."""

    # -- internals: the slice view ------------------------------------------------------------
    def _refresh_slice(self) -> None:
        with self._lock:
            plane, index = self._w_plane.value, int(self._w_slice.value)
            self._canvas.show(self._render_slice(plane, index), plane_spacing(self._geom.spacing, plane), redraw=False)
            circles = []
            for n, row, col, r in sphere_circles(self._geom, plane, index, self._seeds):
                style = "-" if n == self._selected else "--"
                circles.append((row, col, r, label_colour(self._seeds[n].label), style))
            self._canvas.set_circles(circles)

    def _render_slice(self, plane: str, index: int) -> np.ndarray:
        """Any slice as an (rows, cols, 3) uint8 picture, the grown labels in colour."""
        level, width = self._window
        return render_rgb(self._arr, plane, index, level=level, width=width, labels_arr=self._result_arr,
                          opacity=self._opacity)

    def _seed_under(self, row: float, col: float) -> int | None:
        """The seed whose circle on the slice shown holds pixel (row, col), the nearest centre first."""
        plane, index = self._w_plane.value, int(self._w_slice.value)
        rmm, cmm = plane_spacing(self._geom.spacing, plane)
        best = None
        for n, r0, c0, r in sphere_circles(self._geom, plane, index, self._seeds):
            d = math.hypot((row - r0) * rmm, (col - c0) * cmm)
            if d <= max(r, 0.5 * max(rmm, cmm)) and (best is None or d < best[0]):
                best = (d, n)
        return None if best is None else best[1]

    # -- internals: the 3-D view --------------------------------------------------------------
    def _label_surface(self, arr, image):
        """Smoothed surfaces of every label of ``image`` (cells coloured by label), made once per result."""
        import pyvista as pv

        if self._surface is not None and self._surface[0] is arr:
            return self._surface[1]
        surf = pv.PolyData()
        nz = np.argwhere(arr > 0)
        if nz.size:
            lo = np.maximum(nz.min(axis=0) - 1, 0)
            hi = np.minimum(nz.max(axis=0) + 2, arr.shape)
            crop = image[int(lo[2]):int(hi[2]), int(lo[1]):int(hi[1]), int(lo[0]):int(hi[0])]
            try:
                surf = marching_cubes(crop)
                if surf.n_cells:
                    surf = smooth_windowed_sinc(surf, n_iter=15)
            except CTKitError:
                surf = pv.PolyData()
            if surf.n_cells and "label" in surf.cell_data:
                lab = np.asarray(surf.cell_data["label"], int)
                surf.cell_data["ctkit_rgb"] = np.stack([label_rgb(k) for k in range(lab.max() + 1)])[lab]
            elif surf.n_cells:
                surf.cell_data["ctkit_rgb"] = np.tile(label_rgb(int(arr[tuple(nz[0])])), (surf.n_cells, 1))
        self._surface = (arr, surf)
        return surf

    @staticmethod
    def _seed_balls(seeds):
        import pyvista as pv

        if not seeds:
            return None
        balls = []
        for s in seeds:
            b = pv.Sphere(radius=s.radius_mm, center=s.center_mm, theta_resolution=16, phi_resolution=10)
            b.cell_data["ctkit_rgb"] = np.tile(label_rgb(s.label), (b.n_cells, 1))
            balls.append(b)
        return pv.merge(balls) if len(balls) > 1 else balls[0]

    @view_job
    def _view_job(self) -> None:
        with self._lock:
            seeds = list(self._seeds)
            arr, image = self._result_arr, self._result
        surf = self._label_surface(arr, image) if arr is not None else None
        balls = self._seed_balls(seeds)
        shown = surf if surf is not None and surf.n_cells else balls
        if shown is not None:
            b = np.asarray(shown.bounds, float)
            if surf is None or not surf.n_cells:
                b = b + np.repeat([[-30.0, 30.0]], 3, axis=0).ravel()  # room for the seeds to come
            if self._framed is None or not np.allclose(self._framed, b):
                self._framed = b
                self._scene.set_bounds(b)
        self._scene.update({"labels": surf, "seeds": balls})
