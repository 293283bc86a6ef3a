"""The pipeline's cached steps: one function per step, from a stage's parameters to its outputs."""

from __future__ import annotations

import os
import shutil

import numpy as np
import SimpleITK as sitk

from ..convert import image_to_array
from ..errors import InputError, ParameterError
from .cache import jsonable
from .params import PARAMS

__all__ = ["NONDETERMINISTIC", "SIDE_STEPS", "adjust_recipe"]


def _step_load(ctx, state, p, progress):
    from ..io import read_volume

    source = ctx.source
    if isinstance(source, sitk.Image):
        volume = source
    else:
        volume = read_volume(source, series_uid=p["series_uid"], spacing=p["spacing"])
    from ..volume import summarize

    s = summarize(volume).to_dict()
    return {"volume": volume}, {"size": list(s["size"]), "spacing": list(s["spacing"]),
                                "hu_min": s["hu_min"], "hu_max": s["hu_max"]}


def _step_resample(ctx, state, p, progress):
    from ..volume import resample_z

    volume = state["volume"]
    if p["factor"] == 1.0:
        return {"volume": volume}, {"resampled": False, "size": list(volume.GetSize())}
    out = resample_z(volume, factor=p["factor"], method=p["method"])
    return {"volume": out}, {"resampled": True, "size": list(out.GetSize()), "spacing": list(out.GetSpacing())}


def _step_segment(ctx, state, p, progress):
    from .. import segment

    volume = state["volume"]
    if p["method"] == "threshold":
        labels = segment.threshold_hu(volume, lower=p["lower"], upper=p["upper"])
        if p["close_mm"] > 0:
            labels = segment.close(labels, p["close_mm"])
        if p["fill"] != "none":
            labels = segment.fill_holes(labels, mode=p["fill"])
        if p["largest"]:
            labels = segment.keep_largest_component(labels)
    elif p["method"] == "grow":
        if not p["seeds"]:
            raise ParameterError("segment.seeds: grow needs a seed [x, y, z, radius, label] in mm in every bone")
        seeds = [segment.Sphere(tuple(s[:3]), s[3], int(s[4]) if len(s) > 4 else 1) for s in p["seeds"]]
        labels, rep = segment.grow_from_seeds(
            volume, seeds, lower_hu=p["lower_hu"], fill_hu=p["fill_hu"], joint_weight=p["joint_weight"],
            reach_mm=p["reach_mm"], body_reach=p["body_reach"], min_reach_mm=p["min_reach_mm"],
            return_report=True,
            progress=lambda f, m: progress(min(0.99, f), f"grow: {m}"),
        )
        info = _label_info(labels)
        info["grow"] = {"seconds": round(rep.seconds, 3), "background_seeds_mm": [list(b) for b in rep.background_seeds_mm],
                        "warnings": list(rep.warnings)}
        return {"labels": labels}, info
    else:
        if not p["seeds"]:
            raise ParameterError("segment.seeds: the snake needs at least one seed [x, y, z, radius] in mm")
        seeds = [segment.Sphere(tuple(s[:3]), s[3], int(s[4]) if len(s) > 4 else 1) for s in p["seeds"]]
        # the "pipeline" preset of BoneRecipe, with this run's values
        recipe = segment.BoneRecipe.preset("pipeline", lower=p["lower"], upper=p["upper"], smoothness=p["smoothness"],
                                           curvature_weight=p["curvature_weight"],
                                           propagation_weight=p["propagation_weight"], n_iter=p["n_iter"],
                                           close_mm=p["close_mm"] or None,
                                           fill=None if p["fill"] == "none" else p["fill"], largest=p["largest"])

        # the evolution on the axial slice through the first seed (the paper's Figure 3), for the report
        k = int(np.clip(round(volume.TransformPhysicalPointToContinuousIndex(seeds[0].center_mm)[2]), 0,
                        volume.GetSize()[2] - 1))
        frames: dict[int, np.ndarray] = {}

        def cb(i, lab):
            frames[int(i)] = image_to_array(lab, copy=False)[k].astype(np.uint8)
            return progress(min(0.99, i / max(1, p["n_iter"])), f"snake iteration {i}")  # False stops

        labels = segment.segment_bone(volume, seeds, recipe=recipe, iter_callback=cb, every=50)
        its = sorted(frames)
        info = _label_info(labels)
        info["snake_evolution"] = {"z_index": k, "iterations": its}
        return {"labels": labels, "snake_evolution": np.stack([frames[i] for i in its])}, info
    return {"labels": labels}, _label_info(labels)


