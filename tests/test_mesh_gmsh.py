"""The Gmsh engine of tetrahedralize: clean surfaces, conformal parts, STEP solids, engine="auto"."""

from __future__ import annotations

import re

import numpy as np
import pytest
import pyvista as pv

pytest.importorskip("gmsh", reason="the [gmsh] extra is part of the test set-up")

from ctkit.convert import array_to_image  # noqa: E402
from ctkit.errors import InputError, MissingDependencyError, ParameterError  # noqa: E402
from ctkit.mesh import check_conformity, check_mesh, meshing_info, part_names, tetrahedralize  # noqa: E402
from ctkit.mesh import gmsh_meshing  # noqa: E402
from ctkit.mesh.orientation import signed_volumes  # noqa: E402
from ctkit.mesh.parts import prepare_parts  # noqa: E402
from ctkit.surface import marching_cubes_labels, smooth_windowed_sinc, split_labels  # noqa: E402


@pytest.fixture(scope="module")
def ball():
    return pv.Sphere(radius=10.0, theta_resolution=60, phi_resolution=60)


def _tets(mesh):
    return np.asarray(mesh.cells_dict[pv.CellType.TETRA])


def test_gmsh_meshes_a_clean_surface(ball, tmp_path):
    m = tetrahedralize(ball, engine="gmsh", edge_length=2.0)
    info = meshing_info(m)
    assert info["engine"] == "gmsh" and info["engine_requested"] == "gmsh" and "Gmsh" in info["mesher"]
    assert info["edge_length_mm"] == 2.0 and info["n_elements"] == m.n_cells > 500
    assert part_names(m) == ["part1"]
    assert (signed_volumes(np.asarray(m.points), _tets(m)) > 0).all()
    assert m.volume == pytest.approx(4 / 3 * np.pi * 1000.0, rel=0.02)
    rep = check_mesh(m)
    assert rep.n_errors == 0 and rep.n_warnings <= 0.001 * m.n_cells
    # exported as fTetWild's meshes are: one ABAQUS/CalculiX element set and surface per part
    from ctkit.export import write_mesh

    inp = write_mesh(m, tmp_path / "ball.inp").read_text()
    assert f"{m.n_points} nodes, {m.n_cells} elements, parts part1" in inp
    assert "*ELEMENT, TYPE=C3D4, ELSET=part1" in inp and "*SURFACE, NAME=S_part1, TYPE=ELEMENT" in inp
    # a finer size gives more elements
    assert tetrahedralize(ball, engine="gmsh", edge_length=1.5).n_cells > 1.5 * m.n_cells


def test_gmsh_parts_are_conformal():
    a = np.zeros((14, 14, 24), np.uint8)
    a[2:12, 2:12, 2:12] = 1
    a[2:12, 2:12, 12:22] = 2
    sheets = smooth_windowed_sinc(marching_cubes_labels(array_to_image(a, spacing=(1.0, 1.0, 1.0))),
                                  n_iter=20, pass_band=0.1)
    parts = {{1: "lower", 2: "upper"}[k]: s for k, s in split_labels(sheets).items()}
    m = tetrahedralize(parts, engine="gmsh", edge_length=1.5)
    assert part_names(m) == ["lower", "upper"]
    rep = check_conformity(m)
    assert rep.conformal, rep.problems()
    counts = np.bincount(np.asarray(m.cell_data["part"]))
    assert (counts > 100).all()
    separate = tetrahedralize(parts, engine="gmsh", edge_length=1.5, conformal=False)
    assert not meshing_info(separate)["conformal"]
    assert not check_conformity(separate).conformal  # the parts share no nodes


def test_gmsh_meshes_a_step_solid(tmp_path, ball):
    solid = pytest.importorskip("ctkit.solid")
    pytest.importorskip("OCP")
    model = solid.fit_nurbs(ball, patch_size_mm=4.0)
    m = tetrahedralize(model, engine="gmsh", edge_length=2.0)
    info = meshing_info(m)
    assert info["engine"] == "gmsh" and "solid model" in info["source"]
    assert m.volume == pytest.approx(4 / 3 * np.pi * 1000.0, rel=0.02)
    assert check_mesh(m).n_errors == 0
    path = solid.write_step(model, tmp_path / "ball.step")
    m2 = tetrahedralize(path, engine="auto", edge_length=2.0)
    assert meshing_info(m2)["engine"] == "gmsh" and "STEP solid (ball.step" in meshing_info(m2)["source"]
    assert m2.volume == pytest.approx(m.volume, rel=0.01)


def test_auto_takes_gmsh_for_clean_and_ftetwild_for_open_surfaces(ball):
    m = tetrahedralize(ball, engine="auto", edge_length=2.0)
    assert meshing_info(m)["engine"] == "gmsh" and "closed" in meshing_info(m)["engine_reason"]
    holed = ball.clip(normal="z", origin=(0, 0, 9.0))
    m2 = tetrahedralize(holed, engine="auto", edge_length=3.0, quality="fast")
    info = meshing_info(m2)
    assert info["engine"] == "ftetwild" and "not closed" in info["engine_reason"]
    with pytest.raises(InputError, match="not closed"):
        tetrahedralize(holed, engine="gmsh")


