"""MeshWidget: fTetWild (or Gmsh) volume meshing with progress and cancel, the element-quality table (the
paper's Table 2), histograms of the element metrics and a 3-D cut view (its Figure 11) with the
flagged elements highlighted.

The cut-plane helpers here (:class:`Cutter`, :func:`aim_camera`, :class:`CutControls`) serve every
widget that shows a volume mesh (also :mod:`widgets.material`).
"""

from __future__ import annotations

import html
import logging
import math
import textwrap
import time
from functools import partial

import numpy as np

from ctkit.errors import CTKitError, ParameterError
from ctkit.mesh import PRESETS, MeshingCancelled, check_mesh, meshing_info, part_names, tetrahedralize

from ._base.checks import check_choice, check_known, check_number, check_whole
from ._base.controls import close_all, flow, hidden_while_empty
from ._base.cuts import (  # noqa: F401 - the cut views were defined here first
    CLIP_AXES,
    CLIP_KEYS,
    CLIP_MODES,
    CutControls,
    Cutter,
    CutView,
    add_colour_bar,
    aim_camera,
    check_clip,
    tet_corners,
)
from ._base.deps import require_ipywidgets
from ._base.jobs import JobWidget, classed, view_job
from ._base.params import PipelineParams
from ._base.pictures import figure_png, mime_bundle, text_png, tiles_png
from ._base.scene import Scene

__all__ = [
    "MeshWidget",
    "SIZE_MODES",
    "COLOR_BY",
    "HIST_METRICS",
    "CLIP_AXES",
    "CLIP_MODES",
    "Cutter",
    "CutControls",
    "aim_camera",
    "add_colour_bar",
    "quality_histograms_png",
]

log = logging.getLogger(__name__)

#: How the element size is given: an ideal edge length (mm) or a target element count.
SIZE_MODES = ("edge_length", "target_elements")
#: Cell colourings of the 3-D view: the part, or one of the element metrics of the quality report.
COLOR_BY = ("part", "scaled_jacobian", "min_dihedral", "aspect_ratio", "shape_factor")
#: Metrics in the histogram panel, left to right.
HIST_METRICS = ("shape_factor", "min_face_angle", "aspect_ratio", "scaled_jacobian", "min_dihedral")
#: Part colours (light, so that the highlighted elements stand out).
PART_COLOURS = ("#e3dac9", "#9ecae1", "#a1d99b", "#bcbddc", "#fdd0a2", "#c6dbef", "#d9d9d9", "#e5f5e0")
WARNING_COLOUR = "#ff7f0e"
ERROR_COLOUR = "#d62728"

#: Colour scale of each metric colouring: colour-bar title, colour map, range (good values bright).
METRIC_STYLES = {
    "scaled_jacobian": ("scaled Jacobian", "viridis", (0.0, 1.0)),
    "min_dihedral": ("min dihedral (deg)", "viridis", (0.0, 70.53)),
    "aspect_ratio": ("aspect ratio", "viridis_r", (1.0, 5.0)),
    "shape_factor": ("shape factor", "viridis", (0.0, 1.0)),
}

_EDGES = {"show_edges": True, "edge_color": "#4d4d4d", "line_width": 0.5}
_MAX_MARKERS = 2000


