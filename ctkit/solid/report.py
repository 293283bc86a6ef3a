"""Measure a solid model: validity, closedness, volume and area, deviation from its surface, seam angles."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyvista as pv
import vtk

from ..errors import ParameterError
from . import occ as _occ
from .model import SolidModel, drop_collapsed, named_surfaces

__all__ = ["SolidReport", "solid_report", "crossing_faces", "distance_to_surface", "shared_faces", "interface_gaps"]


def shared_faces(model: SolidModel) -> dict[tuple[str, str], int]:
    """(part, part) -> how many faces the two parts' solids share (one face bounding both)."""
    names = model.names
    faces = {n: _occ.faces_of(s) for n, s in model.solids.items()}
    hashes = {n: {} for n in names}
    for n in names:
        for f in faces[n]:
            hashes[n].setdefault(f.__hash__(), []).append(f)
    out = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            k = sum(1 for h, fs in hashes[a].items() if h in hashes[b]
                    and any(f.IsSame(g) for f in fs for g in hashes[b][h]))
            if k:
                out[(a, b)] = k
    return out


def interface_gaps(model: SolidModel, surfaces: dict, *, near_mm: float = 0.05) -> dict:
    """(part, part) -> gap (``gap_mean_mm``, ``gap_max_mm``) between two parts' solids along a sheet their surfaces share.

    The patch samples of part A within ``near_mm`` of B's surface (A's side of the shared sheet)
    are measured to B's patches. Parts with no such samples are left out; parts that
    share faces have no gap (0).
    """
    names = [n for n in model.names if n in surfaces]
    if len(names) < 2:
        return {}
    tess = model.tessellate(samples=6)
    part = np.asarray(tess.cell_data["part"])
    skins = {n: tess.extract_cells(np.flatnonzero(part == model.names.index(n))).extract_surface(
        algorithm="dataset_surface") for n in names}
    together = shared_faces(model)
    out = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            pa = np.asarray(skins[a].points)
            ref = surfaces[b] if surfaces[b].is_all_triangles else surfaces[b].triangulate()
            on = distance_to_surface(pa, ref) < near_mm
            if (a, b) in together:
                out[(a, b)] = {"gap_mean_mm": 0.0, "gap_max_mm": 0.0, "samples": int(on.sum())}
            elif on.any():
                gap = distance_to_surface(pa[on], skins[b])
                out[(a, b)] = {"gap_mean_mm": float(gap.mean()), "gap_max_mm": float(gap.max()), "samples": int(on.sum())}
    return out


def distance_to_surface(points: np.ndarray, surface: pv.PolyData) -> np.ndarray:
    """Unsigned distance (mm) from points (n, 3) to a triangle surface."""
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy

    if len(points) == 0:
        return np.zeros(0)
    f = vtk.vtkImplicitPolyDataDistance()
    f.SetInput(surface)
    out = vtk.vtkDoubleArray()
    f.FunctionValue(numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64), deep=1), out)
    return np.abs(vtk_to_numpy(out)).astype(np.float64)


def _vertex_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    t = points[faces]
    a = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) / 3.0
    return sum(np.bincount(faces[:, k], weights=a, minlength=len(points)) for k in range(3))


def _stats(d: np.ndarray, w: np.ndarray) -> dict:
    order = np.argsort(d)
    cw = np.cumsum(w[order])
    p95 = float(d[order][min(np.searchsorted(cw, 0.95 * cw[-1]), len(d) - 1)]) if cw[-1] > 0 else float(np.quantile(d, 0.95))
    return {"mean_mm": float(np.average(d, weights=w if w.sum() > 0 else None)), "p95_mm": p95, "max_mm": float(d.max())}


