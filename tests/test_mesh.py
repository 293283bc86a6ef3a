"""Volume meshing: fTetWild runs, conformal parts, ABAQUS-style quality, quadratic elements.

fTetWild's element count changes from run to run, so no test depends on an
exact count; volumes, orientation, conformity and analytic quality values do
not change.
"""

import dataclasses
import json
import math

import numpy as np
import pytest
import pyvista as pv

from ctkit.errors import InputError, ParameterError
from ctkit.mesh import (
    CRITERIA,
    PRESETS,
    TET_FACES,
    MeshingCancelled,
    MeshSettings,
    boundary_faces,
    check_conformity,
    check_mesh,
    element_quality,
    find_interfaces,
    meshing_info,
    part_names,
    tetrahedralize,
    to_quadratic,
)

FAST = dict(quality="fast", epsilon=0.05)


def tet_volumes(mesh):
    cells = np.asarray(mesh.cell_connectivity).reshape(mesh.n_cells, -1)[:, :4]
    p = np.asarray(mesh.points)[cells]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


def part_volumes(mesh):
    vol = tet_volumes(mesh)
    part = np.asarray(mesh.cell_data["part"])
    return {name: float(vol[part == i].sum()) for i, name in enumerate(part_names(mesh))}


@pytest.fixture(scope="module")
def ball():
    return pv.Icosphere(radius=10.0, nsub=3)


@pytest.fixture(scope="module")
def ball_run(ball, tmp_path_factory):
    """One fTetWild run on a 1280-triangle sphere, from an empty working folder."""
    import os

    calls = []
    before = ball.points.copy()
    folder = tmp_path_factory.mktemp("cwd")
    old = os.getcwd()
    os.chdir(folder)
    try:
        mesh = tetrahedralize(ball, edge_length=4.0, progress=lambda f, m: calls.append((f, m)), **FAST)
    finally:
        os.chdir(old)
    return dict(mesh=mesh, calls=calls, folder=folder, before=before)


@pytest.fixture(scope="module")
def boxes():
    """Two 10 mm cubes stacked along z: bone below, disc above, sharing the face z = 10."""
    bone = pv.Box(bounds=(0, 10, 0, 10, 0, 10), level=3).triangulate()
    disc = pv.Box(bounds=(0, 10, 0, 10, 10, 20), level=3).triangulate()
    return {"bone": bone, "disc": disc}


@pytest.fixture(scope="module")
def box_mesh(boxes):
    return tetrahedralize(boxes, edge_length=3.0, **FAST)


@pytest.fixture(scope="module")
def core_shell():
    """Marrow (sphere r = 5) inside cortex (the shell between r = 5 and r = 10)."""
    inner = pv.Icosphere(radius=5.0, nsub=3)
    outer = pv.Icosphere(radius=10.0, nsub=3)
    shell = outer.merge(inner.flip_faces())
    return {"marrow": inner, "cortex": shell}, inner.volume, outer.volume - inner.volume


# --------------------------------------------------------------------------- one part


def test_ball_is_filled_with_positive_tetrahedra(ball, ball_run):
    mesh = ball_run["mesh"]
    assert set(np.unique(mesh.celltypes)) == {pv.CellType.TETRA}
    vol = tet_volumes(mesh)
    assert (vol > 0).all()
    # within the envelope of the input polyhedron: 0.05 mm on a 10 mm sphere
    assert vol.sum() == pytest.approx(ball.volume, rel=0.02)
    assert part_names(mesh) == ["part1"]
    assert (np.asarray(mesh.cell_data["part"]) == 0).all()
    # every node is used, the boundary is closed (each boundary edge in two faces)
    assert len(np.unique(np.asarray(mesh.cell_connectivity))) == mesh.n_points
    assert mesh.extract_surface(algorithm="dataset_surface").n_open_edges == 0


