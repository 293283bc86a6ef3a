"""Conformal multi-label surfaces: touching labels meet at single shared interface sheets.

Two labels separated by a background pocket one voxel thin (the facet joints
of two vertebrae a fraction of a slice apart) give two skins a voxel apart;
smoothing strong enough to remove the stair steps of a 1.25 mm slice pulls
them through each other there (40 crossing triangle pairs on
:func:`ctkit.data.two_vertebrae`, C5 through C6). A volume mesher that needs a
clean partition (Gmsh) cannot mesh that. :func:`close_label_gaps` gives such
pockets to one of the two labels, so that the labels touch and surface nets
(:func:`~ctkit.surface.marching_cubes_labels`) make one interface sheet used
by both; :func:`label_surfaces` runs gap closing, surface nets, windowed-sinc
smoothing (which keeps the sheets shared) and :func:`~ctkit.surface.split_labels`,
and checks that no two labels' surfaces cross.
"""

from __future__ import annotations

import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ..convert import array_to_image, image_to_array
from ..errors import InputError, ParameterError
from .. import validate
from .extraction import marching_cubes_labels, split_labels
from .history import record
from .smoothing import smooth_windowed_sinc

__all__ = ["close_label_gaps", "label_surfaces", "crossing_labels", "decimate_sheets"]


def _shift(a: np.ndarray, r: int, axis: int) -> np.ndarray:
    """``a`` moved by ``r`` voxels along ``axis`` (value at i is a[i - r]), background shifted in."""
    out = np.zeros_like(a)
    n = a.shape[axis]
    if abs(r) >= n:
        return out
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    if r > 0:
        src[axis], dst[axis] = slice(0, n - r), slice(r, n)
    else:
        src[axis], dst[axis] = slice(-r, n), slice(0, n + r)
    out[tuple(dst)] = a[tuple(src)]
    return out


def close_label_gaps(labels: sitk.Image, *, gap_voxels: int = 1) -> sitk.Image:
    """Give background pockets thinner than ``gap_voxels`` between two different labels to a label.

    Along x, y and z, a run of at most ``gap_voxels`` background voxels with
    one label on one side and a *different* label on the other is filled: each
    voxel takes the label it is nearer to (the smaller label at equal
    distance). Pockets between two parts of the same label, and background
    touching only one label, are left alone.

    Parameters
    ----------
    labels : SimpleITK.Image
        Integer label image, 0 = background.
    gap_voxels : int
        Thickest pocket closed, in voxels along an axis (>= 1).

    Returns
    -------
    SimpleITK.Image
        The same grid with the pockets filled (a new image).

    Examples
    --------
    >>> import numpy as np
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> a = np.zeros((1, 1, 7), np.uint8)
    >>> a[0, 0, :3], a[0, 0, 4:] = 1, 2
    >>> image_to_array(close_label_gaps(array_to_image(a))).ravel().tolist()
    [1, 1, 1, 1, 2, 2, 2]
    """
    if not isinstance(labels, sitk.Image):
        raise ParameterError(f"labels must be a SimpleITK.Image, got {type(labels).__name__}")
    gap = validate.integer(gap_voxels, "gap_voxels", lo=1)
    arr = image_to_array(labels)
    if not np.issubdtype(arr.dtype, np.integer):
        raise ParameterError(f"close_label_gaps needs an integer label image, got {labels.GetPixelIDTypeAsString()}")
    a = arr.astype(np.int64)
    out = a.copy()
    bg = a == 0
    best = np.full(a.shape, np.iinfo(np.int64).max)  # distance to the label given so far
    for axis in range(3):
        # nearest label and its distance on each side, within gap voxels, through background only
        near = {}
        for side in (1, -1):
            lab = np.zeros_like(a)
            dist = np.zeros_like(a)
            run = np.ones(a.shape, bool)  # still in background between here and the shift
            for r in range(1, gap + 1):
                s = _shift(a, side * r, axis)
                hit = run & (lab == 0) & (s > 0)
                lab[hit], dist[hit] = s[hit], r
                run &= s == 0
            near[side] = (lab, dist)
        (lo, dlo), (hi, dhi) = near[1], near[-1]
        pocket = bg & (lo > 0) & (hi > 0) & (lo != hi) & (dlo + dhi - 1 <= gap)
        take_lo = (dlo < dhi) | ((dlo == dhi) & (lo < hi))
        value = np.where(take_lo, lo, hi)
        d = np.minimum(dlo, dhi)
        better = pocket & (d < best)
        out[better], best[better] = value[better], d[better]
    return array_to_image(out.astype(arr.dtype), reference=labels)