def _seam_angles(solid) -> np.ndarray:
    """Angle (deg) between the two faces' normals at points along each edge shared by two faces."""
    o = _occ.occ()
    out = []
    p, d1u, d1v = o.gp_Pnt(), o.gp_Vec(), o.gp_Vec()
    adaptors: dict = {}

    def normal(face, edge, t):
        uv = o.BRepAdaptor_Curve2d(edge, face).Value(t)
        key = face.__hash__()
        ad = adaptors.get(key)
        if ad is None:
            ad = adaptors[key] = o.BRepAdaptor_Surface(face)
        ad.D1(uv.X(), uv.Y(), p, d1u, d1v)
        n = np.array([d1u.Y() * d1v.Z() - d1u.Z() * d1v.Y(), d1u.Z() * d1v.X() - d1u.X() * d1v.Z(),
                      d1u.X() * d1v.Y() - d1u.Y() * d1v.X()])
        if face.Orientation() == o.TopAbs_Orientation.TopAbs_REVERSED:
            n = -n
        ln = np.linalg.norm(n)
        return n / ln if ln > 0 else None

    for edge, faces in _occ.edge_faces(solid):
        if len(faces) != 2 or o.BRep_Tool.Degenerated_s(edge) or faces[0].IsSame(faces[1]):
            continue
        c = o.BRepAdaptor_Curve(edge)
        a, b = c.FirstParameter(), c.LastParameter()
        for s in (0.25, 0.5, 0.75):
            t = a + s * (b - a)
            n0, n1 = normal(faces[0], edge, t), normal(faces[1], edge, t)
            if n0 is not None and n1 is not None:
                out.append(np.degrees(np.arccos(np.clip(n0 @ n1, -1.0, 1.0))))
    return np.asarray(out, dtype=np.float64)


@dataclass
class SolidReport:
    """Measurements of a solid model (see :func:`solid_report`); mm, mm^2, mm^3, degrees.

    ``deviation``: distances between the solid and the reference surface,
    ``mean_mm``/``p95_mm``/``max_mm`` from the solid to the surface,
    ``reverse_*`` from the surface to the solid, ``max_mm_both`` the larger
    maximum (area-weighted mean and 95th percentile; measured on a
    grid of ``samples`` x ``samples`` points on each patch).
    ``seam_angle_deg``: angle between the two patches' normals across
    their shared boundary (0 = tangent-plane, G1, continuity).
    ``parts``: per part its ``patches``, ``volume_mm3``, ``area_mm2``,
    ``volume_error`` against its own reference surface (when the reference
    names it), and ``interfaces``: per neighbour the faces the two solids
    share and the gap between them along their shared sheet
    (``gap_mean_mm``/``gap_max_mm``: 0 when they share faces, else measured
    from one part's patches near the neighbour's surface to its patches).
    ``is_closed`` holds when every solid is closed on its own.
    ``crossing_faces``: faces of a solid that cross one of its other faces
    (or themselves), found on its tessellation; OpenCascade's validity check
    does not look for them, and a mesher stops where they are (``crossing_at``:
    the first place, mm; ``parts[name]["crossing_faces"]`` per part).
    """

    n_solids: int
    n_patches: int
    is_valid: bool
    is_closed: bool
    n_free_edges: int
    volume_mm3: float
    area_mm2: float
    parts: dict = field(default_factory=dict)
    reference_volume_mm3: float | None = None
    reference_area_mm2: float | None = None
    volume_error: float | None = None
    area_error: float | None = None
    deviation: dict | None = None
    seam_angle_deg: dict | None = None
    deflection_mm: float | None = None
    crossing_faces: int | None = None
    crossing_at: list | None = None

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    def to_text(self) -> str:
        lines = [
            f"SolidReport: {self.n_solids} solid(s), {self.n_patches} patches; valid {'yes' if self.is_valid else 'no'}, "
            f"closed {'yes' if self.is_closed else 'no'} ({self.n_free_edges} free edges)",
            f"  volume {self.volume_mm3:.6g} mm^3, area {self.area_mm2:.6g} mm^2",
        ]
        if self.volume_error is not None:
            lines.append(f"  vs reference: volume {100 * self.volume_error:+.3f}%, area {100 * self.area_error:+.3f}%")
        if self.deviation:
            d = self.deviation
            lines.append(
                f"  deviation solid->surface mean {d['mean_mm']:.4f}, 95% {d['p95_mm']:.4f}, max {d['max_mm']:.4f} mm; "
                f"surface->solid mean {d['reverse_mean_mm']:.4f}, 95% {d['reverse_p95_mm']:.4f}, "
                f"max {d['reverse_max_mm']:.4f} mm"
            )
        for name, p in self.parts.items():
            line = f"  {name}: {p['patches']} patches, volume {p['volume_mm3']:.6g} mm^3"
            if "volume_error" in p:
                line += f" ({100 * p['volume_error']:+.3f}% vs its surface)"
            for other, g in p.get("interfaces", {}).items():
                line += (f"; interface with {other}: {g['shared_faces']} shared faces, gap mean {g['gap_mean_mm']:.3f}, "
                         f"max {g['gap_max_mm']:.3f} mm")
            if len(self.parts) > 1:
                lines.append(line)
        if self.crossing_faces is not None:
            lines.append("  no faces cross" if not self.crossing_faces else
                         f"  {self.crossing_faces} faces cross others, the first around "
                         f"({self.crossing_at[0]:.1f}, {self.crossing_at[1]:.1f}, {self.crossing_at[2]:.1f}) mm: "
                         "a mesher stops there")
        if self.seam_angle_deg:
            a = self.seam_angle_deg
            lines.append(f"  seam angle (G1) mean {a['mean']:.2f}, 95% {a['p95']:.2f}, max {a['max']:.2f} deg "
                         f"over {a['n']} samples")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return self.to_text()

    def _repr_html_(self) -> str:
        import html

        return "<pre>" + html.escape(self.to_text()) + "</pre>"


