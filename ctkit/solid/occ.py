"""OpenCascade (``cadquery-ocp``) access for :mod:`ctkit.solid`: import guard, B-rep building and measuring.

Everything that touches ``OCP`` goes through :func:`occ`, which imports it on
first use and raises :class:`ctkit.errors.MissingDependencyError` naming the
``[cad]`` extra when it is not installed, so ``import ctkit.solid`` works
without it.
"""

from __future__ import annotations

import contextlib
import types

import numpy as np

from ..errors import InputError, MissingDependencyError

__all__ = [
    "occ", "INSTALL_HINT", "bezier_faces", "sew_solid", "compound", "solids_of", "faces_of",
    "edge_faces", "quiet", "triangulate", "volume_area", "is_valid", "free_edges", "bicubic_control", "sample_faces",
]

INSTALL_HINT = "pip install ctkit-fe[cad]"
_OCC: types.SimpleNamespace | None = None


def occ() -> types.SimpleNamespace:
    """The OpenCascade classes ctkit uses, imported on first call."""
    global _OCC
    if _OCC is not None:
        return _OCC
    try:
        import OCP  # noqa: F401
    except ImportError as exc:
        raise MissingDependencyError(
            f"solid models need OpenCascade (cadquery-ocp-novtk) and Instant Meshes (pyinstantmeshes): "
            f"{INSTALL_HINT}"
        ) from exc
    from OCP.BRep import BRep_Builder, BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Curve2d, BRepAdaptor_Surface
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeSolid, BRepBuilderAPI_Sewing
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.BRepGProp import BRepGProp
    from OCP.BRepLib import BRepLib
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.collections import (
        Array2_gp_Pnt,
        IndexedDataMap_TopoDS_Shape_List_TopoDS_Shape_TopTools_ShapeMapHasher,
        Sequence_TDF_Label,
    )
    from OCP.Geom import Geom_BezierSurface, Geom_BSplineSurface
    from OCP.BRepTools import BRepTools
    from OCP.gp import gp_Pnt, gp_Pnt2d, gp_Vec
    from OCP.GProp import GProp_GProps
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.Interface import Interface_Static
    from OCP.Message import Message, Message_Gravity
    from OCP.STEPCAFControl import STEPCAFControl_Reader, STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_StepModelType
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.TopAbs import TopAbs_Orientation, TopAbs_ShapeEnum
    from OCP.TopExp import TopExp, TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS, TopoDS_Compound
    from OCP.XCAFApp import XCAFApp_Application
    from OCP.XCAFDoc import XCAFDoc_DocumentTool
    _OCC = types.SimpleNamespace(**{k: v for k, v in locals().items() if k not in ("OCP", "exc")})
    return _OCC


@contextlib.contextmanager
def quiet():
    """Keep OpenCascade's messages (the STEP translators' statistics) off the standard output."""
    o = occ()
    printers = o.Message.DefaultMessenger_s().Printers()
    saved = []
    for p in printers:
        saved.append((p, p.GetTraceLevel()))
        p.SetTraceLevel(o.Message_Gravity.Message_Fail)
    try:
        yield
    finally:
        for p, level in saved:
            p.SetTraceLevel(level)


def bezier_faces(control: np.ndarray) -> list:
    """One ``TopoDS_Face`` per bicubic patch; ``control`` (n, 4, 4, 3) indexed [patch, v, u]."""
    o = occ()
    faces = []
    control = np.asarray(control, dtype=np.float64)
    for patch in control:
        poles = o.Array2_gp_Pnt(1, 4, 1, 4)
        for j in range(4):
            for i in range(4):
                x, y, z = patch[j, i]
                poles.SetValue(i + 1, j + 1, o.gp_Pnt(float(x), float(y), float(z)))
        faces.append(o.BRepBuilderAPI_MakeFace(o.Geom_BezierSurface(poles), 1e-7).Face())
    return faces


