"""One reproducible run from a CT volume to a finite element model.

A :class:`Pipeline` chains the stages ``load``, ``resample``, ``segment``,
``edit``, ``surface``, ``mesh``, ``material`` and ``fe``. Its parameters are
plain data addressed as ``stage__param`` (as in scikit-learn)::

    pl = Pipeline("ct_folder/", surface__target_reduction=0.8)
    pl.run(until="surface")
    pl.set_params(surface__target_reduction=0.6)
    pl.run(until="surface")          # re-runs only the surface adjustment

Caching
-------
Every step's result is keyed by a hash of the input and of every parameter
upstream of it (and of the ctkit version). A run reuses the result a step
kept in memory when its key has not changed, else the one in the on-disk
cache (``cache_dir``) when there is one, else computes it. The ``surface``
stage has two cached steps, extraction (marching cubes) and adjustment
(smoothing, decimation), so changing a decimation parameter re-runs the
adjustment and what follows, not the extraction. Cache entries are written
to a temporary folder and renamed into place, so an interrupted run leaves
complete entries only and the next run resumes from them.

Parameters as files
-------------------
:meth:`Pipeline.to_toml` / :meth:`Pipeline.from_toml` and
:meth:`Pipeline.to_json` / :meth:`Pipeline.from_json` round-trip the
parameters exactly. Loading validates every key and value; an error names
the key (``surface.target_reduction``). Parameters whose default is ``None``
are left out of TOML files (TOML has no null).

Provenance
----------
:meth:`Pipeline.provenance` records the input's file hashes (never names or
patient fields), every parameter, the edit log, package versions, the
platform, thread settings, each step's time, peak memory, element counts and
where its result came from, and the factors that make runs differ (fTetWild's
element count varies by about +-7 % between runs on the same input).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
import weakref
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import SimpleITK as sitk

from ._atomic import atomic_path, check_not_input
from ._version import __version__
from .errors import CTKitError, InputError, ParameterError

__all__ = [
    "STAGES",
    "PARAMS",
    "Param",
    "Pipeline",
    "StepResult",
    "default_params",
    "validate_params",
    "params_to_toml",
    "params_from_toml",
    "input_fingerprint",
    "DEMO_PARAMS",
]

#: Stage names, in order.
STAGES = ("load", "resample", "segment", "edit", "surface", "mesh", "material", "fe")

_CACHE_FORMAT = 1


# =========================================================================== parameters


@dataclass(frozen=True)
class Param:
    """One pipeline parameter: its default, kind and limits.

    ``kind`` is ``"float"``, ``"int"``, ``"bool"``, ``"str"``, ``"choice"``
    (one of ``choices``), ``"floats"`` (a list of ``length`` numbers) or
    ``"spheres"`` (a list of ``[x, y, z, radius]`` in mm). ``None`` is
    allowed only where the default is ``None``.
    """

    default: Any
    kind: str
    help: str
    choices: tuple = ()
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    length: int | None = None

    @property
    def nullable(self) -> bool:
        return self.default is None


def _laws() -> tuple[str, ...]:
    from .material import LAWS

    return tuple(LAWS)


#: Every parameter: stage -> name -> Param.
PARAMS: dict[str, dict[str, Param]] = {
    "load": {
        "series_uid": Param(None, "str", "DICOM series to read (default: the one with most slices)"),
        "spacing": Param(None, "floats", "voxel size (x, y, z) in mm, for 2-D image stacks", length=3, lo=0,
                         lo_open=True),
    },
    "resample": {
        "factor": Param(1.0, "float", "z-upsampling factor (1: keep the slices)", lo=0, lo_open=True),
        "method": Param("linear", "choice", "interpolation between slices", choices=("linear", "bspline", "nearest")),
    },
    "segment": {
        "method": Param("threshold", "choice", "threshold (HU window + clean-up) or snake (region competition "
                        "from seeds)", choices=("threshold", "snake")),
        "lower": Param(226.0, "float", "lower HU bound (threshold) or speed-image bound (snake)"),
        "upper": Param(3071.0, "float", "upper HU bound"),
        "close_mm": Param(0.0, "float", "closing radius in mm before filling (0: none)", lo=0),
        "fill": Param("3d", "choice", "fill enclosed cavities", choices=("3d", "slice", "none")),
        "largest": Param(True, "bool", "keep the largest connected component only"),
        "seeds": Param([], "spheres", "seed spheres [x, y, z, radius] in mm (snake)"),
        "smoothness": Param(50.0, "float", "snake: width of the intensity transition, HU", lo=0, lo_open=True),
        "curvature_weight": Param(0.2, "float", "snake: curvature weight", lo=0),
        "propagation_weight": Param(1.0, "float", "snake: propagation weight", lo=0),
        "n_iter": Param(2000, "int", "snake: iteration limit", lo=1),
    },
    "edit": {
        "log": Param(None, "str", "JSON edit log (ctkit.segment.EditLog) replayed on the volume; it replaces "
                     "the segmentation"),
    },
    "surface": {
        "label": Param(1, "int", "label to extract", lo=1),
        "sigma_mm": Param(0.0, "float", "Gaussian blur of the mask before extraction, mm (0: none)", lo=0),
        "clear_border": Param(True, "bool", "clear the label on the volume's outer voxel layer, so that the "
                              "surface and the mesh stay inside the CT the materials are sampled from"),
        "min_component_mm3": Param(1.0, "float", "drop surface components smaller than this, mm^3 (0: keep)",
                                   lo=0),
        "smooth_iter": Param(50, "int", "windowed-sinc iterations before decimation (0: none)", lo=0),
        "pass_band": Param(0.02, "float", "windowed-sinc pass band before decimation", lo=0, lo_open=True, hi=2),
        "target_reduction": Param(0.8, "float", "fraction of triangles removed by decimation (0: none)", lo=0,
                                  hi=0.999),
        "final_smooth_iter": Param(10, "int", "windowed-sinc iterations after decimation (0: none)", lo=0),
        "final_pass_band": Param(0.1, "float", "windowed-sinc pass band after decimation", lo=0, lo_open=True, hi=2),
    },
    "mesh": {
        "quality": Param("fast", "choice", "fTetWild preset", choices=("fast", "default")),
        "edge_length": Param(None, "float", "ideal element edge length, mm (default: the preset's)", lo=0,
                             lo_open=True),
        "epsilon": Param(None, "float", "envelope: largest distance of the mesh boundary from the surface, mm",
                         lo=0, lo_open=True),
        "target_elements": Param(None, "int", "aim at this many elements instead of an edge length", lo=1),
        "num_threads": Param(None, "int", "fTetWild threads (default: all cores)", lo=1),
    },
    "material": {
        "law": Param("morgan2003_vertebra", "choice", "density-modulus law (ctkit.material.LAWS)",
                     choices=()),  # filled lazily from LAWS
        "method": Param("E-integral", "choice", "how an element's modulus is formed",
                        choices=("E-integral", "HU-mean", "density-mean")),
        "slope": Param(0.001, "float", "calibration: g/cm^3 per HU", lo=0, lo_open=True),
        "intercept": Param(0.0, "float", "calibration: g/cm^3 at 0 HU"),
        "density": Param("qct", "choice", "density the calibration gives", choices=("qct", "ash", "apparent")),
        "gap": Param(250.0, "float", "bin moduli into materials this far apart, MPa (Bonemat's gap value)",
                     lo=0, lo_open=True),
    },
    "fe": {
        "enabled": Param(True, "bool", "run the compression test (needs CalculiX' ccx)"),
        "strain": Param(0.01, "float", "compression: top displaced by this fraction of the height", lo=0,
                        lo_open=True, hi=0.5),
        "axis": Param("z", "choice", "loading axis", choices=("x", "y", "z")),
        "band_mm": Param(1.0, "float", "thickness of the node layers held at the bottom and moved at the top, mm",
                         lo=0, lo_open=True),
        "supports": Param("frictionless", "choice", "plates act along the axis only (frictionless) or hold "
                          "their nodes in every direction (fixed: bonded potting)", choices=("frictionless", "fixed")),
        "threads": Param(None, "int", "solver threads (default: ccx's choice)", lo=1),
        "timeout": Param(600.0, "float", "seconds before the solver is stopped", lo=0, lo_open=True),
    },
}

#: Parameters `ctkit demo` runs with (coarser than the defaults where it saves time).
DEMO_PARAMS: dict[str, dict[str, dict]] = {
    "phantom": {"surface": {"target_reduction": 0.8}, "mesh": {"quality": "fast"}},
    "cranium": {"surface": {"target_reduction": 0.8}, "mesh": {"quality": "fast"}},
}


def _spec(stage: str, name: str) -> Param:
    p = PARAMS[stage][name]
    if stage == "material" and name == "law" and not p.choices:
        p = dataclasses.replace(p, choices=_laws())
    return p


def default_params() -> dict[str, dict[str, Any]]:
    """Every parameter at its default, as ``{stage: {name: value}}`` (a fresh copy)."""
    return {s: {k: _copy(p.default) for k, p in PARAMS[s].items()} for s in STAGES}


def _copy(v):
    return json.loads(json.dumps(v)) if isinstance(v, (list, dict)) else v


def _unknown(what: str, name: str, known) -> ParameterError:
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(known)}"
    return ParameterError(f"unknown {what} {name!r}{hint}")


def _check_value(stage: str, name: str, value):
    """The validated value (ints given for floats become floats); raises naming ``stage.name``."""
    p = _spec(stage, name)
    key = f"{stage}.{name}"
    if value is None:
        if p.nullable:
            return None
        raise ParameterError(f"{key} cannot be empty (None); its default is {p.default!r}")

    def number(v, where):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ParameterError(f"{where} must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise ParameterError(f"{where} must be finite, got {v!r}")
        return v

    def bounds(v, where):
        if p.lo is not None and (v < p.lo or (p.lo_open and v == p.lo)):
            raise ParameterError(f"{where} must be {'>' if p.lo_open else '>='} {p.lo:g}, got {v!r}")
        if p.hi is not None and v > p.hi:
            raise ParameterError(f"{where} must be <= {p.hi:g}, got {v!r}")
        return v

    if p.kind == "float":
        return bounds(number(value, key), key)
    if p.kind == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ParameterError(f"{key} must be an integer, got {value!r}")
        return int(bounds(int(value), key))
    if p.kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ParameterError(f"{key} must be true or false, got {value!r}")
        return bool(value)
    if p.kind == "str":
        if not isinstance(value, str):
            raise ParameterError(f"{key} must be a string, got {value!r}")
        return value
    if p.kind == "choice":
        if value not in p.choices:
            raise ParameterError(f"{key} must be one of {list(p.choices)}, got {value!r}")
        return value
    if p.kind == "floats":
        if not isinstance(value, (list, tuple)) or len(value) != p.length:
            raise ParameterError(f"{key} must be a list of {p.length} numbers, got {value!r}")
        return [bounds(number(v, f"{key}[{i}]"), f"{key}[{i}]") for i, v in enumerate(value)]
    if p.kind == "spheres":
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f"{key} must be a list of [x, y, z, radius] (mm), got {value!r}")
        out = []
        for i, s in enumerate(value):
            if hasattr(s, "center_mm") and hasattr(s, "radius_mm"):
                s = [*s.center_mm, s.radius_mm]
            if not isinstance(s, (list, tuple)) or len(s) != 4:
                raise ParameterError(f"{key}[{i}] must be [x, y, z, radius] in mm, got {s!r}")
            vals = [number(v, f"{key}[{i}]") for v in s]
            if vals[3] <= 0:
                raise ParameterError(f"{key}[{i}]: the radius must be > 0 mm, got {vals[3]!r}")
            out.append(vals)
        return out
    raise AssertionError(p.kind)  # pragma: no cover


def validate_params(params: Mapping, *, partial: bool = True) -> dict[str, dict[str, Any]]:
    """Check nested parameters ``{stage: {name: value}}`` and return them complete.

    Missing keys take their defaults when ``partial`` (else they are errors).
    Raises :class:`~ctkit.errors.ParameterError` naming the first bad key.
    """
    if not isinstance(params, Mapping):
        raise ParameterError(f"parameters must be a table of stages, got {type(params).__name__}")
    out = default_params()
    for stage, table in params.items():
        if stage not in PARAMS:
            raise _unknown("stage", str(stage), STAGES)
        if not isinstance(table, Mapping):
            raise ParameterError(f"[{stage}] must be a table of parameters, got {table!r}")
        for name, value in table.items():
            if name not in PARAMS[stage]:
                raise _unknown(f"parameter of stage {stage!r}", str(name), PARAMS[stage])
            out[stage][name] = _check_value(stage, name, value)
    if not partial:
        for stage in STAGES:
            for name in PARAMS[stage]:
                if name not in params.get(stage, {}) and not _spec(stage, name).nullable:
                    raise ParameterError(f"{stage}.{name} is missing")
    return out


# --------------------------------------------------------------------------- TOML


def _toml_str(s: str) -> str:
    body = json.dumps(s, ensure_ascii=False)  # JSON escapes are valid TOML basic-string escapes
    return body.replace("\x7f", "\\u007f")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # shortest text that reads back to the same float
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ParameterError(f"cannot write {v!r} ({type(v).__name__}) to TOML")


def params_to_toml(params: Mapping, *, header: str | None = None) -> str:
    """TOML text of nested parameters, one table per stage; ``None`` values are left out."""
    lines = []
    if header:
        lines += [f"# {line}".rstrip() for line in header.splitlines()]
        lines.append("")
    for stage in STAGES:
        table = params.get(stage, {})
        lines.append(f"[{stage}]")
        for name in PARAMS[stage]:
            if name in table and table[name] is not None:
                lines.append(f"{name} = {_toml_value(table[name])}")
        lines.append("")
    return "\n".join(lines)


def params_from_toml(text: str, *, source: str = "TOML text") -> dict[str, dict[str, Any]]:
    """Parse and validate TOML parameters (see :func:`validate_params`)."""
    import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{source}: not valid TOML ({exc})") from None
    data.pop("ctkit", None)  # optional [ctkit] table (version the file was written with)
    try:
        return validate_params(data)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None


# =========================================================================== input


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _image_digest(image: sitk.Image) -> str:
    h = hashlib.sha256()
    h.update(repr((image.GetSize(), image.GetSpacing(), image.GetOrigin(), image.GetDirection(),
                   image.GetPixelIDValue())).encode())
    arr = sitk.GetArrayViewFromImage(image)
    h.update(np.ascontiguousarray(arr).tobytes())
    del arr
    return h.hexdigest()


def input_fingerprint(source) -> dict:
    """Hashes identifying a pipeline input, never its names.

    For a file: its SHA-256 and size; for a folder: one SHA-256 per file (in
    the order of their relative paths, which are hashed into ``sha256`` but not
    recorded); for an image: a hash of its voxels and grid.
    """
    if isinstance(source, sitk.Image):
        return {"kind": "image", "sha256": _image_digest(source)}
    if isinstance(source, (list, tuple)):
        files = [Path(p) for p in source]
        kind = "file list"
    else:
        p = Path(source)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder; check the input path")
        if p.is_file():
            return {"kind": "file", "suffix": "".join(p.suffixes[-2:]).lower() or "", "n_files": 1,
                    "bytes": p.stat().st_size, "sha256": _sha256_file(p), "files_sha256": [_sha256_file(p)]}
        files = sorted((f for f in p.rglob("*") if f.is_file() and not f.name.startswith(".")),
                       key=lambda f: f.relative_to(p).as_posix())
        kind = "folder"
    h = hashlib.sha256()
    per_file = []
    total = 0
    for f in files:
        digest = _sha256_file(f)
        per_file.append(digest)
        h.update(f.name.encode("utf-8", "surrogateescape") + b"\0" + digest.encode())
        total += f.stat().st_size
    return {"kind": kind, "n_files": len(files), "bytes": total, "sha256": h.hexdigest(), "files_sha256": per_file}


def _input_paths(source) -> list[Path]:
    if isinstance(source, sitk.Image):
        return []
    if isinstance(source, (list, tuple)):
        return [Path(p) for p in source]
    p = Path(source)
    return [p] + ([f for f in p.rglob("*") if f.is_file()] if p.is_dir() else [])


# =========================================================================== memory and threads


def _read_hwm_kb() -> int | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def _reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _max_rss_mb(who=resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # kB on Linux


def thread_settings() -> dict:
    """CPU and thread settings that change speed (and fTetWild's output)."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    env = {k: os.environ[k] for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                      "ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS", "CCX_NPROC_EQUATION_SOLVER")
           if k in os.environ}
    return {
        "cpu_count": os.cpu_count(),
        "usable_cpus": affinity,
        "simpleitk_threads": sitk.ProcessObject.GetGlobalDefaultNumberOfThreads(),
        "environment": env,
    }