def _label_info(labels: sitk.Image) -> dict:
    from ..segment import label_volumes

    vols = label_volumes(labels)
    if not vols:
        raise InputError("the segmentation is empty: no voxel within the HU range; check segment.lower/upper")
    return {"label_volumes_mm3": {str(k): v for k, v in vols.items()}}


def _step_edit(ctx, state, p, progress):
    log = ctx.edit_log
    if log is None:
        return {"labels": state["labels"]}, {"n_steps": 0, "n_edits": 0}
    from ..segment import EditLog

    loaded = EditLog.from_dict(log)
    labels = loaded.replay(state["volume"])
    return {"labels": labels}, {"n_steps": len(loaded), "n_edits": loaded.n_edits, **_label_info(labels)}


def _step_extract(ctx, state, p, progress):
    from .. import surface

    labels = state["labels"]
    if p["clear_border"] and min(labels.GetSize()) > 2:
        one = [1, 1, 1]
        labels = sitk.ConstantPad(sitk.Crop(labels, one, one), one, one, 0)
    raw = surface.marching_cubes(labels, label=p["label"], sigma_mm=p["sigma_mm"] or None)
    return {"surface_raw": raw}, {"n_triangles": int(raw.n_cells), "n_points": int(raw.n_points)}


def adjust_recipe(p) -> list:
    """The surface stage's parameters (``{name: value}``, complete) as :func:`ctkit.surface.adjust_surface` steps.

    Small components removed, windowed-sinc smoothing, decimation, then the
    ``final_smooth_method`` smoothing; a step whose size is 0 is left out.
    """
    steps = []
    if p["min_component_mm3"] > 0:
        steps.append(("remove_small_components", {"min_volume_mm3": p["min_component_mm3"]}))
    if p["smooth_iter"] > 0:
        steps.append(("smooth_windowed_sinc", {"n_iter": p["smooth_iter"], "pass_band": p["pass_band"]}))
    if p["target_reduction"] > 0:
        steps.append(("decimate", {"target_reduction": p["target_reduction"]}))
    if p["final_smooth_iter"] > 0:
        method = p["final_smooth_method"]
        kw = {"n_iter": p["final_smooth_iter"]}
        if method in ("windowed_sinc", "taubin"):
            kw["pass_band"] = p["final_pass_band"]
        if method in ("taubin", "laplacian"):
            kw["relaxation_factor"] = p["relaxation_factor"]
        steps.append((f"smooth_{method}", kw))
    return steps


def _step_adjust(ctx, state, p, progress):
    from .. import surface

    recipe = adjust_recipe(p)
    raw = state["surface_raw"]
    adj = surface.adjust_surface(raw, recipe, progress=lambda f, m: progress(f, m)) if recipe \
        else raw.copy()
    # the full surface report (distances to the raw surface, ~0.3 s at 50k triangles) is left to
    # ctkit.report, so that a change of a surface parameter re-runs in interactive time
    info = {"n_triangles": int(adj.n_cells), "n_points": int(adj.n_points), "recipe": [[n, q] for n, q in recipe]}
    return {"surface": adj}, info


