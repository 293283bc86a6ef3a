"""The pipeline's parameters: every stage's names, defaults, kinds and limits, and their validation."""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .. import validate
from ..errors import ParameterError

__all__ = ["STAGES", "Param", "PARAMS", "DEMO_PARAMS", "default_params", "validate_params", "cad_available"]


#: Stage names, in order.
STAGES = ("load", "resample", "segment", "edit", "surface", "solid", "mesh", "material", "fe")

#: How to install what the ``solid`` stage needs.
CAD_HINT = "pip install ctkit-fe[cad]"


def cad_available() -> bool:
    """Whether the ``[cad]`` extra (OpenCascade's ``OCP`` and ``pyinstantmeshes``) can be imported."""
    import importlib.util

    try:
        return all(importlib.util.find_spec(m) is not None for m in ("OCP", "pyinstantmeshes"))
    except (ImportError, ValueError):
        return False


def solid_default() -> bool:
    """The default of ``solid.enabled``: on when the ``[cad]`` extra is installed.

    ``CTKIT_SOLID=0`` (or ``off``/``no``/``false``) makes it off, for machines
    where the fit's 10-40 s per run are not wanted (the test suite sets it; a
    run can still ask for the stage with ``solid.enabled = true``).
    """
    if os.environ.get("CTKIT_SOLID", "1").strip().lower() in {"0", "off", "no", "false"}:
        return False
    return cad_available()

# =========================================================================== parameters


