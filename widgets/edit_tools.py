"""The EditWidget's Segment-Editor tools: paint within an HU range, islands, scissors, and a 3-D view of the label.

:class:`EditTools` is a mixin of :class:`widgets.edit.EditWidget`: it makes
the tools' controls, handles the mouse for the scissors (press, drag an
outline, release to cut) and the islands (a click keeps or removes the piece
under it), gives the brush its editable HU range, and keeps a small 3-D view
of the label being edited up to date after every change. Each tool runs as
one undoable change of the widget's :class:`ctkit.segment.EditLog`
(:func:`ctkit.segment.paint_in_range`, :func:`ctkit.segment.islands`,
:func:`ctkit.segment.scissors`).

The 3-D view is a :class:`widgets._base.scene.Scene`: the label's boundary
contoured on a grid coarse enough for a light surface (:func:`label_surface`), rendered
on the kernel's main thread. From a widget callback the job is handed to the
main thread and only the latest one waits, so a burst of edits costs one
update of the latest labels.
"""

from __future__ import annotations

import html
import math
import time

import numpy as np

from ctkit.convert import Geometry, image_to_array, index_to_world, local_to_world
from ctkit.errors import ParameterError
from ctkit.render import LABEL_COLOURS
from ctkit.segment import SCISSORS_MODES
from ctkit import validate

from ._base.controls import flow
from ._base.scene import Scene

__all__ = ["EditTools", "label_surface", "TOOLS", "ISLAND_CLICKS", "DEFAULT_HU_RANGE"]

#: What the left mouse button does on the slice.
TOOLS = ("brush", "scissors", "islands")
#: What a click with the islands tool does to the piece under it.
ISLAND_CLICKS = ("keep", "remove")
#: The HU range the brush starts with when the range is switched on (ThresholdWidget's bone range).
DEFAULT_HU_RANGE = (226.0, 3071.0)


