"""SnakeWidget's seed bubbles: the seed list and its fields, placing and moving seeds by clicks."""

from __future__ import annotations

import numpy as np

from ctkit.convert import index_to_world
from ctkit.errors import CTKitError, ParameterError
from ctkit.render import plane_shape, plane_to_index
from ctkit.segment import Sphere

from .._base.canvas import step_slice
from .._base.controls import widen_to

__all__ = ["CLICK_MODES", "SeedTools", "seed"]

#: What a click on the slice does: add a seed, or move the selected one.
CLICK_MODES = ("add", "move")


def seed(value) -> Sphere:
    """A Sphere from a Sphere, a dict (:meth:`Sphere.to_dict`) or a (center_mm, radius_mm[, label]) tuple."""
    if isinstance(value, Sphere):
        return value
    if isinstance(value, dict):
        try:
            return Sphere.from_dict(value)
        except KeyError:
            raise ParameterError(f"a seed dict needs 'center_mm' and 'radius_mm', got {value!r}") from None
    try:
        return Sphere(*value)
    except TypeError:
        raise ParameterError(
            f"a seed must be a Sphere, a dict or (center_mm, radius_mm[, label]), got {value!r}") from None


class SeedTools:
    """The seeds of a :class:`~widgets.snake.SnakeWidget`: the public seed calls, the seed list and its
    fields, and the mouse on the slice (a mixin; the widget holds the state and the controls)."""

    # -- seeds ----------------------------------------------------------------------------------
    @property
    def seeds(self) -> list[Sphere]:
        """The seed bubbles (a copy of the list)."""
        return list(self._seeds)

    def add_seed(self, center_mm, radius_mm: float | None = None, label: int | None = None) -> int:
        """Add a seed bubble at world ``center_mm``; returns its position in :attr:`seeds` (now selected)."""
        r = float(self._w_radius.value) if radius_mm is None else radius_mm
        lab = int(self._w_label.value) if label is None else label
        before = list(self._seeds)
        self.set_params(seeds=[*self._seeds, Sphere(tuple(np.asarray(center_mm, float)), r, lab)])
        self._seed_history().append(before)
        return len(self._seeds) - 1

    def move_seed(self, i: int, center_mm=None, *, radius_mm=None, label=None) -> None:
        """Move, resize or relabel seed ``i``."""
        if not isinstance(i, (int, np.integer)) or not 0 <= i < len(self._seeds):
            raise ParameterError(f"seed {i!r} outside 0..{len(self._seeds) - 1}")
        s = self._seeds[i]
        new = Sphere(tuple(np.asarray(s.center_mm if center_mm is None else center_mm, float)),
                     s.radius_mm if radius_mm is None else radius_mm, s.label if label is None else label)
        seeds = list(self._seeds)
        seeds[i] = new
        self.set_params(seeds=seeds)

    def remove_seed(self, i: int) -> None:
        """Remove seed ``i``."""
        if not isinstance(i, (int, np.integer)) or not 0 <= i < len(self._seeds):
            raise ParameterError(f"seed {i!r} outside 0..{len(self._seeds) - 1}")
        seeds = list(self._seeds)
        del seeds[i]
        before = list(self._seeds)
        self.set_params(seeds=seeds)
        self._seed_history().append(before)

    def undo_seed(self) -> bool:
        """Take back the last seed added or removed (with the mouse, the buttons or these calls).

        Returns False when there is nothing to take back. ``ctrl+z`` on the
        slice view calls it.
        """
        history = self._seed_history()
        if not history:
            return False
        self.set_params(seeds=history.pop())
        return True

    def _seed_history(self) -> list:
        """The seed lists before each add or remove, the latest last (at most 100)."""
        h = self.__dict__.setdefault("_seeds_before", [])
        del h[:-100]
        return h

    # -- internals: seed controls --------------------------------------------------------------
    def _sync_seed_list(self, *, load_tool: bool = False) -> None:
        """Show the seeds in the list and the selected one's centre (and with ``load_tool`` its radius, label)."""
        opts = [f"{n}: ({s.center_mm[0]:.1f}, {s.center_mm[1]:.1f}, {s.center_mm[2]:.1f}) mm, "
                f"r {s.radius_mm:.1f} mm, label {s.label}" for n, s in enumerate(self._seeds)]
        s = self._seeds[self._selected] if self._selected is not None and self._seeds else None
        with self._quiet():
            self._w_seeds.options = opts
            self._w_seeds.index = self._selected if s is not None else None
            if s is not None:
                self._w_x.value, self._w_y.value, self._w_z.value = s.center_mm
                if load_tool:
                    widen_to(self._w_radius, s.radius_mm)
                    self._w_label.value = s.label
        self._w_remove.disabled = s is None

    def _select(self, i) -> None:
        with self._lock:
            self._selected = i if i is not None and 0 <= i < len(self._seeds) else None
            self._sync_seed_list(load_tool=True)
        self._refresh_views()

    def _add_seed_here(self) -> None:
        """Add a seed at the centre of the slice shown."""
        plane, index = self._w_plane.value, int(self._w_slice.value)
        rows, cols = plane_shape(self._geom.size, plane)
        ijk = plane_to_index(self._geom.size, plane, index, (rows - 1) / 2, (cols - 1) / 2)
        self.add_seed(index_to_world(self._geom, ijk[None])[0])

    def _remove_selected(self) -> None:
        if self._selected is not None:
            self.remove_seed(self._selected)

    def _on_select(self, change) -> None:
        if not self._updating:
            self._select(change["new"])

    def _on_seed_field(self, change) -> None:
        if self._updating or self._selected is None:
            return
        try:
            self.move_seed(self._selected, (self._w_x.value, self._w_y.value, self._w_z.value),
                           radius_mm=self._w_radius.value, label=int(self._w_label.value))
        except CTKitError as exc:
            self._show_error(exc)

    # -- the mouse on the slice ------------------------------------------------------------------
    def _on_mouse(self, kind, row, col, event) -> None:
        try:
            if kind == "scroll":
                step_slice(self._w_slice, event)
                return
            if kind not in ("press", "drag") or row is None:
                return
            if kind == "press" and getattr(event, "button", 1) != 1:
                return
            plane, index = self._w_plane.value, int(self._w_slice.value)
            world = index_to_world(self._geom, plane_to_index(self._geom.size, plane, index, row, col)[None])[0]
            world = np.round(world, 3)  # a click is no more precise than that
            if kind == "press" and (self._w_click.value == "add" or self._selected is None):
                self.add_seed(world)
            elif self._selected is not None and (kind == "drag" or self._w_click.value == "move"):
                self.move_seed(self._selected, world)
        except CTKitError as exc:
            self._show_error(exc)