def crossing_labels(surfaces: dict) -> dict[tuple, int]:
    """Pairs of labels whose closed surfaces cross each other, with the number of crossing triangle pairs.

    Shared interface triangles (the same vertices in both) do not count.

    Parameters
    ----------
    surfaces : dict
        Label (or name) -> closed :class:`pyvista.PolyData`, as :func:`label_surfaces` returns.

    Returns
    -------
    dict
        ``(a, b) -> n`` for each crossing pair (empty when the surfaces are a clean partition).

    Examples
    --------
    >>> import pyvista as pv
    >>> ball = pv.Sphere(radius=1.0)
    >>> crossing_labels({1: ball, 2: ball.translate((3.0, 0.0, 0.0))})
    {}
    >>> list(crossing_labels({1: ball, 2: ball.translate((1.0, 0.0, 0.0))}))
    [(1, 2)]
    """
    from .intersections import self_intersections

    keys = list(surfaces)
    pts, faces, owner, off = [], [], [], 0
    for i, k in enumerate(keys):
        s = surfaces[k]
        p = np.asarray(s.points, np.float64)
        f = np.asarray(s.faces).reshape(-1, 4)[:, 1:]
        pts.append(p)
        faces.append(f + off)
        owner.append(np.full(len(f), i))
        off += len(p)
    allp = np.concatenate(pts)
    uniq, inv = np.unique(allp, axis=0, return_inverse=True)
    f = inv.ravel()[np.concatenate(faces)]
    owner = np.concatenate(owner)
    key = np.sort(f, axis=1)
    _, first, tid = np.unique(key, axis=0, return_index=True, return_inverse=True)
    pairs = self_intersections(uniq, f[first])
    found: dict[tuple, int] = {}
    if not len(pairs):
        return found
    tid = tid.ravel()
    users: list[set] = [set() for _ in range(len(first))]
    for t, o in zip(tid, owner):
        users[t].add(int(o))
    for u, w in pairs:
        a, b = users[u], users[w]
        if a & b:
            continue  # within one label's surface
        k = tuple(sorted((keys[min(a)], keys[min(b)]), key=str))
        found[k] = found.get(k, 0) + 1
    return found


def _closed_and_apart(points: np.ndarray, faces: np.ndarray, pair: np.ndarray) -> bool:
    """Every label's triangles close (each edge once each way) and no triangle repeats."""
    key = np.sort(faces, axis=1)
    if len(np.unique(key, axis=0)) != len(key):
        return False
    for value in np.unique(pair[pair > 0]):
        f = np.vstack([faces[pair[:, 0] == value], faces[pair[:, 1] == value][:, ::-1]])
        d = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        k = np.sort(d, axis=1)
        sign = np.where(d[:, 0] < d[:, 1], 1, -1)
        _, inv = np.unique(k, axis=0, return_inverse=True)
        bal = np.zeros(inv.max() + 1, np.int64)
        np.add.at(bal, inv.ravel(), sign)
        if bal.any():
            return False
    return True