def _step_solid(ctx, state, p, progress):
    """The solid model (ctkit.solid.fit_nurbs) of the adjusted surface, measured by solid_report."""
    from .params import CAD_HINT, cad_available, solid_default

    if not p["enabled"]:
        why = "solid.enabled is false" + (f" (the [cad] extra is not installed: {CAD_HINT})" if not cad_available() else
                                          " (CTKIT_SOLID in the environment makes it off by default)"
                                          if not solid_default() else "")
        return {}, {"status": "skipped", "reason": why}
    from ..solid import fit_nurbs, solid_report

    surf = state["surface"]
    try:
        model = fit_nurbs(surf, tolerance_mm=p["tolerance_mm"], patch_size_mm=p["patch_size_mm"],
                          n_patches=p["n_patches"], max_refinements=p["max_refinements"], n_rounds=p["n_rounds"],
                          max_deviation_mm=p["max_deviation_mm"], max_volume_error=p["max_volume_error"],
                          progress=lambda f, m: progress(0.9 * f, m))
    except InputError as exc:  # a surface that cannot bound a solid: recorded, the mesh and FE still run
        return {}, {"status": "refused", "reason": str(exc)}
    progress(0.92, "measuring the solid against the surface")
    rep = solid_report(model, reference=surf)
    parts = {}
    for name, rec in model.record.items():
        keep = ("n_patches", "patch_size_mm", "layout_method", "layout_problems", "irregular_vertices",
                "deviation_max_mm", "within_tolerance", "refinements", "dropped_components", "layout_s", "fit_s",
                "sew_s", "surface_triangles", "method")
        parts[name] = {**rep.parts.get(name, {}), **{k: rec[k] for k in keep if k in rec}}
    info = {"status": "completed", **{k: v for k, v in rep.to_dict().items() if k != "parts"},
            "parts": parts, "tolerance_mm": p["tolerance_mm"]}
    return {"solid": model}, jsonable(info)


def _step_mesh(ctx, state, p, progress):
    from .. import mesh as ctmesh

    tets = ctmesh.tetrahedralize(state["surface"], quality=p["quality"], edge_length=p["edge_length"],
                                 epsilon=p["epsilon"], target_elements=p["target_elements"], engine=p["engine"],
                                 num_threads=p["num_threads"], progress=lambda f, m: progress(f, m))
    return {"mesh": tets}, _mesh_info(tets)


def _mesh_info(tets) -> dict:
    from .. import mesh as ctmesh

    q = ctmesh.check_mesh(tets)
    info = {"n_elements": int(tets.n_cells), "n_nodes": int(tets.n_points), "quality_table": q.table(),
            "quality_worst": q.summary(), "n_warnings": q.n_warnings, "n_errors": q.n_errors}
    try:
        info["meshing"] = ctmesh.meshing_info(tets)
    except Exception:  # noqa: BLE001 - the record is informative only
        pass
    return info


def _step_material(ctx, state, p, progress):
    from .. import material

    cal = material.Calibration(p["slope"], p["intercept"], p["density"], None,
                               "pipeline (material.slope / material.intercept)")
    binning = {"n_bins": p["n_bins"]} if p["n_bins"] else {"gap": p["gap"] or None}
    out = material.map_material(state["mesh"], state["volume"], calibration=cal, law=p["law"], method=p["method"],
                                **binning)
    E = np.asarray(out.cell_data["E"], float)
    info = {"law": p["law"], "n_materials": int(len(np.unique(E))),
            "E_MPa": {"min": float(E.min()), "p5": float(np.percentile(E, 5)), "median": float(np.median(E)),
                      "p95": float(np.percentile(E, 95)), "max": float(E.max())}}
    return {"mesh": out}, info


