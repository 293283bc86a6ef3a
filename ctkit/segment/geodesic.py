"""Shortest paths over a mask's voxels without an edge list: the competition of :func:`grow_from_seeds`.

:func:`geodesic_labels` is Dijkstra's multi-source shortest path on the
26-neighbour graph of a mask's voxels, with the edge between neighbours ``a``
and ``b`` weighing its length (mm) times the mean of their costs. It keeps no
edge list (scipy's :func:`~scipy.sparse.csgraph.dijkstra` needs one in
float64, ~300 bytes per voxel of a 26-neighbour graph): the
neighbours of the voxels being settled are found when needed, by binary search
in the sorted flat indices of the mask, so its memory is a few numbers per
mask voxel (distance, label, cost).

The queue is a bucket queue (Dial 1969): every step settles all pending voxels
whose distance lies within one bucket width of the smallest, which is the
smallest edge weight (shortest step x smallest cost), so no voxel of a bucket
can improve another of the same bucket and the result is that of Dijkstra;
a voxel reached by equal paths from two labels takes the larger label. A
voxel improved after it was settled (a rounding-level case) simply enters the
queue again, so the distances are exact in any case. The numpy work is
vectorised over each bucket: one bucket per smallest step of path (about 50
per 100 mm at 2 mm voxels).
"""

from __future__ import annotations

import numpy as np

from .bonegraph import edge_lengths

__all__ = ["geodesic_labels"]

_CHUNK = 2048
_NO_LABEL = np.iinfo(np.int32).min  # voxels relaxed at once: temporaries of about 30 bytes x 26 neighbours each


