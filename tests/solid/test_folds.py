"""ctkit.solid.folds: patches folded over each other are found, refitted out, and reported."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import pyvista as pv

pytest.importorskip("OCP", reason="the [cad] extra (cadquery-ocp-novtk) is part of the test set-up")

import ctkit.solid.model as model_module  # noqa: E402
from ctkit.solid import fit_nurbs, solid_report  # noqa: E402
from ctkit.solid import occ as occ_module  # noqa: E402
from ctkit.solid.folds import UNFOLD_MEMBRANE, crossing_patches, stiffen_around, weld  # noqa: E402
from ctkit.solid.layout import quad_layout  # noqa: E402
from ctkit.solid.patches import acc_operator  # noqa: E402
from ctkit.solid.report import crossing_faces  # noqa: E402


@pytest.fixture(scope="module")
def ball():
    return pv.Sphere(radius=10.0, theta_resolution=60, phi_resolution=60)


@pytest.fixture(scope="module")
def layout(ball):
    return quad_layout(np.asarray(ball.points), np.asarray(ball.regular_faces), n_quads=300)


def fold(vertices: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """The control mesh with the first quad's opposite corners swapped: the patches around them fold."""
    v = np.array(vertices, dtype=np.float64)
    a, b = quads[0, 0], quads[0, 2]
    v[[a, b]] = v[[b, a]]
    return v


def control_of(vertices: np.ndarray, quads: np.ndarray) -> np.ndarray:
    return (acc_operator(quads, len(vertices)) @ vertices).reshape(-1, 4, 4, 3)


def test_weld_joins_chains_of_close_points_to_the_lowest_index():
    pts = np.array([[0, 0, 0], [5, 0, 0], [1e-9, 0, 0], [5, 1e-9, 0], [2e-9, 0, 0], [9, 9, 9]], dtype=float)
    assert weld(pts, 1.5e-9).tolist() == [0, 1, 0, 1, 0, 5]


def test_crossing_patches_finds_a_fold_and_nothing_on_a_clean_layout(layout):
    q = layout.quads
    assert len(crossing_patches(control_of(layout.points, q))[0]) == 0
    patches, where = crossing_patches(control_of(fold(layout.points, q), q))
    assert 0 in patches and len(patches) <= 12  # the quads around the swapped corners
    corners = layout.points[[q[0, 0], q[0, 2]]]
    assert np.linalg.norm(where[:, None] - corners[None], axis=2).min(axis=1).max() < 4.0


def test_stiffen_around_raises_the_weights_of_the_patches_and_their_neighbours(layout):
    q = layout.quads
    w = np.ones(len(layout.points))
    n = stiffen_around(q, np.array([0]), w, 10.0)
    touching = np.isin(q, q[0]).any(axis=1)
    assert n == len(np.unique(q[touching])) and n > 4
    assert set(np.flatnonzero(w == 10.0)) == set(np.unique(q[touching]))
    stiffen_around(q, np.array([0]), w, 5.0)  # never lowered
    assert w.max() == 10.0


def test_solid_report_counts_crossing_faces(layout):
    q = layout.quads
    good = occ_module.sew_solid(occ_module.bezier_faces(control_of(layout.points, q)), tolerance=1e-5)
    bad = occ_module.sew_solid(occ_module.bezier_faces(control_of(fold(layout.points, q), q)), tolerance=1e-5)
    assert len(crossing_faces(good)[0]) == 0
    faces, where = crossing_faces(bad)
    assert len(faces) >= 1 and where.shape[1] == 3
    rep = solid_report(bad, seams=False)
    assert rep.crossing_faces == len(faces) and rep.parts["part1"]["crossing_faces"] == len(faces)
    assert "faces cross others" in rep.to_text()
    assert solid_report(good, seams=False).crossing_faces == 0


