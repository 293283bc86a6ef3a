"""Cut views of volume meshes: cut planes, their controls, the camera on the cut face, colour bars.

Used by the widgets that show a volume mesh (:mod:`widgets.mesh`, :mod:`widgets.material`).
"""

from __future__ import annotations

import numpy as np

from ctkit.errors import ParameterError

from .checks import check_choice, check_number
from .deps import require_ipywidgets
from .scene import DEFAULT_VIEW

__all__ = ["CLIP_AXES", "CLIP_MODES", "CLIP_KEYS", "Cutter", "CutControls", "CutView", "aim_camera",
           "add_colour_bar", "check_clip", "tet_corners"]

#: Axes of the cut plane.
CLIP_AXES = ("x", "y", "z")
#: Cut kinds: whole elements on the kept side and those the plane crosses ("crinkle", as in the
#: paper's Figure 11), elements cut exactly at the plane ("exact"), or no cut ("off").
CLIP_MODES = ("crinkle", "exact", "off")


# =========================================================================== validation


def check_clip(key: str, value):
    """Validated value of one of the cut-plane parameters (``clip_axis``, ``clip_position``...)."""
    if key == "clip_axis":
        return check_choice(value, key, CLIP_AXES)
    if key == "clip_mode":
        return check_choice(value, key, CLIP_MODES)
    if key == "clip_position":
        return check_number(value, key, lo=0.0, hi=1.0)
    if key == "clip_invert":
        if not isinstance(value, (bool, np.bool_)):
            raise ParameterError(f"clip_invert must be True or False, got {value!r}")
        return bool(value)
    raise KeyError(key)


CLIP_KEYS = ("clip_axis", "clip_position", "clip_mode", "clip_invert")


# =========================================================================== cut plane


#: For each cut axis: whether the kept half lies below the plane (its cut face looks towards
#: +axis), the camera direction (focal point to camera) that looks at that face, and the view-up.
_CUT_VIEWS = {
    "x": (True, (1.0, -0.45, 0.35), (0.0, 0.0, 1.0)),
    "y": (False, (0.35, -1.0, 0.35), (0.0, 0.0, 1.0)),
    "z": (True, (0.3, -0.55, 1.0), (0.0, -1.0, 0.0)),
}


def tet_corners(grid) -> np.ndarray | None:
    """(n_cells, 4) corner ids of a grid of linear or quadratic tetrahedra, else None."""
    import pyvista as pv

    cd = grid.cells_dict
    for ct in (pv.CellType.TETRA, pv.CellType.QUADRATIC_TETRA):
        if ct in cd and len(cd) == 1:
            return np.asarray(cd[ct])[:, :4]
    return None


class Cutter:
    """Cuts of one volume mesh by axis-aligned planes, kept whole ("crinkle") or cut exactly.

    Parameters
    ----------
    grid : pyvista.UnstructuredGrid
        The mesh (its cell and point data go with the cut).

    Notes
    -----
    The per-element extent along each axis is computed once (numpy), so a
    crinkle cut at a new position costs one ``extract_cells``: ~20 ms at 35k
    tetrahedra. The kept half is the one whose cut face the camera of
    :func:`aim_camera` looks at; ``invert`` keeps the other one.

    Examples
    --------
    >>> import pyvista as pv
    >>> grid = pv.ImageData(dimensions=(5, 5, 5)).to_tetrahedra()
    >>> cut = Cutter(grid)
    >>> half = cut.cut("x", 0.5, "crinkle")
    >>> 0 < half.n_cells < grid.n_cells, cut.position_mm("x", 0.5)
    (True, 2.0)
    """

    def __init__(self, grid):
        self.grid = grid
        self.bounds = np.asarray(grid.bounds, float)
        self._cells = tet_corners(grid)
        self._ranges: dict = {}

    def position_mm(self, axis: str, fraction: float) -> float:
        """World coordinate (mm) of the plane at ``fraction`` (0..1) of the mesh's extent along ``axis``."""
        a = CLIP_AXES.index(axis)
        lo, hi = self.bounds[2 * a], self.bounds[2 * a + 1]
        return float(lo + fraction * (hi - lo))

    def _range(self, a: int):
        r = self._ranges.get(a)
        if r is None:
            c = np.asarray(self.grid.points, float)[self._cells, a]
            r = self._ranges[a] = (c.min(axis=1), c.max(axis=1))
        return r

    def cut(self, axis: str, fraction: float, mode: str, invert: bool = False):
        """The mesh cut by the plane at ``fraction`` along ``axis`` (``mode`` of :data:`CLIP_MODES`)."""
        if mode == "off" or self.grid.n_cells == 0:
            return self.grid
        a = CLIP_AXES.index(axis)
        below = _CUT_VIEWS[axis][0] != bool(invert)
        pos = self.position_mm(axis, fraction)
        if mode == "crinkle" and self._cells is not None:
            lo, hi = self._range(a)
            ids = np.nonzero(lo <= pos)[0] if below else np.nonzero(hi >= pos)[0]
            return self.grid.extract_cells(ids)
        normal = [0.0, 0.0, 0.0]
        normal[a] = 1.0
        origin = 0.5 * (self.bounds[0::2] + self.bounds[1::2])
        origin[a] = pos
        return self.grid.clip(normal=normal, origin=tuple(origin), invert=below, crinkle=mode == "crinkle")