def sew_solid(faces: list, *, tolerance: float, name: str = "part"):
    """Sew faces into a closed shell and make an outward-oriented ``TopoDS_Solid`` of it."""
    o = occ()
    sew = o.BRepBuilderAPI_Sewing(tolerance)
    for f in faces:
        sew.Add(f)
    sew.Perform()
    if sew.NbFreeEdges() or sew.NbMultipleEdges():
        raise InputError(
            f"the patches of {name!r} did not sew into a closed shell ({sew.NbFreeEdges()} free and "
            f"{sew.NbMultipleEdges()} multiple edges); try another patch_size_mm"
        )
    shells = []
    ex = o.TopExp_Explorer(sew.SewedShape(), o.TopAbs_ShapeEnum.TopAbs_SHELL)
    while ex.More():
        shells.append(o.TopoDS.Shell(ex.Current()))
        ex.Next()
    if len(shells) != 1:
        raise InputError(f"the patches of {name!r} sewed into {len(shells)} shells instead of one")
    solid = o.BRepBuilderAPI_MakeSolid(shells[0]).Solid()
    o.BRepLib.OrientClosedSolid_s(solid)
    return solid


def compound(shapes: list):
    """A ``TopoDS_Compound`` of the shapes."""
    o = occ()
    comp = o.TopoDS_Compound()
    b = o.BRep_Builder()
    b.MakeCompound(comp)
    for s in shapes:
        b.Add(comp, s)
    return comp


def write_brep(shape, path) -> None:
    """Write a shape as an OpenCascade BRep file (its shared sub-shapes kept shared), for Gmsh."""
    if not occ().BRepTools.Write_s(shape, str(path)):
        raise OSError(f"OpenCascade could not write {path}")


def _explore(shape, kind) -> list:
    o = occ()
    out = []
    ex = o.TopExp_Explorer(shape, kind)
    while ex.More():
        out.append(ex.Current())
        ex.Next()
    return out


def solids_of(shape) -> list:
    o = occ()
    return [o.TopoDS.Solid(s) for s in _explore(shape, o.TopAbs_ShapeEnum.TopAbs_SOLID)]


def faces_of(shape) -> list:
    o = occ()
    return [o.TopoDS.Face(s) for s in _explore(shape, o.TopAbs_ShapeEnum.TopAbs_FACE)]


def edge_faces(shape) -> list[tuple[object, list]]:
    """(edge, [faces]) for every edge of the shape."""
    o = occ()
    m = o.IndexedDataMap_TopoDS_Shape_List_TopoDS_Shape_TopTools_ShapeMapHasher()
    o.TopExp.MapShapesAndAncestors_s(shape, o.TopAbs_ShapeEnum.TopAbs_EDGE, o.TopAbs_ShapeEnum.TopAbs_FACE, m)
    out = []
    for i in range(1, m.Extent() + 1):
        edge = o.TopoDS.Edge(m.FindKey(i))
        lst = m.FindFromIndex(i)
        n = lst.Size()
        if n == 1:
            faces = [o.TopoDS.Face(lst.First())]
        elif n == 2:
            faces = [o.TopoDS.Face(lst.First()), o.TopoDS.Face(lst.Last())]
        else:
            faces = [o.TopoDS.Face(f) for f in lst]
        out.append((edge, faces))
    return out


def free_edges(shape) -> tuple[int, int]:
    """(edges bounding one face only, edges shared by more than two), degenerate edges left out."""
    o = occ()
    n_free = n_multi = 0
    for edge, faces in edge_faces(shape):
        if o.BRep_Tool.Degenerated_s(edge):
            continue
        k = len(faces)  # a seam edge of a periodic face lists that face twice
        n_free += k == 1
        n_multi += k > 2
    return n_free, n_multi


def volume_area(shape) -> tuple[float, float]:
    """Enclosed volume (mm^3) and area (mm^2) of a shape."""
    o = occ()
    g = o.GProp_GProps()
    o.BRepGProp.VolumeProperties_s(shape, g)
    vol = g.Mass()
    g = o.GProp_GProps()
    o.BRepGProp.SurfaceProperties_s(shape, g)
    return float(vol), float(g.Mass())


def is_valid(shape) -> bool:
    return bool(occ().BRepCheck_Analyzer(shape).IsValid())


