"""Building blocks of :func:`ctkit.segment.grow_from_seeds`: closed bone, joint spaces, the voxel graph.

* :func:`fill_slice_holes`: a bone's low-density interior closed slice by
  slice (axial, coronal, sagittal) and in 3-D;
* :func:`sheetness`: the Hessian measure of thin dark sheets between two
  bright surfaces (joint spaces);
* :data:`OFFSETS`, :func:`edge_lengths`: the 26-neighbour steps of the voxel
  graph searched by :func:`ctkit.segment.geodesic.geodesic_labels`.

Time and memory follow the bone voxels, not the box: the fills label the
background one slice at a time (instead of iterated dilations), the Hessian
comes from one Gaussian smoothing (one float32 copy of the box, see
:func:`smooth_lowmem`) and central differences taken at the bone voxels only.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["fill_slice_holes", "sheetness", "sheetness_at", "smooth_lowmem", "edge_lengths", "OFFSETS"]

#: The 26 neighbour offsets (dz, dy, dx) of the voxel graph, in (dz, dy, dx) lexicographic order.
OFFSETS = np.array([(dz, dy, dx) for dz in (-1, 0, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                    if (dz, dy, dx) != (0, 0, 0)], np.int64)


def _outside_labels(lab: np.ndarray, n: int) -> np.ndarray:
    """bool[n + 1]: the labels of ``lab`` that touch its faces (and 0)."""
    outside = np.zeros(n + 1, bool)
    for a in range(lab.ndim):
        for end in (0, -1):
            face = [slice(None)] * lab.ndim
            face[a] = end
            outside[np.unique(lab[tuple(face)])] = True
    outside[0] = True
    return outside


def _holes_3d(mask: np.ndarray) -> np.ndarray:
    """Background voxels of ``mask`` (6-connected) not connected to the array's faces."""
    try:  # 16-bit labels where they suffice: half the memory of the default
        lab, n = ndimage.label(~mask, output=np.uint16)
    except RuntimeError:
        lab, n = ndimage.label(~mask)
    if n == 0:
        return np.zeros(mask.shape, bool)
    return ~_outside_labels(lab, n)[lab]