def geodesic_labels(nodes: np.ndarray, shape, spacing_zyx, sources: np.ndarray, source_labels: np.ndarray, *,
                    node_cost: np.ndarray | None = None, limit: float | None = None,
                    source_dist: np.ndarray | None = None):
    """Multi-source geodesic distance and nearest-source label over a mask's voxels.

    Parameters
    ----------
    nodes : ndarray of int
        Flat indices (into an array of ``shape``) of the mask's voxels,
        sorted ascending (``np.flatnonzero(mask)``).
    shape : (int, int, int)
        Shape (nz, ny, nx) of the mask.
    spacing_zyx : (float, float, float)
        Voxel size (mm).
    sources : ndarray of int
        Positions in ``nodes`` of the source voxels (distance 0).
    source_labels : ndarray of int
        Label of every source.
    node_cost : ndarray of float, shape (len(nodes),), optional
        Cost per mm at every voxel (>= some positive minimum); an edge weighs
        its length (mm) times the mean of its ends' costs. Default 1.
    limit : float, optional
        Stop once every voxel closer than this (in cost-weighted mm) is
        settled; farther voxels keep distance ``inf`` and label 0.
    source_dist : ndarray of float, shape (len(sources),), optional
        Distance (cost-weighted mm, >= 0) every source starts with: a head
        start of the others (e.g. a reach that differs from source to
        source). Default 0.

    Returns
    -------
    dist : ndarray of float64, shape (len(nodes),)
        Cost of the cheapest path from any source (``inf``: not reached).
    label : ndarray of int32, shape (len(nodes),)
        Label of the source that path starts from (0: not reached).

    Examples
    --------
    A row of five voxels, 2 mm apart, sources at both ends; the middle voxel
    costs 3 per mm:

    >>> import numpy as np
    >>> nodes = np.arange(5)
    >>> d, lab = geodesic_labels(nodes, (1, 1, 5), (1.0, 1.0, 2.0), np.array([0, 4]), np.array([1, 2]),
    ...                          node_cost=np.array([1.0, 1.0, 3.0, 1.0, 1.0]))
    >>> d.tolist()
    [0.0, 2.0, 6.0, 2.0, 0.0]
    >>> lab.tolist()[:2], lab.tolist()[3:]
    ([1, 1], [2, 2])
    """
    shape = np.asarray(shape, np.int64)
    # flat indices on the grid padded by one column (x) and one row (y): a step off the grid's side lands on
    # padding, never on a voxel of the next row, so no bounds test is needed (steps past z miss every key)
    sy = int(shape[2]) + 1
    sz = (int(shape[1]) + 1) * sy
    itype = np.int32 if int(shape[0] + 2) * sz < 2 ** 31 else np.int64
    zi, yi, xi = np.unravel_index(np.asarray(nodes), tuple(int(v) for v in shape))
    nodes = ((zi.astype(itype) * itype(sz)) + yi.astype(itype) * itype(sy)) + xi.astype(itype)
    del zi, yi, xi
    n = int(nodes.size)
    row_steps = np.array([dz * sz + dy * sy - 1 for dz in (-1, 0, 1) for dy in (-1, 0, 1)], itype)
    lengths = edge_lengths(spacing_zyx)
    if node_cost is None:
        cost = np.ones(n, np.float32)
    else:
        cost = np.asarray(node_cost, np.float32)
    half_len = np.insert(0.5 * lengths, 13, 0.0)  # per step of the 3 x 3 x 3 block, (dz, dy, dx) order
    dist = np.full(n, np.inf)
    label = np.zeros(n, np.int32)
    sources = np.asarray(sources, np.int64)
    if source_dist is None:
        dist[sources] = 0.0
    else:
        np.minimum.at(dist, sources, np.asarray(source_dist, float))
    label[sources] = np.asarray(source_labels, np.int32)
    if n == 0 or sources.size == 0:
        return dist, label
    width = float(lengths.min()) * float(cost.min()) * (1.0 - 1e-9)
    queued = np.zeros(n, bool)
    stamp = np.zeros(n, np.int32)
    pending = np.unique(sources)
    queued[pending] = True
    while pending.size:
        dp = dist[pending]
        lo = float(dp.min())
        if limit is not None and lo > limit:
            break
        now = dp < lo + width
        bucket = pending[now]
        pending = pending[~now]
        queued[bucket] = False
        new = []
        bucket.sort()  # sorted keys: numpy's binary search reuses the previous key's bounds
        for c0 in range(0, bucket.size, _CHUNK):
            f = bucket[c0:c0 + _CHUNK]
            m = f.size
            # one binary search per neighbouring row (dz, dy): its three voxels x-1, x, x+1 follow in order
            key = row_steps[:, None] + nodes[f][None, :]
            p = np.searchsorted(nodes, key)
            pos = np.empty((27, m), p.dtype)
            hit = np.empty((27, m), bool)
            for dx in range(3):
                np.minimum(p, n - 1, out=pos[dx::3])
                np.equal(nodes[pos[dx::3]], key + dx, out=hit[dx::3])
                p += hit[dx::3]
            hit[13] = False  # the voxel itself
            idx = np.flatnonzero(hit)
            cols = idx // m
            rows = idx - cols * m
            t = pos.ravel()[idx]
            del pos, hit, idx
            v = dist[f][rows] + half_len[cols] * (cost[f][rows] + cost[t])
            better = v <= dist[t]
            if not better.any():
                continue
            t, v, src = t[better], v[better], label[f][rows[better]]
            old = dist[t]
            np.minimum.at(dist, t, v)
            win = v == dist[t]
            label[t[win & (v < old)]] = _NO_LABEL  # a new distance: its label is that of its best paths
            np.maximum.at(label, t[win], src[win])  # equal paths: the larger label, whatever the order
            t = t[~queued[t]]
            stamp[t] = np.arange(t.size, dtype=np.int32)
            t = t[stamp[t] == np.arange(t.size, dtype=np.int32)]  # each voxel once
            queued[t] = True
            new.append(t)
        if new:
            pending = np.concatenate([pending] + new)
    if limit is not None:  # tentative distances beyond the limit are not final
        beyond = dist > limit
        dist[beyond] = np.inf
        label[beyond] = 0
    return dist, label
