"""MaterialWidget: CT-based elastic moduli per element (calibration, law, binning) with the E
histogram and the mesh coloured by E, and a CalculiX compression test showing von Mises stress."""

from __future__ import annotations

import html
import io
import logging
import math
import re
import textwrap
import time
import warnings
from functools import partial

import numpy as np

from ctkit.errors import CTKitError, CTKitWarning, ParameterError
from ctkit.fe import SolveCancelled, compression_test
from ctkit.material import DENSITY_KINDS, LAWS, Calibration, law as get_law, map_material
from ctkit.pipeline import PARAMS

from ._base.checks import check_choice, check_known, check_number, check_whole
from ._base.controls import close_all, flow
from ._base.cuts import CLIP_KEYS, CutControls, Cutter, CutView, check_clip
from ._base.deps import require_ipywidgets
from ._base.jobs import JobWidget, classed, view_job
from ._base.params import PipelineParams
from ._base.pictures import figure_png, mime_bundle, text_png, tiles_png
from ._base.scene import Scene

__all__ = ["MaterialWidget", "CALIBRATIONS", "METHODS", "SUPPORTS", "COLOR_BY"]

log = logging.getLogger(__name__)

#: HU -> density: ctkit's nominal 1 g/cm^3 per 1000 HU, a line (slope, intercept), or a fit to phantom inserts.
CALIBRATIONS = ("nominal", "linear", "phantom")
#: How an element's modulus is formed (:func:`ctkit.material.map_material`).
METHODS = ("E-integral", "HU-mean", "density-mean")
#: Plates of the compression test (:func:`ctkit.fe.compression_test`).
SUPPORTS = ("frictionless", "fixed")
#: Colourings of the 3-D view; ``"von_mises"`` needs a compression test for the current parameters.
COLOR_BY = ("E", "density", "HU", "von_mises")

#: Colour-bar title, colour map and whether the scale is logarithmic, per colouring.
_SCALARS = {
    "E": ("E (MPa)", "viridis", True),
    "density": ("density (g/cm^3)", "cividis", False),
    "HU": ("HU", "bone", False),
    "von_mises": ("von Mises (MPa)", "inferno", False),
}
_FE_KEYS = ("axis", "strain", "slab_mm", "supports")
_VIEW_KEYS = CLIP_KEYS + ("color_by",)
_DEFAULTS = {"calibration": "nominal", "slope": 0.001, "intercept": 0.0, "density": "qct", "phantom": None,
             "law": "morgan2003_vertebra", "method": "E-integral", "n_bins": None, "axis": "z",
             "strain": PARAMS["fe"]["strain"].default, "slab_mm": 1.0, "supports": "frictionless", "color_by": "E", "clip_axis": "y", "clip_position": 0.5,
             "clip_mode": "crinkle", "clip_invert": False}


def _phantom_rows(value) -> list | None:
    """Validated phantom inserts: rows [x, y, z, radius_mm, density] (mm, g/cm^3), at least two."""
    if value is None:
        return None
    if isinstance(value, str):
        value = [[float(t) for t in re.split(r"[,\s;]+", line.strip()) if t]
                 for line in value.strip().splitlines() if line.strip()] if value.strip() else []
    try:
        rows = [[float(v) for v in row] for row in value]
    except (TypeError, ValueError):
        raise ParameterError("phantom must be rows [x, y, z, radius_mm, density] (mm, g/cm^3), one per insert, "
                             f"got {value!r}") from None
    if len(rows) < 2 or any(len(r) != 5 for r in rows):
        raise ParameterError("phantom needs at least two inserts, each [x, y, z, radius_mm, density] "
                             f"(5 numbers), got {value!r}")
    if not all(math.isfinite(v) for r in rows for v in r) or any(r[3] <= 0 for r in rows):
        raise ParameterError(f"phantom: every number must be finite and every radius_mm > 0, got {value!r}")
    return rows


def _phantom_text(rows) -> str:
    return "\n".join(" ".join(f"{v:g}" for v in r) for r in rows or [])