def _as_model(solid) -> SolidModel:
    if isinstance(solid, SolidModel):
        return solid
    if hasattr(solid, "ShapeType"):
        found = _occ.solids_of(solid)
        return SolidModel(solids={f"part{i + 1}": s for i, s in enumerate(found)})
    raise ParameterError(f"solid must be a ctkit.solid.SolidModel or an OpenCascade shape, got {type(solid).__name__}")


def crossing_faces(solid, *, deflection_mm: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Faces of one solid that cross another of its faces (or themselves).

    Found on OpenCascade's tessellation of the whole solid (``deflection_mm``;
    neighbouring faces share their seams' points, welded here), by
    :func:`ctkit.surface.intersections.self_intersections`. A coarse
    tessellation crosses where two faces meet at a very sharp angle though the
    faces do not (0.02 mm found such a pair on the two-vertebrae phantom's
    coarser model; 0.005 mm, the default, did not). Returns the face
    indices (in ``TopExp_Explorer`` order) and the centres (n, 3) of the
    crossing triangle pairs (mm).
    """
    from .folds import crossing_triangles

    p, t, owner = _occ.triangulate(solid, deflection_mm=deflection_mm)
    if not len(t):
        return np.zeros(0, np.int64), np.zeros((0, 3))
    return crossing_triangles(p, t, owner, weld_rel=1e-5)  # a seam's points, evaluated on each of its two faces


def solid_report(solid, *, reference=None, samples: int = 12, deflection_mm: float = 0.005,
                 seams: bool = True, crossings: bool = True) -> SolidReport:
    """Check and measure a solid model, optionally against the surface it was fitted to.

    Parameters
    ----------
    solid : SolidModel or OCP TopoDS_Shape
    reference : pyvista.PolyData, dict or list, optional
        The surface(s) the solid stands for (all parts together).
    samples : int
        Grid points per side on each bicubic patch where the deviation is measured.
    deflection_mm : float
        Chordal deflection of OpenCascade's tessellation of any other face.
    seams : bool
        Measure the angle between neighbouring patches along their seams.
    crossings : bool
        Look for faces that cross each other (:func:`crossing_faces`).

    Returns
    -------
    SolidReport

    Examples
    --------
    >>> import pyvista as pv
    >>> from ctkit.solid import fit_nurbs, solid_report
    >>> ball = pv.Sphere(radius=8.0, theta_resolution=50, phi_resolution=50)
    >>> rep = solid_report(fit_nurbs(ball, patch_size_mm=3.0), reference=ball)
    >>> rep.is_valid, rep.deviation["max_mm"] < 0.05
    (True, True)
    """
    model = _as_model(solid)
    shape = model.shape
    vol = area = 0.0
    parts = {}
    n_free, closed = 0, True
    for name, s in model.solids.items():  # each on its own: a face two parts share bounds both
        free, multi = _occ.free_edges(s)
        n_free += free
        closed &= free == 0 and multi == 0
        v, a = _occ.volume_area(s)
        vol += v
        area += a
        parts[name] = {"patches": len(_occ.faces_of(s)), "volume_mm3": v, "area_mm2": a}
    for (a, b), n in shared_faces(model).items():
        parts[a].setdefault("interfaces", {})[b] = {"shared_faces": n, "gap_mean_mm": 0.0, "gap_max_mm": 0.0}
        parts[b].setdefault("interfaces", {})[a] = {"shared_faces": n, "gap_mean_mm": 0.0, "gap_max_mm": 0.0}
    rep = SolidReport(
        n_solids=len(model.solids), n_patches=sum(p["patches"] for p in parts.values()),
        is_valid=_occ.is_valid(shape), is_closed=closed and bool(model.solids), n_free_edges=n_free,
        volume_mm3=vol, area_mm2=area, parts=parts,
    )
    if reference is not None:
        # a component collapsed to a point bounds nothing (fit_nurbs leaves it out too)
        surfs = [drop_collapsed(s if s.is_all_triangles else s.triangulate())[0] for _, s in named_surfaces(reference)]
        ref = surfs[0] if len(surfs) == 1 else pv.merge(surfs)
        ref = ref if ref.is_all_triangles else ref.triangulate()
        ref_vol = float(sum(abs(s.volume) for s in surfs))
        ref_area = float(sum(s.area for s in surfs))
        rep.reference_volume_mm3, rep.reference_area_mm2 = ref_vol, ref_area
        rep.volume_error = (vol - ref_vol) / ref_vol if ref_vol else None
        rep.area_error = (area - ref_area) / ref_area if ref_area else None
        p, t = _occ.sample_faces(shape, k=samples, deflection_mm=deflection_mm)
        tess = pv.PolyData.from_regular_faces(p, t)
        fwd = _stats(distance_to_surface(p, ref), _vertex_areas(p, t))
        rp = np.asarray(ref.points, dtype=np.float64)
        back = _stats(distance_to_surface(rp, tess), _vertex_areas(rp, ref.regular_faces))
        rep.deviation = {**fwd, "reverse_mean_mm": back["mean_mm"], "reverse_p95_mm": back["p95_mm"],
                         "reverse_max_mm": back["max_mm"], "max_mm_both": max(fwd["max_mm"], back["max_mm"])}
        rep.deflection_mm = float(deflection_mm)
        named = dict(named_surfaces(reference))
        for name, s in model.solids.items():
            if name in named and abs(named[name].volume) > 0:
                parts[name]["volume_error"] = parts[name]["volume_mm3"] / abs(named[name].volume) - 1.0
        for (a, b), gap in interface_gaps(model, named).items():
            if b not in parts[a].get("interfaces", {}):
                parts[a].setdefault("interfaces", {})[b] = {"shared_faces": 0, **gap}
                parts[b].setdefault("interfaces", {})[a] = {"shared_faces": 0, **gap}
    if crossings:
        n_cross, first = 0, None
        for name, s in model.solids.items():
            which, where = crossing_faces(s, deflection_mm=deflection_mm)
            parts[name]["crossing_faces"] = int(len(which))
            n_cross += len(which)
            if len(which) and first is None:
                first = [float(x) for x in where[0]]
        rep.crossing_faces, rep.crossing_at = n_cross, first
    if seams:
        ang = np.concatenate([_seam_angles(s) for s in model.solids.values()]) if model.solids else np.zeros(0)
        if len(ang):
            rep.seam_angle_deg = {"mean": float(ang.mean()), "p95": float(np.quantile(ang, 0.95)),
                                  "max": float(ang.max()), "n": int(len(ang))}
    return rep
