"""Tetrahedralization: :func:`tetrahedralize`, one or several parts.

Several parts
-------------
:func:`tetrahedralize` takes one closed surface or several (C5, C6 and disc; a
mandible and its teeth). With ``conformal=True`` (default) all part surfaces
go into *one* fTetWild run as a single triangle soup: fTetWild inserts every
input triangle, the interfaces included, as faces of one tetrahedral mesh, so
parts that touch share their interface nodes and faces by construction (no
duplicated nodes, no gaps, no overlaps). Each element is then given to the part
whose closed surface contains its centroid (exact winding number, ray
crossings counted with their orientation); an element inside two parts (input
surfaces that overlap) goes to the one it is deeper in, an element inside none
is dropped. :func:`check_conformity` proves the result: every interface face is
matched by exactly one face of the neighbouring part, with opposite orientation,
and no two nodes coincide.

With ``conformal=False`` each part is meshed on its own (for contact models):
the parts share no nodes, and :func:`find_interfaces` pairs the faces of one
part that lie on another, which :func:`ctkit.export.write_mesh` writes as named
surfaces for contact or tie definitions.

Input checks
------------
See :mod:`ctkit.mesh.parts`: by default (``check_input=True``) an open or
self-intersecting surface is refused with an :class:`~ctkit.errors.InputError`
that says where (mm) and how to repair it.
"""

from __future__ import annotations

import json
import math
import time
from typing import Callable

import numpy as np
import pyvista as pv

from ..errors import InputError, ParameterError
from .grid import VTK_TETRA, tet_grid
from .. import validate
from .settings import MeshSettings, MeshingCancelled, preset_settings
from .parts import check_part, prepare_parts
from .ftetwild import Progress, mesh_once
from .quadratic import to_quadratic
from .gmsh_meshing import ENGINES, choose_engine, is_solid_input, mesh_parts_gmsh, mesh_solid_gmsh

__all__ = ["tetrahedralize", "MAX_ELEMENTS"]


#: Default of ``tetrahedralize(max_elements=...)``: the paper's meshes had 25 000-50 000 elements per bone.
MAX_ELEMENTS = 5_000_000


def _check_count(parts, edge_length: float, target_elements, max_elements) -> None:
    """Refuse an edge length or element target that asks for more than ``max_elements`` tetrahedra."""
    if max_elements is None:
        return
    volume = float(sum(abs(p.volume) for p in parts))
    regular = edge_length ** 3 / (6.0 * math.sqrt(2.0))  # volume of a regular tetrahedron
    estimate = target_elements if target_elements is not None else volume / regular
    if estimate > max_elements:
        suggest = (volume / max_elements * 6.0 * math.sqrt(2.0)) ** (1.0 / 3.0)
        what = (f"target_elements={target_elements}" if target_elements is not None
                else f"edge_length {edge_length:.3g} mm")
        raise ParameterError(
            f"{what} asks for about {estimate:.2g} tetrahedra for {volume:.4g} mm^3 enclosed, more than "
            f"max_elements={max_elements:g}: meshing would take hours and tens of GB; use an edge length of at "
            f"least {suggest:.3g} mm (a mesh of about {max_elements:.0g} elements), or pass max_elements=None "
            "to mesh it anyway"
        )


def _check_sizes(parts, edge_length, epsilon):
    for p in parts:
        if edge_length is not None and edge_length > p.extent:
            raise ParameterError(
                f"edge_length {edge_length:g} mm is larger than part {p.name!r} "
                f"({p.extent:.3g} mm across): the part would be one element or vanish; "
                "choose an edge length a few times smaller than the part"
            )
        if epsilon >= 0.25 * p.extent:
            raise ParameterError(
                f"epsilon {epsilon:g} mm is too large for part {p.name!r} ({p.extent:.3g} mm across): "
                "the envelope would swallow it; use at most a few percent of its size"
            )