class MaterialWidget(JobWidget, CutView, PipelineParams):
    """Map CT intensity to an elastic modulus per element and compress the model in CalculiX.

    Wraps :func:`ctkit.material.map_material` (HU -> density calibration,
    density -> modulus law of :data:`ctkit.material.LAWS`, optional binning
    into materials with :func:`ctkit.material.bin_moduli`) and
    :func:`ctkit.fe.compression_test`. The moduli follow the controls at once:
    the E histogram (log axis), the figures of the mapping and the mesh
    coloured by E (or density, HU) in a 3-D cut view. "Run compression test"
    solves the model between two plates in a background thread with a
    progress bar that follows ccx's stages (assembly, factoring, stresses)
    and a Cancel button; the view then shows the von Mises stress with its
    colour bar, and the stiffness is read out.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        Tetrahedra in the CT's world frame (mm), e.g. from :func:`ctkit.mesh.tetrahedralize`.
    ct_image : SimpleITK.Image
        The CT in HU the mesh was made from.
    calibration : {"nominal", "linear", "phantom"}
        :meth:`~ctkit.material.Calibration.nominal`, the line ``slope`` /
        ``intercept`` / ``density``, or a fit to the ``phantom`` inserts
        (:meth:`~ctkit.material.Calibration.from_phantom`, giving ``density``).
    slope, intercept : float
        Linear calibration, g/cm^3 per HU and g/cm^3 at 0 HU.
    density : {"qct", "ash", "apparent"}
        Density definition of the linear or phantom calibration.
    phantom : list of [x, y, z, radius_mm, density], optional
        Calibration inserts: a sphere (mm) in the CT per insert and its
        density (g/cm^3); at least two.
    law : str
        A preset of :data:`ctkit.material.LAWS`.
    method : {"E-integral", "HU-mean", "density-mean"}
    n_bins : int, optional
        Group the moduli into this many materials; None (the "one per
        element" box, as the older 0): each element keeps its own modulus.
    n_samples : int, optional
        Points per element for :func:`~ctkit.material.map_material` (default its own).
    axis : {"x", "y", "z"}
        Compression axis.
    strain : float
        Prescribed shortening as a fraction of the model's length along ``axis``, in (0, 0.5].
    slab_mm : float
        Thickness of the node slabs the plates hold.
    supports : {"frictionless", "fixed"}
    color_by : {"E", "density", "HU", "von_mises"}
        Colouring of the 3-D view (von Mises once a test for the current parameters ran).
    clip_axis, clip_position, clip_mode, clip_invert
        The cut plane, as in :class:`widgets.mesh.MeshWidget`.
    e_range : (float, float)
        Range of the E colour scale in MPa (log scale), the same for every law so that views compare.
    threads, timeout
        Passed to :func:`ctkit.fe.compression_test`.
    view_size : (int, int)
        Size of the 3-D view in pixels.

    Attributes
    ----------
    widget : ipywidgets.VBox
        The 3-D view with its colouring and cut controls, the material and
        test controls beside it, the E histogram and the read-out below.
    last_update : dict
        Timings (s) of the latest update: ``map_s`` (0 when reused), ``render_s``, ``update_s``.

    Notes
    -----
    The widget does not display itself: put it last in a cell. Mapping and
    3-D updates run on the kernel's main thread (see :mod:`widgets._base.scene`),
    the latest state only; while the solver runs they wait for it. Warnings
    of the mapping (moduli clamped to the law's floor) and errors of ctkit
    (elements outside the CT, ccx missing or failing) are shown in the
    widget, not raised from a control; :meth:`run` with ``blocking=True``
    raises the errors too.

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> from ctkit.convert import array_to_image
    >>> from widgets.material import MaterialWidget
    >>> ct = array_to_image(np.full((12, 12, 12), 1000, np.int16), spacing=(1.0, 1.0, 1.0))
    >>> block = pv.ImageData(dimensions=(4, 4, 4), spacing=(3, 3, 3), origin=(1, 1, 1)).to_tetrahedra()
    >>> w = MaterialWidget(block, ct, law="morgan2003_vertebra")
    >>> round(float(w.result.cell_data["HU"].mean()))
    1000
    >>> w.set_params(n_bins=2)
    >>> w.get_params()["material__n_bins"]
    2
    >>> w.close()
    """

    def __init__(self, mesh, ct_image, *, calibration: str = "nominal", slope: float = 0.001,
                 intercept: float = 0.0, density: str = "qct", phantom=None, law: str = "morgan2003_vertebra",
                 method: str = "E-integral", n_bins: int | None = None, n_samples: int | None = None, axis: str = "z",
                 strain: float = PARAMS["fe"]["strain"].default, slab_mm: float = PARAMS["fe"]["band_mm"].default,
                 supports: str = PARAMS["fe"]["supports"].default,
                 color_by: str = "E", clip_axis: str = "y", clip_position: float = 0.5, clip_mode: str = "crinkle",
                 clip_invert: bool = False, e_range=(10.0, 30000.0), threads: int | None = None,
                 timeout: float | None = 600.0, view_size=(480, 400)):
        ipw = require_ipywidgets()
        import pyvista as pv
        import SimpleITK as sitk

        self._init_job()
        if not isinstance(mesh, pv.UnstructuredGrid) or mesh.n_cells == 0:
            raise ParameterError(f"mesh must be a non-empty pyvista.UnstructuredGrid of tetrahedra, "
                                 f"got {type(mesh).__name__}")
        if not isinstance(ct_image, sitk.Image):
            raise ParameterError(f"ct_image must be the CT as a SimpleITK.Image (HU), got {type(ct_image).__name__}")
        lo_e, hi_e = (check_number(v, "e_range", lo=0.0, lo_open=True, unit=" MPa") for v in e_range)
        if not hi_e > lo_e:
            raise ParameterError(f"e_range must be (low, high) MPa with low < high, got {e_range!r}")
        if n_samples is not None:
            n_samples = check_whole(n_samples, "n_samples", 1, 512)
        self.mesh = mesh
        self.ct = ct_image
        self.n_samples = n_samples
        self.threads = threads
        self.timeout = timeout
        self._params = dict(_DEFAULTS)
        self._materials: dict = {}  # material key -> (mapped mesh, calibration, warning text); a few kept
        self._phantom_fits: dict = {}
        self._shown_key = None
        self._fe = None
        self._fe_key = None
        self._fe_params: dict = {}
        self._fe_cutter = None
        self._cutters: dict = {}
        self._warning = ""
        self._init_cancel("compression test")
        self.last_update: dict = {}
        self.last_run: dict = {}

        st = {"description_width": "128px"}  # "slope (g/cm³/HU)" whole
        wide = ipw.Layout(width="318px")
        self._w = {
            "calibration": ipw.ToggleButtons(options=CALIBRATIONS, value="nominal", description="calibration",
                                             style=st),
            "slope": ipw.BoundedFloatText(value=0.001, min=1e-9, max=1.0, step=1e-4, description="slope (g/cm³/HU)",
                                          style=st, layout=wide),
            "intercept": ipw.FloatText(value=0.0, step=0.01, description="intercept (g/cm³)", style=st, layout=wide),
            "density": ipw.Dropdown(options=DENSITY_KINDS, value="qct", description="density", style=st,
                                    layout=wide),
            "phantom": ipw.Textarea(value="", placeholder="one insert per line: x y z radius_mm density",
                                    description="inserts", style=st, layout=ipw.Layout(width="300px", height="64px"),
                                    continuous_update=False),
            "law": ipw.Dropdown(options=list(LAWS), value="morgan2003_vertebra", description="law", style=st,
                                layout=wide),
            "method": ipw.Dropdown(options=METHODS, value="E-integral", description="element E", style=st,
                                   layout=wide),
            "n_bins": ipw.BoundedIntText(value=10, min=1, max=10000, description="materials", style=st,
                                         layout=ipw.Layout(width="200px")),
            "axis": ipw.ToggleButtons(options=("x", "y", "z"), value="z", description="load axis", style=st),
            "strain": ipw.BoundedFloatText(value=0.001, min=1e-6, max=0.5, step=0.001, description="strain",
                                           style=st, layout=wide),
            "slab_mm": ipw.BoundedFloatText(value=1.0, min=1e-3, max=1e4, step=0.1, description="plate slab (mm)",
                                            style=st, layout=wide),
            "supports": ipw.ToggleButtons(options=SUPPORTS, value="frictionless", description="plates", style=st),
            "color_by": ipw.Dropdown(options=COLOR_BY, value="E", description="colour", style=st, layout=wide),
        }
        self._w["calibration"].style.button_width = "84px"  # "phantom" whole
        self._w["axis"].style.button_width = "40px"
        self._w["supports"].style.button_width = "104px"  # "frictionless" whole
        self._cut = CutControls(prefix="material", style=st)
        self._w.update(self._cut.controls)
        self._wire_controls("material")
        # ticked: no binning (n_bins None), the count greyed and kept; unticked: the count in the entry
        self._w_per_element = classed(ipw.Checkbox(value=True, description="one per element", indent=False,
                                                   tooltip="each element keeps its own modulus; untick to group "
                                                   "the moduli into the number of materials given",
                                                   layout=ipw.Layout(width="140px")), "ctkit-material-per-element")
        self._w_per_element.observe(lambda ch: self._on_control("n_bins", {"new": None if ch["new"] else
                                                                           self._w["n_bins"].value}), names="value")
        self._job_controls(ipw, "material", run="Run compression test", run_width="200px", progress_width="180px")
        self._w_cancel = classed(ipw.Button(description="Cancel", icon="stop", disabled=True,
                                            layout=ipw.Layout(width="90px")), "ctkit-material-cancel")
        self._w_cancel.on_click(lambda _: self.cancel())
        self._w_readout = classed(ipw.HTML(), "ctkit-material-readout")
        self._w_stiffness = classed(ipw.HTML(), "ctkit-material-stiffness")
        self._w_hist = classed(ipw.Image(format="png"), "ctkit-material-histogram")

        styles = {}
        for name, (_, cmap, logs) in _SCALARS.items():
            styles[name] = {"scalars": name, "cmap": cmap, "show_scalar_bar": False, "log_scale": logs,
                            "clim": (lo_e, hi_e) if name == "E" else (0.0, 1.0)}
        styles["density"]["clim"] = (0.0, 2.5)
        styles["HU"]["clim"] = (-200.0, 2000.0)
        self._scene = Scene(window_size=view_size, styles=styles, css_class="ctkit-3d-view")
        self._scene.on_error = self._show_error

        mat_box = ipw.VBox([self._w["calibration"], self._w["slope"], self._w["intercept"], self._w["density"],
                            self._w["phantom"], self._w["law"], self._w["method"],
                            flow([self._w["n_bins"], self._w_per_element])])
        fe_box = ipw.VBox([self._w["axis"], self._w["strain"], self._w["slab_mm"], self._w["supports"],
                           flow([self._w_run, self._w_cancel, self._w_progress]), self._w_stiffness])
        view_box = ipw.VBox([self._w["color_by"], self._cut.box])
        side = ipw.VBox([mat_box, fe_box, self._w_status, self._w_error])
        self.widget = ipw.VBox([flow([ipw.VBox([self._scene.widget, view_box]), side], grow_min="320px"),
                                flow([self._w_hist, self._w_readout], grow_min="320px")])
        self.widget.add_class("ctkit-material")

        self.set_params(calibration=calibration, slope=slope, intercept=intercept, density=density, phantom=phantom,
                        law=law, method=method, n_bins=n_bins, axis=axis, strain=strain, slab_mm=slab_mm,
                        supports=supports, color_by=color_by, clip_axis=clip_axis, clip_position=clip_position,
                        clip_mode=clip_mode, clip_invert=clip_invert)
        self._show_status()
        self._request_view()

    # -- parameters ---------------------------------------------------------------------------
    def get_params(self) -> dict:
        """The material and test parameters in the pipeline's names (``Pipeline.set_params`` takes them).

        Keys: ``material__slope``, ``material__intercept`` and
        ``material__density`` (the calibration in use: the nominal line, the
        linear one or the phantom's fit), ``material__law``,
        ``material__method``, ``material__n_bins`` (None: one modulus per
        element) and ``material__gap`` (0: the widget bins by count only),
        and the test's ``fe__axis``, ``fe__strain``, ``fe__band_mm`` (the widget's ``slab_mm``),
        ``fe__supports``, ``fe__contact`` (``"endplate"``), ``fe__threads``
        and ``fe__timeout`` (s; left out when None). :meth:`to_toml` writes
        them as a file ``ctkit run`` accepts.
        """
        p = self._all_params()
        cal = self._calibration(p)
        out = {"material__law": p["law"], "material__method": p["method"], "material__slope": float(cal.slope),
               "material__intercept": float(cal.intercept), "material__density": cal.density,
               "material__n_bins": p["n_bins"], "material__gap": 0.0,
               "fe__axis": p["axis"], "fe__strain": float(p["strain"]), "fe__band_mm": float(p["slab_mm"]),
               "fe__supports": p["supports"], "fe__contact": "endplate", "fe__threads": self.threads}
        if self.timeout is not None:
            out["fe__timeout"] = float(self.timeout)
        return self._params_dict(out)

    def get_view(self) -> dict:
        """How the calibration is given (``calibration``: nominal, linear, phantom; ``phantom`` inserts) and
        the view (``color_by``, ``clip_axis``, ``clip_position``, ``clip_mode``, ``clip_invert``)."""
        p = self._all_params()
        return {k: p[k] for k in ("calibration", "phantom") + _VIEW_KEYS}

    def _all_params(self) -> dict:
        """Every parameter under the widget's own names (what observers get as ``old``/``new``)."""
        with self._lock:
            p = dict(self._params)
        p["phantom"] = None if p["phantom"] is None else [list(r) for r in p["phantom"]]
        return p

    _PIPELINE_NAMES = {"material__law": ("law", None), "material__method": ("method", None),
                       "material__slope": ("slope", None), "material__intercept": ("intercept", None),
                       "material__density": ("density", None), "material__n_bins": ("n_bins", None),
                       "fe__axis": ("axis", None), "fe__strain": ("strain", None), "fe__band_mm": ("slab_mm", None),
                       "fe__supports": ("supports", None)}
    _FIXED = {"fe__contact": "endplate", "fe__enabled": True}

    def _own_names(self, params: dict) -> dict:
        params = dict(params)
        gap = params.pop("material__gap", 0.0)
        n_bins = params.get("material__n_bins", params.get("n_bins", self._params["n_bins"]))
        if gap not in (0, 0.0, None) and not n_bins:
            raise ParameterError(f"MaterialWidget groups the moduli by count (material__n_bins), not by gap; "
                                 f"material__gap must be 0, got {gap!r}")
        for key, attr in (("fe__threads", "threads"), ("fe__timeout", "timeout")):
            if key in params:
                v = params.pop(key)
                if v is not None:
                    v = check_whole(v, key, 1, 4096) if attr == "threads" else check_number(v, key, lo=0.0,
                                                                                              lo_open=True)
                params[f"_{attr}"] = v
        out = PipelineParams._own_names(self, params)
        if any(k in params for k in ("material__slope", "material__intercept", "material__density")):
            out.setdefault("calibration", "linear")
        return out

    def set_params(self, **params) -> None:
        """Set any of the parameters :meth:`get_params` and :meth:`get_view` return; the moduli and views follow.

        The widget's own names (``law``, ``slope``, ``n_bins``, ``slab_mm``...)
        work too; giving the calibration's ``material__slope``,
        ``material__intercept`` or ``material__density`` makes it linear.

        Everything is checked before anything changes; called on the main
        thread (a cell), the moduli are mapped and the view updated before
        this returns.

        Raises
        ------
        ctkit.errors.ParameterError
            An unknown parameter or a bad value (the message names it), or
            ``calibration="phantom"`` without ``phantom`` inserts.
        """
        params = self._own_names(params)
        run_options = {k[1:]: params.pop(k) for k in ("_threads", "_timeout") if k in params}
        check_known(params, _DEFAULTS, "MaterialWidget")
        new = {k: self._check(k, v) for k, v in params.items()}
        with self._lock:
            merged = {**self._params, **new}
            if merged["calibration"] == "phantom" and merged["phantom"] is None:
                raise ParameterError("calibration 'phantom' needs phantom: rows [x, y, z, radius_mm, density] "
                                     "of the calibration inserts (at least two)")
            for k, v in run_options.items():
                setattr(self, k, v)
            old = self._all_params()
            self._params = merged
            with self._quiet():
                self._sync()
            now = self._all_params()
        changed = {k for k in new if now[k] != old[k]}
        if not changed:
            return
        self._request_view()
        self._show_status()
        self._notify("params", old, now)

    @staticmethod
    def _check(key, value):
        if key in CLIP_KEYS:
            return check_clip(key, value)
        if key == "calibration":
            return check_choice(value, key, CALIBRATIONS)
        if key == "slope":
            return check_number(value, key, lo=0.0, lo_open=True, unit=" g/cm^3 per HU")
        if key == "intercept":
            return check_number(value, key, unit=" g/cm^3")
        if key == "density":
            return check_choice(value, key, DENSITY_KINDS)
        if key == "phantom":
            rows = _phantom_rows(value)
            return None if rows is None else tuple(tuple(r) for r in rows)
        if key == "law":
            return check_choice(value, key, tuple(LAWS))
        if key == "method":
            return check_choice(value, key, METHODS)
        if key == "n_bins":  # None or the older 0: one modulus per element
            return None if value is None else check_whole(value, key, 0, 10000) or None
        if key == "axis":
            return check_choice(value, key, ("x", "y", "z"))
        if key == "strain":
            return check_number(value, key, lo=0.0, lo_open=True, hi=0.5)
        if key == "slab_mm":
            return check_number(value, key, lo=0.0, lo_open=True, unit=" mm")
        if key == "supports":
            return check_choice(value, key, SUPPORTS)
        if key == "color_by":
            return check_choice(value, key, COLOR_BY)
        raise KeyError(key)

    def observe(self, handler) -> None:
        """Call ``handler(change)`` on changes: ``change["name"]`` is ``"params"`` (old and new parameter
        dicts), ``"state"`` of the compression test (``"idle"``, ``"running"``, ``"done"``, ``"cancelled"``,
        ``"failed"``)
        or ``"fe_result"`` (new: the stiffness in N/mm); ``change["owner"]`` is the widget.

        Handlers may run on a widget callback thread or the solver thread.
        """
        self._observers.append(handler)

    # -- results ------------------------------------------------------------------------------
    @property
    def calibration(self) -> Calibration:
        """The HU -> density :class:`~ctkit.material.Calibration` of the current parameters."""
        return self._calibration(self._params)

    @property
    def result(self):
        """The mesh with materials (:func:`ctkit.material.map_material`'s output) for the current parameters.

        ``cell_data`` ``HU``, ``density`` (g/cm^3), ``E`` (MPa), ``nu``, and with
        ``n_bins`` also ``E_element`` and ``material``.
        """
        with self._lock:
            return self._material(self._params)[0]

    @property
    def state(self) -> str:
        """State of the compression test: ``"idle"``, ``"running"``, ``"done"``, ``"cancelled"`` or ``"failed"``."""
        return self._state

    @property
    def fe_stale(self) -> bool:
        """True when there is no compression test for the current material and test parameters."""
        return self._fe is None or self._fe_key != self._key_fe(self._params)

    @property
    def fe_result(self):
        """:class:`ctkit.fe.FEResult` of the compression test for the current parameters.

        Waits for a running test; runs one (blocking) when there is none for
        the current parameters, unless the last test was cancelled: then it
        does not solve behind the user's back.

        Raises
        ------
        ctkit.fe.SolveCancelled
            The last test was cancelled and there is none for the current
            parameters (the one shown, if any, is kept): press Run or call
            :meth:`run` to solve again.
        """
        self.wait()
        if self.fe_stale and self._state == "cancelled":
            raise SolveCancelled("the compression test was cancelled, so there is none for the current parameters "
                                 "(the one shown, if any, is for earlier ones): press Run or call run() to solve again")
        if self.fe_stale:
            self.run(blocking=True)
            if self.fe_stale:
                raise SolveCancelled(self._error or "the compression test was cancelled; run it again")
        return self._fe

    def run(self, *, blocking: bool = False) -> None:
        """Run the compression test on :attr:`result` (CalculiX' ccx).

        Parameters
        ----------
        blocking : bool
            Solve in the calling thread and return when done (ctkit errors
            are raised after being shown); default a background thread (see
            :meth:`wait`).
        """
        with self._lock:
            if self._state == "running":
                return
            p = dict(self._params)
            key = self._key_fe(p)
            self._cancel.clear()
            self.progress_log = []
            self._begin_run(0.0)
        self._launch(partial(self._solve, p, key, raise_errors=blocking), blocking=blocking, name="ctkit-fe")

    def cancel(self) -> None:
        """Stop a running compression test (ccx is stopped within half a second; the last result stays)."""
        super().cancel()

    def _show_run_controls(self, running: bool) -> None:
        self._w_run.disabled = running
        self._w_cancel.disabled = not running

    def preview_png(self) -> bytes:
        """PNG of the 3-D view as last rendered."""
        return self._scene.png()

    def histogram_png(self) -> bytes:
        """PNG of the E histogram as last drawn."""
        return self._w_hist.value

    def png(self) -> bytes:
        """One static picture: the 3-D view and the E histogram, with the read-outs below."""
        from PIL import Image

        top = [self.preview_png()] + ([self._w_hist.value] if self._w_hist.value else [])
        width = sum(Image.open(io.BytesIO(b)).width for b in top)
        text = "\n".join(s for s in (self._readout_text(html_out=False), self._fe_text(html_out=False)) if s)
        text = "\n".join(textwrap.fill(line, max(40, int(width / 7.0)), subsequent_indent="    ")
                         for line in text.splitlines())
        return tiles_png([top, [text_png(text, width)]])

    def close(self) -> None:
        """Free the 3-D plotter and close the ipywidgets (a running test finishes unseen)."""
        self._cancel.set()
        self.wait(5.0)
        self._closed = True
        self._scene.close()
        close_all(self.widget)

    # -- internals: materials -------------------------------------------------------------------
    @staticmethod
    def _key_material(p: dict) -> tuple:
        c = p["calibration"]
        cal = ("nominal",) if c == "nominal" else ("linear", p["slope"], p["intercept"], p["density"]) \
            if c == "linear" else ("phantom", p["phantom"], p["density"])
        return cal + (p["law"], p["method"], p["n_bins"])

    def _key_fe(self, p: dict) -> tuple:
        return self._key_material(p) + tuple(p[k] for k in _FE_KEYS)

    def fe_changed(self) -> list[str]:
        """The parameters changed since the compression test shown was run (empty when it is current).

        The names of :meth:`get_params` whose change alters the materials or
        the test (the view's ``color_by`` and cut do not count); all of them
        when there is no test yet.
        """
        if self._fe is None:
            return [k for k in _DEFAULTS if k not in _VIEW_KEYS]
        if not self.fe_stale:
            return []
        old, new = self._fe_params, self._params
        c = new["calibration"]
        cal = ["calibration"] + (["slope", "intercept", "density"] if c == "linear" else
                                 ["phantom", "density"] if c == "phantom" else [])
        return [k for k in cal + ["law", "method", "n_bins", *_FE_KEYS] if old.get(k) != new.get(k)]

    def _calibration(self, p: dict) -> Calibration:
        c = p["calibration"]
        if c == "nominal":
            return Calibration.nominal()
        if c == "linear":
            return Calibration.linear(p["slope"], p["intercept"], p["density"])
        key = (p["phantom"], p["density"])
        cal = self._phantom_fits.get(key)
        if cal is None:
            rows = p["phantom"]
            cal = Calibration.from_phantom(self.ct, [((r[0], r[1], r[2]), r[3]) for r in rows],
                                           [r[4] for r in rows], density=p["density"])
            self._phantom_fits[key] = cal
        return cal

    def _material(self, p: dict):
        """(mapped mesh, calibration, warning text) for ``p``; the last few are kept."""
        key = self._key_material(p)
        hit = self._materials.get(key)
        if hit is not None:
            self.last_update["map_s"] = 0.0
            return hit
        t0 = time.perf_counter()
        cal = self._calibration(p)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CTKitWarning)
            mapped = map_material(self.mesh, self.ct, calibration=cal, law=p["law"], method=p["method"],
                                  n_samples=self.n_samples, n_bins=p["n_bins"] or None)
        text = "; ".join(str(w.message) for w in caught if issubclass(w.category, CTKitWarning))
        for w in caught:  # anything else goes on as it came
            if not issubclass(w.category, CTKitWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if len(self._materials) >= 4:
            self._materials.pop(next(iter(self._materials)))
        hit = self._materials[key] = (mapped, cal, text)
        self.last_update["map_s"] = time.perf_counter() - t0
        return hit

    def _histogram(self, mapped) -> bytes:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

        E = np.asarray(mapped.cell_data["E_element" if "E_element" in mapped.cell_data else "E"], float)
        E = E[np.isfinite(E) & (E > 0)]
        fig = Figure(figsize=(4.6, 2.6), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        if E.size:
            lo, hi = float(E.min()), float(E.max())
            if hi <= lo:
                lo, hi = lo / 1.5, hi * 1.5
            counts, edges = np.histogram(E, bins=np.logspace(math.log10(lo), math.log10(hi), 51))
            ax.stairs(counts, edges, fill=True, color="0.4")
            ax.set_xscale("log")
            ax.xaxis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_locator(NullLocator())
            if "material_E" in mapped.field_data:
                values = np.asarray(mapped.field_data["material_E"], float)
                if len(values) <= 60:
                    for v in values:
                        ax.axvline(v, color="tab:orange", lw=0.8, alpha=0.8)
            ax.axvline(float(np.median(E)), color="tab:red", lw=1.2)
            ax.set_title(f"each element's own E: median {np.median(E):.4g} MPa (red)"
                         + (", the materials in orange" if "material_E" in mapped.field_data else ""), fontsize=8)
        ax.set_xlabel("E (MPa)", fontsize=8)
        ax.set_ylabel("elements", fontsize=8)
        ax.tick_params(labelsize=7)
        fig.subplots_adjust(left=0.14, right=0.97, bottom=0.18, top=0.88)
        return figure_png(fig)

    def _readout_text(self, *, html_out: bool) -> str:
        hit = self._materials.get(self._shown_key) if self._shown_key is not None else None
        if hit is None:
            return ""
        mapped, cal, warn = hit
        binned = "E_element" in mapped.cell_data
        own = np.asarray(mapped.cell_data["E_element" if binned else "E"], float)
        law = get_law(self._params["law"])
        lines = [f"calibration: rho_{cal.density} = {cal.slope:.5g} * HU + {cal.intercept:.4g} g/cm^3 ({cal.source}"
                 + (f", r^2 {cal.r2:.4f}" if cal.r2 is not None else "") + ")",
                 f"law: {law.describe()}",
                 f"{mapped.n_cells:,} elements, each element's own E: {own.min():.4g} / {np.median(own):.4g} / "
                 f"{own.max():.4g} MPa (min / median / max; the histogram)"]
        if binned:
            E = np.asarray(mapped.cell_data["E"], float)  # the modulus of the material each element is put in
            lines.append(f"{len(mapped.field_data['material_E'])} materials for the solver input: E of each "
                         f"element's material {E.min():.4g} / {np.median(E):.4g} / {E.max():.4g} MPa "
                         f"(min / median / max)")
        if warn:
            lines.append("warning: " + warn)
        if html_out:
            return "<pre style='margin:0;font-size:11px;white-space:pre-wrap'>" + html.escape("\n".join(lines)) \
                + "</pre>"
        return "\n".join(lines)

    def _fe_text(self, *, html_out: bool) -> str:
        res = self._fe
        if res is None:
            return ""
        vm = np.asarray(res.mesh.point_data["von_mises"], float)
        text = (f"stiffness {res.stiffness_N_per_mm:,.4g} N/mm: {res.reaction_force_N:.4g} N at "
                f"{res.displacement_mm:.4g} mm along {res.axis} ({res.settings.get('supports', '')} plates, "
                f"{res.n_fixed} fixed / {res.n_loaded} loaded nodes); von Mises median {np.nanmedian(vm):.3g}, "
                f"95% {np.nanpercentile(vm, 95):.3g}, max {np.nanmax(vm):.3g} MPa")
        if self.fe_stale:
            text += " [for earlier parameters: run again]"
        if html_out:
            return f"<b>{html.escape(text)}</b>"
        return text

    # -- internals: state and views ------------------------------------------------------------
    def _sync(self) -> None:
        p = self._params
        for key, w in self._w.items():
            if key in CLIP_KEYS:
                continue
            v = p[key]
            if key == "n_bins":  # None: the box ticked, the count kept and greyed
                self._w_per_element.value = v is None
                w.disabled = v is None
                if v is not None:
                    w.value = v
                continue
            w.value = _phantom_text(v) if key == "phantom" else v
        c = p["calibration"]
        self._w["slope"].disabled = self._w["intercept"].disabled = c != "linear"
        self._w["density"].disabled = c == "nominal"
        self._w["phantom"].disabled = c != "phantom"
        self._cut.show(p, self._cutters.get("material"))

    def _show_status(self) -> None:
        if self._state == "running":
            return
        s = {"idle": "no compression test yet", "done": "compression test done", "failed": "compression test failed",
             "cancelled": "compression test cancelled" + ("; the last result is kept" if self._fe is not None else "")}
        text = s[self._state]
        if self._fe is not None and self.fe_stale:
            changed = ", ".join(self.fe_changed()) or "the parameters"
            text += f": {changed} changed since; run it again"
        self._w_status.value = text
        self._w_stiffness.value = self._fe_text(html_out=True)

    def _solve(self, p: dict, key: tuple, *, raise_errors: bool = False) -> None:
        try:
            with self._lock:
                mapped = self._material(p)[0]
            a = "xyz".index(p["axis"])
            length = float(np.ptp(np.asarray(mapped.points)[:, a]))
            res = compression_test(mapped, axis=p["axis"], displacement_mm=p["strain"] * length,
                                   slab_mm=p["slab_mm"], supports=p["supports"], threads=self.threads,
                                   timeout=self.timeout, progress=self._progress)
        except SolveCancelled:
            self._end_run("cancelled", "warning")
            return
        except Exception as exc:  # noqa: BLE001 - shown; raised to a blocking caller, logged on the thread
            self._end_run("failed", "danger", error=exc)
            if raise_errors:
                raise
            if not isinstance(exc, CTKitError):
                log.exception("the compression test failed")
            return
        self.last_run = {"seconds": time.perf_counter() - self._run_t0, "ccx_seconds": res.run.seconds,
                         "n_elements": int(mapped.n_cells)}
        with self._lock:
            self._fe, self._fe_key, self._fe_params = res, key, dict(p)
            self._fe_cutter = None
            old = self._all_params()
            self._params["color_by"] = "von_mises"
            with self._quiet():
                self._sync()
            self._end_run("done", "success")
        self._notify("fe_result", None, float(res.stiffness_N_per_mm))
        if old["color_by"] != "von_mises":
            self._notify("params", old, self._all_params())
        self._request_view()

    def _cutter(self, name: str, grid) -> Cutter:
        c = self._cutters.get(name)
        if c is None or c.grid is not grid:
            c = self._cutters[name] = Cutter(grid)
        return c

    @view_job
    def _view_job(self) -> None:
        t0 = time.perf_counter()
        with self._lock:
            p = dict(self._params)
            key = self._key_material(p)
            try:
                mapped, _, warn = self._material(p)
            except CTKitError as exc:
                self._show_error(exc)
                return
            self._clear_error()
            if key != self._shown_key:
                self._w_hist.value = self._histogram(mapped)
                self._shown_key = key
            self._w_readout.value = self._readout_text(html_out=True)
            self._show_status()
            colour = p["color_by"]
            note = ""
            if colour == "von_mises" and self.fe_stale:
                note = "von Mises needs a compression test for these parameters: showing E"
                colour = "E"
            if colour == "von_mises":
                grid = self._fe.mesh
                cutter = self._cutter("fe", grid)
            else:
                grid = mapped
                cutter = self._cutter("material", grid)
            with self._quiet():
                self._cut.show(p, cutter)
            cut = cutter.cut(p["clip_axis"], p["clip_position"], p["clip_mode"], p["clip_invert"])
            if cut.n_cells:
                cut.set_active_scalars(colour, preference="point" if colour == "von_mises" else "cell")
            scene = self._scene
            self._frame((tuple(cutter.bounds), p["clip_axis"], p["clip_mode"], p["clip_invert"]), cutter.bounds, p)
            if colour == "von_mises":
                vm = np.asarray(grid.point_data["von_mises"], float)
                vm = vm[np.isfinite(vm)]
                clim = tuple(float(v) for v in np.percentile(vm, [2, 98])) if vm.size else (0.0, 1.0)
                if not clim[1] > clim[0]:
                    clim = (clim[0], clim[0] + 1e-6)
                scene.styles["von_mises"]["clim"] = clim
                actor = scene.actor("von_mises")
                if actor is not None:
                    actor.mapper.scalar_range = clim
            self._show_meshes({name: (cut if name == colour else None) for name in _SCALARS}, colour,
                              partial(self._colour_bar, colour))
            self._w_status.value += f"; {note}" if note else ""
            if warn:
                self._w_status.value += f"; <span style='color:#a60'>{html.escape(warn)}</span>"
        t1 = time.perf_counter()
        self.last_update.update(render_s=scene.last_render_s, update_s=t1 - t0, shown=colour, done=t1)

    def _colour_bar(self, colour: str) -> None:
        self._set_colour_bar(_SCALARS[colour][0], self._scene.actor(colour), fmt="%.3g")

    # -- callbacks (any thread) ------------------------------------------------------------------
    def _control_value(self, key: str, value):
        if key == "phantom":
            return value if value.strip() else None
        return value

    def _repr_mimebundle_(self, **kwargs):
        p = self._params
        stiff = f", stiffness {self._fe.stiffness_N_per_mm:.4g} N/mm" if self._fe is not None else ""
        return mime_bundle(self, f"MaterialWidget(law={p['law']!r}, calibration={p['calibration']!r}{stiff})",
                           **kwargs)
