"""Fit a watertight solid of bicubic B-spline patches to closed bone surfaces (the paper's ScanTo3D step)."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pyvista as pv

from .. import validate
from ..errors import FitCancelled, InputError, ParameterError, SolidFitError  # FitCancelled re-exported from its old home
from . import occ as _occ
from .layout import quad_layout
from .folds import MAX_UNFOLDS, UNFOLD_DEVIATION_SLACK, UNFOLD_MEMBRANE, crossing_patches, stiffen_around
from .patches import fit_patches

__all__ = ["SolidModel", "FitCancelled", "fit_nurbs", "named_surfaces", "drop_collapsed", "missed_vertices"]


@dataclass
class SolidModel:
    """Closed solids bounded by B-spline patches, one per part, with the record of how they were made.

    Attributes
    ----------
    solids : dict of str to OCP.TopoDS.TopoDS_Solid
        Part name -> OpenCascade solid (mm).
    control : dict of str to numpy.ndarray
        Part name -> control points (n_patches, 4, 4, 3) of its bicubic
        patches, indexed [patch, v, u] (empty for a model read from STEP; for
        parts cut from their union, ``shared_interfaces``, the patches the cut
        left whole).
    record : dict
        Per part: patch count, patch size, fit rounds and deviations, times.
    """

    solids: dict
    control: dict = field(default_factory=dict)
    record: dict = field(default_factory=dict)

    @property
    def shape(self):
        """All parts as one ``TopoDS_Compound``."""
        return _occ.compound(list(self.solids.values()))

    @property
    def names(self) -> list[str]:
        return list(self.solids)

    @property
    def n_patches(self) -> int:
        return sum(len(_occ.faces_of(s)) for s in self.solids.values())

    def tessellate(self, *, samples: int = 6, deflection_mm: float = 0.02) -> pv.PolyData:
        """Triangles of the patches (mm), ``cell_data["patch"]`` (index within its part) and ``["part"]``.

        Bicubic patches get a ``samples`` x ``samples`` grid each, other faces
        OpenCascade's mesh within ``deflection_mm``; seam points are duplicated.
        """
        pieces, pid, part = [], [], []
        for k, solid in enumerate(self.solids.values()):
            p, t, owner = _occ.sample_faces(solid, k=samples, deflection_mm=deflection_mm, owners=True)
            pieces.append((p, t))
            pid.append(owner)
            part.append(np.full(len(t), k, dtype=np.int32))
        base, pts, tris = 0, [], []
        for p, t in pieces:
            pts.append(p)
            tris.append(t + base)
            base += len(p)
        out = pv.PolyData.from_regular_faces(np.concatenate(pts), np.concatenate(tris))
        out.cell_data["patch"] = np.concatenate(pid).astype(np.int32)
        out.cell_data["part"] = np.concatenate(part)
        out.field_data["part_names"] = np.array(self.names)
        return out

    def boundaries(self, *, points_per_edge: int = 8) -> pv.PolyData:
        """The patch boundary curves as polylines (mm), ``cell_data["part"]``: the layout drawn on the bone."""
        o = _occ.occ()
        pts, lines, part = [], [], []
        n = 0
        for k, solid in enumerate(self.solids.values()):
            for edge, _faces in _occ.edge_faces(solid):
                if o.BRep_Tool.Degenerated_s(edge):
                    continue
                c = o.BRepAdaptor_Curve(edge)
                ts = np.linspace(c.FirstParameter(), c.LastParameter(), points_per_edge)
                for t in ts:
                    q = c.Value(float(t))
                    pts.append((q.X(), q.Y(), q.Z()))
                lines.append(np.r_[points_per_edge, np.arange(n, n + points_per_edge)])
                part.append(k)
                n += points_per_edge
        if not lines:
            return pv.PolyData()
        out = pv.PolyData(np.asarray(pts, dtype=np.float64).reshape(-1, 3), lines=np.concatenate(lines))
        out.cell_data["part"] = np.asarray(part, dtype=np.int32)
        return out

    def __repr__(self) -> str:
        parts = ", ".join(f"{name}: {len(_occ.faces_of(s))} patches" for name, s in self.solids.items())
        return f"SolidModel({parts})"


def named_surfaces(surface) -> list[tuple[str, pv.PolyData]]:
    """(name, surface) pairs from a surface, a labelled surface, a dict, a list or a MultiBlock."""
    obj = surface
    if isinstance(obj, pv.PolyData):
        labels = np.asarray(obj.cell_data["labels"]) if "labels" in obj.cell_data else None
        if labels is not None and labels.ndim == 2 and labels.shape[1] == 2:
            from ..surface import split_labels

            return [(f"label{k}", s) for k, s in split_labels(obj).items()]
        return [("part1", obj)]
    if isinstance(obj, pv.MultiBlock):
        return [(str(obj.get_block_name(i) or f"part{i + 1}"), obj[i]) for i in range(obj.n_blocks)]
    if isinstance(obj, Mapping):
        return [(f"label{k}" if isinstance(k, (int, np.integer)) else str(k), v) for k, v in obj.items()]
    if isinstance(obj, Sequence) and not isinstance(obj, (str, bytes)):
        return [(f"part{i + 1}", v) for i, v in enumerate(obj)]
    raise ParameterError(
        "surface must be a pyvista.PolyData (optionally with the labels of marching_cubes_labels), "
        f"a list of them, a dict name -> PolyData or a pyvista.MultiBlock, got {type(obj).__name__}"
    )


def _clean_surface(name: str, surf) -> tuple[pv.PolyData, np.ndarray, np.ndarray]:
    from ..surface import surface_report

    if not isinstance(surf, pv.PolyData):
        raise ParameterError(f"part {name!r} must be a pyvista.PolyData surface, got {type(surf).__name__}")
    if surf.n_points == 0 or surf.n_cells == 0:
        raise InputError(f"part {name!r} has no faces: give a closed triangle surface")
    tri = (surf if surf.is_all_triangles else surf.triangulate()).clean(tolerance=0.0)
    tri = pv.PolyData.from_regular_faces(np.asarray(tri.points, np.float64), tri.regular_faces)
    if not np.isfinite(tri.points).all():
        raise InputError(f"part {name!r} has NaN or infinite point coordinates")
    tri, dropped = drop_collapsed(tri)
    rep = surface_report(tri, self_intersections=True)
    problems = []
    if not rep.is_closed:
        problems.append(f"{rep.n_boundary_edges} open (border) edges")
    if not rep.is_manifold:
        problems.append(f"{rep.n_nonmanifold_edges} non-manifold edges and {rep.n_nonmanifold_vertices} "
                        "non-manifold vertices")
    if rep.n_self_intersections:
        problems.append(f"{rep.n_self_intersections} self-intersecting triangle pairs")
    if rep.n_components != 1 and not problems:
        problems.append(f"{rep.n_components} separate components (give each its own part, or keep the "
                        "largest with ctkit.surface.remove_small_components)")
    if problems:
        raise InputError(
            f"part {name!r} cannot bound a solid: {'; '.join(problems)}. A solid model needs one closed, "
            "manifold, self-intersection-free surface per part: repair it (ctkit.surface.fill_holes, "
            "remove_small_components, adjust_surface) or mesh it with fTetWild, which accepts such input"
        )
    points, faces = np.asarray(tri.points), np.asarray(tri.regular_faces, dtype=np.int64)
    if rep.volume_mm3 < 0:
        faces = faces[:, ::-1].copy()
        tri = pv.PolyData.from_regular_faces(points, faces)
    tri.field_data["dropped_components"] = np.array([dropped])
    return tri, points, faces


def drop_collapsed(tri: pv.PolyData) -> tuple[pv.PolyData, int]:
    """Drop components collapsed to (nearly) a point: they bound no volume (decimation pinches off such bubbles).

    A component counts as collapsed when its extent is below 1e-6 of the
    whole surface's; the number dropped is returned.
    """
    conn = tri.connectivity("all")
    region = np.asarray(conn.cell_data["RegionId"])
    if region.max(initial=0) == 0:
        return tri, 0
    pts = np.asarray(conn.points)
    faces = np.asarray(conn.regular_faces)
    scale = float(np.ptp(pts, axis=0).max())
    keep = np.ones(len(faces), bool)
    dropped = 0
    for r in np.unique(region):
        rows = region == r
        if float(np.ptp(pts[np.unique(faces[rows])], axis=0).max()) < 1e-6 * scale:
            keep[rows] = False
            dropped += 1
    if not dropped:
        return tri, 0
    kept = faces[keep]
    used, inv = np.unique(kept, return_inverse=True)
    return pv.PolyData.from_regular_faces(pts[used], inv.reshape(-1, 3)), dropped


#: a split-triangle layout is refined locally (where it missed) when at most this share of its patches
#: missed the tolerance, else everywhere
LOCAL_REFINEMENT_SHARE = 0.2


def missed_vertices(fit, points: np.ndarray, *, tol: float, radius_mm: float, budget: int,
                    keep: np.ndarray | None = None) -> np.ndarray | None:
    """Surface vertices (bool mask) within ``radius_mm`` of where the fit missed the surface by more than ``tol``.

    The worst places come first; places are added while the mask (with the
    earlier ``keep``) holds at most ``budget`` more vertices. ``None`` when
    no new vertex would be kept.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    dev_s, dev_v = fit.sample_deviation_mm, fit.surface_deviation_mm
    bad_s = np.flatnonzero(dev_s > tol)
    _, near = tree.query(fit.sample_points[bad_s]) if len(bad_s) else (None, np.zeros(0, np.int64))
    where = np.r_[np.flatnonzero(dev_v > tol), np.asarray(near, dtype=np.int64)]
    dev = np.r_[dev_v[dev_v > tol], dev_s[bad_s]]
    mask = np.zeros(len(points), bool) if keep is None else keep.copy()
    start = int(mask.sum())
    for i in np.argsort(-dev):
        v = where[i]
        if mask[v]:  # already kept, with its neighbourhood
            continue
        mask[tree.query_ball_point(points[v], radius_mm)] = True
        if mask.sum() - start > budget:
            break
    return mask if mask.sum() > start else None