_PACKAGES = ("numpy", "scipy", "SimpleITK", "scikit-image", "pyvista", "vtk", "fast-simplification",
             "pytetwild", "meshio", "matplotlib", "pydicom", "tomli-w")


def package_versions() -> dict:
    """Installed versions of ctkit's dependencies (and ccx's path when found)."""
    from importlib import metadata as md

    out = {"ctkit-fe": __version__, "python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            continue
    ccx = shutil.which(os.environ.get("CTKIT_CCX", "ccx"))
    out["ccx"] = "found" if ccx else "not found"
    return out


def platform_info() -> dict:
    return {"system": platform.system(), "release": platform.release(), "machine": platform.machine(),
            "python_implementation": platform.python_implementation()}


# =========================================================================== results and cache


@dataclass
class StepResult:
    """What one cached step produced.

    Attributes
    ----------
    stage, step : str
        The stage and its step (``surface`` has ``extract`` and ``adjust``).
    key : str
        Hash of the input and of every parameter up to this step.
    outputs : dict
        Named data (``volume``, ``labels``, ``surface_raw``, ``surface``,
        ``mesh``, ``fe_mesh``...).
    info : dict
        Plain-data facts (element counts, quality, stiffness...).
    source : str
        ``"computed"``, ``"memory"`` or ``"disk"`` in the last run.
    seconds : float
        Time it took when computed (the recorded one when reused).
    peak_mb : float or None
        Peak resident memory of the process while it was computed, MB.
    """

    stage: str
    step: str
    key: str
    outputs: dict = field(repr=False)
    info: dict
    source: str = "computed"
    seconds: float = 0.0
    peak_mb: float | None = None


def _save_output(obj, folder: Path, name: str) -> dict:
    import pyvista as pv

    if isinstance(obj, sitk.Image):
        path = folder / f"{name}.nrrd"
        sitk.WriteImage(obj, str(path), True)
        meta = {k: obj.GetMetaData(k) for k in obj.GetMetaDataKeys() if not k.startswith(("NRRD", "ITK_"))}
        return {"type": "image", "file": path.name, "metadata": meta}
    if isinstance(obj, pv.UnstructuredGrid):
        path = folder / f"{name}.vtu"
        obj.save(str(path))
        return {"type": "ugrid", "file": path.name}
    if isinstance(obj, pv.PolyData):
        path = folder / f"{name}.vtp"
        obj.save(str(path))
        return {"type": "polydata", "file": path.name}
    if isinstance(obj, np.ndarray):
        path = folder / f"{name}.npy"
        np.save(path, obj, allow_pickle=False)
        return {"type": "array", "file": path.name}
    path = folder / f"{name}.json"
    path.write_text(json.dumps(_jsonable(obj)), encoding="utf-8")
    return {"type": "json", "file": path.name}


def _load_output(folder: Path, entry: dict):
    import pyvista as pv

    path = folder / entry["file"]
    if entry["type"] == "image":
        img = sitk.ReadImage(str(path))
        for k in list(img.GetMetaDataKeys()):
            img.EraseMetaData(k)
        for k, v in entry.get("metadata", {}).items():
            img.SetMetaData(k, v)
        return img
    if entry["type"] in ("ugrid", "polydata"):
        return pv.read(str(path))
    if entry["type"] == "array":
        return np.load(path, allow_pickle=False)
    return json.loads(path.read_text(encoding="utf-8"))


class _DiskCache:
    """Cache entries ``<root>/<stage>.<step>-<key>/``: outputs, then ``entry.json`` written last."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def _dir(self, stage: str, step: str, key: str) -> Path:
        return self.root / f"{stage}.{step}-{key[:24]}"

    def load(self, stage: str, step: str, key: str) -> StepResult | None:
        d = self._dir(stage, step, key)
        entry_path = d / "entry.json"
        if not entry_path.is_file():
            return None
        try:
            entry = json.loads(entry_path.read_text(encoding="utf-8"))
            if entry.get("key") != key or entry.get("format") != _CACHE_FORMAT:
                return None
            outputs = {name: _load_output(d, e) for name, e in entry["outputs"].items()}
        except (OSError, ValueError, KeyError, RuntimeError):
            return None  # a damaged entry is recomputed
        return StepResult(stage, step, key, outputs, entry["info"], "disk", entry.get("seconds", 0.0),
                          entry.get("peak_mb"))

    def save(self, result: StepResult) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        final = self._dir(result.stage, result.step, result.key)
        if (final / "entry.json").is_file():
            return
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=self.root))
        try:
            entries = {name: _save_output(obj, tmp, name) for name, obj in result.outputs.items()}
            entry = {"format": _CACHE_FORMAT, "key": result.key, "stage": result.stage, "step": result.step,
                     "outputs": entries, "info": _jsonable(result.info), "seconds": result.seconds,
                     "peak_mb": result.peak_mb}
            (tmp / "entry.json").write_text(json.dumps(entry), encoding="utf-8")
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)


def _jsonable(obj):
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if dataclasses.is_dataclass(obj):
        return _jsonable(dataclasses.asdict(obj))
    return str(obj)


# =========================================================================== steps


def _step_load(ctx, state, p, progress):
    from .io import read_volume

    source = ctx.source
    if isinstance(source, sitk.Image):
        volume = source
    else:
        volume = read_volume(source, series_uid=p["series_uid"], spacing=p["spacing"])
    from .volume import summarize

    s = summarize(volume).to_dict()
    return {"volume": volume}, {"size": list(s["size"]), "spacing": list(s["spacing"]),
                                "hu_min": s["hu_min"], "hu_max": s["hu_max"]}


def _step_resample(ctx, state, p, progress):
    from .volume import resample_z

    volume = state["volume"]
    if p["factor"] == 1.0:
        return {"volume": volume}, {"resampled": False, "size": list(volume.GetSize())}
    out = resample_z(volume, factor=p["factor"], method=p["method"])
    return {"volume": out}, {"resampled": True, "size": list(out.GetSize()), "spacing": list(out.GetSpacing())}


def _step_segment(ctx, state, p, progress):
    from . import segment

    volume = state["volume"]
    if p["method"] == "threshold":
        labels = segment.threshold_hu(volume, lower=p["lower"], upper=p["upper"])
        if p["close_mm"] > 0:
            labels = segment.close(labels, p["close_mm"])
        if p["fill"] != "none":
            labels = segment.fill_holes(labels, mode=p["fill"])
        if p["largest"]:
            labels = segment.keep_largest_component(labels)
    else:
        if not p["seeds"]:
            raise ParameterError("segment.seeds: the snake needs at least one seed [x, y, z, radius] in mm")
        seeds = [segment.Sphere(tuple(s[:3]), s[3]) for s in p["seeds"]]
        recipe = segment.BoneRecipe(lower=p["lower"], upper=p["upper"], smoothness=p["smoothness"],
                                    curvature_weight=p["curvature_weight"],
                                    propagation_weight=p["propagation_weight"], n_iter=p["n_iter"],
                                    close_mm=p["close_mm"] or None, fill=None if p["fill"] == "none" else p["fill"])

        # the evolution on the axial slice through the first seed (the paper's Figure 3), for the report
        k = int(np.clip(round(volume.TransformPhysicalPointToContinuousIndex(seeds[0].center_mm)[2]), 0,
                        volume.GetSize()[2] - 1))
        frames: dict[int, np.ndarray] = {}

        def cb(i, lab):
            frames[int(i)] = sitk.GetArrayFromImage(lab[:, :, k]).astype(np.uint8)
            progress(min(0.99, i / max(1, p["n_iter"])), f"snake iteration {i}")

        labels = segment.segment_bone(volume, seeds, recipe=recipe, iter_callback=cb, every=50)
        its = sorted(frames)
        info = _label_info(labels)
        info["snake_evolution"] = {"z_index": k, "iterations": its}
        return {"labels": labels, "snake_evolution": np.stack([frames[i] for i in its])}, info
    return {"labels": labels}, _label_info(labels)


def _label_info(labels: sitk.Image) -> dict:
    from .segment import label_volumes

    vols = label_volumes(labels)
    if not vols:
        raise InputError("the segmentation is empty: no voxel within the HU range; check segment.lower/upper")
    return {"label_volumes_mm3": {str(k): v for k, v in vols.items()}}


def _step_edit(ctx, state, p, progress):
    log = ctx.edit_log
    if log is None:
        return {"labels": state["labels"]}, {"n_steps": 0, "n_edits": 0}
    from .segment import EditLog

    loaded = EditLog.from_dict(log)
    labels = loaded.replay(state["volume"])
    return {"labels": labels}, {"n_steps": len(loaded), "n_edits": loaded.n_edits, **_label_info(labels)}


def _step_extract(ctx, state, p, progress):
    from . import surface

    labels = state["labels"]
    if p["clear_border"] and min(labels.GetSize()) > 2:
        one = [1, 1, 1]
        labels = sitk.ConstantPad(sitk.Crop(labels, one, one), one, one, 0)
    raw = surface.marching_cubes(labels, label=p["label"], sigma_mm=p["sigma_mm"] or None)
    return {"surface_raw": raw}, {"n_triangles": int(raw.n_cells), "n_points": int(raw.n_points)}


def _adjust_recipe(p) -> list:
    steps = []
    if p["min_component_mm3"] > 0:
        steps.append(("remove_small_components", {"min_volume_mm3": p["min_component_mm3"]}))
    if p["smooth_iter"] > 0:
        steps.append(("smooth_windowed_sinc", {"n_iter": p["smooth_iter"], "pass_band": p["pass_band"]}))
    if p["target_reduction"] > 0:
        steps.append(("decimate", {"target_reduction": p["target_reduction"]}))
    if p["final_smooth_iter"] > 0:
        steps.append(("smooth_windowed_sinc", {"n_iter": p["final_smooth_iter"], "pass_band": p["final_pass_band"]}))
    return steps


def _step_adjust(ctx, state, p, progress):
    from . import surface

    recipe = _adjust_recipe(p)
    raw = state["surface_raw"]
    adj = surface.adjust_surface(raw, recipe, progress=lambda i, n, name: progress(i / n, name)) if recipe \
        else raw.copy()
    # the full surface report (distances to the raw surface, ~0.3 s at 50k triangles) is left to
    # ctkit.report, so that a change of a surface parameter re-runs in interactive time
    info = {"n_triangles": int(adj.n_cells), "n_points": int(adj.n_points), "recipe": [[n, q] for n, q in recipe]}
    return {"surface": adj}, info


def _step_mesh(ctx, state, p, progress):
    from . import mesh as ctmesh

    tets = ctmesh.tetrahedralize(state["surface"], quality=p["quality"], edge_length=p["edge_length"],
                                 epsilon=p["epsilon"], target_elements=p["target_elements"],
                                 num_threads=p["num_threads"], progress=lambda f, m: progress(f, m))
    return {"mesh": tets}, _mesh_info(tets)


def _mesh_info(tets) -> dict:
    from . import mesh as ctmesh

    q = ctmesh.check_mesh(tets)
    info = {"n_elements": int(tets.n_cells), "n_nodes": int(tets.n_points), "quality_table": q.table(),
            "quality_worst": q.summary(), "n_warnings": q.n_warnings, "n_errors": q.n_errors}
    try:
        info["meshing"] = ctmesh.meshing_info(tets)
    except Exception:  # noqa: BLE001 - the record is informative only
        pass
    return info


def _step_material(ctx, state, p, progress):
    from . import material

    cal = material.Calibration(p["slope"], p["intercept"], p["density"], None,
                               "pipeline (material.slope / material.intercept)")
    out = material.map_material(state["mesh"], state["volume"], calibration=cal, law=p["law"], method=p["method"],
                                gap=p["gap"])
    E = np.asarray(out.cell_data["E"], float)
    info = {"law": p["law"], "n_materials": int(len(np.unique(E))),
            "E_MPa": {"min": float(E.min()), "p5": float(np.percentile(E, 5)), "median": float(np.median(E)),
                      "p95": float(np.percentile(E, 95)), "max": float(E.max())}}
    return {"mesh": out}, info


def _step_fe(ctx, state, p, progress):
    if not p["enabled"]:
        return {}, {"status": "skipped", "reason": "fe.enabled is false"}
    from . import fe

    if not shutil.which(os.environ.get("CTKIT_CCX", "ccx")):
        return {}, {"status": "skipped", "reason": "CalculiX (ccx) is not installed: sudo apt-get install calculix-ccx"}
    res = fe.compression_test(state["mesh"], **_fe_kwargs(state["mesh"], p), workdir=ctx.workdir("fe"),
                              progress=lambda f, m: progress(f, m))
    vm = np.asarray(res.mesh.point_data["von_mises"], float)
    ok = vm[np.isfinite(vm)]
    info = {"status": "completed", "solver": "ccx", "seconds": res.run.seconds, "axis": res.axis,
            "supports": p["supports"], "strain": p["strain"], "slab_mm": p["band_mm"],
            "displacement_mm": res.displacement_mm, "reaction_force_N": res.reaction_force_N,
            "stiffness_N_per_mm": res.stiffness_N_per_mm, "n_fixed_nodes": res.n_fixed,
            "n_loaded_nodes": res.n_loaded,
            "von_mises_MPa": {"median": float(np.median(ok)), "p95": float(np.percentile(ok, 95)),
                              "max": float(ok.max())}}
    return {"fe_mesh": res.mesh}, _jsonable(info)


def _fe_kwargs(mesh, p) -> dict:
    """The fe stage's parameters as :func:`ctkit.fe.compression_test` arguments.

    ``fe.strain`` is the shortening as a fraction of the model's length along
    ``fe.axis`` (the displacement prescribed on the top slab), ``fe.band_mm``
    the thickness of the held and moved node slabs.
    """
    axis = "xyz".index(p["axis"])
    c = np.asarray(mesh.points, float)[:, axis]
    height = float(c.max() - c.min())
    kw = {"axis": p["axis"], "displacement_mm": p["strain"] * height, "slab_mm": min(p["band_mm"], 0.25 * height),
          "supports": p["supports"], "timeout": p["timeout"]}
    if p["threads"] is not None:
        kw["threads"] = p["threads"]
    return kw


#: The cached steps: (stage, step, parameter names of the stage used, function).
_STEPS: tuple = (
    ("load", "load", ("series_uid", "spacing"), _step_load),
    ("resample", "resample", ("factor", "method"), _step_resample),
    ("segment", "segment", tuple(PARAMS["segment"]), _step_segment),
    ("edit", "edit", ("log",), _step_edit),
    ("surface", "extract", ("label", "sigma_mm", "clear_border"), _step_extract),
    ("surface", "adjust", ("min_component_mm3", "smooth_iter", "pass_band", "target_reduction",
                           "final_smooth_iter", "final_pass_band"), _step_adjust),
    ("mesh", "mesh", tuple(PARAMS["mesh"]), _step_mesh),
    ("material", "material", tuple(PARAMS["material"]), _step_material),
    ("fe", "fe", tuple(PARAMS["fe"]), _step_fe),
)

#: Steps whose output differs between runs on identical input, and why.
NONDETERMINISTIC = {
    "mesh": "fTetWild's element count and node positions vary from run to run on identical input (about "
            "+-7 % elements, also with one thread); the record of this run is in the mesh's meshing info",
    "fe": "depends on the mesh (see mesh); the solver itself is deterministic",
}


# =========================================================================== the pipeline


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
        ``progress(stage, fraction, message)``; fraction goes from 0 to 1
        within each stage.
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
    >>> pl.set_params(surface__target_reduction=0.7)
    >>> _ = pl.run(until="surface")
    >>> [pl.results[s].source for s in ("load", "segment", "extract", "adjust")]
    ['memory', 'memory', 'memory', 'computed']
    """

    def __init__(self, source=None, *, params: Mapping | None = None, cache_dir=None,
                 progress: Callable[[str, float, str], object] | None = None, **flat):
        self._params = validate_params(params or {})
        self._source = None
        self._fingerprint = None
        self._edit_log = None
        self._edit_log_sha = None
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.progress = progress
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
        return {f"{s}__{k}": _copy(v) for s in STAGES for k, v in self._params[s].items()}

    def set_params(self, **flat) -> "Pipeline":
        """Change parameters given as ``stage__param=value``; returns the pipeline."""
        new = self.params
        for key, value in flat.items():
            stage, sep, name = key.partition("__")
            if not sep:
                raise ParameterError(f"parameter {key!r}: address parameters as stage__param, e.g. "
                                     "surface__target_reduction")
            if stage not in PARAMS:
                raise _unknown("stage", stage, STAGES)
            if name not in PARAMS[stage]:
                raise _unknown(f"parameter of stage {stage!r}", name, PARAMS[stage])
            new[stage][name] = _check_value(stage, name, value)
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
            self._edit_log = self._edit_log_sha = None
            self._params["edit"]["log"] = None
            return self
        if isinstance(log, (str, os.PathLike)):
            self._params["edit"]["log"] = str(log)
            self._load_edit_log()
            return self
        d = log.to_dict() if hasattr(log, "to_dict") else dict(log)
        self._edit_log = json.loads(json.dumps(d))
        self._edit_log_sha = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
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
        self._edit_log = d
        self._edit_log_sha = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()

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
        text, source = _text_of(text_or_path, ".toml")
        return cls(params=params_from_toml(text, source=source), **kwargs)

    @classmethod
    def from_json(cls, text_or_path, **kwargs) -> "Pipeline":
        """A pipeline with the parameters of JSON text or a ``.json`` file (validated)."""
        text, source = _text_of(text_or_path, ".json")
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
        for stage, step, names, _ in _STEPS:
            sub = {n: self._params[stage][n] for n in names}
            if stage == "edit":
                sub = {"log_sha256": self._edit_log_sha}
            blob = json.dumps([key, stage, step, sub], sort_keys=True)
            key = hashlib.sha256(blob.encode()).hexdigest()
            keys[step] = key
        return keys

    # ------------------------------------------------------------------ running
    def _workdir(self, name: str) -> Path:
        if self.cache_dir is not None:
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

    def _say(self, stage: str, fraction: float, message: str) -> None:
        if self.progress is not None:
            self.progress(stage, float(fraction), message)

    def run(self, until: str | None = None) -> dict:
        """Run the stages up to and including ``until`` (default: all); return the outputs.

        Each step is reused from memory or the disk cache when its key is
        unchanged. Returns a dict of the latest outputs (``volume``,
        ``labels``, ``surface_raw``, ``surface``, ``mesh``, ``fe_mesh``...).
        """
        if until is not None and until not in STAGES:
            raise _unknown("stage", str(until), STAGES)
        last = STAGES.index(until) if until is not None else len(STAGES) - 1
        keys = self.step_keys()
        ctx = _Context(self)
        disk = _DiskCache(self.cache_dir) if self.cache_dir is not None else None
        state: dict = {}
        started = datetime.now(timezone.utc)
        ran = []
        for stage, step, names, func in _STEPS:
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
                    self._say(stage, 0.0, f"{stage}: {step}")
                    p = {n: self._params[stage][n] for n in names}
                    _reset_hwm()
                    t0 = time.perf_counter()
                    try:
                        outputs, info = func(ctx, state, p, lambda f, m, s=stage: self._say(s, f, m))
                    except CTKitError:
                        raise
                    except Exception as exc:
                        raise CTKitError(f"stage {stage} ({step}) failed: {type(exc).__name__}: {exc}") from exc
                    seconds = time.perf_counter() - t0
                    hwm = _read_hwm_kb()
                    peak = hwm / 1024.0 if hwm is not None else _max_rss_mb()
                    result = StepResult(stage, step, key, outputs, _jsonable(info), "computed", seconds, peak)
                    if disk is not None:
                        disk.save(result)
                self.results[step] = result
            self._say(stage, 1.0, f"{stage}: {step} ({result.source})")
            state.update(result.outputs)
            ran.append(step)
        for step in list(self.results):
            if step not in ran and self.results[step].key != keys.get(step):
                del self.results[step]  # stale downstream results
        self._run_record = {"started_utc": started.isoformat(timespec="seconds"),
                            "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                            "until": until or STAGES[-1], "steps": ran,
                            "peak_rss_mb_process": _max_rss_mb(),
                            "peak_rss_mb_children": _max_rss_mb(resource.RUSAGE_CHILDREN)}
        return state

    def outputs(self) -> dict:
        """The latest outputs of the steps that ran, merged in stage order."""
        state = {}
        for _, step, _, _ in _STEPS:
            if step in self.results:
                state.update(self.results[step].outputs)
        return state

    # ------------------------------------------------------------------ provenance
    def provenance(self) -> dict:
        """Everything needed to trust and repeat the last run (plain data, no patient fields)."""
        from .volume import summarize

        fp = dict(self._fingerprint or {})
        out = self.outputs()
        summary = None
        if "volume" in self.results.get("load", StepResult("", "", "", {}, {})).outputs:
            summary = summarize(self.results["load"].outputs["volume"]).to_dict()
            summary.get("metadata", {}).pop("SeriesInstanceUID", None)
        steps = []
        for stage, step, _, _ in _STEPS:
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
        return _jsonable({
            "ctkit": __version__,
            "input": fp,
            "input_summary": summary,
            "params": self._params,
            "edit_log": self._edit_log,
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
        ``mesh.vtu``, ``mesh.inp`` (with materials when the material stage ran),
        ``fe.json`` and ``fe.vtu`` (when the fe stage ran), ``report_data.npz``
        (mid-plane slices and histograms for the report) and ``report.html``.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        inputs = _input_paths(self._source) if self._source is not None else []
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
        from . import surface as ctsurf

        if "surface" in outs:
            for name in ("surface.vtp", "surface.stl"):
                try:
                    written[name] = ctsurf.write_surface(outs["surface"], target(name))
                except CTKitError:
                    if name.endswith(".stl"):
                        continue  # an open surface has no STL; the VTP holds it
                    raise
        if "surface_raw" in outs:
            written["surface_raw.vtp"] = ctsurf.write_surface(outs["surface_raw"], target("surface_raw.vtp"))
        if "mesh" in outs:
            from .export import write_mesh

            written["mesh.vtu"] = write_mesh(outs["mesh"], target("mesh.vtu"))
            written["mesh.inp"] = write_mesh(outs["mesh"], target("mesh.inp"),
                                             heading="ctkit pipeline: tetrahedral mesh with CT-based materials")
        fe_info = self.results["fe"].info if "fe" in self.results else None
        if fe_info is not None:
            text("fe.json", json.dumps(fe_info, indent=2))
            if "fe_mesh" in outs:
                from .export import write_mesh

                written["fe.vtu"] = write_mesh(outs["fe_mesh"], target("fe.vtu"))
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
                        arrays["snake_ct"] = sitk.GetArrayFromImage(outs["volume"][:, :, k]).astype(np.int16)
                        sp = outs["volume"].GetSpacing()
                        arrays["snake_aspect"] = np.float64(sp[1] / sp[0])
                    np.savez_compressed(fh, **arrays)
            written["report_data.npz"] = p
        text("provenance.json", json.dumps(self.provenance(), indent=2))
        if report:
            from .report import write_report

            written["report.html"] = write_report(out, target("report.html"))
        return written


def _report_arrays(volume: sitk.Image, labels: sitk.Image | None) -> dict:
    """Mid-plane slices, pixel aspects and an HU histogram: what the report draws from."""
    from .render import slice_planes

    planes = slice_planes(volume)
    arrays = {}
    for name, (img, aspect) in planes.items():
        arrays[f"ct_{name}"] = np.asarray(img, np.int16)
        arrays[f"aspect_{name}"] = np.float64(aspect)
    if labels is not None:
        for name, (img, _) in slice_planes(labels).items():
            arrays[f"labels_{name}"] = np.asarray(img, np.uint16)
    arr = sitk.GetArrayViewFromImage(volume)
    counts, edges = np.histogram(np.asarray(arr), bins=128, range=(-1100.0, 3100.0))
    del arr
    arrays["hu_counts"] = counts
    arrays["hu_edges"] = edges
    return arrays


def _text_of(text_or_path, suffix: str) -> tuple[str, str]:
    if isinstance(text_or_path, os.PathLike) or (isinstance(text_or_path, str) and text_or_path.endswith(suffix)
                                                and "\n" not in text_or_path):
        p = Path(text_or_path)
        try:
            return p.read_text(encoding="utf-8"), str(p)
        except FileNotFoundError:
            raise ParameterError(f"{p}: no such configuration file") from None
    return str(text_or_path), f"{suffix[1:].upper()} text"