def aim_camera(plotter, bounds, *, axis: str = "x", mode: str = "crinkle", invert: bool = False) -> None:
    """Point ``plotter``'s camera at the cut face of a :class:`Cutter` cut, framing ``bounds`` (mm).

    With ``mode="off"`` the default view of :mod:`widgets._base.scene` is used.
    """
    b = np.asarray(bounds, float)
    if b.shape != (6,) or not np.all(np.isfinite(b)):
        return
    if mode == "off":
        direction, up = np.asarray(DEFAULT_VIEW, float), (0.0, 0.0, 1.0)
    else:
        _, d, up = _CUT_VIEWS[axis]
        direction = np.asarray(d, float)
        if invert:
            direction[CLIP_AXES.index(axis)] *= -1.0
    direction /= np.linalg.norm(direction)
    centre = 0.5 * (b[0::2] + b[1::2])
    radius = max(float(np.linalg.norm(b[1::2] - b[0::2])) / 2.0, 1e-6)
    plotter.camera_position = [tuple(centre + 4.0 * radius * direction), tuple(centre), up]
    plotter.renderer.ResetCamera(*b)
    plotter.camera.Zoom(1.3)  # ResetCamera fits the bounding sphere, a cube's corners leave room
    # a long box's do not (a 8 x 8 x 16 mm block seen side on went past the top and bottom by 27 %):
    # zoom back out until every corner is inside 95 % of the view (the view's size scales with the zoom)
    reach = _corner_reach(plotter, b)
    if reach > 0.95:
        plotter.camera.Zoom(0.95 / reach)
    plotter.renderer.ResetCameraClippingRange()


def _corner_reach(plotter, b) -> float:
    """How far the corners of the box ``b`` reach in ``plotter``'s view (1: its edge), the larger of x and y."""
    width, height = plotter.window_size
    m = plotter.camera.GetCompositeProjectionTransformMatrix(width / height, -1.0, 1.0)
    reach = 0.0
    for x in b[0:2]:
        for y in b[2:4]:
            for z in b[4:6]:
                px, py, _, w = m.MultiplyPoint((x, y, z, 1.0))
                reach = max(reach, abs(px / w), abs(py / w))
    return reach


