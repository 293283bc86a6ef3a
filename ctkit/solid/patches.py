"""Bicubic Bezier patches over a quad control mesh, fitted to a dense triangle surface.

The patches are Loop and Schaefer's approximation of the Catmull-Clark limit
surface by bicubic patches (ACM TOG 27(1), 2008, the geometry patches of
"ACC"): one bicubic Bezier patch per quad, 16 control points each, all of them
linear in the control-mesh vertices. Where the four corners of a quad and
their neighbours are regular (valence 4) the patch is exactly the uniform
bicubic B-spline of the limit surface (C2 to its regular neighbours); near an
extraordinary vertex the patches meet with C0 and nearly G1 continuity. Two
neighbouring patches compute their shared boundary curve from the same data,
so it is one curve: the patches sew watertight.

Fitting moves the control-mesh vertices so that the patches approximate the
dense surface, by a few linear least-squares solves (all patches at once):
points sampled on the patches are pulled to their closest points on the
surface and the surface's vertices to their closest points on the patches,
both measured along the surface normal (point-to-plane, which converges in
two to three rounds where point-to-point needs tens), with a small
point-to-point term and a membrane term on the control mesh that keep the
layout regular.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np
import pyvista as pv
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from .closest import TriangleLocator

__all__ = ["acc_operator", "tangent_plane_operator", "bezier_basis", "grid_triangles", "PatchFit", "fit_patches"]

# local (i, j) positions of a patch's 4x4 control points; index = j * 4 + i, u along i (corner 0 -> 1),
# v along j (corner 0 -> 3)
_CORNER = [(0, 0), (3, 0), (3, 3), (0, 3)]
_INTERIOR = [(1, 1), (2, 1), (2, 2), (1, 2)]
# edge k runs from corner k to corner k+1: its two inner control points (near corner k, near corner k+1)
_EDGE = {0: [(1, 0), (2, 0)], 1: [(3, 1), (3, 2)], 2: [(2, 3), (1, 3)], 3: [(0, 2), (0, 1)]}


def _gi(i: int, j: int) -> int:
    return j * 4 + i


def acc_operator(quads: np.ndarray, n_points: int) -> sp.csr_matrix:
    """Sparse map from control-mesh vertices (n_points) to Bezier control points (n_quads * 16).

    Row ``q * 16 + j * 4 + i`` gives control point (i, j) of quad ``q``.
    The quad mesh must be closed and manifold.
    """
    quads = np.asarray(quads, dtype=np.int64)
    nq = len(quads)
    val = np.bincount(quads.ravel(), minlength=n_points).astype(np.float64)
    rows, cols, vals = [], [], []
    f = np.arange(nq)
    for k in range(4):  # interior points: (n v + 2 (e_prev + e_next) + d) / (n + 5)
        nk = val[quads[:, k]]
        for idx, w in ((k, nk), ((k + 1) % 4, 2.0), ((k + 3) % 4, 2.0), ((k + 2) % 4, 1.0)):
            rows.append(f * 4 + k)
            cols.append(quads[:, idx])
            vals.append(np.broadcast_to(w, nk.shape) / (nk + 5.0))
    interior = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(nq * 4, n_points))
    a, b = quads.ravel(), np.roll(quads, -1, axis=1).ravel()
    key, opp = a * n_points + b, b * n_points + a
    order = np.argsort(key)
    twin = order[np.searchsorted(key[order], opp)]
    r, c, w = [], [], []
    for k in range(4):
        r.append(f * 16 + _gi(*_INTERIOR[k]))
        c.append(f * 4 + k)
        w.append(np.ones(nq))
        tw = twin[f * 4 + k]  # the neighbour's half-edge runs from corner k+1 to corner k of this quad
        tf, tk = tw // 4, tw % 4
        for pos, mine, theirs in ((_EDGE[k][0], k, (tk + 1) % 4), (_EDGE[k][1], (k + 1) % 4, tk)):
            r += [f * 16 + _gi(*pos)] * 2
            c += [f * 4 + mine, tf * 4 + theirs]
            w += [np.full(nq, 0.5)] * 2
    edges_interior = sp.csr_matrix((np.concatenate(w), (np.concatenate(r), np.concatenate(c))),
                                   shape=(nq * 16, nq * 4))
    # corners: the limit point, the mean of the interior points around the vertex
    around = sp.csr_matrix((1.0 / val[quads.ravel()], (quads.ravel(), np.arange(nq * 4))), shape=(n_points, nq * 4))
    corner_rows = np.concatenate([f * 16 + _gi(*_CORNER[k]) for k in range(4)])
    corner_cols = np.concatenate([quads[:, k] for k in range(4)])
    pick = sp.csr_matrix((np.ones(nq * 4), (corner_rows, corner_cols)), shape=(nq * 16, n_points))
    return ((edges_interior + pick @ around) @ interior).tocsr()


def tangent_plane_operator(quads: np.ndarray, n_points: int, M: sp.csr_matrix | None = None) -> sp.csr_matrix:
    """Rows measuring, at each extraordinary vertex, how far the patches' tangents leave one plane.

    Around a vertex of valence n the n edge control points ``e_k`` next to the
    corner ``c`` span the patches' tangents there. They share one tangent plane
    (G1 at the vertex) when ``e_k - c`` is a combination of ``cos(2 pi k / n)``
    and ``sin(2 pi k / n)``; the rows are the rest, ``(I - F F^+)(e - c)``,
    linear in the control-mesh vertices. Zero where the layout is regular.
    """
    quads = np.asarray(quads, dtype=np.int64)
    M = acc_operator(quads, n_points) if M is None else M
    nq = len(quads)
    val = np.bincount(quads.ravel(), minlength=n_points)
    a, b = quads.ravel(), np.roll(quads, -1, axis=1).ravel()
    key, opp = a * n_points + b, b * n_points + a
    order = np.argsort(key)
    twin = order[np.searchsorted(key[order], opp)]
    first = np.full(n_points, -1)
    first[a[::-1]] = np.arange(len(a))[::-1]  # one outgoing half-edge per vertex
    rows, cols, vals = [], [], []
    n_rows = 0
    for v in np.flatnonzero(val != 4):
        n = int(val[v])
        ring, h = [], int(first[v])
        for _ in range(n):
            ring.append(h)
            q, k = divmod(h, 4)
            h = int(twin[q * 4 + (k + 3) % 4])  # the previous half-edge's twin leaves v too
        if h != ring[0]:
            continue  # not a closed fan (cannot happen on a checked layout)
        th = 2 * np.pi * np.arange(n) / n
        F = np.stack([np.cos(th), np.sin(th)], axis=1)
        P = np.eye(n) - (2.0 / n) * F @ F.T
        edge_rows = [(hh // 4) * 16 + _gi(*_EDGE[hh % 4][0]) for hh in ring]
        corner_row = (ring[0] // 4) * 16 + _gi(*_CORNER[ring[0] % 4])
        for i in range(n):
            rows += [n_rows + i] * (n + 1)
            cols += edge_rows + [corner_row]
            vals += list(P[i]) + [-P[i].sum()]
        n_rows += n
    S = sp.csr_matrix((vals, (rows, cols)), shape=(n_rows, nq * 16))
    return (S @ M).tocsr()


def _bernstein(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    return np.stack([comb(3, i) * t**i * (1.0 - t) ** (3 - i) for i in range(4)], axis=-1)


def bezier_basis(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bicubic Bernstein weights (n, 16) of points (u, v) in [0, 1]^2, control point index j * 4 + i."""
    bu, bv = _bernstein(u), _bernstein(v)
    return np.einsum("ni,nj->nji", bu, bv).reshape(len(bu), 16)


