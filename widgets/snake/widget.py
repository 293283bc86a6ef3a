"""SnakeWidget: the widget, its parameters and its runs (seeds in :mod:`.seeds`, views in :mod:`.views`)."""

from __future__ import annotations

import html
import threading
import time
import warnings
from functools import partial

import numpy as np
import SimpleITK as sitk

from ctkit.convert import array_to_image, geometry, image_to_array, index_to_world, world_to_index
from ctkit.errors import CTKitError, InputError, ParameterError
from ctkit.pipeline import PARAMS
from ctkit.render import PLANES
from ctkit.segment import Sphere, intensity_region, region_competition

from .._base.canvas import SliceCanvas, SliceParams  # noqa: F401 - SliceCanvas was imported from here
from .._base.slices import SliceViewer
from .._base.checks import (
    check_downsample,
    check_finite,
    check_positive,
    check_whole_from,
    check_window,
)
from .._base.controls import close_all, flow, widen_to
from .._base.deps import require_ipywidgets
from .._base.hu import HURange
from .._base.jobs import JobWidget
from .._base.params import PipelineParams
from .._base.pictures import mime_bundle, tiles_png
from .._base.scene import Scene
from .seeds import CLICK_MODES, SeedTools, seed
from .views import Frames, FrameViews

__all__ = ["SnakeWidget"]


#: The pipeline's segment parameters: the widget's defaults are theirs (one default per parameter).
_SEG = PARAMS["segment"]


