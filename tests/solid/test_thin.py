"""ctkit.solid on thin bone: the split-triangle layout's decimation keeps thin plates, local refinement."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv

pytest.importorskip("OCP", reason="the [cad] extra (cadquery-ocp-novtk) is part of the test set-up")

from ctkit.solid import fit_nurbs, solid_report  # noqa: E402
from ctkit.solid import layout as layout_module  # noqa: E402
from ctkit.solid.closest import TriangleLocator  # noqa: E402
from ctkit.solid.decimate import collapse_edges  # noqa: E402
from ctkit.solid.report import distance_to_surface  # noqa: E402


@pytest.fixture(scope="module")
def plate():
    """A flat ellipsoid 30 x 30 x 1 mm: a plate thinner than the patches, with a sharp rim."""
    return pv.ParametricEllipsoid(15.0, 15.0, 0.5, u_res=60, v_res=60, w_res=0).triangulate().clean()


def _arrays(surf):
    return np.asarray(surf.points, dtype=np.float64), np.asarray(surf.regular_faces, dtype=np.int64)


def test_quadric_collapses_keep_the_rim_of_a_thin_plate(plate):
    pts, faces = _arrays(plate)
    misses = {}
    for weight in (0.0, 1000.0):
        dp, df = collapse_edges(pts, faces, 120, error_weight=weight)
        assert layout_module.triangle_problems(dp, df, 2) == []
        misses[weight] = distance_to_surface(pts, pv.PolyData.from_regular_faces(dp, df)).max()
    # shortest edges first eat the rim (millimetres); the quadric error keeps it
    assert misses[0.0] > 1.0
    assert misses[1000.0] < 0.5 * misses[0.0]


def test_kept_vertices_stay_where_they_are(plate):
    pts, faces = _arrays(plate)
    keep = np.linalg.norm(pts - pts[0], axis=1) < 3.0
    dp, df = collapse_edges(pts, faces, 100, error_weight=1000.0, keep=keep)
    assert layout_module.triangle_problems(dp, df, 2) == []
    d = np.min(np.linalg.norm(dp[None] - pts[keep][:, None], axis=2), axis=1)
    assert d.max() < 1e-12


def test_locator_matches_vtk_closest_points(plate):
    pts, faces = _arrays(plate)
    q = pts[::7] + np.random.default_rng(0).normal(0.0, 0.5, (len(pts[::7]), 3))
    tid, near = TriangleLocator(pts, faces).locate(q)
    _, ref = plate.find_closest_cell(q, return_closest_point=True)
    mine, theirs = np.linalg.norm(near - q, axis=1), np.linalg.norm(ref - q, axis=1)
    # exact but where a long rim triangle's centroid is not among the 10 nearest, and then microns off
    assert np.mean(mine <= theirs + 1e-9) > 0.95
    assert (mine - theirs).max() < 0.01
    # the point found lies on the triangle named
    t = pts[faces[tid]]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert np.abs(np.einsum("ij,ij->i", near - t[:, 0], n / np.linalg.norm(n, axis=1)[:, None])).max() < 1e-9


def test_a_plate_thinner_than_its_patches_fits(plate):
    # patches twice the plate's thickness: 1.5 mm off and -7 % volume with shortest-edge layouts
    model = fit_nurbs(plate, patch_size_mm=2.0, max_refinements=0)
    rec = model.record["part1"]
    assert rec["layout_method"].startswith("split triangles")
    rep = solid_report(model, reference=plate)
    assert rep.is_valid and rep.is_closed
    assert abs(rep.volume_error) < 0.01
    assert rep.deviation["max_mm_both"] < 0.3


def test_local_refinement_keeps_the_surface_around_the_misses_worst_first():
    from types import SimpleNamespace

    from ctkit.solid.model import missed_vertices

    grid = np.stack(np.meshgrid(np.arange(20.0), np.arange(20.0), [0.0], indexing="ij"), -1).reshape(-1, 3)
    dev_v = np.zeros(len(grid))
    dev_v[0] = 2.0  # the worst miss, at a corner
    fit = SimpleNamespace(surface_deviation_mm=dev_v, sample_points=np.array([[10.0, 10.0, 0.3]]),
                          sample_deviation_mm=np.array([0.6]))
    both = missed_vertices(fit, grid, tol=0.5, radius_mm=1.5, budget=100)
    near = lambda p: np.linalg.norm(grid - p, axis=1) <= 1.5  # noqa: E731
    assert (both == (near(grid[0]) | near(grid[10 * 20 + 10]))).all()
    first = missed_vertices(fit, grid, tol=0.5, radius_mm=1.5, budget=3)  # the budget reached after the worst
    assert (first == near(grid[0])).all()
    assert missed_vertices(fit, grid, tol=0.5, radius_mm=1.5, budget=100, keep=both) is None
    assert missed_vertices(fit, grid, tol=5.0, radius_mm=1.5, budget=100) is None