def triangulate(shape, *, deflection_mm: float, angle_rad: float = 0.3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (n, 3), outward triangles (m, 3) and face index (m,) of the shape's faces.

    Seam points are duplicated per face (each face is triangulated on its own).
    """
    o = occ()
    o.BRepMesh_IncrementalMesh(shape, float(deflection_mm), False, float(angle_rad), True)
    pts, tris, owner = [], [], []
    base = 0
    for k, face in enumerate(faces_of(shape)):
        loc = o.TopLoc_Location()
        tri = o.BRep_Tool.Triangulation_s(face, loc)
        if tri is None:
            continue
        trsf = loc.Transformation()
        n = tri.NbNodes()
        p = np.empty((n, 3))
        for i in range(n):
            q = tri.Node(i + 1).Transformed(trsf)
            p[i] = (q.X(), q.Y(), q.Z())
        m = tri.NbTriangles()
        t = np.empty((m, 3), dtype=np.int64)
        for i in range(m):
            t[i] = tri.Triangle(i + 1).Get()
        t -= 1
        if face.Orientation() == o.TopAbs_Orientation.TopAbs_REVERSED:
            t = t[:, ::-1]
        pts.append(p)
        tris.append(t + base)
        owner.append(np.full(m, k, dtype=np.int64))
        base += n
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    return np.concatenate(pts), np.concatenate(tris), np.concatenate(owner)


def bicubic_control(face) -> np.ndarray | None:
    """The 4x4 control points [v][u] (mm) of an untrimmed single-span bicubic face, else None.

    Faces made by :func:`bezier_faces` qualify, and so do they after a STEP round trip (where
    they come back as B-spline surfaces with one knot span).
    """
    o = occ()
    edges = _explore(face, o.TopAbs_ShapeEnum.TopAbs_EDGE)
    if len(edges) != 4:
        return None
    surf = o.BRep_Tool.Surface_s(face)
    for kind in (o.Geom_BezierSurface, o.Geom_BSplineSurface):
        if not isinstance(surf, kind):  # the bindings hand back the most derived class
            continue
        g = surf
        if g.NbUPoles() != 4 or g.NbVPoles() != 4 or g.IsURational() or g.IsVRational():
            return None
        if kind is o.Geom_BSplineSurface and (g.NbUKnots() != 2 or g.NbVKnots() != 2):
            return None
        u0, u1, v0, v1 = g.Bounds()
        fu0, fu1, fv0, fv1 = o.BRepTools.UVBounds_s(face)
        span = max(abs(u1 - u0), abs(v1 - v0), 1e-12)
        if max(abs(fu0 - u0), abs(fu1 - u1), abs(fv0 - v0), abs(fv1 - v1)) > 1e-9 * span:
            return None  # trimmed
        ctrl = np.empty((4, 4, 3))
        for i in range(4):
            for j in range(4):
                q = g.Pole(i + 1, j + 1)
                ctrl[j, i] = (q.X(), q.Y(), q.Z())
        return ctrl
    return None


def sample_faces(shape, *, k: int = 10, deflection_mm: float = 0.01, owners: bool = False):
    """Points and outward triangles over the shape's faces: a k x k parameter grid on bicubic
    faces (numpy), OpenCascade's mesher with ``deflection_mm`` on any other face.

    Returns ``(points, triangles)``, and the face index of each triangle when ``owners``.
    """
    from .patches import grid_triangles, bezier_basis

    o = occ()
    grid = np.linspace(0.0, 1.0, k)
    gv, gu = np.meshgrid(grid, grid, indexing="ij")
    basis = bezier_basis(gu.ravel(), gv.ravel())
    tri_k = grid_triangles(k)
    pts, tris, own, others = [], [], [], []
    base = 0
    for index, face in enumerate(faces_of(shape)):
        ctrl = bicubic_control(face) if face.Location().IsIdentity() else None
        if ctrl is None:
            others.append((index, face))
            continue
        t = tri_k if face.Orientation() != o.TopAbs_Orientation.TopAbs_REVERSED else tri_k[:, ::-1]
        pts.append(basis @ ctrl.reshape(16, 3))
        tris.append(t + base)
        own.append(np.full(len(t), index, dtype=np.int64))
        base += k * k
    if others:
        p, t, which = triangulate(compound([f for _, f in others]), deflection_mm=deflection_mm)
        pts.append(p)
        tris.append(t + base)
        own.append(np.array([i for i, _ in others], dtype=np.int64)[which])
    if not pts:
        empty = (np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64))
        return empty if owners else empty[:2]
    out = (np.concatenate(pts), np.concatenate(tris), np.concatenate(own))
    return out if owners else out[:2]