def _median_edge(points: np.ndarray, faces: np.ndarray) -> float:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return float(np.median(np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)))


def fit_nurbs(
    surface,
    *,
    tolerance_mm: float = 0.25,
    patch_size_mm: float | None = None,
    n_patches: int | None = None,
    max_refinements: int = 2,
    n_rounds: int = 3,
    max_deviation_mm: float | None = 1.0,
    max_volume_error: float | None = 0.02,
    progress: Callable[[float, str], object] | None = None,
    shared_interfaces: bool | None = None,
) -> SolidModel:
    """Turn closed bone surfaces into watertight solids bounded by bicubic B-spline patches.

    A quad patch layout of each surface (Instant Meshes) is the control mesh
    of one bicubic patch per quad (Loop and Schaefer's approximation of the
    Catmull-Clark limit surface: exactly the bicubic B-spline where the layout
    is regular, C0 and nearly G1 around its few irregular vertices, boundary
    curves shared by neighbours). The control mesh is fitted to the surface
    by least squares, the patches are sewn into a closed shell and made a
    ``TopoDS_Solid`` checked by OpenCascade. Any genus works (a vertebra has
    its foramina). When the fit's largest deviation exceeds ``tolerance_mm``
    the layout is made finer (patches 1.3x smaller) up to ``max_refinements``
    times; :func:`ctkit.solid.solid_report` measures the result.

    Where Instant Meshes cannot lay quads (plates thinner than a patch, slits
    narrower than one: a vertebra of a 3 mm CT), the layout is the surface
    decimated with its topology kept (quadric error first, so it stays fine
    where the bone is thin or curved), each triangle split into three quads
    (``record[part]["layout_method"]`` says which, ``"layout_problems"``
    why). When the fit of such a layout misses in a few places (at most a
    fifth of its patches over ``tolerance_mm``), a refinement keeps the
    surface's own triangles around those places instead of making every
    patch smaller (:func:`missed_vertices`). A surface component collapsed to a point (decimation pinches such
    bubbles off) bounds nothing and is left out (``"dropped_components"``).
    Patches that fold over each other (layout vertices slid past their
    neighbours along the surface: the deviation stays small, but the faces
    cross and a mesher stops there) are found on a grid of each patch and
    refitted with a stiffer layout around them (``record[part]["unfolds"]``;
    ``"crossing_patches"`` counts any left, ``"crossing_at"`` says where).

    Parameters
    ----------
    surface : pyvista.PolyData, dict, list or pyvista.MultiBlock
        Closed, manifold, self-intersection-free triangle surface(s) in mm,
        e.g. from :func:`ctkit.surface.adjust_surface`. A surface of
        :func:`ctkit.surface.marching_cubes_labels` gives one solid per label;
        a dict gives one solid per named part.
    tolerance_mm : float
        Largest accepted distance between the patches and the surface (mm).
    patch_size_mm : float, optional
        Side of a patch (mm). Default: three times the surface's median edge
        length. Give this or ``n_patches``, not both.
    n_patches : int, optional
        Number of patches wanted per part (Instant Meshes gets close).
    max_refinements : int
        Finer layouts tried when the tolerance is missed.
    n_rounds : int
        Least-squares rounds of the fit.
    max_deviation_mm : float or None
        Refuse (:class:`~ctkit.errors.SolidFitError`) a part whose patches
        still lie farther than this from the surface after the refinements
        (mm, at least ``tolerance_mm``): such a solid misrepresents the bone.
        ``None``: no limit.
    max_volume_error : float or None
        Refuse a part whose solid's volume differs from the surface's by more
        than this fraction (default 0.02). ``None``: no limit.
    progress : callable, optional
        ``progress(fraction, message)``; returning ``False`` stops with
        :class:`FitCancelled`.
    shared_interfaces : bool or None
        Give touching parts coincident interfaces. Parts that share a sheet of
        triangles (the surfaces of :func:`ctkit.surface.label_surfaces`: touching
        labels meet at one sheet, in both parts) are fitted as their union, one
        closed surface, which is then cut by one B-spline face per shared sheet
        (:mod:`ctkit.solid.interfaces`): the parts' solids share those faces, and
        a STEP of them meshes conformally (``ctkit.mesh.tetrahedralize(model,
        engine="gmsh")``). ``True``: required; a sheet that is not a height
        field over its plane, that meets another sheet inside the parts (three
        parts along a line), or whose face does not cut the union into one clean
        piece per part is refused (:class:`~ctkit.errors.SolidFitError` naming
        the parts), and so are parts sharing no sheet (``InputError``). ``None``
        (default): so when parts share sheets, and where that is refused those
        parts are fitted one by one, ``record[part]["shared_interfaces_refused"]``
        saying why. ``False``: each part fitted on its own (their patches then
        follow a shared sheet each within the tolerance, not on one face).

    Returns
    -------
    SolidModel
        ``.solids`` name -> ``TopoDS_Solid``; ``.record`` per part (parts cut
        from their union also ``union_of``, ``union_patches``, ``interfaces``:
        per shared sheet its face's deviation, and the cut's times).

    Raises
    ------
    ctkit.errors.MissingDependencyError
        The ``[cad]`` extra is not installed (``pip install ctkit-fe[cad]``).
    ctkit.errors.InputError
        A surface is open, non-manifold, self-intersecting or in pieces.
    ctkit.errors.SolidFitError
        The patches miss the surface by more than ``max_deviation_mm`` or the
        volume by more than ``max_volume_error`` (an ``InputError``): the
        message gives the figures, how many patches are off and where; or
        shared interfaces cannot be cut (see ``shared_interfaces``).

    Examples
    --------
    >>> import pyvista as pv
    >>> from ctkit.solid import fit_nurbs, solid_report
    >>> ball = pv.Sphere(radius=10.0, theta_resolution=60, phi_resolution=60)
    >>> model = fit_nurbs(ball, patch_size_mm=4.0)
    >>> rep = solid_report(model, reference=ball)
    >>> rep.is_valid, rep.is_closed, abs(rep.volume_error) < 0.005
    (True, True, True)
    """
    tol = validate.positive(tolerance_mm, "tolerance_mm", unit="mm")
    if patch_size_mm is not None and n_patches is not None:
        raise ParameterError("give patch_size_mm or n_patches, not both")
    if patch_size_mm is not None:
        patch_size_mm = validate.positive(patch_size_mm, "patch_size_mm", unit="mm")
    if n_patches is not None:
        validate.integer(n_patches, "n_patches", lo=6)
    validate.integer(max_refinements, "max_refinements", lo=0)
    validate.integer(n_rounds, "n_rounds", lo=1)
    max_dev = math.inf
    if max_deviation_mm is not None:
        max_dev = max(validate.positive(max_deviation_mm, "max_deviation_mm", unit="mm"), tol)
    if max_volume_error is not None:
        max_volume_error = validate.positive(max_volume_error, "max_volume_error")
    if shared_interfaces not in (None, True, False):
        raise ParameterError(f"shared_interfaces must be True, False or None (automatic), got {shared_interfaces!r}")
    _occ.occ()  # the missing extra fails here, before any work
    named = named_surfaces(surface)
    if not named:
        raise ParameterError("surface is empty: give at least one closed surface")
    names = [n for n, _ in named]
    if len(set(names)) != len(names):
        raise ParameterError(f"part names must be unique, these repeat: {sorted({n for n in names if names.count(n) > 1})}")
    cleaned = [(name, *_clean_surface(name, s)) for name, s in named]

    n_parts = len(cleaned)

    def report(frac: float, message: str) -> None:
        if progress is not None and progress(float(min(max(frac, 0.0), 1.0)), message) is False:
            raise FitCancelled(f"fit_nurbs was stopped by the progress callback ({message})")

    def fit_one(name, tri, points, faces, lo, hi):
        """One closed surface -> (solid, control points, record); progress from lo to hi."""
        area = float(tri.area)
        if n_patches is not None:
            want = int(n_patches)
        else:
            size = patch_size_mm if patch_size_mm is not None else 3.0 * _median_edge(points, faces)
            want = max(int(round(area / size**2)), 6)
        attempts = []
        keep = None
        for refinement in range(max_refinements + 1):
            base = lo  # a refinement starts the part's share of the progress again
            t0 = time.perf_counter()
            report(base + 0.05 * (hi - lo), f"{name}: quad patch layout (about {want} patches)")
            layout = quad_layout(points, faces, n_quads=want, instant_meshes=not attempts or
                                 attempts[-1]["layout_method"] == "instant meshes", keep=keep)
            t1 = time.perf_counter()

            def sub(frac, message, _b=base):
                report(_b + (0.15 + 0.6 * frac) * (hi - lo), f"{name}: {message}")

            try:
                fit = fit_patches(tri, layout.points, layout.quads, n_rounds=n_rounds, progress=sub)
            except StopIteration:
                raise FitCancelled(f"fit_nurbs was stopped by the progress callback ({name})") from None
            t2 = time.perf_counter()
            val = layout.valence()
            attempts.append({
                "n_patches": layout.n_quads,
                "patch_size_mm": math.sqrt(area / layout.n_quads),
                "layout_attempts": layout.attempts,
                "layout_method": layout.method,
                "layout_problems": list(layout.problems),
                "irregular_vertices": int((val != 4).sum()),
                "fit_rounds": fit.rounds,
                "deviation_max_mm": fit.deviation_max_mm,
                "layout_s": t1 - t0,
                "fit_s": t2 - t1,
            })
            if fit.deviation_max_mm <= tol or refinement == max_refinements:
                break
            off_share = float(np.mean(fit.patch_max_mm > tol)) if fit.patch_max_mm is not None else 1.0
            grown = None
            if layout.method != "instant meshes" and off_share <= LOCAL_REFINEMENT_SHARE:
                # split triangles missing in a few places (a process's tip, a crest): the surface's own
                # triangles kept there, the rest as it was
                grown = missed_vertices(fit, points, tol=tol, radius_mm=math.sqrt(area / layout.n_quads),
                                        budget=max(want // 15, 50), keep=keep)
            if grown is not None:
                keep = grown
            else:
                # patches 1.3x smaller, or as many more as the deviation is over the tolerance (the error of
                # the irregular split-triangle patches falls about as fast as their area), at most 4x as many
                factor = 1.3**2 if layout.method == "instant meshes" else \
                    min(max(fit.deviation_max_mm / tol, 1.3**2), 4.0)
                want = int(math.ceil(layout.n_quads * factor))
        # patches folded over each other (layout vertices slid past their neighbours): refit with a stiffer
        # membrane around them (ctkit.solid.folds)
        report(lo + 0.76 * (hi - lo), f"{name}: checking that no patches cross")
        crossing, where = crossing_patches(fit.control)
        unfolds = []
        weights = np.ones(len(layout.points))
        factor = UNFOLD_MEMBRANE
        # a stiffer layout may follow the surface less closely (the real L3's thin processes: 1.12 mm at 100x,
        # 1.20 mm at 1000x): a refit is kept only while it deviates no more than the fit before it did (or the
        # tolerance), else the fit stays as it was and its crossings are recorded
        dev_limit = UNFOLD_DEVIATION_SLACK * max(tol, fit.deviation_max_mm)
        while len(crossing) and len(unfolds) < MAX_UNFOLDS:
            n_stiff = stiffen_around(layout.quads, crossing, weights, factor)
            report(lo + 0.77 * (hi - lo), f"{name}: {len(crossing)} patches cross; refitting with a stiffer layout")
            t5 = time.perf_counter()
            try:
                refit = fit_patches(tri, layout.points, layout.quads, n_rounds=n_rounds, vertex_membrane=weights)
            except StopIteration:
                raise FitCancelled(f"fit_nurbs was stopped by the progress callback ({name})") from None
            after, where_after = crossing_patches(refit.control)
            unfolds.append({"crossing_patches": int(len(crossing)), "where": [float(x) for x in where[0]],
                            "deviation_before_mm": fit.deviation_max_mm,
                            "membrane_factor": factor, "stiffened_vertices": n_stiff,
                            "crossing_after": int(len(after)), "deviation_max_mm": refit.deviation_max_mm,
                            "seconds": time.perf_counter() - t5})
            close = refit.deviation_max_mm <= dev_limit
            unfolds[-1]["accepted"] = bool(close and len(after) <= len(crossing))
            if unfolds[-1]["accepted"]:
                fit, crossing, where = refit, after, where_after
            if not close:
                break  # stiffer still would only move further from the surface
            factor *= 10.0
        if unfolds:
            attempts[-1].update(deviation_max_mm=fit.deviation_max_mm, fit_rounds=fit.rounds)
        report(lo + 0.8 * (hi - lo), f"{name}: sewing {layout.n_quads} patches")
        t3 = time.perf_counter()
        scale = float(np.ptp(points, axis=0).max())
        solid = _occ.sew_solid(_occ.bezier_faces(fit.control), tolerance=max(1e-6 * scale, 1e-7), name=name)
        t4 = time.perf_counter()
        vol, _ = _occ.volume_area(solid)
        surf_vol = float(abs(tri.volume))
        vol_err = abs(vol) / surf_vol - 1.0 if surf_vol > 0 else 0.0
        dev = fit.deviation_max_mm
        off = fit.patch_max_mm > tol if fit.patch_max_mm is not None else np.zeros(0, bool)
        if dev > max_dev or (max_volume_error is not None and abs(vol_err) > max_volume_error):
            where = fit.worst_point if fit.worst_point is not None else np.full(3, np.nan)
            tried = ", ".join(f"{a['n_patches']} patches: {a['deviation_max_mm']:.2f} mm" for a in attempts)
            err = SolidFitError(
                f"part {name!r}: the fitted patches miss the surface by up to {dev:.2f} mm (limit "
                f"max_deviation_mm={max_dev:g}) and the solid's volume is {100 * vol_err:+.1f} % off the surface's "
                f"(limit {100 * max_volume_error if max_volume_error is not None else float('inf'):g} %); "
                f"{int(off.sum())} of {len(off)} patches deviate more than tolerance_mm={tol:g}, the worst at "
                f"({where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}) mm; layout {layout.method}"
                + (f" ({layout.problems[0]})" if layout.problems else "") + f"; tried {tried}. Patches larger than the "
                "surface's features (thin plates, small holes) cannot follow them: give a smaller "
                "patch_size_mm or more n_patches, simplify the surface (fill small holes, smooth), or mesh the "
                "surface itself (ctkit.mesh.tetrahedralize), which needs no solid"
            )
            err.figures = dict(part=name, deviation_max_mm=float(dev), volume_error=float(vol_err),
                               n_patches=int(layout.n_quads), patches_over_tolerance=int(off.sum()),
                               patch_size_mm=float(math.sqrt(area / layout.n_quads)),
                               patch_max_mm=None if fit.patch_max_mm is None else fit.patch_max_mm.copy(),
                               worst_point=[float(x) for x in where], attempts=attempts)
            raise err
        rec = {
            **attempts[-1],
            "tolerance_mm": tol,
            "within_tolerance": attempts[-1]["deviation_max_mm"] <= tol,
            "refinements": len(attempts) - 1,
            "attempts": attempts[:-1],
            "sew_s": t4 - t3,
            "surface_triangles": int(len(faces)),
            "dropped_components": int(tri.field_data["dropped_components"][0]),
            "surface_area_mm2": area,
            "surface_volume_mm3": surf_vol,
            "solid_volume_mm3": float(abs(vol)),
            "volume_error": float(vol_err),
            "patches_over_tolerance": int(off.sum()),
            "unfolds": unfolds,
            "crossing_patches": int(len(crossing)),
            "crossing_at": [float(x) for x in where[0]] if len(crossing) else None,
            "method": f"{layout.method} quad layout; Loop-Schaefer bicubic patches of the Catmull-Clark "
                      "control mesh, point-to-plane least squares; BRepBuilderAPI_Sewing",
        }
        report(hi, f"{name}: solid with {layout.n_quads} patches")
        return solid, fit.control, rec

    groups = [[k] for k in range(n_parts)]
    sheets, shared = [], []
    if shared_interfaces is not False and n_parts > 1:
        from .interfaces import find_sheets, touching_groups

        sheets, shared = find_sheets([(n, p, f) for n, _, p, f in cleaned])
        if shared_interfaces is True and not sheets:
            raise InputError(
                f"shared_interfaces=True, but the parts {', '.join(repr(n) for n in names)} share no sheet of "
                "triangles: give the surfaces of ctkit.surface.label_surfaces (touching labels meet at one "
                "shared sheet), or shared_interfaces=False"
            )
        groups = touching_groups(n_parts, sheets, names)
    solids, control, record = {}, {}, {}
    for g, group in enumerate(groups):
        lo, hi = g / len(groups), (g + 1) / len(groups)
        if len(group) == 1:
            name, tri, points, faces = cleaned[group[0]]
            solids[name], control[name], record[name] = fit_one(name, tri, points, faces, lo, hi)
            continue
        from .interfaces import fit_shared

        members = [cleaned[k] for k in group]
        try:
            got = fit_shared(members, [s for s in sheets if s.parts[0] in {m[0] for m in members}],
                             [shared[k] for k in group], fit_one=fit_one, clean=_clean_surface, lo=lo, hi=hi,
                             tolerance_mm=tol, patch_size_mm=patch_size_mm, max_volume_error=max_volume_error,
                             report=report)
        except SolidFitError as exc:
            if shared_interfaces is True:
                raise
            # automatic: the parts fitted one by one, the record saying why their interfaces are not shared
            got = {}
            for j, (name, tri, points, faces) in enumerate(members):
                a = lo + (hi - lo) * j / len(members)
                solid, ctrl, rec = fit_one(name, tri, points, faces, a, a + (hi - lo) / len(members))
                got[name] = (solid, ctrl, {**rec, "shared_interfaces_refused": str(exc)})
        for name, (solid, ctrl, rec) in got.items():
            solids[name], control[name], record[name] = solid, ctrl, rec
    solids = {n: solids[n] for n in names}  # the input's order
    return SolidModel(solids=solids, control={n: control[n] for n in names}, record={n: record[n] for n in names})