class SnakeWidget(SeedTools, FrameViews, PipelineParams, SliceParams, JobWidget):
    """Region competition snake from seed bubbles, with run / pause / reset and a scrubbable history.

    Wraps :func:`ctkit.segment.intensity_region` (HU to a speed in [-1, 1])
    and :func:`ctkit.segment.region_competition` (the paper's Eq. 1). Seeds
    are placed by clicking the slice (or by coordinates in mm), moved and
    resized; the evolution is shown in the slice and in 3-D as it runs
    (through ``iter_callback``), and every recorded iteration can be seen
    again with the ``t`` slider.

    Parameters
    ----------
    volume : SimpleITK.Image
        CT in HU.
    speed : SimpleITK.Image, optional
        Speed image in [-1, 1] on the volume's grid. Default: made from
        ``volume`` with :func:`~ctkit.segment.intensity_region` and
        ``lower``, ``upper``, ``smoothness`` (recomputed when they change).
    lower, upper : float
        Intensity window of the structure in HU.
    smoothness : float
        Width of the speed's transition at the thresholds, HU.
    seeds : list of Sphere, dict or (center_mm, radius_mm[, label])
        Seed bubbles in world mm.
    curvature_weight, propagation_weight : float
        Weights of Eq. 1 (ITK-SNAP's defaults 0.2 and 1.0).
    n_iter : int
        Iterations at most.
    every : int
        Iterations between two recorded frames (each costs the library a
        copy of the labels: 2 keeps the animation above 5 frames a second on
        a 200^3 crop at a run time about 2.5x the bare snake's; 5 runs
        faster with fewer frames).
    roi : ((x0, y0, z0), (x1, y1, z1)), optional
        World box (mm) the snake evolves in (default the whole volume).
    radius_mm, label : float, int, optional
        Radius (mm) and label of the next seed placed by a click (and of the
        selected seed when changed in the controls). Default: those of the
        last seed given, else 2 mm and label 1.
    plane, index, window, opacity
        The slice view: plane, slice index (default the middle one), grey
        window (preset name or (level, width) HU), label opacity 0..1.
    canvas_px : int
        Size of the slice figure in pixels.
    view_size : (int, int)
        Size of the 3-D view in pixels.
    preview_downsample : int
        While the snake runs, the 3-D view contours every n-th voxel along
        each axis (n = 2: a quarter of the triangles, so that it keeps up
        with the snake); the last frame and frames picked with ``t`` are
        contoured at full resolution.

    Attributes
    ----------
    widget : ipywidgets.VBox
        The controls and views.
    report : ctkit.segment.SnakeReport or None
        How the last run (or run segment, after a pause) ended.
    last_update : dict
        Timings (s) of the latest frame: ``frame_s`` (recording and the
        slice view), ``contour_s`` and ``render_s`` (3-D), ``frames_shown``
        (3-D frames rendered in the current run).

    Notes
    -----
    The widget does not display itself: put it last in a cell. "run" starts
    the snake in a background thread (``run(blocking=True)`` runs it in the
    caller's thread, as a notebook run unattended wants); "pause" stops it
    at the next recorded frame, and "run" then continues from the paused
    segmentation (passed as ``initial=``, with the current weights and
    seeds); after the snake has converged or used its iterations, "run"
    starts again from the seeds. 3-D frames are rendered on the kernel's
    main thread, the latest frame only when frames come faster than they
    render (see :mod:`widgets._base.scene`). Warnings of the snake (a leak to the
    border) are shown in the status line. Clicks on the slice add a seed
    ("add") or move the selected one ("move", also by dragging); the wheel
    moves through the slices.

    Examples
    --------
    >>> import SimpleITK as sitk
    >>> from ctkit import data
    >>> from widgets.snake import SnakeWidget
    >>> ph = data.sphere(size=(32, 32, 32), radius_mm=8.0)
    >>> w = SnakeWidget(ph.image, lower=500, upper=3000, seeds=[((16.0, 16.0, 16.0), 2.0)], every=2)
    >>> w.run(blocking=True)
    >>> w.state, len(w.frames) > 2
    ('done', True)
    >>> w.set_params(t=0)   # back to the seed
    >>> int(sitk.GetArrayViewFromImage(w.result).sum()) > 1000
    True
    >>> w.close()
    """

    def __init__(self, volume: sitk.Image, *, speed: sitk.Image | None = None, lower: float = _SEG["lower"].default,
                 upper: float = _SEG["upper"].default, smoothness: float = _SEG["smoothness"].default, seeds=(),
                 curvature_weight: float = _SEG["curvature_weight"].default,
                 propagation_weight: float = _SEG["propagation_weight"].default, n_iter: int = _SEG["n_iter"].default,
                 every: int = 2, roi=None,
                 radius_mm: float | None = None, label: int | None = None, plane: str = "axial", index: int | None = None,
                 window="bone", opacity: float = 0.45, canvas_px: int = 420, view_size=(420, 420),
                 preview_downsample: int = 2):
        ipw = require_ipywidgets()
        self.preview_downsample = check_downsample(preview_downsample)
        self._init_job()  # self._lock: parameters, seeds, views
        self._geom = geometry(volume)
        if volume.GetNumberOfComponentsPerPixel() != 1:
            raise ParameterError(f"volume must hold one HU value per voxel, got {volume.GetPixelIDTypeAsString()}")
        self.volume = volume
        self._arr = image_to_array(volume)
        self._speed_given = speed is not None
        if speed is not None:
            sg = geometry(speed)
            if sg.size != self._geom.size or not np.allclose(sg.spacing, self._geom.spacing):
                raise ParameterError("speed must be on the volume's grid (same size and spacing)")
        self._speed = speed
        self._speed_key = None
        self._frames_lock = threading.RLock()
        self._seeds: list[Sphere] = []
        self._selected: int | None = None
        self._params = {"lower": float(lower), "upper": float(upper), "smoothness": float(smoothness),
                        "curvature_weight": 0.2, "propagation_weight": 1.0, "n_iter": 1000, "every": 2,
                        "roi": None}
        self._box = self._roi_box(None)
        self._frames = Frames(self._box_shape())
        self._stop = threading.Event()
        self._result = None
        self._result_key = None
        self.report = None
        self._warning = ""
        self._follow = True
        self._last_3d = 0.0
        self._shown_frame = None
        self._grey_cache: dict = {}
        self._window = check_window("bone")
        self._opacity = 0.45
        self.last_update: dict = {"frames_shown": 0}
        self._ready = False

        # controls
        st = {"description_width": "120px"}
        self._w_curv = ipw.FloatSlider(value=0.2, min=0.0, max=1.0, step=0.01, description="curvature",
                                       style=st, continuous_update=False)
        self._w_curv.add_class("ctkit-snake-curvature")
        self._w_prop = ipw.FloatSlider(value=1.0, min=0.05, max=2.0, step=0.05, description="propagation",
                                       style=st, continuous_update=False)
        self._w_prop.add_class("ctkit-snake-propagation")
        self._w_niter = ipw.BoundedIntText(value=1000, min=0, max=100000, description="iterations", style=st)
        self._w_niter.add_class("ctkit-snake-iterations")
        self._w_every = ipw.BoundedIntText(value=2, min=1, max=1000, description="frame every", style=st)
        self._w_every.add_class("ctkit-snake-every")
        # the speed image's HU window: whole-range slider, typed bounds, fine mode (widgets._base.hu)
        vmin, vmax = float(self._arr.min()), float(self._arr.max())
        self._hu = HURange((float(lower), float(upper)), limits=(min(vmin, -1024.0), max(vmax, 3071.0)),
                           description="speed HU", css_class="ctkit-snake-range", integer=False, slider_px=480)
        self._hu.disabled = self._speed_given
        self._w_seeds = ipw.Select(options=[], rows=4, description="seeds", style=st,
                                   layout=ipw.Layout(width="380px"))
        self._w_seeds.add_class("ctkit-snake-seeds")
        self._w_x = ipw.FloatText(description="x (mm)", style=st, layout=ipw.Layout(width="220px"))
        self._w_y = ipw.FloatText(description="y (mm)", style=st, layout=ipw.Layout(width="220px"))
        self._w_z = ipw.FloatText(description="z (mm)", style=st, layout=ipw.Layout(width="220px"))
        for w, axis in ((self._w_x, "x"), (self._w_y, "y"), (self._w_z, "z")):
            w.add_class(f"ctkit-snake-seed-{axis}")
        self._w_radius = ipw.FloatSlider(value=2.0, min=0.1, max=30.0, step=0.1, description="radius (mm)",
                                         style=st, readout_format=".1f")
        self._w_radius.add_class("ctkit-snake-seed-radius")
        self._w_label = ipw.BoundedIntText(value=1, min=1, max=255, description="label", style=st)
        self._w_label.add_class("ctkit-snake-seed-label")
        self._w_click = ipw.ToggleButtons(options=CLICK_MODES, value="add", description="click",
                                          tooltips=["a click adds a seed", "a click moves the selected seed"],
                                          style=st)
        self._w_click.add_class("ctkit-snake-click")
        self._w_add = ipw.Button(description="add seed", icon="plus", layout=ipw.Layout(width="110px"))
        self._w_add.add_class("ctkit-snake-add-seed")
        self._w_remove = ipw.Button(description="remove", icon="minus", layout=ipw.Layout(width="110px"))
        self._w_remove.add_class("ctkit-snake-remove-seed")
        self._w_run = ipw.Button(description="run", icon="play", button_style="success",
                                 layout=ipw.Layout(width="90px"))
        self._w_run.add_class("ctkit-snake-run")
        self._w_pause = ipw.Button(description="pause", icon="pause", layout=ipw.Layout(width="90px"))
        self._w_pause.add_class("ctkit-snake-pause")
        self._w_reset = ipw.Button(description="reset", icon="undo", layout=ipw.Layout(width="90px"))
        self._w_reset.add_class("ctkit-snake-reset")
        self._w_progress = ipw.IntProgress(value=0, min=0, max=1000, layout=ipw.Layout(width="200px"))
        self._w_progress.add_class("ctkit-snake-progress")
        self._w_status = ipw.HTML()
        self._w_status.add_class("ctkit-snake-status")
        self._w_t = ipw.IntSlider(value=0, min=0, max=0, description="t", continuous_update=True, style=st,
                                  layout=ipw.Layout(width="420px"))
        self._w_t.add_class("ctkit-snake-t")
        self._w_t_info = ipw.HTML()
        self._w_t_info.add_class("ctkit-snake-t-info")
        self._w_plane = ipw.ToggleButtons(options=PLANES, value="axial", description="plane")
        self._w_plane.add_class("ctkit-plane")
        self._w_slice = ipw.IntSlider(min=0, max=1, value=0, description="slice", continuous_update=True)
        self._w_slice.add_class("ctkit-slice-index")
        self._canvas = SliceViewer(size_px=canvas_px, css_class="ctkit-snake-canvas")
        self._canvas.on_mouse(self._on_mouse)
        self._canvas.bind(self._geom, volume=self._arr, plane=self._w_plane, index=self._w_slice,
                          render=self._render_slice, window=(lambda: self._window, lambda w: self.set_params(window=w)),
                          undo=lambda: self._guarded(self.undo_seed))
        self._w_speed = ipw.ToggleButton(value=False, description="speed", icon="tint",
                                         tooltip="show the speed image the bubbles grow in (blue: shrink, white: grow)",
                                         layout=ipw.Layout(width="90px"))
        self._w_speed.add_class("ctkit-snake-speed")
        self._canvas.bar.children = (*self._canvas.bar.children, self._w_speed)
        self._scene = Scene(window_size=view_size, styles={
            "snake": {"color": "ivory", "specular": 0.3, "smooth_shading": True},
            "seeds": {"color": "gold", "opacity": 0.6},
        })
        self._scene.on_error = self._show_error
        self._frame_box()

        for w in (self._w_curv, self._w_prop, self._w_niter, self._w_every):
            w.observe(self._on_param, names="value")
        self._hu.slider.observe(self._on_range, names="value")
        self._w_seeds.observe(self._on_select, names="index")
        for w in (self._w_x, self._w_y, self._w_z, self._w_radius, self._w_label):
            w.observe(self._on_seed_field, names="value")
        self._w_add.on_click(lambda _: self._guarded(self._add_seed_here))
        self._w_remove.on_click(lambda _: self._guarded(self._remove_selected))
        self._w_run.on_click(lambda _: self._guarded(self.run))
        self._w_pause.on_click(lambda _: self.pause())
        self._w_reset.on_click(lambda _: self.reset())
        self._w_t.observe(self._on_t, names="value")
        self._w_plane.observe(self._on_plane, names="value")
        self._w_slice.observe(self._on_slice, names="value")
        self._w_speed.observe(lambda _: self._on_slice({}), names="value")

        weights = ipw.VBox([self._w_curv, self._w_prop, self._w_niter, self._w_every])
        seed_box = ipw.VBox([self._w_seeds, ipw.HBox([self._w_add, self._w_remove]), self._w_x, self._w_y,
                             self._w_z, self._w_radius, self._w_label, self._w_click])
        run_box = ipw.HBox([self._w_run, self._w_pause, self._w_reset, self._w_progress])
        views = flow([ipw.VBox([self._canvas.panel, self._w_plane, self._w_slice]), self._scene.widget])
        self.widget = ipw.VBox([views, ipw.HBox([self._w_t, self._w_t_info]), run_box, self._w_status,
                                self._hu.widget, flow([seed_box, weights], grow_min="310px")])
        self.widget.add_class("ctkit-snake")
        seeds = [seed(s) for s in seeds]
        if radius_mm is None:
            radius_mm = seeds[-1].radius_mm if seeds else 2.0
        if label is None:
            label = seeds[-1].label if seeds else 1
        self.set_params(seeds=seeds, curvature_weight=curvature_weight, propagation_weight=propagation_weight,
                        n_iter=n_iter, every=every, roi=roi, radius_mm=radius_mm, label=label, plane=plane,
                        index=index, window=window, opacity=opacity)
        self._ready = True
        self._show_status()

    # -- parameters ---------------------------------------------------------------------------
    _SNAKE_KEYS = ("lower", "upper", "smoothness", "curvature_weight", "propagation_weight", "n_iter")
    _FIXED = {"segment__method": "snake", "segment__close_mm": 0.0, "segment__fill": "none",
              "segment__largest": False}
    _MOVED = {"seeds": "segment__seeds", **{k: f"segment__{k}" for k in _SNAKE_KEYS}}

    def get_params(self) -> dict:
        """The snake in the pipeline's names: ``Pipeline.set_params(**w.get_params())`` evolves it alike.

        Keys: ``segment__method`` (``"snake"``), ``segment__seeds`` (``[x, y,
        z, radius, label]`` in mm), ``segment__lower``, ``segment__upper``
        and ``segment__smoothness`` (HU, the speed image),
        ``segment__curvature_weight``, ``segment__propagation_weight``,
        ``segment__n_iter``, and the clean-up the widget does not do
        (``segment__close_mm`` 0, ``segment__fill`` ``"none"``,
        ``segment__largest`` False). The ``roi`` box (see :meth:`get_view`)
        is the widget's own: the pipeline runs the snake on the whole volume.
        :meth:`to_toml` writes them as a file ``ctkit run`` accepts.
        """
        p = self._all_params()
        out = {"segment__method": "snake",
               "segment__seeds": [[*s["center_mm"], s["radius_mm"], s.get("label", 1)] for s in p["seeds"]]}
        out.update({f"segment__{k}": p[k] for k in self._SNAKE_KEYS})
        out.update(self._FIXED)
        return self._params_dict(out)

    def get_view(self) -> dict:
        """What is not a pipeline parameter: ``every`` (frames kept), ``roi``, the click tool (``radius_mm``,
        ``label``), the view (``plane``, ``index``, ``window``, ``opacity``) and ``t`` (frame shown)."""
        p = self._all_params()
        return {k: v for k, v in p.items() if k not in self._SNAKE_KEYS + ("seeds",)}

    def _own_names(self, params: dict) -> dict:
        params = dict(params)
        for key, want in self._FIXED.items():
            if key in params and params.pop(key) != want:
                raise ParameterError(f"SnakeWidget runs with {key}={want!r}; set it on the Pipeline instead")
        own = {}
        if "segment__seeds" in params:
            seeds = params.pop("segment__seeds")
            try:
                own["seeds"] = [s if isinstance(s, (Sphere, dict)) else Sphere(tuple(s[:3]), s[3], *s[4:5])
                                for s in seeds]
            except (TypeError, IndexError, ValueError):
                raise ParameterError(f"segment__seeds must be [x, y, z, radius(, label)] lists in mm, got "
                                     f"{seeds!r}") from None
        for k in self._SNAKE_KEYS:
            if f"segment__{k}" in params:
                own[k] = params.pop(f"segment__{k}")
        clash = sorted(set(own) & set(params))
        if clash:
            raise ParameterError(f"{clash} are given twice (under the pipeline's and the widget's names); give one")
        own.update(params)
        return own

    def _all_params(self) -> dict:
        """Every parameter under the widget's own names (seeds as plain dicts); what observers get."""
        with self._lock:
            p = dict(self._params)
            roi = p["roi"]
            return {"seeds": [s.to_dict() for s in self._seeds], **{k: p[k] for k in (
                "lower", "upper", "smoothness", "curvature_weight", "propagation_weight", "n_iter", "every")},
                "roi": None if roi is None else [list(roi[0]), list(roi[1])],
                "radius_mm": float(self._w_radius.value), "label": int(self._w_label.value),
                "plane": self._w_plane.value, "index": int(self._w_slice.value),
                "window": tuple(self._window), "opacity": float(self._opacity), "t": int(self._w_t.value)}

    def set_params(self, **params) -> None:
        """Set any of the parameters :meth:`get_params` and :meth:`get_view` return (all checked before any changes).

        The widget's own names (``seeds``, ``lower``, ``n_iter``...) work too.

        ``roi`` may be ``"none"`` (or ``[]``) to go back to the whole volume
        (``None`` leaves it as it is, like every other parameter).

        Raises
        ------
        ctkit.errors.ParameterError
            Bad seeds, weights (curvature < 0, propagation <= 0), iteration
            counts, thresholds (lower above upper), roi, plane, slice index,
            window, opacity or frame ``t``.
        """
        self._set(**self._own_names(params))

    def _set(self, *, seeds=None, lower=None, upper=None, smoothness=None, curvature_weight=None,
             propagation_weight=None, n_iter=None, every=None, roi=None, radius_mm=None, label=None,
             plane=None, index=None, window=None, opacity=None, t=None) -> None:
        p = dict(self._params)
        new_seeds = None
        if seeds is not None:
            new_seeds = [seed(s) for s in seeds]
        if lower is not None:
            p["lower"] = check_finite(lower, "lower")
        if upper is not None:
            p["upper"] = check_finite(upper, "upper")
        if p["lower"] > p["upper"]:
            raise ParameterError(f"lower ({p['lower']:g} HU) is above upper ({p['upper']:g} HU); swap them")
        if smoothness is not None:
            p["smoothness"] = check_positive(smoothness, "smoothness", "HU")
        if curvature_weight is not None:
            v = check_finite(curvature_weight, "curvature_weight")
            if v < 0:
                raise ParameterError(f"curvature_weight must be >= 0, got {v}")
            p["curvature_weight"] = v
        if propagation_weight is not None:
            v = check_finite(propagation_weight, "propagation_weight")
            if v <= 0:
                raise ParameterError(f"propagation_weight must be > 0, got {v}")
            p["propagation_weight"] = v
        if n_iter is not None:
            p["n_iter"] = check_whole_from(n_iter, "n_iter", 0)
        if every is not None:
            p["every"] = check_whole_from(every, "every", 1)
        box = None
        if roi is not None:
            if isinstance(roi, str) and roi == "none" or (not isinstance(roi, str) and len(roi) == 0):
                p["roi"] = None
            else:
                try:
                    r = np.asarray(roi, dtype=float)
                except (TypeError, ValueError):
                    r = None
                if r is None or r.shape != (2, 3) or not np.all(np.isfinite(r)):
                    raise ParameterError(f"roi must be two world corners ((x0, y0, z0), (x1, y1, z1)) in mm, got {roi!r}")
                p["roi"] = (tuple(float(v) for v in r[0]), tuple(float(v) for v in r[1]))
            box = self._roi_box(p["roi"])
        if radius_mm is not None:
            radius_mm = check_positive(radius_mm, "radius_mm")
        if label is not None:
            label = check_whole_from(label, "label", 1)
            if label > 255:
                raise ParameterError(f"label must be 1..255, got {label}")
        view = self._check_slice_params(plane, index, window, opacity)
        if t is not None:
            n_frames = len(self._frames)
            if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= int(t) < max(n_frames, 1):
                raise ParameterError(f"frame t={t!r} outside 0..{max(n_frames - 1, 0)} (recorded frames)")
        old = self._all_params()
        with self._lock, self._quiet():
            if box is not None and not all(np.array_equal(a, b) for a, b in zip(box, self._box)):
                if self._state == "running":
                    raise ParameterError("the roi cannot change while the snake runs; pause or reset it first")
                self._box = box
                self._reset_frames()
                self._frame_box()
            self._params = p
            if new_seeds is not None:
                grew = len(new_seeds) > len(self._seeds)
                self._seeds = new_seeds
                if grew or self._selected is None or self._selected >= len(new_seeds):
                    self._selected = len(new_seeds) - 1 if new_seeds else None
            self._w_curv.value = p["curvature_weight"]
            self._w_prop.max = max(self._w_prop.max, p["propagation_weight"])
            self._w_prop.value = p["propagation_weight"]
            self._w_niter.max = max(self._w_niter.max, p["n_iter"])
            self._w_niter.value = p["n_iter"]
            self._w_every.value = p["every"]
            self._hu.set((p["lower"], p["upper"]))
            if radius_mm is not None:
                widen_to(self._w_radius, radius_mm)
            if label is not None:
                self._w_label.value = label
            self._set_slice_params(*view)
            self._w_progress.max = max(p["n_iter"], 1)
            self._sync_seed_list()
        if t is not None:
            self._show_t(int(t))
        else:
            self._refresh_views()
        new = self._all_params()
        if new != old:
            self._notify("params", old, new)

    def observe(self, handler) -> None:
        """Call ``handler(change)`` on changes: ``change["name"]`` says which.

        ``"params"``: parameters or seeds changed (``old``/``new`` as
        :meth:`get_params`); ``"state"``: the run state changed (``old``/
        ``new`` among ``"idle"``, ``"running"``, ``"paused"``, ``"done"``);
        ``"frame"``: a frame was recorded (``new`` = (frame, iteration)).
        ``change["owner"]`` is this widget. Handlers may run on the snake's
        thread or on a widget callback thread.
        """
        self._observers.append(handler)

    # -- running --------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``"idle"`` (no frames), ``"running"``, ``"paused"`` or ``"done"`` (converged or out of iterations)."""
        return self._state

    @property
    def running(self) -> bool:
        return self._state == "running"

    @property
    def frames(self) -> list[int]:
        """Iteration numbers of the recorded frames (frame k shows iteration ``frames[k]``)."""
        with self._frames_lock:
            return list(self._frames.iterations)

    def frame(self, k: int) -> sitk.Image:
        """Label image (uint8, the volume's grid) of recorded frame ``k``."""
        with self._frames_lock:
            crop = self._frames.get(k)
        return self._full_image(crop)

    def run(self, *, blocking: bool = False) -> None:
        """Start (or continue after a pause) the evolution.

        Parameters
        ----------
        blocking : bool
            Run in the calling thread and return when the snake stops;
            default a background thread (the notebook stays responsive; see
            :meth:`wait`).

        Raises
        ------
        ctkit.errors.ParameterError
            No seeds.
        """
        with self._lock:
            if self._state == "running":
                return
            if not self._seeds:
                raise ParameterError("place at least one seed (click the slice or add_seed(center_mm)) first")
            if self._state == "done":
                self._reset_frames()
            job = self._job_inputs(resume=self._state == "paused")
            self._stop.clear()
            self._error = self._warning = ""
            self.last_update["frames_shown"] = 0
            self._set_state("running")
        self._launch(partial(self._evolve, job), blocking=blocking, name="ctkit-snake")

    def pause(self) -> None:
        """Stop the evolution at the next recorded frame (``run`` continues it)."""
        self._stop.set()

    def reset(self) -> None:
        """Stop the evolution and forget its frames; the seeds stay."""
        self._stop.set()
        self.wait()
        with self._lock:
            self._reset_frames()
            self._set_state("idle")
        self._refresh_views()

    @property
    def result(self) -> sitk.Image:
        """Label image (uint8, the volume's grid) where the snake ended.

        Waits for a background run; runs (or continues) the snake in the
        calling thread when it has not ended, or when the parameters changed
        since it did.
        """
        self.wait()
        key = self._run_key()
        if self._state == "done" and self._result_key != key:
            self.reset()
        if self._state != "done":
            self.run(blocking=True)
            self.wait()
            if self._error:
                raise InputError(self._error)
        return self._result

    # -- views ----------------------------------------------------------------------------------
    def slice_png(self) -> bytes:
        """PNG of the slice view (the frame shown, the seeds)."""
        return self._canvas.png()

    def preview_png(self) -> bytes:
        """PNG of the 3-D view as last rendered."""
        return self._scene.png()

    def png(self) -> bytes:
        """One static picture: slice view and 3-D view side by side."""
        return tiles_png([[self.slice_png(), self.preview_png()]])

    def close(self) -> None:
        """Stop the snake, free the 3-D plotter and close the ipywidgets."""
        self._stop.set()
        self.wait(5.0)
        self._canvas.close()
        self._scene.close()
        close_all(self.widget)

    # -- internals: parameters ----------------------------------------------------------------
    def _roi_box(self, roi):
        """(lo, hi) (i, j, k) index box of a world roi (the library's rounding), or the whole volume."""
        size = np.asarray(self._geom.size)
        if roi is None:
            return np.zeros(3, int), size.copy()
        a = np.asarray(roi, float)
        lo_w, hi_w = np.minimum(a[0], a[1]), np.maximum(a[0], a[1])
        corners = np.array([[x, y, z] for x in (lo_w[0], hi_w[0]) for y in (lo_w[1], hi_w[1])
                            for z in (lo_w[2], hi_w[2])])
        idx = world_to_index(self._geom, corners)
        lo = np.maximum(np.floor(idx.min(axis=0) + 0.5).astype(int), 0)
        hi = np.minimum(np.floor(idx.max(axis=0) + 0.5).astype(int) + 1, size)
        if np.any(hi - lo < 3):
            raise ParameterError(f"roi {roi!r} mm covers less than 3 voxels along some axis of the volume; "
                                 "give a larger box inside the image")
        return lo, hi

    def _frame_box(self) -> None:
        """Point the 3-D camera at the box the snake evolves in."""
        lo, hi = self._box
        corners = np.array([[a, b, c] for a in (lo[0], hi[0] - 1) for b in (lo[1], hi[1] - 1)
                            for c in (lo[2], hi[2] - 1)], float)
        w = index_to_world(self._geom, corners)
        self._scene.set_bounds(np.column_stack([w.min(0), w.max(0)]).ravel())

    def _box_shape(self):
        lo, hi = self._box
        return tuple(int(v) for v in (hi - lo)[::-1])

    def _box_slices(self):
        lo, hi = self._box
        return tuple(slice(int(a), int(b)) for a, b in zip(lo[::-1], hi[::-1]))

    def _run_key(self):
        p = self._params
        return (tuple(self._seeds), p["lower"], p["upper"], p["smoothness"], p["curvature_weight"],
                p["propagation_weight"], p["n_iter"], p["every"], p["roi"])

    def _reset_frames(self) -> None:
        with self._frames_lock:
            self._frames = Frames(self._box_shape())
        self._result = None
        self.report = None
        with self._quiet():
            self._w_t.max = 0
            self._w_t.value = 0
            self._w_progress.value = 0
        self._follow = True
        self._shown_frame = None

    def _show_run_controls(self, running: bool) -> None:
        self._w_run.disabled = running
        self._w_pause.disabled = not running

    def _show_error(self, exc: BaseException) -> None:
        self._error = str(exc)
        self._show_status()

    def _show_status(self) -> None:
        n = len(self._frames)
        it = self._frames.iterations[-1] if n else 0
        text = {"idle": "ready" if self._seeds else "click the slice to place a seed",
                "running": f"running: iteration {it}", "paused": f"paused at iteration {it}",
                "done": f"done at iteration {it}"}[self._state]
        if self._state == "done" and self.report is not None:
            text += f" ({self.report.stopped}; {sum(self.report.volumes_mm3.values()) / 1000:.2f} mL)"
        parts = [html.escape(text), f"{n} frames recorded ({self._frames.nbytes / 1e6:.1f} MB)"]
        if self._warning:
            parts.append(f"<span style='color:#a60'>{html.escape(self._warning)}</span>")
        if self._error:
            parts.append(f"<span style='color:#b00'>{html.escape(self._error)}</span>")
        self._w_status.value = "; ".join(parts)

    # -- internals: the run -------------------------------------------------------------------
    def _speed_image(self, p) -> sitk.Image:
        if self._speed_given:
            return self._speed
        key = (p["lower"], p["upper"], p["smoothness"])
        if self._speed is None or self._speed_key != key:
            self._speed = intensity_region(self.volume, lower=p["lower"], upper=p["upper"],
                                           smoothness=p["smoothness"])
            self._speed_key = key
        return self._speed

    def _job_inputs(self, *, resume: bool) -> dict:
        p = dict(self._params)
        with self._frames_lock:
            resume = resume and len(self._frames) > 0
            offset = self._frames.iterations[-1] if resume else 0
            initial = self._frames.last if resume else None
        return {"params": p, "seeds": list(self._seeds), "offset": offset, "initial": initial,
                "key": self._run_key()}

    def _full_image(self, crop: np.ndarray) -> sitk.Image:
        full = np.zeros(self._geom.shape_zyx, np.uint8)
        full[self._box_slices()] = crop
        return array_to_image(full, reference=self.volume)

    def _evolve(self, job: dict) -> None:
        p, offset = job["params"], job["offset"]
        box = self._box_slices()
        caught: list = []
        t_start = time.perf_counter()
        self._run_t0 = t_start
        try:
            speed = self._speed_image(p)
            initial = self._full_image(job["initial"]) if job["initial"] is not None else None

            def callback(iteration, labels):
                view = sitk.GetArrayViewFromImage(labels)  # labels stays alive during the callback
                crop = np.array(view[box])
                del view
                self._on_frame(offset + int(iteration), crop)
                return not self._stop.is_set()

            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result, report = region_competition(
                    speed, job["seeds"], curvature_weight=p["curvature_weight"],
                    propagation_weight=p["propagation_weight"], n_iter=max(p["n_iter"] - offset, 0),
                    roi=p["roi"], iter_callback=callback, every=p["every"], initial=initial, return_report=True)
        except CTKitError as exc:
            with self._lock:
                self._error = str(exc)
                self._set_state("paused" if len(self._frames) else "idle")
            return
        except Exception as exc:  # noqa: BLE001 - shown, then raised to the thread's caller
            with self._lock:
                self._error = f"{type(exc).__name__}: {exc}"
                self._set_state("paused" if len(self._frames) else "idle")
            raise
        self._warning = "; ".join(str(w.message) for w in caught)
        self.last_update["run_s"] = time.perf_counter() - t_start
        with self._lock:
            self.report = report
            stopped = report.stopped
            if stopped == "callback":
                self._set_state("paused")
            else:
                self._result = result
                self._result_key = job["key"]
                with self._quiet():  # converged before n_iter: the run is complete all the same
                    self._w_progress.value = self._w_progress.max
                self._set_state("done")
        if self._follow:
            with self._frames_lock:
                k, last = len(self._frames) - 1, self._frames.last
            if k >= 0:
                self._show_frame(k, last)  # the last frame at full resolution

    def _on_frame(self, iteration: int, crop: np.ndarray) -> None:
        t0 = time.perf_counter()
        with self._frames_lock:
            added = self._frames.add(iteration, crop)
            k = len(self._frames) - 1
        with self._quiet():
            self._w_progress.value = min(iteration, self._w_progress.max)
            if added:
                self._w_t.max = k
                if self._follow:
                    self._w_t.value = k
        if added:
            if self._follow:
                self._show_frame(k, crop, live=True)
            self._notify("frame", None, (k, iteration))
        self._show_status()
        self.last_update["frame_s"] = time.perf_counter() - t0

    # -- callbacks (any thread) ------------------------------------------------------------------
    def _on_param(self, change) -> None:
        if self._updating:
            return
        key = {self._w_curv: "curvature_weight", self._w_prop: "propagation_weight", self._w_niter: "n_iter",
               self._w_every: "every"}[change["owner"]]
        try:
            self.set_params(**{key: change["new"]})
        except CTKitError as exc:
            with self._quiet():
                change["owner"].value = change["old"]
            self._show_error(exc)

    def _on_range(self, change) -> None:
        if self._updating:
            return
        try:
            self.set_params(lower=change["new"][0], upper=change["new"][1])
        except CTKitError as exc:
            with self._quiet():
                self._hu.set(change["old"])
            self._show_error(exc)

    def _on_t(self, change) -> None:
        if not self._updating:
            self._show_t(int(change["new"]))

    def _on_plane(self, change) -> None:
        if not self._updating:
            self.set_params(plane=change["new"], index=self._n_slices(change["new"]) // 2)

    def _on_slice(self, change) -> None:
        if not self._updating:
            with self._lock:
                self._draw_slice(self._current_crop())

    def _repr_mimebundle_(self, **kwargs):
        return mime_bundle(self, f"SnakeWidget({len(self._seeds)} seeds, state={self._state!r}, "
                                 f"{len(self._frames)} frames)", **kwargs)
