"""Touching parts with coincident interfaces: their union fitted once, split by B-spline faces of the shared sheets.

Parts fitted one by one (:func:`ctkit.solid.fit_nurbs` with
``shared_interfaces=False``) do not meet at coincident faces: each part's
patches follow the shared sheet within the tolerance, on their own. Here the
union of the touching parts is fitted as one closed surface, each sheet the
parts share (:func:`ctkit.surface.label_surfaces` makes them one set of
triangles in both parts) becomes one B-spline face, a height field over the
sheet's best-fit plane trimmed a little outside the sheet's outline, and
OpenCascade's splitter (``BRepAlgoAPI_Splitter``) cuts the union's solid by
those faces. The pieces share the split faces (one ``TopoDS_Face`` bounds
both), so Gmsh meshes them conformally; each piece goes to the part whose
interior it holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyvista as pv

from ..errors import InputError, SolidFitError
from . import occ as _occ

__all__ = ["Sheet", "find_sheets", "touching_groups", "union_surface", "check_rims", "fit_sheet", "split_solid",
           "assign_pieces", "fit_shared"]


@dataclass
class Sheet:
    """One connected sheet of triangles two parts share (points mm, triangles oriented outward of ``parts[0]``)."""

    parts: tuple[str, str]
    points: np.ndarray
    triangles: np.ndarray


def _keys(points: np.ndarray, faces: np.ndarray, scale: float) -> np.ndarray:
    """One row per triangle that does not depend on its vertex order or orientation (rounded coordinates)."""
    q = np.round(points / scale * 1e9).astype(np.int64)[faces]  # (m, 3, 3)
    order = np.lexsort((q[:, :, 2], q[:, :, 1], q[:, :, 0]), axis=1)
    q = np.take_along_axis(q, order[:, :, None], axis=1)
    return q.reshape(len(faces), 9)


def _components(faces: np.ndarray) -> list[np.ndarray]:
    """Edge-connected components of triangles (indices into faces)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    m = len(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    owner = np.tile(np.arange(m), 3)
    _, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.ravel()
    g = sp.coo_matrix((np.ones(len(owner)), (owner, inv)), shape=(m, inv.max() + 1)).tocsr()
    n, lab = connected_components(g @ g.T, directed=False)
    return [np.flatnonzero(lab == k) for k in range(n)]


def find_sheets(parts: list[tuple[str, np.ndarray, np.ndarray]]) -> tuple[list[Sheet], list[np.ndarray]]:
    """The sheets touching parts share: triangles present in two parts' surfaces (same vertices).

    ``parts`` holds (name, points, faces); returns the sheets (one per connected
    piece of each pair's shared triangles) and, per part, a mask of its
    triangles lying on a sheet.
    """
    allp = np.concatenate([p for _, p, _ in parts])
    scale = max(float(np.ptp(allp, axis=0).max()), 1e-9)
    keys = [_keys(p, f, scale) for _, p, f in parts]
    shared = [np.zeros(len(f), bool) for _, _, f in parts]
    sheets = []
    for i in range(len(parts)):
        for j in range(i + 1, len(parts)):
            both = np.concatenate([keys[i], keys[j]])
            _, inv, cnt = np.unique(both, axis=0, return_inverse=True, return_counts=True)
            inv = inv.ravel()
            common = cnt[inv] > 1
            in_i, in_j = common[:len(keys[i])], common[len(keys[i]):]
            if not in_i.any():
                continue
            shared[i] |= in_i
            shared[j] |= in_j
            name_i, pts, faces = parts[i]
            rows = np.flatnonzero(in_i)
            for comp in _components(faces[rows]):
                f = faces[rows[comp]]
                used, local = np.unique(f, return_inverse=True)
                sheets.append(Sheet((name_i, parts[j][0]), pts[used], local.reshape(-1, 3)))
    return sheets, shared


def touching_groups(n_parts: int, sheets: list[Sheet], names: list[str]) -> list[list[int]]:
    """Indices of the parts grouped by the sheets they share (a part sharing none is a group of its own)."""
    parent = list(range(n_parts))

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    where = {n: k for k, n in enumerate(names)}
    for s in sheets:
        a, b = root(where[s.parts[0]]), root(where[s.parts[1]])
        parent[max(a, b)] = min(a, b)
    groups: dict[int, list[int]] = {}
    for k in range(n_parts):
        groups.setdefault(root(k), []).append(k)
    return list(groups.values())


def union_surface(parts: list[tuple[str, np.ndarray, np.ndarray]], shared: list[np.ndarray]) -> pv.PolyData:
    """The closed surface of the parts together: their triangles that lie on no shared sheet, vertices merged."""
    pts = np.concatenate([p for _, p, _ in parts])
    base = np.cumsum([0] + [len(p) for _, p, _ in parts])
    faces = np.concatenate([f[~s] + b for (_, _, f), s, b in zip(parts, shared, base)])
    scale = max(float(np.ptp(pts, axis=0).max()), 1e-9)
    _, first, inv = np.unique(np.round(pts / scale * 1e9).astype(np.int64), axis=0, return_index=True,
                              return_inverse=True)
    faces = inv.ravel()[faces]
    used, local = np.unique(faces, return_inverse=True)
    return pv.PolyData.from_regular_faces(pts[first][used], local.reshape(-1, 3))


def _rim(tris: np.ndarray) -> np.ndarray:
    """Vertices on the boundary edges of an open triangle sheet."""
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    return np.unique(u[cnt == 1])


def check_rims(sheets: list[Sheet], union: pv.PolyData) -> None:
    """Refuse a sheet whose rim does not lie on the union's surface (it meets another sheet inside the union)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(union.points))
    scale = float(np.ptp(np.asarray(union.points), axis=0).max())
    for s in sheets:
        rim = _rim(s.triangles)
        if not len(rim):
            raise SolidFitError(f"the sheet {s.parts[0]!r} shares with {s.parts[1]!r} is closed (no rim): the parts "
                                "enclose one another, which one union split by sheets cannot give; fit them with "
                                "shared_interfaces=False")
        d, _ = tree.query(s.points[rim])
        off = int((d > 1e-6 * scale).sum())
        if off:
            raise SolidFitError(
                f"the sheet {s.parts[0]!r} shares with {s.parts[1]!r} meets another sheet inside the parts "
                f"({off} of its {len(rim)} rim vertices are not on the parts' outer surface, e.g. at "
                f"({', '.join(f'{x:.1f}' for x in s.points[rim][d > 1e-6 * scale][0])}) mm): three parts meet "
                "along a line there, which a face cut through the union cannot follow; fit these parts with "
                "shared_interfaces=False (their interfaces then do not coincide) or mesh their surfaces with "
                "ctkit.mesh.tetrahedralize(parts, engine='gmsh'), which keeps them conformal"
            )


#: a sheet triangle turning farther than this (cosine) from the sheet's plane normal is steep: left out of
#: the fit; a sheet is refused when steep triangles hold over MAX_STEEP_SHARE of its area
STEEP_COSINE = 0.3
MAX_STEEP_SHARE = 0.05


def _design(x: np.ndarray, knots: np.ndarray):
    from scipy.interpolate import BSpline

    return BSpline.design_matrix(np.clip(x, knots[3], knots[-4]), knots, 3)


def fit_sheet(sheet: Sheet, *, spacing_mm: float, margin_mm: float, smoothing: float = 1e-4,
              tolerance_mm: float) -> tuple[object, dict]:
    """One bicubic B-spline face through a sheet, trimmed ``margin_mm`` outside its outline.

    The sheet must be a height field over its best-fit plane (every triangle
    facing the plane's normal): the face is ``c + u e1 + v e2 + h(u, v) n``,
    ``h`` a cubic B-spline with knots ``spacing_mm`` apart fitted by least
    squares with a second-difference smoothness term (weight ``smoothing``
    relative to the data, which also carries ``h`` on into the margin).
    Returns the ``TopoDS_Face`` and a record (control points, deviation).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    p, t = sheet.points, sheet.triangles
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    e1, e2, n = vt[0], vt[1], vt[2]
    tp = p[t]
    tn = np.cross(tp[:, 1] - tp[:, 0], tp[:, 2] - tp[:, 0])
    area2 = np.linalg.norm(tn, axis=1)
    cosine = (tn @ n) / np.maximum(area2, 1e-300)
    if np.sum(area2[cosine < 0]) > np.sum(area2[cosine > 0]):
        cosine = -cosine
    # the smoothing curls a sheet's rim where it meets the parts' outer surface, and decimation leaves a few
    # folded triangles: triangles steeper than STEEP_COSINE are left out of the fit; more than
    # MAX_STEEP_SHARE of the area of them, or a face missing the sheet away from its rim, is no height field
    from scipy.spatial import cKDTree

    steep = cosine <= STEEP_COSINE
    el = np.linalg.norm(tp[:, [1, 2, 0]] - tp, axis=2)
    near = max(1.0, 3.0 * float(np.median(el)))
    rim = _rim(t)
    from_rim, _ = cKDTree(p[rim]).query(p) if len(rim) else (np.full(len(p), np.inf), None)
    share = float(area2[steep].sum() / area2.sum())
    worst = float(np.degrees(np.arccos(np.clip(cosine.min(), -1.0, 1.0))))
    if share > MAX_STEEP_SHARE:
        at = tp[steep].mean(axis=1)[0]
        raise SolidFitError(
            f"the sheet {sheet.parts[0]!r} shares with {sheet.parts[1]!r} is not a height field over its plane: "
            f"{100 * share:.1f} % of its area turns more than {np.degrees(np.arccos(STEEP_COSINE)):.0f} degrees from "
            f"the plane's normal (up to {worst:.0f}), e.g. at ({', '.join(f'{x:.1f}' for x in at)}) mm: it cannot be "
            "one face cut through the union; fit these parts with shared_interfaces=False or mesh their surfaces "
            "with ctkit.mesh.tetrahedralize(parts, engine='gmsh')"
        )
    fit_v = np.unique(t[~steep])
    rel = p - c
    uv = np.c_[rel @ e1, rel @ e2]
    h = rel @ n
    lo, hi = uv.min(axis=0) - 1.2 * margin_mm, uv.max(axis=0) + 1.2 * margin_mm
    knots, greville = [], []
    for k in range(2):
        nspan = max(int(math.ceil((hi[k] - lo[k]) / spacing_mm)), 1)
        inner = np.linspace(lo[k], hi[k], nspan + 1)
        kv = np.r_[[lo[k]] * 3, inner, [hi[k]] * 3]
        knots.append(kv)
        greville.append(np.array([kv[i + 1:i + 4].mean() for i in range(len(kv) - 4)]))
    # data: the sheet's vertices and triangle centres, but the steep rim's
    uvd = np.r_[uv[fit_v], uv[t[~steep]].mean(axis=1)]
    hd = np.r_[h[fit_v], h[t[~steep]].mean(axis=1)]
    bu, bv = _design(uvd[:, 0], knots[0]), _design(uvd[:, 1], knots[1])
    nu, nv = bu.shape[1], bv.shape[1]
    # row-wise Kronecker product: A[r, j * nu + i] = bv[r, j] * bu[r, i]
    bu, bv = bu.tocsr(), bv.tocsr()
    rows, cols, vals = [], [], []
    for r in range(len(uvd)):
        iu, wu = bu.indices[bu.indptr[r]:bu.indptr[r + 1]], bu.data[bu.indptr[r]:bu.indptr[r + 1]]
        iv, wv = bv.indices[bv.indptr[r]:bv.indptr[r + 1]], bv.data[bv.indptr[r]:bv.indptr[r + 1]]
        cols.append((iv[:, None] * nu + iu[None, :]).ravel())
        vals.append((wv[:, None] * wu[None, :]).ravel())
        rows.append(np.full(len(cols[-1]), r))
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(uvd), nu * nv))

    def second_diff(m):
        d = sp.diags([np.ones(m - 2), -2 * np.ones(m - 2), np.ones(m - 2)], [0, 1, 2], shape=(max(m - 2, 0), m))
        return d

    du = sp.kron(sp.identity(nv), second_diff(nu))
    dv = sp.kron(second_diff(nv), sp.identity(nu))
    duv = sp.kron(sp.diags([-np.ones(nv - 1), np.ones(nv - 1)], [0, 1], shape=(nv - 1, nv)),
                  sp.diags([-np.ones(nu - 1), np.ones(nu - 1)], [0, 1], shape=(nu - 1, nu)))
    lam = smoothing * len(uvd) / max(nu * nv, 1)
    reg = sp.vstack([du, dv, math.sqrt(2.0) * duv]) * math.sqrt(lam)
    lhs = (a.T @ a + reg.T @ reg).tocsc()
    heights = spl.spsolve(lhs, a.T @ hd)
    every = _design(uv[:, 0], knots[0]).toarray()
    every_v = _design(uv[:, 1], knots[1]).toarray()
    resid = np.abs(np.einsum("ri,rj,ji->r", every, every_v, heights.reshape(nv, nu)) - h)
    inner = from_rim > near
    grid = heights.reshape(nv, nu)
    ctrl = (c[None, None, :] + greville[0][None, :, None] * e1 + greville[1][:, None, None] * e2
            + grid[:, :, None] * n)  # (nv, nu, 3)
    outline = _outline(uv, margin_mm, lo, hi)
    face = _bspline_face(ctrl, knots[0], knots[1], outline)
    rec = {"parts": list(sheet.parts), "triangles": int(len(t)), "control_grid": [int(nu), int(nv)],
           "deviation_mean_mm": float(resid.mean()),
           "deviation_max_mm": float(resid[inner].max()) if inner.any() else float(resid.max()),
           "rim_deviation_max_mm": float(resid.max()), "rim_band_mm": near,
           "steepest_deg": worst, "steep_rim_share": share, "area_mm2": float(0.5 * area2.sum())}
    if rec["deviation_max_mm"] > tolerance_mm:
        raise SolidFitError(
            f"the face through the sheet {sheet.parts[0]!r} shares with {sheet.parts[1]!r} misses it by up to "
            f"{rec['deviation_max_mm']:.2f} mm farther than {near:.1f} mm from its rim (tolerance_mm={tolerance_mm:g}, "
            f"control points {spacing_mm:.2f} mm apart): the sheet folds or bends more than one smooth height "
            "field over its plane can follow; give a smaller patch_size_mm or a larger tolerance_mm, or fit the "
            "parts with shared_interfaces=False"
        )
    return face, rec


