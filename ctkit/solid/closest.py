"""Closest points on a triangle surface for many query points at once.

The fit of the patches asks, in every round, for the closest surface point of
each patch sample (hundreds of thousands on a skull) and the closest patch
point of each surface vertex. VTK's cell locator answers one point per Python
call (about 15 microseconds each, and as much again in the call); here a
k-d tree of triangle centroids gives each query point its ``k`` nearest
triangles, and the exact closest point on each is found for all of them at
once (Ericson, *Real-Time Collision Detection*, 5.1.5). With ``k = 10`` it
is exact for all but about 0.1 % of points near the head CT's skull, which it
places at most 0.2 mm too far.

Matching only triangles that face the query point's way (a plate thinner
than a patch has its other side close by) was tried on the skull and made
the fit worse (patches folded near irregular vertices matched far-off
surface): it is not used.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["closest_points_on_triangles", "TriangleLocator"]


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest points (n, 3) of triangles (a, b, c) to points p, all (n, 3), pairwise."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def safe(x):
        return np.where(np.abs(x) > 1e-300, x, 1e-300)

    denom = safe(va + vb + vc)
    out = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]  # inside the face
    # the Voronoi regions of the edges and corners, lowest precedence first (later ones win)
    w = (d4 - d3) / safe((d4 - d3) + (d5 - d6))
    m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out[m] = (b + (c - b) * w[:, None])[m]
    w = d2 / safe(d2 - d6)
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out[m] = (a + ac * w[:, None])[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    v = d1 / safe(d1 - d3)
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out[m] = (a + ab * v[:, None])[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    return out


class TriangleLocator:
    """Closest points on a triangle surface (mm): ``locate(points) -> (triangle, point)``.

    Parameters
    ----------
    points, faces : numpy.ndarray
        (n, 3) mm and (m, 3) vertex indices.
    k : int
        Nearest triangles (by centroid) examined per query point.
    """

    def __init__(self, points: np.ndarray, faces: np.ndarray, *, k: int = 10):
        self.points = np.asarray(points, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        t = self.points[self.faces]
        self.k = int(min(k, len(self.faces)))
        self.tree = cKDTree(t.mean(axis=1))

    def locate(self, query: np.ndarray, *, chunk: int = 50_000) -> tuple[np.ndarray, np.ndarray]:
        """The closest triangle (n,) and point (n, 3) of each query point (n, 3)."""
        query = np.asarray(query, dtype=np.float64)
        tid = np.zeros(len(query), dtype=np.int64)
        out = np.zeros((len(query), 3))
        k = self.k
        for s in range(0, len(query), chunk):
            q = query[s:s + chunk]
            _, cand = self.tree.query(q, k=k)
            cand = cand.reshape(len(q), k)
            f = self.faces[cand.ravel()]
            qq = np.repeat(q, k, axis=0)
            cp = closest_points_on_triangles(qq, self.points[f[:, 0]], self.points[f[:, 1]], self.points[f[:, 2]])
            d2 = ((cp - qq) ** 2).sum(axis=1).reshape(len(q), k)
            best = np.argmin(d2, axis=1)
            rows = np.arange(len(q))
            tid[s:s + chunk] = cand[rows, best]
            out[s:s + chunk] = cp.reshape(len(q), k, 3)[rows, best]
        return tid, out
