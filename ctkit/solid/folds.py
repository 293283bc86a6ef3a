"""Patches that cross each other: the folds a fit can leave, found and fitted out.

The least-squares fit (:func:`ctkit.solid.patches.fit_patches`) pulls the
patches onto the surface along its normal; along the surface only its weak
point-to-point and membrane terms hold the control mesh. Where the dense
surface is coarse and turns sharply (a decimated crest), a few control
vertices can slide past their neighbours: the patches around them fold over
each other while every sample still lies on the surface, so the deviation
does not show it (the two-vertebrae phantom's union fit: four patches around
one vertex, deviation 0.01 mm, their Jacobian reversed). OpenCascade finds the
sewn solid valid, but its faces cross and a mesher stops there (Gmsh's HXT:
"a segment and a facet intersect").

:func:`crossing_patches` samples every patch on a grid, welds the points the
neighbours share and looks for crossing triangles
(:func:`ctkit.surface.intersections.self_intersections`);
:func:`stiffen_around` gives the membrane term more weight on the control
vertices of the crossing patches and their neighbours, so that a second fit
keeps the layout from sliding there.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..surface.intersections import self_intersections
from .patches import bezier_basis, grid_triangles

__all__ = ["weld", "crossing_patches", "crossing_triangles", "stiffen_around", "UNFOLD_MEMBRANE", "MAX_UNFOLDS", "UNFOLD_DEVIATION_SLACK"]

#: membrane factor of a refit's first attempt on the vertices around crossing patches (x10 per further attempt);
#: on the two-vertebrae phantom's union 10 was enough (45 crossing triangle pairs -> 0) and changed its largest
#: deviation by under 0.01 mm, 100 and 1000 did the same
UNFOLD_MEMBRANE = 10.0
#: refits tried before the crossings are left in the record
MAX_UNFOLDS = 3
#: a refit is kept while its largest deviation is at most this times the fit's before unfolding (or the
#: tolerance): the two-vertebrae phantom's union refit went from 0.722 to 0.721 mm (kept); the real L3's
#: (bench_solid) from 0.57 to 0.47 mm at 10x (kept, 74 -> 21 crossing patches), then 1.12 mm at 100x (not
#: kept; at 1000x it had reached 1.20 mm and the part was refused)
UNFOLD_DEVIATION_SLACK = 1.02


def weld(points: np.ndarray, tol: float) -> np.ndarray:
    """Index of each point's representative: points joined by steps of at most ``tol`` map to the lowest
    index among them."""
    n = len(points)
    pairs = cKDTree(points).query_pairs(float(tol), output_type="ndarray")
    if not len(pairs):
        return np.arange(n)
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, label, np.arange(n))
    return first[label]


def crossing_patches(control: np.ndarray, *, k: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Patches whose surfaces cross another patch (or themselves).

    Parameters
    ----------
    control : numpy.ndarray
        Bicubic Bezier control points (n_patches, 4, 4, 3) [v][u], as
        :class:`~ctkit.solid.patches.PatchFit` gives them.
    k : int
        Grid points per patch side.

    Returns
    -------
    patches : numpy.ndarray
        Sorted indices of the patches with a crossing triangle.
    where : numpy.ndarray
        (n, 3) the centres of the crossing triangle pairs (mm).
    """
    control = np.asarray(control, dtype=np.float64)
    nq = len(control)
    if nq == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    g = np.linspace(0.0, 1.0, k)
    gv, gu = np.meshgrid(g, g, indexing="ij")
    basis = bezier_basis(gu.ravel(), gv.ravel())
    pts = np.einsum("sk,qkc->qsc", basis, control.reshape(nq, 16, 3)).reshape(-1, 3)
    tri = (grid_triangles(k)[None] + (np.arange(nq) * k * k)[:, None, None]).reshape(-1, 3)
    owner = np.arange(len(tri)) // (2 * (k - 1) ** 2)
    return crossing_triangles(pts, tri, owner, weld_rel=1e-7)


def crossing_triangles(points: np.ndarray, triangles: np.ndarray, owner: np.ndarray, *,
                       weld_rel: float) -> tuple[np.ndarray, np.ndarray]:
    """Owners (patches, faces) of crossing triangles of a tessellation whose pieces were sampled apart.

    Points within ``weld_rel`` times the extent of each other are joined first (a seam's points, one copy per
    piece), triangles collapsed by that are dropped, then
    :func:`ctkit.surface.intersections.self_intersections` runs. Returns the sorted owners with a crossing
    triangle and the centres (n, 3) of the crossing pairs.
    """
    scale = float(np.ptp(points, axis=0).max()) or 1.0
    tri = weld(points, weld_rel * scale)[triangles]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])  # collapsed corners
    tri, owner = tri[keep], np.asarray(owner)[keep]
    pairs = self_intersections(points, tri)
    if not len(pairs):
        return np.zeros(0, np.int64), np.zeros((0, 3))
    return np.unique(owner[pairs.ravel()]), points[tri[pairs]].mean(axis=(1, 2))


def stiffen_around(quads: np.ndarray, patches: np.ndarray, weights: np.ndarray, factor: float) -> int:
    """Raise ``weights`` (per control vertex, in place) to ``factor`` on the corners of ``patches`` and of
    the quads that touch them; returns how many vertices that is."""
    quads = np.asarray(quads, dtype=np.int64)
    corners = np.unique(quads[np.asarray(patches, dtype=np.int64)])
    ring = np.unique(quads[np.isin(quads, corners).any(axis=1)])
    weights[ring] = np.maximum(weights[ring], float(factor))
    return int(len(ring))
