"""ctkit.solid: touching parts fitted with coincident interfaces (their union cut by the shared sheets' faces)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("OCP", reason="the [cad] extra (cadquery-ocp-novtk) is part of the test set-up")

from ctkit.convert import array_to_image  # noqa: E402
from ctkit.errors import InputError, ParameterError, SolidFitError  # noqa: E402
from ctkit.solid import fit_nurbs, read_step, solid_report, write_step  # noqa: E402
from ctkit.solid import occ as occ_module  # noqa: E402
from ctkit.solid.interfaces import find_sheets  # noqa: E402
from ctkit.surface import label_surfaces  # noqa: E402

N, R = 20, 7.5


def _labels(kind: str) -> np.ndarray:
    z, y, x = np.mgrid[:N, :N, :N] - (N - 1) / 2
    ball = x**2 + y**2 + z**2 < R**2
    a = np.zeros((N, N, N), np.uint8)
    if kind == "halves":  # a ball cut at its equator: two half-balls touching on a plane
        a[ball & (z < 0)], a[ball & (z >= 0)] = 1, 2
    elif kind == "fold":  # the cut folds over itself (an overhang of label 1 over label 2): no height field
        a[ball] = 2
        a[ball & ((z < 0) | ((x < -2) & (z < 4)) | ((x < 2) & (z >= 2) & (z < 4)))] = 1
    elif kind == "three":  # the upper half split again: three sheets meet along a line inside the ball
        a[ball & (z < 0)], a[ball & (z >= 0) & (x < 0)], a[ball & (z >= 0) & (x >= 0)] = 1, 2, 3
    return a


@pytest.fixture(scope="module")
def halves():
    return label_surfaces(array_to_image(_labels("halves")), gap_voxels=0)


@pytest.fixture(scope="module")
def halves_model(halves):
    return fit_nurbs(halves, patch_size_mm=3.0, tolerance_mm=0.3)


def test_halves_share_one_face_with_their_volumes(halves, halves_model):
    model = halves_model
    assert model.names == ["label1", "label2"]
    a, b = (occ_module.faces_of(model.solids[n]) for n in model.names)
    assert sum(1 for f in a for g in b if f.IsSame(g)) == 1  # one TopoDS_Face bounds both
    for name, surf in zip(model.names, halves.values()):
        vol, _ = occ_module.volume_area(model.solids[name])
        assert occ_module.is_valid(model.solids[name])
        assert vol == pytest.approx(abs(surf.volume), rel=0.01)
        assert model.record[name]["union_of"] == ["label1", "label2"]
        assert model.record[name]["interfaces"][0]["deviation_max_mm"] <= 0.3
    # the two halves of a ball cut at its equator are mirror images
    va, vb = (occ_module.volume_area(model.solids[n])[0] for n in model.names)
    assert va == pytest.approx(vb, rel=0.005)
    rep = solid_report(model, reference=halves, seams=False)
    assert rep.is_valid and rep.is_closed
    for name, other in (("label1", "label2"), ("label2", "label1")):
        gap = rep.parts[name]["interfaces"][other]
        assert gap["shared_faces"] == 1 and gap["gap_max_mm"] == 0.0
    assert "interface with label2: 1 shared faces" in rep.to_text()


def test_parts_fitted_one_by_one_have_a_gap(halves):
    model = fit_nurbs(halves, patch_size_mm=3.0, tolerance_mm=0.3, max_refinements=0, shared_interfaces=False)
    rep = solid_report(model, reference=halves, seams=False)
    gap = rep.parts["label1"]["interfaces"]["label2"]
    assert gap["shared_faces"] == 0 and gap["gap_max_mm"] > 0.0


def test_halves_mesh_conformally_in_gmsh(tmp_path, halves_model):
    pytest.importorskip("gmsh")
    from ctkit.mesh import check_conformity, tetrahedralize

    path = write_step(halves_model, tmp_path / "halves.step")
    back = read_step(path)
    assert back.names == ["label1", "label2"]
    mesh = tetrahedralize(path, engine="gmsh", edge_length=3.0)
    assert sorted(np.unique(mesh.cell_data["part"]).tolist()) == [0, 1]
    conf = check_conformity(mesh)
    assert conf.conformal, conf.problems()
    assert len(conf.interfaces) == 1 and conf.interfaces[0]["matched"] > 50  # the two sides share their nodes


def test_a_model_is_meshed_with_its_shared_faces_as_they_are(halves_model):
    # tetrahedralize(model) hands Gmsh a BRep that keeps the face the halves share: no fragmenting, and each
    # volume keeps its part's name (label1 is the lower half, 5.7 mm below label2)
    pytest.importorskip("gmsh")
    from ctkit.mesh import check_conformity, meshing_info, tetrahedralize

    mesh = tetrahedralize(halves_model, engine="gmsh", edge_length=3.0)
    assert "shared faces kept" in meshing_info(mesh)["source"]
    conf = check_conformity(mesh)
    assert conf.conformal and len(conf.interfaces) == 1 and conf.interfaces[0]["matched"] > 50
    part = np.asarray(mesh.cell_data["part"])
    z = mesh.cell_centers().points[:, 2]
    assert z[part == 0].mean() + 4.0 < z[part == 1].mean()


def test_find_sheets_of_label_surfaces(halves):
    named = [(str(k), np.asarray(p.points, float), np.asarray(p.regular_faces, np.int64)) for k, p in halves.items()]
    sheets, shared = find_sheets(named)
    assert len(sheets) == 1 and sheets[0].parts == ("1", "2")
    assert shared[0].sum() == shared[1].sum() == len(sheets[0].triangles)


def test_shared_interfaces_refusals(halves):
    fold = label_surfaces(array_to_image(_labels("fold")), gap_voxels=0)
    with pytest.raises(SolidFitError, match="'label1'.*'label2' is not a height field"):
        fit_nurbs(fold, patch_size_mm=3.0, shared_interfaces=True)
    three = label_surfaces(array_to_image(_labels("three")), gap_voxels=0)
    with pytest.raises(SolidFitError, match="meets another sheet inside the parts"):
        fit_nurbs(three, patch_size_mm=3.0, shared_interfaces=True)
    # automatic: such parts are fitted one by one, the record says why
    model = fit_nurbs(three, patch_size_mm=3.0, max_refinements=0)
    assert model.names == ["label1", "label2", "label3"]
    assert all("meets another sheet" in r["shared_interfaces_refused"] for r in model.record.values())
    # the middle of the sheet moved 0.05 mm in one part only: triangles shared at the rim, not a whole sheet
    upper = halves[2].copy()
    pts = np.asarray(upper.points).copy()
    on_sheet = np.unique(upper.regular_faces[np.asarray(upper.cell_data["neighbour"]) == 1])
    centre = pts[on_sheet].mean(axis=0)
    lifted = on_sheet[np.linalg.norm(pts[on_sheet] - centre, axis=1) < 3.0]
    pts[lifted, 2] += 0.05
    upper.points = pts
    torn = {"a": halves[1], "b": upper}
    with pytest.raises(SolidFitError, match="share triangles, but without them"):
        fit_nurbs(torn, patch_size_mm=3.0, shared_interfaces=True)
    model = fit_nurbs(torn, patch_size_mm=3.0, max_refinements=0)
    assert model.names == ["a", "b"] and "share triangles" in model.record["a"]["shared_interfaces_refused"]
    apart = {"a": halves[1], "b": halves[2].translate((0.0, 0.0, 30.0))}
    with pytest.raises(InputError, match="share no sheet"):
        fit_nurbs(apart, patch_size_mm=3.0, shared_interfaces=True)
    with pytest.raises(ParameterError, match="shared_interfaces"):
        fit_nurbs(halves, shared_interfaces="yes")