def _grid(k: int, *, offset: bool) -> tuple[np.ndarray, np.ndarray]:
    t = (np.arange(k) + 0.5) / k if offset else np.linspace(0.0, 1.0, k)
    v, u = np.meshgrid(t, t, indexing="ij")  # sample index = j * k + i
    return u.ravel(), v.ravel()


def grid_triangles(k: int) -> np.ndarray:
    g = np.arange(k * k).reshape(k, k)  # g[j, i]
    q = np.stack([g[:-1, :-1], g[:-1, 1:], g[1:, 1:], g[1:, :-1]], axis=-1).reshape(-1, 4)
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


@dataclass
class PatchFit:
    """Result of :func:`fit_patches`: control points (n_quads, 4, 4, 3) [v][u] and the fit's record."""

    control: np.ndarray
    vertices: np.ndarray
    rounds: list[dict]
    #: per patch, the largest distance (mm) of its samples to the surface and of the surface points
    #: closest to it to the patch, after the last round
    patch_max_mm: np.ndarray | None = None
    #: where the largest deviation is (mm)
    worst_point: np.ndarray | None = None
    #: per vertex of the dense surface, its distance (mm) to the patches after the last round
    surface_deviation_mm: np.ndarray | None = None
    #: per patch sample (n_quads * samples**2, 3 and n), its position and distance to the surface (mm)
    sample_points: np.ndarray | None = None
    sample_deviation_mm: np.ndarray | None = None

    @property
    def deviation_max_mm(self) -> float:
        last = self.rounds[-1]
        return max(last["to_surface_max_mm"], last["from_surface_max_mm"])


