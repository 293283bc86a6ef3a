"""Engine choice and the Gmsh path of :func:`ctkit.mesh.tetrahedralize` (see :mod:`ctkit.mesh.gmsh_engine`)."""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import time
from pathlib import Path

import numpy as np
import pyvista as pv

from ..errors import InputError, ParameterError
from .gmsh_engine import check_parts_apart, gmsh_version, mesh_step_gmsh, mesh_surfaces_gmsh
from .grid import VTK_TETRA, compact, tet_grid
from .orientation import orient
from .parts import Part, check_part
from .quadratic import to_quadratic
from .. import validate
from .settings import MeshingCancelled

__all__ = ["ENGINES", "choose_engine", "is_solid_input", "mesh_parts_gmsh", "mesh_solid_gmsh",
           "GMSH_DEFAULT_EDGE_FAC"]

ENGINES = ("ftetwild", "gmsh", "auto")
#: Gmsh's default edge length as a fraction of the bounding-box diagonal: on the vertebra phantom
#: about the element count of fTetWild's defaults (1 mm, ~44k tetrahedra)
GMSH_DEFAULT_EDGE_FAC = 1.0 / 75.0
#: Gmsh's threads for surfaces unless num_threads is given: one thread was faster than two on the 2 shared
#: cores (vertebra phantom, h 1.0 mm, load 1.8: 3.0 s on one thread, 3.4 s on two, 5.5 s on two whose idle
#: threads spin; two vertebrae + disc 6.3 s against 7.0 s), and its element count is the same from run to run
GMSH_SURFACE_THREADS = 1


def is_solid_input(obj) -> bool:
    """A ``ctkit.solid.SolidModel`` or the path of a STEP file."""
    if isinstance(obj, (str, os.PathLike)):
        return Path(obj).suffix.lower() in (".step", ".stp")
    return type(obj).__name__ == "SolidModel" and hasattr(obj, "solids")


def choose_engine(engine: str, parts: list[Part], check_input: bool) -> tuple[str, str]:
    """The engine to run and why: ``"auto"`` takes Gmsh for clean surfaces when it is installed."""
    if engine == "ftetwild":
        return "ftetwild", "requested"
    if engine == "gmsh":
        for p in parts:  # Gmsh cannot mesh anything else: always checked
            check_part(p)
        check_parts_apart(parts)
        return "gmsh", "requested"
    if gmsh_version() is None:
        return "ftetwild", "auto: Gmsh is not installed (pip install ctkit-fe[gmsh])"
    for p in parts:
        try:
            check_part(p)
        except InputError as exc:
            return "ftetwild", f"auto: part {p.name!r} is not a clean closed surface ({_first_clause(exc)})"
    try:
        check_parts_apart(parts)
    except InputError as exc:
        return "ftetwild", f"auto: {str(exc).split(':')[0]}"
    return "gmsh", "auto: every surface is closed, manifold and free of self-intersections"


def _first_clause(exc: Exception) -> str:
    """What is wrong, from a check's message: its first sentence without the places (their mm have dots)."""
    return re.split(r"\.\s|, near \(", str(exc), maxsplit=1)[0].rstrip(".")


def _emit(progress, frac: float, message: str) -> None:
    if progress is not None and progress(float(frac), message) is False:
        raise MeshingCancelled("meshing cancelled by the progress callback")


def _sizes(edge_length, target_elements, diag: float):
    if edge_length is not None and target_elements is not None:
        raise ParameterError("give edge_length or target_elements, not both")
    if edge_length is not None:
        return validate.positive(edge_length, "edge_length", unit="mm"), None
    if target_elements is not None:
        return GMSH_DEFAULT_EDGE_FAC * diag, validate.integer(target_elements, "target_elements", lo=10)
    return GMSH_DEFAULT_EDGE_FAC * diag, None


