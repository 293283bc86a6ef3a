"""SnakeWidget's views: the recorded frames (:class:`Frames`) and their drawing in the slice and in 3-D."""

from __future__ import annotations

import threading
import time

import numpy as np
import SimpleITK as sitk

from ctkit.convert import array_to_image, index_to_world
from ctkit.errors import CTKitError, ParameterError
from ctkit.render import LABEL_COLOURS, plane_of, plane_shape, plane_spacing, slice_rgb, sphere_circles
from ctkit.segment import intensity_region
from ctkit.surface import marching_cubes

__all__ = ["FrameViews", "Frames", "SEED_COLOURS"]

SEED_COLOURS = ("#00e5ff", "#ffd600")  # other seeds, the selected one
SPEED_LOW = np.array([20.0, 60.0, 230.0], np.float32)  # speed -1: the bubbles shrink (ITK-SNAP's blue)
SPEED_HIGH = np.array([255.0, 255.0, 255.0], np.float32)  # speed +1: they grow


class Frames:
    """The snake's recorded iterations as changes from one frame to the next.

    Each frame is kept as the voxels that differ from the frame before
    (flat indices, old and new values) over the evolving box, so a run of a
    few hundred frames costs little more than its final segmentation.
    Any frame is rebuilt by walking a cursor forward or back from the last
    one rebuilt.
    """

    def __init__(self, shape):
        self.shape = tuple(shape)
        self.iterations: list[int] = []
        self._diffs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.last = np.zeros(self.shape, np.uint8)  # newest frame (never changed in place)
        self._cursor = np.zeros(self.shape, np.uint8)
        self._cursor_k = -1
        self.nbytes = 0

    def __len__(self) -> int:
        return len(self.iterations)

    def add(self, iteration: int, arr: np.ndarray) -> bool:
        """Record a frame (uint8 array of ``shape``); False when it equals the last one."""
        prev = self.last
        idx = np.flatnonzero(arr.ravel() != prev.ravel())
        if self.iterations and idx.size == 0:
            if iteration > self.iterations[-1]:
                self.iterations[-1] = int(iteration)  # same state, later: keep the newer number
            return False
        old = prev.ravel()[idx]
        new = arr.ravel()[idx]
        self._diffs.append((idx, old, new))
        self.iterations.append(int(iteration))
        self.last = arr
        self.nbytes += idx.nbytes + old.nbytes + new.nbytes
        return True

    def get(self, k: int) -> np.ndarray:
        """Frame ``k`` (a new array)."""
        n = len(self.iterations)
        if not -n <= k < n:
            raise ParameterError(f"frame {k} outside 0..{n - 1}")
        k %= n
        if k == n - 1:
            return self.last.copy()
        cur = self._cursor.reshape(-1)
        while self._cursor_k < k:
            self._cursor_k += 1
            idx, _, new = self._diffs[self._cursor_k]
            cur[idx] = new
        while self._cursor_k > k:
            idx, old, _ = self._diffs[self._cursor_k]
            cur[idx] = old
            self._cursor_k -= 1
        return self._cursor.copy()