def _metric(normals: np.ndarray, point_weight: float) -> np.ndarray:
    return normals[:, :, None] * normals[:, None, :] + point_weight * np.eye(3)


def _sample_blocks(E: np.ndarray, normals: np.ndarray, targets: np.ndarray, n_patches: int,
                   point_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Blocks for the same ``E`` (s, 16) samples on every patch: normals/targets (n_patches * s, 3)."""
    s = len(E)
    W = _metric(normals, point_weight).reshape(n_patches, s, 9)
    EE = (E[:, :, None] * E[:, None, :]).reshape(s, 256)
    H = np.matmul(EE.T[None], W).reshape(n_patches, 16, 16, 3, 3).transpose(0, 1, 3, 2, 4).reshape(n_patches, 48, 48)
    nt = np.einsum("mcd,md->mc", _metric(normals, point_weight), targets).reshape(n_patches, s, 3)
    g = np.matmul(E.T[None], nt).reshape(n_patches, 48)
    return H, g


def _point_blocks(E: np.ndarray, normals: np.ndarray, targets: np.ndarray, owner: np.ndarray, n_patches: int,
                  point_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Blocks for points with their own basis rows ``E`` (m, 16) on patches ``owner`` (m,).

    The points are grouped by patch into zero-padded (patches, slab) layouts so that the sums
    are batched matrix products, ``slab`` points of each patch at a time: a patch that is the
    closest to thousands of surface points (a coarse layout on a dense surface) must not pad
    every other patch to its width (that took 20 GB on the head CT's skull).
    """
    order = np.argsort(owner, kind="stable")
    q = owner[order]
    counts = np.bincount(q, minlength=n_patches)
    slot = np.arange(len(q)) - np.r_[0, np.cumsum(counts)[:-1]][q]
    Es = E[order]
    nn = _metric(normals[order], point_weight)
    Ws = nn.reshape(-1, 9)
    ts = np.einsum("mcd,md->mc", nn, targets[order])
    H = np.zeros((n_patches, 256, 9))
    g = np.zeros((n_patches, 16, 3))
    slab = 16
    for s0 in range(0, int(counts.max(initial=0)), slab):
        sel = (slot >= s0) & (slot < s0 + slab)
        act, qi = np.unique(q[sel], return_inverse=True)
        ss = slot[sel] - s0
        Ep = np.zeros((len(act), slab, 16))
        Ep[qi, ss] = Es[sel]
        Wp = np.zeros((len(act), slab, 9))
        Wp[qi, ss] = Ws[sel]
        tp = np.zeros((len(act), slab, 3))
        tp[qi, ss] = ts[sel]
        EE = (Ep[:, :, :, None] * Ep[:, :, None, :]).reshape(len(act), slab, 256)
        H[act] += np.matmul(EE.transpose(0, 2, 1), Wp)
        g[act] += np.matmul(Ep.transpose(0, 2, 1), tp)
    H = H.reshape(n_patches, 16, 16, 3, 3).transpose(0, 1, 3, 2, 4).reshape(n_patches, 48, 48)
    g = g.reshape(n_patches, 48)
    return H, g


def fit_patches(
    surface: pv.PolyData,
    vertices: np.ndarray,
    quads: np.ndarray,
    *,
    n_rounds: int = 3,
    samples: int = 5,
    membrane: float = 1e-3,
    fairness: float = 100.0,
    point_weight: float = 0.05,
    vertex_membrane: np.ndarray | None = None,
    progress=None,
) -> PatchFit:
    """Fit the patches of a quad control mesh to a closed triangle surface.

    Parameters
    ----------
    surface : pyvista.PolyData
        The dense surface (mm), triangles, outward normals.
    vertices, quads : numpy.ndarray
        The control mesh, first guess (e.g. a quad layout lying on the surface).
    n_rounds : int
        Least-squares rounds (closest points recomputed in each).
    samples : int
        Samples per patch side pulled to the surface.
    membrane : float
        Weight of the control mesh's umbrella Laplacian (regularity of the layout).
    fairness : float
        Weight of the tangent-plane residual at extraordinary vertices
        (:func:`tangent_plane_operator`), which keeps the patches around them from kinking.
    point_weight : float
        Weight of the point-to-point term beside the point-to-plane one.
    vertex_membrane : numpy.ndarray, optional
        Per control-mesh vertex, a factor (>= 1) on its membrane weight: larger
        where the layout must not slide along the surface (where an earlier fit
        folded, see :func:`folded_patches`).
    progress : callable, optional
        ``progress(fraction, message)``; returning ``False`` stops (raises ``StopIteration``).

    Returns
    -------
    PatchFit
    """
    quads = np.asarray(quads, dtype=np.int64)
    nv, nq = len(vertices), len(quads)
    M = acc_operator(quads, nv)
    M3 = sp.kron(M, sp.eye(3, format="csr"), format="csr")  # rows (q*16+k)*3+c, columns v*3+c
    su, sv = _grid(samples, offset=True)
    E_s = bezier_basis(su, sv)
    ns = len(su)
    edges = np.unique(np.sort(np.stack([quads.ravel(), np.roll(quads, -1, axis=1).ravel()], 1), axis=1), axis=0)
    adj = sp.csr_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                        shape=(nv, nv))
    L = sp.eye(nv, format="csr") - sp.diags(1.0 / np.asarray(adj.sum(axis=1)).ravel()) @ adj
    G = tangent_plane_operator(quads, nv, M)
    Wm = sp.eye(nv, format="csr") if vertex_membrane is None else sp.diags(np.asarray(vertex_membrane, np.float64))
    LtL3 = sp.kron((L.T @ Wm @ L) * (ns * membrane) + (G.T @ G) * fairness, sp.eye(3), format="csr")
    normals = surface.compute_normals(cell_normals=True, point_normals=True, split_vertices=False,
                                      auto_orient_normals=False, consistent_normals=False)
    cell_n = np.asarray(normals.cell_data["Normals"], dtype=np.float64)
    dense = np.asarray(surface.points, dtype=np.float64)
    dense_n = np.asarray(normals.point_data["Normals"], dtype=np.float64)
    w_back = nq * ns / max(len(dense), 1)  # both directions weigh alike
    k_t = 8
    gu, gv = _grid(k_t, offset=False)
    grid_uv = np.stack([gu, gv], axis=1)
    tri_all = (grid_triangles(k_t)[None] + (np.arange(nq) * k_t * k_t)[:, None, None]).reshape(-1, 3)
    E_t = bezier_basis(gu, gv)

    dense_locator = TriangleLocator(dense, np.asarray(surface.regular_faces, dtype=np.int64))

    def measure(C):
        ctrl = (M @ C).reshape(nq, 16, 3)
        S = np.einsum("sk,qkc->qsc", E_s, ctrl).reshape(-1, 3)
        cid, P = dense_locator.locate(S)
        tess_pts = np.einsum("sk,qkc->qsc", E_t, ctrl).reshape(-1, 3)
        tid, Q = TriangleLocator(tess_pts, tri_all).locate(dense)
        corners = tri_all[tid]
        p = tess_pts
        a0, a1, a2 = p[corners[:, 0]], p[corners[:, 1]], p[corners[:, 2]]
        e0, e1, e2 = a1 - a0, a2 - a0, Q - a0
        d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
        d20, d21 = (e2 * e0).sum(1), (e2 * e1).sum(1)
        den = np.where(d00 * d11 - d01 * d01 == 0, 1.0, d00 * d11 - d01 * d01)
        l1, l2 = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
        local = corners % (k_t * k_t)
        quv = (1 - l1 - l2)[:, None] * grid_uv[local[:, 0]] + l1[:, None] * grid_uv[local[:, 1]] \
            + l2[:, None] * grid_uv[local[:, 2]]
        return S, P, cid, corners[:, 0] // (k_t * k_t), np.clip(quv, 0.0, 1.0), Q

    C = np.asarray(vertices, dtype=np.float64).copy()
    rounds: list[dict] = []
    S, P, cid, pq, quv, Q = measure(C)
    for r in range(n_rounds):
        if progress is not None and progress(r / n_rounds, f"least-squares round {r + 1} of {n_rounds}") is False:
            raise StopIteration
        Hf, gf = _sample_blocks(E_s, cell_n[cid], P, nq, point_weight)
        Hb, gb = _point_blocks(bezier_basis(quv[:, 0], quv[:, 1]), dense_n, dense, pq, nq, point_weight)
        H = sp.bsr_matrix((Hf + w_back * Hb, np.arange(nq), np.arange(nq + 1)), shape=(nq * 48, nq * 48)).tocsr()
        N = (M3.T @ (H @ M3) + LtL3).tocsr()
        rhs = M3.T @ (gf + w_back * gb).ravel()
        x, _ = spl.cg(N, rhs, x0=C.ravel(), rtol=1e-6, maxiter=5000, M=sp.diags(1.0 / N.diagonal()))
        C = x.reshape(nv, 3)
        S, P, cid, pq, quv, Q = measure(C)
        dto = np.linalg.norm(S - P, axis=1)
        dback = np.linalg.norm(Q - dense, axis=1)
        rounds.append({
            "round": r + 1,
            "to_surface_mean_mm": float(dto.mean()), "to_surface_max_mm": float(dto.max()),
            "from_surface_mean_mm": float(dback.mean()), "from_surface_max_mm": float(dback.max()),
        })
    per = dto.reshape(nq, ns).max(axis=1)
    np.maximum.at(per, pq, dback)
    worst = S[int(dto.argmax())] if dto.max() >= dback.max() else dense[int(dback.argmax())]
    return PatchFit(control=(M @ C).reshape(nq, 4, 4, 3), vertices=C, rounds=rounds, patch_max_mm=per,
                    worst_point=np.asarray(worst, dtype=np.float64), surface_deviation_mm=dback,
                    sample_points=S, sample_deviation_mm=dto)