def test_fit_nurbs_refits_folded_patches_with_a_stiffer_layout(ball, monkeypatch):
    # a fit that folds (the two-vertebrae phantom's union did, on a coarse crest) is made here by swapping two
    # control vertices of the first fit; the refit, given vertex_membrane, is the real one
    real = model_module.fit_patches
    weights = []

    def folding_fit(tri, points, quads, **kw):
        fit = real(tri, points, quads, **kw)
        if kw.get("vertex_membrane") is None:
            v = fold(fit.vertices, quads)
            return dataclasses.replace(fit, vertices=v, control=control_of(v, quads))
        weights.append(np.asarray(kw["vertex_membrane"]).copy())
        return fit

    monkeypatch.setattr(model_module, "fit_patches", folding_fit)
    model = fit_nurbs(ball, patch_size_mm=4.0)
    rec = model.record["part1"]
    assert len(rec["unfolds"]) == 1 and len(weights) == 1
    first = rec["unfolds"][0]
    assert first["crossing_patches"] >= 1 and first["crossing_after"] == 0 and first["accepted"]
    assert first["membrane_factor"] == UNFOLD_MEMBRANE and first["stiffened_vertices"] == (weights[0] > 1).sum()
    assert rec["crossing_patches"] == 0 and rec["crossing_at"] is None
    rep = solid_report(model, reference=ball, seams=False)
    assert rep.crossing_faces == 0 and rep.deviation["max_mm"] < 0.05


def test_fit_nurbs_records_crossings_it_could_not_fit_out(ball, monkeypatch):
    real = model_module.fit_patches

    def always_folding(tri, points, quads, **kw):
        fit = real(tri, points, quads, **kw)
        v = fold(fit.vertices, quads)
        return dataclasses.replace(fit, vertices=v, control=control_of(v, quads))

    monkeypatch.setattr(model_module, "fit_patches", always_folding)
    model = fit_nurbs(ball, patch_size_mm=4.0)
    rec = model.record["part1"]
    assert [u["membrane_factor"] for u in rec["unfolds"]] == [UNFOLD_MEMBRANE * 10**i for i in range(3)]
    assert rec["crossing_patches"] >= 1 and len(rec["crossing_at"]) == 3
    assert solid_report(model, seams=False).crossing_faces >= 1


def test_gmsh_refuses_a_step_whose_faces_cross_before_meshing(layout, tmp_path):
    pytest.importorskip("gmsh", reason="the [gmsh] extra is part of the test set-up")
    from ctkit import mesh
    from ctkit.errors import InputError
    from ctkit.solid import write_step

    q = layout.quads
    bad = occ_module.sew_solid(occ_module.bezier_faces(control_of(fold(layout.points, q), q)), tolerance=1e-5)
    path = write_step(bad, tmp_path / "folded.step")
    with pytest.raises(InputError, match=r"folded\.step: faces of a solid cross each other .* Gmsh would stop there"):
        mesh.tetrahedralize(path, engine="gmsh", edge_length=2.0)


def test_a_refit_that_moves_off_the_surface_is_not_kept(ball, monkeypatch):
    # a stiffer layout may follow a thin process less closely (the real L3: 0.33 -> 0.47 mm at 10x): the fit
    # before unfolding is kept, and its crossings recorded
    real = model_module.fit_patches

    def fold_then_drift(tri, points, quads, **kw):
        fit = real(tri, points, quads, **kw)
        if kw.get("vertex_membrane") is None:
            v = fold(fit.vertices, quads)
            return dataclasses.replace(fit, vertices=v, control=control_of(v, quads))
        far = dict(fit.rounds[-1], to_surface_max_mm=5.0)
        return dataclasses.replace(fit, rounds=[*fit.rounds[:-1], far])

    monkeypatch.setattr(model_module, "fit_patches", fold_then_drift)
    model = fit_nurbs(ball, patch_size_mm=4.0, max_deviation_mm=None)
    rec = model.record["part1"]
    assert len(rec["unfolds"]) == 1 and rec["unfolds"][0]["accepted"] is False
    assert rec["unfolds"][0]["deviation_max_mm"] == 5.0 and rec["deviation_max_mm"] < 1.0
    assert rec["crossing_patches"] >= 1