class FrameViews:
    """The slice and 3-D views of a :class:`~widgets.snake.SnakeWidget`'s frames (a mixin; the widget holds
    the state and the controls)."""

    # -- internals: views ---------------------------------------------------------------------
    def _render_slice(self, plane: str, index: int) -> np.ndarray:
        """Any slice as an (rows, cols, 3) uint8 picture: the grey CT, or the speed image with the speed
        toggle on; the snake's frame shown in colour."""
        labels = self._labels_plane(getattr(self, "_drawn_crop", None), plane, index)
        if not self._w_speed.value:
            return slice_rgb(self._grey(plane, index), labels, opacity=self._opacity)
        rgb = self._speed_rgb(plane, index).copy()
        on = labels > 0
        if on.any() and self._opacity > 0:
            colours = LABEL_COLOURS[(labels[on].astype(np.int64) - 1) % len(LABEL_COLOURS)]
            rgb[on] = (rgb[on] * (1 - self._opacity) + colours * self._opacity).astype(np.uint8)
        return rgb

    def _speed_rgb(self, plane: str, index: int) -> np.ndarray:
        """The speed image on one slice in ITK-SNAP's colours: -1 blue (the bubbles shrink), +1 white (they grow).

        The speed given to the widget, or :func:`ctkit.segment.intensity_region`
        of the slice with the current HU range and smoothness (the same values
        the whole volume's speed has on this slice).
        """
        p = self._params
        key = ("speed", plane, index, p["lower"], p["upper"], p["smoothness"], self._speed_given)

        def make():
            if self._speed_given:
                s = plane_of(sitk.GetArrayViewFromImage(self._speed), plane, index).astype(np.float32)
            else:
                hu = np.ascontiguousarray(plane_of(self._arr, plane, index))[None]
                s = sitk.GetArrayFromImage(intensity_region(array_to_image(hu), lower=p["lower"], upper=p["upper"],
                                                            smoothness=p["smoothness"]))[0]
            t = ((np.clip(s, -1.0, 1.0) + 1.0) / 2.0)[..., None]
            return (SPEED_LOW * (1.0 - t) + SPEED_HIGH * t).astype(np.uint8)

        return self._cached_slice(key, make)

    def _labels_plane(self, crop: np.ndarray | None, plane: str, index: int) -> np.ndarray:
        """The plane of the full label map holding ``crop`` in the roi box."""
        nx, ny, nz = self._geom.size
        (i0, j0, k0), (i1, j1, k1) = self._box
        if crop is None:
            return np.zeros(plane_shape(self._geom.size, plane), np.uint8)
        if plane == "axial":
            out = np.zeros((ny, nx), np.uint8)
            if k0 <= index < k1:
                out[j0:j1, i0:i1] = crop[index - k0]
            return out
        if plane == "coronal":
            out = np.zeros((nz, nx), np.uint8)
            if j0 <= index < j1:
                out[k0:k1, i0:i1] = crop[:, index - j0, :]
            return out[::-1]
        out = np.zeros((nz, ny), np.uint8)
        if i0 <= index < i1:
            out[k0:k1, j0:j1] = crop[:, :, index - i0]
        return out[::-1]

    def _seed_circles(self, plane: str, index: int) -> list:
        return [(row, col, r, SEED_COLOURS[1] if n == self._selected else SEED_COLOURS[0],
                 "-" if n == self._selected else "--")
                for n, row, col, r in sphere_circles(self._geom, plane, index, self._seeds)]

    def _show_frame(self, k, crop, *, live=False) -> None:
        """Show frame ``k`` (its array ``crop``) in the slice and in 3-D."""
        with self._lock:
            self._shown_frame = k
            self._draw_slice(crop)
            it = self._frames.iterations[k] if 0 <= k < len(self._frames) else 0
            self._w_t_info.value = f"iteration {it}"
        self._request_3d(crop, live=live)

    def _draw_slice(self, crop) -> None:
        plane, index = self._w_plane.value, int(self._w_slice.value)
        self._drawn_crop = crop
        self._canvas.show(self._render_slice(plane, index), plane_spacing(self._geom.spacing, plane), redraw=False)
        self._canvas.set_circles(self._seed_circles(plane, index))

    def _current_crop(self):
        with self._frames_lock:
            n = len(self._frames)
            if n == 0:
                return None
            k = int(self._w_t.value)
            return self._frames.get(min(k, n - 1))

    def _refresh_views(self) -> None:
        crop = self._current_crop()
        with self._lock:
            self._draw_slice(crop)
            n = len(self._frames)
            self._w_t_info.value = f"iteration {self._frames.iterations[min(int(self._w_t.value), n - 1)]}" if n \
                else "no frames yet"
        self._request_3d(crop)

    @staticmethod
    def _seed_mesh(seeds):
        import pyvista as pv

        if not seeds:
            return None
        balls = [pv.Sphere(radius=s.radius_mm, center=s.center_mm, theta_resolution=20, phi_resolution=14)
                 for s in seeds]
        return pv.merge(balls) if len(balls) > 1 else balls[0]

    def _snake_mesh(self, crop, step: int = 1):
        import pyvista as pv

        if crop is None or not crop.any():
            return pv.PolyData()
        lo = self._box[0]
        g = self._geom
        origin = index_to_world(g, np.asarray(lo, float)[None])[0]
        if step > 1:
            crop = np.ascontiguousarray(crop[::step, ::step, ::step])
        img = array_to_image(crop, spacing=tuple(s * step for s in g.spacing), origin=origin, direction=g.direction)
        try:
            return marching_cubes(img)
        except CTKitError:
            return pv.PolyData()

    def _request_3d(self, crop, *, live=False) -> None:
        """Render ``crop`` and the seeds in 3-D on the main thread.

        Every VTK call (meshes, contours, rendering) stays on the main thread:
        VTK running on two threads at once can deadlock with the GIL.
        """
        seeds = list(self._seeds)
        step = self.preview_downsample if live else 1

        def job():
            t0 = time.perf_counter()
            surf = self._snake_mesh(crop, step)
            t1 = time.perf_counter()
            self._scene.update({"snake": surf, "seeds": self._seed_mesh(seeds)})
            self.last_update.update(contour_s=t1 - t0, render_s=self._scene.last_render_s,
                                    triangles=int(surf.n_cells), rendered_at=time.perf_counter())
            if live:
                self.last_update["frames_shown"] = self.last_update.get("frames_shown", 0) + 1

        on_main = threading.current_thread() is threading.main_thread()
        if not on_main and self._scene.runner.loop is None:
            self._pending_job = job  # no kernel loop to hand it to: rendered by wait() on the main thread
            return
        if on_main and live and self._state == "running":
            # the snake runs on this thread (run(blocking=True)): one 3-D frame a second, so that it is
            # not slowed down much
            now = time.perf_counter()
            if now - self._last_3d < 1.0:
                self._pending_job = job
                return
            self._last_3d = now
        self._pending_job = None
        self._scene.submit(job)

    def _show_t(self, k: int) -> None:
        with self._frames_lock:
            n = len(self._frames)
            if n == 0:
                self._refresh_views()
                return
            crop = self._frames.get(k)
        with self._quiet():
            self._w_t.value = k
        self._follow = k == n - 1
        self._show_frame(k, crop)
