"""GrowWidget: the widget, its labels, seeds, parameters and runs (its views in :mod:`.views`)."""

from __future__ import annotations

import html
import logging
import math
import textwrap
import time
import warnings
from functools import partial

import numpy as np
import SimpleITK as sitk

from ctkit.convert import geometry, image_to_array, index_to_world, world_to_index
from ctkit.errors import Cancelled, CTKitError, ParameterError
from ctkit.pipeline import PARAMS, validate_params
from ctkit.render import PLANES, plane_to_index
from ctkit.segment import Sphere, grow_from_seeds

from .._base.canvas import SliceCanvas, SliceParams, step_slice  # noqa: F401 - SliceCanvas was imported from here
from .._base.slices import SliceViewer
from .._base.checks import check_known, check_positive
from .._base.controls import close_all, flow, widen_to
from .._base.deps import require_ipywidgets
from .._base.hu import HURange
from .._base.jobs import JobWidget, classed
from .._base.params import PipelineParams
from .._base.pictures import mime_bundle, text_png, tiles_png
from .._base.scene import Scene
from .views import BACKGROUND, GrowViews, label_colour

__all__ = ["GrowWidget", "GROW_PARAMS", "BACKGROUND", "label_colour"]

log = logging.getLogger(__name__)

#: The parameters of :func:`ctkit.segment.grow_from_seeds` the widget sets: the pipeline's names
#: (stage ``segment``), defaults and limits (:data:`ctkit.pipeline.PARAMS`).
GROW_PARAMS = ("lower_hu", "fill_hu", "joint_weight", "reach_mm")
_PIPELINE_KEYS = ("segment__method", "segment__seeds") + tuple(f"segment__{n}" for n in GROW_PARAMS)
_VIEW_KEYS = ("plane", "index", "window", "opacity", "label", "radius_mm")
_UNDO_DEPTH = 100


def _as_sphere(value, where: str) -> Sphere:
    """A Sphere from a Sphere or ``[x, y, z, radius(, label)]`` mm (the pipeline's form), checked as it checks."""
    if isinstance(value, Sphere):
        return value
    checked = validate_params({"segment": {"seeds": [value]}})["segment"]["seeds"][0]
    label = int(checked[4]) if len(checked) > 4 else 1
    try:
        return Sphere(tuple(checked[:3]), checked[3], label)
    except CTKitError as exc:
        raise ParameterError(f"{where}: {exc}") from None


def _names(labels, seeds) -> dict[int, str]:
    """Label -> name: ``labels`` (a dict), plus the labels of ``seeds`` it does not name; at least label 1."""
    out: dict[int, str] = {}
    if labels is not None:
        if not hasattr(labels, "items"):
            raise ParameterError(f"labels must be a dict of label (1-255) -> name, e.g. {{3: 'L3'}}, got {labels!r}")
        for k, name in labels.items():
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= int(k) <= 255:
                raise ParameterError(f"labels: {k!r} is not a label 1-255 (0 is the background)")
            if not isinstance(name, str) or not name.strip():
                raise ParameterError(f"labels: the name of label {k} must be a non-empty string, got {name!r}")
            out[int(k)] = name.strip()
    for s in seeds:
        if s.label != BACKGROUND and s.label not in out:
            out[s.label] = f"label {s.label}"
    if not out:
        out[1] = "label 1"
    return dict(sorted(out.items()))