def _step_fe(ctx, state, p, progress):
    if not p["enabled"]:
        return {}, {"status": "skipped", "reason": "fe.enabled is false"}
    from .. import fe

    if not shutil.which(os.environ.get("CTKIT_CCX", "ccx")):
        return {}, {"status": "skipped", "reason": "CalculiX (ccx) is not installed: sudo apt-get install calculix-ccx"}
    from ..fe.contact import PlateError

    try:
        res = fe.compression_test(state["mesh"], **_fe_kwargs(state["mesh"], p), workdir=ctx.workdir("fe"),
                                  progress=lambda f, m: progress(f, m))
    except PlateError as exc:  # a load through a handful of nodes: reported, not solved
        return {}, {"status": "refused", "reason": str(exc), "contact": p["contact"]}
    vm = np.asarray(res.mesh.point_data["von_mises"], float)
    ok = vm[np.isfinite(vm)]
    area = res.contact_area_mm2
    info = {"status": "completed", "solver": "ccx", "seconds": res.run.seconds, "axis": res.axis,
            "supports": p["supports"], "strain": p["strain"], "contact": p["contact"], "slab_mm": p["band_mm"],
            "displacement_mm": res.displacement_mm, "reaction_force_N": res.reaction_force_N,
            "stiffness_N_per_mm": res.stiffness_N_per_mm, "n_fixed_nodes": res.n_fixed,
            "n_loaded_nodes": res.n_loaded,
            "contact_area_mm2": {"fixed": round(area["fixed"], 2), "loaded": round(area["loaded"], 2)},
            "plates": res.settings["plates"],
            "von_mises_MPa": {"median": float(np.median(ok)), "p95": float(np.percentile(ok, 95)),
                              "max": float(ok.max())}}
    return {"fe_mesh": res.mesh}, jsonable(info)


def _fe_kwargs(mesh, p) -> dict:
    """The fe stage's parameters as :func:`ctkit.fe.compression_test` arguments.

    ``fe.strain`` is the shortening as a fraction of the model's length along
    ``fe.axis`` (the displacement prescribed on the top plate), ``fe.contact``
    where the plates load the bone and ``fe.band_mm`` the depth of their
    potting (or the thickness of the bare plates' node slabs).
    """
    axis = "xyz".index(p["axis"])
    c = np.asarray(mesh.points, float)[:, axis]
    height = float(c.max() - c.min())
    kw = {"axis": p["axis"], "displacement_mm": p["strain"] * height, "slab_mm": min(p["band_mm"], 0.25 * height),
          "contact": p["contact"], "supports": p["supports"], "timeout": p["timeout"]}
    if p["threads"] is not None:
        kw["threads"] = p["threads"]
    return kw


#: The cached steps: (stage, step, parameter names of the stage used, function).
STEPS: tuple = (
    ("load", "load", ("series_uid", "spacing"), _step_load),
    ("resample", "resample", ("factor", "method"), _step_resample),
    ("segment", "segment", tuple(PARAMS["segment"]), _step_segment),
    ("edit", "edit", ("log",), _step_edit),
    ("surface", "extract", ("label", "sigma_mm", "clear_border"), _step_extract),
    ("surface", "adjust", ("min_component_mm3", "smooth_iter", "pass_band", "target_reduction",
                           "final_smooth_iter", "final_pass_band", "final_smooth_method", "relaxation_factor"),
     _step_adjust),
    ("solid", "solid", tuple(PARAMS["solid"]), _step_solid),
    ("mesh", "mesh", tuple(PARAMS["mesh"]), _step_mesh),
    ("material", "material", tuple(PARAMS["material"]), _step_material),
    ("fe", "fe", tuple(PARAMS["fe"]), _step_fe),
)

#: Steps that no later step reads: their key hangs off the chain, so that changing their
#: parameters re-runs nothing downstream (the mesh is made from the surface, not the solid).
SIDE_STEPS = frozenset({"solid"})

#: Steps whose output differs between runs on identical input, and why.
NONDETERMINISTIC = {
    "mesh": "fTetWild's element count and node positions vary from run to run on identical input (about "
            "+-7 % elements, also with one thread); each result is kept in the mesh cache (ctkit.mesh.cache), "
            "so the same surface and settings give the same mesh again; the record of this run is in the "
            "mesh's meshing info (ftetwild_cache: stored / hit / off)",
    "fe": "depends on the mesh (see mesh); the solver itself is deterministic",
}