def test_run_records_its_settings_and_count(ball, ball_run):
    mesh = ball_run["mesh"]
    info = meshing_info(mesh)
    assert info["n_elements"] == mesh.n_cells and info["n_nodes"] == mesh.n_points
    assert info["quality"] == "fast" and info["settings"] == PRESETS["fast"].as_dict()
    diag = float(np.linalg.norm(np.ptp(ball.points, axis=0)))
    (kwargs,) = info["trials"][0]["ftetwild_kwargs"]
    # millimetres converted to fractions of the bounding-box diagonal for fTetWild
    assert kwargs["edge_length_fac"] == pytest.approx(4.0 / diag)
    assert kwargs["epsilon"] == pytest.approx(0.05 / diag)
    assert info["edge_length_mm"] == 4.0 and info["epsilon_mm"] == 0.05
    assert info["peak_memory_mb"] > 0 and info["seconds"] > 0
    assert "run to run" in info["note"]


def test_nothing_left_in_the_working_folder_and_input_untouched(ball, ball_run):
    assert list(ball_run["folder"].iterdir()) == []  # no __tracked_surface.stl
    np.testing.assert_array_equal(ball.points, ball_run["before"])


def test_progress_reports_stages_in_order(ball_run):
    fractions = [f for f, _ in ball_run["calls"]]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions, fractions[1:]))
    messages = " | ".join(m for _, m in ball_run["calls"])
    assert "inserting the surface triangles" in messages and "optimisation" in messages


