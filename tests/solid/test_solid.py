"""ctkit.solid: B-spline patch solids fitted to closed surfaces, STEP round trips, clear refusals."""

from __future__ import annotations

import doctest
import sys

import numpy as np
import pytest
import pyvista as pv

pytest.importorskip("OCP", reason="the [cad] extra (cadquery-ocp-novtk) is part of the test set-up")

from ctkit.errors import InputError, MissingDependencyError, ParameterError  # noqa: E402
from ctkit.solid import FitCancelled, fit_nurbs, read_step, solid_report, write_step  # noqa: E402
from ctkit.solid import occ as occ_module  # noqa: E402

R_BALL = 10.0
R_RING, R_TUBE = 10.0, 4.0


@pytest.fixture(scope="module")
def ball():
    return pv.Sphere(radius=R_BALL, theta_resolution=80, phi_resolution=80)


@pytest.fixture(scope="module")
def torus():
    return pv.ParametricTorus(ringradius=R_RING, crosssectionradius=R_TUBE, u_res=90, v_res=45, w_res=0) \
        .triangulate().clean()


@pytest.fixture(scope="module")
def ball_model(ball):
    return fit_nurbs(ball, patch_size_mm=4.0)


@pytest.fixture(scope="module")
def torus_model(torus):
    return fit_nurbs(torus, patch_size_mm=3.0)


def _samples(model, k=9):
    pts, _ = occ_module.sample_faces(model.shape, k=k)
    return pts


def test_sphere_fits_within_tolerance(ball, ball_model):
    rep = solid_report(ball_model, reference=ball)
    assert rep.is_valid and rep.is_closed and rep.n_solids == 1
    assert rep.n_patches == ball_model.record["part1"]["n_patches"] > 20
    assert rep.deviation["max_mm_both"] <= ball_model.record["part1"]["tolerance_mm"]
    assert rep.deviation["mean_mm"] < 0.02
    # against the true sphere: the faceted input lies inside it by at most r (1 - cos(pi / 80))
    r = np.linalg.norm(_samples(ball_model), axis=1)
    assert np.abs(r - R_BALL).max() < 0.05
    assert rep.volume_mm3 == pytest.approx(4 / 3 * np.pi * R_BALL**3, rel=5e-3)
    assert abs(rep.volume_error) < 5e-3
    assert rep.seam_angle_deg["p95"] < 5.0


def test_torus_genus_one_fits_within_tolerance(torus, torus_model):
    rep = solid_report(torus_model, reference=torus)
    assert rep.is_valid and rep.is_closed
    assert rep.deviation["max_mm_both"] <= 0.25 and rep.deviation["mean_mm"] < 0.03
    p = _samples(torus_model)
    d = np.abs(np.hypot(np.hypot(p[:, 0], p[:, 1]) - R_RING, p[:, 2]) - R_TUBE)
    assert d.max() < 0.25 and d.mean() < 0.02
    assert rep.volume_mm3 == pytest.approx(2 * np.pi**2 * R_RING * R_TUBE**2, rel=1e-2)
    # genus 1: V - E + F = 0 on the patch layout
    n_faces = len(occ_module.faces_of(torus_model.shape))
    edges = [e for e, f in occ_module.edge_faces(torus_model.shape)]
    from OCP.collections import IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher as ShapeMap
    from OCP.TopAbs import TopAbs_ShapeEnum
    from OCP.TopExp import TopExp

    vertices = ShapeMap()
    TopExp.MapShapes_s(torus_model.shape, TopAbs_ShapeEnum.TopAbs_VERTEX, vertices)
    n_vertices = vertices.Extent()
    assert n_vertices - len(edges) + n_faces == 0