def _outline(uv: np.ndarray, margin_mm: float, lo: np.ndarray, hi: np.ndarray, n_max: int = 96) -> np.ndarray:
    """A closed polygon (k, 2) around the sheet's points in its plane, ``margin_mm`` out (the face's trim).

    The points dilated by ``margin_mm`` on a raster, holes filled, the outer contour traced and
    thinned to at most ``n_max`` corners, counter-clockwise. The face follows the sheet's outline
    instead of its bounding rectangle, whose corners would reach into the parts beside the sheet.
    """
    from scipy import ndimage
    from scipy.spatial import cKDTree
    from skimage import measure

    cell = margin_mm / 6.0
    nx = int(math.ceil((hi[0] - lo[0]) / cell)) + 1
    ny = int(math.ceil((hi[1] - lo[1]) / cell)) + 1
    gx, gy = lo[0] + cell * np.arange(nx), lo[1] + cell * np.arange(ny)
    grid = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    d, _ = cKDTree(uv).query(grid, distance_upper_bound=margin_mm)
    mask = ndimage.binary_fill_holes((d <= margin_mm).reshape(nx, ny))
    mask = np.pad(mask, 1)
    contours = measure.find_contours(mask.astype(float), 0.5)
    ring = max(contours, key=len)[:-1] - 1.0  # (i, j) raster coordinates, closed (last = first)
    step = max(1, int(math.ceil(len(ring) / n_max)))
    ring = ring[::step]
    poly = np.c_[lo[0] + cell * ring[:, 0], lo[1] + cell * ring[:, 1]]
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    return poly if area > 0 else poly[::-1]