class CutControls:
    """The cut-plane controls: axis, kind, position (fraction of the extent) and side.

    Attributes
    ----------
    controls : dict of str to ipywidgets.Widget
        ``clip_axis``, ``clip_mode``, ``clip_position``, ``clip_invert``.
    readout : ipywidgets.HTML
        The plane's position in mm.
    box : ipywidgets.VBox
        All of them.
    """

    def __init__(self, *, prefix: str, style: dict):
        ipw = require_ipywidgets()
        self.controls = {
            "clip_axis": ipw.ToggleButtons(options=CLIP_AXES, value="x", description="cut axis", style=style),
            "clip_mode": ipw.ToggleButtons(options=CLIP_MODES, value="crinkle", description="cut", style=style,
                                           tooltips=["whole elements (Figure 11)", "elements cut at the plane",
                                                     "no cut"]),
            "clip_position": ipw.FloatSlider(value=0.5, min=0.0, max=1.0, step=0.01, description="cut at",
                                             continuous_update=True, readout_format=".2f", style=style,
                                             layout=ipw.Layout(width="340px")),  # a track of 150 px or more
            "clip_invert": ipw.Checkbox(value=False, description="keep the other side", indent=False),
        }
        for key, w in self.controls.items():
            w.add_class(f"ctkit-{prefix}-{key.replace('_', '-')}")
        for w in self.controls.values():
            if hasattr(w, "style") and hasattr(w.style, "button_width"):
                w.style.button_width = "72px"  # "crinkle" whole
        self.readout = ipw.HTML()
        self.readout.add_class(f"ctkit-{prefix}-clip-readout")
        c = self.controls
        self.box = ipw.VBox([c["clip_mode"], c["clip_axis"], ipw.HBox([c["clip_position"], self.readout]),
                             c["clip_invert"]])

    def show(self, params: dict, cutter: Cutter | None) -> None:
        """Set the controls to ``params`` (call inside the widget's quiet block) and the mm readout."""
        for key in CLIP_KEYS:
            self.controls[key].value = params[key]
        off = params["clip_mode"] == "off"
        for key in ("clip_axis", "clip_position", "clip_invert"):
            self.controls[key].disabled = off
        if cutter is None or off:
            self.readout.value = ""
        else:
            mm = cutter.position_mm(params["clip_axis"], params["clip_position"])
            self.readout.value = f"{params['clip_axis']} = {mm:.1f} mm"


def add_colour_bar(plotter, title: str, actor, *, fmt: str = "%.3g"):
    """A horizontal colour bar of ``actor``'s colours at the bottom right, labels and title below it."""
    bar = plotter.add_scalar_bar(title=title, mapper=actor.mapper, n_labels=3, fmt=fmt, color="black",
                                 title_font_size=12, label_font_size=11, width=0.5, height=0.06,
                                 position_x=0.47, position_y=0.1)
    bar.SetTextPositionToPrecedeScalarBar()
    return bar


class CutView:
    """Mixin of the widgets showing a volume mesh in a cut view (``self._scene``): framing, actors, colour bar."""

    _framed = None  # what the camera was last aimed at
    _bar = None  # (title, actor) of the colour bar shown

    @property
    def colour_bars(self) -> tuple[str, ...]:
        """Titles of the colour bars the 3-D view shows now (read-only; none before the first view)."""
        return tuple(self._scene.plotter.scalar_bars.keys())

    def _frame(self, frame, bounds, p: dict, *, aim: bool = True) -> None:
        """Fit the scene to ``bounds`` (mm) when they change and, with ``aim``, turn the camera to the cut face
        of the plane in ``p``, once per ``frame`` (a tuple starting with the bounds)."""
        if frame == self._framed or bounds is None:
            return
        if self._framed is None or self._framed[0] != frame[0]:
            self._scene.set_bounds(bounds)
        if aim:
            aim_camera(self._scene.plotter, bounds, axis=p["clip_axis"], mode=p["clip_mode"], invert=p["clip_invert"])
        self._framed = frame

    def _show_meshes(self, meshes: dict, active, dress) -> None:
        """Update the scene with ``meshes`` (name -> mesh or None), calling ``dress()`` (colour bar,
        opacity) when the actor ``active`` is there: before the render for an actor there already, after
        making it for a new one (then rendered again)."""
        scene = self._scene
        fresh = active is not None and not scene.has_actor(active)
        if not fresh:
            dress()
        scene.update(meshes)
        if fresh:
            dress()
            scene.render()

    def _set_colour_bar(self, title: str | None, actor, *, fmt: str) -> None:
        """Show the colour bar ``title`` of ``actor`` (none when either is None), replacing another one."""
        pl = self._scene.plotter
        if self._bar is not None and (self._bar[0] != title or self._bar[1] is not actor):
            pl.remove_scalar_bar(self._bar[0], render=False)
            self._bar = None
        if title is not None and actor is not None and self._bar is None:
            add_colour_bar(pl, title, actor, fmt=fmt)
            self._bar = (title, actor)