def test_step_round_trip_keeps_volume_and_names(tmp_path, ball_model, torus_model):
    model = fit_nurbs({"ball": pv.Sphere(radius=4.0, theta_resolution=40, phi_resolution=40)}, patch_size_mm=3.0)
    out = write_step(model, tmp_path / "ball.step")
    text = out.read_text()
    assert "SI_UNIT(.MILLI.,.METRE.)" in text and "PRODUCT('ball'" in text
    back = read_step(out)
    assert back.names == ["ball"]
    v0 = solid_report(model, seams=False).volume_mm3
    v1 = solid_report(back, seams=False).volume_mm3
    assert v1 == pytest.approx(v0, rel=1e-9)
    # the patches come back as the same bicubic faces
    a, b = _samples(model), _samples(back)
    assert len(a) == len(b)
    # a torus through AP242 too
    out2 = write_step(torus_model, tmp_path / "torus.stp", schema="AP242")
    rep = solid_report(read_step(out2), seams=False)
    assert rep.is_valid and rep.is_closed
    assert rep.volume_mm3 == pytest.approx(solid_report(torus_model, seams=False).volume_mm3, rel=1e-9)
    assert not list(tmp_path.glob(".*.tmp*"))


def test_several_parts_give_several_named_solids(tmp_path):
    a = pv.Sphere(radius=4.0, center=(0, 0, 0), theta_resolution=40, phi_resolution=40)
    b = pv.Sphere(radius=3.0, center=(12, 0, 0), theta_resolution=40, phi_resolution=40)
    model = fit_nurbs({"C5": a, "C6": b}, patch_size_mm=2.5)
    assert model.names == ["C5", "C6"]
    back = read_step(write_step(model, tmp_path / "two.step"))
    assert back.names == ["C5", "C6"]
    rep = solid_report(back, reference={"C5": a, "C6": b}, seams=False)
    assert rep.n_solids == 2 and rep.is_valid and rep.is_closed
    assert abs(rep.volume_error) < 5e-3
    lines = model.boundaries()
    assert lines.n_lines == sum(len(occ_module.edge_faces(s)) for s in model.solids.values())
    tess = model.tessellate(deflection_mm=0.05)
    assert set(np.unique(tess.cell_data["part"])) == {0, 1}


def test_step_opens_in_gmsh_and_meshes(tmp_path, ball_model):
    gmsh = pytest.importorskip("gmsh")
    path = write_step(ball_model, tmp_path / "ball.step")
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(path))
        gmsh.model.occ.synchronize()
        assert len(gmsh.model.getEntities(3)) == 1
        gmsh.option.setNumber("Mesh.MeshSizeMax", 2.0)
        gmsh.model.mesh.generate(3)
        types, tags, _ = gmsh.model.mesh.getElements(3)
        assert 4 in list(types)  # linear tetrahedra
        n_tets = sum(len(t) for ty, t in zip(types, tags) if ty == 4)
        assert n_tets > 500
    finally:
        gmsh.finalize()


# -- refusals ----------------------------------------------------------------


def test_open_surface_is_refused(ball):
    cut = ball.clip(normal="z", origin=(0, 0, 5.0))
    with pytest.raises(InputError, match="open"):
        fit_nurbs(cut)


def test_non_manifold_surface_is_refused(ball):
    f = ball.regular_faces
    extra = np.array([[f[0, 0], f[0, 1], ball.n_points]])
    pts = np.vstack([ball.points, ball.points[f[0, 0]] + (0, 0, 3.0)])
    bad = pv.PolyData.from_regular_faces(pts, np.vstack([f, extra]))
    with pytest.raises(InputError, match="non-manifold"):
        fit_nurbs(bad)


def test_self_intersecting_surface_is_refused(ball):
    pts = np.asarray(ball.points).copy()
    top = int(np.argmax(pts[:, 2]))
    pts[top] = (0.0, 0.0, -2.0 * R_BALL)  # pull the north pole through the south pole
    with pytest.raises(InputError, match="self-intersecting"):
        fit_nurbs(pv.PolyData.from_regular_faces(pts, ball.regular_faces))


def test_bad_step_files_and_arguments_are_refused(tmp_path, ball_model):
    with pytest.raises(ParameterError, match=r"\.step or \.stp files, got 'ball\.stl'"):
        write_step(ball_model, tmp_path / "ball.stl")
    with pytest.raises(ParameterError, match=r"schema must be one of .*'AP999'"):
        write_step(ball_model, tmp_path / "ball.step", schema="AP999")
    with pytest.raises(ParameterError, match="SolidModel"):
        write_step("ball", tmp_path / "ball.step")
    with pytest.raises(ParameterError, match=r"names to OpenCascade solids .*'part1' is a dict"):
        write_step(ball_model.record, tmp_path / "ball.step")  # the record, not the solids
    with pytest.raises(ParameterError, match="no part"):
        write_step({}, tmp_path / "ball.step")
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a temporary file
    with pytest.raises(InputError, match=r"missing\.step does not exist"):
        read_step(tmp_path / "missing.step")
    (tmp_path / "junk.step").write_text("not a STEP file\n")
    with pytest.raises(InputError, match=r"junk\.step is not a STEP file OpenCascade can read"):
        read_step(tmp_path / "junk.step")


