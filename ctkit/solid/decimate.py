"""Decimation of a closed manifold triangle surface that keeps its topology: the split-triangle layout's base.

VTK's decimators change the topology of thin plates (their two sides meet),
which no patch layout of the original surface may do. Here an edge collapses
only when the link condition holds (its two ends share exactly the two
opposite vertices: no handle closes, no vertex pinches) and no triangle
around it turns by more than 60 degrees (no fold-over).

Which edge goes first decides where the layout is fine. Shortest edges first
(``error_weight=0``) gives triangles of one size everywhere and eats what is
thinner than they are: a thin process or the rim of a plate shrinks to its
base (on the head CT's skull 15,000 triangles of 95,000 left parts of the
surface 9 mm from the decimated one). With Garland and Heckbert's quadric
error (sum of squared distances to the planes of the triangles merged into a
vertex) in the cost the layout stays fine where the bone is thin or curved
and coarse where it is flat, and each collapse keeps one of the edge's ends
where that costs least, so most layout vertices stay on the surface.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

__all__ = ["collapse_edges"]


def _plane_quadrics(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per vertex the sum of its triangles' plane quadrics, as (n, 10): xx xy xz yy yz zz x y z 1 coefficients."""
    p = points[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1)
    n = n / np.where(length > 0, length, 1.0)[:, None]
    d = -(n * p[:, 0]).sum(axis=1)
    a, b, c = n.T
    q = np.stack([a * a, a * b, a * c, b * b, b * c, c * c, a * d, b * d, c * d, d * d], axis=1)
    out = np.zeros((len(points), 10))
    for k in range(3):
        np.add.at(out, faces[:, k], q)
    return out


def _q_eval(q, p) -> float:
    x, y, z = p
    return (q[0] * x * x + 2 * q[1] * x * y + 2 * q[2] * x * z + q[3] * y * y + 2 * q[4] * y * z + q[5] * z * z
            + 2 * (q[6] * x + q[7] * y + q[8] * z) + q[9])


def collapse_edges(points: np.ndarray, faces: np.ndarray, n_faces: int, *,
                   error_weight: float = 0.0, keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Decimate a closed manifold triangle mesh to about ``n_faces`` triangles, keeping its topology.

    Parameters
    ----------
    points, faces : numpy.ndarray
        (n, 3) mm and (m, 3) vertex indices of a closed manifold surface.
    n_faces : int
        Triangles wanted (fewer are never made; more remain where no edge may go).
    error_weight : float
        0: shortest edges first, collapsed to their midpoints. Above 0: an
        edge's cost is its squared length (mm^2) plus ``error_weight`` times
        the quadric error (mm^2) of the cheapest of its two ends and its
        midpoint, where it collapses; larger values keep the layout finer
        where the surface is thin or curved.
    keep : numpy.ndarray of bool, optional
        Per vertex: never moved nor removed (an edge between two kept
        vertices stays, one with a kept end collapses onto it): the layout
        keeps the surface's own triangles there (local refinement where a fit
        missed a small feature).

    Returns
    -------
    points, faces : numpy.ndarray
        The decimated surface (only the vertices still used).
    """
    pts = [tuple(map(float, p)) for p in np.asarray(points, dtype=np.float64)]
    tris = [list(map(int, t)) for t in faces]
    quadric = error_weight > 0
    Q = [tuple(q) for q in _plane_quadrics(np.asarray(points, np.float64), np.asarray(faces, np.int64))] \
        if quadric else None
    version = [0] * len(pts)
    fixed = [False] * len(pts) if keep is None else [bool(x) for x in np.asarray(keep, dtype=bool)]
    alive = np.ones(len(tris), bool)
    vf: list[set] = [set() for _ in range(len(pts))]
    vv: list[set] = [set() for _ in range(len(pts))]
    for i, (a, b, c) in enumerate(tris):
        vf[a].add(i), vf[b].add(i), vf[c].add(i)
        vv[a].update((b, c)), vv[b].update((a, c)), vv[c].update((a, b))

    def normal(p0, p1, p2):
        ux, uy, uz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
        wx, wy, wz = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
        n = (uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx)
        s = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) or 1e-300
        return n[0] / s, n[1] / s, n[2] / s

    def entry(a, b):
        pa, pb = pts[a], pts[b]
        if fixed[a] or fixed[b]:
            if fixed[a] and fixed[b]:
                return None
            at = pa if fixed[a] else pb
            length2 = (pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2 + (pa[2] - pb[2]) ** 2
            if not quadric:
                return (math.sqrt(length2), a, b, version[a], version[b], at)
            q = [x + y for x, y in zip(Q[a], Q[b])]
            return (length2 + error_weight * max(_q_eval(q, at), 0.0), a, b, version[a], version[b], at)
        m = ((pa[0] + pb[0]) / 2, (pa[1] + pb[1]) / 2, (pa[2] + pb[2]) / 2)
        length2 = (pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2 + (pa[2] - pb[2]) ** 2
        if not quadric:
            return (math.sqrt(length2), a, b, version[a], version[b], m)
        q = [x + y for x, y in zip(Q[a], Q[b])]
        err, at = min((_q_eval(q, c), c) for c in (pa, pb, m))
        return (length2 + error_weight * max(err, 0.0), a, b, version[a], version[b], at)

    heap = [e for a in range(len(pts)) for b in vv[a] if a < b and (e := entry(a, b)) is not None]
    heapq.heapify(heap)
    n_alive = len(tris)
    while heap and n_alive > n_faces:
        _cost, a, b, va, vb, m = heapq.heappop(heap)
        if b not in vv[a] or version[a] != va or version[b] != vb:
            continue  # gone, or stale (an end moved)
        shared = vf[a] & vf[b]
        if len(shared) != 2:
            continue
        opposite = {u for f in shared for u in tris[f]} - {a, b}
        if vv[a] & vv[b] != opposite or len(vv[a] | vv[b]) <= 4:
            continue
        ok = True
        for f in (vf[a] | vf[b]) - shared:
            t = tris[f]
            old = normal(*(pts[v] for v in t))
            new = normal(*(m if v in (a, b) else pts[v] for v in t))
            if old[0] * new[0] + old[1] * new[1] + old[2] * new[2] < 0.5:
                ok = False
                break
        if not ok:
            continue
        if fixed[b]:  # the kept end stays: it takes the other's place in the mesh
            a, b = b, a
        pts[a] = m
        version[a] += 1
        if quadric:
            Q[a] = tuple(x + y for x, y in zip(Q[a], Q[b]))
        for f in shared:
            alive[f] = False
            for v in tris[f]:
                vf[v].discard(f)
        for f in vf[b]:
            tris[f] = [a if v == b else v for v in tris[f]]
            vf[a].add(f)
        vf[b] = set()
        for u in vv[b]:
            vv[u].discard(b)
            if u != a:
                vv[u].add(a)
                vv[a].add(u)
        vv[a].discard(b)
        vv[b] = set()
        version[b] += 1
        n_alive -= 2
        for u in vv[a]:
            e = entry(min(a, u), max(a, u))
            if e is not None:
                heapq.heappush(heap, e)
    kept = np.asarray([tris[i] for i in np.flatnonzero(alive)], dtype=np.int64)
    used, inv = np.unique(kept, return_inverse=True)
    return np.asarray(pts, dtype=np.float64)[used], inv.reshape(-1, 3)
