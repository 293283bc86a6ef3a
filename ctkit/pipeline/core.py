"""The :class:`Pipeline`: named, cached stages from a CT volume to an FE model."""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import tempfile
import time
import weakref
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import SimpleITK as sitk

from .._atomic import atomic_path, check_not_input
from .._version import __version__
from ..convert import image_to_array
from .._progress import check_progress, legacy_form, stops
from ..errors import Cancelled, CTKitError, ParameterError
from .cache import DiskCache, StepResult, jsonable
from .params import PARAMS, STAGES, check_value, copy_value, unknown_name, validate_params
from .provenance import (input_fingerprint, input_paths, max_rss_mb, package_versions, platform_info, read_hwm_kb,
                         reset_hwm, thread_settings)
from .steps import NONDETERMINISTIC, SIDE_STEPS, STEPS
from .toml import params_from_toml, params_to_toml, text_of

__all__ = ["Pipeline"]


class _Context:
    def __init__(self, pipeline: "Pipeline"):
        self.source = pipeline._source
        self.edit_log = pipeline._edit_log
        self._pl = pipeline

    def workdir(self, name: str) -> Path:
        return self._pl._workdir(name)


class Pipeline:
    """CT volume to FE model in named, cached stages.

    Parameters
    ----------
    source : path, list of paths or SimpleITK.Image, optional
        What the ``load`` stage reads (a DICOM folder, NIfTI/MHA/NRRD/.inv3
        file, image stack) or an image already in memory (not modified; do
        not modify it while the pipeline holds it). Set later with
        :meth:`set_source`.
    params : dict, optional
        Nested parameters ``{stage: {name: value}}`` (e.g. from a TOML file).
    cache_dir : path, optional
        On-disk cache folder; without it results are kept in memory only.
    progress : callable, optional
        ``progress(fraction, message)``, ctkit's protocol: ``fraction`` goes
        from 0 to 1 over the stages of a :meth:`run` (the stages up to
        ``until``, reused ones included), ``message`` starts with the stage's
        name (``"segment: snake iteration 50"``; the stage is also
        :attr:`current_stage`). Returning ``False`` stops the run with
        :class:`ctkit.errors.Cancelled` (the stages done before are kept). A
        callback that requires three positional parameters gets the older
        form ``progress(stage, fraction_in_stage, message)`` and cannot stop
        the run (kept for existing callers). Can be set later as the
        :attr:`progress` attribute.
    **flat
        Parameters as ``stage__param=value`` (they override ``params``).

    Examples
    --------
    >>> from ctkit import data
    >>> ph = data.sphere(radius_mm=6.0, size=(24, 24, 24), spacing=(1.0, 1.0, 1.0), hu=1500, background_hu=40)
    >>> pl = Pipeline(ph.image, segment__lower=700.0, surface__target_reduction=0.5)
    >>> res = pl.run(until="surface")
    >>> pl.results["adjust"].source, pl.get_params()["surface__target_reduction"]
    ('computed', 0.5)
    >>> _ = pl.set_params(surface__target_reduction=0.7)  # returns the pipeline, for chaining
    >>> _ = pl.run(until="surface")
    >>> [pl.results[s].source for s in ("load", "segment", "extract", "adjust")]
    ['memory', 'memory', 'memory', 'computed']
    """

    def __init__(self, source=None, *, params: Mapping | None = None, cache_dir=None,
                 progress: Callable[[float, str], object] | None = None, **flat):
        self._params = validate_params(params or {})
        self._source = None
        self._fingerprint = None
        self._edit_log = None
        self._edit_log_sha = None
        self._edit_log_file = None
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        #: Folder for the files of child programs (fTetWild, ccx), kept after the run; default
        #: ``cache_dir/work``, or a temporary folder removed with the pipeline when there is no cache.
        self.work_dir: Path | None = None
        self.progress = check_progress(progress, "Pipeline")
        #: The stage running now (None outside :meth:`run`), for a ``progress`` callback.
        self.current_stage: str | None = None
        self._span = len(STAGES)
        self._stop_asked = False
        #: The latest result of each step, by step name (``surface`` has ``extract`` and ``adjust``).
        self.results: dict[str, StepResult] = {}
        self._run_record: dict = {}
        self._tmp_workdir = None
        if source is not None:
            self.set_source(source)
        if flat:
            self.set_params(**flat)
        self._load_edit_log()

    # ------------------------------------------------------------------ parameters
    @property
    def params(self) -> dict[str, dict[str, Any]]:
        """Nested parameters ``{stage: {name: value}}`` (a copy)."""
        return json.loads(json.dumps(self._params))

    def get_params(self) -> dict[str, Any]:
        """Flat parameters ``{"stage__param": value}``."""
        return {f"{s}__{k}": copy_value(v) for s in STAGES for k, v in self._params[s].items()}

    def set_params(self, **flat) -> "Pipeline":
        """Change parameters given as ``stage__param=value``; returns the pipeline."""
        new = self.params
        for key, value in flat.items():
            stage, sep, name = key.partition("__")
            if not sep:
                raise ParameterError(f"parameter {key!r}: address parameters as stage__param, e.g. "
                                     "surface__target_reduction")
            if stage not in PARAMS:
                raise unknown_name("stage", stage, STAGES)
            if name not in PARAMS[stage]:
                raise unknown_name(f"parameter of stage {stage!r}", name, PARAMS[stage])
            new[stage][name] = check_value(stage, name, value)
        old = self._params
        self._params = new
        if "edit__log" in flat:
            try:
                self._load_edit_log()
            except CTKitError:
                self._params = old  # a log that cannot be read changes nothing
                raise
        return self

    def set_source(self, source) -> "Pipeline":
        """Set the input (path, list of paths or SimpleITK.Image); its hash is taken now."""
        if hasattr(source, "image") and isinstance(getattr(source, "image"), sitk.Image):
            source = source.image  # a ctkit.data.Phantom
        self._fingerprint = input_fingerprint(source)
        self._source = source if isinstance(source, (sitk.Image, list, tuple)) else Path(source)
        return self

    def set_edit_log(self, log) -> "Pipeline":
        """Use an edit log (an ``EditLog``, its ``to_dict()``, or a JSON path) for the ``edit`` stage."""
        if log is None:
            self._edit_log = self._edit_log_sha = self._edit_log_file = None
            self._params["edit"]["log"] = None
            return self
        if isinstance(log, (str, os.PathLike)):
            self._params["edit"]["log"] = str(log)
            self._load_edit_log()
            return self
        d = log.to_dict() if hasattr(log, "to_dict") else dict(log)
        from ..segment import EditLog

        EditLog.from_dict(d)  # its schema, checked now: before any work
        self._edit_log = json.loads(json.dumps(d))
        self._edit_log_sha = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
        self._edit_log_file = None
        return self

    def _load_edit_log(self) -> None:
        path = self._params["edit"]["log"]
        if path is None:
            return
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParameterError(f"edit.log: {p} does not exist; give the path of a JSON edit log") from None
        except (OSError, ValueError) as exc:
            raise ParameterError(f"edit.log: {p} is not a JSON edit log ({exc})") from None
        from ..segment import EditLog

        EditLog.from_dict(d, source=f"edit.log {p}")  # its schema, checked now: before any work
        self._edit_log = d
        self._edit_log_sha = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
        self._edit_log_file = {"name": p.name, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}

    def _recorded_params(self) -> dict:
        """The parameters as provenance and reports record them: a file by its name, never its folder."""
        params = json.loads(json.dumps(self._params))
        if params["edit"].get("log") is not None:
            params["edit"]["log"] = Path(params["edit"]["log"]).name
        return params

    # ------------------------------------------------------------------ files
    def to_toml(self) -> str:
        """The parameters as TOML (a ``[stage]`` table each; ``None`` values left out)."""
        return params_to_toml(self._params, header=f"ctkit {__version__} pipeline parameters")

    def to_json(self) -> str:
        """The parameters as JSON (``None`` kept as null)."""
        return json.dumps(self._params, indent=2)

    @classmethod
    def from_toml(cls, text_or_path, **kwargs) -> "Pipeline":
        """A pipeline with the parameters of TOML text or a ``.toml`` file (validated)."""
        text, source = text_of(text_or_path, ".toml")
        return cls(params=params_from_toml(text, source=source), **kwargs)

    @classmethod
    def from_json(cls, text_or_path, **kwargs) -> "Pipeline":
        """A pipeline with the parameters of JSON text or a ``.json`` file (validated)."""
        text, source = text_of(text_or_path, ".json")
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ParameterError(f"{source}: not valid JSON ({exc})") from None
        try:
            return cls(params=validate_params(data), **kwargs)
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None

    # ------------------------------------------------------------------ keys
    def _root_key(self) -> str:
        if self._fingerprint is None:
            raise ParameterError("the pipeline has no input; pass source= or call set_source(path)")
        return hashlib.sha256(f"ctkit {__version__}|{self._fingerprint['sha256']}".encode()).hexdigest()

    def step_keys(self) -> dict[str, str]:
        """The cache key of every step for the current input and parameters."""
        key = self._root_key()
        keys = {}
        for stage, step, names, _ in STEPS:
            sub = {n: self._params[stage][n] for n in names}
            if stage == "edit":
                sub = {"log_sha256": self._edit_log_sha}
            blob = json.dumps([key, stage, step, sub], sort_keys=True)
            if step in SIDE_STEPS:  # nothing downstream reads it: the chain goes on from its input
                keys[step] = hashlib.sha256(blob.encode()).hexdigest()
                continue
            key = hashlib.sha256(blob.encode()).hexdigest()
            keys[step] = key
        return keys

    # ------------------------------------------------------------------ running
    def _workdir(self, name: str) -> Path:
        if self.work_dir is not None:
            base = Path(self.work_dir)
        elif self.cache_dir is not None:
            base = self.cache_dir / "work"
        else:
            if self._tmp_workdir is None:
                # removed when the pipeline is garbage-collected or the interpreter exits
                self._tmp_workdir = Path(tempfile.mkdtemp(prefix="ctkit-pipeline-"))
                weakref.finalize(self, shutil.rmtree, str(self._tmp_workdir), True)
            base = self._tmp_workdir
        d = base / name
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        return d

    def _say(self, stage: str, step: str, fraction: float, message: str):
        """Report ``fraction`` (0..1) of ``step`` of ``stage``; the callback's answer (False: stop)."""
        self.current_stage = stage
        progress = self.progress
        if progress is None:
            return None
        check_progress(progress, "Pipeline")
        fraction = min(1.0, max(0.0, float(fraction)))
        if legacy_form(progress):
            progress(stage, fraction, message)
            return None
        text = message if message.startswith(f"{stage}:") else f"{stage}: {message}"
        steps = [name for st, name, _, _ in STEPS if st == stage]  # a stage's steps share its part of the run
        in_stage = (steps.index(step) + fraction) / len(steps)
        answer = progress((STAGES.index(stage) + in_stage) / self._span, text)
        if stops(answer):
            self._stop_asked = True
        return answer

    def _stopped(self, stage: str, where: str) -> Cancelled:
        self._stop_asked = False
        return Cancelled(f"the pipeline was stopped by the progress callback {where} stage {stage}; the stages "
                         "before it are kept (run again to go on)")

    def run(self, until: str | None = None) -> dict:
        """Run the stages up to and including ``until`` (default: all); return the outputs.

        Each step is reused from memory or the disk cache when its key is
        unchanged. Returns a dict of the latest outputs (``volume``,
        ``labels``, ``surface_raw``, ``surface``, ``mesh``, ``fe_mesh``...).
        """
        if until is not None and until not in STAGES:
            raise unknown_name("stage", str(until), STAGES)
        last = STAGES.index(until) if until is not None else len(STAGES) - 1
        self._span = last + 1
        self._stop_asked = False
        keys = self.step_keys()
        ctx = _Context(self)
        disk = DiskCache(self.cache_dir) if self.cache_dir is not None else None
        state: dict = {}
        started = datetime.now(timezone.utc)
        ran = []
        for stage, step, names, func in STEPS:
            if STAGES.index(stage) > last:
                break
            key = keys[step]
            held = self.results.get(step)
            if held is not None and held.key == key:
                held.source = "memory"
                result = held
            else:
                result = disk.load(stage, step, key) if disk is not None else None
                if result is None:
                    if stops(self._say(stage, step, 0.0, f"{stage}: {step}")):
                        raise self._stopped(stage, "before")
                    p = {n: self._params[stage][n] for n in names}
                    reset_hwm()
                    t0 = time.perf_counter()
                    try:
                        outputs, info = func(ctx, state, p, lambda f, m, s=stage, t=step: self._say(s, t, f, m))
                    except Cancelled:
                        self._stop_asked = False
                        raise
                    except CTKitError:
                        raise
                    except Exception as exc:
                        raise CTKitError(f"stage {stage} ({step}) failed: {type(exc).__name__}: {exc}") from exc
                    if self._stop_asked:  # the step ran on (its library call does not stop); drop its result
                        raise self._stopped(stage, "in")
                    seconds = time.perf_counter() - t0
                    hwm = read_hwm_kb()
                    peak = hwm / 1024.0 if hwm is not None else max_rss_mb()
                    result = StepResult(stage, step, key, outputs, jsonable(info), "computed", seconds, peak)
                    if disk is not None:
                        disk.save(result)
                self.results[step] = result
            if stops(self._say(stage, step, 1.0, f"{stage}: {step} ({result.source})")):
                raise self._stopped(stage, "after")
            state.update(result.outputs)
            ran.append(step)
        for step in list(self.results):
            if step not in ran and self.results[step].key != keys.get(step):
                del self.results[step]  # stale downstream results
        self.current_stage = None
        self._run_record = {"started_utc": started.isoformat(timespec="seconds"),
                            "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                            "until": until or STAGES[-1], "steps": ran,
                            "peak_rss_mb_process": max_rss_mb(),
                            "peak_rss_mb_children": max_rss_mb(resource.RUSAGE_CHILDREN)}
        return state

    def outputs(self) -> dict:
        """The latest outputs of the steps that ran, merged in stage order."""
        state = {}
        for _, step, _, _ in STEPS:
            if step in self.results:
                state.update(self.results[step].outputs)
        return state

    # ------------------------------------------------------------------ provenance
    def provenance(self) -> dict:
        """Everything needed to trust and repeat the last run (plain data, no patient fields)."""
        from ..volume import summarize

        fp = dict(self._fingerprint or {})
        out = self.outputs()
        summary = None
        if "volume" in self.results.get("load", StepResult("", "", "", {}, {})).outputs:
            summary = summarize(self.results["load"].outputs["volume"]).to_dict()
            summary.get("metadata", {}).pop("SeriesInstanceUID", None)
        steps = []
        for stage, step, _, _ in STEPS:
            r = self.results.get(step)
            if r is None:
                continue
            steps.append({"stage": stage, "step": step, "key": r.key, "source": r.source,
                          "seconds": round(r.seconds, 4), "peak_mb": None if r.peak_mb is None else round(r.peak_mb, 1),
                          "info": r.info})
        counts = {}
        if "mesh" in out:
            counts = {"n_elements": int(out["mesh"].n_cells), "n_nodes": int(out["mesh"].n_points)}
        if "surface" in out:
            counts["n_triangles"] = int(out["surface"].n_cells)
        if "solid" in out:
            counts["n_patches"] = int(out["solid"].n_patches)
        return jsonable({
            "ctkit": __version__,
            "input": fp,
            "input_summary": summary,
            "params": self._recorded_params(),
            "edit_log": self._edit_log,
            "edit_log_file": self._edit_log_file if self._params["edit"].get("log") is not None else None,
            "packages": package_versions(),
            "platform": platform_info(),
            "threads": thread_settings(),
            "run": self._run_record,
            "steps": steps,
            "counts": counts,
            "nondeterministic": {k: v for k, v in NONDETERMINISTIC.items() if k in {s["stage"] for s in steps}},
            "memory_note": "peak_mb: peak resident memory of this process during the step (Linux VmHWM reset "
                           "before each step); fTetWild and ccx run as child processes, whose peak is "
                           "run.peak_rss_mb_children",
        })

    # ------------------------------------------------------------------ outputs
    def save(self, out_dir, *, report: bool = True) -> dict[str, Path]:
        """Write the run's files to ``out_dir`` atomically (never over the input); return them by name.

        Files: ``params.toml``, ``params.json``, ``provenance.json``,
        ``labels.nrrd``, ``surface.stl``, ``surface.vtp``, ``surface_raw.vtp``,
        ``model.step`` (the solid model, when the solid stage ran),
        ``mesh.vtu``, ``mesh.inp`` (with materials when the material stage ran),
        ``fe.json`` and ``fe.vtu`` (when the fe stage ran), ``report_data.npz``
        (mid-plane slices and histograms for the report) and ``report.html``.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        inputs = input_paths(self._source) if self._source is not None else []
        written: dict[str, Path] = {}

        def target(name):
            return check_not_input(out / name, inputs)

        def text(name, body):
            p = target(name)
            with atomic_path(p) as tmp:
                tmp.write_text(body, encoding="utf-8")
            written[name] = p

        outs = self.outputs()
        text("params.toml", self.to_toml())
        text("params.json", self.to_json())
        if "labels" in outs:
            p = target("labels.nrrd")
            with atomic_path(p) as tmp:
                sitk.WriteImage(outs["labels"], str(tmp), True)
            written["labels.nrrd"] = p
        from .. import surface as ctsurf

        if "surface" in outs:
            for name in ("surface.vtp", "surface.stl"):
                try:
                    written[name] = ctsurf.write_surface(outs["surface"], target(name), overwrite=True)
                except CTKitError:
                    if name.endswith(".stl"):
                        continue  # an open surface has no STL; the VTP holds it
                    raise
        if "surface_raw" in outs:
            written["surface_raw.vtp"] = ctsurf.write_surface(outs["surface_raw"], target("surface_raw.vtp"),
                                                               overwrite=True)
        if "mesh" in outs:
            from ..export import write_mesh

            written["mesh.vtu"] = write_mesh(outs["mesh"], target("mesh.vtu"), overwrite=True)
            written["mesh.inp"] = write_mesh(outs["mesh"], target("mesh.inp"), overwrite=True,
                                             heading="ctkit pipeline: tetrahedral mesh with CT-based materials")
        if "solid" in outs:
            from ..solid import write_step

            written["model.step"] = write_step(outs["solid"], target("model.step"))  # atomic
        fe_info = self.results["fe"].info if "fe" in self.results else None
        if fe_info is not None:
            text("fe.json", json.dumps(fe_info, indent=2))
            if "fe_mesh" in outs:
                from ..export import write_mesh

                written["fe.vtu"] = write_mesh(outs["fe_mesh"], target("fe.vtu"), overwrite=True)
        if "volume" in outs:
            p = target("report_data.npz")
            with atomic_path(p) as tmp:
                with open(tmp, "wb") as fh:
                    arrays = _report_arrays(outs["volume"], outs.get("labels"))
                    if "snake_evolution" in outs:
                        seg_info = self.results["segment"].info["snake_evolution"]
                        k = seg_info["z_index"]
                        arrays["snake_frames"] = outs["snake_evolution"]
                        arrays["snake_iterations"] = np.asarray(seg_info["iterations"], np.int64)
                        arrays["snake_ct"] = image_to_array(outs["volume"], copy=False)[k].astype(np.int16)
                        sp = outs["volume"].GetSpacing()
                        arrays["snake_aspect"] = np.float64(sp[1] / sp[0])
                    np.savez_compressed(fh, **arrays)
            written["report_data.npz"] = p
        text("provenance.json", json.dumps(self.provenance(), indent=2))
        if report:
            from ..report import write_report

            written["report.html"] = write_report(out, target("report.html"))
        return written


def _report_arrays(volume: sitk.Image, labels: sitk.Image | None) -> dict:
    """Mid-plane slices, pixel aspects and an HU histogram: what the report draws from."""
    from ..render import orientation_labels, slice_planes

    planes = slice_planes(volume)  # in radiological orientation, as the direction matrix says
    arrays = {}
    for name, (img, aspect) in planes.items():
        arrays[f"ct_{name}"] = np.asarray(img, np.int16)
        arrays[f"aspect_{name}"] = np.float64(aspect)
        letters = orientation_labels(volume.GetDirection(), name)
        arrays[f"letters_{name}"] = np.array([letters[side] for side in ("left", "right", "top", "bottom")])
    if labels is not None:
        for name, (img, _) in slice_planes(labels).items():
            arrays[f"labels_{name}"] = np.asarray(img, np.uint16)
    arr = image_to_array(volume, copy=False)
    counts, edges = np.histogram(np.asarray(arr), bins=128, range=(-1100.0, 3100.0))
    del arr
    arrays["hu_counts"] = counts
    arrays["hu_edges"] = edges
    return arrays