def test_bad_parameters_are_refused(ball):
    with pytest.raises(ParameterError, match="not both"):
        fit_nurbs(ball, patch_size_mm=2.0, n_patches=100)
    with pytest.raises(ParameterError, match="tolerance_mm"):
        fit_nurbs(ball, tolerance_mm=0)
    with pytest.raises(ParameterError, match="n_patches"):
        fit_nurbs(ball, n_patches=2)
    with pytest.raises(ParameterError, match="PolyData"):
        fit_nurbs("ball.stl")


def test_progress_reports_and_cancels(ball):
    seen = []
    fit_nurbs(ball, patch_size_mm=5.0, progress=lambda f, m: seen.append((f, m)))
    fr = [f for f, _ in seen]
    assert fr[-1] == 1.0 and all(0.0 <= f <= 1.0 for f in fr) and len(seen) >= 4
    with pytest.raises(FitCancelled):
        fit_nurbs(ball, patch_size_mm=5.0, progress=lambda f, m: f < 0.3)


def test_missing_cad_extra_is_a_clear_error(monkeypatch, ball, tmp_path):
    monkeypatch.setattr(occ_module, "_OCC", None)
    monkeypatch.setitem(sys.modules, "OCP", None)  # import OCP now raises ImportError
    with pytest.raises(MissingDependencyError, match=r"pip install ctkit-fe\[cad\]"):
        fit_nurbs(ball)
    (tmp_path / "x.step").write_text("ISO-10303-21;")
    with pytest.raises(MissingDependencyError, match=r"ctkit-fe\[cad\]"):
        read_step(tmp_path / "x.step")


def test_instant_meshes_leaves_nothing_behind(ball, tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)
    fit_nurbs(ball, patch_size_mm=5.0)
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert list(tmp_path.iterdir()) == []


def test_docstring_examples_run():
    from ctkit.solid import model, report, step

    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for mod, fn in ((model, model.fit_nurbs), (report, report.solid_report), (step, step.write_step)):
        for test in finder.find(fn, fn.__name__, globs=dict(vars(mod))):
            runner.run(test)
    assert runner.failures == 0 and runner.tries >= 3


def test_a_fit_that_misses_the_surface_is_refused_not_returned():
    from ctkit.errors import SolidFitError

    coarse = pv.Sphere(radius=R_BALL, theta_resolution=30, phi_resolution=30)
    few = dict(n_patches=24, max_refinements=0, tolerance_mm=0.01)  # a few dozen patches: ~0.07 mm off
    with pytest.raises(SolidFitError, match=r"miss the surface by up to .* patches deviate more than") as info:
        fit_nurbs(coarse, max_deviation_mm=0.01, **few)
    fig = info.value.figures
    assert isinstance(info.value, InputError)  # the pipeline's solid stage records it as refused
    assert fig["deviation_max_mm"] > 0.01 and fig["patches_over_tolerance"] > 0 and len(fig["patch_max_mm"]) >= 6
    assert np.linalg.norm(fig["worst_point"]) == pytest.approx(R_BALL, abs=1.0)
    # without limits the same fit is returned, its record saying how far off it is
    model = fit_nurbs(coarse, max_deviation_mm=None, max_volume_error=None, **few)
    rec = model.record["part1"]
    assert not rec["within_tolerance"] and rec["deviation_max_mm"] == pytest.approx(fig["deviation_max_mm"])
    assert rec["volume_error"] == pytest.approx(fig["volume_error"])
    with pytest.raises(SolidFitError, match=r"volume is \+0\.\d % off"):
        fit_nurbs(coarse, max_volume_error=1e-4, **few)