@dataclass(frozen=True)
class Param:
    """One pipeline parameter: its default, kind and limits.

    ``kind`` is ``"float"``, ``"int"``, ``"bool"``, ``"str"``, ``"choice"``
    (one of ``choices``), ``"floats"`` (a list of ``length`` numbers) or
    ``"spheres"`` (a list of ``[x, y, z, radius]`` or ``[x, y, z, radius, label]``
    in mm; the label defaults to 1). ``None`` is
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
    from ..material import LAWS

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
        "method": Param("threshold", "choice", "threshold (HU window + clean-up), snake (region competition "
                        "from seeds) or grow (ctkit.segment.grow_from_seeds: every seeded bone a solid label, "
                        "cut at the joints)", choices=("threshold", "snake", "grow")),
        "lower": Param(226.0, "float", "lower HU bound (threshold) or speed-image bound (snake)"),
        "upper": Param(3071.0, "float", "upper HU bound"),
        "close_mm": Param(0.0, "float", "closing radius in mm before filling (0: none)", lo=0),
        "fill": Param("3d", "choice", "fill enclosed cavities", choices=("3d", "slice", "none")),
        "largest": Param(True, "bool", "keep the largest connected component only"),
        "seeds": Param([], "spheres", "seed spheres [x, y, z, radius] or [x, y, z, radius, label] in mm (snake, "
                       "grow; label 0 = background for grow)"),
        "lower_hu": Param(130.0, "float", "grow: bone threshold, HU"),
        "fill_hu": Param(40.0, "float", "grow: enclosed voxels brighter than this join the bone, HU"),
        "joint_weight": Param(4.0, "float", "grow: cost of crossing a joint space (0: none)", lo=0),
        "reach_mm": Param(100.0, "float", "grow: bone farther than this from every seed is background, mm", lo=0,
                          lo_open=True),
        "body_reach": Param(4.5, "float", "grow: each vertebra's reach as a multiple of its discs' radius, kept "
                            "between min_reach_mm and reach_mm (a large value: reach_mm for every label)", lo=0,
                            lo_open=True),
        "min_reach_mm": Param(80.0, "float", "grow: the least reach body_reach may give, mm", lo=0),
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
        "final_pass_band": Param(0.1, "float", "pass band of the smoothing after decimation (windowed sinc, "
                                 "Taubin)", lo=0, lo_open=True, hi=2),
        "final_smooth_method": Param("windowed_sinc", "choice", "smoothing after decimation: "
                                     "ctkit.surface.smooth_windowed_sinc, smooth_taubin or smooth_laplacian",
                                     choices=("windowed_sinc", "taubin", "laplacian")),
        "relaxation_factor": Param(0.1, "float", "lambda of the Laplacian and Taubin smoothing after decimation",
                                   lo=0, lo_open=True, hi=1),
    },
    "solid": {
        # the default of `enabled` is whether the [cad] extra is installed (param_spec fills it in)
        "enabled": Param(False, "bool", "fit a solid of B-spline patches to the surface and write model.step "
                         "(ctkit.solid.fit_nurbs; needs the [cad] extra; default: on when it is installed)"),
        "tolerance_mm": Param(0.25, "float", "largest accepted distance between the patches and the surface, mm",
                              lo=0, lo_open=True),
        "patch_size_mm": Param(None, "float", "side of a patch, mm (default: three times the surface's median "
                               "edge; or give n_patches)", lo=0, lo_open=True),
        "n_patches": Param(None, "int", "patches wanted per part instead of a patch size", lo=6),
        "max_refinements": Param(2, "int", "finer layouts tried when the tolerance is missed", lo=0),
        "n_rounds": Param(3, "int", "least-squares rounds of the fit", lo=1),
        "max_deviation_mm": Param(1.0, "float", "refuse a solid whose patches lie farther than this from the "
                                  "surface, mm", lo=0, lo_open=True),
        "max_volume_error": Param(0.02, "float", "refuse a solid whose volume is off the surface's by more than "
                                  "this fraction", lo=0, lo_open=True),
    },
    "mesh": {
        "quality": Param("fast", "choice", "fTetWild preset", choices=("fast", "default")),
        "edge_length": Param(None, "float", "ideal element edge length, mm (default: the preset's)", lo=0,
                             lo_open=True),
        "epsilon": Param(None, "float", "envelope: largest distance of the mesh boundary from the surface, mm",
                         lo=0, lo_open=True),
        "target_elements": Param(None, "int", "aim at this many elements instead of an edge length", lo=1),
        "num_threads": Param(None, "int", "fTetWild threads (default: all cores)", lo=1),
        "engine": Param("ftetwild", "choice", "volume mesher: ftetwild (robust to any surface), gmsh (about 10x "
                        "faster, clean closed surfaces only; the [gmsh] extra) or auto (gmsh when it can)",
                        choices=("ftetwild", "gmsh", "auto")),
    },
    "material": {
        "law": Param("morgan2003_vertebra", "choice", "density-modulus law (ctkit.material.LAWS)",
                     choices=()),  # filled lazily from LAWS
        "method": Param("E-integral", "choice", "how an element's modulus is formed",
                        choices=("E-integral", "HU-mean", "density-mean")),
        "slope": Param(0.001, "float", "calibration: g/cm^3 per HU", lo=0, lo_open=True),
        "intercept": Param(0.0, "float", "calibration: g/cm^3 at 0 HU"),
        "density": Param("qct", "choice", "density the calibration gives", choices=("qct", "ash", "apparent")),
        "gap": Param(250.0, "float", "bin moduli into materials this far apart, MPa (Bonemat's gap value; "
                     "0: one modulus per element)", lo=0),
        "n_bins": Param(None, "int", "group the moduli into this many materials by count instead of by gap "
                        "(default: by gap; 0, the older value, too)", lo=0),
    },
    "fe": {
        "enabled": Param(True, "bool", "run the compression test (needs CalculiX' ccx)"),
        "strain": Param(0.01, "float", "compression: top displaced by this fraction of the height", lo=0,
                        lo_open=True, hi=0.5),
        "axis": Param("z", "choice", "loading axis", choices=("x", "y", "z")),
        "contact": Param("endplate", "choice", "where the plates load the bone: its endplates, potted "
                         "(endplate), or the nodes nearest the bare plates (slab)", choices=("endplate", "slab")),
        "band_mm": Param(1.0, "float", "depth of the potting beyond the endplate's deepest point (endplate), or "
                         "thickness of the end slabs (slab), mm", lo=0, lo_open=True),
        "supports": Param("frictionless", "choice", "plates act along the axis only (frictionless) or hold "
                          "their nodes in every direction (fixed: bonded potting)", choices=("frictionless", "fixed")),
        "threads": Param(None, "int", "solver threads (default: ccx's choice)", lo=1),
        "timeout": Param(600.0, "float", "seconds before the solver is stopped", lo=0, lo_open=True),
    },
}

#: Parameters `ctkit demo` runs with (coarser than the defaults where it saves time).
DEMO_PARAMS: dict[str, dict[str, dict]] = {
    # L3 of the real lumbar CT (ctkit.data.lumbar_ct), grown from one click per vertebral body L5-T12
    # and one on the aorta (ctkit.data.lumbar_seeds), cut from L2 and L4 at the discs and facet joints
    # the solid (when the [cad] extra is installed): one layout, no refinement; on L3 4,000 patches give
    # 0.03 mm mean and 0.36 mm largest deviation, +0.2 % volume, in about 15 s (2,400 patches: 0.04 mm mean,
    # 0.44 mm largest, 9 s; before the quadric layout they missed two thin processes by 1.2 mm)
    "lumbar": {"segment": {"method": "grow"}, "surface": {"label": 3, "sigma_mm": 1.5, "target_reduction": 0.5},
               "solid": {"n_patches": 4000, "max_refinements": 0, "tolerance_mm": 0.5},
               "mesh": {"engine": "auto", "quality": "fast", "target_elements": 30000}},
    "phantom": {"surface": {"target_reduction": 0.8}, "mesh": {"quality": "fast"}},
    # the skull of the head CT: label 2 of the shipped edit log (ctkit.data.edit_log_path("cranium_mandible"):
    # 1 mandible, 2 skull, 3 cervical spine), whose pieces besides the skull (551 cm^3) are crumbs under
    # 0.2 cm^3 the surface stage drops; fTetWild (Gmsh, which "auto" would pick for this closed surface,
    # had not finished after 20 minutes on a loaded machine); CT materials with Morgan's pooled-site law (no law of the
    # skull in ctkit.material.LAWS). The load case: the skull has no endplates and the scan cuts its base
    # at the upper teeth, so a vertex-to-base test would rest on the scan's cut; it is compressed from side
    # to side instead (biparietal, as in lateral head-compression tests), between bare plates potted 4 mm
    # into the parietals (about 2,300-2,600 mm^2 and 65 nodes each). The endplate finder takes the inner
    # table inside the cranial cavity for an endplate (along z its bottom plate lay at mid-height). The solid: the
    # skull's walls are thinner than a patch, and fit_nurbs refuses it; the run goes on
    "cranium": {"surface": {"label": 2, "target_reduction": 0.9, "min_component_mm3": 1000.0},
                "solid": {"n_patches": 2400, "max_refinements": 0, "tolerance_mm": 0.5},
                "mesh": {"engine": "ftetwild", "quality": "fast", "target_elements": 30000},
                "material": {"law": "morgan2003_pooled"},
                "fe": {"axis": "x", "contact": "slab", "band_mm": 4.0}},
}


def param_spec(stage: str, name: str) -> Param:
    p = PARAMS[stage][name]
    if stage == "material" and name == "law" and not p.choices:
        p = dataclasses.replace(p, choices=_laws())
    if stage == "solid" and name == "enabled":
        p = dataclasses.replace(p, default=solid_default())
    return p


def default_params() -> dict[str, dict[str, Any]]:
    """Every parameter at its default, as ``{stage: {name: value}}`` (a fresh copy)."""
    return {s: {k: copy_value(param_spec(s, k).default) for k in PARAMS[s]} for s in STAGES}


def copy_value(v):
    return json.loads(json.dumps(v)) if isinstance(v, (list, dict)) else v


def unknown_name(what: str, name: str, known) -> ParameterError:
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(known)}"
    return ParameterError(f"unknown {what} {name!r}{hint}")


def check_value(stage: str, name: str, value):
    """The validated value (ints given for floats become floats); raises naming ``stage.name``."""
    p = param_spec(stage, name)
    key = f"{stage}.{name}"
    if value is None:
        if p.nullable:
            return None
        raise ParameterError(f"{key} cannot be empty (None); its default is {p.default!r}")

    def bounded(v, where):
        return validate.number(v, where, lo=p.lo, hi=p.hi, lo_open=p.lo_open)

    if p.kind == "float":
        return bounded(value, key)
    if p.kind == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ParameterError(f"{key} must be an integer, got {value!r}")
        return int(bounded(int(value), key))
    if p.kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ParameterError(f"{key} must be true or false, got {value!r}")
        if key == "solid.enabled" and value and not cad_available():
            raise ParameterError(f"solid.enabled: the solid stage needs the [cad] extra (OpenCascade and "
                                 f"Instant Meshes), which is not installed: {CAD_HINT}, or set solid.enabled "
                                 "to false")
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
        return [bounded(v, f"{key}[{i}]") for i, v in enumerate(value)]
    if p.kind == "spheres":
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f"{key} must be a list of [x, y, z, radius] (mm), got {value!r}")
        out = []
        for i, s in enumerate(value):
            if hasattr(s, "center_mm") and hasattr(s, "radius_mm"):
                s = [*s.center_mm, s.radius_mm] + ([s.label] if getattr(s, "label", 1) != 1 else [])
            if not isinstance(s, (list, tuple)) or len(s) not in (4, 5):
                raise ParameterError(f"{key}[{i}] must be [x, y, z, radius] or [x, y, z, radius, label] in mm, "
                                     f"got {s!r}")
            vals = [validate.finite(v, f"{key}[{i}]") for v in s]
            if vals[3] <= 0:
                raise ParameterError(f"{key}[{i}]: the radius must be > 0 mm, got {vals[3]!r}")
            if len(vals) == 5:
                if vals[4] != int(vals[4]) or not 0 <= vals[4] <= 255:
                    raise ParameterError(f"{key}[{i}]: the label must be an integer 0-255, got {s[4]!r}")
                vals[4] = int(vals[4])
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
            raise unknown_name("stage", str(stage), STAGES)
        if not isinstance(table, Mapping):
            raise ParameterError(f"[{stage}] must be a table of parameters, got {table!r}")
        for name, value in table.items():
            if name not in PARAMS[stage]:
                raise unknown_name(f"parameter of stage {stage!r}", str(name), PARAMS[stage])
            out[stage][name] = check_value(stage, name, value)
    if not partial:
        for stage in STAGES:
            for name in PARAMS[stage]:
                if name not in params.get(stage, {}) and not param_spec(stage, name).nullable:
                    raise ParameterError(f"{stage}.{name} is missing")
    return out