def test_tetrahedralize_prints_nothing(capfd):
    tetrahedralize(pv.Icosphere(radius=10.0, nsub=1), edge_length=6.0, quality="fast", epsilon=0.2)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_cancel_stops_the_run(ball, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

    def stop_at_insertion(fraction, message):
        return "inserting" not in message

    with pytest.raises(MeshingCancelled):
        tetrahedralize(ball, edge_length=4.0, progress=stop_at_insertion, **FAST)
    assert list(tmp_path.iterdir()) == []


def test_target_elements_search_is_recorded():
    ball = pv.Icosphere(radius=10.0, nsub=2)
    mesh = tetrahedralize(ball, target_elements=1500, quality="fast")
    info = meshing_info(mesh)
    assert info["target_elements"] == 1500
    assert 1 <= len(info["trials"]) <= 4
    counts = [t["n_elements"] for t in info["trials"]]
    # the run kept is the one closest to the target (in log scale)
    assert mesh.n_cells == min(counts, key=lambda n: abs(math.log(n / 1500)))
    assert 0.5 < mesh.n_cells / 1500 < 2.0


# --------------------------------------------------------------------------- bad input


def test_sizes_are_checked(ball):
    with pytest.raises(ParameterError, match="edge_length"):
        tetrahedralize(ball, edge_length=0.0)
    with pytest.raises(ParameterError, match="edge_length"):
        tetrahedralize(ball, edge_length=-1.0)
    with pytest.raises(ParameterError, match="larger than part"):
        tetrahedralize(ball, edge_length=25.0)
    with pytest.raises(ParameterError, match="epsilon"):
        tetrahedralize(ball, epsilon=0.0)
    with pytest.raises(ParameterError, match="only one of"):
        tetrahedralize(ball, edge_length=2.0, target_elements=1000)
    with pytest.raises(ParameterError, match="quality"):
        tetrahedralize(ball, quality="best")
    with pytest.raises(ParameterError, match="order"):
        tetrahedralize(ball, order=3)
    with pytest.raises(ParameterError, match="PolyData"):
        tetrahedralize(pv.ImageData(dimensions=(3, 3, 3)))


def test_open_surface_is_refused_with_its_location():
    cup = pv.Icosphere(radius=10.0, nsub=2).clip("z", value=5.0)  # cut open at z = 5
    with pytest.raises(InputError, match="not closed") as err:
        tetrahedralize(cup, edge_length=4.0)
    assert "fill_holes" in str(err.value) and "check_input=False" in str(err.value)
    assert "5.0" in str(err.value)  # the hole's z


def test_self_intersecting_surface_is_refused_with_its_location():
    a = pv.Icosphere(radius=5.0, nsub=2)
    b = pv.Icosphere(radius=5.0, nsub=2, center=(6.0, 0.0, 0.0))
    with pytest.raises(InputError, match="intersects itself") as err:
        tetrahedralize(a.merge(b), edge_length=3.0)
    assert "x 2." in str(err.value) or "x 3." in str(err.value)  # where the spheres cross, x ~ 3


def test_inward_surface_is_turned_outward(ball):
    mesh = tetrahedralize(ball.flip_faces(), edge_length=6.0, quality="fast", epsilon=0.2)
    assert tet_volumes(mesh).sum() == pytest.approx(ball.volume, rel=0.05)


def test_part_hidden_inside_another_vanishes_with_an_error():
    big = pv.Icosphere(radius=10.0, nsub=2)
    small = pv.Icosphere(radius=3.0, nsub=2)  # wholly inside "big": no element is deeper in it
    with pytest.raises(InputError, match="small"):
        tetrahedralize({"big": big, "small": small}, edge_length=4.0, quality="fast", epsilon=0.1)


# --------------------------------------------------------------------------- several parts


def test_stacked_boxes_share_their_interface(box_mesh):
    assert part_names(box_mesh) == ["bone", "disc"]
    vols = part_volumes(box_mesh)
    # fTetWild keeps the boundary within its envelope (0.05 mm), not exactly on the input
    assert vols["bone"] == pytest.approx(1000.0, rel=5e-3)
    assert vols["disc"] == pytest.approx(1000.0, rel=5e-3)
    report = check_conformity(box_mesh)
    assert report.conformal, report.problems()
    assert len(report.duplicate_nodes) == 0 and report.unshared_contacts == ()
    (itf,) = report.interfaces
    assert itf["part_a"] == "bone" and itf["part_b"] == "disc"
    assert itf["faces_a"] == itf["faces_b"] == itf["matched"] > 0
    # the interface faces tile the 10 x 10 mm contact face exactly
    (interface,) = find_interfaces(box_mesh)
    cells = np.asarray(box_mesh.cell_connectivity).reshape(-1, 4)
    tri = box_mesh.points[cells[interface.faces_a[:, 0][:, None], TET_FACES[interface.faces_a[:, 1]]]]
    assert np.allclose(tri[..., 2], 10.0, atol=0.05)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert area == pytest.approx(100.0, rel=0.01)
    assert "<table" in report._repr_html_()


def test_elements_of_a_part_are_contiguous(box_mesh):
    part = np.asarray(box_mesh.cell_data["part"])
    assert (np.diff(part) >= 0).all()


def test_nested_parts_core_and_shell(core_shell):
    parts, v_inner, v_shell = core_shell
    mesh = tetrahedralize(parts, edge_length=3.0, **FAST)
    vols = part_volumes(mesh)
    assert vols["marrow"] == pytest.approx(v_inner, rel=0.01)
    assert vols["cortex"] == pytest.approx(v_shell, rel=0.01)
    report = check_conformity(mesh)
    assert report.conformal, report.problems()
    (itf,) = report.interfaces
    assert itf["faces_a"] == itf["faces_b"] == itf["matched"]
    # the marrow's outside is exactly the interface
    assert len(boundary_faces(mesh, parts="marrow")) == itf["faces_a"]


def test_parts_meshed_separately_for_contact(boxes):
    mesh = tetrahedralize(boxes, edge_length=3.0, conformal=False, **FAST)
    assert meshing_info(mesh)["conformal"] is False
    report = check_conformity(mesh)
    assert not report.conformal
    assert report.unshared_contacts and report.unshared_contacts[0][:2] == ("bone", "disc")
    (itf,) = find_interfaces(mesh)
    assert not itf.shared and len(itf.faces_a) > 0 and len(itf.faces_b) > 0
    assert not set(itf.nodes_a.tolist()) & set(itf.nodes_b.tolist())
    cells = np.asarray(mesh.cell_connectivity).reshape(-1, 4)
    for faces in (itf.faces_a, itf.faces_b):
        z = mesh.points[cells[faces[:, 0][:, None], TET_FACES[faces[:, 1]]]][..., 2]
        assert np.allclose(z, 10.0, atol=0.2)


def test_conformity_catches_duplicated_nodes():
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]])
    good = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3], [0, 2, 1, 4]])}, pts)
    good.cell_data["part"] = np.array([0, 1])
    assert check_conformity(good)
    # the same two tetrahedra with the shared face's nodes duplicated
    split = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3], [5, 7, 6, 4]])}, np.vstack([pts, pts[:3]]))
    split.cell_data["part"] = np.array([0, 1])
    report = check_conformity(split)
    assert not report.conformal
    assert len(report.duplicate_nodes) == 3 and report.unmatched_faces == 2
    # two elements on the same side of a shared face overlap
    overlap = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3], [0, 1, 2, 3]])}, pts[:4])
    assert check_conformity(overlap).same_orientation_faces == 4