def quality_histograms_png(report, *, metrics=HIST_METRICS, width_px: int = 980, height_px: int = 200) -> bytes:
    """PNG of one histogram per element metric of a :class:`ctkit.mesh.QualityReport`.

    The ABAQUS warning limits of the report's criteria are drawn in red (shape
    factor 1e-4, face angle 5 deg, aspect ratio 10), Verdict's "acceptable"
    bounds for tetrahedra dashed grey (aspect ratio 3, scaled Jacobian 0.5,
    min dihedral 40 deg). The shape factor is on a log axis (its warning limit
    is 1e-4); elements with zero or negative volume are counted in its title.
    Drawn with matplotlib's Agg canvas (no pyplot figure is left open).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullLocator

    crit = report.criteria
    limits = {
        "shape_factor": [(crit.shape_factor_min, "red", "-")],
        "min_face_angle": [(crit.face_angle_min, "red", "-")],
        "max_face_angle": [(crit.face_angle_max, "red", "-")],
        "aspect_ratio": [(crit.aspect_ratio_max, "red", "-"), (3.0, "0.5", "--")],
        "scaled_jacobian": [(0.5, "0.5", "--")],
        "min_dihedral": [(40.0, "0.5", "--")],
    }
    fig = Figure(figsize=(width_px / 100, height_px / 100), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    for ax, name in zip(axes, metrics):
        if name not in report.metrics:
            raise ParameterError(f"unknown metric {name!r}; choose from {sorted(report.metrics)}")
        v = np.asarray(report.metrics[name], float)
        v = v[np.isfinite(v)]
        title = name.replace("_", " ")
        if name == "shape_factor":
            bad = int((v <= 0).sum())
            v = v[v > 0]
            lo = min(float(v.min()) if v.size else 1e-5, 1e-5)
            bins = np.logspace(math.floor(math.log10(lo)), 0, 41)
            ax.set_xscale("log")
            ax.xaxis.set_minor_locator(NullLocator())
            if bad:
                title += f" ({bad} <= 0)"
        elif v.size and v.max() > v.min():
            bins = 40
        else:  # all equal (or none): one bin around the value
            c = float(v[0]) if v.size else 0.0
            bins = np.linspace(c - 0.5, c + 0.5, 2)
        if v.size:
            counts, edges = np.histogram(v, bins=bins)
            ax.stairs(counts, edges, fill=True, color="0.45")
            ax.set_yscale("log")
            ax.set_ylim(0.7, None)
            ax.yaxis.set_minor_locator(NullLocator())  # fewer tick objects: the figure draws in a third of the time
        n_fail = len(report.failed.get(name, ()))
        if n_fail:
            title += f": {n_fail} flagged"
        for lim, colour, style in limits.get(name, []):
            ax.axvline(lim, color=colour, lw=1, ls=style)
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel("elements", fontsize=8)
    fig.subplots_adjust(left=0.055, right=0.99, bottom=0.17, top=0.87, wspace=0.32)  # tight_layout: ~1 s more
    return figure_png(fig)


def _as_surface(surface_or_parts):
    """(what tetrahedralize gets, one PolyData for the preview, number of parts)."""
    import pyvista as pv

    obj = surface_or_parts
    if isinstance(obj, pv.PolyData):
        items = [obj]
        if "labels" in obj.cell_data:
            n = len(np.unique(np.asarray(obj.cell_data["labels"])))
            return obj, obj, max(n, 1)
    elif isinstance(obj, pv.MultiBlock):
        items = [obj[i] for i in range(obj.n_blocks)]
    elif isinstance(obj, dict):
        items = list(obj.values())
    elif isinstance(obj, (list, tuple)):
        items = list(obj)
    else:
        raise ParameterError("surface_or_parts must be a pyvista.PolyData surface or a list, dict or MultiBlock of "
                             f"them (what ctkit.mesh.tetrahedralize takes), got {type(obj).__name__}")
    if not items or any(not isinstance(s, pv.PolyData) or s.n_cells == 0 for s in items):
        raise ParameterError("surface_or_parts: every part must be a pyvista.PolyData with triangles")
    preview = items[0] if len(items) == 1 else pv.merge(items)
    return obj, preview, len(items)


# =========================================================================== the widget

_MESH_KEYS = ("size_mode", "edge_length", "target_elements", "quality", "epsilon", "engine")
ENGINES = ("ftetwild", "gmsh", "auto")
_VIEW_KEYS = CLIP_KEYS + ("color_by", "opacity")
_DEFAULTS = {"size_mode": "edge_length", "edge_length": None, "target_elements": 30000, "quality": "fast",
             "epsilon": None, "engine": "ftetwild", "clip_axis": "x", "clip_position": 0.5, "clip_mode": "crinkle", "clip_invert": False,
             "color_by": "part", "opacity": 1.0}


class MeshWidget(JobWidget, CutView, PipelineParams):
    """Tetrahedralize a surface with fTetWild and check the elements as ABAQUS does, with a 3-D cut view.

    Wraps :func:`ctkit.mesh.tetrahedralize` and :func:`ctkit.mesh.check_mesh`.
    The controls set the element size (an ideal edge length in mm, or a
    target element count), the fTetWild preset and the envelope; "Run" meshes
    in a background thread with a progress bar, "Cancel" stops fTetWild. The
    result shows the quality table per part (the paper's Table 2), histograms
    of the element metrics with the ABAQUS limits, and a 3-D view of the mesh
    cut by a plane (the paper's Figure 11) with the elements the report flags
    highlighted: warnings orange, errors red, each with a marker ball at its
    centroid, drawn whole whatever the cut.

    Parameters
    ----------
    surface_or_parts : pyvista.PolyData, list, dict or MultiBlock, optional
        What :func:`~ctkit.mesh.tetrahedralize` takes: one closed surface in
        mm or several parts. None only together with ``mesh``.
    mesh : pyvista.UnstructuredGrid, optional
        An existing tetrahedral mesh to show and check at once (a pipeline's,
        or one made earlier); it stands for the current parameters until they
        change. "Run" re-meshes ``surface_or_parts``.
    size_mode : {"edge_length", "target_elements"}
        Which of the two size controls applies.
    edge_length : float, optional
        Ideal edge length in mm; None: the preset's fraction of the bounding
        box diagonal (the control's "preset" box ticked, the preset's value shown).
    target_elements : int
        Element count aimed at in ``"target_elements"`` mode (several fTetWild runs).
    quality : {"fast", "default"}
        fTetWild preset (:data:`ctkit.mesh.PRESETS`).
    epsilon : float, optional
        Envelope in mm; None: the preset's (the "preset" box ticked, its value shown).
    engine : {"ftetwild", "gmsh", "auto"}
        Volume mesher (:func:`~ctkit.mesh.tetrahedralize`'s ``engine``): fTetWild
        (any surface), Gmsh (about ten times faster, clean closed surfaces only;
        the ``[gmsh]`` extra; preset and envelope do not apply) or auto.
    clip_axis : {"x", "y", "z"}
    clip_position : float
        Position of the cut plane as a fraction 0..1 of the mesh's extent along the axis.
    clip_mode : {"crinkle", "exact", "off"}
        Whole elements (Figure 11), elements cut at the plane, or no cut.
    clip_invert : bool
        Keep the other side of the plane (the camera turns to face it).
    color_by : {"part", "scaled_jacobian", "min_dihedral", "aspect_ratio", "shape_factor"}
        Cell colouring of the mesh (metrics with a colour bar).
    opacity : float
        Opacity of the mesh in [0.05, 1] (lower it to see flagged elements inside).
    conformal, check_input, num_threads
        Passed to :func:`~ctkit.mesh.tetrahedralize`.
    run : bool
        Mesh at once, in the constructor (blocking). Default: wait for "Run"
        or :meth:`run`.
    view_size : (int, int)
        Size of the 3-D view in pixels.

    Attributes
    ----------
    widget : ipywidgets.VBox
        The 3-D view beside the size, run and view controls, the quality
        table and the metric histograms below.
    progress_log : list of (float, str)
        ``(fraction, message)`` of every progress report of the last run.
    last_run : dict
        ``seconds``, ``n_elements``, ``n_nodes`` of the last finished run, ``engine``
        (the mesher that ran, "Gmsh" or "fTetWild", shown in the status line) and,
        when ``engine="auto"`` chose it, ``engine_reason``.
    last_update : dict
        Timings (s) of the latest 3-D update: ``cut_s``, ``render_s``, ``update_s``.

    Notes
    -----
    The widget does not display itself: put it last in a cell. The meshing
    parameters take effect on the next run (fTetWild takes seconds to
    minutes); the cut and colouring update the view at once. 3-D updates
    are rendered on the kernel's main thread, the latest one only (see
    :mod:`widgets._base.scene`); while fTetWild runs they wait for it to finish.
    Errors of ctkit (a surface that is not closed, an edge length larger
    than a part...) are shown in the widget's error line, not raised from
    the button; :meth:`run` with ``blocking=True`` raises them too.
    Exported notebooks show a static PNG of the view, the histograms and the
    table (``_repr_mimebundle_``).

    Examples
    --------
    >>> import pyvista as pv
    >>> from widgets.mesh import MeshWidget
    >>> w = MeshWidget(pv.Icosphere(radius=10.0, nsub=2), edge_length=5.0, epsilon=0.2)
    >>> w.state
    'idle'
    >>> w.run(blocking=True)
    >>> w.state, w.report.n_errors, w.result.n_cells > 50
    ('done', 0, True)
    >>> w.set_params(clip_axis="z", clip_position=0.3)
    >>> w.close()
    """

    def __init__(self, surface_or_parts=None, *, mesh=None, size_mode: str = "edge_length",
                 edge_length: float | None = None, target_elements: int = 30000, quality: str = "fast",
                 engine: str = "ftetwild",
                 epsilon: float | None = None, clip_axis: str = "x", clip_position: float = 0.5,
                 clip_mode: str = "crinkle", clip_invert: bool = False, color_by: str = "part",
                 opacity: float = 1.0, conformal: bool = True, check_input: bool = True,
                 num_threads: int | None = None, run: bool = False, view_size=(520, 420)):
        ipw = require_ipywidgets()
        import pyvista as pv

        self._init_job()
        if surface_or_parts is None and mesh is None:
            raise ParameterError("give surface_or_parts (a closed surface or parts to mesh) or mesh (a mesh to show)")
        if surface_or_parts is not None:
            self._surface, self._input, self._n_parts = _as_surface(surface_or_parts)
        else:
            self._surface, self._input, self._n_parts = None, None, 1
        if mesh is not None:
            if not isinstance(mesh, pv.UnstructuredGrid) or mesh.n_cells == 0:
                raise ParameterError(f"mesh must be a non-empty pyvista.UnstructuredGrid of tetrahedra, "
                                     f"got {type(mesh).__name__}")
            report = check_mesh(mesh)
        self._tet_options = {"conformal": bool(conformal), "check_input": bool(check_input),
                             "num_threads": num_threads}
        self._params = dict(_DEFAULTS)
        self._result = None
        self._report = None
        self._result_key = None
        self._hist_png = b""
        self._display = None
        self._init_cancel("meshing")
        self.last_run: dict = {}
        self.last_update: dict = {}
        self._diag = None
        if self._input is not None:
            b = np.asarray(self._input.bounds, float)
            self._diag = float(np.linalg.norm(b[1::2] - b[0::2]))

        st = {"description_width": "120px"}
        self._w = {
            "size_mode": ipw.ToggleButtons(options=[("edge length", "edge_length"),
                                                    ("target count", "target_elements")],
                                           value="edge_length", description="element size", style=st),
            "edge_length": ipw.BoundedFloatText(value=1.0, min=1e-6, max=1e6, step=0.1, description="edge (mm)",
                                                style=st, layout=ipw.Layout(width="230px")),
            "target_elements": ipw.BoundedIntText(value=30000, min=10, max=100_000_000, step=1000,
                                                  description="elements", style=st, layout=ipw.Layout(width="230px")),
            "quality": ipw.Dropdown(options=list(PRESETS), value="fast", description="preset", style=st,
                                    layout=ipw.Layout(width="230px")),
            "epsilon": ipw.BoundedFloatText(value=0.1, min=1e-6, max=1e6, step=0.05, description="envelope (mm)",
                                            style=st, layout=ipw.Layout(width="230px")),
            "engine": ipw.Dropdown(options=[("fTetWild", "ftetwild"), ("Gmsh", "gmsh"), ("auto", "auto")],
                                   value="ftetwild", description="mesher", style=st, layout=ipw.Layout(width="230px")),
            "color_by": ipw.Dropdown(options=COLOR_BY, value="part", description="colour", style=st,
                                     layout=ipw.Layout(width="280px")),
            "opacity": ipw.FloatSlider(value=1.0, min=0.05, max=1.0, step=0.05, description="opacity", style=st,
                                       continuous_update=False),
        }
        self._w["size_mode"].style.button_width = "112px"  # "target count" whole
        self._cut = CutControls(prefix="mesh", style=st)
        self._w.update(self._cut.controls)
        self._wire_controls("mesh")
        # ticked: the preset's value (None), shown greyed in the entry; unticked: the value typed there
        self._w_preset = {k: classed(ipw.Checkbox(value=True, description="preset", indent=False,
                                                  layout=ipw.Layout(width="80px")), f"ctkit-mesh-{c}-preset")
                          for k, c in (("edge_length", "edge-length"), ("epsilon", "epsilon"))}
        for key, box in self._w_preset.items():
            box.observe(partial(self._on_preset_box, key), names="value")
        self._w_cancel = classed(ipw.Button(description="Cancel", icon="stop", disabled=True,
                                            layout=ipw.Layout(width="90px")), "ctkit-mesh-cancel")
        self._job_controls(ipw, "mesh", run="Run", run_width="90px", progress_width="200px")
        self._w_table = classed(ipw.HTML(), "ctkit-mesh-quality-table")
        self._w_legend = classed(ipw.HTML(), "ctkit-mesh-legend")
        self._w_hist = hidden_while_empty(classed(ipw.Image(format="png"), "ctkit-mesh-histograms"))
        self._w_run.disabled = self._surface is None
        self._w_cancel.on_click(lambda _: self.cancel())

        self._scene = Scene(window_size=view_size, styles=self._styles(), css_class="ctkit-3d-view")
        self._scene.on_error = self._show_error

        size_box = ipw.VBox([self._w["size_mode"], flow([self._w["edge_length"], self._w_preset["edge_length"]]),
                             self._w["target_elements"], self._w["engine"], self._w["quality"],
                             flow([self._w["epsilon"], self._w_preset["epsilon"]])])
        run_box = flow([self._w_run, self._w_cancel, self._w_progress])
        view_box = ipw.VBox([self._cut.box, self._w["color_by"], self._w["opacity"]])
        controls = ipw.VBox([size_box, run_box, self._w_status, self._w_error, view_box, self._w_legend])
        self.widget = ipw.VBox([flow([self._scene.widget, controls], grow_min="300px"), self._w_table, self._w_hist])
        self.widget.add_class("ctkit-mesh")

        self.set_params(size_mode=size_mode, edge_length=edge_length, target_elements=target_elements,
                        quality=quality, epsilon=epsilon, engine=engine, clip_axis=clip_axis, clip_position=clip_position,
                        clip_mode=clip_mode, clip_invert=clip_invert, color_by=color_by, opacity=opacity)
        if mesh is not None:
            self._set_result(mesh, report, self._mesh_key(self._params), seconds=None)
            self._state = "done"
        self._sync()
        self._request_view()
        if run:
            self.run(blocking=True)

    # -- parameters ---------------------------------------------------------------------------
    def get_params(self) -> dict:
        """The meshing parameters in the pipeline's names: ``Pipeline.set_params(**w.get_params())`` meshes alike.

        Keys: ``mesh__quality``, ``mesh__engine``, ``mesh__epsilon`` (mm;
        None for Gmsh), ``mesh__edge_length`` (mm) or ``mesh__target_elements``
        (the one of :attr:`size_mode` set, the other None) and
        ``mesh__num_threads``. :meth:`to_toml` writes them as a file
        ``ctkit run`` accepts.
        """
        p = self._all_params()
        by_length = p["size_mode"] == "edge_length"
        return self._params_dict({"mesh__quality": p["quality"], "mesh__engine": p["engine"],
                "mesh__epsilon": None if p["engine"] == "gmsh" else p["epsilon"],
                "mesh__edge_length": p["edge_length"] if by_length else None,
                "mesh__target_elements": None if by_length else p["target_elements"],
                "mesh__num_threads": self._tet_options["num_threads"]})

    _MOVED = {"quality": "mesh__quality", "engine": "mesh__engine", "epsilon": "mesh__epsilon"}

    def get_view(self) -> dict:
        """The size mode and the view: ``size_mode``, ``edge_length``, ``target_elements`` (both kept, the
        one of ``size_mode`` used), ``clip_axis``, ``clip_position``, ``clip_mode``, ``clip_invert``,
        ``color_by``, ``opacity``."""
        p = self._all_params()
        return {k: p[k] for k in ("size_mode", "edge_length", "target_elements") + _VIEW_KEYS}

    def _all_params(self) -> dict:
        """Every parameter under the widget's own names (what observers get as ``old``/``new``)."""
        with self._lock:
            return dict(self._params)

    @property
    def size_mode(self) -> str:
        """``"edge_length"`` or ``"target_elements"``: how the element size is given."""
        return self._all_params()["size_mode"]

    def _own_names(self, params: dict) -> dict:
        params = dict(params)
        own = {}
        for key, name in (("mesh__quality", "quality"), ("mesh__engine", "engine"), ("mesh__epsilon", "epsilon")):
            if key in params:
                if name in params:
                    raise ParameterError(f"{key} and {name} are the same parameter; give one of them")
                own[name] = params.pop(key)
        if "mesh__num_threads" in params:
            n = params.pop("mesh__num_threads")
            own["num_threads"] = None if n is None else check_whole(n, "mesh__num_threads", 1, 4096)
        if "mesh__edge_length" in params or "mesh__target_elements" in params:
            length, count = params.pop("mesh__edge_length", None), params.pop("mesh__target_elements", None)
            if length is not None and count is not None:
                raise ParameterError("mesh__edge_length and mesh__target_elements are two ways to give the element "
                                     "size; give one of them (the other None)")
            if count is not None:
                own.update(size_mode="target_elements", target_elements=count)
            else:
                own.update(size_mode="edge_length", edge_length=length)
        own.update(params)
        return own

    def set_params(self, **params) -> None:
        """Set any of the parameters :meth:`get_params` and :meth:`get_view` return.

        The widget's own names of the meshing parameters (``quality``,
        ``edge_length``, ``size_mode``...) work too. Everything is checked
        before anything changes. Meshing parameters apply on the next
        :meth:`run`; view parameters update the 3-D view (at once when called
        on the main thread).

        Raises
        ------
        ctkit.errors.ParameterError
            An unknown parameter or a bad value; the message names it.
        """
        params = self._own_names(params)
        threads = params.pop("num_threads", self._tet_options["num_threads"])
        check_known(params, _DEFAULTS, "MeshWidget")
        new = {k: self._check(k, v) for k, v in params.items()}
        with self._lock:
            old = dict(self._params)
            self._params.update(new)
            changed = {k for k in new if new[k] != old[k]}
            if threads != self._tet_options["num_threads"]:
                self._tet_options["num_threads"] = threads
                changed.add("num_threads")
            self._sync()
        if not changed:
            return
        if changed & set(_VIEW_KEYS):
            self._request_view()
        self._show_status()
        self._notify("params", old, self._all_params())

    @staticmethod
    def _check(key, value):
        if key in CLIP_KEYS:
            return check_clip(key, value)
        if key == "size_mode":
            return check_choice(value, key, SIZE_MODES)
        if key == "quality":
            return check_choice(value, key, tuple(PRESETS))
        if key == "engine":
            return check_choice(value, key, ENGINES)
        if key == "color_by":
            return check_choice(value, key, COLOR_BY)
        if key in ("edge_length", "epsilon"):
            return None if value is None else check_number(value, key, lo=0.0, lo_open=True, unit=" mm")
        if key == "target_elements":
            return check_whole(value, key, 10, 100_000_000)
        if key == "opacity":
            return check_number(value, key, lo=0.05, hi=1.0)
        raise KeyError(key)

    def observe(self, handler) -> None:
        """Call ``handler(change)`` on changes: ``change["name"]`` is ``"params"`` (old and new parameter
        dicts), ``"state"`` (``"idle"``, ``"running"``, ``"done"``, ``"cancelled"``, ``"failed"``) or
        ``"result"`` (new: the element count); ``change["owner"]`` is the widget.

        Handlers may run on a widget callback thread or the meshing thread.
        """
        self._observers.append(handler)

    # -- running ------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``"idle"`` (no mesh yet), ``"running"``, ``"done"``, ``"cancelled"`` or ``"failed"``."""
        return self._state

    @property
    def stale(self) -> bool:
        """True when the meshing parameters changed since the mesh shown was made (or there is none)."""
        return self._result is None or self._result_key != self._mesh_key(self._params)

    def tetrahedralize_kwargs(self) -> dict:
        """The keyword arguments :meth:`run` passes to :func:`ctkit.mesh.tetrahedralize` (besides ``progress``)."""
        p = self._all_params()
        kw = {"quality": p["quality"], "epsilon": p["epsilon"], **self._tet_options}
        if p["engine"] != "ftetwild":
            kw["engine"] = p["engine"]
            if p["engine"] == "gmsh":
                kw.pop("epsilon")  # fTetWild's envelope
        if p["size_mode"] == "edge_length":
            kw["edge_length"] = p["edge_length"]
        else:
            kw["target_elements"] = p["target_elements"]
        return kw

    def run(self, *, blocking: bool = False) -> None:
        """Mesh the surface with the current parameters.

        Parameters
        ----------
        blocking : bool
            Mesh in the calling thread and return when done (what a notebook
            run unattended wants; ctkit errors are raised after being shown);
            default a background thread (see :meth:`wait`, :meth:`cancel`).

        Raises
        ------
        ctkit.errors.ParameterError
            The widget was given a mesh only (nothing to mesh).
        """
        with self._lock:
            if self._state == "running":
                return
            if self._surface is None:
                raise ParameterError("this widget was given a mesh only; pass surface_or_parts to mesh again")
            kwargs = self.tetrahedralize_kwargs()
            key = self._mesh_key(self._params)
            self._cancel.clear()
            self.progress_log = []
            self._begin_run(0.0)
        self._launch(partial(self._mesh, kwargs, key, raise_errors=blocking), blocking=blocking, name="ctkit-mesh")

    def cancel(self) -> None:
        """Stop a running fTetWild at its next progress report (the previous mesh stays)."""
        super().cancel()

    # -- results ------------------------------------------------------------------------------
    @property
    def result(self):
        """The volume mesh (:class:`pyvista.UnstructuredGrid`, mm) for the current meshing parameters.

        Waits for a background run; meshes (blocking) when there is no mesh
        yet or the meshing parameters changed since it was made, unless the
        last run was cancelled: then it does not mesh behind the user's back.

        Raises
        ------
        ctkit.errors.MeshingCancelled
            The last run was cancelled and there is no mesh for the current
            parameters (the mesh shown, if any, is kept for the earlier ones):
            press Run or call :meth:`run` to mesh again.
        """
        self.wait()
        if self.stale and self._state == "cancelled":
            raise MeshingCancelled("meshing was cancelled, so there is no mesh for the current parameters (the one "
                                   "shown, if any, is for earlier ones): press Run or call run() to mesh again")
        if self.stale:
            self.run(blocking=True)
            if self.stale:
                raise MeshingCancelled(self._error or "meshing was cancelled; run it again")
        return self._result

    @property
    def report(self):
        """:class:`ctkit.mesh.QualityReport` of :attr:`result` (per element, per part)."""
        self.result  # noqa: B018 - makes it when needed
        return self._report

    @property
    def highlighted(self) -> dict:
        """Cell ids drawn highlighted in the 3-D view: ``{"warnings": ids, "errors": ids}``."""
        if self._report is None:
            return {"warnings": np.zeros(0, np.int64), "errors": np.zeros(0, np.int64)}
        return {"warnings": np.asarray(self._report.warning_ids), "errors": np.asarray(self._report.error_ids)}

    def preview_png(self) -> bytes:
        """PNG of the 3-D view as last rendered."""
        return self._scene.png()

    def histograms_png(self) -> bytes:
        """PNG of the metric histograms of the last mesh (empty before one is made)."""
        return self._hist_png

    def png(self) -> bytes:
        """One static picture: the 3-D view, the quality table as text, the histograms."""
        rows = [[self.preview_png()]]
        if self._report is not None:
            text = "\n".join(textwrap.fill(line, 135, subsequent_indent="    ")
                             for line in self._report.to_text().splitlines())
            rows.append([text_png(text, 980)])
        if self._hist_png:
            rows.append([self._hist_png])
        return tiles_png(rows)

    def close(self) -> None:
        """Stop a run, free the 3-D plotter and close the ipywidgets."""
        self._cancel.set()
        self.wait(10.0)
        self._closed = True
        self._scene.close()
        close_all(self.widget)

    # -- internals ----------------------------------------------------------------------------
    @staticmethod
    def _mesh_key(p: dict) -> tuple:
        size = ("edge_length", p["edge_length"]) if p["size_mode"] == "edge_length" \
            else ("target_elements", p["target_elements"])
        return size + (p["quality"], p["epsilon"], p["engine"])

    def _styles(self) -> dict:
        n = max(int(self._n_parts), 1)
        styles = {
            "input": {"color": PART_COLOURS[0], "smooth_shading": True, "specular": 0.2},
            "mesh_part": {"scalars": "part", "cmap": [PART_COLOURS[i % len(PART_COLOURS)] for i in range(n)],
                          "clim": (-0.5, n - 0.5), "n_colors": n, "show_scalar_bar": False, **_EDGES},
            "warnings": {"color": WARNING_COLOUR, **_EDGES},
            "errors": {"color": ERROR_COLOUR, **_EDGES},
            "warning_markers": {"color": WARNING_COLOUR, "opacity": 0.6},
            "error_markers": {"color": ERROR_COLOUR, "opacity": 0.6},
        }
        for name, (_, cmap, clim) in METRIC_STYLES.items():
            styles[f"mesh_{name}"] = {"scalars": name, "cmap": cmap, "clim": clim, "show_scalar_bar": False,
                                      **_EDGES}
        return styles

    def _show_run_controls(self, running: bool) -> None:
        self._w_run.disabled = running or self._surface is None
        self._w_cancel.disabled = not running

    def _preset_mm(self, frac_name: str) -> float | None:
        if self._diag is None:
            return None
        return getattr(PRESETS[self._params["quality"]], frac_name) * self._diag

    def _sync(self) -> None:
        """Controls follow the parameters (quietly)."""
        p = self._params
        with self._quiet():
            for key, w in self._w.items():
                if key in CLIP_KEYS:
                    continue
                if key in self._w_preset:  # None: the preset's value, when known, shown in the entry
                    self._w_preset[key].value = p[key] is None
                    v = p[key] if p[key] is not None else self._preset_mm(f"{key}_fac")
                    if v is not None:
                        w.value = max(v, w.min)
                    w.layout.visibility = "hidden" if v is None else None  # no surface: no preset value to show
                else:
                    w.value = p[key]
            self._cut.show(p, self._display["cutter"] if self._display else None)
        by_edge = p["size_mode"] == "edge_length"
        fixed_engine = p["engine"] == "gmsh"  # Gmsh has no preset or envelope
        self._w["target_elements"].disabled = by_edge
        self._w["quality"].disabled = fixed_engine
        for key, off in (("edge_length", not by_edge), ("epsilon", fixed_engine)):
            self._w_preset[key].disabled = off
            self._w[key].disabled = off or p[key] is None
            mm, fac = self._preset_mm(f"{key}_fac"), getattr(PRESETS[p["quality"]], f"{key}_fac")
            self._w_preset[key].tooltip = (f"the {p['quality']!r} preset's: " + (
                f"{mm:.3g} mm" if mm is not None else f"{fac:g} x the surface's bounding box diagonal")
                + "; untick to type your own value")

    def _show_status(self) -> None:
        s = self._state
        if s == "running":
            return  # the progress reports write the status
        if self._result is None:
            text = {"idle": "no mesh yet: press Run (fTetWild takes seconds to minutes)",
                    "cancelled": "cancelled; no mesh yet", "failed": "failed; no mesh yet"}.get(s, "")
        else:
            m, r = self._result, self._report
            text = f"{m.n_cells:,} elements, {m.n_points:,} nodes"
            if self.last_run.get("seconds") is not None:
                text += f" in {self.last_run['seconds']:.1f} s"
            if self.last_run.get("engine"):  # which mesher ran (engine "auto" chooses): and why, when it chose
                text += f" by {self.last_run['engine']}" + html.escape(self.last_run.get("engine_reason", ""))
            text += f"; {r.n_warnings} warnings ({r.warnings_pct:.3f}%), {r.n_errors} errors"
            if s == "cancelled":
                text = "cancelled; showing the previous mesh: " + text
            elif s == "failed":
                text = "failed; showing the previous mesh: " + text
            if self.stale:
                text += " &mdash; <b>parameters changed since: press Run</b>"
        self._w_status.value = text

    def _mesh(self, kwargs: dict, key: tuple, *, raise_errors: bool = False) -> None:
        try:
            mesh = tetrahedralize(self._surface, progress=self._progress, **kwargs)
            report = check_mesh(mesh)
        except MeshingCancelled:
            self._end_run("cancelled", "warning")
            return
        except Exception as exc:  # noqa: BLE001 - shown; raised to a blocking caller, logged on the thread
            ours = isinstance(exc, CTKitError)
            self._end_run("failed", "danger" if ours else None, error=exc)
            if raise_errors:
                raise
            if not ours:
                log.exception("meshing failed")
            return
        self._set_result(mesh, report, key, seconds=time.perf_counter() - self._run_t0)
        self._end_run("done", "success")
        self._notify("result", None, int(mesh.n_cells))
        self._request_view()

    def _set_result(self, mesh, report, key, *, seconds) -> None:
        hist = quality_histograms_png(report)
        with self._lock:
            self._result, self._report, self._result_key = mesh, report, key
            self._hist_png = hist
            self._display = None
            info = meshing_info(mesh)
            ran = {"gmsh": "Gmsh", "ftetwild": "fTetWild"}.get(info.get("engine"), "")
            self.last_run = {"seconds": seconds, "n_elements": int(mesh.n_cells), "n_nodes": int(mesh.n_points),
                             "engine": ran, "engine_reason": f" ({info['engine_reason']})" if ran and
                             info.get("engine_requested") == "auto" and info.get("engine_reason") else ""}
        self._w_table.value = report._repr_html_()
        self._w_hist.value = hist
        names = part_names(mesh)
        swatches = " ".join(
            f"<span style='background:{PART_COLOURS[i % len(PART_COLOURS)]};padding:0 6px'>&nbsp;</span> "
            f"{html.escape(n)}" for i, n in enumerate(names))
        self._w_legend.value = (f"<small>{swatches}; highlighted: <span style='color:{WARNING_COLOUR}'>"
                                f"&#9679; {report.n_warnings} warnings</span>, <span style='color:{ERROR_COLOUR}'>"
                                f"&#9679; {report.n_errors} errors</span></small>")
        self._show_status()

    # -- internals: the 3-D view ----------------------------------------------------------------
    def _display_data(self):
        """Mesh with the metrics as cell data, its cutter and the highlighted elements (made once per mesh)."""
        import pyvista as pv

        if self._result is None:
            return None
        if self._display is not None and self._display["mesh"] is self._result:
            return self._display
        mesh, rep = self._result, self._report
        grid = mesh.copy(deep=False)  # new arrays go on the copy only
        for name in METRIC_STYLES:
            grid.cell_data[name] = np.asarray(rep.metrics[name], float)
        if "part" not in grid.cell_data:
            grid.cell_data["part"] = np.zeros(grid.n_cells, np.int32)
        cells = tet_corners(grid)
        pts = np.asarray(grid.points, float)
        edge = float(np.median(np.linalg.norm(pts[cells[:, 0]] - pts[cells[:, 1]], axis=1))) if cells is not None \
            and len(cells) else 1.0
        ball = pv.Sphere(radius=0.6 * edge, theta_resolution=12, phi_resolution=8)
        flagged = {}
        for kind, ids in (("warnings", rep.warning_ids), ("errors", rep.error_ids)):
            ids = np.asarray(ids, np.int64)
            if len(ids) == 0:
                flagged[kind] = flagged[kind[:-1] + "_markers"] = None
                continue
            flagged[kind] = grid.extract_cells(ids)
            centres = pts[cells[ids[:_MAX_MARKERS]]].mean(axis=1) if cells is not None \
                else np.asarray(flagged[kind].cell_centers().points)[:_MAX_MARKERS]
            flagged[kind[:-1] + "_markers"] = pv.PolyData(centres).glyph(geom=ball, scale=False, orient=False)
        self._display = {"mesh": mesh, "grid": grid, "cutter": Cutter(grid), "flagged": flagged}
        with self._quiet():
            self._cut.show(self._params, self._display["cutter"])
        return self._display

    @view_job
    def _view_job(self) -> None:
        t0 = time.perf_counter()
        with self._lock:
            p = dict(self._params)
            disp = self._display_data()
            scene = self._scene
            names = [f"mesh_{c}" for c in COLOR_BY]
            meshes = {n: None for n in names + ["input", "warnings", "errors", "warning_markers", "error_markers"]}
            t1 = time.perf_counter()
            if disp is None:
                meshes["input"] = self._input
                bounds = np.asarray(self._input.bounds, float) if self._input is not None else None
                frame = ("input",)
                active = None
            else:
                cut = disp["cutter"].cut(p["clip_axis"], p["clip_position"], p["clip_mode"], p["clip_invert"])
                if cut.n_cells:
                    cut.set_active_scalars(p["color_by"], preference="cell")
                active = f"mesh_{p['color_by']}"
                meshes[active] = cut
                meshes.update(disp["flagged"])
                bounds = disp["cutter"].bounds
                frame = (tuple(bounds), p["clip_axis"], p["clip_mode"], p["clip_invert"])
            t2 = time.perf_counter()
            self._frame(frame, bounds, p, aim=disp is not None)
            self._show_meshes(meshes, active, partial(self._dress, active, p))
        t3 = time.perf_counter()
        self.last_update.update(cut_s=t2 - t1, render_s=scene.last_render_s, update_s=t3 - t0,
                                n_cells_shown=int(meshes[active].n_cells) if active else 0, done=t3)

    def _dress(self, active, p) -> None:
        """Opacity and colour bar of the mesh actor ``active``."""
        actor = self._scene.actor(active) if active else None
        if actor is not None:
            actor.GetProperty().SetOpacity(float(p["opacity"]))
        title = METRIC_STYLES[p["color_by"]][0] if actor is not None and p["color_by"] in METRIC_STYLES else None
        self._set_colour_bar(title, actor, fmt="%.2g")

    # -- callbacks (any thread) ------------------------------------------------------------------
    def _on_preset_box(self, key: str, change) -> None:
        """Ticked: the preset's value (None); unticked: the value in the entry (the preset's, to start from)."""
        if self._updating:
            return
        self._on_control(key, {"new": None if change["new"] else self._w[key].value})

    def _repr_mimebundle_(self, **kwargs):
        n = self._result.n_cells if self._result is not None else 0
        text = f"MeshWidget(state={self._state!r}, {n} elements, quality={self._params['quality']!r})"
        return mime_bundle(self, text, **kwargs)