def _edge_uses(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(k, axis=0, return_counts=True)


def _manifold_piece(faces: np.ndarray, before: np.ndarray) -> bool:
    """No repeated triangle, every edge used once or twice, and the same border as ``before``."""
    if len(np.unique(np.sort(faces, axis=1), axis=0)) != len(faces):
        return False
    e, n = _edge_uses(faces)
    if (n > 2).any():
        return False
    e0, n0 = _edge_uses(before)
    border, border0 = e[n == 1], e0[n0 == 1]
    return len(border) == len(border0) and bool((np.unique(border, axis=0) == np.unique(border0, axis=0)).all())


def decimate_sheets(surface: pv.PolyData, *, target_reduction: float) -> pv.PolyData:
    """Fewer triangles on a multi-label surface, its interface sheets still shared and its rims unchanged.

    Each sheet (the triangles between one pair of labels) is decimated on its
    own by VTK's ``vtkDecimatePro`` (vertices removed, none moved, topology
    kept), except the strip of triangles touching a rim (a curve where three
    or more sheets meet), which is kept as it is: so the sheets still meet at
    the same vertices, and no two sheets get the same triangle at a thin wedge.
    If the result is not a set of closed label surfaces, the input is returned
    (``field_data["decimate_sheets"]`` says which).

    Parameters
    ----------
    surface : pyvista.PolyData
        From :func:`marching_cubes_labels` (``cell_data["labels"]``), smoothed or not.
    target_reduction : float
        Fraction of the triangles to remove, in [0, 1).

    Returns
    -------
    pyvista.PolyData
        With ``cell_data["labels"]``.
    """
    r = validate.number(target_reduction, "target_reduction", lo=0.0, hi=1.0, hi_open=True)
    points = np.asarray(surface.points, np.float64)
    faces = np.asarray(surface.faces).reshape(-1, 4)[:, 1:]
    pair = np.asarray(surface.cell_data["labels"], np.int64)
    if r == 0.0:
        return surface
    kinds, kind = np.unique(pair, axis=0, return_inverse=True)
    kind = kind.ravel()
    # vertices on two or more sheets: the rims
    n_sheets = np.zeros(len(points), np.int64)
    for k in range(len(kinds)):
        n_sheets[np.unique(faces[kind == k])] += 1
    rim = n_sheets >= 2
    out_f, out_p = [], []
    for k in range(len(kinds)):
        f = faces[kind == k]
        strip = rim[f].any(axis=1)
        out_f.append(f[strip])
        out_p.append(np.repeat(kinds[k][None], strip.sum(), axis=0))
        rest = f[~strip]
        if len(rest) < 10:
            out_f.append(rest)
            out_p.append(np.repeat(kinds[k][None], len(rest), axis=0))
            continue
        used, inv = np.unique(rest, return_inverse=True)
        piece = pv.PolyData.from_regular_faces(points[used], inv.reshape(-1, 3))
        piece.point_data["vid"] = used
        want = min(r * len(f) / len(rest), 0.95)
        ff = rest
        for _ in range(3):  # vtkDecimatePro now and then folds a narrow neck onto itself: less then
            dec = piece.decimate_pro(want, feature_angle=180.0, splitting=False, preserve_topology=True,
                                     boundary_vertex_deletion=False)
            cand = np.asarray(dec.point_data["vid"])[np.asarray(dec.faces).reshape(-1, 4)[:, 1:]]
            if _manifold_piece(cand, rest):
                ff = cand
                break
            want *= 0.7
        out_f.append(ff)
        out_p.append(np.repeat(kinds[k][None], len(ff), axis=0))
    new_f, new_p = np.concatenate(out_f), np.concatenate(out_p)
    ok = _closed_and_apart(points, new_f, new_p)
    if not ok:
        out = surface.copy()
        out.field_data["decimate_sheets"] = np.array(["not decimated: the decimated sheets did not close"])
        return out
    used, inv = np.unique(new_f, return_inverse=True)
    out = pv.PolyData.from_regular_faces(points[used], inv.reshape(-1, 3))
    out.cell_data["labels"] = new_p.astype(np.int32)
    out.field_data["decimate_sheets"] = np.array([f"{len(faces)} -> {len(new_f)} triangles"])
    return out


def label_surfaces(
    labels: sitk.Image,
    *,
    values=None,
    gap_voxels: int = 1,
    n_iter: int = 50,
    pass_band: float = 0.02,
    target_reduction: float = 0.0,
    check: bool = True,
) -> dict[int, pv.PolyData]:
    """One closed, smoothed surface per label, touching labels sharing single interface sheets.

    :func:`close_label_gaps` (``gap_voxels``), then surface nets
    (:func:`marching_cubes_labels`), :func:`smooth_windowed_sinc` on the whole
    multi-label surface (the sheets stay shared: an interface triangle has the
    same vertices in both neighbours) and :func:`split_labels`. The parts are
    a partition: they meet only at shared triangles, as Gmsh needs to mesh them
    conformally (``ctkit.mesh.tetrahedralize(parts, engine="gmsh")``).

    Parameters
    ----------
    labels : SimpleITK.Image
        Integer label image, 0 = background.
    values : sequence of int, optional
        Labels to extract (default every label present).
    gap_voxels : int
        Background pockets between two labels up to this many voxels thick are
        given to a label (0: none closed). Volume moved: on the
        two-vertebrae phantom ``gap_voxels=1`` fills 668 voxels (117 mm^3,
        1.3 % of C5).
    n_iter, pass_band : int, float
        Windowed-sinc smoothing (see :func:`smooth_windowed_sinc`); ``n_iter=0``
        keeps the voxel stair steps.
    target_reduction : float
        Fraction of the triangles removed after smoothing by :func:`decimate_sheets`
        (interfaces still shared, rims unchanged); 0 keeps them all.
    check : bool
        Raise :class:`~ctkit.errors.InputError` when two labels' smoothed
        surfaces still cross (about 2 s for 100k triangles).

    Returns
    -------
    dict of int to pyvista.PolyData
        Label -> closed surface (world mm, normals outward); each records its
        steps in its history.

    Raises
    ------
    ctkit.errors.InputError
        Two labels' surfaces cross after smoothing (``check=True``): raise
        ``gap_voxels`` or smooth less.

    Examples
    --------
    >>> import numpy as np
    >>> from ctkit.convert import array_to_image
    >>> a = np.zeros((12, 12, 21), np.uint8)
    >>> a[2:10, 2:10, 2:10], a[2:10, 2:10, 11:19] = 1, 2  # one voxel of background between them
    >>> parts = label_surfaces(array_to_image(a), n_iter=20, pass_band=0.1)
    >>> sorted(parts), sorted(set(parts[1].cell_data["neighbour"].tolist()))
    ([1, 2], [0, 2])
    """
    gap = validate.integer(gap_voxels, "gap_voxels", lo=0)
    img = close_label_gaps(labels, gap_voxels=gap) if gap else labels
    sheets = marching_cubes_labels(img, values=values)
    if n_iter:
        sheets = smooth_windowed_sinc(sheets, n_iter=n_iter, pass_band=pass_band)
    if target_reduction:
        sheets = record(decimate_sheets(sheets, target_reduction=target_reduction), sheets, "decimate_sheets",
                        {"target_reduction": float(target_reduction)})
    parts = split_labels(sheets)
    if check:
        found = crossing_labels(parts)
        if found:
            raise InputError(
                "the smoothed surfaces of "
                + ", ".join(f"labels {a} and {b} cross each other ({n} triangle pairs)" for (a, b), n in found.items())
                + f" after closing gaps up to {gap} voxel(s): raise gap_voxels, or smooth less (larger pass_band, "
                "smaller n_iter)"
            )
    params = dict(values=None if values is None else list(values), gap_voxels=gap, n_iter=int(n_iter),
                  pass_band=float(pass_band), target_reduction=float(target_reduction))
    return {k: record(p, p, "label_surfaces", params) for k, p in parts.items()}