def _search(run, h0: float, target: int | None):
    """Run once at ``h0``, or up to 3 times scaling h by (n / target)^(1/3) towards ``target`` elements."""
    trials = []
    h = h0
    best, best_err = None, math.inf
    for _ in range(1 if target is None else 3):
        out = run(h)
        n = len(out[1])
        trials.append({"edge_length_mm": float(h), "n_elements": int(n), "seconds": float(out[3]["seconds"])})
        err = 0.0 if target is None else abs(math.log(max(n, 1) / target))
        if err < best_err:
            best, best_err = (h, out), err
        if target is None or abs(n / target - 1.0) <= 0.15:
            break
        h *= (n / target) ** (1.0 / 3.0)
    return best[0], best[1], trials


def _finish(v, c, lab, names, info, *, h, order, progress, t_start, requested, reason, trials, conformal,
            num_threads, inputs) -> pv.UnstructuredGrid:
    if len(c) == 0:
        raise InputError("Gmsh returned no tetrahedra: check that the surfaces enclose a volume")
    c, flipped = orient(v, c)
    v, c = compact(v, c)
    counts = np.bincount(lab, minlength=len(names))
    gone = [names[i] for i in range(len(names)) if counts[i] == 0]
    if gone:
        raise InputError(f"part(s) {gone} have no element after meshing with Gmsh; give a smaller edge_length")
    by_part = np.argsort(lab, kind="stable")
    c, lab = c[by_part], lab[by_part]
    mesh = tet_grid(v, c, VTK_TETRA)
    mesh.cell_data["part"] = lab.astype(np.int32)
    mesh.field_data["part_names"] = np.array(names)
    if order == 2:
        _emit(progress, 0.95, "adding mid-side nodes")
        mesh = to_quadratic(mesh, surface=inputs) if inputs else to_quadratic(mesh)
    record = dict(
        mesher=f"Gmsh {info.get('version', 'unknown')} (HXT 3-D, Gmsh + Netgen optimisation)",
        engine="gmsh",
        engine_requested=requested,
        engine_reason=reason,
        source=info.get("source"),
        quality="gmsh",
        edge_length_mm=float(h),
        conformal=bool(conformal),
        order=order,
        num_threads=num_threads,
        n_elements=int(mesh.n_cells),
        n_nodes=int(mesh.n_points),
        n_flipped=int(flipped),
        seconds=float(time.perf_counter() - t_start),
        gmsh_seconds=float(info.get("seconds", 0.0)),
        gmsh_cpu_seconds=float(info.get("cpu_seconds", 0.0)),
        peak_memory_mb=float(info.get("peak_memory_mb", 0.0)),
        gmsh_phases={k: float(info[k]) for k in ("geometry_seconds", "surface_seconds", "volume_seconds",
                                                             "repair_seconds") if k in info},
        trials=trials,
        parts=[dict(name=n, n_elements=int(counts[i])) for i, n in enumerate(names)],
    )
    mesh.field_data["meshing"] = np.array([json.dumps(record)])
    _emit(progress, 1.0, f"done: {mesh.n_cells} elements (Gmsh)")
    return mesh


def mesh_parts_gmsh(parts: list[Part], *, edge_length, target_elements, conformal, order, num_threads, progress,
                    t_start, requested, reason) -> pv.UnstructuredGrid:
    """Gmsh on checked closed part surfaces (one conformal run, or one run per part)."""
    allpts = np.concatenate([p.points for p in parts])
    diag = float(np.linalg.norm(allpts.max(0) - allpts.min(0)))
    h0, target = _sizes(edge_length, target_elements, diag)
    for p in parts:
        if h0 > p.extent:
            raise ParameterError(f"edge_length {h0:g} mm is larger than part {p.name!r} ({p.extent:.3g} mm across)")
    groups = [parts] if (conformal or len(parts) == 1) else [[p] for p in parts]
    threads = num_threads or GMSH_SURFACE_THREADS

    def run(h):
        vs, cs, ls, infos, off = [], [], [], [], 0
        for gi, group in enumerate(groups):
            lo, hi = 0.02 + 0.9 * gi / len(groups), 0.02 + 0.9 * (gi + 1) / len(groups)
            tag = f"{', '.join(p.name for p in group)}: " if len(groups) > 1 else ""
            v, c, lab, info = mesh_surfaces_gmsh(group, edge_length=h, num_threads=threads,
                                                 progress=lambda f, m: _emit(progress, lo + (hi - lo) * f, tag + m))
            index = np.array([parts.index(p) for p in group])
            vs.append(v)
            cs.append(c + off)
            ls.append(index[lab])
            off += len(v)
            infos.append(info)
        info = dict(infos[0], seconds=sum(i["seconds"] for i in infos),
                    cpu_seconds=sum(i.get("cpu_seconds", 0.0) for i in infos),
                    peak_memory_mb=max(i.get("peak_memory_mb", 0.0) for i in infos))
        return np.concatenate(vs), np.concatenate(cs), np.concatenate(ls), info

    _emit(progress, 0.0, "checking the input surfaces")
    h, (v, c, lab, info), trials = _search(run, h0, target)
    return _finish(v, c, lab, [p.name for p in parts], info, h=h, order=order, progress=progress, t_start=t_start,
                   requested=requested, reason=reason, trials=trials, conformal=conformal or len(parts) == 1,
                   num_threads=threads, inputs={p.name: p.polydata() for p in parts})