# --------------------------------------------------------------------------- quality


RIGHT = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_quality_of_a_right_corner_tetrahedron_is_analytic():
    q = element_quality(RIGHT, np.array([[0, 1, 2, 3]]))
    assert q["volume"][0] == pytest.approx(1 / 6)
    # circumradius sqrt(3)/2; equilateral volume 8 sqrt(3)/27 R^3
    assert q["shape_factor"][0] == pytest.approx((1 / 6) / (8 * math.sqrt(3) / 27 * (math.sqrt(3) / 2) ** 3))
    assert q["aspect_ratio"][0] == pytest.approx(math.sqrt(2))
    assert q["min_face_angle"][0] == pytest.approx(45.0)
    assert q["max_face_angle"][0] == pytest.approx(90.0)
    assert q["min_dihedral"][0] == pytest.approx(math.degrees(math.acos(1 / math.sqrt(3))))
    assert q["max_dihedral"][0] == pytest.approx(90.0)
    # Verdict: 6V sqrt(2) / max corner product (corner 0: 1 * 1 * 1; others: 1 * sqrt2 * sqrt2)
    assert q["scaled_jacobian"][0] == pytest.approx(math.sqrt(2) / 2)
    # inradius 3V / area sum = 0.5 / (1.5 + sqrt(3)/2)
    r = 0.5 / (1.5 + math.sqrt(3) / 2)
    assert q["radius_ratio"][0] == pytest.approx((math.sqrt(3) / 2) / (3 * r))


def test_check_mesh_flags_warnings_and_errors_by_criterion():
    pts = np.vstack([RIGHT, [[1, 1, 1e-5]], [[0.0, 0, 20]], [[0.3, 0.3, 0]]])
    cells = np.array([
        [0, 1, 2, 3],  # fine
        [0, 4, 1, 2],  # flat sliver: shape factor < 1e-4
        [0, 1, 2, 5],  # needle: aspect ratio 20
        [0, 2, 1, 3],  # inverted: error
        [0, 1, 2, 6],  # zero volume: error
    ])
    mesh = pv.UnstructuredGrid({10: cells}, pts)
    mesh.cell_data["part"] = np.array([0, 0, 1, 1, 1])
    mesh.field_data["part_names"] = np.array(["C5", "C6"])
    report = check_mesh(mesh)
    assert report.failed["shape_factor"].tolist() == [1, 3, 4]  # inverted/flat ones too (errors)
    assert report.failed["volume"].tolist() == [3, 4]
    assert 2 in report.failed["aspect_ratio"].tolist()
    assert report.warning_ids.tolist() == [1, 2]
    assert report.error_ids.tolist() == [3, 4]
    rows = {r["part"]: r for r in report.table()}
    assert rows["C5"]["elements"] == 2 and rows["C5"]["warnings"] == 1 and rows["C5"]["errors"] == 0
    assert rows["C6"]["warnings"] == 1 and rows["C6"]["errors"] == 2
    assert rows["C6"]["errors_pct"] == pytest.approx(200 / 3)
    assert rows["total"]["elements"] == 5
    html = report._repr_html_()
    assert "<table" in html and "C6" in html and "66.667" in html
    assert "shape_factor" in report.to_text()


def test_criteria_can_be_changed():
    mesh = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3]])}, RIGHT)
    assert check_mesh(mesh).n_warnings == 0
    strict = dataclasses.replace(CRITERIA["abaqus"], aspect_ratio_max=1.2, name="strict")
    assert check_mesh(mesh, criteria=strict).warning_ids.tolist() == [0]
    with pytest.raises(ParameterError, match="criteria"):
        check_mesh(mesh, criteria="ansys")


def test_fast_mesh_of_the_ball_passes_the_abaqus_check(ball_run):
    report = check_mesh(ball_run["mesh"])
    assert report.n_errors == 0
    assert report.warnings_pct <= 0.1
    assert report.summary()["min_volume"] > 0


# --------------------------------------------------------------------------- quadratic elements