def tetrahedralize(
    surface_or_parts,
    *,
    edge_length: float | None = None,
    edge_length_fac: float | None = None,
    epsilon: float | None = None,
    target_elements: int | None = None,
    quality: str | MeshSettings = "default",
    conformal: bool = True,
    order: int = 1,
    check_input: bool = True,
    num_threads: int | None = None,
    progress: Callable[[float, str], object] | None = None,
    engine: str = "ftetwild",
    max_elements: int | None = MAX_ELEMENTS,
) -> pv.UnstructuredGrid:
    """Tetrahedra filling one closed surface, or several parts in one mesh (fTetWild or Gmsh).

    Parameters
    ----------
    surface_or_parts : pyvista.PolyData, list, dict or pyvista.MultiBlock
        A closed triangle surface in world mm, or several (a list; a dict
        name -> surface; a MultiBlock whose block names are the part names).
        With ``engine="gmsh"`` (or ``"auto"``) also a solid model: a
        :class:`ctkit.solid.SolidModel` or the path of a ``.step``/``.stp`` file
        (solids that touch share their faces; overlapping solids are refused).
        The shared-interface surface of
        :func:`ctkit.surface.marching_cubes_labels` (``cell_data["labels"]``)
        is split into one part per label (named ``label<k>``; pass
        ``{name: s for ...}`` from :func:`ctkit.surface.split_labels` to name
        them; :func:`ctkit.surface.label_surfaces` gives touching labels
        single shared interface sheets, which Gmsh needs). Normals should point outward; a surface enclosing a negative
        volume is turned inside out first. Inputs are not modified.
    edge_length : float, optional
        Ideal element edge length in **mm** (fTetWild's ``-l`` takes a fraction
        of the bounding-box diagonal; this is converted). Default: the preset's
        fraction (0.05 of the diagonal). Must be > 0 and no larger than any part.
    edge_length_fac : float, optional
        The same as a fraction of the input's bounding-box diagonal, in (0, 1].
    epsilon : float, optional
        Envelope in **mm**: the largest distance of the mesh boundary from the
        input surface. Default: the preset's fraction (1e-3 of the diagonal).
        The element count follows it more than it follows ``edge_length``.
    target_elements : int, optional
        Aim at this many elements instead of giving ``edge_length`` (the paper's
        meshes had 25 000-50 000 per bone). Search: the first run uses the
        preset's edge length and envelope; then both are scaled together by
        ``s`` with ``n ~ s**-b`` (``b`` = 2 at first, then the slope measured
        between the runs, kept in [1, 3]) until the count is within 20 % of the
        target, at most 4 runs. The run closest to the target is returned; every
        run is recorded in the metadata. A user-given ``epsilon`` stays fixed.
    quality : {"default", "fast"} or MeshSettings
        fTetWild preset (:data:`PRESETS`): ``"default"`` is fTetWild's own
        (slow, best); ``"fast"`` is about three times faster within the ABAQUS
        limits (wider envelope, input decimated first, looser stop energy,
        finer ideal edge) with fewer elements. Explicit
        ``edge_length`` / ``epsilon`` override the preset's.
    conformal : bool
        With several parts: one mesh whose parts share interface nodes (True),
        or each part meshed on its own, sharing no nodes, for contact (False).
    order : {1, 2}
        1: linear tetrahedra (C3D4). 2: quadratic (C3D10) with mid-side nodes
        of boundary edges projected onto the input surface (:func:`to_quadratic`).
    check_input : bool
        Refuse open or self-intersecting surfaces (see the module notes).
        ``False`` hands them to fTetWild as they are.
    num_threads : int, optional
        Threads for fTetWild (default all cores) and Gmsh (default one for
        surfaces, all cores for solid models).
    progress : callable, optional
        ``progress(fraction, message)`` is called as fTetWild moves through its
        stages (fraction in [0, 1]); returning ``False`` stops the run and raises
        :class:`MeshingCancelled`.
    engine : {"ftetwild", "gmsh", "auto"}
        ``"ftetwild"`` (default): fTetWild, robust to open or self-intersecting
        input. ``"gmsh"``: Gmsh (the ``[gmsh]`` extra, GPL-2+; see
        :mod:`ctkit.mesh.gmsh_engine`): the surfaces remeshed at ``edge_length``
        (default 1/75 of the bounding-box diagonal, about fTetWild's default
        element count) and filled by HXT with Netgen optimisation, about ten
        times faster, but it needs closed, manifold, self-intersection-free
        surfaces (always checked) and ignores ``quality``. ``"auto"``: Gmsh when
        it is installed and every surface passes that check, else fTetWild;
        ``field_data["meshing"]`` says which ran and why.
    max_elements : int or None
        Refuse, before the mesher starts, an edge length (or ``target_elements``)
        that would give more than this many tetrahedra, estimated as the
        enclosed volume over that of a regular tetrahedron with the edge
        length (within a factor of about 3 of fTetWild's count): an edge of
        0.02 mm on a 12 mm ball would ask for 1e9 elements, hours and tens of
        GB. Default 5 000 000; ``None`` for no limit.

    Returns
    -------
    pyvista.UnstructuredGrid
        Positively oriented tetrahedra in world mm with ``cell_data["part"]``,
        ``field_data["part_names"]`` and ``field_data["meshing"]`` (see the
        module notes and :func:`meshing_info`).

    Raises
    ------
    ctkit.errors.ParameterError
        Bad sizes (edge length <= 0 or larger than a part, conflicting size
        arguments, unknown preset).
    ctkit.errors.InputError
        An open or self-intersecting surface (says where), a part that has no
        element after meshing, or fTetWild failing.

    Notes
    -----
    fTetWild runs in a child process whose working folder is a temporary one:
    it writes ``__tracked_surface.stl`` into its working folder on every run and
    prints its log, and neither reaches the caller's folder or output. Its
    element count varies from run to run (about +-7 %); the count and the
    settings are recorded in ``field_data["meshing"]``.

    Examples
    --------
    >>> from ctkit.mesh import check_mesh, part_names
    >>> import pyvista as pv
    >>> ball = pv.Icosphere(radius=10.0, nsub=2)
    >>> tets = tetrahedralize(ball, edge_length=5.0, epsilon=0.2, quality="fast")
    >>> bool(tets.n_cells > 50), part_names(tets)
    (True, ['part1'])
    >>> bool(check_mesh(tets).n_errors == 0)
    True
    """
    t_start = time.perf_counter()
    if engine not in ENGINES:
        raise ParameterError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
    preset, settings = preset_settings(quality)
    if order not in (1, 2) or isinstance(order, bool):
        raise ParameterError(f"order must be 1 (C3D4) or 2 (C3D10), got {order!r}")
    if num_threads is None:
        num_threads = 0
    else:
        num_threads = validate.integer(num_threads, "num_threads", lo=1)
    if progress is not None and not callable(progress):
        raise ParameterError("progress must be callable as progress(fraction, message)")
    given = [n for n, v in (("edge_length", edge_length), ("edge_length_fac", edge_length_fac),
                            ("target_elements", target_elements)) if v is not None]
    if len(given) > 1:
        raise ParameterError(f"give only one of edge_length, edge_length_fac and target_elements, got {given}")
    if edge_length is not None:
        edge_length = validate.positive(edge_length, "edge_length", unit="mm")
    if edge_length_fac is not None:
        edge_length_fac = validate.positive(edge_length_fac, "edge_length_fac")
        if edge_length_fac > 1:
            raise ParameterError(f"edge_length_fac is a fraction of the bounding-box diagonal in (0, 1], got {edge_length_fac!r}")
    if epsilon is not None:
        epsilon = validate.positive(epsilon, "epsilon", unit="mm")
    if target_elements is not None:
        target_elements = validate.integer(target_elements, "target_elements", lo=10)

    if engine != "ftetwild" and is_solid_input(surface_or_parts):
        return mesh_solid_gmsh(surface_or_parts, edge_length=edge_length, target_elements=target_elements,
                               order=order, num_threads=num_threads, progress=progress, t_start=t_start,
                               requested=engine)
    parts = prepare_parts(surface_or_parts)
    if max_elements is not None:
        max_elements = validate.integer(max_elements, "max_elements", lo=1)
    if edge_length is not None or target_elements is not None:  # before either engine starts
        _check_count(parts, edge_length if edge_length is not None else 1.0, target_elements, max_elements)
    if engine == "auto" and (epsilon is not None or edge_length_fac is not None):
        chosen, why = "ftetwild", "auto: fTetWild's own size options (epsilon, edge_length_fac) were given"
    else:
        chosen, why = choose_engine(engine, parts, check_input)
    if chosen == "gmsh":
        if epsilon is not None or edge_length_fac is not None:
            raise ParameterError('epsilon and edge_length_fac are fTetWild\'s; with engine="gmsh" give edge_length (mm)')
        try:
            return mesh_parts_gmsh(parts, edge_length=edge_length, target_elements=target_elements,
                                   conformal=conformal, order=order, num_threads=num_threads, progress=progress,
                                   t_start=t_start, requested=engine, reason=why)
        except InputError as exc:
            if engine != "auto":
                raise
            lines = str(exc).splitlines()
            why = f"auto: Gmsh failed ({' '.join(lines[:2])}); fTetWild ran instead"
    tracker0 = Progress(progress, 0.0, 0.02, "", settings)
    tracker0.emit(0.0, "checking the input surfaces")
    for p in parts:
        if p.volume <= 1e-12 * p.extent ** 3:
            raise InputError(f"surface of part {p.name!r} encloses no volume (flat or empty)")
    if check_input and engine == "ftetwild":
        for p in parts:
            check_part(p)

    allpts = np.concatenate([p.points for p in parts])
    diag = float(np.linalg.norm(allpts.max(0) - allpts.min(0)))
    if edge_length_fac is not None:
        edge_length = edge_length_fac * diag
    user_eps = epsilon is not None
    eps0 = epsilon if user_eps else settings.epsilon_fac * diag
    len0 = edge_length if edge_length is not None else settings.edge_length_fac * diag
    _check_sizes(parts, edge_length, eps0)
    _check_count(parts, len0, target_elements, max_elements)

    groups = [parts] if (conformal or len(parts) == 1) else [[p] for p in parts]

    def run(length, eps, lo, hi, label):
        """Mesh every group once; returns points, tets, part ids, per-run infos."""
        all_v, all_c, all_l, infos = [], [], [], []
        n_off = 0
        width = (hi - lo) / len(groups)
        for gi, group in enumerate(groups):
            names = ", ".join(p.name for p in group)
            tag = label + (f"{names}: " if len(groups) > 1 else "")
            tracker = Progress(progress, lo + gi * width, lo + (gi + 1) * width, tag, settings)
            tracker.emit(0.0, "starting fTetWild")
            v, c, lab, info = mesh_once(group, settings, length, eps, num_threads, tracker)
            index = [parts.index(p) for p in group]
            all_v.append(v)
            all_c.append(c + n_off)
            all_l.append(np.asarray(index)[lab])
            n_off += len(v)
            infos.append(info)
        return np.concatenate(all_v), np.concatenate(all_c), np.concatenate(all_l), infos

    trials = []
    if target_elements is None:
        v, c, lab, infos = run(len0, eps0, 0.02, 0.97 if order == 1 else 0.9, "")
        trials.append(dict(edge_length_mm=len0, epsilon_mm=eps0, n_elements=len(c), infos=infos))
        best = (v, c, lab, infos, len0, eps0)
    else:
        scale, slope = 1.0, 2.0
        best, best_err = None, math.inf
        history = []
        max_runs = 4
        for k in range(max_runs):
            length = min(len0 * scale, min(p.extent for p in parts))
            eps = eps0 if user_eps else eps0 * scale
            lo = 0.02 + 0.95 * k / max_runs
            v, c, lab, infos = run(length, eps, lo, lo + 0.95 / max_runs, f"run {k + 1}: ")
            n = len(c)
            trials.append(dict(edge_length_mm=length, epsilon_mm=eps, n_elements=n, infos=infos))
            err = abs(math.log(n / target_elements))
            if err < best_err:
                best, best_err = (v, c, lab, infos, length, eps), err
            history.append((scale, n))
            if abs(n / target_elements - 1.0) <= 0.2:
                break
            if len(history) >= 2:
                (s1, n1), (s2, n2) = history[-2], history[-1]
                if s1 != s2 and n1 != n2:
                    slope = float(np.clip(-math.log(n2 / n1) / math.log(s2 / s1), 1.0, 3.0))
            scale *= (n / target_elements) ** (1.0 / slope)
    v, c, lab, infos, length, eps = best

    counts = np.bincount(lab, minlength=len(parts))
    gone = [parts[i].name for i in range(len(parts)) if counts[i] == 0]
    if gone:
        raise InputError(
            f"part(s) {gone} have no element after meshing: they are thinner than the envelope "
            f"({eps:.3g} mm) or hidden inside another part; give a smaller epsilon and edge_length, "
            "or check that the part surfaces do not overlap"
        )
    order_by_part = np.argsort(lab, kind="stable")  # each part's elements contiguous
    c, lab = c[order_by_part], lab[order_by_part]
    mesh = tet_grid(v, c, VTK_TETRA)
    mesh.cell_data["part"] = lab.astype(np.int32)
    mesh.field_data["part_names"] = np.array([p.name for p in parts])
    if order == 2:
        if progress is not None and progress(0.95, "adding mid-side nodes") is False:
            raise MeshingCancelled("meshing cancelled by the progress callback")
        mesh = to_quadratic(mesh, surface={p.name: p.polydata() for p in parts})
    ftw = infos[0]
    info = dict(
        mesher=f"fTetWild (pytetwild {ftw.get('version', 'unknown')})",
        engine="ftetwild",
        engine_requested=engine,
        engine_reason=why,
        quality=preset,
        settings=settings.as_dict(),
        edge_length_mm=float(length),
        epsilon_mm=float(eps),
        bbox_diagonal_mm=diag,
        num_threads=num_threads,
        conformal=bool(conformal or len(parts) == 1),
        order=order,
        n_elements=int(mesh.n_cells),
        n_nodes=int(mesh.n_points),
        n_flipped=int(sum(i["n_flipped"] for i in infos)),
        seconds=float(time.perf_counter() - t_start),
        ftetwild_seconds=float(sum(i["seconds"] for t in trials for i in t["infos"])),
        ftetwild_cpu_seconds=float(sum(i.get("cpu_seconds", 0.0) for t in trials for i in t["infos"])),
        peak_memory_mb=float(max(i["peak_memory_mb"] for t in trials for i in t["infos"])),
        target_elements=target_elements,
        trials=[dict(edge_length_mm=float(t["edge_length_mm"]), epsilon_mm=float(t["epsilon_mm"]),
                     n_elements=int(t["n_elements"]),
                     seconds=float(sum(i["seconds"] for i in t["infos"])),
                     ftetwild_kwargs=[i["kwargs"] for i in t["infos"]],
                     presimplify=[i.get("presimplify") for i in t["infos"]]) for t in trials],
        parts=[dict(name=p.name, input_triangles=int(len(p.faces)), input_volume_mm3=p.volume,
                    n_elements=int(counts[i])) for i, p in enumerate(parts)],
        ftetwild_cache=[i.get("cache", "off") for t in trials for i in t["infos"]],
        note="fTetWild's element count varies from run to run on the same input (about +-7 %); each result "
             "is kept in the mesh cache (ctkit.mesh.cache), so the same input gives the same mesh again",
    )
    mesh.field_data["meshing"] = np.array([json.dumps(info)])
    if progress is not None and progress(1.0, f"done: {mesh.n_cells} elements") is False:
        raise MeshingCancelled("meshing cancelled by the progress callback")
    return mesh