def _bspline_face(ctrl: np.ndarray, ku: np.ndarray, kv: np.ndarray, outline: np.ndarray | None = None):
    """A ``TopoDS_Face`` of the bicubic B-spline with control points ``ctrl`` (nv, nu, 3) and clamped knots,
    trimmed to the polygon ``outline`` (k, 2) in its parameters when given."""
    from OCP.collections import Array1_double, Array1_int

    o = _occ.occ()
    nv, nu, _ = ctrl.shape
    poles = o.Array2_gp_Pnt(1, nu, 1, nv)
    for j in range(nv):
        for i in range(nu):
            x, y, z = ctrl[j, i]
            poles.SetValue(i + 1, j + 1, o.gp_Pnt(float(x), float(y), float(z)))

    def knots_mults(kvec):
        u, m = np.unique(kvec, return_counts=True)
        k, mm = Array1_double(1, len(u)), Array1_int(1, len(u))
        for i, (a, b) in enumerate(zip(u, m)):
            k.SetValue(i + 1, float(a))
            mm.SetValue(i + 1, int(b))
        return k, mm

    uk, um = knots_mults(ku)
    vk, vm = knots_mults(kv)
    surf = o.Geom_BSplineSurface(poles, uk, vk, um, vm, 3, 3)
    if outline is None:
        return o.BRepBuilderAPI_MakeFace(surf, 1e-7).Face()
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeWire
    from OCP.Geom2d import Geom2d_Line
    from OCP.gp import gp_Dir2d
    from OCP.ShapeFix import ShapeFix_Face

    wire = BRepBuilderAPI_MakeWire()  # consecutive edges joined at their coinciding end points
    pts = [o.gp_Pnt2d(float(u), float(v)) for u, v in outline]
    for a, b in zip(pts, pts[1:] + pts[:1]):
        length = a.Distance(b)
        if length <= 1e-9:
            continue
        edge = BRepBuilderAPI_MakeEdge(Geom2d_Line(a, gp_Dir2d(b.X() - a.X(), b.Y() - a.Y())), surf, 0.0, length).Edge()
        o.BRepLib.BuildCurves3d_s(edge)
        wire.Add(edge)
    face = o.BRepBuilderAPI_MakeFace(surf, wire.Wire(), True).Face()
    fix = ShapeFix_Face(face)
    fix.Perform()
    return fix.Face()