def label_surface(labels: np.ndarray, geom: Geometry, label: int, *, max_voxels: int = 1_000_000,
                  max_triangles: int = 40_000):
    """A light surface of ``labels == label`` in world mm, for a preview.

    The label's bounding box is sampled every n-th voxel along each axis,
    padded with background so the surface closes and contoured at 0.5
    (flying edges). The surface is decimated by the sampling: n is the
    smallest that keeps the samples under ``max_voxels`` and the triangles
    under ``max_triangles`` (a coarser grid costs milliseconds, a mesh
    decimation tenths of a second).

    Parameters
    ----------
    labels : numpy.ndarray
        Label voxels [z, y, x].
    geom : ctkit.convert.Geometry
        Their grid.
    label : int
        The label to show.
    max_voxels, max_triangles : int
        Budgets of the preview.

    Returns
    -------
    pyvista.PolyData
        Empty when the label has no voxel. ``field_data["step"]`` is n.

    Examples
    --------
    >>> import numpy as np
    >>> from ctkit.convert import geometry, array_to_image
    >>> a = np.zeros((12, 12, 12), np.uint8); a[2:10, 2:10, 2:10] = 1
    >>> s = label_surface(a, geometry(array_to_image(a)), 1)
    >>> s.n_cells > 0, [float(v) for v in s.bounds]  # half a voxel outside the voxel centres 2..9
    (True, [1.5, 9.5, 1.5, 9.5, 1.5, 9.5])
    """
    import pyvista as pv

    m = labels == label
    if not m.any():
        return pv.PolyData()
    nz = [np.flatnonzero(m.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    lo = [int(v[0]) for v in nz]
    hi = [int(v[-1]) + 1 for v in nz]
    box = int(np.prod([b - a for a, b in zip(lo, hi)]))
    n = max(1, int(math.ceil((box / max_voxels) ** (1.0 / 3.0))))
    sx, sy, sz = geom.spacing
    while True:
        sub = m[lo[0]:hi[0]:n, lo[1]:hi[1]:n, lo[2]:hi[2]:n]
        padded = np.pad(sub, 1).astype(np.uint8)
        # local grid (index x spacing): sample t of the padded block is voxel lo + n * (t - 1)
        grid = pv.ImageData(dimensions=padded.shape[::-1], spacing=(sx * n, sy * n, sz * n),
                            origin=((lo[2] - n) * sx, (lo[1] - n) * sy, (lo[0] - n) * sz))
        grid.point_data["m"] = padded.ravel()
        surf = grid.contour([0.5], scalars="m", method="flying_edges", compute_normals=False)
        if surf.n_cells <= max_triangles or min(sub.shape) <= 2:
            break
        # triangles go as 1 / n^2: a coarser grid (milliseconds) instead of a decimation (tenths of a second)
        n = max(n + 1, int(math.ceil(n * math.sqrt(surf.n_cells / max_triangles))))
    surf = local_to_world(surf, geom)
    surf.field_data["step"] = [n]
    return surf


class EditTools:
    """Mixin of :class:`widgets.edit.EditWidget`: the tool controls, their mouse handling and the 3-D view.

    The widget provides ``log``, ``_geom``, ``_lock``, ``_canvas``,
    ``_w_label``, ``_w_mode``, ``_w_status``, ``get_params``, ``pixel_to_world``,
    ``_committed`` and ``_quiet``.
    """

    # -- building ---------------------------------------------------------------------------------
    def _init_tools(self, ipw, *, view_px: int = 240):
        """Make the tools' controls and the 3-D view; returns the box to put beside the slice."""
        self._outline: list = []  # (row, col) pixels of the scissors outline being drawn
        self._w_tool = ipw.ToggleButtons(options=TOOLS, value="brush", description="tool",
                                         tooltips=["paint or erase with the brush", "drag an outline: cut through "
                                                   "the slices", "click a piece of the label: keep or remove it"],
                                         style={"button_width": "84px"})
        self._w_tool.add_class("ctkit-edit-tool")
        # the brush's editable HU range
        self._w_range_on = ipw.Checkbox(value=False, description="only HU", indent=False,
                                        layout=ipw.Layout(width="80px"))
        self._w_range_on.add_class("ctkit-edit-range-on")
        self._w_range_lo = ipw.FloatText(value=DEFAULT_HU_RANGE[0], layout=ipw.Layout(width="76px"))
        self._w_range_lo.add_class("ctkit-edit-range-lo")
        self._w_range_hi = ipw.FloatText(value=DEFAULT_HU_RANGE[1], layout=ipw.Layout(width="76px"))
        self._w_range_hi.add_class("ctkit-edit-range-hi")
        to = ipw.HTML("to", layout=ipw.Layout(width="20px"))
        # scissors
        self._w_cut = ipw.ToggleButtons(options=SCISSORS_MODES, value="erase", description="cut",
                                        tooltips=["erase what the outline encloses",
                                                  "fill it with the label"], style={"button_width": "66px"})
        self._w_cut.add_class("ctkit-edit-scissors-mode")
        self._w_outside = ipw.Checkbox(value=False, description="outside", indent=False,
                                       layout=ipw.Layout(width="80px"))
        self._w_outside.add_class("ctkit-edit-scissors-outside")
        # ticked: the cut goes through every slice (slab None) and the number, kept, is greyed
        self._w_all = ipw.Checkbox(value=True, description="all slices", indent=False,
                                   layout=ipw.Layout(width="90px"))
        self._w_all.add_class("ctkit-edit-scissors-all")
        self._w_depth = ipw.BoundedIntText(value=1, min=1, max=100_000, description="slab ±", disabled=True,
                                           tooltip="slices each side of this one the cut reaches",
                                           layout=ipw.Layout(width="150px"))
        self._w_depth.add_class("ctkit-edit-scissors-depth")
        self._w_all.observe(lambda ch: setattr(self._w_depth, "disabled", ch["new"]), names="value")
        # islands
        self._w_click = ipw.ToggleButtons(options=ISLAND_CLICKS, value="keep", description="click",
                                          tooltips=["keep the piece clicked, remove the label's others",
                                                    "remove the piece clicked"], style={"button_width": "80px"})
        self._w_click.add_class("ctkit-edit-island-click")
        self._w_largest = ipw.Button(description="keep largest", layout=ipw.Layout(width="110px"),
                                     tooltip="keep the label's largest connected piece")
        self._w_largest.add_class("ctkit-edit-keep-largest")
        self._w_small = ipw.Button(description="remove small", layout=ipw.Layout(width="110px"),
                                   tooltip="remove the label's pieces below the voxel count")
        self._w_small.add_class("ctkit-edit-remove-small")
        self._w_min = ipw.BoundedIntText(value=100, min=1, max=10 ** 9, description="< voxels",
                                         layout=ipw.Layout(width="150px"))
        self._w_min.add_class("ctkit-edit-min-voxels")
        self._w_largest.on_click(lambda _: self._guarded(self.keep_largest))
        self._w_small.on_click(lambda _: self._guarded(self.remove_small))
        self._w_label.observe(lambda _: self._updating or self._request_surface(), names="value")
        # the 3-D view of the label
        self._scene = Scene(window_size=(view_px, view_px), css_class="ctkit-edit-3d", rotate=False)
        self._scene.on_error = lambda exc: setattr(self._w_status, "value", html.escape(f"3-D view: {exc}"))
        self._scene.widget.layout.display = "none"  # until the label has a voxel to show
        self._w_3d_info = ipw.HTML()
        self._w_3d_info.add_class("ctkit-edit-3d-info")
        rows = [
            self._w_tool,
            flow([self._w_range_on, self._w_range_lo, to, self._w_range_hi]),
            flow([self._w_cut, self._w_outside]),
            flow([self._w_depth, self._w_all]),
            flow([self._w_click]),
            flow([self._w_largest, self._w_small]),
            self._w_min,
        ]
        return ipw.VBox(rows), ipw.VBox([self._scene.widget, self._w_3d_info])

    # -- parameters -------------------------------------------------------------------------------
    def _tool_params(self) -> dict:
        on = bool(self._w_range_on.value)
        return {"tool": self._w_tool.value,
                "hu_range": (float(self._w_range_lo.value), float(self._w_range_hi.value)) if on else None,
                "cut": self._w_cut.value, "outside": bool(self._w_outside.value),
                "slab": None if self._w_all.value else int(self._w_depth.value),
                "island_click": self._w_click.value, "min_voxels": int(self._w_min.value)}

    @staticmethod
    def _check_tool_params(tool=None, hu_range=False, cut=None, outside=None, slab=False, island_click=None,
                           min_voxels=None) -> dict:
        """The tool parameters of ``set_params``, checked (``hu_range`` or ``slab`` False: unchanged; None: off
        or all slices; ``slab=0``, the older "all", is None)."""
        out = {}
        if tool is not None:
            out["tool"] = validate.choice(tool, "tool", TOOLS)
        if hu_range is not False:
            if hu_range is not None:
                try:
                    lo, hi = hu_range
                except (TypeError, ValueError):
                    raise ParameterError(f"hu_range must be (lower, upper) HU or None, got {hu_range!r}") from None
                lo, hi = validate.finite(lo, "hu_range lower", unit="HU"), validate.finite(hi, "hu_range upper",
                                                                                              unit="HU")
                if lo > hi:
                    raise ParameterError(f"hu_range lower ({lo:g} HU) is above upper ({hi:g} HU); swap them")
                hu_range = (lo, hi)
            out["hu_range"] = hu_range
        if cut is not None:
            out["cut"] = validate.choice(cut, "cut", SCISSORS_MODES)
        if outside is not None:
            out["outside"] = validate.boolean(outside, "outside")
        if slab is not False:
            if slab is not None:
                slab = validate.integer(slab, "slab", lo=0, remedy="slices each side of the one shown; None: all")
            out["slab"] = slab or None
        if island_click is not None:
            out["island_click"] = validate.choice(island_click, "island_click", ISLAND_CLICKS)
        if min_voxels is not None:
            out["min_voxels"] = validate.integer(min_voxels, "min_voxels", lo=1)
        return out

    def _set_tool_params(self, p: dict) -> None:
        """Set what :meth:`_check_tool_params` gave (in the widget's quiet block)."""
        if "tool" in p:
            self._w_tool.value = p["tool"]
        if "hu_range" in p:
            self._w_range_on.value = p["hu_range"] is not None
            if p["hu_range"] is not None:
                self._w_range_lo.value, self._w_range_hi.value = p["hu_range"]
        if "slab" in p:  # None: the box ticked, the number kept
            self._w_all.value = p["slab"] is None
            if p["slab"] is not None:
                self._w_depth.value = p["slab"]
        for key, w in (("cut", self._w_cut), ("outside", self._w_outside),
                       ("island_click", self._w_click), ("min_voxels", self._w_min)):
            if key in p:
                w.value = p[key]

    def _brush_range(self) -> tuple[float, float] | None:
        """The brush's HU range (checked), or None when the brush paints every HU."""
        if not self._w_range_on.value:
            return None
        return self._check_tool_params(hu_range=(self._w_range_lo.value, self._w_range_hi.value))["hu_range"]

    def _dab(self, center, tool: dict) -> None:
        """One brush dab through the log: paint/erase, within the HU range when it is on."""
        rng = tool.get("hu_range")
        if rng is not None:
            label = tool["label"] if tool["mode"] == "paint" else 0
            self.log.paint_in_range(center_mm=center, radius_mm=tool["radius_mm"], label=label, lower=rng[0],
                                    upper=rng[1], plane=tool["plane"])
        elif tool["mode"] == "paint":
            self.log.paint(center_mm=center, radius_mm=tool["radius_mm"], label=tool["label"], plane=tool["plane"])
        else:
            self.log.erase(center_mm=center, radius_mm=tool["radius_mm"], plane=tool["plane"])

    # -- the tools, from code ---------------------------------------------------------------------
    def scissors(self, outline_mm, *, cut=None, outside=None, slab=False) -> None:
        """Cut along the outline ``outline_mm`` ((n, 3) world mm, drawn on the plane shown): one undoable change.

        ``cut`` (``"erase"`` / ``"fill"`` with the widget's label),
        ``outside`` and ``slab`` (slices each side of the one shown; None:
        through every slice) default to the widget's controls.

        Raises
        ------
        ctkit.errors.ParameterError
            Fewer than 3 points, an outline enclosing no voxel centre.
        """
        p = {**self.get_params(), **self._check_tool_params(cut=cut, outside=outside, slab=slab)}
        kw = {"outline_mm": np.round(np.asarray(outline_mm, dtype=float), 4), "plane": p["plane"],
              "mode": p["cut"], "inside": not p["outside"]}
        if p["cut"] == "fill":
            kw["label"] = p["label"]
        if p["slab"]:
            n = self._n_slices(p["plane"])
            kw["slab"] = [max(0, p["index"] - p["slab"]), min(n - 1, p["index"] + p["slab"])]
        self._tool_change("scissors", lambda: self.log.scissors(**kw))

    def scissors_pixels(self, pixels, **kw) -> None:
        """:meth:`scissors` with the outline's (row, col) pixels of the slice shown."""
        self.scissors([self.pixel_to_world(r, c) for r, c in pixels], **kw)

    def keep_largest(self) -> None:
        """Keep the largest connected piece of the widget's label (one undoable change)."""
        label = int(self._w_label.value)
        self._tool_change("islands", lambda: self.log.islands(mode="keep_largest", label=label))

    def remove_small(self, min_voxels=None) -> None:
        """Remove the pieces of the widget's label below ``min_voxels`` voxels (default: the control's)."""
        n = self._check_tool_params(min_voxels=min_voxels)["min_voxels"] if min_voxels is not None \
            else int(self._w_min.value)
        label = int(self._w_label.value)
        self._tool_change("islands", lambda: self.log.islands(mode="remove_small", label=label, min_voxels=n))

    def island_at(self, point_mm, *, keep: bool | None = None) -> None:
        """Keep (or remove, ``keep=False``) the piece under world ``point_mm``; default: the click control."""
        keep = (self._w_click.value == "keep") if keep is None else validate.boolean(keep, "keep")
        at = [round(float(v), 4) for v in np.asarray(point_mm, dtype=float).ravel()]
        mode = "keep_selected" if keep else "remove_selected"
        self._tool_change("islands", lambda: self.log.islands(mode=mode, at_mm=at))

    def surface_png(self) -> bytes:
        """PNG of the 3-D view of the label."""
        return self._scene.png()

    # -- internals --------------------------------------------------------------------------------
    def _tool_change(self, op: str, run) -> None:
        with self._lock:
            before = self.log.labels
            t0 = time.perf_counter()
            self.log.begin_change(op)
            try:
                run()
            finally:
                ch = self.log.end_change()
            self.last_update.update(tool=op, tool_s=time.perf_counter() - t0)
            self._w_status.value = ""
            self._committed(ch, before)

    def _tool_mouse(self, kind, row, col, event) -> bool:
        """The scissors' and islands' mouse; False when the brush has it."""
        tool = self._w_tool.value
        if tool == "brush" and not self._outline:
            return False
        if kind == "move":
            self._canvas.set_cursor(None, redraw=False)
            self._show_cursor_hu(row, col)
            self._canvas.redraw()
            return True
        left = event is None or getattr(event, "button", 1) in (1, None)
        if tool == "islands":
            if kind == "press" and left:
                self.island_at(self.pixel_to_world(row, col))
            return True
        if kind == "press" and left:
            self._outline = [(row, col)]
            self._draw_outline()
        elif kind == "drag" and self._outline:
            self._outline.append((row, col))
            self._draw_outline()
        elif kind == "release" and self._outline:
            pts, self._outline = self._outline, []
            if row is not None:
                pts.append((row, col))
            self._draw_outline()
            if len(pts) >= 3:
                self.scissors_pixels(pts)
        return True

    def _draw_outline(self) -> None:
        self._canvas.set_outline(self._outline)

    def _request_surface(self) -> None:
        self._scene.submit(self._surface_job)

    def _surface_job(self) -> None:
        t0 = time.perf_counter()
        label = int(self._w_label.value)
        labels = image_to_array(self.log.labels, copy=False)
        surf = label_surface(labels, self._geom, label)
        t1 = time.perf_counter()
        colour = tuple(float(v) / 255 for v in LABEL_COLOURS[(label - 1) % len(LABEL_COLOURS)])
        actor = self._scene.actor("label")
        if actor is None and not surf.n_points:  # nothing drawn yet: no plotter made for an empty view
            self._w_3d_info.value = f"label {label} in 3-D: no voxel yet"
            return
        if actor is None:
            self._scene.styles["label"] = {"color": colour, "smooth_shading": False}
            if surf.n_points:  # frame the whole volume: the label grows without the camera jumping
                corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
                w = index_to_world(self._geom, corners * (np.asarray(self._geom.size, float) - 1))
                self._scene.set_bounds(np.column_stack([w.min(axis=0), w.max(axis=0)]).ravel())
        else:
            actor.prop.color = colour
        self._scene.update({"label": surf})
        self._scene.widget.layout.display = None
        t2 = time.perf_counter()
        step = int(surf.field_data["step"][0]) if surf.n_points else 0
        self._w_3d_info.value = (f"label {label} in 3-D: {surf.n_cells:,} triangles"
                                 + (f" (every {step} voxels)" if step > 1 else "") if surf.n_points
                                 else f"label {label} in 3-D: no voxel yet")
        self.last_update.update(surface_s=t2 - t0, contour_s=t1 - t0, triangles=int(surf.n_cells))