class GrowWidget(GrowViews, PipelineParams, SliceParams, JobWidget):
    """Seeds by click, one label per structure, grown to whole bones by :func:`ctkit.segment.grow_from_seeds`.

    A click on the slice places a seed ball of the selected label there
    (choose the structure in the ``label`` list first, or ``background`` to
    keep a bone out); the right button removes the seed under the mouse,
    ``undo`` takes the last change of the seeds back. "Run" grows every
    seeded bone in a background thread with a progress bar ("Cancel" stops
    it at its next progress report and keeps the previous labels); the
    labels are then drawn over the slices in their colours and shown in 3-D.
    The two HU thresholds are one range control (:class:`~widgets._base.hu.HURange`:
    a slider, typed values and a fine mode): from ``fill_hu`` (the interior
    that fills in) to ``lower_hu`` (bone), which the slider never lets cross.
    Its parameters are those of the pipeline's ``segment.method = "grow"``:
    :meth:`get_params` returns them under the pipeline's names, so
    ``Pipeline(ct).set_params(**w.get_params())`` grows the same labels.

    Parameters
    ----------
    volume : SimpleITK.Image
        CT in Hounsfield units.
    seeds : list of Sphere or [x, y, z, radius(, label)], optional
        Seed balls in world mm (``label=0``: background).
    labels : dict of int to str, optional
        Names of the labels offered for clicks, e.g. ``{3: "L3"}``; labels of
        ``seeds`` without a name are called ``"label k"``. Default label 1.
    label : int, optional
        The label the next click seeds (default the first named one).
    radius_mm : float, optional
        Radius of the seed a click places, mm (default that of the last seed
        given, else 4.5 mm).
    lower_hu, fill_hu, joint_weight, reach_mm : float, optional
        :func:`~ctkit.segment.grow_from_seeds`' parameters (HU, HU, -, mm);
        default the pipeline's (``segment.lower_hu`` ...).
    plane, index, window, opacity
        The slice view: plane, slice (default through the first seed, else
        the middle one), grey window (preset name or (level, width) HU),
        label opacity 0..1.
    canvas_px : int
        Size of the slice figure in pixels.
    view_size : (int, int)
        Size of the 3-D view in pixels.

    Attributes
    ----------
    widget : ipywidgets.VBox
        The slice and 3-D views, the label and seed controls, the parameters, Run and Cancel.
    report : ctkit.segment.GrowReport or None
        The report of the last finished run.
    warnings : list of str
        Warnings of the last run (a seed in soft tissue, a label reaching the edge).
    progress_log : list of (float, str)
        ``(fraction, message)`` of every progress report of the last run.
    last_run : dict
        ``seconds`` and ``volumes_mm3`` of the last finished run.

    Notes
    -----
    The widget does not display itself: put it last in a cell. The view
    settings (``plane``, ``index``, ``window``, ``opacity``) and the click
    tool (``label``, ``radius_mm``) are not pipeline parameters:
    :meth:`get_view` returns them and :meth:`set_params` takes them too.
    3-D updates are rendered on the kernel's main thread, the latest only
    (see :mod:`widgets._base.scene`); while a run goes on they wait for it.
    Exported notebooks show a static PNG of the slice, the 3-D view and the
    label volumes (``_repr_mimebundle_``).

    Examples
    --------
    Two blocks of "bone" touching at a joint space, one click in each:

    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image
    >>> from widgets.grow import GrowWidget
    >>> a = np.full((20, 12, 30), -100, np.int16); a[4:16, 3:9, 3:27] = 400; a[4:16, 3:9, 17] = 150
    >>> w = GrowWidget(array_to_image(a), labels={1: "left", 2: "right"}, radius_mm=2.0, view_size=(120, 120))
    >>> w.add_seed((6.0, 6.0, 10.0), label=1); w.add_seed((24.0, 6.0, 10.0), label=2)
    0
    1
    >>> w.run(blocking=True)
    >>> w.state, sorted(np.unique(sitk.GetArrayViewFromImage(w.result)).tolist())
    ('done', [0, 1, 2])
    >>> w.get_params()["segment__seeds"]
    [[6.0, 6.0, 10.0, 2.0, 1], [24.0, 6.0, 10.0, 2.0, 2]]
    >>> w.close()
    """

    def __init__(self, volume: sitk.Image, *, seeds=None, labels=None, label: int | None = None,
                 radius_mm: float | None = None, lower_hu: float | None = None, fill_hu: float | None = None,
                 joint_weight: float | None = None, reach_mm: float | None = None, plane: str = "axial",
                 index: int | None = None, window="bone", opacity: float = 0.45, canvas_px: int = 420,
                 view_size=(420, 420)):
        ipw = require_ipywidgets()
        self._init_job()
        self._init_cancel("growing")
        if not isinstance(volume, sitk.Image) or volume.GetDimension() != 3 \
                or volume.GetNumberOfComponentsPerPixel() != 1:
            raise ParameterError("volume must be a 3-D SimpleITK image holding one HU value per voxel")
        self.volume = volume
        self._geom = geometry(volume)
        self._arr = image_to_array(volume)
        seeds = [_as_sphere(s, f"seeds[{i}]") for i, s in enumerate(seeds or ())]
        self._names = _names(labels, seeds)
        self._seeds: list[Sphere] = []
        self._undo: list[list[Sphere]] = []
        self._undoing = False
        self._selected: int | None = None
        self._params = {n: PARAMS["segment"][n].default for n in GROW_PARAMS}
        self._result = None
        self._result_arr = None
        self._result_key = None
        self._surface = None  # (result array it was made of, the surface)
        self.report = None
        self.warnings: list[str] = []
        self.last_run: dict = {}
        self._window = (0.0, 1.0)
        self._opacity = 0.45
        self._framed = None  # bounds the 3-D camera frames
        self._ready = False

        st = {"description_width": "120px"}
        # the two HU thresholds are one range: the interior fill (fill_hu) up to the bone (lower_hu), never crossed
        vmin, vmax = float(self._arr.min()), float(self._arr.max())
        limits = (math.floor(min(vmin, -1024.0)), math.ceil(max(vmax, 3071.0)))
        self._hu = HURange((self._params["fill_hu"], self._params["lower_hu"]), limits=limits,
                           description="HU range", css_class="ctkit-grow-hu", integer=False, slider_px=560,
                           bound_names=("interior", "bone"))
        self._hu.slider.tooltip = (f"from interior: {PARAMS['segment']['fill_hu'].help}; from bone: "
                                   f"{PARAMS['segment']['lower_hu'].help}")
        self._hu.lower_text.add_class("ctkit-grow-fill-hu")  # the typed thresholds keep their selectors
        self._hu.upper_text.add_class("ctkit-grow-lower-hu")
        self._hu.lower_text.tooltip = PARAMS["segment"]["fill_hu"].help
        self._hu.upper_text.tooltip = PARAMS["segment"]["lower_hu"].help
        self._hu.slider.observe(self._on_hu, names="value")
        self._w = {
            "joint_weight": ipw.BoundedFloatText(min=0.0, max=1e6, step=0.5, description="joint cost", style=st,
                                                 layout=ipw.Layout(width="230px"),
                                                 tooltip=PARAMS["segment"]["joint_weight"].help),
            "reach_mm": ipw.BoundedFloatText(min=0.0, max=1e6, step=5.0, description="reach (mm)", style=st,
                                             layout=ipw.Layout(width="230px"),
                                             tooltip=PARAMS["segment"]["reach_mm"].help),
        }
        for key, w in self._w.items():
            w.add_class(f"ctkit-grow-{key.replace('_', '-')}")
            w.observe(partial(self._on_control, f"segment__{key}"), names="value")
        self._w_label = classed(ipw.Dropdown(description="click seeds", style=st, layout=ipw.Layout(width="300px")),
                                "ctkit-grow-label")
        self._w_radius = classed(ipw.FloatSlider(value=4.5, min=0.5, max=30.0, step=0.5, description="radius (mm)",
                                                 style=st, readout_format=".1f", continuous_update=False),
                                 "ctkit-grow-radius")
        self._w_new_name = classed(ipw.Text(placeholder="new structure, e.g. L3", layout=ipw.Layout(width="180px")),
                                   "ctkit-grow-new-name")
        self._w_new = classed(ipw.Button(description="add label", icon="plus", layout=ipw.Layout(width="110px")),
                              "ctkit-grow-add-label")
        self._w_seeds = classed(ipw.Select(options=[], rows=6, description="seeds", style=st,
                                           layout=ipw.Layout(width="430px")), "ctkit-grow-seeds")
        self._w_undo = classed(ipw.Button(description="undo", icon="undo", layout=ipw.Layout(width="90px"),
                                          tooltip="take the last change of the seeds back"), "ctkit-grow-undo")
        self._w_remove = classed(ipw.Button(description="remove", icon="minus", layout=ipw.Layout(width="90px"),
                                            tooltip="remove the selected seed"), "ctkit-grow-remove")
        self._w_cancel = classed(ipw.Button(description="Cancel", icon="stop", disabled=True,
                                            layout=ipw.Layout(width="90px")), "ctkit-grow-cancel")
        self._job_controls(ipw, "grow", run="Run", run_width="90px", progress_width="200px")
        self._w_legend = classed(ipw.HTML(), "ctkit-grow-legend")
        self._w_plane = classed(ipw.ToggleButtons(options=PLANES, value="axial", description="plane",
                                                  style={"button_width": "84px"}),  # as wide as the slice: the
                                "ctkit-plane")  # 3-D view fits beside it in a 1280 px window with the file browser
        self._w_slice = classed(ipw.IntSlider(min=0, max=1, value=0, description="slice", continuous_update=True),
                                "ctkit-slice-index")
        self._canvas = SliceViewer(size_px=canvas_px, css_class="ctkit-grow-canvas")
        self._canvas.on_mouse(self._on_mouse)
        self._canvas.bind(self._geom, volume=self._arr, plane=self._w_plane, index=self._w_slice,
                          render=self._render_slice, window=(lambda: self._window, lambda w: self.set_params(window=w)),
                          undo=lambda: self._guarded(self.undo))
        self._scene = Scene(window_size=view_size, styles={
            "labels": {"scalars": "ctkit_rgb", "rgb": True, "preference": "cell", "smooth_shading": True,
                       "specular": 0.2},
            "seeds": {"scalars": "ctkit_rgb", "rgb": True, "preference": "cell", "opacity": 0.7},
        })
        self._scene.on_error = self._show_error

        self._w_new.on_click(lambda _: self._guarded(self._add_label_from_box))
        self._w_seeds.observe(self._on_select, names="index")
        self._w_undo.on_click(lambda _: self._guarded(self.undo))
        self._w_remove.on_click(lambda _: self._guarded(self._remove_selected))
        self._w_cancel.on_click(lambda _: self.cancel())
        self._w_plane.observe(self._on_plane, names="value")
        self._w_slice.observe(self._on_slice, names="value")

        views = flow([ipw.VBox([self._canvas.panel, self._w_plane, self._w_slice]), self._scene.widget])
        seed_box = ipw.VBox([ipw.HBox([self._w_label, self._w_new_name, self._w_new]), self._w_radius,
                             self._w_seeds, ipw.HBox([self._w_undo, self._w_remove])])
        param_box = ipw.VBox([self._w[k] for k in ("joint_weight", "reach_mm")])
        run_box = ipw.HBox([self._w_run, self._w_cancel, self._w_progress])
        self.widget = ipw.VBox([views, self._hu.widget, flow([seed_box, param_box], grow_min="240px"), run_box,
                                self._w_status, self._w_error, self._w_legend])
        self.widget.add_class("ctkit-grow")

        self._sync_labels()
        if label is None:
            label = next(iter(self._names))
        if radius_mm is None:
            radius_mm = seeds[-1].radius_mm if seeds else 4.5
        if index is None and seeds and plane in PLANES:
            index = self._slice_through(plane, seeds[0].center_mm)
        given = {"segment__seeds": seeds, "label": label, "radius_mm": radius_mm, "plane": plane, "index": index,
                 "window": window, "opacity": opacity}
        for name, value in (("lower_hu", lower_hu), ("fill_hu", fill_hu), ("joint_weight", joint_weight),
                            ("reach_mm", reach_mm)):
            if value is not None:
                given[f"segment__{name}"] = value
        self.set_params(**given)
        self._undo.clear()  # the seeds given are where undo stops
        self._sync_undo()
        self._ready = True
        self._show_status()
        self._request_view()

    # -- parameters ---------------------------------------------------------------------------
    def get_params(self) -> dict:
        """The pipeline's parameters of this segmentation (``Pipeline.set_params`` takes them as they are).

        Keys: ``segment__method`` (``"grow"``), ``segment__seeds`` (``[x, y,
        z, radius, label]`` in mm, label 0 = background), ``segment__lower_hu``,
        ``segment__fill_hu``, ``segment__joint_weight``, ``segment__reach_mm``.
        """
        with self._lock:
            p = {"segment__method": "grow",
                 "segment__seeds": [[*s.center_mm, s.radius_mm, s.label] for s in self._seeds]}
            p.update({f"segment__{n}": float(self._params[n]) for n in GROW_PARAMS})
            return p

    def get_view(self) -> dict:
        """The slice view and the click tool: ``plane``, ``index``, ``window`` (level, width HU), ``opacity``,
        ``label`` (seeded by the next click) and ``radius_mm``."""
        return {"plane": self._w_plane.value, "index": int(self._w_slice.value),
                "window": tuple(float(v) for v in self._window), "opacity": float(self._opacity),
                "label": int(self._w_label.value), "radius_mm": float(self._w_radius.value)}

    def set_params(self, **params) -> None:
        """Set any of the keys of :meth:`get_params` and :meth:`get_view`; everything is checked first.

        ``segment__seeds`` takes Spheres or ``[x, y, z, radius(, label)]``
        lists; ``segment__method`` can only be ``"grow"``. A new value of a
        growth parameter or of the seeds applies on the next :meth:`run`
        (the labels shown are then marked out of date).

        Raises
        ------
        ctkit.errors.ParameterError
            An unknown key, a bad value (the message names it as the pipeline
            does: ``segment.lower_hu`` ...), ``fill_hu`` above ``lower_hu``, a
            click label that is not named, an unknown plane or window, a
            slice outside the volume.
        """
        check_known(params, _PIPELINE_KEYS + _VIEW_KEYS, "GrowWidget")
        method = params.get("segment__method")
        if method is not None and method != "grow":
            raise ParameterError(f"segment__method must be 'grow' in the GrowWidget, got {method!r}; the "
                                 "threshold and snake methods have their own widgets")
        new = dict(self._params)
        given = {n: params[f"segment__{n}"] for n in GROW_PARAMS if f"segment__{n}" in params}
        if given:
            checked = validate_params({"segment": given})["segment"]
            new.update({n: float(checked[n]) for n in given})
        if new["fill_hu"] > new["lower_hu"]:
            raise ParameterError(f"segment.fill_hu ({new['fill_hu']:g} HU) must not exceed segment.lower_hu "
                                 f"({new['lower_hu']:g} HU): the interior is darker than the bone threshold")
        seeds = None
        if params.get("segment__seeds") is not None:
            value = params["segment__seeds"]
            if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
                raise ParameterError(f"segment__seeds must be a list of [x, y, z, radius, label] (mm), got {value!r}")
            seeds = [_as_sphere(s, f"segment.seeds[{i}]") for i, s in enumerate(value)]
        label = params.get("label")
        if label is not None:
            named = set(self._names) | {s.label for s in seeds or ()}
            if isinstance(label, bool) or not isinstance(label, (int, np.integer)) or \
                    (int(label) != BACKGROUND and int(label) not in named):
                raise ParameterError(f"label {label!r} is not one of the labels {sorted(self._names)} or 0 "
                                     "(background); name it first with add_label()")
            label = int(label)
        radius = params.get("radius_mm")
        if radius is not None:
            radius = check_positive(radius, "radius_mm")
        view = self._check_slice_params(params.get("plane"), params.get("index"), params.get("window"),
                                        params.get("opacity"))
        old = self.get_params()
        with self._lock, self._quiet():
            self._params = new
            if seeds is not None:
                self._set_seeds(seeds)
            if label is not None:
                self._w_label.value = label
            if radius is not None:
                widen_to(self._w_radius, radius)
            self._set_slice_params(*view)
            self._sync()
        self._refresh_slice()
        now = self.get_params()
        if now != old:
            self._show_status()
            if now["segment__seeds"] != old["segment__seeds"] and self._ready:
                self._request_view()
            self._notify("params", old, now)

    def observe(self, handler) -> None:
        """Call ``handler(change)`` on changes: ``change["name"]`` is ``"params"`` (old and new
        :meth:`get_params`), ``"state"`` (``"idle"``, ``"running"``, ``"done"``, ``"cancelled"``,
        ``"failed"``) or ``"result"`` (new: label -> volume in mm^3); ``change["owner"]`` is the widget.

        Handlers may run on a widget callback thread or the growing thread.
        """
        self._observers.append(handler)

    # -- labels and seeds ---------------------------------------------------------------------
    @property
    def labels(self) -> dict[int, str]:
        """Label -> name of the structures offered for clicks (a copy)."""
        return dict(self._names)

    def add_label(self, name: str, label: int | None = None) -> int:
        """Name a new structure (``label`` default: one above the highest) and select it for clicks; returns it."""
        if not isinstance(name, str) or not name.strip():
            raise ParameterError(f"a label's name must be a non-empty string, got {name!r}")
        if label is None:
            label = max(self._names) + 1
        if isinstance(label, bool) or not isinstance(label, (int, np.integer)) or not 1 <= int(label) <= 255:
            raise ParameterError(f"label must be 1-255 (0 is the background), got {label!r}")
        with self._lock:
            self._names[int(label)] = name.strip()
            self._names = dict(sorted(self._names.items()))
            self._sync_labels()
            with self._quiet():
                self._w_label.value = int(label)
            self._sync_seed_list()
        self._show_legend()
        return int(label)

    @property
    def seeds(self) -> list[Sphere]:
        """The seed balls (a copy of the list)."""
        return list(self._seeds)

    def add_seed(self, center_mm, *, radius_mm: float | None = None, label: int | None = None) -> int:
        """Add a seed at world ``center_mm`` (default radius and label: the click tool's); returns its position."""
        r = float(self._w_radius.value) if radius_mm is None else radius_mm
        lab = int(self._w_label.value) if label is None else label
        if isinstance(lab, (int, np.integer)) and not isinstance(lab, bool) and int(lab) != BACKGROUND \
                and int(lab) not in self._names:
            self.add_label(f"label {int(lab)}", int(lab))
        self.set_params(segment__seeds=[*self._seeds, Sphere(tuple(np.asarray(center_mm, float)), r, lab)])
        return len(self._seeds) - 1

    def remove_seed(self, i: int) -> None:
        """Remove seed ``i`` (its position in :attr:`seeds`)."""
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < len(self._seeds):
            raise ParameterError(f"seed {i!r} outside 0..{len(self._seeds) - 1}")
        seeds = list(self._seeds)
        del seeds[int(i)]
        self.set_params(segment__seeds=seeds)

    def undo(self) -> bool:
        """Take the last change of the seeds back (a click, a removal, new seeds); False when there is none."""
        with self._lock:
            if not self._undo:
                return False
            seeds = self._undo.pop()
            self._undoing = True
        try:
            self.set_params(segment__seeds=seeds)
        finally:
            self._undoing = False
        with self._lock:
            self._sync_undo()
        return True

    # -- running ------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``"idle"`` (no labels yet), ``"running"``, ``"done"``, ``"cancelled"`` or ``"failed"``."""
        return self._state

    @property
    def stale(self) -> bool:
        """True when the seeds or parameters changed since the labels shown were grown (or there are none)."""
        return self._result is None or self._result_key != self._key()

    def run(self, *, blocking: bool = False) -> None:
        """Grow the labels from the seeds with the current parameters.

        Parameters
        ----------
        blocking : bool
            Grow in the calling thread and return when done (what a notebook
            run unattended wants; ctkit errors are raised after being shown);
            default a background thread (see :meth:`wait`, :meth:`cancel`).

        Raises
        ------
        ctkit.errors.ParameterError
            No seed of a structure (label >= 1) yet.
        """
        with self._lock:
            if self._state == "running":
                return
            if not any(s.label != BACKGROUND for s in self._seeds):
                raise ParameterError("click a bone on the slice to seed it first (a label >= 1: background "
                                     "seeds alone grow nothing)")
            job = {"seeds": list(self._seeds), "params": dict(self._params), "key": self._key()}
            self._cancel.clear()
            self.progress_log = []
            self._begin_run(0.0)
        self._launch(partial(self._grow, job, raise_errors=blocking), blocking=blocking, name="ctkit-grow")

    def cancel(self) -> None:
        """Stop a running growth at its next progress report (the previous labels stay)."""
        super().cancel()

    @property
    def result(self) -> sitk.Image:
        """The label image (uint8, the volume's grid; 0 = background) for the current seeds and parameters.

        Waits for a background run; grows (blocking) when there are no labels
        yet or the seeds or parameters changed since they were grown.

        Raises
        ------
        ctkit.errors.Cancelled
            The growth was cancelled.
        """
        self.wait()
        if self.stale:
            self.run(blocking=True)
            if self.stale:
                raise Cancelled(self._error or "growing was cancelled; run it again")
        return self._result

    # -- views --------------------------------------------------------------------------------
    def slice_png(self) -> bytes:
        """PNG of the slice view (labels and seeds)."""
        return self._canvas.png()

    def preview_png(self) -> bytes:
        """PNG of the 3-D view as last rendered."""
        return self._scene.png()

    def png(self) -> bytes:
        """One static picture: the slice and the 3-D view side by side, the labels' names and volumes below."""
        text = "\n".join(textwrap.wrap(self._legend_text(), 115)) or "no labels"
        return tiles_png([[self.slice_png(), self.preview_png()], [text_png(text, 840)]])

    def close(self) -> None:
        """Stop a run, free the 3-D plotter and close the ipywidgets."""
        self._cancel.set()
        self.wait(10.0)
        self._closed = True
        self._canvas.close()
        self._scene.close()
        close_all(self.widget)

    # -- internals: parameters ----------------------------------------------------------------
    def _key(self) -> tuple:
        p = self._params
        return (tuple(self._seeds),) + tuple(float(p[n]) for n in GROW_PARAMS)

    def _set_seeds(self, seeds: list[Sphere]) -> None:
        """Replace the seeds (under the lock), remembering the old ones for :meth:`undo`."""
        if seeds == self._seeds:
            return
        if not self._undoing:
            self._undo.append(list(self._seeds))
            del self._undo[:-_UNDO_DEPTH]
        grew = len(seeds) > len(self._seeds)
        self._seeds = list(seeds)
        if grew or self._selected is None or self._selected >= len(seeds):
            self._selected = len(seeds) - 1 if seeds else None
        for s in seeds:
            if s.label != BACKGROUND and s.label not in self._names:
                self._names[s.label] = f"label {s.label}"
                self._names = dict(sorted(self._names.items()))
                self._sync_labels()

    def _sync(self) -> None:
        """Controls follow the parameters (called quietly)."""
        for key, w in self._w.items():
            w.value = float(self._params[key])
        self._hu.set((float(self._params["fill_hu"]), float(self._params["lower_hu"])))
        self._sync_seed_list()
        self._sync_undo()

    def _sync_labels(self) -> None:
        with self._quiet():
            current = self._w_label.value
            self._w_label.options = [(f"{k}: {n}", k) for k, n in self._names.items()] + [("background (0)", 0)]
            if current in self._names or current == BACKGROUND:
                self._w_label.value = current

    def _seed_text(self, n: int, s: Sphere) -> str:
        name = "background" if s.label == BACKGROUND else self._names.get(s.label, f"label {s.label}")
        x, y, z = s.center_mm
        return f"{n}: {name} at ({x:.1f}, {y:.1f}, {z:.1f}) mm, r {s.radius_mm:g} mm"

    def _sync_seed_list(self) -> None:
        with self._quiet():
            self._w_seeds.options = [self._seed_text(n, s) for n, s in enumerate(self._seeds)]
            self._w_seeds.index = self._selected if self._selected is not None and self._seeds else None
        self._w_remove.disabled = self._selected is None

    def _sync_undo(self) -> None:
        self._w_undo.disabled = not self._undo

    def _slice_through(self, plane: str, center_mm) -> int:
        ijk = world_to_index(self._geom, np.asarray(center_mm, float)[None])[0]
        axis = {"axial": 2, "coronal": 1, "sagittal": 0}[plane]
        return int(np.clip(np.floor(ijk[axis] + 0.5), 0, self._geom.size[axis] - 1))

    def _window_changed(self) -> None:
        pass  # the slice is windowed each time it is drawn

    def _show_run_controls(self, running: bool) -> None:
        self._w_run.disabled = running
        self._w_cancel.disabled = not running

    def _show_status(self) -> None:
        s = self._state
        if s == "running":
            return  # the progress reports write the status
        n_struct = sum(1 for x in self._seeds if x.label != BACKGROUND)
        if self._result is None:
            text = {"cancelled": "cancelled; no labels yet", "failed": "failed; no labels yet"}.get(s)
            if text is None:
                text = ("click a bone on the slice to seed it with the selected label" if not n_struct else
                        f"{len(self._seeds)} seeds: press Run")
            text = html.escape(text)
        else:
            text = html.escape(f"{len(self.last_run.get('volumes_mm3', {}))} labels grown in "
                               f"{self.last_run.get('seconds', 0.0):.1f} s")
            if s == "cancelled":
                text = "cancelled; showing the previous labels: " + text
            elif s == "failed":
                text = "failed; showing the previous labels: " + text
            if self.stale:
                text += " &mdash; <b>seeds or parameters changed since: press Run</b>"
        if self.warnings:
            text += "<br>" + "<br>".join(f"<span style='color:#a60'>{html.escape(w)}</span>" for w in self.warnings)
        self._w_status.value = text
        self._show_legend()

    def _legend_text(self) -> str:
        vols = self.last_run.get("volumes_mm3", {}) if self._result is not None else {}
        parts = []
        for k, name in self._names.items():
            n = sum(1 for s in self._seeds if s.label == k)
            v = f", {vols[k] / 1000:.1f} cm3" if k in vols else ""
            parts.append(f"{k} {name}: {n} seed{'s' if n != 1 else ''}{v}")
        n0 = sum(1 for s in self._seeds if s.label == BACKGROUND)
        if n0:
            parts.append(f"background: {n0} seed{'s' if n0 != 1 else ''}")
        return "; ".join(parts)

    def _show_legend(self) -> None:
        vols = self.last_run.get("volumes_mm3", {}) if self._result is not None else {}
        items = []
        for k, name in self._names.items():
            n = sum(1 for s in self._seeds if s.label == k)
            v = f" {vols[k] / 1000:.1f} cm&sup3;" if k in vols else ""
            items.append(f"<span style='background:{label_colour(k)};padding:0 6px'>&nbsp;</span> "
                         f"{k} {html.escape(name)} ({n}){v}")
        self._w_legend.value = "<small>" + " &nbsp; ".join(items) + "</small>"

    # -- internals: the run -------------------------------------------------------------------
    def _grow(self, job: dict, *, raise_errors: bool = False) -> None:
        p = job["params"]
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                labels, report = grow_from_seeds(
                    self.volume, job["seeds"], lower_hu=p["lower_hu"], fill_hu=p["fill_hu"],
                    joint_weight=p["joint_weight"], reach_mm=p["reach_mm"], progress=self._progress,
                    return_report=True)
        except Cancelled:
            self._end_run("cancelled", "warning")
            return
        except Exception as exc:  # noqa: BLE001 - shown; raised to a blocking caller, logged on the thread
            ours = isinstance(exc, CTKitError)
            self._end_run("failed", "danger" if ours else None, error=exc)
            if raise_errors:
                raise
            if not ours:
                log.exception("growing failed")
            return
        arr = sitk.GetArrayFromImage(labels)
        with self._lock:
            self._result, self._result_arr, self._result_key = labels, arr, job["key"]
            self.report = report
            self.warnings = [str(w.message) for w in caught]
            self.last_run = {"seconds": time.perf_counter() - self._run_t0,
                             "volumes_mm3": {int(k): float(v) for k, v in report.volumes_mm3.items()}}
        self._end_run("done", "success")
        self._refresh_slice()
        self._notify("result", None, dict(self.last_run["volumes_mm3"]))
        self._request_view()

    # -- callbacks (any thread) ---------------------------------------------------------------
    def _add_label_from_box(self) -> None:
        self.add_label(self._w_new_name.value)
        with self._quiet():
            self._w_new_name.value = ""

    def _on_hu(self, change) -> None:
        """The HU range moved (slider, typed bound or fine slider): both thresholds at once."""
        if self._updating:
            return
        fill, lower = change["new"]
        try:
            self.set_params(segment__fill_hu=float(fill), segment__lower_hu=float(lower))
        except CTKitError as exc:
            with self._lock, self._quiet():
                self._sync()
            self._show_error(exc)

    def _remove_selected(self) -> None:
        if self._selected is not None:
            self.remove_seed(self._selected)

    def _on_select(self, change) -> None:
        if self._updating:
            return
        i = change["new"]
        with self._lock:
            self._selected = i if i is not None and 0 <= i < len(self._seeds) else None
            self._w_remove.disabled = self._selected is None
        if self._selected is not None:  # show the slice through the seed
            s = self._seeds[self._selected]
            with self._quiet():
                self._w_slice.value = self._slice_through(self._w_plane.value, s.center_mm)
        self._refresh_slice()

    def _on_plane(self, change) -> None:
        if self._updating:
            return
        plane = change["new"]
        s = self._seeds[self._selected] if self._selected is not None and self._seeds else None
        index = self._slice_through(plane, s.center_mm) if s is not None else self._n_slices(plane) // 2
        self.set_params(plane=plane, index=index)

    def _on_slice(self, change) -> None:
        if not self._updating:
            self._refresh_slice()

    def _on_mouse(self, kind, row, col, event) -> None:
        try:
            if kind == "scroll":
                step_slice(self._w_slice, event)
                return
            if kind != "press" or row is None:
                return
            button = int(getattr(event, "button", 1) or 1)
            if button == 3:
                n = self._seed_under(row, col)
                if n is not None:
                    self.remove_seed(n)
                return
            if button != 1:
                return
            plane, index = self._w_plane.value, int(self._w_slice.value)
            world = index_to_world(self._geom, plane_to_index(self._geom.size, plane, index, row, col)[None])[0]
            self.add_seed(np.round(world, 3))  # a click is no more precise than that
        except CTKitError as exc:
            self._show_error(exc)

    def _repr_mimebundle_(self, **kwargs):
        text = f"GrowWidget({len(self._seeds)} seeds, state={self._state!r}, labels={self._names})"
        return mime_bundle(self, text, **kwargs)