def test_missing_gmsh_is_a_clear_error(monkeypatch, ball):
    monkeypatch.setattr(gmsh_meshing, "gmsh_version", lambda: None)
    from ctkit.mesh import gmsh_engine

    monkeypatch.setattr(gmsh_engine, "gmsh_version", lambda: None)
    with pytest.raises(MissingDependencyError, match=r"pip install ctkit-fe\[gmsh\]"):
        tetrahedralize(ball, engine="gmsh", edge_length=2.0)
    m = tetrahedralize(ball, engine="auto", edge_length=3.0, quality="fast")
    assert meshing_info(m)["engine"] == "ftetwild" and "not installed" in meshing_info(m)["engine_reason"]


def test_engine_parameters_are_checked(ball):
    with pytest.raises(ParameterError, match="engine"):
        tetrahedralize(ball, engine="tetgen")
    with pytest.raises(ParameterError, match="epsilon"):
        tetrahedralize(ball, engine="gmsh", epsilon=0.1)
    with pytest.raises(ParameterError, match="larger than part"):
        tetrahedralize(ball, engine="gmsh", edge_length=50.0)


def test_parts_whose_surfaces_cross_each_other_are_refused_by_gmsh_and_auto_takes_ftetwild():
    # each ball is clean on its own, but they overlap: their skins cross (as smoothed touching labels do)
    a = pv.Sphere(radius=5.0, theta_resolution=30, phi_resolution=30)
    b = pv.Sphere(radius=5.0, center=(8.0, 0.0, 0.0), theta_resolution=30, phi_resolution=30)
    with pytest.raises(InputError, match=r"surfaces of a and b cross each other \(\d+ triangle pairs\)"):
        tetrahedralize({"a": a, "b": b}, engine="gmsh", edge_length=1.0)
    engine, reason = gmsh_meshing.choose_engine("auto", prepare_parts({"a": a, "b": b}), True)
    assert engine == "ftetwild" and "a and b cross each other" in reason
    # apart, the same balls are fine
    far = {"a": a, "b": b.translate((4.0, 0.0, 0.0))}
    assert gmsh_meshing.choose_engine("auto", prepare_parts(far), True)[0] == "gmsh"


@pytest.fixture(scope="module")
def pocket_labels():
    """Two blocks touching over a patch, the rest of their facing sides one voxel (1.25 mm) apart."""
    a = np.zeros((22, 16, 16), np.uint8)  # z, y, x
    a[2:10, 2:14, 2:14] = 1
    a[11:20, 2:14, 2:14] = 2
    a[10, 2:14, 2:9] = 2  # the contact patch; z = 10, x 9..13 is the pocket
    return a, array_to_image(a, spacing=(0.5, 0.5, 1.25))


def test_label_surfaces_share_the_interface_and_gmsh_meshes_them_conformally(pocket_labels):
    from ctkit.convert import image_to_array
    from ctkit.surface import close_label_gaps, crossing_labels, label_surfaces

    a, img = pocket_labels
    closed = image_to_array(close_label_gaps(img))
    filled = (closed != a)
    assert filled.sum() == 12 * 5 and (closed[filled] == 1).all() and filled[10, 2:14, 9:14].all()
    parts = label_surfaces(img)
    assert crossing_labels(parts) == {}
    shared = np.asarray(parts[1].cell_data["neighbour"]) == 2  # C5-C6-like interface: one sheet in both
    assert shared.any() and (np.asarray(parts[2].cell_data["neighbour"]) == 1).sum() == shared.sum()
    m = tetrahedralize({"lower": parts[1], "upper": parts[2]}, engine="auto", edge_length=1.0)
    info = meshing_info(m)
    assert info["engine"] == "gmsh" and part_names(m) == ["lower", "upper"]
    assert check_conformity(m).conformal
    tets, part = _tets(m), np.asarray(m.cell_data["part"])
    common = np.intersect1d(tets[part == 0], tets[part == 1])
    # the nodes both parts' tetrahedra use lie on the interface sheet and cover it
    sheet = parts[1].extract_cells(np.nonzero(shared)[0]).extract_surface(algorithm="dataset_surface")
    _, near = sheet.find_closest_cell(np.asarray(m.points)[common], return_closest_point=True)
    assert np.linalg.norm(np.asarray(m.points)[common] - near, axis=1).max() < 0.1
    assert len(common) > 0.5 * sheet.area / 1.0 ** 2
    vol = m.compute_cell_sizes(length=False, area=False)["Volume"]
    voxel = 0.5 * 0.5 * 1.25
    for k in (0, 1):
        assert vol[part == k].sum() == pytest.approx((closed == k + 1).sum() * voxel, rel=0.03)
    assert check_mesh(m).n_errors == 0
    assert (signed_volumes(np.asarray(m.points), tets) > 0).all()