def test_quadratic_midside_nodes_lie_on_the_surface(ball_run):
    lin = ball_run["mesh"]
    smooth = pv.Sphere(radius=10.0, theta_resolution=120, phi_resolution=120)
    quad = to_quadratic(lin, surface=smooth)
    assert set(np.unique(quad.celltypes)) == {pv.CellType.QUADRATIC_TETRA}
    assert quad.n_cells == lin.n_cells
    np.testing.assert_array_equal(quad.points[: lin.n_points], lin.points)
    cells = np.asarray(quad.cell_connectivity).reshape(-1, 10)
    # mid-side nodes of boundary edges sit on the 10 mm sphere (within its tessellation)
    bnd = boundary_faces(lin)
    corner_on = np.zeros(lin.n_points, bool)
    lcells = np.asarray(lin.cell_connectivity).reshape(-1, 4)
    corner_on[lcells[bnd[:, 0][:, None], TET_FACES[bnd[:, 1]]].ravel()] = True
    both = corner_on[cells[:, [0, 1, 1, 2, 2, 0, 0, 3, 1, 3, 2, 3]].reshape(-1, 6, 2)].all(2)
    mids = np.unique(cells[:, 4:][both])
    r = np.linalg.norm(quad.points[mids], axis=1)
    moved = np.abs(r - 10.0) < 0.01
    assert moved.mean() > 0.9  # a few edges across the inside stay straight
    report = check_mesh(quad)
    assert report.n_errors == 0 and (report.metrics["min_jacobian"] > 0).all()
    assert meshing_info(quad)["order"] == 2


def test_tetrahedralize_order_2():
    mesh = tetrahedralize(pv.Icosphere(radius=10.0, nsub=1), edge_length=6.0, quality="fast", epsilon=0.2,
                          order=2)
    assert set(np.unique(mesh.celltypes)) == {pv.CellType.QUADRATIC_TETRA}
    assert check_mesh(mesh).n_errors == 0
    assert json.loads(str(mesh.field_data["meshing"][0]))["order"] == 2


# --------------------------------------------------------------------------- input decimation (presimplify)


def test_presimplify_decimates_the_input_within_half_the_envelope_first():
    ball = pv.Icosphere(radius=10.0, nsub=5)  # 20480 triangles
    eps = 0.1
    settings = MeshSettings(**{**PRESETS["fast"].as_dict(), "presimplify": 0.75})
    mesh = tetrahedralize(ball, edge_length=3.0, epsilon=eps, quality=settings)
    pre = meshing_info(mesh)["trials"][0]["presimplify"][0]
    assert pre["n_faces_in"] == ball.n_cells and pre["n_faces_out"] <= 0.3 * ball.n_cells
    assert pre["max_error_mm"] == pytest.approx(eps / 2)
    # the boundary stays within the envelope of the *input* plus the decimation's bound
    r = np.linalg.norm(np.asarray(mesh.points) - np.asarray(ball.center), axis=1)
    cells = np.asarray(mesh.cell_connectivity).reshape(-1, 4)
    bf = boundary_faces(mesh)
    outer = r[np.unique(cells[bf[:, 0][:, None], TET_FACES[bf[:, 1]]])]
    assert np.abs(outer - 10.0).max() <= 1.5 * eps + 0.02  # + the icosphere's own chord error
    assert check_mesh(mesh).n_errors == 0
    assert ball.n_cells == 20480  # the input is not modified


def test_presimplify_is_skipped_for_small_inputs_and_for_several_parts(ball, boxes):
    settings = MeshSettings(**{**PRESETS["fast"].as_dict(), "presimplify": 0.5})
    small = tetrahedralize(ball, edge_length=4.0, quality=settings)  # 1280 triangles: nothing to gain
    assert meshing_info(small)["trials"][0]["presimplify"] == [None]
    multi = tetrahedralize(boxes, edge_length=2.0, quality=settings)
    assert meshing_info(multi)["trials"][0]["presimplify"] == [None]


@pytest.mark.parametrize("bad", [dict(presimplify=1.0), dict(presimplify=-0.1), dict(stop_energy=0.0),
                                 dict(edge_length_fac=2.0), dict(num_opt_iter=1.5)])
def test_mesh_settings_are_checked(bad):
    with pytest.raises(ParameterError, match="MeshSettings." + next(iter(bad))):
        MeshSettings(**bad)