def fill_slice_holes(mask: np.ndarray, values: np.ndarray | None = None, *, min_value: float | None = None) -> np.ndarray:
    """Close the holes of a [z, y, x] mask in every axial, coronal and sagittal slice, then in 3-D.

    A hole of a slice is background not connected (4-neighbours in the
    slice) to the slice's edges.

    Parameters
    ----------
    mask : ndarray of bool, shape (nz, ny, nx)
    values : ndarray, same shape, optional
        Intensities; with ``min_value`` a filled voxel is kept only where
        ``values > min_value``.
    min_value : float, optional

    Returns
    -------
    ndarray of bool
        ``mask`` with its holes filled.

    Examples
    --------
    >>> import numpy as np
    >>> ring = np.zeros((3, 5, 5), bool); ring[:, 1:4, 1:4] = True; ring[:, 2, 2] = False
    >>> bool(fill_slice_holes(ring)[1, 2, 2])
    True
    """
    mask = np.asarray(mask, bool)
    use_values = values is not None and min_value is not None
    out = mask.copy()
    for axis in range(3):  # a slab of slices at a time: the labels of a slab, not of the volume
        st = np.zeros((3, 3, 3), bool)  # 4-neighbours within the slices, none across them
        for a in range(3):
            if a != axis:
                for d in (0, 2):
                    idx = [1, 1, 1]
                    idx[a] = d
                    st[tuple(idx)] = True
        st[1, 1, 1] = True
        plane = mask.size // max(mask.shape[axis], 1)
        step = max(1, (1 << 18) // max(plane, 1))
        for i0 in range(0, mask.shape[axis], step):
            sl = (slice(None),) * axis + (slice(i0, i0 + step),)
            m = mask[sl]
            try:
                lab, n = ndimage.label(~m, structure=st, output=np.uint16)
            except RuntimeError:
                lab, n = ndimage.label(~m, structure=st)
            if n == 0:
                continue
            outside = np.zeros(n + 1, bool)
            for a in range(3):
                if a == axis:
                    continue
                for end in (0, -1):
                    face = [slice(None)] * 3
                    face[a] = end
                    outside[np.unique(lab[tuple(face)])] = True
            outside[0] = True
            filled = ~outside[lab]
            del lab
            if use_values:
                filled &= values[sl] > min_value
            out[sl] |= filled
    filled = _holes_3d(out)
    if use_values:
        filled &= values > min_value
    out |= filled
    return out


_CHUNK = 1 << 12


def _largest_eigen(hess: np.ndarray, with_vector: bool):
    """Largest eigenvalue (and its unit eigenvector) of symmetric 3 x 3 matrices ``hess[3, 3, n]``.

    Closed form (Smith 1961, trigonometric); the vector is the largest cross product of two rows
    of ``hess - lambda I``.
    """
    a = hess.astype(np.float64)
    q = (a[0, 0] + a[1, 1] + a[2, 2]) / 3.0
    p1 = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
    p2 = (a[0, 0] - q) ** 2 + (a[1, 1] - q) ** 2 + (a[2, 2] - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    safe = np.where(p > 0, p, 1.0)
    b = (a - q * np.eye(3)[:, :, None]) / safe
    det = (b[0, 0] * (b[1, 1] * b[2, 2] - b[1, 2] * b[2, 1]) - b[0, 1] * (b[1, 0] * b[2, 2] - b[1, 2] * b[2, 0])
           + b[0, 2] * (b[1, 0] * b[2, 1] - b[1, 1] * b[2, 0]))
    phi = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    lam = np.where(p > 0, q + 2.0 * p * np.cos(phi), q)
    if not with_vector:
        return lam.astype(np.float32), None
    m = a - lam * np.eye(3)[:, :, None]
    r0, r1, r2 = m[0].T, m[1].T, m[2].T
    cands = np.stack([np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)])  # (3, n, 3)
    norms = (cands ** 2).sum(axis=2)
    best = np.argmax(norms, axis=0)
    v = cands[best, np.arange(best.size)]
    nv = np.sqrt(norms[best, np.arange(best.size)])
    v = np.where(nv[:, None] > 0, v / np.where(nv > 0, nv, 1.0)[:, None], np.array([1.0, 0.0, 0.0]))
    return lam.astype(np.float32), v


def _box_of(mask: np.ndarray, pad) -> tuple:
    nz = [np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    return tuple(slice(max(int(n[0]) - p, 0), min(int(n[-1]) + 1 + p, s)) for n, p, s in zip(nz, pad, mask.shape))


def smooth_lowmem(values: np.ndarray, sigma_vox) -> np.ndarray:
    """Gaussian smoothing (``mode="nearest"``) into one float32 array, with no second volume-sized buffer.

    The same as ``ndimage.gaussian_filter(values, sigma_vox, output=np.float32, mode="nearest")``
    (a separable filter): the pass along z writes the output, the passes along y and x then run
    slab by slab of z in place, where scipy would copy the whole array for each in-place pass.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.random.default_rng(0).normal(size=(40, 9, 8)).astype(np.float32)
    >>> ref = ndimage.gaussian_filter(v, (1.5, 1.0, 0.7), output=np.float32, mode="nearest")
    >>> bool(np.allclose(smooth_lowmem(v, (1.5, 1.0, 0.7)), ref, atol=1e-5))
    True
    """
    sig = np.broadcast_to(np.asarray(sigma_vox, float), (3,))
    out = np.empty(values.shape, np.float32)
    if sig[0] > 0:
        ndimage.gaussian_filter1d(values, sig[0], axis=0, output=out, mode="nearest")
    else:
        out[...] = values
    step = max(1, (1 << 18) // max(1, values.shape[1] * values.shape[2]))
    for z0 in range(0, values.shape[0], step):
        slab = out[z0:z0 + step]
        for a in (1, 2):
            if sig[a] > 0:
                slab[...] = ndimage.gaussian_filter1d(slab, sig[a], axis=a, output=np.float32, mode="nearest")
    return out


def sheetness(values: np.ndarray, mask: np.ndarray, spacing_zyx, sigma_mm: float, *, valleys_only: bool = True) -> np.ndarray:
    """Largest scale-normalised Hessian eigenvalue (HU) of ``values`` on ``mask``'s voxels.

    Dark sheets between bright surfaces (joint spaces) score high; bright
    plates (cortex) score negative; homogeneous bone near 0. With
    ``valleys_only`` a voxel scores only where the CT one ``sigma_mm`` away on
    both sides across the sheet (along the eigenvector) is brighter than at the
    voxel: a joint between two bones, not the outer face of one bone, whose
    concave intensity profile also gives a positive eigenvalue.

    The Hessian is the central second difference of the CT smoothed by a
    Gaussian of variance ``sigma^2 - 1/6`` voxel^2 (together a Gaussian
    second derivative at ``sigma_mm``), taken at the mask's voxels only.

    Parameters
    ----------
    values : ndarray, shape (nz, ny, nx)
        CT in HU.
    mask : ndarray of bool, same shape
        Voxels to evaluate (others get 0).
    spacing_zyx : (float, float, float)
        Voxel size in mm along z, y, x.
    sigma_mm : float
        Gaussian scale in mm.
    valleys_only : bool
        Keep only voxels darker than both sides (see above).

    Returns
    -------
    ndarray of float32, same shape

    Examples
    --------
    >>> import numpy as np
    >>> v = np.full((9, 9, 9), 400.0, np.float32); v[4] = 0.0          # a dark sheet at z = 4
    >>> s = sheetness(v, np.ones(v.shape, bool), (1.0, 1.0, 1.0), 1.0)
    >>> bool(s[4, 4, 4] > 50 > s[1, 4, 4])
    True
    """
    out = np.zeros(values.shape, np.float32)
    if not mask.any():
        return out
    lam, where = sheetness_at(values, mask, spacing_zyx, sigma_mm, valleys_only=valleys_only)
    out[where] = lam
    return out


def sheetness_at(values: np.ndarray, mask: np.ndarray, spacing_zyx, sigma_mm: float, *, valleys_only: bool = True):
    """:func:`sheetness` at the mask's voxels only: (float32 values, the voxels' index arrays).

    The voxels come in ``np.nonzero(mask)`` order (that of ``np.flatnonzero``). The smoothed CT
    is computed slab by slab along z, each slab with a margin of the Gaussian's support (the same
    values as one smoothing of the whole box), so memory follows a slab, not the volume.
    """
    h = np.asarray(spacing_zyx, float)
    sig = sigma_mm / h
    pad = np.ceil(4 * sig).astype(int) + 1
    box = _box_of(mask, pad)
    m = mask[box]
    vals = values[box]
    where_box = [w.astype(np.int32) for w in np.nonzero(m)]
    shape = np.asarray(m.shape)
    n = where_box[0].size
    # the central second difference is the second derivative of a triangle kernel of variance 1/6 voxel^2:
    # smoothing by sigma^2 - 1/6 makes the pair a Gaussian derivative at sigma (the same response)
    pre = np.sqrt(np.maximum(sig ** 2 - 1.0 / 6.0, 0.25 * sig ** 2))
    half = 0.5 * sig
    # margins (planes) a slab needs: the Gaussian's support (scipy truncates at 4 sigma) and the stencil
    # (one plane) or the valley test's step across the sheet (one sigma)
    reach_hess = int(4.0 * pre[0] + 0.5) + 1
    reach_valley = int(4.0 * half[0] + 0.5) + int(np.ceil(sig[0])) + 1
    lam = np.empty(n, np.float32)
    scale = np.float32(sigma_mm ** 2)
    plane = int(shape[1] * shape[2])
    depth = max(8, (1 << 19) // max(plane, 1))  # planes per slab: about 2 MB of float32 and its margins
    z_of = where_box[0]
    for z0 in range(0, int(shape[0]), depth):
        z1 = min(z0 + depth, int(shape[0]))
        i0, i1 = np.searchsorted(z_of, [z0, z1])
        if i0 == i1:
            continue
        lo = max(z0 - reach_hess, 0)
        hi = min(z1 + reach_hess, int(shape[0]))
        sm = smooth_lowmem(np.asarray(vals[lo:hi]), pre)
        coords = [where_box[0][i0:i1] - lo, where_box[1][i0:i1], where_box[2][i0:i1]]
        part_lam, part_vec = _hessian_top(sm, coords, h, scale, valleys_only)
        del sm
        if valleys_only:
            lo = max(z0 - reach_valley, 0)
            hi = min(z1 + reach_valley, int(shape[0]))
            smooth = smooth_lowmem(np.asarray(vals[lo:hi]), half)
            pos = np.stack([where_box[0][i0:i1] - lo, where_box[1][i0:i1], where_box[2][i0:i1]], axis=1)
            pos = pos.astype(np.float32)
            across = part_vec * (sigma_mm / h)[None, :].astype(np.float32)  # one sigma across the sheet, in voxels
            del part_vec
            mid = smooth[tuple(c.astype(np.intp) for c in pos.T)]
            # the slab's faces at z = 0 / end clamp as the box's faces do ("nearest")
            side_a = ndimage.map_coordinates(smooth, (pos + across).T, order=1, mode="nearest")
            side_b = ndimage.map_coordinates(smooth, (pos - across).T, order=1, mode="nearest")
            del smooth, pos, across
            part_lam[~((side_a > mid) & (side_b > mid))] = 0.0
        lam[i0:i1] = part_lam
    where = tuple(w.astype(np.intp) + b.start for w, b in zip(where_box, box))
    return lam, where


def _hessian_top(s: np.ndarray, coords, h, scale, with_vector: bool):
    """Largest eigenvalue (scaled by ``scale``) and its vector of the central-difference Hessian of ``s``.

    At the voxels ``coords`` (z, y, x index arrays into ``s``); steps past a face are clamped.
    """
    shape = np.asarray(s.shape)
    flat = s.ravel()
    strides = np.array([shape[1] * shape[2], shape[2], 1], np.int64)
    n = coords[0].size
    lam = np.empty(n, np.float32)
    vecs = np.empty((n, 3), np.float32) if with_vector else None
    for c0 in range(0, n, _CHUNK):
        part = slice(c0, min(c0 + _CHUNK, n))
        cz = [np.asarray(c[part], np.int64) for c in coords]

        def at(step):  # s at the voxels + step (index offsets), clamped at the faces
            idx = np.zeros(cz[0].size, np.int64)
            for a in range(3):
                if step[a]:
                    idx += np.clip(cz[a] + step[a], 0, shape[a] - 1) * strides[a]
                else:
                    idx += cz[a] * strides[a]
            return flat[idx]

        here = at((0, 0, 0))
        hess = np.empty((3, 3, here.size), np.float32)
        for a in range(3):
            e = [0, 0, 0]
            e[a] = 1
            hess[a, a] = (at(e) + at([-x for x in e]) - 2 * here) * (scale / np.float32(h[a] ** 2))
            for b in range(a + 1, 3):
                pp = [0, 0, 0]
                pp[a], pp[b] = 1, 1
                pm = [0, 0, 0]
                pm[a], pm[b] = 1, -1
                d = (at(pp) + at([-x for x in pp]) - at(pm) - at([-x for x in pm])) * (
                    0.25 * scale / np.float32(h[a] * h[b]))
                hess[a, b] = d
                hess[b, a] = d
        lam[part], vec = _largest_eigen(hess, with_vector)
        if with_vector:
            vecs[part] = vec
    return lam, vecs


def edge_lengths(spacing_zyx) -> np.ndarray:
    """Length (mm) of a step along each of :data:`OFFSETS`."""
    return np.sqrt(((OFFSETS * np.asarray(spacing_zyx, float)[None, :]) ** 2).sum(axis=1))
