"""Volume meshes: tetrahedra from closed surfaces, several parts in one conformal
mesh, and the element-quality check that ABAQUS' Verify Mesh reports.

The paper fitted NURBS patches in SolidWorks only so that ABAQUS could mesh the
bone, then checked the elements with ABAQUS (its Table 2: elements, warnings,
errors). ctkit meshes the adjusted triangle surface directly with fTetWild
(through pytetwild), checks the elements the way ABAQUS reports them
(:func:`check_mesh`), proves that a multi-part mesh is conformal
(:func:`check_conformity`) and leaves the files to :mod:`ctkit.export`.

The volume mesh
---------------
A volume mesh is a :class:`pyvista.UnstructuredGrid` with

* points in world millimetres (float64). Point ``i`` is FE node ``i + 1`` in
  every export (:mod:`ctkit.export`); cell ``j`` is element ``j + 1``;
* cells that are all linear tetrahedra (``VTK_TETRA``, ABAQUS/CalculiX
  ``C3D4``, FEBio ``tet4``) or all quadratic tetrahedra
  (``VTK_QUADRATIC_TETRA``, ``C3D10``, ``tet10``): four corners, then the
  mid-side nodes of the edges 0-1, 1-2, 2-0, 0-3, 1-3, 2-3, the order VTK,
  ABAQUS, CalculiX and FEBio share. Every element is positively oriented:
  corner 3 lies on the side of face 0-1-2 its right-hand normal points to, so
  ``det[p1 - p0, p2 - p0, p3 - p0] > 0`` (ABAQUS and CalculiX stop on negative
  volumes);
* ``cell_data["part"]`` (int32): the part of each element, an index into
  ``field_data["part_names"]`` (one string per part, in input order);
* ``field_data["meshing"]``: one JSON string saying what was run (mesher and
  version, settings in mm and as fractions, element count, time, memory, every
  trial of a ``target_elements`` search); :func:`meshing_info` decodes it.
  fTetWild's element count changes from run to run on the same input (about
  +-7 %, also with one thread), so reports quote this record rather than a
  count measured once.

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
fTetWild meshes triangle soups: holes and self-intersections do not stop it,
it keeps the region its generalised winding number calls inside. For a finite
element model that guess is silently wrong, so by default
(``check_input=True``) an open surface (an edge not used once in each
direction: a hole, or faces facing the wrong way) or one that crosses itself
is refused with an :class:`~ctkit.errors.InputError` that says where (mm) and
how to repair it; ``check_input=False`` hands the soup to fTetWild as it is.
Non-manifold edges of a closed surface (two sheets of a label map touching
along a voxel edge) bound a well-defined volume and are accepted.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
import pyvista as pv

from .errors import CTKitError, InputError, MissingDependencyError, ParameterError

__all__ = [
    "MeshSettings",
    "PRESETS",
    "tetrahedralize",
    "to_quadratic",
    "MeshingCancelled",
    "meshing_info",
    "part_names",
    "orient_elements",
    "QualityCriteria",
    "CRITERIA",
    "QualityReport",
    "check_mesh",
    "element_quality",
    "ConformityReport",
    "check_conformity",
    "Interface",
    "find_interfaces",
    "boundary_faces",
    "TET_FACES",
]

VTK_TETRA = 10
VTK_QUADRATIC_TETRA = 24

#: Local corner numbers of the four faces of a tetrahedron, ABAQUS/CalculiX
#: order (face ``k`` is ``S{k+1}``: 1-2-3, 1-4-2, 2-4-3, 3-4-1 in ABAQUS'
#: 1-based numbering). Each one is listed with its normal pointing *into* the
#: element; reverse it for the outward normal.
TET_FACES = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]], dtype=np.int64)

#: Edges of a tetrahedron in the order of the mid-side nodes 4..9 of a
#: quadratic tetrahedron (VTK, ABAQUS C3D10, FEBio tet10).
TET_EDGES = np.array([[0, 1], [1, 2], [2, 0], [0, 3], [1, 3], [2, 3]], dtype=np.int64)

# equilateral tetrahedron with circumradius R has volume 8 sqrt(3) / 27 R^3
_EQUILATERAL_VOLUME = 8.0 * math.sqrt(3.0) / 27.0


# =========================================================================== validation helpers


def _number(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(v):
        raise ParameterError(f"{name} must be a finite number, got {value!r}")
    return v


def _positive(value, name: str, unit: str = "") -> float:
    v = _number(value, name)
    if v <= 0:
        raise ParameterError(f"{name} must be > 0{unit}, got {value!r}")
    return v


def _count(value, name: str, *, lo: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ParameterError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


# =========================================================================== settings


@dataclass(frozen=True)
class MeshSettings:
    """fTetWild's knobs, as one named preset of :func:`tetrahedralize`.

    Lengths are fractions of the bounding-box diagonal of the input (what
    fTetWild takes); :func:`tetrahedralize` converts its millimetre arguments.

    Attributes
    ----------
    edge_length_fac : float
        Ideal edge length / bounding-box diagonal (fTetWild ``-l``, default 0.05).
    epsilon_fac : float
        Envelope / bounding-box diagonal (fTetWild ``-e``, default 1e-3): the
        largest distance of the mesh boundary from the input surface.
    stop_energy : float
        Optimisation stops once the worst element's conformal AMIPS energy is
        below this (fTetWild ``--stop-energy``, default 10; 3 is a regular tet).
    num_opt_iter : int
        Most optimisation passes (fTetWild ``--max-its``, default 80).
    coarsen : bool
        Coarsen the output as much as quality allows (fTetWild ``--coarsen``).
    simplify : bool
        Let fTetWild simplify the input surface inside the envelope first.
    presimplify : float
        Before fTetWild, remove this fraction of a single part's triangles with
        :func:`ctkit.surface.decimate` (quadric collapse, kept closed and
        manifold), held within half the envelope of the input (0: off). Many
        times faster than fTetWild's own simplification, which then has less
        to do. The mesh boundary stays within 1.5 x the envelope of the input
        in the worst case (measured: within 1 x on the vertebra phantom; see
        ``benchmarks/bench_mesh.py``'s deviation column). Ignored when several
        parts are meshed together (decimating them one by one would break
        their shared interfaces).
    """

    edge_length_fac: float = 0.05
    epsilon_fac: float = 1e-3
    stop_energy: float = 10.0
    num_opt_iter: int = 80
    coarsen: bool = False
    simplify: bool = True
    presimplify: float = 0.0

    def __post_init__(self):
        for name in ("edge_length_fac", "epsilon_fac", "stop_energy"):
            _positive(getattr(self, name), f"MeshSettings.{name}")
        if self.edge_length_fac > 1:
            raise ParameterError(f"MeshSettings.edge_length_fac is a fraction of the diagonal in (0, 1], "
                                 f"got {self.edge_length_fac!r}")
        _count(self.num_opt_iter, "MeshSettings.num_opt_iter", lo=0)
        if not 0.0 <= _number(self.presimplify, "MeshSettings.presimplify") < 1.0:
            raise ParameterError(f"MeshSettings.presimplify is a fraction of the triangles in [0, 1), "
                                 f"got {self.presimplify!r}")

    def as_dict(self) -> dict:
        """Plain-data form."""
        return dataclasses.asdict(self)


#: Named presets. ``"default"`` is fTetWild's own defaults (best quality, slow).
#: ``"fast"`` (chosen with ``benchmarks/bench_mesh.py`` on the vertebra
#: phantom surface, ~24k triangles from the surface stage) changes four knobs:
#:
#: * the envelope is 2e-3 of the diagonal instead of 1e-3 (0.15 mm on a C5,
#:   under half the 0.375 mm pixel): input simplification, triangle insertion
#:   and every optimisation pass have less to do;
#: * two thirds of the input triangles are removed first by
#:   :func:`ctkit.surface.decimate` within half that envelope
#:   (``presimplify``), in a fraction of a second, where fTetWild's own
#:   simplification of the full input took 3-4 s;
#: * the optimisation stops once the worst element's AMIPS energy is below 15
#:   instead of 10; 20 was tried and let a few elements past the ABAQUS
#:   aspect-ratio and face-angle limits in some runs;
#: * a finer ideal edge (0.03 of the diagonal) gives back part of the
#:   elements the wider envelope saves.
#:
#: On the phantom it kept 0 errors and 0 warnings with about 45 % of the
#: defaults' elements, in under a third of their time (the benchmark prints
#: the table, with the same preset forced to the defaults' element count:
#: then it is only about twice as fast).
PRESETS: dict[str, MeshSettings] = {
    "default": MeshSettings(),
    "fast": MeshSettings(edge_length_fac=0.03, epsilon_fac=2e-3, stop_energy=15.0, presimplify=2.0 / 3.0),
}


class MeshingCancelled(CTKitError):
    """The ``progress`` callback of :func:`tetrahedralize` returned ``False``."""


def _settings(quality) -> tuple[str, MeshSettings]:
    if isinstance(quality, MeshSettings):
        return "custom", quality
    if isinstance(quality, str) and quality in PRESETS:
        return quality, PRESETS[quality]
    raise ParameterError(
        f"quality must be one of {sorted(PRESETS)} or a MeshSettings, got {quality!r}"
    )


# =========================================================================== surfaces in


@dataclass(eq=False)
class _Part:
    name: str
    points: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (m, 3) int64, outward
    volume: float

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.points.min(0), self.points.max(0)

    @property
    def extent(self) -> float:
        lo, hi = self.bounds
        return float((hi - lo).max())

    def polydata(self) -> pv.PolyData:
        return pv.PolyData.from_regular_faces(self.points, self.faces)


def _name_parts(surface_or_parts) -> list[tuple[str, object]]:
    obj = surface_or_parts
    if isinstance(obj, pv.PolyData):
        labels = np.asarray(obj.cell_data["labels"]) if "labels" in obj.cell_data else None
        if labels is not None and labels.ndim == 2 and labels.shape[1] == 2:
            # the shared-interface surface of ctkit.surface.marching_cubes_labels
            from .surface import split_labels

            return [(f"label{k}", s) for k, s in split_labels(obj).items()]
        return [("part1", obj)]
    if isinstance(obj, pv.MultiBlock):
        out = []
        for i in range(obj.n_blocks):
            name = obj.get_block_name(i) or f"part{i + 1}"
            out.append((str(name), obj[i]))
        return out
    if isinstance(obj, Mapping):
        out = []
        for key, value in obj.items():
            name = f"label{key}" if isinstance(key, (int, np.integer)) else str(key)
            out.append((name, value))
        return out
    if isinstance(obj, Sequence) and not isinstance(obj, (str, bytes)):
        return [(f"part{i + 1}", v) for i, v in enumerate(obj)]
    raise ParameterError(
        "surface_or_parts must be a pyvista.PolyData, a list of them, a dict name -> PolyData "
        f"or a pyvista.MultiBlock, got {type(obj).__name__}"
    )


def _signed_volume(points: np.ndarray, faces: np.ndarray) -> float:
    t = points[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def _prepare_parts(surface_or_parts) -> list[_Part]:
    named = _name_parts(surface_or_parts)
    if not named:
        raise ParameterError("surface_or_parts is empty: give at least one closed surface")
    names = [n for n, _ in named]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ParameterError(f"part names must be unique, these repeat: {dup}")
    parts = []
    for name, surf in named:
        if not isinstance(surf, pv.PolyData):
            raise ParameterError(
                f"part {name!r} must be a pyvista.PolyData surface, got {type(surf).__name__}"
            )
        if surf.n_points == 0 or np.asarray(surf.faces).size == 0:
            raise InputError(f"part {name!r} has no faces: give a closed triangle surface")
        tri = surf.triangulate() if not surf.is_all_triangles else surf
        tri = tri.clean(tolerance=0.0)
        if np.asarray(tri.faces).size == 0:
            raise InputError(f"part {name!r} has only degenerate faces after merging duplicate points")
        pts = np.asarray(tri.points, dtype=np.float64)
        if not np.isfinite(pts).all():
            raise InputError(f"part {name!r} has NaN or infinite point coordinates")
        faces = np.asarray(tri.faces, dtype=np.int64).reshape(-1, 4)[:, 1:]
        # degenerate triangles (a repeated vertex) carry no area: drop them
        keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
        faces = faces[keep]
        vol = _signed_volume(pts, faces)
        if vol < 0:  # inward normals: turn them outward (the winding numbers need it)
            faces = faces[:, ::-1].copy()
            vol = -vol
        parts.append(_Part(name, pts, faces, vol))
    return parts


def _unique_rows(rows: np.ndarray, *, return_inverse: bool = False, return_counts: bool = False):
    """``np.unique(rows, axis=0)`` for non-negative integer rows, through one int64 code per row.

    Much faster than the structured sort ``axis=0`` uses; rows come out in
    the same (lexicographic) order. Falls back to ``axis=0`` when the code
    would not fit in 62 bits.
    """
    rows = np.asarray(rows, dtype=np.int64)
    if rows.ndim != 2 or len(rows) == 0:
        return np.unique(rows, axis=0, return_inverse=return_inverse, return_counts=return_counts)
    radix = rows.max(0) + 1
    if float(np.prod(radix.astype(float))) >= 2.0 ** 62:
        res = np.unique(rows, axis=0, return_inverse=return_inverse, return_counts=return_counts)
        if return_inverse:
            res = list(res)
            res[1] = res[1].ravel()
            res = tuple(res)
        return res
    code = np.zeros(len(rows), np.int64)
    for j in range(rows.shape[1]):
        code = code * radix[j] + rows[:, j]
    res = np.unique(code, return_inverse=return_inverse, return_counts=return_counts)
    ucode = res[0] if isinstance(res, tuple) else res
    uniq = np.empty((len(ucode), rows.shape[1]), np.int64)
    rem = ucode.copy()
    for j in range(rows.shape[1] - 1, -1, -1):
        uniq[:, j] = rem % radix[j]
        rem //= radix[j]
    if isinstance(res, tuple):
        return (uniq,) + tuple(res[1:])
    return uniq


def _open_edges(part: _Part) -> np.ndarray:
    """Edges where the surface is not closed, shape (k, 2).

    A surface bounds a volume (its winding number is defined everywhere off
    it) when every edge is used as often in one direction as in the other.
    A hole leaves edges used once; faces with flipped orientation leave edges
    used twice the same way. Edges shared by four faces (two sheets touching
    along a line, as label maps make) are closed and pass.
    """
    f = part.faces
    directed = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.sort(directed, axis=1)
    sign = np.where(directed[:, 0] < directed[:, 1], 1, -1)
    uniq, inv = _unique_rows(key, return_inverse=True)
    balance = np.zeros(len(uniq), np.int64)
    np.add.at(balance, inv, sign)
    return uniq[balance != 0]


def _where(points: np.ndarray, k: int = 3) -> str:
    pts = np.asarray(points, float).reshape(-1, 3) + 0.0  # + 0.0: no "-0.0" in messages
    lo, hi = pts.min(0), pts.max(0)
    sample = "; ".join("(" + ", ".join(f"{c:.1f}" for c in p) + ")" for p in pts[:k])
    return (
        f"near {sample} mm (all within x {lo[0]:.1f}..{hi[0]:.1f}, y {lo[1]:.1f}..{hi[1]:.1f}, "
        f"z {lo[2]:.1f}..{hi[2]:.1f} mm)"
    )


def _candidate_pairs(tri: np.ndarray) -> np.ndarray:
    """Pairs (i < j) of triangles whose bounding boxes overlap (grid broad phase)."""
    n = len(tri)
    lo, hi = tri.min(1), tri.max(1)
    size = np.median((hi - lo).max(1))
    if not size > 0:
        size = float((hi - lo).max()) or 1.0
    h = 2.0 * size
    origin = lo.min(0)
    i0 = np.floor((lo - origin) / h).astype(np.int64)
    i1 = np.floor((hi - origin) / h).astype(np.int64)
    dims = i1.max(0) + 1
    span = i1 - i0 + 1
    counts = span.prod(1)
    tri_id = np.repeat(np.arange(n), counts)
    # offsets inside each triangle's block of cells
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    sp = span[tri_id]
    ox = local % sp[:, 0]
    oy = (local // sp[:, 0]) % sp[:, 1]
    oz = local // (sp[:, 0] * sp[:, 1])
    cell = i0[tri_id] + np.stack([ox, oy, oz], axis=1)
    key = (cell[:, 2] * dims[1] + cell[:, 1]) * dims[0] + cell[:, 0]
    order = np.argsort(key, kind="stable")
    key, tri_id = key[order], tri_id[order]
    pairs = []
    d = 1
    while d < len(key):
        same = key[d:] == key[:-d]
        if not same.any():
            break
        a, b = tri_id[:-d][same], tri_id[d:][same]
        pairs.append(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1))
        d += 1
    if not pairs:
        return np.empty((0, 2), np.int64)
    p = _unique_rows(np.concatenate(pairs))
    p = p[p[:, 0] != p[:, 1]]
    overlap = np.all((lo[p[:, 0]] <= hi[p[:, 1]]) & (lo[p[:, 1]] <= hi[p[:, 0]]), axis=1)
    return p[overlap]


def _segments_cross(p, q, a, b, c) -> np.ndarray:
    """Segment p-q meets triangle a-b-c (Moller-Trumbore), arrays of shape (k, 3)."""
    d = q - p
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    ok = np.abs(det) > 1e-12 * scale
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p - a
    u = np.einsum("ij,ij->i", s, h) * inv
    qv = np.cross(s, e1)
    v = np.einsum("ij,ij->i", d, qv) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def _self_intersections(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pairs of triangles that share no vertex and cross each other, shape (k, 2)."""
    tri = points[faces]
    pairs = _candidate_pairs(tri)
    if len(pairs) == 0:
        return pairs
    fa, fb = faces[pairs[:, 0]], faces[pairs[:, 1]]
    share = (fa[:, :, None] == fb[:, None, :]).any(axis=(1, 2))
    pairs = pairs[~share]
    hits = np.zeros(len(pairs), bool)
    for chunk in range(0, len(pairs), 200_000):
        sl = slice(chunk, chunk + 200_000)
        A, B = tri[pairs[sl, 0]], tri[pairs[sl, 1]]
        hit = np.zeros(len(A), bool)
        for X, Y in ((A, B), (B, A)):
            for i, j in ((0, 1), (1, 2), (2, 0)):
                hit |= _segments_cross(X[:, i], X[:, j], Y[:, 0], Y[:, 1], Y[:, 2])
        hits[sl] = hit
    return pairs[hits]


def _check_part(part: _Part) -> None:
    bad = _open_edges(part)
    if len(bad):
        raise InputError(
            f"surface of part {part.name!r} is not closed: {len(bad)} edges are not used once in each "
            f"direction (holes, or faces facing the wrong way), {_where(part.points[bad].mean(1))}. "
            "Repair it before meshing: fill the holes (pyvista `fill_holes(hole_size)` then `clean()`) "
            "and make the normals consistent, or extract the surface again from a label map whose "
            "structure does not touch the image border; or pass check_input=False to let fTetWild "
            "guess the inside (generalised winding number)"
        )
    crossing = _self_intersections(part.points, part.faces)
    if len(crossing):
        where = part.points[part.faces[np.unique(crossing[:, 0])]].mean(1)
        raise InputError(
            f"surface of part {part.name!r} intersects itself: {len(crossing)} pairs of triangles "
            f"cross, {_where(where)}. Repair it: smooth or decimate less (thin walls fold when "
            "reductions pass ~90 %), or remove the crossing triangles and fill the hole; or pass "
            "check_input=False to let fTetWild mesh the region of positive winding number"
        )


# =========================================================================== winding numbers


def _winding_numbers(query: np.ndarray, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Winding number of a closed, outward surface around each query point.

    Counts the crossings of a ray from each point with their orientation (an
    exit through an outward face +1, an entry -1), so a point inside gets 1, a
    point outside 0, also for nested shells. The ray is tilted by an irrational
    slope so that it never runs exactly through an edge or a vertex of a
    surface made on a grid. Triangles are bucketed on a 2-D grid across the ray.
    """
    q = np.asarray(query, float)
    out = np.zeros(len(q), np.int32)
    if len(q) == 0 or len(faces) == 0:
        return out
    shear = np.array([math.sqrt(2.0) * 1e-3, math.sqrt(3.0) * 1e-3])

    def project(x):
        return x[..., :2] - x[..., 2:3] * shear

    tri = points[faces]
    t2 = project(tri)  # (m, 3, 2)
    tz = tri[..., 2]
    q2 = project(q)
    lo, hi = t2.min(1), t2.max(1)
    g_lo, g_hi = lo.min(0), hi.max(0)
    n_cells = int(np.clip(math.sqrt(len(faces) / 2.0), 1, 1024))
    h = np.maximum((g_hi - g_lo) / n_cells, 1e-12)
    i0 = np.clip(np.floor((lo - g_lo) / h).astype(np.int64), 0, n_cells - 1)
    i1 = np.clip(np.floor((hi - g_lo) / h).astype(np.int64), 0, n_cells - 1)
    span = i1 - i0 + 1
    counts = span.prod(1)
    tri_id = np.repeat(np.arange(len(faces)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    sp = span[tri_id]
    cx = i0[tri_id, 0] + local % sp[:, 0]
    cy = i0[tri_id, 1] + local // sp[:, 0]
    key = cy * n_cells + cx
    order = np.argsort(key, kind="stable")
    key, tri_id = key[order], tri_id[order]
    starts = np.searchsorted(key, np.arange(n_cells * n_cells))
    ends = np.searchsorted(key, np.arange(n_cells * n_cells), side="right")

    inside = np.all((q2 >= g_lo) & (q2 <= g_hi), axis=1)
    qi = np.nonzero(inside)[0]
    qc = np.clip(np.floor((q2[qi] - g_lo) / h).astype(np.int64), 0, n_cells - 1)
    qkey = qc[:, 1] * n_cells + qc[:, 0]
    qn = ends[qkey] - starts[qkey]
    budget = 4_000_000
    cum = np.cumsum(qn)
    begin = 0
    while begin < len(qi):
        base = cum[begin - 1] if begin else 0
        stop = int(np.searchsorted(cum, base + budget, side="right"))
        stop = max(stop, begin + 1)
        sel = np.arange(begin, stop)
        n_sel = qn[sel]
        pair_q = np.repeat(sel, n_sel)
        off = np.arange(n_sel.sum()) - np.repeat(np.cumsum(n_sel) - n_sel, n_sel)
        pair_t = tri_id[starts[qkey[pair_q]] + off]
        p = q2[qi[pair_q]]
        a, b, c = t2[pair_t, 0], t2[pair_t, 1], t2[pair_t, 2]

        def cross2(u, v):
            return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

        w0 = cross2(b - a, p - a)
        w1 = cross2(c - b, p - b)
        w2 = cross2(a - c, p - c)
        area = w0 + w1 + w2
        pos = (w0 > 0) & (w1 > 0) & (w2 > 0)
        neg = (w0 < 0) & (w1 < 0) & (w2 < 0)
        hit = pos | neg
        if hit.any():
            zt = tz[pair_t]
            with np.errstate(invalid="ignore", divide="ignore"):
                z = (w1 * zt[:, 0] + w2 * zt[:, 1] + w0 * zt[:, 2]) / area
            above = hit & (z > q[qi[pair_q], 2])
            # projected counter-clockwise (outward normal has +z): the ray leaves
            sign = np.where(area > 0, 1, -1)
            np.add.at(out, qi[pair_q[above]], sign[above])
        begin = stop
    return out


# =========================================================================== fTetWild in a worker process

_WORKER = r"""
import json, os, resource, sys, time
if sys.platform.startswith("linux"):  # die with the parent (a killed kernel leaves no fTetWild behind)
    import ctypes, signal
    try:
        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != int(sys.argv[2]):
        sys.exit(1)
import numpy as np
job = json.loads(sys.argv[1])
data = np.load(job["input"])
import pytetwild
t0 = time.perf_counter()
v, c = pytetwild.tetrahedralize(
    np.ascontiguousarray(data["points"], dtype=np.float64),
    np.ascontiguousarray(data["faces"], dtype=np.int32),
    vtk_ordering=True, quiet=False, loglevel=2, optimize=True, **job["kwargs"])
seconds = time.perf_counter() - t0
np.savez(job["output"], points=np.asarray(v), tets=np.asarray(c))
usage = resource.getrusage(resource.RUSAGE_SELF)
peak = usage.ru_maxrss / 1024.0  # also counts the parent's pages at fork time
try:  # this process's own high-water mark (reset by exec)
    with open("/proc/self/status") as fh:
        peak = next(int(l.split()[1]) / 1024.0 for l in fh if l.startswith("VmHWM:"))
except (OSError, StopIteration, ValueError):
    pass
info = dict(seconds=seconds, cpu_seconds=usage.ru_utime + usage.ru_stime, peak_memory_mb=peak,
            version=getattr(pytetwild, "__version__", "unknown"))
print("CTKIT_DONE " + json.dumps(info), flush=True)
"""

_PASS = re.compile(r"/+ pass (\d+) /+")
_ENERGY = re.compile(r"max_energy = ([0-9.eE+\-]+|inf|nan)")


class _Progress:
    """Maps fTetWild's log lines to ``progress(fraction, message)`` calls."""

    def __init__(self, callback, lo: float, hi: float, label: str, settings: MeshSettings):
        self.callback, self.lo, self.hi, self.label = callback, lo, hi, label
        self.settings = settings
        self.frac = 0.0
        self.first_energy = None
        self.passes = 0
        self.post = False

    def emit(self, frac: float, message: str) -> None:
        self.frac = max(self.frac, min(frac, 1.0))
        if self.callback is not None:
            f = self.lo + (self.hi - self.lo) * self.frac
            if self.callback(float(f), f"{self.label}{message}") is False:
                raise MeshingCancelled("meshing cancelled by the progress callback")

    def line(self, text: str) -> None:
        if self.callback is None:
            return
        if "remove duplicates" in text and self.frac < 0.03:
            self.emit(0.03, "preparing the input surface")
        elif "triangle insertion start" in text:
            self.emit(0.12, "inserting the surface triangles")
        elif text.startswith("initializing"):
            self.emit(0.2, "first optimisation sweep")
        elif (m := _PASS.search(text)) is not None:
            self.passes = int(m.group(1)) + 1
            by_pass = self.passes / max(self.settings.num_opt_iter, 1)
            self.emit(0.3 + 0.6 * min(by_pass, 1.0), f"optimisation pass {self.passes}")
        elif (m := _ENERGY.search(text)) is not None and self.passes and not self.post:
            try:
                e = float(m.group(1))
            except ValueError:
                return
            if self.first_energy is None:
                self.first_energy = e
            stop = self.settings.stop_energy
            if self.first_energy > stop and e > 0:
                by_energy = 1.0 - math.log(max(e, stop) / stop) / math.log(self.first_energy / stop)
                self.emit(0.3 + 0.6 * by_energy, f"optimisation pass {self.passes}, worst energy {e:.3g} "
                          f"(stops below {stop:g})")
        elif "postprocessing" in text:
            self.post = True
            self.emit(0.9, "post-processing")
        elif "Extracting mesh data" in text:
            self.emit(0.95, "extracting the mesh")


def _run_ftetwild(points, faces, kwargs: dict, tracker: _Progress):
    """Run pytetwild in a child process whose working folder is a temporary one.

    fTetWild writes ``__tracked_surface.stl`` (and sometimes ``__cutting.stl``)
    into the working folder and prints its log on the C++ standard output; the
    child keeps both away from the caller, and a crash of the C++ code cannot
    take the caller's interpreter (a notebook kernel) with it.
    """
    try:
        import pytetwild  # noqa: F401  (only to fail early and clearly)
    except ImportError as exc:  # pragma: no cover - pytetwild is a core dependency
        raise MissingDependencyError(
            "tetrahedralize needs pytetwild (fTetWild): pip install pytetwild"
        ) from exc
    tail: deque[str] = deque(maxlen=30)
    with tempfile.TemporaryDirectory(prefix="ctkit-ftetwild-") as tmp:
        inp, outp = os.path.join(tmp, "input.npz"), os.path.join(tmp, "output.npz")
        np.savez(inp, points=points, faces=faces)
        job = json.dumps({"input": inp, "output": outp, "kwargs": kwargs})
        env = dict(os.environ)
        env.setdefault("PYVISTA_OFF_SCREEN", "true")
        info = None
        with subprocess.Popen(
            [sys.executable, "-c", _WORKER, job, str(os.getpid())],
            cwd=tmp,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            errors="replace",
            bufsize=1,
            env=env,
        ) as proc:
            try:
                assert proc.stdout is not None
                for line in proc.stdout:
                    line = line.rstrip()
                    if line.startswith("CTKIT_DONE "):
                        info = json.loads(line[len("CTKIT_DONE "):])
                        continue
                    tail.append(line)
                    tracker.line(line)
                rc = proc.wait()
            except BaseException:
                proc.kill()
                proc.wait()
                raise
        if rc != 0 or info is None or not os.path.exists(outp):
            how = f"signal {-rc}" if rc < 0 else f"exit status {rc}"
            last = "\n".join(list(tail)[-12:])
            raise InputError(
                f"fTetWild stopped with {how} before finishing. Its last log lines:\n{last}\n"
                "Check the input surface (check_input=True reports holes and self-intersections) "
                "or try a larger edge_length/epsilon"
            )
        with np.load(outp) as res:
            v = np.asarray(res["points"], dtype=np.float64)
            c = np.asarray(res["tets"], dtype=np.int64)
    return v, c, info


# =========================================================================== tetrahedra


def _signed_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = points[tets[:, :4]]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


def _orient(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, int]:
    """Swap corners 1 and 2 of negatively oriented linear tetrahedra."""
    vol = _signed_volumes(points, tets)
    neg = vol < 0
    if neg.any():
        tets = tets.copy()
        tets[neg, 1], tets[neg, 2] = tets[neg, 2].copy(), tets[neg, 1].copy()
    return tets, int(neg.sum())


def orient_elements(mesh: pv.UnstructuredGrid) -> tuple[pv.UnstructuredGrid, int]:
    """A copy of a linear tetrahedral mesh with every element positively oriented.

    ABAQUS and CalculiX refuse elements of negative volume ("nonpositive
    jacobian"); meshes from other tools (e.g. ``ImageData.to_tetrahedra``)
    often come the other way round. Point and cell data are kept.

    Returns
    -------
    mesh : pyvista.UnstructuredGrid
    n_flipped : int
        How many elements were reversed.
    """
    cells, celltype = _cells(mesh)
    if celltype != VTK_TETRA:
        vol = _signed_volumes(np.asarray(mesh.points, float), cells)
        if (vol < 0).any():
            raise ParameterError(
                f"{int((vol < 0).sum())} quadratic elements are negatively oriented; orient the linear mesh "
                "first, then make it quadratic (ctkit.mesh.to_quadratic)")
        return mesh.copy(), 0
    tets, n = _orient(np.asarray(mesh.points, float), cells)
    if n == 0:
        return mesh.copy(), 0
    out = _grid(mesh.points, tets, VTK_TETRA)
    for k, v in mesh.point_data.items():
        out.point_data[k] = v
    for k, v in mesh.cell_data.items():
        out.cell_data[k] = v
    for k in mesh.field_data.keys():
        out.field_data[k] = mesh.field_data[k]
    return out, n


def _compact(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(tets)
    if len(used) == len(points):
        return points, tets
    remap = np.full(len(points), -1, np.int64)
    remap[used] = np.arange(len(used))
    return points[used], remap[tets]


def _grid(points: np.ndarray, cells: np.ndarray, celltype: int) -> pv.UnstructuredGrid:
    n, k = cells.shape
    conn = np.hstack([np.full((n, 1), k, np.int64), cells.astype(np.int64)]).ravel()
    return pv.UnstructuredGrid(conn, np.full(n, celltype, np.uint8), np.asarray(points, np.float64))


def _cells(mesh: pv.UnstructuredGrid) -> tuple[np.ndarray, int]:
    """Connectivity (n, 4) or (n, 10) and the common VTK cell type."""
    if not isinstance(mesh, pv.UnstructuredGrid):
        raise ParameterError(f"expected a pyvista.UnstructuredGrid volume mesh, got {type(mesh).__name__}")
    if mesh.n_cells == 0:
        raise InputError("the mesh has no elements")
    types = np.unique(np.asarray(mesh.celltypes))
    if len(types) != 1 or int(types[0]) not in (VTK_TETRA, VTK_QUADRATIC_TETRA):
        raise InputError(
            "expected a mesh of tetrahedra only (VTK_TETRA or VTK_QUADRATIC_TETRA), got VTK cell "
            f"types {types.tolist()}; tetrahedralize the surface with ctkit.mesh.tetrahedralize"
        )
    ct = int(types[0])
    k = 4 if ct == VTK_TETRA else 10
    return np.asarray(mesh.cell_connectivity, dtype=np.int64).reshape(-1, k), ct


def _text_field(mesh, name: str) -> list[str] | None:
    """A string field array, also when stored as UTF-8 bytes (NUL-separated), as VTU files keep it."""
    if name not in mesh.field_data:
        return None
    arr = np.asarray(mesh.field_data[name])
    if arr.dtype.kind in "iu" and arr.ndim == 1:
        return bytes(arr.astype(np.uint8)).decode("utf-8").split("\0")
    return [str(s) for s in arr.ravel()]


def part_names(mesh: pv.UnstructuredGrid) -> list[str]:
    """Part names of a mesh (``field_data["part_names"]``), one per part id.

    A mesh without them gets ``part1``, ``part2``... for its ``cell_data["part"]``
    values, or ``["part1"]`` when it has no part array.
    """
    n_parts = int(np.asarray(mesh.cell_data["part"]).max()) + 1 if "part" in mesh.cell_data else 1
    names = _text_field(mesh, "part_names")
    if names is not None and len(names) >= n_parts:
        return names
    return [f"part{i + 1}" for i in range(n_parts)]


def _parts_of(mesh: pv.UnstructuredGrid) -> np.ndarray:
    if "part" in mesh.cell_data:
        return np.asarray(mesh.cell_data["part"], dtype=np.int64)
    return np.zeros(mesh.n_cells, np.int64)


def meshing_info(mesh: pv.UnstructuredGrid) -> dict:
    """What :func:`tetrahedralize` ran to make ``mesh`` (``field_data["meshing"]``), as a dict.

    Keys include ``mesher``, ``quality``, ``settings`` (the fractions fTetWild
    took), ``edge_length_mm``, ``epsilon_mm``, ``bbox_diagonal_mm``,
    ``n_elements``, ``n_nodes``, ``n_flipped`` (elements re-oriented),
    ``seconds`` (wall clock, all of it), ``ftetwild_seconds`` and
    ``ftetwild_cpu_seconds`` (fTetWild itself; CPU time summed over its
    threads), ``peak_memory_mb`` (of the fTetWild process), ``trials``
    (one entry per fTetWild run, with the input decimation ``presimplify``
    did: triangles in and out, its error bound, its time; ``None`` when it
    did not run) and ``parts``. An empty dict when the mesh
    was not made by ctkit.
    """
    text = _text_field(mesh, "meshing")
    if not text:
        return {}
    return json.loads(text[0])


def _assign_parts(points, tets, parts: list[_Part]) -> np.ndarray:
    """Part index of every tetrahedron (-1: outside every part), by its centroid."""
    cent = points[tets[:, :4]].mean(1)
    inside = np.zeros((len(cent), len(parts)), bool)
    for k, part in enumerate(parts):
        lo, hi = part.bounds
        cand = np.nonzero(np.all((cent >= lo) & (cent <= hi), axis=1))[0]
        if len(cand):
            inside[cand, k] = _winding_numbers(cent[cand], part.points, part.faces) > 0
    n_in = inside.sum(1)
    label = np.where(n_in == 1, inside.argmax(1), -1)
    both = np.nonzero(n_in > 1)[0]
    if len(both):  # overlapping input surfaces: the part the centroid is deeper in
        depth = np.full((len(both), len(parts)), -np.inf)
        for k, part in enumerate(parts):
            rows = inside[both, k]
            if rows.any():
                surf = part.polydata()
                _, closest = surf.find_closest_cell(cent[both[rows]], return_closest_point=True)
                depth[rows, k] = np.linalg.norm(cent[both[rows]] - closest, axis=1)
        label[both] = depth.argmax(1)
    return label


def _ftetwild_kwargs(settings: MeshSettings, diag: float, edge_length: float, epsilon: float,
                     num_threads: int, disable_filtering: bool) -> dict:
    return dict(
        edge_length_fac=float(min(edge_length / diag, 1.0)),
        epsilon=float(epsilon / diag),
        stop_energy=float(settings.stop_energy),
        num_opt_iter=int(settings.num_opt_iter),
        coarsen=bool(settings.coarsen),
        simplify=bool(settings.simplify),
        num_threads=int(num_threads),
        disable_filtering=bool(disable_filtering),
    )


def _mesh_once(parts: list[_Part], settings, edge_length, epsilon, num_threads, tracker):
    """One fTetWild run over all ``parts`` (one soup); returns points, tets, part ids, info."""
    pre = None
    if settings.presimplify > 0 and len(parts) == 1:
        tracker.emit(0.0, "simplifying the input surface")
        pre = _presimplify(parts[0], settings.presimplify, 0.5 * epsilon)
    if pre is not None:
        pts, faces = pre["points"], pre["faces"]
    else:
        pts = np.concatenate([p.points for p in parts])
        offs = np.cumsum([0] + [len(p.points) for p in parts])
        faces = np.concatenate([p.faces + o for p, o in zip(parts, offs[:-1])])
    lo, hi = pts.min(0), pts.max(0)
    diag = float(np.linalg.norm(hi - lo))
    multi = len(parts) > 1
    kwargs = _ftetwild_kwargs(settings, diag, edge_length, epsilon, num_threads, disable_filtering=multi)
    t0 = time.perf_counter()
    v, c, info = _run_ftetwild(pts, faces.astype(np.int32), kwargs, tracker)
    if len(c) == 0:
        raise InputError(
            "fTetWild returned no elements: the surface encloses no volume at this envelope; "
            "check that it is closed, or give a smaller epsilon"
        )
    c, flipped = _orient(v, c)
    if multi:
        tracker.emit(0.97, "assigning elements to parts")
        label = _assign_parts(v, c, parts)
        keep = label >= 0
        c, label = c[keep], label[keep]
    else:
        label = np.zeros(len(c), np.int64)
    v, c = _compact(v, c)
    info = dict(info, wall_seconds=time.perf_counter() - t0, kwargs=kwargs, diag=diag, n_flipped=flipped)
    if pre is not None:
        info["presimplify"] = {k: pre[k] for k in ("n_faces_in", "n_faces_out", "max_error_mm", "seconds")}
    return v, c, label, info


def _presimplify(part: _Part, reduction: float, max_error_mm: float) -> dict | None:
    """``part``'s surface decimated by ``reduction`` within ``max_error_mm``; None when that does not help."""
    from .surface import decimate

    n_in = len(part.faces)
    if n_in * (1.0 - reduction) < 1000:  # small inputs: nothing to gain
        return None
    t0 = time.perf_counter()
    try:
        out = decimate(part.polydata(), target_reduction=float(reduction), max_error_mm=float(max_error_mm))
    except CTKitError:
        return None
    faces = np.asarray(out.faces, dtype=np.int64).reshape(-1, 4)[:, 1:]
    pts = np.asarray(out.points, dtype=np.float64)
    if len(faces) >= n_in or _signed_volume(pts, faces) <= 0:
        return None
    return dict(points=pts, faces=faces, n_faces_in=int(n_in), n_faces_out=int(len(faces)),
                max_error_mm=float(max_error_mm), seconds=time.perf_counter() - t0)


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
) -> pv.UnstructuredGrid:
    """Tetrahedra filling one closed surface, or several parts in one mesh (fTetWild).

    Parameters
    ----------
    surface_or_parts : pyvista.PolyData, list, dict or pyvista.MultiBlock
        A closed triangle surface in world mm, or several (a list; a dict
        name -> surface; a MultiBlock whose block names are the part names).
        The shared-interface surface of
        :func:`ctkit.surface.marching_cubes_labels` (``cell_data["labels"]``)
        is split into one part per label (named ``label<k>``; pass
        ``{name: s for ...}`` from :func:`ctkit.surface.split_labels` to name
        them). Normals should point outward; a surface enclosing a negative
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
        Threads for fTetWild; default all cores.
    progress : callable, optional
        ``progress(fraction, message)`` is called as fTetWild moves through its
        stages (fraction in [0, 1]); returning ``False`` stops the run and raises
        :class:`MeshingCancelled`.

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
    >>> import pyvista as pv
    >>> ball = pv.Icosphere(radius=10.0, nsub=2)
    >>> tets = tetrahedralize(ball, edge_length=5.0, epsilon=0.2, quality="fast")
    >>> bool(tets.n_cells > 50), part_names(tets)
    (True, ['part1'])
    >>> bool(check_mesh(tets).n_errors == 0)
    True
    """
    t_start = time.perf_counter()
    preset, settings = _settings(quality)
    if order not in (1, 2) or isinstance(order, bool):
        raise ParameterError(f"order must be 1 (C3D4) or 2 (C3D10), got {order!r}")
    if num_threads is None:
        num_threads = 0
    else:
        num_threads = _count(num_threads, "num_threads")
    if progress is not None and not callable(progress):
        raise ParameterError("progress must be callable as progress(fraction, message)")
    given = [n for n, v in (("edge_length", edge_length), ("edge_length_fac", edge_length_fac),
                            ("target_elements", target_elements)) if v is not None]
    if len(given) > 1:
        raise ParameterError(f"give only one of edge_length, edge_length_fac and target_elements, got {given}")
    if edge_length is not None:
        edge_length = _positive(edge_length, "edge_length", " mm")
    if edge_length_fac is not None:
        edge_length_fac = _positive(edge_length_fac, "edge_length_fac")
        if edge_length_fac > 1:
            raise ParameterError(f"edge_length_fac is a fraction of the bounding-box diagonal in (0, 1], got {edge_length_fac!r}")
    if epsilon is not None:
        epsilon = _positive(epsilon, "epsilon", " mm")
    if target_elements is not None:
        target_elements = _count(target_elements, "target_elements", lo=10)

    parts = _prepare_parts(surface_or_parts)
    tracker0 = _Progress(progress, 0.0, 0.02, "", settings)
    tracker0.emit(0.0, "checking the input surfaces")
    for p in parts:
        if p.volume <= 1e-12 * p.extent ** 3:
            raise InputError(f"surface of part {p.name!r} encloses no volume (flat or empty)")
    if check_input:
        for p in parts:
            _check_part(p)

    allpts = np.concatenate([p.points for p in parts])
    diag = float(np.linalg.norm(allpts.max(0) - allpts.min(0)))
    if edge_length_fac is not None:
        edge_length = edge_length_fac * diag
    user_eps = epsilon is not None
    eps0 = epsilon if user_eps else settings.epsilon_fac * diag
    len0 = edge_length if edge_length is not None else settings.edge_length_fac * diag
    _check_sizes(parts, edge_length, eps0)

    groups = [parts] if (conformal or len(parts) == 1) else [[p] for p in parts]

    def run(length, eps, lo, hi, label):
        """Mesh every group once; returns points, tets, part ids, per-run infos."""
        all_v, all_c, all_l, infos = [], [], [], []
        n_off = 0
        width = (hi - lo) / len(groups)
        for gi, group in enumerate(groups):
            names = ", ".join(p.name for p in group)
            tag = label + (f"{names}: " if len(groups) > 1 else "")
            tracker = _Progress(progress, lo + gi * width, lo + (gi + 1) * width, tag, settings)
            tracker.emit(0.0, "starting fTetWild")
            v, c, lab, info = _mesh_once(group, settings, length, eps, num_threads, tracker)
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
    mesh = _grid(v, c, VTK_TETRA)
    mesh.cell_data["part"] = lab.astype(np.int32)
    mesh.field_data["part_names"] = np.array([p.name for p in parts])
    if order == 2:
        if progress is not None and progress(0.95, "adding mid-side nodes") is False:
            raise MeshingCancelled("meshing cancelled by the progress callback")
        mesh = to_quadratic(mesh, surface={p.name: p.polydata() for p in parts})
    ftw = infos[0]
    info = dict(
        mesher=f"fTetWild (pytetwild {ftw.get('version', 'unknown')})",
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
        note="fTetWild's element count varies from run to run on the same input (about +-7 %)",
    )
    mesh.field_data["meshing"] = np.array([json.dumps(info)])
    if progress is not None and progress(1.0, f"done: {mesh.n_cells} elements") is False:
        raise MeshingCancelled("meshing cancelled by the progress callback")
    return mesh


# =========================================================================== quadratic elements


def _quadratic_jacobians(x: np.ndarray) -> np.ndarray:
    """det J of quadratic tetrahedra (n, 10, 3) at the 4 corners, the centroid and 4 Gauss points.

    Returned relative to 6 x the volume of the straight-sided element (1 for an
    undistorted element), shape (n, 9).
    """
    a, b = 0.5854101966249685, 0.1381966011250105
    samples = [np.eye(4)[i] for i in range(4)] + [np.full(4, 0.25)]
    samples += [np.roll(np.array([a, b, b, b]), i) for i in range(4)]
    p = x[:, :4]
    v6 = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    out = np.empty((len(x), len(samples)))
    for s, L in enumerate(samples):
        dNdL = np.zeros((10, 4))
        for i in range(4):
            dNdL[i, i] = 4 * L[i] - 1
        for m, (i, j) in enumerate(TET_EDGES):
            dNdL[4 + m, i] = 4 * L[j]
            dNdL[4 + m, j] = 4 * L[i]
        dNdxi = dNdL[:, 1:] - dNdL[:, :1]  # xi_k = L_{k+1}, L_0 = 1 - sum
        J = np.einsum("nai,ak->nik", x, dNdxi)
        out[:, s] = np.linalg.det(J)
    with np.errstate(divide="ignore", invalid="ignore"):
        return out / v6[:, None]


def to_quadratic(mesh: pv.UnstructuredGrid, *, surface=None, min_jacobian: float = 0.2) -> pv.UnstructuredGrid:
    """Quadratic tetrahedra (C3D10) from linear ones, mid-side nodes on the surface.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        Linear tetrahedra (e.g. from :func:`tetrahedralize`).
    surface : pyvista.PolyData or dict of them, optional
        The surface(s) the mesh was made from. The mid-side nodes of edges on
        the mesh boundary and on part interfaces are moved to the closest point
        of these surfaces (so curved bone stays curved); without it every
        mid-side node stays at its edge's midpoint.
    min_jacobian : float
        An element whose Jacobian determinant anywhere (corners, centroid,
        Gauss points) would fall below this fraction of its straight-sided value
        keeps straight edges instead.

    Returns
    -------
    pyvista.UnstructuredGrid
        ``VTK_QUADRATIC_TETRA`` cells; points ``0..n-1`` are the original nodes,
        the mid-side nodes follow. Cell, field and point data of the corners are
        kept (mid-side point data is averaged from the edge's ends).

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> lin = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3]])},
    ...                           np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    >>> quad = to_quadratic(lin)
    >>> quad.n_points, int(quad.celltypes[0])
    (10, 24)
    """
    cells, ct = _cells(mesh)
    if ct != VTK_TETRA:
        raise InputError("to_quadratic needs linear tetrahedra (VTK_TETRA); this mesh is already quadratic")
    pts = np.asarray(mesh.points, np.float64)
    e = np.sort(cells[:, TET_EDGES].reshape(-1, 2), axis=1)
    edges, inverse = _unique_rows(e, return_inverse=True)
    inverse = inverse.reshape(-1, 6)
    mid = 0.5 * (pts[edges[:, 0]] + pts[edges[:, 1]])
    straight = mid.copy()
    n_moved = 0
    if surface is not None:
        surfs = list(surface.values()) if isinstance(surface, Mapping) else (
            list(surface) if isinstance(surface, (list, tuple)) else [surface])
        for s in surfs:
            if not isinstance(s, pv.PolyData):
                raise ParameterError(f"surface must be pyvista.PolyData (or a dict/list of them), got {type(s).__name__}")
        merged = surfs[0] if len(surfs) == 1 else pv.merge(surfs)
        merged = merged.triangulate()
        # edges on the boundary or on an interface between parts
        part = _parts_of(mesh)
        faces = np.sort(cells[:, TET_FACES].reshape(-1, 3), axis=1)
        fkey, finv, fcount = _unique_rows(faces, return_inverse=True, return_counts=True)
        finv = finv.ravel()
        fcell = np.repeat(np.arange(len(cells)), 4)
        on_surface = fcount[finv] == 1
        if part.max() > 0:
            first = np.full(len(fkey), -1, np.int64)
            np.maximum.at(first, finv, part[fcell])
            low = np.full(len(fkey), np.iinfo(np.int64).max)
            np.minimum.at(low, finv, part[fcell])
            on_surface |= (first != low)[finv]
        sel_faces = faces[on_surface]
        fe = np.sort(sel_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        surf_edges = _unique_rows(fe)
        idx = np.searchsorted(edges[:, 0] * len(pts) + edges[:, 1], surf_edges[:, 0] * len(pts) + surf_edges[:, 1])
        if len(idx):
            _, closest = merged.find_closest_cell(mid[idx], return_closest_point=True)
            mid[idx] = closest
        # keep elements valid: straighten the edges of elements that would fold
        for _ in range(4):
            x = np.concatenate([pts[cells], mid[inverse]], axis=1)
            jac = _quadratic_jacobians(x)
            bad = np.nonzero(~(jac.min(1) >= min_jacobian))[0]
            if len(bad) == 0:
                break
            reset = np.unique(inverse[bad])
            mid[reset] = straight[reset]
        n_moved = int(np.count_nonzero(np.any(mid != straight, axis=1)))
    new_cells = np.concatenate([cells, inverse + len(pts)], axis=1)
    out = _grid(np.concatenate([pts, mid]), new_cells, VTK_QUADRATIC_TETRA)
    for name in mesh.cell_data:
        out.cell_data[name] = np.asarray(mesh.cell_data[name])
    for name in mesh.point_data:
        arr = np.asarray(mesh.point_data[name])
        out.point_data[name] = np.concatenate([arr, 0.5 * (arr[edges[:, 0]] + arr[edges[:, 1]])]).astype(arr.dtype)
    for name in mesh.field_data:
        out.field_data[name] = np.asarray(mesh.field_data[name])
    if "meshing" in mesh.field_data:
        info = meshing_info(mesh)
        info.update(order=2, n_nodes=int(out.n_points), n_midside_projected=n_moved)
        out.field_data["meshing"] = np.array([json.dumps(info)])
    return out


# =========================================================================== element quality


def element_quality(points: np.ndarray, tets: np.ndarray) -> dict[str, np.ndarray]:
    """Shape measures of linear tetrahedra (corner nodes), one value per element.

    Parameters
    ----------
    points : ndarray, shape (n_points, 3)
        Node coordinates (mm).
    tets : ndarray, shape (n_elements, 4) or (n_elements, 10)
        Connectivity; only the four corners are used.

    Returns
    -------
    dict of str to ndarray, each shape (n_elements,)
        ``volume`` (signed, mm^3); ``shape_factor`` (ABAQUS: volume over that
        of the equilateral tetrahedron with the same circumradius; 1 ideal,
        <= 0 inverted); ``scaled_jacobian`` (Verdict: 6 V sqrt(2) over the
        largest product of the three edge lengths at a corner; 1 ideal);
        ``aspect_ratio`` (ABAQUS: longest over shortest edge; 1 ideal);
        ``radius_ratio`` (Verdict: circumradius over three times the inradius;
        1 ideal); ``min_dihedral``/``max_dihedral`` (degrees; 70.53 ideal);
        ``min_face_angle``/``max_face_angle`` (corner angles of the faces,
        degrees; 60 ideal).

    Examples
    --------
    >>> import numpy as np
    >>> s = np.sqrt(8 / 9), np.sqrt(2 / 9), np.sqrt(2 / 3)
    >>> regular = np.array([[0, 0, 1], [s[0], 0, -1 / 3], [-s[1], s[2], -1 / 3], [-s[1], -s[2], -1 / 3]])
    >>> q = element_quality(regular, np.array([[0, 2, 1, 3]]))
    >>> [round(float(q[k][0]), 3) for k in ("shape_factor", "scaled_jacobian", "aspect_ratio", "radius_ratio")]
    [1.0, 1.0, 1.0, 1.0]
    >>> round(float(q["min_dihedral"][0]), 2)
    70.53
    """
    x = np.asarray(points, np.float64)[np.asarray(tets)[:, :4]]
    p0, p1, p2, p3 = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    a, b, c = p1 - p0, p2 - p0, p3 - p0
    v6 = np.einsum("ij,ij->i", a, np.cross(b, c))
    vol = v6 / 6.0
    # edges in TET_EDGES order: 01, 12, 20, 03, 13, 23
    ev = np.stack([p1 - p0, p2 - p1, p0 - p2, p3 - p0, p3 - p1, p3 - p2], axis=1)
    el = np.linalg.norm(ev, axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        aspect = el.max(1) / el.min(1)
        # corner edge-length products: corner 0 -> edges 01, 20, 03; 1 -> 01, 12, 13; ...
        lam = np.stack([el[:, 0] * el[:, 2] * el[:, 3], el[:, 0] * el[:, 1] * el[:, 4],
                        el[:, 1] * el[:, 2] * el[:, 5], el[:, 3] * el[:, 4] * el[:, 5]], axis=1)
        sj = v6 * math.sqrt(2.0) / lam.max(1)
        num = (np.einsum("ij,ij->i", a, a)[:, None] * np.cross(b, c)
               + np.einsum("ij,ij->i", b, b)[:, None] * np.cross(c, a)
               + np.einsum("ij,ij->i", c, c)[:, None] * np.cross(a, b))
        R = np.linalg.norm(num, axis=1) / (2.0 * np.abs(v6))
        # outward face normals; face k is opposite corner k
        opp = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]
        normals, areas = [], []
        for i, j, k in opp:
            n = np.cross(x[:, j] - x[:, i], x[:, k] - x[:, i])
            area2 = np.linalg.norm(n, axis=1)
            normals.append(n / area2[:, None])
            areas.append(0.5 * area2)
        areas = np.stack(areas, axis=1)
        r_in = 3.0 * np.abs(vol) / areas.sum(1)
        radius_ratio = R / (3.0 * r_in)
        shape_factor = vol / (_EQUILATERAL_VOLUME * R ** 3)
        shape_factor = np.where(np.isfinite(shape_factor), shape_factor, 0.0)
        # dihedral angle along the edge shared by faces k, l: pi - angle between outward normals
        dih = []
        for k in range(4):
            for m in range(k + 1, 4):
                cosang = np.einsum("ij,ij->i", normals[k], normals[m])
                dih.append(180.0 - np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
        dih = np.stack(dih, axis=1)
        # face corner angles
        fang = []
        for f in TET_FACES:
            for t in range(3):
                o, u, w = x[:, f[t]], x[:, f[(t + 1) % 3]], x[:, f[(t + 2) % 3]]
                d1, d2 = u - o, w - o
                cosang = np.einsum("ij,ij->i", d1, d2) / (np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1))
                fang.append(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
        fang = np.stack(fang, axis=1)
    fang = np.nan_to_num(fang, nan=0.0)
    dih = np.nan_to_num(dih, nan=0.0)
    return {
        "volume": vol,
        "shape_factor": shape_factor,
        "scaled_jacobian": np.nan_to_num(sj, nan=0.0),
        "aspect_ratio": np.nan_to_num(aspect, nan=np.inf),
        "radius_ratio": np.nan_to_num(radius_ratio, nan=np.inf),
        "min_dihedral": dih.min(1),
        "max_dihedral": dih.max(1),
        "min_face_angle": fang.min(1),
        "max_face_angle": fang.max(1),
    }


@dataclass(frozen=True)
class QualityCriteria:
    """Limits of :func:`check_mesh`; an element outside a warning limit is a warning.

    The ABAQUS defaults (:data:`CRITERIA` ``["abaqus"]``) are the Verify Mesh
    limits for tetrahedra as commonly quoted (third-party material, not
    ABAQUS' own pages): shape factor below 1e-4, a face corner angle below 5 or
    above 170 degrees, or an aspect ratio (longest / shortest edge) above 10.
    An element with zero or negative volume is an error (the analysis would stop);
    for quadratic elements so is a Jacobian determinant <= 0 anywhere
    (corners, centroid, Gauss points).

    Attributes
    ----------
    shape_factor_min : float
    face_angle_min : float
        Degrees.
    face_angle_max : float
        Degrees.
    aspect_ratio_max : float
    min_volume : float
        Volumes at or below this (mm^3) are errors.
    name : str
    """

    shape_factor_min: float = 1e-4
    face_angle_min: float = 5.0
    face_angle_max: float = 170.0
    aspect_ratio_max: float = 10.0
    min_volume: float = 0.0
    name: str = "abaqus"

    def describe(self) -> list[tuple[str, str, str]]:
        """(criterion, limit, kind) rows for reports."""
        return [
            ("shape_factor", f"< {self.shape_factor_min:g}", "warning"),
            ("min_face_angle", f"< {self.face_angle_min:g} deg", "warning"),
            ("max_face_angle", f"> {self.face_angle_max:g} deg", "warning"),
            ("aspect_ratio", f"> {self.aspect_ratio_max:g}", "warning"),
            ("volume", f"<= {self.min_volume:g} mm^3", "error"),
        ]


#: Named criteria sets for :func:`check_mesh`.
CRITERIA: dict[str, QualityCriteria] = {"abaqus": QualityCriteria()}


@dataclass(frozen=True)
class PartQuality:
    """One row of a :class:`QualityReport` table (the paper's Table 2)."""

    part: str
    elements: int
    warnings: int
    errors: int

    @property
    def warnings_pct(self) -> float:
        return 100.0 * self.warnings / self.elements if self.elements else 0.0

    @property
    def errors_pct(self) -> float:
        return 100.0 * self.errors / self.elements if self.elements else 0.0


@dataclass(frozen=True, eq=False)
class QualityReport:
    """What :func:`check_mesh` found, per element and per part.

    Attributes
    ----------
    criteria : QualityCriteria
    metrics : dict of str to ndarray
        Per element (index = cell id): see :func:`element_quality`; quadratic
        meshes add ``min_jacobian`` (smallest det J over the element relative
        to its straight-sided value).
    failed : dict of str to ndarray
        Criterion name -> ids of the elements failing it.
    warning_ids, error_ids : ndarray of int
        Elements with at least one warning (and no error) / with an error. A
        viewer highlights these cells.
    parts : tuple of PartQuality
        One row per part (and no total row; see :meth:`table`).
    """

    criteria: QualityCriteria
    metrics: dict = field(repr=False)
    failed: dict = field(repr=False)
    warning_ids: np.ndarray = field(repr=False)
    error_ids: np.ndarray = field(repr=False)
    parts: tuple

    @property
    def n_elements(self) -> int:
        return int(len(self.metrics["volume"]))

    @property
    def n_warnings(self) -> int:
        return int(len(self.warning_ids))

    @property
    def n_errors(self) -> int:
        return int(len(self.error_ids))

    @property
    def warnings_pct(self) -> float:
        return 100.0 * self.n_warnings / self.n_elements if self.n_elements else 0.0

    @property
    def errors_pct(self) -> float:
        return 100.0 * self.n_errors / self.n_elements if self.n_elements else 0.0

    @property
    def ok(self) -> bool:
        """True when no element is an error."""
        return self.n_errors == 0

    def summary(self) -> dict[str, float]:
        """Worst values over the mesh: min shape factor, min/max face angle..."""
        m = self.metrics
        return {
            "min_volume": float(m["volume"].min()),
            "min_shape_factor": float(m["shape_factor"].min()),
            "min_scaled_jacobian": float(m["scaled_jacobian"].min()),
            "max_aspect_ratio": float(m["aspect_ratio"].max()),
            "max_radius_ratio": float(m["radius_ratio"].max()),
            "min_dihedral": float(m["min_dihedral"].min()),
            "max_dihedral": float(m["max_dihedral"].max()),
            "min_face_angle": float(m["min_face_angle"].min()),
            "max_face_angle": float(m["max_face_angle"].max()),
        }

    def table(self) -> list[dict]:
        """Rows like the paper's Table 2: part, elements, warnings (%), errors (%); a total row last."""
        rows = [dict(part=p.part, elements=p.elements, warnings=p.warnings, warnings_pct=p.warnings_pct,
                     errors=p.errors, errors_pct=p.errors_pct) for p in self.parts]
        if len(rows) > 1:
            rows.append(dict(part="total", elements=self.n_elements, warnings=self.n_warnings,
                             warnings_pct=self.warnings_pct, errors=self.n_errors, errors_pct=self.errors_pct))
        return rows

    def to_text(self) -> str:
        """The table and the worst values as plain text."""
        lines = [f"{'part':<16}{'elements':>10}{'warnings':>10}{'%':>9}{'errors':>8}{'%':>9}"]
        for r in self.table():
            lines.append(f"{r['part']:<16}{r['elements']:>10}{r['warnings']:>10}{r['warnings_pct']:>9.3f}"
                         f"{r['errors']:>8}{r['errors_pct']:>9.3f}")
        s = self.summary()
        lines.append(
            f"worst: shape factor {s['min_shape_factor']:.3g}, face angles {s['min_face_angle']:.1f}-"
            f"{s['max_face_angle']:.1f} deg, aspect ratio {s['max_aspect_ratio']:.2f}, "
            f"dihedral {s['min_dihedral']:.1f}-{s['max_dihedral']:.1f} deg"
        )
        lines.append("criteria (" + self.criteria.name + "): " + "; ".join(
            f"{k} {lim} -> {kind}" for k, lim, kind in self.criteria.describe()))
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_text()

    def _repr_html_(self) -> str:
        head = "".join(f"<th>{h}</th>" for h in ("Part", "Elements", "Warnings", "%", "Errors", "%"))
        body = []
        for r in self.table():
            style = ' style="font-weight:bold"' if r["part"] == "total" else ""
            body.append(
                f"<tr{style}><td>{html.escape(str(r['part']))}</td><td>{r['elements']}</td>"
                f"<td>{r['warnings']}</td><td>{r['warnings_pct']:.3f}</td>"
                f"<td>{r['errors']}</td><td>{r['errors_pct']:.3f}</td></tr>"
            )
        s = self.summary()
        worst = (
            f"min shape factor {s['min_shape_factor']:.3g}; face angles {s['min_face_angle']:.1f}&ndash;"
            f"{s['max_face_angle']:.1f}&deg;; max aspect ratio {s['max_aspect_ratio']:.2f}; "
            f"dihedral angles {s['min_dihedral']:.1f}&ndash;{s['max_dihedral']:.1f}&deg;; "
            f"min scaled Jacobian {s['min_scaled_jacobian']:.3f}"
        )
        crit = "; ".join(f"{html.escape(k)} {html.escape(lim)} &rarr; {kind}"
                         for k, lim, kind in self.criteria.describe())
        return (
            f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            f"<p>Worst: {worst}.<br>Criteria ({html.escape(self.criteria.name)}): {crit}.</p>"
        )

    def histograms(self, *, metrics=("shape_factor", "aspect_ratio", "min_dihedral", "min_face_angle"),
                   bins: int = 50):
        """A matplotlib figure with one histogram per metric, the warning limits drawn in red."""
        import matplotlib.pyplot as plt

        limits = {
            "shape_factor": [self.criteria.shape_factor_min],
            "aspect_ratio": [self.criteria.aspect_ratio_max],
            "min_face_angle": [self.criteria.face_angle_min],
            "max_face_angle": [self.criteria.face_angle_max],
        }
        fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 2.8), squeeze=False)
        for ax, name in zip(axes[0], metrics):
            if name not in self.metrics:
                raise ParameterError(f"unknown metric {name!r}; choose from {sorted(self.metrics)}")
            values = np.asarray(self.metrics[name], float)
            ax.hist(values[np.isfinite(values)], bins=bins, color="0.4")
            for lim in limits.get(name, []):
                ax.axvline(lim, color="red", lw=1)
            ax.set_yscale("log")
            ax.set_title(name.replace("_", " "), fontsize=9)
            ax.tick_params(labelsize=8)
        axes[0][0].set_ylabel("elements", fontsize=9)
        fig.tight_layout()
        return fig


def check_mesh(mesh: pv.UnstructuredGrid, *, criteria: str | QualityCriteria = "abaqus") -> QualityReport:
    """Element quality as ABAQUS' Verify Mesh reports it: warnings, errors, per part.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        Linear or quadratic tetrahedra; ``cell_data["part"]`` and
        ``field_data["part_names"]`` give the per-part rows when present.
    criteria : "abaqus" or QualityCriteria
        The limits (see :class:`QualityCriteria`; change one with
        ``dataclasses.replace(CRITERIA["abaqus"], aspect_ratio_max=5)``).

    Returns
    -------
    QualityReport
        Per-element metrics, the failing element ids per criterion, and a
        table like the paper's Table 2 (renders as HTML in a notebook).

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> pts = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1e-5]])
    >>> mesh = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3], [0, 4, 1, 2]])}, pts)
    >>> report = check_mesh(mesh)
    >>> report.n_elements, report.n_warnings, report.n_errors
    (2, 1, 0)
    >>> report.warning_ids.tolist()
    [1]
    """
    if isinstance(criteria, str):
        if criteria not in CRITERIA:
            raise ParameterError(f"criteria must be one of {sorted(CRITERIA)} or a QualityCriteria, got {criteria!r}")
        crit = CRITERIA[criteria]
    elif isinstance(criteria, QualityCriteria):
        crit = criteria
    else:
        raise ParameterError(f"criteria must be a name or a QualityCriteria, got {type(criteria).__name__}")
    cells, ct = _cells(mesh)
    pts = np.asarray(mesh.points, np.float64)
    m = element_quality(pts, cells)
    failed = {
        "shape_factor": np.nonzero(m["shape_factor"] < crit.shape_factor_min)[0],
        "min_face_angle": np.nonzero(m["min_face_angle"] < crit.face_angle_min)[0],
        "max_face_angle": np.nonzero(m["max_face_angle"] > crit.face_angle_max)[0],
        "aspect_ratio": np.nonzero(m["aspect_ratio"] > crit.aspect_ratio_max)[0],
        "volume": np.nonzero(m["volume"] <= crit.min_volume)[0],
    }
    err = np.zeros(len(cells), bool)
    err[failed["volume"]] = True
    if ct == VTK_QUADRATIC_TETRA:
        jac = _quadratic_jacobians(pts[cells])
        m["min_jacobian"] = np.nan_to_num(jac.min(1), nan=-np.inf)
        failed["jacobian"] = np.nonzero(~(jac.min(1) > 0) & (m["volume"] > crit.min_volume))[0]
        err[failed["jacobian"]] = True
    warn = np.zeros(len(cells), bool)
    for k in ("shape_factor", "min_face_angle", "max_face_angle", "aspect_ratio"):
        warn[failed[k]] = True
    warn &= ~err
    part = _parts_of(mesh)
    names = part_names(mesh)
    rows = []
    for i, name in enumerate(names):
        sel = part == i
        if sel.any():
            rows.append(PartQuality(name, int(sel.sum()), int((warn & sel).sum()), int((err & sel).sum())))
    return QualityReport(crit, m, failed, np.nonzero(warn)[0], np.nonzero(err)[0], tuple(rows))


# =========================================================================== conformity and interfaces


def _face_table(cells: np.ndarray):
    """All element faces: sorted key (n*4, 3), owner cell, local face, orientation parity."""
    f = cells[:, TET_FACES].reshape(-1, 3)
    order = np.argsort(f, axis=1)
    key = np.take_along_axis(f, order, axis=1)
    # parity of the permutation that sorts the face: even -> same orientation as the key
    inv = (order[:, 0] > order[:, 1]).astype(int) + (order[:, 0] > order[:, 2]) + (order[:, 1] > order[:, 2])
    parity = inv % 2
    owner = np.repeat(np.arange(len(cells)), 4)
    local = np.tile(np.arange(4), len(cells))
    return key, owner, local, parity


def boundary_faces(mesh: pv.UnstructuredGrid, *, parts=None) -> np.ndarray:
    """Element faces on the outside of a part: (cell id, local face) pairs, shape (n, 2).

    A face is on the outside of its part when no element of the same part shares
    it: the mesh boundary and, in a conformal multi-part mesh, the interfaces.
    Local face numbers follow :data:`TET_FACES` (ABAQUS ``S1``..``S4`` minus one).

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
    parts : str, int or list of them, optional
        Only faces of these parts (names or part ids); default all.

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> tet = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3]])},
    ...                           np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    >>> boundary_faces(tet).tolist()
    [[0, 0], [0, 1], [0, 2], [0, 3]]
    """
    cells, _ = _cells(mesh)
    part = _parts_of(mesh)
    key, owner, local, _ = _face_table(cells)
    full = np.concatenate([key, part[owner][:, None]], axis=1)
    _, inv, counts = _unique_rows(full, return_inverse=True, return_counts=True)
    sel = counts[inv.ravel()] == 1
    if parts is not None:
        names = part_names(mesh)
        want = []
        for p in ([parts] if isinstance(parts, (str, int, np.integer)) else parts):
            if isinstance(p, str):
                if p not in names:
                    raise ParameterError(f"unknown part {p!r}; the mesh has {names}")
                want.append(names.index(p))
            else:
                want.append(int(p))
        sel &= np.isin(part[owner], want)
    return np.stack([owner[sel], local[sel]], axis=1)


@dataclass(frozen=True, eq=False)
class Interface:
    """Faces where two parts meet.

    Attributes
    ----------
    part_a, part_b : str
        The two parts (``part_a`` first in part order).
    faces_a, faces_b : ndarray, shape (n, 2)
        (cell id, local face) of the faces on each side; in a conformal mesh
        row ``i`` of both is the same geometric face.
    nodes_a, nodes_b : ndarray of int
        Point ids on each side; the same array when the nodes are shared.
    shared : bool
        True when the two sides share nodes (conformal), False for parts meshed
        separately whose faces were paired by distance.
    """

    part_a: str
    part_b: str
    faces_a: np.ndarray = field(repr=False)
    faces_b: np.ndarray = field(repr=False)
    nodes_a: np.ndarray = field(repr=False)
    nodes_b: np.ndarray = field(repr=False)
    shared: bool

    @property
    def n_faces(self) -> int:
        return int(max(len(self.faces_a), len(self.faces_b)))


def _mesh_scale(pts: np.ndarray) -> float:
    return float(np.linalg.norm(pts.max(0) - pts.min(0))) if len(pts) else 1.0


def _shared_interfaces(part, names, key, owner, local, inv, counts) -> list[Interface]:
    """Interfaces made of faces that two elements of different parts share."""
    out = []
    pair_faces = np.nonzero(counts == 2)[0]
    if len(pair_faces) == 0:
        return out
    order = np.argsort(inv, kind="stable")
    starts = np.searchsorted(inv[order], pair_faces)
    r0, r1 = order[starts], order[starts + 1]
    pa, pb = part[owner[r0]], part[owner[r1]]
    diff = pa != pb
    r0, r1, pa, pb = r0[diff], r1[diff], pa[diff], pb[diff]
    swap = pa > pb
    r0, r1 = np.where(swap, r1, r0), np.where(swap, r0, r1)
    pa, pb = np.minimum(pa, pb), np.maximum(pa, pb)
    for a, b in sorted(set(zip(pa.tolist(), pb.tolist()))):
        sel = (pa == a) & (pb == b)
        fa = np.stack([owner[r0[sel]], local[r0[sel]]], axis=1)
        fb = np.stack([owner[r1[sel]], local[r1[sel]]], axis=1)
        nodes = np.unique(key[r0[sel]])
        out.append(Interface(names[a], names[b], fa, fb, nodes, nodes, True))
    return out


def find_interfaces(mesh: pv.UnstructuredGrid, *, tol: float | None = None) -> list[Interface]:
    """Faces where parts meet: shared faces, or faces of one part lying on another.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        A multi-part mesh (``cell_data["part"]``).
    tol : float, optional
        For parts that share no nodes (meshed with ``conformal=False``): a
        boundary face of one part whose centroid is within ``tol`` mm of another
        part's boundary, and that faces it (normals more than 120 degrees
        apart), belongs to their interface. Default: three times the
        meshing envelope (``meshing_info(mesh)["epsilon_mm"]``) or 10 % of the
        median boundary edge, whichever is larger.

    Returns
    -------
    list of Interface
        One per pair of parts that meet, in part order.

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> pts = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]])
    >>> two = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3], [0, 2, 1, 4]])}, pts)
    >>> two.cell_data["part"] = np.array([0, 1])
    >>> [(i.part_a, i.part_b, i.n_faces, i.shared) for i in find_interfaces(two)]
    [('part1', 'part2', 1, True)]
    """
    cells, _ = _cells(mesh)
    part = _parts_of(mesh)
    names = part_names(mesh)
    pts = np.asarray(mesh.points, np.float64)
    key, owner, local, _ = _face_table(cells[:, :4])
    uniq, inv, counts = _unique_rows(key, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    out = _shared_interfaces(part, names, key, owner, local, inv, counts)
    # faces of different parts that lie on each other without sharing nodes
    bnd = boundary_faces(mesh)
    if len(bnd) and part.max() > 0:
        on_outside = counts[inv[bnd[:, 0] * 4 + bnd[:, 1]]] == 1
        bnd = bnd[on_outside]
        if len(bnd):
            tri = pts[cells[bnd[:, 0][:, None], TET_FACES[bnd[:, 1]]]]
            cent = tri.mean(1)
            if tol is None:
                edge = np.median(np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1))
                eps = meshing_info(mesh).get("epsilon_mm", 0.0)
                tol = max(3.0 * eps, 0.1 * edge)
            tol = _positive(tol, "tol", " mm")
            bpart = part[bnd[:, 0]]
            # outward normals (the face table lists faces with their normal pointing in)
            nrm = -np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
            found = {}

            def facing(src, dst):
                """Faces of ``src`` within tol of the faces ``dst`` and facing them."""
                surf = pv.PolyData.from_regular_faces(tri[dst].reshape(-1, 3), np.arange(3 * len(dst)).reshape(-1, 3))
                cell, closest = surf.find_closest_cell(cent[src], return_closest_point=True)
                near = np.linalg.norm(cent[src] - closest, axis=1) <= tol
                opposite = np.einsum("ij,ij->i", nrm[src], nrm[dst[cell]]) < -0.5
                return src[near & opposite]

            for a in np.unique(bpart):
                for b in np.unique(bpart):
                    if b <= a:
                        continue
                    ia, ib = np.nonzero(bpart == a)[0], np.nonzero(bpart == b)[0]
                    near_a = facing(ia, ib)
                    if len(near_a):
                        found[(a, b)] = (near_a, facing(ib, ia))
            for (a, b), (na, nb) in sorted(found.items()):
                fa, fb = bnd[na], bnd[nb]
                nodes_a = np.unique(cells[fa[:, 0][:, None], TET_FACES[fa[:, 1]]])
                nodes_b = np.unique(cells[fb[:, 0][:, None], TET_FACES[fb[:, 1]]])
                out.append(Interface(names[a], names[b], fa, fb, nodes_a, nodes_b, False))
    return out


@dataclass(frozen=True, eq=False)
class ConformityReport:
    """What :func:`check_conformity` found. ``bool(report)`` is ``report.conformal``.

    Attributes
    ----------
    conformal : bool
        No duplicated or unused node, no face shared by more than two elements
        or twice with the same orientation, no inverted element, and every
        interface face matched one to one by a face of the other part.
    n_nodes, n_elements : int
    duplicate_nodes : ndarray, shape (k, 2)
        Pairs of point ids closer than the tolerance.
    unused_nodes : int
        Points no element uses.
    nonmanifold_faces : int
        Faces shared by three or more elements.
    same_orientation_faces : int
        Faces shared by two elements that lie on the same side (overlap).
    inverted_elements : int
        Elements with zero or negative volume.
    unmatched_faces : int
        Boundary faces lying on another boundary face without sharing its nodes
        (cracks or separately meshed parts).
    unshared_contacts : tuple of (str, str, int)
        Pairs of parts whose outer faces face each other within the
        :func:`find_interfaces` distance without being shared, with the number
        of such faces. For a pair that also shares an interface these are the
        thin gap at the rim of the contact (information, not a defect); a pair
        that shares no face at all was meshed apart and makes the mesh
        non-conformal.
    interfaces : tuple of dict
        Per pair of parts: ``part_a``, ``part_b``, ``faces_a``, ``faces_b``,
        ``matched`` (faces present on both sides as one face), ``nodes``.
    """

    conformal: bool
    n_nodes: int
    n_elements: int
    duplicate_nodes: np.ndarray = field(repr=False)
    unused_nodes: int
    nonmanifold_faces: int
    same_orientation_faces: int
    inverted_elements: int
    unmatched_faces: int
    unshared_contacts: tuple
    interfaces: tuple

    def __bool__(self) -> bool:
        return bool(self.conformal)

    def problems(self) -> list[str]:
        """Plain-language list of what breaks conformity (empty when conformal)."""
        out = []
        if len(self.duplicate_nodes):
            out.append(f"{len(self.duplicate_nodes)} pairs of coincident nodes")
        if self.unused_nodes:
            out.append(f"{self.unused_nodes} nodes used by no element")
        if self.nonmanifold_faces:
            out.append(f"{self.nonmanifold_faces} faces shared by 3+ elements")
        if self.same_orientation_faces:
            out.append(f"{self.same_orientation_faces} shared faces with elements on the same side (overlap)")
        if self.inverted_elements:
            out.append(f"{self.inverted_elements} elements with zero or negative volume")
        if self.unmatched_faces:
            out.append(f"{self.unmatched_faces} faces lying on another face without sharing its nodes")
        shared = {(i["part_a"], i["part_b"]) for i in self.interfaces}
        for a, b, n in self.unshared_contacts:
            if (a, b) not in shared:
                out.append(f"parts {a} and {b} touch over {n} faces without sharing any")
        for i in self.interfaces:
            if not (i["faces_a"] == i["faces_b"] == i["matched"]):
                out.append(f"interface {i['part_a']}/{i['part_b']}: {i['faces_a']} vs {i['faces_b']} faces, "
                           f"{i['matched']} matched")
        return out

    def gaps(self) -> list[str]:
        """Thin gaps next to shared interfaces (information)."""
        shared = {(i["part_a"], i["part_b"]) for i in self.interfaces}
        return [f"{a} and {b} face each other across a thin gap over {n} faces beside their interface"
                for a, b, n in self.unshared_contacts if (a, b) in shared]

    def to_text(self) -> str:
        lines = [f"conformal: {self.conformal} ({self.n_elements} elements, {self.n_nodes} nodes)"]
        for i in self.interfaces:
            lines.append(f"  interface {i['part_a']} / {i['part_b']}: {i['faces_a']} = {i['faces_b']} faces, "
                         f"{i['matched']} matched one to one, {i['nodes']} shared nodes")
        lines += [f"  problem: {p}" for p in self.problems()]
        lines += [f"  note: {g}" for g in self.gaps()]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_text()

    def _repr_html_(self) -> str:
        rows = "".join(
            f"<tr><td>{html.escape(i['part_a'])} / {html.escape(i['part_b'])}</td><td>{i['faces_a']}</td>"
            f"<td>{i['faces_b']}</td><td>{i['matched']}</td><td>{i['nodes']}</td></tr>"
            for i in self.interfaces
        )
        probs = "".join(f"<li>{html.escape(p)}</li>" for p in self.problems()) or "<li>none</li>"
        notes = "".join(f"<li>{html.escape(g)}</li>" for g in self.gaps())
        notes = f"<p>Notes:</p><ul>{notes}</ul>" if notes else ""
        return (
            f"<p><b>Conformal: {self.conformal}</b> ({self.n_elements} elements, {self.n_nodes} nodes)</p>"
            "<table><thead><tr><th>Interface</th><th>Faces (a)</th><th>Faces (b)</th><th>Matched</th>"
            f"<th>Shared nodes</th></tr></thead><tbody>{rows}</tbody></table><p>Problems:</p><ul>{probs}</ul>"
            f"{notes}"
        )


def check_conformity(mesh: pv.UnstructuredGrid, *, tol: float | None = None) -> ConformityReport:
    """Prove that a (multi-part) mesh is conformal: shared interfaces, no duplicated nodes.

    Every element face is looked up by its three node ids. In a conformal mesh
    a face belongs to one element (boundary) or to two elements lying on
    opposite sides of it; an interface face between two parts is then matched
    one to one, and the counts per side prove it. Coincident nodes are searched
    geometrically (k-d tree); boundary faces lying on other boundary faces
    without sharing their nodes (a crack) are counted as unmatched; and parts
    whose outer faces touch without sharing them (meshed separately) are listed
    as unshared contacts.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        Linear or quadratic tetrahedra (corners are checked).
    tol : float, optional
        Distance (mm) under which two nodes count as coincident; default 1e-6
        of the bounding-box diagonal.

    Returns
    -------
    ConformityReport

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> pts = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]])
    >>> two = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3], [0, 2, 1, 4]])}, pts)
    >>> two.cell_data["part"] = np.array([0, 1])
    >>> report = check_conformity(two)
    >>> bool(report), report.interfaces[0]["matched"]
    (True, 1)
    """
    from scipy.spatial import cKDTree

    cells, _ = _cells(mesh)
    corners = cells[:, :4]
    pts = np.asarray(mesh.points, np.float64)
    scale = _mesh_scale(pts)
    tol = 1e-6 * scale if tol is None else _positive(tol, "tol", " mm")
    used = np.zeros(len(pts), bool)
    used[cells.ravel()] = True
    dup = cKDTree(pts).query_pairs(tol, output_type="ndarray") if len(pts) > 1 else np.empty((0, 2), int)
    key, owner, local, parity = _face_table(corners)
    uniq, inv, counts = _unique_rows(key, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    nonmanifold = int((counts > 2).sum())
    pair = np.nonzero(counts == 2)[0]
    order = np.argsort(inv, kind="stable")
    starts = np.searchsorted(inv[order], pair)
    r0, r1 = order[starts], order[starts + 1]
    same_side = int((parity[r0] == parity[r1]).sum())
    vol = _signed_volumes(pts, corners)
    inverted = int((vol <= 0).sum())
    # boundary faces lying on other boundary faces (coincident centroids, different nodes)
    bkeys = key[counts[inv] == 1]
    unmatched = 0
    if len(bkeys) > 1:
        near = max(tol, 1e-3 * _median_edge(pts, bkeys))
        close = cKDTree(pts[bkeys].mean(1)).query_pairs(near, output_type="ndarray")
        unmatched = int(len(np.unique(close)))
    interfaces = []
    for i in _shared_interfaces(_parts_of(mesh), part_names(mesh), key, owner, local, inv, counts):
        ka = np.sort(corners[i.faces_a[:, 0][:, None], TET_FACES[i.faces_a[:, 1]]], axis=1)
        kb = np.sort(corners[i.faces_b[:, 0][:, None], TET_FACES[i.faces_b[:, 1]]], axis=1)
        sa, sb = {tuple(r) for r in ka.tolist()}, {tuple(r) for r in kb.tolist()}
        one_to_one = len(sa) == len(ka) and len(sb) == len(kb)
        interfaces.append(dict(part_a=i.part_a, part_b=i.part_b, faces_a=len(ka), faces_b=len(kb),
                               matched=len(sa & sb) if one_to_one else 0, nodes=int(len(i.nodes_a))))
    ok_interfaces = all(i["faces_a"] == i["faces_b"] == i["matched"] for i in interfaces)
    contacts = tuple((i.part_a, i.part_b, i.n_faces) for i in find_interfaces(mesh) if not i.shared)
    sharing = {(i["part_a"], i["part_b"]) for i in interfaces}
    # parts that touch but share no face were meshed apart; next to a shared interface the
    # faces facing each other across a thin gap are geometry (the rim of the contact), not a defect
    apart = [c for c in contacts if (c[0], c[1]) not in sharing]
    conformal = (len(dup) == 0 and not (~used).any() and nonmanifold == 0 and same_side == 0
                 and inverted == 0 and unmatched == 0 and ok_interfaces and not apart)
    return ConformityReport(
        conformal=bool(conformal),
        n_nodes=int(len(pts)),
        n_elements=int(len(cells)),
        duplicate_nodes=dup,
        unused_nodes=int((~used).sum()),
        nonmanifold_faces=nonmanifold,
        same_orientation_faces=same_side,
        inverted_elements=inverted,
        unmatched_faces=unmatched,
        unshared_contacts=contacts,
        interfaces=tuple(interfaces),
    )


def _median_edge(pts: np.ndarray, faces: np.ndarray) -> float:
    if len(faces) == 0:
        return 0.0
    return float(np.median(np.linalg.norm(pts[faces[:, 1]] - pts[faces[:, 0]], axis=1)))
