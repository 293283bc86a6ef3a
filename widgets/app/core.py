"""PipelineApp: the whole pipeline in one widget, a tab per stage with its parameters, status and preview."""

from __future__ import annotations

import base64
import functools
import html
import io
import logging
import re
import threading
import time

import numpy as np

from ctkit._progress import legacy_form
from ctkit.errors import CTKitError, ParameterError
from ctkit.pipeline import PARAMS, STAGES, Pipeline, params_from_toml

from .._base.controls import QuietControls, close_all, hidden_while_empty
from .._base.deps import require_ipywidgets
from .._base.scene import Scene
from .fields import Field
from .previews import SliceView, colour, colour_bar_png

__all__ = ["PipelineApp", "STAGE_STEPS"]

log = logging.getLogger(__name__)

#: The pipeline's cached steps of each stage (``surface`` has two: extraction and adjustment).
STAGE_STEPS: dict[str, tuple[str, ...]] = {s: (s,) for s in STAGES}
STAGE_STEPS["surface"] = ("extract", "adjust")

_SLICE_STAGES = ("load", "resample", "segment", "edit")
_3D_STAGES = ("surface", "solid", "mesh", "material", "fe")
_SOURCE_TEXT = {"computed": "computed", "memory": "from memory", "disk": "from the disk cache"}
_STYLES = {
    "surface": {"color": "ivory", "specular": 0.3, "smooth_shading": True},
    "solid": {"scalars": "ctkit_rgb", "rgb": True, "preference": "cell", "smooth_shading": True},
    "mesh": {"color": "#9ecae1", "show_edges": True, "edge_color": "#3b5b7a", "line_width": 0.5},
    "material": {"scalars": "ctkit_rgb", "rgb": True, "preference": "cell"},
    "fe": {"scalars": "ctkit_rgb", "rgb": True, "preference": "point"},
}
_COLOUR_MAPS = {"material": "viridis", "fe": "turbo"}
#: Camera zoom over the default framing (which fits the bounding sphere, leaving wide margins).
_ZOOM = 1.3