def test_crossing_labels_names_the_pairs_that_cross():
    from ctkit.surface import crossing_labels

    a = pv.Sphere(radius=5.0, theta_resolution=20, phi_resolution=20)
    b = pv.Sphere(radius=5.0, center=(8.0, 0.0, 0.0), theta_resolution=20, phi_resolution=20)
    found = crossing_labels({1: a, 2: b, 3: b.translate((0.0, 20.0, 0.0))})
    assert list(found) == [(1, 2)] and found[(1, 2)] > 0


def test_gmsh_refuses_self_intersecting_and_non_manifold_surfaces_and_auto_says_why(ball):
    pts = np.asarray(ball.points).copy()
    pts[int(np.argmax(pts[:, 2]))] = (0.0, 0.0, -20.0)  # the north pole pulled through the south pole
    crossed = pv.PolyData.from_regular_faces(pts, ball.regular_faces)
    with pytest.raises(InputError, match=r"surface of part 'part1' intersects itself: \d+ pairs of triangles cross"):
        tetrahedralize(crossed, engine="gmsh", edge_length=2.0)
    engine, reason = gmsh_meshing.choose_engine("auto", prepare_parts(crossed), True)
    # the reason is the check's whole first clause (not cut at the decimal point of a coordinate)
    assert engine == "ftetwild" and re.fullmatch(
        r"auto: part 'part1' is not a clean closed surface \(surface of part 'part1' intersects itself: "
        r"\d+ pairs of triangles cross\)", reason), reason
    f = ball.regular_faces  # a fin on one edge: that edge has three triangles
    fin = pv.PolyData.from_regular_faces(np.vstack([ball.points, ball.points[f[0, 0]] + (0.0, 0.0, 3.0)]),
                                         np.vstack([f, [[f[0, 0], f[0, 1], ball.n_points]]]))
    with pytest.raises(InputError, match=r"not closed: \d+ edges are not used once in each direction"):
        tetrahedralize(fin, engine="gmsh", edge_length=2.0)
    engine, reason = gmsh_meshing.choose_engine("auto", prepare_parts(fin), True)
    assert engine == "ftetwild" and reason.endswith("(holes, or faces facing the wrong way))"), reason


def test_touching_step_solids_are_meshed_conformally_and_overlapping_ones_refused(tmp_path):
    solid = pytest.importorskip("ctkit.solid")
    pytest.importorskip("OCP")
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.gp import gp_Pnt

    def box(x0, x1):
        return BRepPrimAPI_MakeBox(gp_Pnt(x0, 0.0, 0.0), gp_Pnt(x1, 10.0, 10.0)).Solid()

    # two boxes sharing the face x = 10: one mesh, the parts named as in the file, sharing their nodes there
    path = solid.write_step({"lower": box(0.0, 10.0), "upper": box(10.0, 20.0)}, tmp_path / "boxes.step")
    m = tetrahedralize(path, engine="gmsh", edge_length=2.0)
    assert part_names(m) == ["lower", "upper"] and check_conformity(m).conformal
    vol = m.compute_cell_sizes(length=False, area=False)["Volume"]
    part = np.asarray(m.cell_data["part"])
    assert [vol[part == k].sum() for k in (0, 1)] == pytest.approx([1000.0, 1000.0], rel=1e-6)
    common = np.intersect1d(_tets(m)[part == 0], _tets(m)[part == 1])
    assert len(common) > 20 and np.allclose(np.asarray(m.points)[common, 0], 10.0)
    # overlapping boxes: the overlap would be a third part, in both; refused, naming them and its volume
    path = solid.write_step({"lower": box(0.0, 12.0), "upper": box(10.0, 20.0)}, tmp_path / "overlap.step")
    with pytest.raises(InputError, match=r"overlap \(lower and upper: 200 mm\^3 inside both\).*coincident faces"):
        tetrahedralize(path, engine="gmsh", edge_length=2.0)


def test_a_surface_repair_that_loops_is_stopped_with_a_clear_error(monkeypatch):
    # the two-vertebrae phantom's surfaces at h 2 mm get coinciding triangles where two sheets meet at a thin
    # wedge, and Gmsh's surface mesher loops on their repair (over 15 minutes); the watchdog stops it (here
    # after 1 s instead of max(60 s, 10x the first run))
    from ctkit import data
    from ctkit.mesh import gmsh_engine
    from ctkit.surface import label_surfaces

    two = data.two_vertebrae()
    parts = {two.names[k]: p for k, p in label_surfaces(two.labels, gap_voxels=1, n_iter=50, pass_band=0.02,
                                                        target_reduction=0.7, check=False).items()}
    monkeypatch.setattr(gmsh_engine, "REPAIR_MIN_SECONDS", 1.0)
    monkeypatch.setattr(gmsh_engine, "REPAIR_FIRST_RUN_FACTOR", 0.0)
    with pytest.raises(InputError, match=r"did not finish repairing the surface mesh at edge_length=2 mm within 1 s"
                                         r".*smaller edge_length"):
        tetrahedralize(parts, engine="gmsh", edge_length=2.0)