def split_solid(solid, faces: list):
    """The pieces of ``solid`` cut by ``faces`` (BRepAlgoAPI_Splitter): solids that share the cut faces."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Splitter
    from OCP.collections import List_TopoDS_Shape

    args, tools = List_TopoDS_Shape(), List_TopoDS_Shape()
    args.Append(solid)
    for f in faces:
        tools.Append(f)
    sp = BRepAlgoAPI_Splitter()
    sp.SetArguments(args)
    sp.SetTools(tools)
    sp.SetRunParallel(False)
    sp.SetUseOBB(True)  # oriented boxes keep most of the union's patches out of the intersections
    sp.Build()
    if not sp.IsDone():
        raise SolidFitError("OpenCascade's splitter could not cut the union's solid by the interface faces")
    return _occ.solids_of(sp.Shape())


def _inside_points(points: np.ndarray, faces: np.ndarray, outer: np.ndarray, *, depth_mm: float,
                   n: int = 12, seed: int = 0) -> np.ndarray:
    """Up to ``n`` points ``depth_mm`` inside a closed part, under its outer (unshared) triangles."""
    from scipy.spatial import cKDTree

    tp = points[faces[outer]]
    nrm = np.cross(tp[:, 1] - tp[:, 0], tp[:, 2] - tp[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tp), size=min(len(tp), 8 * n), replace=False)
    cand = tp[pick].mean(axis=1) - depth_mm * nrm[pick]
    surf = pv.PolyData.from_regular_faces(points, faces)
    inside = pv.PolyData(cand).select_interior_points(surf, check_surface=False)["selected_points"].astype(bool)
    cand = cand[inside]
    d, _ = cKDTree(points).query(cand)
    cand = cand[d > 0.8 * depth_mm]
    return cand[:n]


def assign_pieces(pieces: list, parts: list[tuple[str, np.ndarray, np.ndarray]], shared: list[np.ndarray], *,
                  depth_mm: float) -> dict:
    """Part name -> the piece holding points inside that part; refused unless each part gets exactly one."""
    from OCP.BRepClass3d import BRepClass3d_SolidClassifier
    from OCP.TopAbs import TopAbs_State

    o = _occ.occ()
    votes = np.zeros((len(pieces), len(parts)), dtype=np.int64)
    classifiers = [BRepClass3d_SolidClassifier(piece) for piece in pieces]
    for k, (_, pts, faces) in enumerate(parts):
        for q in _inside_points(pts, faces, ~shared[k], depth_mm=depth_mm):
            for i, cl in enumerate(classifiers):
                cl.Perform(o.gp_Pnt(*map(float, q)), 1e-7)
                if cl.State() == TopAbs_State.TopAbs_IN:
                    votes[i, k] += 1
                    break
    names = [n for n, _, _ in parts]
    owner = votes.argmax(axis=1)
    problems = []
    for k, name in enumerate(names):
        mine = np.flatnonzero((owner == k) & (votes.sum(axis=1) > 0))
        if len(mine) != 1:
            problems.append(f"{name!r} got {len(mine)} pieces")
    empty = int((votes.sum(axis=1) == 0).sum())
    if problems or empty:
        vols = [_occ.volume_area(p)[0] for p in pieces]
        raise SolidFitError(
            f"the interface faces cut the union of {', '.join(map(repr, names))} into {len(pieces)} pieces "
            f"(volumes {', '.join(f'{v:.0f}' for v in vols)} mm^3), not one per part: "
            + "; ".join(problems + ([f"{empty} pieces hold no part"] if empty else []))
            + ". A face extended beyond its sheet cuts the union elsewhere too (a sheet close to another part "
            "of the bone); fit these parts with shared_interfaces=False or mesh their surfaces with "
            "ctkit.mesh.tetrahedralize(parts, engine='gmsh')"
        )
    return {names[owner[i]]: pieces[i] for i in range(len(pieces))}


#: the sheets' faces reach this many times max(1 mm, 4 tolerance_mm) past their outlines, tried in turn until
#: the cut gives one clean piece per part: too short and a face ends inside the parts where it meets their
#: surface at a slant, too long and it runs back into them (an endplate's into a process beside it)
CUT_MARGINS = (1.0, 1.5, 0.75)


def _check_clean(got: dict, names: list[str]) -> None:
    """Refuse pieces that keep part of a face inside, or edges not bounding exactly two of their faces."""
    o = _occ.occ()
    for name, piece in got.items():
        inner = sum(f.Orientation() == o.TopAbs_Orientation.TopAbs_INTERNAL for f in _occ.faces_of(piece))
        free, multi = _occ.free_edges(piece)
        if inner or free or multi:
            raise SolidFitError(
                f"part {name!r}: the interface faces do not cut the union of {', '.join(map(repr, names))} cleanly "
                f"({inner} faces left inside its piece, {free} free and {multi} multiple edges): a face past its "
                "sheet ends inside the parts or runs back into them; fit these parts with shared_interfaces=False or "
                "mesh their surfaces with ctkit.mesh.tetrahedralize(parts, engine='gmsh')"
            )


def fit_shared(members: list, sheets: list[Sheet], shared: list[np.ndarray], *, fit_one, clean, lo: float, hi: float,
               tolerance_mm: float, patch_size_mm: float | None, max_volume_error: float | None, report) -> dict:
    """Solids of touching parts with coincident interfaces: their union fitted by ``fit_one``, cut by the sheets.

    ``members`` holds (name, surface, points, faces) of :func:`ctkit.solid.fit_nurbs`' cleaned parts,
    ``shared`` their triangles on sheets. Returns name -> (solid, control points of its uncut
    bicubic patches, record).
    """
    import time

    names = [m[0] for m in members]
    plain = [(m[0], m[2], m[3]) for m in members]
    union_name = "+".join(names)
    try:
        union, upts, ufaces = clean(union_name, union_surface(plain, shared))
    except InputError as exc:  # triangles shared here and there (parts decimated one by one), not whole sheets
        raise SolidFitError(
            f"the parts {', '.join(map(repr, names))} share triangles, but without them they do not make one closed "
            f"surface ({str(exc).split(': ', 1)[-1].split('. ')[0]}): give the surfaces of ctkit.surface.label_surfaces "
            "(whole shared sheets), or fit them with shared_interfaces=False"
        ) from None
    check_rims(sheets, union)
    t0 = time.perf_counter()
    # the sheets' faces first: a sheet that cannot be one face is refused before the union's fit
    if patch_size_mm is not None:
        spacing = float(patch_size_mm)
    else:
        e = np.concatenate([ufaces[:, [0, 1]], ufaces[:, [1, 2]], ufaces[:, [2, 0]]])
        spacing = 3.0 * float(np.median(np.linalg.norm(upts[e[:, 0]] - upts[e[:, 1]], axis=1)))
    margins = [m * max(1.0, 4.0 * tolerance_mm) for m in CUT_MARGINS]

    def sheet_faces(margin):
        faces, recs = [], []
        for k, s in enumerate(sheets):
            report(lo + 0.02 * k / max(len(sheets), 1) * (hi - lo), f"{union_name}: face of the sheet {s.parts[0]}-{s.parts[1]}")
            f, r = fit_sheet(s, spacing_mm=spacing, margin_mm=margin, tolerance_mm=tolerance_mm)
            faces.append(f)
            recs.append({**r, "margin_mm": margin})
        return faces, recs

    faces, sheet_rec = sheet_faces(margins[0])
    t1 = time.perf_counter()
    solid, _, rec = fit_one(union_name, union, upts, ufaces, lo + 0.02 * (hi - lo), lo + 0.75 * (hi - lo))
    t2 = time.perf_counter()
    tried = []
    for attempt, margin in enumerate(margins):
        report(lo + (0.75 + 0.07 * attempt) * (hi - lo),
               f"{union_name}: cutting the union by {len(sheets)} interface faces ({margin:.2g} mm past the sheets)")
        if attempt:
            faces, sheet_rec = sheet_faces(margin)
        try:
            got = assign_pieces(split_solid(solid, faces), plain, shared, depth_mm=max(2.0 * tolerance_mm, 0.3))
            _check_clean(got, names)
            break
        except SolidFitError as exc:
            tried.append(f"{margin:.2g} mm: {exc}")
            if attempt == len(margins) - 1:
                raise SolidFitError(
                    f"the interface faces do not cut the union of {', '.join(map(repr, names))} into one clean piece "
                    f"per part at any of the margins tried past the sheets' outlines: " + " | ".join(tried)
                ) from None
    t3 = time.perf_counter()
    out = {}
    for (name, tri, points, faces_k), mask in zip(members, shared):
        piece = got[name]
        vol, _ = _occ.volume_area(piece)
        surf_vol = float(abs(tri.volume))
        vol_err = abs(vol) / surf_vol - 1.0 if surf_vol > 0 else 0.0
        if max_volume_error is not None and abs(vol_err) > max_volume_error:
            raise SolidFitError(
                f"part {name!r}: its piece of the union of {', '.join(map(repr, names))} has a volume "
                f"{100 * vol_err:+.1f} % off its surface's (limit {100 * max_volume_error:g} %): the interface faces "
                "do not cut the union where the sheets lie; fit these parts with shared_interfaces=False"
            )
        ctrl = [c for c in (_occ.bicubic_control(f) for f in _occ.faces_of(piece)) if c is not None]
        mine = [r for r in sheet_rec if name in r["parts"]]
        out[name] = (piece, np.asarray(ctrl).reshape(-1, 4, 4, 3), {
            **rec,
            "n_patches": len(_occ.faces_of(piece)),
            "union_of": names,
            "union_patches": rec["n_patches"],
            "union_volume_error": rec["volume_error"],
            "surface_triangles": int(len(faces_k)),
            "surface_area_mm2": float(tri.area),
            "surface_volume_mm3": surf_vol,
            "solid_volume_mm3": float(abs(vol)),
            "volume_error": float(vol_err),
            "interfaces": mine,
            "interface_s": t1 - t0,
            "split_s": t3 - t2,
            "cut_attempts": len(tried) + 1,
            "method": rec["method"] + "; the union of the touching parts cut by one bicubic B-spline face per "
                      "shared sheet (height field over its plane, least squares), BRepAlgoAPI_Splitter",
        })
    report(hi, f"{union_name}: {len(got)} solids sharing {len(faces)} interface faces")
    return out