def mesh_solid_gmsh(solid, *, edge_length, target_elements, order, num_threads, progress, t_start,
                    requested) -> pv.UnstructuredGrid:
    """Gmsh's OpenCascade kernel on a STEP file or a :class:`ctkit.solid.SolidModel`."""
    threads = num_threads or os.cpu_count() or 1
    from ..solid import read_step, solid_report

    with tempfile.TemporaryDirectory(prefix="ctkit-step-") as tmp:
        fragment = True
        if isinstance(solid, (str, os.PathLike)):
            path = Path(solid)
            if not path.is_file():
                raise InputError(f"STEP file {path} does not exist")
            names = None
            model = read_step(path)
        else:
            from ..solid import occ as _occ

            # an OpenCascade BRep keeps the faces the solids share (a STEP gives each body its own copy, and
            # Gmsh would have to fragment them again: minutes for thousands of patches)
            model, names = solid, list(solid.names)
            path = Path(tmp) / "model.brep"
            _occ.write_brep(model.shape, path)
            unions = {tuple(r.get("union_of") or ()) for r in (model.record or {}).values()}
            fragment = not (len(model.solids) == 1 or (len(unions) == 1 and () not in unions and
                                                       set(next(iter(unions))) == set(names)))
        rep = solid_report(model, seams=False)
        if not (rep.is_valid and rep.is_closed):
            raise InputError(f"{path.name} holds no valid closed solid (valid {rep.is_valid}, closed {rep.is_closed}, "
                             f"{rep.n_free_edges} free edges); Gmsh meshes closed solids only")
        if rep.crossing_faces:
            where = ", ".join(f"{n}: {p['crossing_faces']}" for n, p in rep.parts.items() if p.get("crossing_faces"))
            x, y, z = rep.crossing_at
            raise InputError(
                f"{'the solid model' if names else path.name}: faces of a solid cross each other ({where} faces), the first around ({x:.1f}, {y:.1f}, "
                f"{z:.1f}) mm; Gmsh would stop there. Fit the solid again (ctkit.solid.fit_nurbs refits folded "
                "patches; a finer or coarser patch_size_mm lays them out anew), or mesh the surfaces instead "
                "(ctkit.mesh.tetrahedralize of the surface, engine=\"gmsh\")")
        pts = model.tessellate(samples=3).points
        lo, hi = pts.min(0), pts.max(0)
        diag = float(np.linalg.norm(hi - lo))
        h0, target = _sizes(edge_length, target_elements, diag)

        def run(h):
            return mesh_step_gmsh(str(path), names=names or model.names, edge_length=h, num_threads=threads,
                                  progress=lambda f, m: _emit(progress, 0.02 + 0.9 * f, m), fragment=fragment)

        _emit(progress, 0.0, "reading the solid")
        h, (v, c, lab, info), trials = _search(run, h0, target)
    return _finish(v, c, lab, info.get("names") or model.names, info, h=h, order=order, progress=progress,
                   t_start=t_start, requested=requested, reason="a solid model is meshed by Gmsh",
                   trials=trials, conformal=True, num_threads=threads, inputs=None)
