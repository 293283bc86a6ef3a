"""The plane between two neighbouring vertebrae, fitted to their disc and continued through the facets.

At 2-3 mm voxels the facet joints between two lumbar vertebrae hardly show:
the joint space (about 1-2 mm of cartilage) is smaller than a voxel, and the
two articular processes' cortices blur into one bright contact, brighter than
the rest of the arch. A shortest-path competition then lets the vertebra
below take the inferior articular processes of the one above through that
contact (a shorter path than down the upper vertebra's own lamina). The
intervertebral disc, by contrast, is a thick dark layer between two endplates
and the competition cuts it well.

Anatomically the facet joints of a motion segment lie behind its disc, at
about the disc's level (the superior articular processes of the lower
vertebra and the inferior ones of the upper vertebra overlap there by less
than a centimetre). So the plane fitted to the cut the competition found in
the disc, continued backwards and sideways beyond the disc, separates the two
vertebrae's posterior elements to within that overlap. The overlap is not
centred on the disc's plane: the superior articular processes of the lower
vertebra rise to about the disc's level, while the inferior articular
processes (and the laminae) of the upper one reach down behind them past
the disc, to about the lower vertebra's pedicles. The middle of the overlap
(where the cut belongs) therefore lies some millimetres below the disc's
plane; :func:`plane_barrier` takes that drop as ``offset_mm`` (on the
development CT of :func:`ctkit.data.lumbar_ct`, 3 mm voxels, a drop of
1.5, 3 and 4.5 mm moves L5's mean surface distance from 1.56 to 1.43, 1.30
and 1.28 mm, L4's from 0.86 to 0.75, 0.72 and 0.73 mm; at 3 mm, the default
of :func:`ctkit.segment.grow_from_seeds`, L3, L2, L1 and T12 move by 0.03 mm
at most; measured before :func:`smooth_normals` leaned each plane's normal towards its
neighbours', which moved L5 to 1.20 mm and L4 to 0.76 mm at 3 mm). :func:`disc_planes`
fits the planes; :func:`plane_barrier` makes the bone on each plane outside
its disc as costly to cross as the disc itself, and a second competition then
runs with those costs.

A plane across the spine cannot follow the facet joints themselves: each is an
oblique, near-sagittal surface, the upper vertebra's inferior articular process
lying posterior-medial to the lower one's superior process over their overlap,
so any plane gives one vertebra a piece of the other's process (on the
development CT, L5 lost about 90 voxels of its inferior processes to S1 and
took about 100 of L4's). :func:`facet_overlap` then assigns the overlap by how
the bone runs: a process is continuous along the spine's axis with its own
vertebra and meets the other only sideways, across the joint, so the bone of
the overlap reached by descending from the upper vertebra's arch (steps within
40 degrees of the axis) but not by ascending from the lower one's, or the
reverse, is that vertebra's (L5 from 1.20 to 0.91 mm, L4 from 0.76 to 0.60 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The body of a vertebra reaches past its disc's cut (the 90th percentile of the cut's radius: the ring
#: apophysis, a tilt of a few degrees) by this many voxels: within the radius plus this margin, bone beyond an
#: :func:`end_planes` plane is the end bone's body, never its unseeded neighbour's. On the development CT of
#: :func:`ctkit.data.lumbar_ct` 0, 1, 2 and 3 voxels give T12 (the chain's end at the scan's top) Dice 0.909 for
#: the preset seeds alike and, with seeds moved 3-6 mm, a worst case of 0.765, 0.814, 0.891 and 0.889.
BODY_MARGIN_VOXELS = 2.0

__all__ = ["DiscPlane", "disc_planes", "plane_barrier", "end_planes", "beyond_plane", "chain_order", "clear_of_body",
           "smooth_normals", "facet_overlap"]


@dataclass(frozen=True)
class DiscPlane:
    """The plane between labels ``lower`` and ``upper`` (work-grid mm, z, y, x).

    Attributes
    ----------
    lower, upper : int
        The two labels (``normal`` points from ``lower``'s seed to ``upper``'s).
    point : ndarray (3,)
        A point of the plane: the centroid of the disc's cut (mm).
    normal : ndarray (3,)
        Unit normal.
    radius_mm : float
        Radius of the disc's cut around ``point`` (90th percentile).
    n_voxels : int
        Points (bins across the disc) it was fitted to.
    """

    lower: int
    upper: int
    point: np.ndarray
    normal: np.ndarray
    radius_mm: float
    n_voxels: int


def _basis(u: np.ndarray) -> np.ndarray:
    """Two unit vectors completing ``u`` to an orthonormal basis (rows)."""
    helper = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(u, e1)])


def chain_order(centres_mm: dict) -> list[int]:
    """Labels (> 0) of ``centres_mm`` ordered along the principal axis of their centres (a spine's chain).

    The sense of the axis is that of its singular vector (either end may come first).

    Examples
    --------
    >>> import numpy as np
    >>> order = chain_order({1: np.array([0.0, 0, 0]), 2: np.array([30.0, 1, 0]), 3: np.array([-30.0, 0, 1])})
    >>> order in ([3, 1, 2], [2, 1, 3])
    True
    """
    keys = sorted(k for k in centres_mm if k > 0)
    if len(keys) < 2:
        return keys
    c = np.array([centres_mm[k] for k in keys], float)
    axis = np.linalg.svd(c - c.mean(axis=0))[2][0]
    return [keys[i] for i in np.argsort((c - c.mean(axis=0)) @ axis)]


def disc_planes(nodes: np.ndarray, shape, spacing_zyx, node_label: np.ndarray, centres_mm: dict) -> list[DiscPlane]:
    """Planes through the discs between consecutive seeded bones of a chain (a spine).

    For every pair of labels consecutive along the chain (seed centres ordered
    along their principal axis), the bone of both within a cylinder around
    the segment joining their seeds (radius 0.6 x its length) is binned on
    the plane across the segment (bins of the largest voxel size): in a bin
    where the lower bone's top and the upper bone's bottom face each other
    across a gap (the disc, or a cut the competition made), the gap's middle is
    a point of the plane. A plane is fitted to these points (least squares,
    refitted without points farther than two voxels from the first fit).

    Parameters
    ----------
    nodes : ndarray of int
        Flat indices of the bone voxels (sorted) on a grid of ``shape``.
    shape : (int, int, int)
    spacing_zyx : (float, float, float)
        Voxel size (mm).
    node_label : ndarray of int
        A first competition's label of every node.
    centres_mm : dict of int to ndarray (3,)
        Seed centre (mm, z, y, x, from the grid's first voxel) of every label.

    Returns
    -------
    list of DiscPlane
        Pairs with at least 12 points and a normal within 50 degrees of the
        segment between their seeds.

    Examples
    --------
    Two blocks with a 3-voxel gap at z = 9-11, seeds in their middles:

    >>> import numpy as np
    >>> m = np.zeros((22, 14, 14), bool); m[2:9, 2:12, 2:12] = True; m[12:19, 2:12, 2:12] = True
    >>> nodes = np.flatnonzero(m); lab = np.where(np.unravel_index(nodes, m.shape)[0] < 10, 1, 2)
    >>> (p,) = disc_planes(nodes, m.shape, (1.0, 1.0, 1.0), lab, {1: np.array([5.0, 7, 7]), 2: np.array([15.0, 7, 7])})
    >>> (p.lower, p.upper), round(float(p.point[0]), 2), np.abs(np.round(p.normal, 3)).tolist()
    ((1, 2), 10.0, [1.0, 0.0, 0.0])
    """
    h = np.asarray(spacing_zyx, float)
    order = chain_order(centres_mm)
    if len(order) < 2:
        return []
    shape = tuple(int(v) for v in shape)
    hb = float(h.max())
    out = []
    for a, b in zip(order[:-1], order[1:]):
        ca, cb = np.asarray(centres_mm[a], float), np.asarray(centres_mm[b], float)
        length = float(np.linalg.norm(cb - ca))
        if length == 0:
            continue
        u = (cb - ca) / length
        e = _basis(u)
        radius = 0.6 * length
        nb = int(np.ceil(radius / hb))
        tops = np.full((2 * nb + 1) ** 2, -np.inf)
        bottoms = np.full((2 * nb + 1) ** 2, np.inf)
        for lab, agg, grid in ((a, np.maximum, tops), (b, np.minimum, bottoms)):
            sel = np.flatnonzero(node_label == lab)
            if sel.size == 0:
                break
            p = np.stack(np.unravel_index(nodes[sel], shape), axis=1) * h[None, :] - ca[None, :]
            t = p @ u
            q = p @ e.T
            ok = (t > -0.5 * length) & (t < 1.5 * length) & ((q ** 2).sum(axis=1) < radius ** 2)
            ij = np.clip(np.round(q[ok] / hb).astype(int) + nb, 0, 2 * nb)
            agg.at(grid, ij[:, 0] * (2 * nb + 1) + ij[:, 1], t[ok])
        gap = bottoms - tops
        good = np.isfinite(gap) & (gap > 0) & (gap < 0.6 * length)
        if np.count_nonzero(good) < 12:
            continue
        idx = np.flatnonzero(good)
        qi = np.stack([idx // (2 * nb + 1), idx % (2 * nb + 1)], axis=1).astype(float) - nb
        mid_t = 0.5 * (tops[idx] + bottoms[idx])
        pts = ca[None, :] + mid_t[:, None] * u[None, :] + (qi * hb) @ e
        centroid, normal = pts.mean(axis=0), None
        for _ in range(2):
            normal = np.linalg.svd(pts - centroid, full_matrices=False)[2][-1]
            res = np.abs((pts - centroid) @ normal)
            keep = res <= 2.0 * hb
            if np.count_nonzero(keep) < 12:
                break
            pts = pts[keep]
            centroid = pts.mean(axis=0)
        if normal @ u < 0:
            normal = -normal
        if pts.shape[0] < 12 or normal @ u < np.cos(np.radians(50.0)):
            continue
        r = np.linalg.norm((pts - centroid) - ((pts - centroid) @ normal)[:, None] * normal[None, :], axis=1)
        out.append(DiscPlane(int(a), int(b), centroid, normal, float(np.percentile(r, 90)), int(pts.shape[0])))
    return out


def plane_barrier(nodes: np.ndarray, shape, spacing_zyx, node_label: np.ndarray, node_cost: np.ndarray,
                  planes, *, barrier_cost: float, background_ends=frozenset(), reach: float = 2.0,
                  offset_mm: float = 0.0) -> int:
    """Raise ``node_cost`` on each plane beyond its disc to the disc's own cost; returns the voxels raised.

    The voxels raised are those of the plane's two labels (``node_label``, a
    first competition) within half a voxel step of the plane, farther than the
    disc's radius plus one voxel from its centre and closer than ``reach``
    times that radius plus 50 mm. Their cost becomes at least
    ``barrier_cost`` and at least the median cost of the labels' voxels on
    the plane within the disc (what crossing the disc costs). For a plane
    next to a chain's end in ``background_ends`` (a label with a background
    seed beyond it, e.g. the next bone of a spine), the background's voxels
    (label 0) on it are raised as well: that background continues the chain
    beyond its end and is cut from the end's neighbour by the same plane.
    With ``offset_mm`` the voxels raised beyond the disc are those on the
    plane moved by ``offset_mm`` (mm) towards ``lower`` (against the normal):
    the facet joints' overlap lies below the disc (see the module notes).
    """
    h = np.asarray(spacing_zyx, float)
    coords = (np.stack(np.unravel_index(nodes, tuple(shape)), axis=1) * h[None, :]).astype(np.float32)
    raised = 0
    for pl in planes:
        off = coords @ pl.normal.astype(np.float32) - np.float32(pl.point @ pl.normal)
        mine = (node_label == pl.lower) | (node_label == pl.upper)
        if pl.lower in background_ends or pl.upper in background_ends:
            mine |= node_label == 0  # the background beyond the chain's end: the plane holds it too
        half_step = 0.5 * float(np.abs(pl.normal) @ h)
        band = np.flatnonzero(mine & (np.abs(off) <= half_step))
        # beyond the disc the barrier lies offset_mm below the plane (towards the lower bone)
        outer = band if offset_mm == 0 else np.flatnonzero(mine & (np.abs(off + np.float32(offset_mm)) <= half_step))
        del mine
        if band.size == 0 and outer.size == 0:
            continue
        normal32 = pl.normal[None, :].astype(np.float32)
        point32 = pl.point[None, :].astype(np.float32)
        r = np.linalg.norm(coords[band] - point32 - off[band, None] * normal32, axis=1)
        r_out = r if offset_mm == 0 else np.linalg.norm(coords[outer] - point32 - off[outer, None] * normal32, axis=1)
        del off
        inside = band[r <= pl.radius_mm]
        disc_cost = float(np.median(node_cost[inside])) if inside.size else 1.0
        target = max(disc_cost, barrier_cost)
        out = outer[(r_out > pl.radius_mm + float(h.max())) & (r_out < reach * pl.radius_mm + 50.0)]
        node_cost[out] = np.maximum(node_cost[out], target)
        raised += int(out.size)
    return raised


def end_planes(planes, order, skip=frozenset()) -> list[DiscPlane]:
    """The next disc's plane beyond each end of a chain of disc planes: where an unseeded neighbour begins.

    A chain of seeded vertebrae cut by the scan's border (the first or last
    vertebra of the scan seeded, the next one only partly in the image) has no
    seed beyond its end, and its end vertebra takes the neighbour's bone in
    the image (a thoracic vertebra's inferior articular and spinous processes
    reach down behind the one below). The disc beyond the end lies one disc
    spacing further along the chain: the plane of the end's last disc moved
    along its normal by the distance between the last two disc planes (mm,
    measured on the planes, not the clicks, so a few mm of jitter in the seeds
    does not move it), keeping its normal and radius.

    Parameters
    ----------
    planes : list of DiscPlane
        :func:`disc_planes`, in chain order.
    order : list of int
        The chain's labels in order (:func:`chain_order`): a plane is
        extrapolated only beyond a label at an end of it whose own disc plane
        and its neighbour's were both found.
    skip : set of int
        End labels to leave alone (a background seed lies beyond them).

    Returns
    -------
    list of DiscPlane
        For the upper end, ``DiscPlane(lower=end, upper=0, ...)`` with the
        normal pointing away from the chain; for the lower end,
        ``DiscPlane(lower=0, upper=end, ...)`` with the normal pointing into
        the chain. Ends whose last two planes are not consecutive get none.

    Examples
    --------
    Discs at z = 10 and 40 mm between labels 1-2 and 2-3: the next one beyond
    label 3 lies at z = 70 mm, beyond label 1 at z = -20 mm.

    >>> import numpy as np
    >>> n = np.array([1.0, 0, 0])
    >>> a = DiscPlane(1, 2, np.array([10.0, 0, 0]), n, 20.0, 50); b = DiscPlane(2, 3, np.array([40.0, 0, 0]), n, 20.0, 50)
    >>> [(p.lower, p.upper, float(p.point[0])) for p in end_planes([a, b], [1, 2, 3])]
    [(0, 1, -20.0), (3, 0, 70.0)]
    """
    out = []
    if len(planes) < 2 or len(order) < 3:
        return out
    first, second = planes[0], planes[1]
    if first.lower == order[0] and first.upper == second.lower and first.lower not in skip:
        n = first.normal + second.normal
        n /= np.linalg.norm(n)
        step = float((second.point - first.point) @ n)
        if step > 0:
            out.append(DiscPlane(0, first.lower, first.point - step * n, n, first.radius_mm, 0))
    last, prev = planes[-1], planes[-2]
    if last.upper == order[-1] and prev.upper == last.lower and last.upper not in skip:
        n = last.normal + prev.normal
        n /= np.linalg.norm(n)
        step = float((last.point - prev.point) @ n)
        if step > 0:
            out.append(DiscPlane(last.upper, 0, last.point + step * n, n, last.radius_mm, 0))
    return out


def beyond_plane(nodes: np.ndarray, shape, spacing_zyx, node_label: np.ndarray, plane: DiscPlane, *,
                 offset_mm: float = 0.0, reach: float = 2.0) -> np.ndarray:
    """Positions in ``nodes`` of the bone beyond an :func:`end_planes` plane: the unseeded neighbour's part.

    Beyond means on the side of the plane's label 0, more than half a voxel
    step from the plane within its disc's radius plus one voxel; outside that
    radius (the posterior elements and the sides), more than half a step
    beyond the plane moved by ``offset_mm`` (mm) towards ``lower`` (the facet
    overlap, as in :func:`plane_barrier`), and closer than ``reach`` times the
    radius plus 50 mm to the plane's centre. Only voxels of the end label or
    of label 0 (``node_label``, a first competition) count.
    """
    h = np.asarray(spacing_zyx, float)
    coords = (np.stack(np.unravel_index(nodes, tuple(shape)), axis=1) * h[None, :]).astype(np.float32)
    sign = 1.0 if plane.upper == 0 else -1.0  # towards label 0 along the normal
    end = plane.lower if plane.upper == 0 else plane.upper
    off = (coords @ plane.normal.astype(np.float32) - np.float32(plane.point @ plane.normal)) * np.float32(sign)
    r = np.linalg.norm(coords - plane.point[None, :].astype(np.float32)
                       - (off * np.float32(sign))[:, None] * plane.normal[None, :].astype(np.float32), axis=1)
    half_step = 0.5 * float(np.abs(plane.normal) @ h)
    in_disc = r <= plane.radius_mm + BODY_MARGIN_VOXELS * float(h.max())
    # beyond the disc the cut lies offset_mm towards lower: on the chain's side at the upper end, beyond it at the lower
    drop = offset_mm if plane.upper == 0 else -offset_mm
    mine = (node_label == end) | (node_label == 0)
    return np.flatnonzero(mine & ~in_disc & (off > half_step - drop) & (r < reach * plane.radius_mm + 50.0))


def clear_of_body(nodes: np.ndarray, shape, spacing_zyx, node_label: np.ndarray, plane: DiscPlane) -> DiscPlane:
    """An :func:`end_planes` plane moved away from the chain until the end bone's body lies behind it.

    The next disc beyond a chain's end cannot cut the end vertebra's body:
    where the end label's bone (``node_label``, a first competition) within
    the disc's radius reaches beyond the plane (an extrapolation a few mm off,
    a taller vertebra), the plane moves along its normal to the farthest such
    voxel plus half a voxel step.

    Examples
    --------
    A body of label 1 up to z = 12 mm, the plane at z = 10 mm: it moves to z = 12.5 mm.

    >>> import numpy as np
    >>> m = np.zeros((16, 5, 5), bool); m[2:13] = True
    >>> nodes = np.flatnonzero(m); lab = np.ones(nodes.size, int)
    >>> p = clear_of_body(nodes, m.shape, (1.0, 1.0, 1.0), lab, DiscPlane(1, 0, np.array([10.0, 2, 2]), np.array([1.0, 0, 0]), 5.0, 0))
    >>> float(p.point[0])
    12.5
    """
    h = np.asarray(spacing_zyx, float)
    end = plane.lower if plane.upper == 0 else plane.upper
    sel = np.flatnonzero(node_label == end)
    if sel.size == 0:
        return plane
    coords = np.stack(np.unravel_index(nodes[sel], tuple(shape)), axis=1) * h[None, :]
    sign = 1.0 if plane.upper == 0 else -1.0  # towards label 0 along the normal
    rel = coords - plane.point[None, :]
    off = rel @ plane.normal
    r = np.linalg.norm(rel - off[:, None] * plane.normal[None, :], axis=1)
    off = off[r <= plane.radius_mm + BODY_MARGIN_VOXELS * float(h.max())] * sign
    half_step = 0.5 * float(np.abs(plane.normal) @ h)
    if off.size == 0 or off.max() <= -half_step:
        return plane
    shift = float(off.max()) + half_step
    return DiscPlane(plane.lower, plane.upper, plane.point + sign * shift * plane.normal, plane.normal,
                     plane.radius_mm, plane.n_voxels)


#: Weight of each neighbouring disc's normal in the normal of a disc plane's continuation through the facets
#: (:func:`smooth_normals`). On the development CT of :func:`ctkit.data.lumbar_ct` (a sweep of 0, 0.25, 0.5,
#: 0.75, 1 and 2, facet_offset_mm 3): L5's Dice / mean surface distance 0.870 / 1.30 mm with 0, 0.879 / 1.25,
#: 0.884 / 1.20, 0.883 / 1.22, 0.882 / 1.22 and 0.854 / 1.60 mm; L4's 0.72, 0.74, 0.76, 0.77, 0.78, 0.83 mm;
#: L3-T12 within 0.04 mm; with seeds moved 3-6 mm the worst Dice 0.825 with 0, 0.845 with 0.5.
NEIGHBOUR_NORMAL_WEIGHT = 0.5


def smooth_normals(planes, weight: float = NEIGHBOUR_NORMAL_WEIGHT) -> list[DiscPlane]:
    """Disc planes whose normals lean towards their neighbours' (the local axis of the spine).

    A disc's fitted mid-plane follows its endplates, and a wedge-shaped disc
    (the lumbosacral one is tilted by about 45 degrees against L4/L5's 17)
    continued 30-50 mm backwards to the facets climbs or drops by tens of mm
    there, into the arch of one of the two vertebrae. The facets follow the
    column's axis rather than one disc's wedge: for the continuation through
    them each plane's normal becomes its own plus ``weight`` times that of
    each neighbouring plane of the chain (sharing a label with it),
    normalised; points and radii are kept.

    Examples
    --------
    >>> import numpy as np
    >>> a = DiscPlane(1, 2, np.zeros(3), np.array([1.0, 0, 0]), 20.0, 50)
    >>> b = DiscPlane(2, 3, np.array([30.0, 0, 0]), np.array([0.6, 0.8, 0]), 20.0, 50)
    >>> [np.round(p.normal, 3).tolist() for p in smooth_normals([a, b], 1.0)]
    [[0.894, 0.447, 0.0], [0.894, 0.447, 0.0]]
    """
    out = []
    for i, p in enumerate(planes):
        n = np.array(p.normal, float)
        for j in (i - 1, i + 1):
            if 0 <= j < len(planes) and (planes[j].upper == p.lower or planes[j].lower == p.upper):
                n = n + weight * planes[j].normal
        n /= np.linalg.norm(n)
        out.append(DiscPlane(p.lower, p.upper, p.point, n, p.radius_mm, p.n_voxels))
    return out


#: Half-height of the facet overlap (:func:`facet_overlap`) around the lowered disc plane, as a fraction of the
#: distance between the two seeds along the plane's normal (9-10 mm between lumbar vertebrae 35-40 mm apart). On
#: the development CT of :func:`ctkit.data.lumbar_ct` (3 mm voxels; the only sweeps): fixed half-heights of 3,
#: 4.5, 6, 9, 12 and 15 mm (cone 45 degrees, a first version starting from the first competition's labels) gave
#: L5's mean surface distance 1.22, 1.21, 1.16, 0.92, 0.92 and 0.99 mm, L4's 0.77, 0.74, 0.68, 0.57, 0.58 and
#: 0.61 mm; fractions 0.2, 0.25, 0.3 and 0.35 (cone 45) gave L5 1.00, 0.90, 0.90 and 0.92 mm. With 0.25 (cone 40)
#: L3-T12 move by 0.11 mm at most, all for the better. With seeds moved 3-6 mm the worst Dice is 0.881 with 0.25
#: and 0.887 with 0.3 (cone 40).
OVERLAP_FRACTION = 0.25
#: Largest angle (degrees) between a step of :func:`facet_overlap`'s descent or ascent and the plane's normal.
#: Below 45 degrees, so that on a grid whose axis is the normal two processes side by side (touching through
#: edge-diagonal steps) stay apart. On the development CT (fraction 0.25) 40, 45 and 50 degrees give L5 0.91,
#: 0.90 and 0.93 mm, L4 0.60, 0.57 and 0.61 mm; the first version at 9 mm gave L5 0.92, 0.92 and 0.99 mm with
#: 35, 45 and 55 degrees.
OVERLAP_CONE_DEG = 40.0


def _neighbour_positions(nodes: np.ndarray, shape, at: np.ndarray, step) -> np.ndarray:
    """Positions in ``nodes`` of the voxels one ``step`` (dz, dy, dx) from ``nodes[at]``; -1 where no voxel is."""
    zyx = np.stack(np.unravel_index(nodes[at], shape), axis=1) + np.asarray(step)[None, :]
    ok = np.all((zyx >= 0) & (zyx < np.asarray(shape)[None, :]), axis=1)
    out = np.full(at.size, -1, np.int64)
    if ok.any():
        key = np.ravel_multi_index(tuple(zyx[ok].T), shape)
        p = np.minimum(np.searchsorted(nodes, key), nodes.size - 1)
        out[np.flatnonzero(ok)] = np.where(nodes[p] == key, p, -1)
    return out


def facet_overlap(nodes: np.ndarray, shape, spacing_zyx, node_label: np.ndarray, planes, centres_mm: dict, *,
                  offset_mm: float = 0.0, fraction: float = OVERLAP_FRACTION, cone_deg: float = OVERLAP_CONE_DEG):
    """The bone of each facet overlap reached along the spine's axis from one of its two vertebrae only.

    Between two vertebrae the inferior articular processes of the upper one
    hang down from its arch, posterior-medial to the superior articular
    processes rising from the lower one's pedicles; the two touch along the
    facet joints, oblique near-sagittal surfaces that a plane across the
    spine cannot follow (and that do not show at 2-3 mm voxels). A process
    is continuous along the axis with its own vertebra and meets the other
    one only sideways, across the joint. So in the slab of the overlap (the
    bone of the two labels within ``fraction`` times the distance between
    their seeds of the plane lowered by ``offset_mm``, outside the disc's
    radius plus one voxel, as :func:`plane_barrier`'s reach), each label's
    bone just beyond the slab on its own side descends (the upper) or
    ascends (the lower) through the slab's bone by steps within ``cone_deg``
    of the plane's normal. A voxel reached by one of the two only is that
    label's; a voxel reached by both (a process resting on the other's arch)
    or by neither is left as it is.

    Parameters
    ----------
    nodes : ndarray of int
        Flat indices of the bone voxels (sorted) on a grid of ``shape``.
    shape : (int, int, int)
    spacing_zyx : (float, float, float)
        Voxel size (mm).
    node_label : ndarray of int
        The competition's label of every node.
    planes : list of DiscPlane
        The planes through the facets (:func:`smooth_normals`); those with a
        label 0 are skipped.
    centres_mm : dict of int to ndarray (3,)
        Seed centre (mm, z, y, x) of every label.
    offset_mm : float
        The drop of the plane beyond the disc, as in :func:`plane_barrier`.

    Returns
    -------
    (ndarray of int, ndarray of int32)
        Positions in ``nodes`` of the voxels whose label changes, and the
        label each takes.

    Examples
    --------
    Two processes side by side along z, touching sideways where they overlap
    (z 6-12): one at x = 2 hanging down from label 2's bone above, one at
    x = 3 rising from label 1's below; a competition gave the whole overlap
    to label 1. The slab (plane z = 9, half-height 0.15 x 30 mm) is z 5-13,
    and the upper process's part in it goes back to label 2:

    >>> import numpy as np
    >>> m = np.zeros((20, 3, 6), bool); m[6:18, 1, 2] = True; m[2:13, 1, 3] = True
    >>> nodes = np.flatnonzero(m); z, _, x = np.unravel_index(nodes, m.shape)
    >>> lab = np.where(z >= 13, 2, 1)
    >>> pl = DiscPlane(1, 2, np.array([9.0, -30.0, 3.0]), np.array([1.0, 0, 0]), 5.0, 20)
    >>> c = {1: np.array([-6.0, -30, 3]), 2: np.array([24.0, -30, 3])}
    >>> pos, new = facet_overlap(nodes, m.shape, (1.0, 1.0, 1.0), lab, [pl], c, fraction=0.15)
    >>> sorted({(int(x[p]), int(k)) for p, k in zip(pos, new)}), sorted(int(z[p]) for p in pos)
    ([(2, 2)], [6, 7, 8, 9, 10, 11, 12])
    """
    h = np.asarray(spacing_zyx, float)
    shape = tuple(int(v) for v in shape)
    hb = float(h.max())
    steps = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)])
    unit = steps * h[None, :]
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    pos_out, lab_out = [np.zeros(0, np.int64)], [np.zeros(0, np.int32)]
    for pl in planes:
        if pl.lower <= 0 or pl.upper <= 0 or pl.lower not in centres_mm or pl.upper not in centres_mm:
            continue
        n = np.asarray(pl.normal, float)
        half = fraction * abs(float((np.asarray(centres_mm[pl.upper]) - np.asarray(centres_mm[pl.lower])) @ n))
        mine = np.flatnonzero((node_label == pl.lower) | (node_label == pl.upper))  # only the two labels' bone
        rel = np.stack(np.unravel_index(nodes[mine], shape), axis=1) * h[None, :] - pl.point[None, :]
        rel = rel.astype(np.float32)
        along = rel @ n.astype(np.float32)
        r = np.linalg.norm(rel - along[:, None] * n[None, :].astype(np.float32), axis=1)
        del rel
        off = along + np.float32(offset_mm)  # 0 on the lowered plane
        inner = (np.abs(off) <= half) & (r > pl.radius_mm + hb) & (r < 2.0 * pl.radius_mm + 50.0)
        slab = mine[inner]
        if slab.size == 0:
            continue
        got = {}
        for lab, sign in ((pl.upper, -1.0), (pl.lower, 1.0)):  # the upper descends, the lower ascends
            reached = np.zeros(nodes.size, bool)
            reached[mine[(node_label[mine] == lab) & (-sign * off > half) & (-sign * off <= half + 2.0 * hb)]] = True
            cone = np.flatnonzero(unit @ (sign * n) >= np.cos(np.radians(cone_deg)))
            # a slab voxel is reached from a reached neighbour one step against the direction of travel
            nb = np.stack([_neighbour_positions(nodes, shape, slab, -steps[c]) for c in cone])
            has = nb >= 0
            inside = np.zeros(slab.size, bool)
            while True:
                now = (has & reached[np.where(has, nb, 0)]).any(axis=0) & ~inside
                if not now.any():
                    break
                inside |= now
                reached[slab[now]] = True
            got[lab] = inside
        for lab, only in ((pl.upper, got[pl.upper] & ~got[pl.lower]), (pl.lower, got[pl.lower] & ~got[pl.upper])):
            only &= node_label[slab] != lab
            pos_out.append(slab[only])
            lab_out.append(np.full(int(only.sum()), lab, np.int32))
    return np.concatenate(pos_out), np.concatenate(lab_out)