def _guarded(method):
    """A widget callback: errors are shown in the app, never raised into the comm handler."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - an observer has nobody to raise to
            self._show_error(exc)
            return None

    return wrapper


# =========================================================================== the app


class PipelineApp(QuietControls):
    """Every stage of a :class:`ctkit.pipeline.Pipeline` in a tab: parameters, run, status, preview.

    One tab per stage (``load`` ... ``fe``) holds a control for each of the
    stage's parameters, generated from :data:`ctkit.pipeline.PARAMS`, a "run
    to here" button, the stage's status (time taken, computed or reused from
    memory or the disk cache, or out of date) and a preview: the CT slice
    for ``load`` and ``resample``, the slice with the label map over it for
    ``segment`` and ``edit``, the surface in 3-D for ``surface``, the mesh
    with its quality table for ``mesh``, the mesh coloured by Young's modulus
    for ``material`` and by von Mises stress, with the stiffness, for ``fe``.

    Parameters
    ----------
    pipeline : ctkit.pipeline.Pipeline, or a source
        The pipeline the app drives (used as it is, not copied), or what a new
        ``Pipeline(source)`` should read: a path, a SimpleITK.Image, a
        :class:`ctkit.data.Phantom`.
    cache_dir : path, optional
        On-disk cache of a new pipeline (only with a source).
    view_size : (int, int)
        Size of the previews in pixels.
    **flat
        Parameters as ``stage__param=value``, set on the pipeline.

    Attributes
    ----------
    pipeline : ctkit.pipeline.Pipeline
        The pipeline; its ``results`` hold each step's
        :class:`~ctkit.pipeline.StepResult` (``source`` says whether it was
        computed or reused).
    widget : ipywidgets.VBox
        The controls, tabs and previews.
    last_run : dict
        The latest run: ``until``, ``seconds`` and ``steps`` (step name ->
        ``{"source", "seconds"}``), or ``error`` when it failed.
    stats : dict
        How many runs, and slice and 3-D preview renders there were.

    Notes
    -----
    The app does not display itself: put it last in a cell. Changing a
    control sets the pipeline parameter at once (an invalid value is marked
    and explained in the app, and the pipeline keeps its last valid value;
    running is refused until it is fixed); nothing runs until a run button
    is pressed. A run reuses every step whose input and upstream parameters
    are unchanged, so changing a late parameter re-runs only the stages from
    there on; previews are redrawn only for steps whose result changed. 3-D
    previews render on the kernel's main thread (see :mod:`widgets._base.scene`).
    Errors from a button or a control show in the app; :meth:`run` called in
    a cell also raises them. The "parameters (TOML)" section exports the
    parameters as TOML (:meth:`ctkit.pipeline.Pipeline.to_toml`), offers them
    as a download, and applies edited TOML back. Exported notebooks show a
    static PNG of the previews (``_repr_mimebundle_``). Until :meth:`close`,
    the app is the pipeline's ``progress`` callback (and calls the one the
    pipeline had).

    Examples
    --------
    >>> from ctkit import data
    >>> from widgets.app import PipelineApp
    >>> ph = data.sphere(radius_mm=6.0, size=(24, 24, 24), spacing=(1.0, 1.0, 1.0), hu=1500, background_hu=40)
    >>> app = PipelineApp(ph, segment__lower=700.0, surface__target_reduction=0.5)
    >>> _ = app.run(until="surface")
    >>> app.set_params(surface__target_reduction=0.7)
    >>> _ = app.run(until="surface")
    >>> [app.pipeline.results[s].source for s in ("segment", "extract", "adjust")]
    ['memory', 'memory', 'computed']
    >>> app.get_params()["surface__target_reduction"]
    0.7
    >>> app.close()
    """

    def __init__(self, pipeline, *, cache_dir=None, view_size=(320, 280), **flat):
        ipw = require_ipywidgets()
        if isinstance(pipeline, Pipeline):
            if cache_dir is not None:
                raise ParameterError("cache_dir is for a new pipeline made from a source; set it on the "
                                     "Pipeline you pass instead")
            self.pipeline = pipeline
        else:
            self.pipeline = Pipeline(pipeline, cache_dir=cache_dir)
        if flat:
            self.pipeline.set_params(**flat)
        self.view_size = (int(view_size[0]), int(view_size[1]))
        self._tls = threading.local()
        self._run_lock = threading.Lock()
        self._lock = threading.RLock()
        self._invalid: dict[str, str] = {}
        self._run_stages: tuple = ()
        self._current_stage: str | None = None
        self._failed: dict[str, str] = {}
        self._shown: dict[str, str] = {}
        self._framed = False
        self.last_run: dict = {}
        self.stats = {"runs": 0, "slice_renders": 0, "renders_3d": 0}
        self._user_progress = self.pipeline.progress
        self.pipeline.progress = self._on_progress

        params = self.pipeline.params
        self._fields: dict[str, Field] = {}
        self._status: dict[str, object] = {}
        self._info: dict[str, object] = {}
        self._run_buttons: dict[str, object] = {}
        self._slices: dict[str, SliceView] = {}
        self._views: dict[str, object] = {}
        self._bars: dict[str, object] = {}
        tabs = []
        for stage in STAGES:
            rows = []
            for name, spec in PARAMS[stage].items():
                f = Field(ipw, stage, name, spec, params[stage][name])
                f.widget.observe(functools.partial(self._on_control, f.key), names="value")
                self._fields[f.key] = f
                rows.append(f.row)
            button = ipw.Button(description="run to here", icon="play", tooltip=f"run the stages up to {stage}",
                                layout=ipw.Layout(width="140px"))
            button.add_class("ctkit-app-run")
            button.add_class(f"ctkit-app-run-{stage}")
            button.on_click(functools.partial(self._on_run_click, stage))
            self._run_buttons[stage] = button
            status = ipw.HTML()
            status.add_class("ctkit-app-status")
            status.add_class(f"ctkit-app-{stage}-status")
            self._status[stage] = status
            info = ipw.HTML()
            info.add_class("ctkit-app-info")
            info.add_class(f"ctkit-app-{stage}-info")
            self._info[stage] = info
            if stage in _SLICE_STAGES:
                sv = SliceView(ipw, stage, max(self.view_size))
                sv.plane.observe(functools.partial(self._on_plane, stage), names="value")
                sv.index.observe(functools.partial(self._on_slice, stage), names="value")
                self._slices[stage] = sv
                preview = sv.widget
            else:
                img = hidden_while_empty(ipw.Image(format="png", width=self.view_size[0], height=self.view_size[1]))
                img.add_class("ctkit-app-view")
                img.add_class(f"ctkit-app-{stage}-view")
                self._views[stage] = img
                parts = [img]
                if stage in _COLOUR_MAPS:
                    bar = hidden_while_empty(ipw.Image(format="png"))
                    bar.add_class(f"ctkit-app-{stage}-colourbar")
                    self._bars[stage] = bar
                    parts.append(bar)
                preview = ipw.VBox(parts)
            controls = ipw.VBox(rows or [ipw.HTML("<i>no parameters</i>")])
            tabs.append(ipw.VBox([controls, ipw.HBox([button, status]), ipw.HBox([preview, info])]))
        self._tabs = ipw.Tab(children=tabs, titles=STAGES)
        self._tabs.add_class("ctkit-app-tabs")

        self._w_run_all = ipw.Button(description="run all", icon="forward", button_style="primary",
                                     layout=ipw.Layout(width="120px"))
        self._w_run_all.add_class("ctkit-app-run-all")
        self._w_run_all.on_click(functools.partial(self._on_run_click, None))
        self._w_progress = ipw.FloatProgress(value=0.0, min=0.0, max=1.0, layout=ipw.Layout(width="260px"))
        self._w_progress.add_class("ctkit-app-progress")
        self._w_message = ipw.HTML()
        self._w_message.add_class("ctkit-app-message")
        self._w_error = ipw.HTML()
        self._w_error.add_class("ctkit-app-error")

        self._w_toml = ipw.Textarea(layout=ipw.Layout(width="640px", height="220px"))
        self._w_toml.add_class("ctkit-app-toml")
        self._w_export = ipw.Button(description="export TOML", icon="download", layout=ipw.Layout(width="140px"))
        self._w_export.add_class("ctkit-app-export")
        self._w_export.on_click(self._on_export)
        self._w_apply_toml = ipw.Button(description="apply TOML", icon="upload", layout=ipw.Layout(width="140px"))
        self._w_apply_toml.add_class("ctkit-app-apply-toml")
        self._w_apply_toml.on_click(self._on_apply_toml)
        self._w_download = ipw.HTML()
        self._w_download.add_class("ctkit-app-download")
        toml_box = ipw.VBox([ipw.HBox([self._w_export, self._w_apply_toml, self._w_download]), self._w_toml])
        self._toml_section = ipw.Accordion(children=[toml_box], titles=("parameters (TOML)",))

        self._scene = Scene(window_size=self.view_size, styles=_STYLES, css_class="ctkit-app-scene")
        self._scene.on_error = self._show_error

        header = ipw.HBox([self._w_run_all, self._w_progress, self._w_message])
        self.widget = ipw.VBox([header, self._w_error, self._tabs, self._toml_section])
        self.widget.add_class("ctkit-app")
        self.refresh()

    # -- parameters ---------------------------------------------------------------------------
    def get_params(self) -> dict:
        """The pipeline's parameters, flat: ``{"stage__param": value}``."""
        return self.pipeline.get_params()

    def set_params(self, **flat) -> None:
        """Set parameters given as ``stage__param=value`` on the pipeline and in the controls.

        Everything is checked before anything changes.

        Raises
        ------
        ctkit.errors.ParameterError
            An unknown stage or parameter, or a bad value; the message names
            it (``surface.target_reduction``).
        """
        self.pipeline.set_params(**flat)
        self._sync_controls(flat)
        self.refresh()

    def to_toml(self) -> str:
        """The current parameters as TOML (:meth:`ctkit.pipeline.Pipeline.to_toml`)."""
        return self.pipeline.to_toml()

    def load_toml(self, text: str) -> None:
        """Set every parameter from TOML text (missing ones take their defaults; validated first)."""
        nested = params_from_toml(text)
        self.set_params(**{f"{s}__{k}": v for s, table in nested.items() for k, v in table.items()})

    @property
    def errors(self) -> dict[str, str]:
        """Controls holding a value the pipeline refused: ``{"stage__param": message}``."""
        return dict(self._invalid)

    # -- results ------------------------------------------------------------------------------
    @property
    def result(self) -> dict:
        """The pipeline's latest outputs (``volume``, ``labels``, ``surface_raw``, ``surface``, ``mesh``,
        ``fe_mesh``), those of the steps that ran; see :meth:`ctkit.pipeline.Pipeline.outputs`."""
        return self.pipeline.outputs()

    def run(self, until: str | None = None) -> dict:
        """Run the pipeline up to and including stage ``until`` (default: all); return its outputs.

        Steps whose input and upstream parameters are unchanged are reused;
        the statuses, progress bar and changed previews follow.

        Raises
        ------
        ctkit.errors.ParameterError
            A control holds a value the pipeline refused (see :attr:`errors`),
            or ``until`` is not a stage.
        ctkit.errors.CTKitError
            A stage failed (also shown in the app), or a run is in progress.
        """
        refused = None
        if until is not None and until not in STAGES:
            refused = ParameterError(f"until={until!r} is not a stage; use one of {', '.join(STAGES)}")
        elif self._invalid:
            key, msg = next(iter(self._invalid.items()))
            refused = ParameterError(f"{msg}; fix {key} before running (the pipeline still holds "
                                     f"{self.pipeline.get_params()[key]!r})")
        elif not self._run_lock.acquire(blocking=False):
            refused = CTKitError("a run is in progress; wait for it to finish")
        if refused is not None:
            self._show_error(refused)
            raise refused
        try:
            return self._run(until)
        finally:
            self._run_lock.release()

    def _run(self, until):
        last = STAGES.index(until) if until is not None else len(STAGES) - 1
        self._run_stages = STAGES[:last + 1]
        self._current_stage = None
        for s in self._run_stages:
            self._failed.pop(s, None)
        buttons = [self._w_run_all, *self._run_buttons.values()]
        for b in buttons:
            b.disabled = True
        self._w_progress.bar_style = ""
        self._w_progress.value = 0.0
        self._w_error.value = ""
        t0 = time.perf_counter()
        try:
            out = self.pipeline.run(until=until)
        except Exception as exc:
            stage = self._current_stage or self._run_stages[0]
            self._failed[stage] = str(exc)
            self._w_progress.bar_style = "danger"
            self.last_run = {"until": until or STAGES[-1], "error": f"{stage}: {exc}",
                             "seconds": time.perf_counter() - t0}
            self.refresh()
            self._show_error(exc, stage=stage)
            raise
        finally:
            for b in buttons:
                b.disabled = False
        seconds = time.perf_counter() - t0
        self.stats["runs"] += 1
        steps = [st for s in self._run_stages for st in STAGE_STEPS[s]]
        self.last_run = {"until": until or STAGES[-1], "seconds": seconds,
                         "steps": {st: {"source": self.pipeline.results[st].source,
                                        "seconds": self.pipeline.results[st].seconds}
                                   for st in steps if st in self.pipeline.results}}
        n_new = sum(1 for v in self.last_run["steps"].values() if v["source"] != "memory")
        self._w_progress.value = 1.0
        self._w_progress.bar_style = "success"
        self._w_message.value = html.escape(f"ran to {until or STAGES[-1]} in {seconds:.2f} s "
                                            f"({n_new} of {len(steps)} steps computed or read from disk)")
        self.refresh()
        self._update_previews()
        return out

    def refresh(self) -> None:
        """Redraw the statuses and stage facts (after changing the pipeline outside the app)."""
        no_input = ""
        try:
            keys = self.pipeline.step_keys()
        except ParameterError as exc:
            keys, no_input = None, str(exc)
        for stage in STAGES:
            if stage in self._failed:
                text = f"<span style='color:#b00'>failed: {html.escape(self._failed[stage])}</span>"
            elif keys is None:
                text = f"<span style='color:#b00'>{html.escape(no_input)}</span>"
            else:
                text = self._status_text(stage, keys)
            self._status[stage].value = text
            self._info[stage].value = self._info_html(stage)

    # -- views --------------------------------------------------------------------------------
    def preview_png(self, stage: str) -> bytes:
        """PNG of the stage's preview as last drawn (empty bytes when there is none)."""
        if stage not in STAGES:
            raise ParameterError(f"stage {stage!r} unknown; use one of {', '.join(STAGES)}")
        img = self._slices[stage].image if stage in self._slices else self._views[stage]
        return bytes(img.value or b"")

    def png(self) -> bytes:
        """One static picture: every stage's preview that has been drawn, captioned with its status."""
        from PIL import Image, ImageDraw

        tiles = []
        for stage in STAGES:
            b = self.preview_png(stage)
            if b:
                im = Image.open(io.BytesIO(b)).convert("RGB")
                scale = min(self.view_size[0] / im.width, self.view_size[1] / im.height)
                im = im.resize((max(1, int(im.width * scale)), max(1, int(im.height * scale))))
                tiles.append((stage, im))
        w, h, cap = self.view_size[0], self.view_size[1], 18
        if not tiles:
            out = Image.new("RGB", (w, 40), "white")
            ImageDraw.Draw(out).text((6, 12), "PipelineApp: no stage has run yet", fill="black")
        else:
            cols = min(4, len(tiles))
            rows = -(-len(tiles) // cols)
            out = Image.new("RGB", (cols * w, rows * (h + cap)), "white")
            draw = ImageDraw.Draw(out)
            for i, (stage, im) in enumerate(tiles):
                x, y = (i % cols) * w, (i // cols) * (h + cap)
                draw.text((x + 4, y + 3), f"{stage}: {self._plain_status(stage)}", fill="black")
                out.paste(im, (x + (w - im.width) // 2, y + cap))
        buf = io.BytesIO()
        out.save(buf, format="PNG")
        return buf.getvalue()

    def close(self) -> None:
        """Free the 3-D plotter, give the pipeline its own progress callback back, close the ipywidgets."""
        self._scene.close()
        if self.pipeline.progress == self._on_progress:
            self.pipeline.progress = self._user_progress
        close_all(self.widget)

    # -- internals: statuses ------------------------------------------------------------------
    def _status_text(self, stage: str, keys: dict) -> str:
        parts = []
        for step in STAGE_STEPS[stage]:
            r = self.pipeline.results.get(step)
            name = f"{step}: " if len(STAGE_STEPS[stage]) > 1 else ""
            if r is None:
                parts.append(f"{name}not run yet")
            elif r.key != keys.get(step):
                parts.append(f"<span style='color:#a60'>{name}parameters changed since the last run: "
                             "run again</span>")
            elif r.source == "computed":
                parts.append(f"{name}computed in {r.seconds:.2f} s")
            else:
                parts.append(f"{name}{_SOURCE_TEXT.get(r.source, r.source)} (computed in {r.seconds:.2f} s)")
        return "; ".join(parts)

    def _plain_status(self, stage: str) -> str:
        return re.sub(r"<[^>]+>", "", html.unescape(self._status[stage].value))

    def _current(self, stage: str):
        """The stage's last step result when it is up to date, else None."""
        r = self.pipeline.results.get(STAGE_STEPS[stage][-1])
        try:
            key = self.pipeline.step_keys()[STAGE_STEPS[stage][-1]]
        except ParameterError:
            return None
        return r if r is not None and r.key == key else None

    def _info_html(self, stage: str) -> str:
        r = self.pipeline.results.get(STAGE_STEPS[stage][-1])
        if r is None:
            return ""
        i = r.info
        lines = []
        if stage == "load":
            lines = [f"size {tuple(i.get('size', ()))} voxels", f"spacing {tuple(i.get('spacing', ()))} mm",
                     f"HU {i.get('hu_min', 0):g} .. {i.get('hu_max', 0):g}"]
        elif stage == "resample":
            lines = [("resampled to " if i.get("resampled") else "kept: ") + f"{tuple(i.get('size', ()))} voxels"]
        elif stage in ("segment", "edit"):
            if stage == "edit":
                lines.append(f"{i.get('n_steps', 0)} edit steps ({i.get('n_edits', 0)} edits)")
            for label, v in (i.get("label_volumes_mm3") or {}).items():
                lines.append(f"label {label}: {v / 1000:.2f} mL")
        elif stage == "surface":
            raw = self.pipeline.results.get("extract")
            if raw is not None:
                lines.append(f"marching cubes: {raw.info.get('n_triangles', 0):,} triangles")
            lines.append(f"adjusted: {i.get('n_triangles', 0):,} triangles")
        elif stage == "mesh":
            lines = [f"{i.get('n_elements', 0):,} elements, {i.get('n_nodes', 0):,} nodes",
                     f"{i.get('n_warnings', 0)} warnings, {i.get('n_errors', 0)} errors (ABAQUS-style limits)"]
            return self._lines(lines) + self._quality_html(i)
        elif stage == "material":
            e = i.get("E_MPa") or {}
            lines = [f"law {i.get('law')}", f"{i.get('n_materials', 0)} materials"]
            if e:
                lines.append(f"E {e['min']:.0f} .. {e['max']:.0f} MPa (median {e['median']:.0f})")
        elif stage == "fe":
            if i.get("status") != "completed":
                lines = [f"{i.get('status', 'not run')}: {i.get('reason', '')}"]
            else:
                lines = [f"stiffness {i.get('stiffness_N_per_mm', float('nan')):.4g} N/mm",
                         f"reaction force {i.get('reaction_force_N', float('nan')):.4g} N at "
                         f"{i.get('displacement_mm', float('nan')):.4g} mm along {i.get('axis', '?')}"]
                vm = self._von_mises(r)
                if vm is not None:
                    lines.append(f"von Mises median {np.median(vm):.3g}, 95% {np.percentile(vm, 95):.3g}, "
                                 f"max {vm.max():.3g} MPa")
        return self._lines(lines)

    @staticmethod
    def _lines(lines) -> str:
        return "<div style='font-size:12px;line-height:1.5'>" + "<br>".join(html.escape(s) for s in lines) + \
            "</div>"

    @staticmethod
    def _quality_html(info: dict) -> str:
        rows = info.get("quality_table") or []
        worst = info.get("quality_worst") or {}
        head = "".join(f"<th style='padding:0 6px'>{h}</th>" for h in
                       ("part", "elements", "warnings", "%", "errors", "%"))
        body = "".join(
            "<tr>" + "".join(f"<td style='padding:0 6px;text-align:right'>{html.escape(str(v))}</td>" for v in
                             (r.get("part"), f"{r.get('elements', 0):,}", r.get("warnings"),
                              f"{r.get('warnings_pct', 0):.3f}", r.get("errors"), f"{r.get('errors_pct', 0):.3f}"))
            + "</tr>" for r in rows)
        extra = "".join(f"<tr><td style='padding:0 6px'>{html.escape(k)}</td>"
                        f"<td style='padding:0 6px;text-align:right'>{v:.4g}</td></tr>"
                        for k, v in worst.items() if isinstance(v, (int, float)))
        return (f"<table class='ctkit-app-quality' style='font-size:12px'><tr>{head}</tr>{body}</table>"
                f"<table style='font-size:12px;margin-top:4px'>{extra}</table>")

    @staticmethod
    def _von_mises(result):
        m = result.outputs.get("fe_mesh")
        if m is None or "von_mises" not in m.point_data:
            return None
        vm = np.asarray(m.point_data["von_mises"], float)
        vm = vm[np.isfinite(vm)]
        return vm if vm.size else None

    # -- internals: previews ------------------------------------------------------------------
    def _update_previews(self) -> None:
        outs = {}
        for stage in _SLICE_STAGES:
            r = self._current(stage)
            if r is None:
                continue
            outs.update(r.outputs)
            volume = outs.get("volume")
            labels = outs.get("labels") if stage in ("segment", "edit") else None
            if volume is not None and self._slices[stage].set_data(r.key, volume, labels):
                self.stats["slice_renders"] += 1
        if any(self._current(s) is not None and self._shown.get(s) != self._current(s).key for s in _3D_STAGES):
            self._scene.submit(self._render_3d_job)

    def _meshes(self, stage: str, result) -> tuple[dict, tuple | None]:
        """The meshes the 3-D view shows for ``stage`` (others hidden) and its colour scale."""
        meshes = {s: None for s in _3D_STAGES}
        scale = None
        if stage == "surface":
            meshes["surface"] = result.outputs["surface"]
        elif stage == "solid":
            model = result.outputs.get("solid")
            if model is not None:  # the patches, each its own colour: the layout on the bone
                skin = model.tessellate(samples=4)
                pid = np.asarray(skin.cell_data["patch"], float)
                skin.cell_data["ctkit_rgb"] = colour((pid * 0.618034) % 1.0, "tab20", 0.0, 1.0)
                meshes["solid"] = skin
            elif self._current("surface") is not None:  # skipped or refused: the surface, plain ivory
                skin = self._current("surface").outputs["surface"].copy()
                skin.cell_data["ctkit_rgb"] = np.tile(np.array([255, 255, 240], np.uint8), (skin.n_cells, 1))
                meshes["solid"] = skin
        elif stage == "mesh":
            meshes["mesh"] = result.outputs["mesh"].extract_surface(algorithm="dataset_surface")
        elif stage == "material":
            surf = result.outputs["mesh"].extract_surface(algorithm="dataset_surface")
            e = np.asarray(surf.cell_data["E"], float)
            lo, hi = float(np.min(e)), float(np.max(e))
            surf.cell_data["ctkit_rgb"] = colour(e, _COLOUR_MAPS["material"], lo, hi)
            meshes["material"] = surf
            scale = (lo, hi, "Young's modulus E (MPa)")
        elif stage == "fe":
            m = result.outputs.get("fe_mesh")
            vm = self._von_mises(result)
            if m is not None and vm is not None:
                surf = m.extract_surface(algorithm="dataset_surface")
                v = np.asarray(surf.point_data["von_mises"], float)
                hi = float(np.percentile(vm, 95))
                surf.point_data["ctkit_rgb"] = colour(v, _COLOUR_MAPS["fe"], 0.0, hi)
                meshes["fe"] = surf
                scale = (0.0, hi, "von Mises stress (MPa), to the 95th percentile")
        return meshes, scale

    def _render_3d_job(self) -> None:
        """Render the 3-D previews whose result changed (on the main thread; the latest state)."""
        for stage in _3D_STAGES:
            r = self._current(stage)
            if r is None or self._shown.get(stage) == r.key:
                continue
            meshes, scale = self._meshes(stage, r)
            shown = [m for m in meshes.values() if m is not None and m.n_points]
            if not shown:
                self._views[stage].value = b""
                self._shown[stage] = r.key
                continue
            if stage == "surface" or not self._framed:
                self._scene.plotter  # noqa: B018 - made first, so that the framing below is the last word
                self._scene.set_bounds(shown[0].bounds)
                self._scene.plotter.camera.zoom(_ZOOM)
                self._framed = True
            png = self._scene.update(meshes)
            self._views[stage].value = png
            if stage in self._bars and scale is not None:
                self._bars[stage].value = colour_bar_png(_COLOUR_MAPS[stage], scale[0], scale[1], scale[2],
                                                          self.view_size[0])
            self._shown[stage] = r.key
            self.stats["renders_3d"] += 1

    # -- internals: errors, controls ----------------------------------------------------------
    def _show_error(self, exc: BaseException | None, *, stage: str | None = None) -> None:
        if exc is None:
            self._w_error.value = ""
            return
        where = f"{stage}: " if stage else ""
        self._w_error.value = (f"<div style='color:#b00;font-weight:bold'>{html.escape(where + str(exc))}</div>")
        if not isinstance(exc, CTKitError):
            log.error("PipelineApp: %s", exc, exc_info=exc)

    def _sync_controls(self, keys=None) -> None:
        flat = self.pipeline.get_params()
        with self._lock, self._quiet():
            for key, f in self._fields.items():
                if keys is None or key in keys or key in self._invalid:
                    f.set(flat[key])
                    f.mark(True)
                    self._invalid.pop(key, None)
        if not self._invalid:
            self._w_error.value = ""

    def _on_progress(self, fraction: float, message: str):
        # ctkit's protocol: fraction over the run's stages, the message names the stage
        self._current_stage = self.pipeline.current_stage
        self._w_progress.value = min(1.0, float(fraction))
        self._w_message.value = html.escape(message)
        user = self._user_progress
        if user is None:
            return None
        if legacy_form(user):  # the older progress(stage, fraction in the stage, message)
            stages = self._run_stages or STAGES
            stage = self._current_stage
            i = stages.index(stage) if stage in stages else 0
            user(stage, min(1.0, max(0.0, float(fraction) * len(stages) - i)), message)
            return None
        return user(fraction, message)  # False stops the run

    # -- callbacks (any thread) ------------------------------------------------------------------
    @_guarded
    def _on_control(self, key: str, change) -> None:
        if self._updating:
            return
        f = self._fields[key]
        try:
            value = f.get()
            self.pipeline.set_params(**{key: value})
        except ParameterError as exc:
            self._invalid[key] = str(exc)
            f.mark(False)
            self._show_error(exc)
            self.refresh()
            return
        f.mark(True)
        self._invalid.pop(key, None)
        if self._invalid:
            self._show_error(ParameterError(next(iter(self._invalid.values()))))
        else:
            self._w_error.value = ""
        self.refresh()

    def _on_run_click(self, until, _button) -> None:
        try:
            self.run(until)
        except Exception:  # noqa: BLE001 - run() has shown it in the app
            pass

    @_guarded
    def _on_plane(self, stage: str, change) -> None:
        sv = self._slices[stage]
        with self._quiet():
            sv.set_plane(change["new"])
        sv.draw()
        self.stats["slice_renders"] += 1

    @_guarded
    def _on_slice(self, stage: str, change) -> None:
        if self._updating:
            return
        self._slices[stage].draw()
        self.stats["slice_renders"] += 1

    @_guarded
    def _on_export(self, _button) -> None:
        text = self.to_toml()
        self._w_toml.value = text
        b64 = base64.b64encode(text.encode("utf-8")).decode("ascii")
        self._w_download.value = (f"<a download='params.toml' href='data:application/toml;base64,{b64}' "
                                  "style='line-height:28px'>download params.toml</a>")

    @_guarded
    def _on_apply_toml(self, _button) -> None:
        self.load_toml(self._w_toml.value)
        self._w_message.value = "parameters set from the TOML text"

    def _repr_mimebundle_(self, **kwargs):
        bundle = self.widget._repr_mimebundle_(**kwargs) or {}
        bundle["image/png"] = base64.b64encode(self.png()).decode("ascii")
        ran = [s for s in STAGES if self._current(s) is not None]
        bundle["text/plain"] = f"PipelineApp(stages up to date: {', '.join(ran) or 'none'})"
        return bundle
