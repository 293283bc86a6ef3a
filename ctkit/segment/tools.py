"""Segment-editor tools: paint within an HU range, islands, scissors.

The tools a user of 3D Slicer's Segment Editor reaches for after the brush:

* :func:`paint_in_range`: the brush changes only voxels whose HU lies in
  ``[lower, upper]`` (Slicer's "editable intensity range");
* :func:`islands`: keep the largest connected piece, remove the small ones
  (by voxel count or mm³), keep or remove the piece under a click;
* :func:`scissors`: erase (or fill) the prism an outline drawn on one view
  sweeps through all the slices along the view's normal, or through a slab
  of them.

Each is a pure function returning a new label image, and an operation of
:class:`ctkit.segment.EditLog` (recorded, undoable, replayed from a saved
log). :func:`paint_in_range` reads the CT: in a log it is the log's own
volume, never a recorded parameter.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from .. import validate
from ..convert import image_to_array, world_to_index
from ..errors import InputError, ParameterError
from ._common import (
    PLANE_AXIS,
    ball_mask,
    bbox,
    check_image,
    check_label_value,
    check_labels,
    check_point,
    check_radius,
    check_same_grid,
    connectivity_structure,
    label_array,
    label_values,
    to_label_image,
)

__all__ = ["paint_in_range", "islands", "scissors", "ISLAND_MODES", "SCISSORS_MODES"]

#: What :func:`islands` does.
ISLAND_MODES = ("keep_largest", "remove_small", "keep_selected", "remove_selected")
#: What :func:`scissors` does inside (or outside) the outline.
SCISSORS_MODES = ("erase", "fill")


def _value(label, labels: sitk.Image, name: str = "label") -> int:
    v = check_label_value(label, name, allow_zero=True)
    if labels.GetPixelID() == sitk.sitkUInt8 and v > 255:
        raise ParameterError(f"{name} {v} does not fit a uint8 label image; cast it to uint16 first")
    return v


def _locked(locked) -> list[int]:
    try:
        return [check_label_value(v, "locked") for v in (locked or ())]
    except TypeError:
        raise ParameterError(f"locked must be a list of label values, got {locked!r}") from None


def _hu_bounds(lower, upper) -> tuple[float, float]:
    lo = -np.inf if lower is None else validate.finite(lower, "lower", unit="HU")
    hi = np.inf if upper is None else validate.finite(upper, "upper", unit="HU")
    if lower is None and upper is None:
        raise ParameterError("give lower, upper or both (HU): the range the brush may paint in; "
                             "with neither, use ctkit.segment.paint")
    if lo > hi:
        raise ParameterError(f"lower ({lo:g} HU) is above upper ({hi:g} HU); swap them")
    return lo, hi


def paint_in_range(
    labels: sitk.Image,
    center_mm,
    radius_mm: float,
    *,
    volume: sitk.Image,
    label: int,
    lower: float | None = None,
    upper: float | None = None,
    plane: str | None = None,
    locked: Sequence[int] = (),
    over: Sequence[int] | None = None,
) -> sitk.Image:
    """Paint a ball (or a disc in one slice) with ``label``, only where ``lower <= HU <= upper``.

    The brush of :func:`ctkit.segment.paint` restricted to the voxels whose
    CT value lies in the editable intensity range: painting over a vertebra
    with ``lower=200`` takes the bone and leaves the soft tissue around it.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    center_mm : (float, float, float)
        Brush centre in world mm (inside the volume).
    radius_mm : float
        Brush radius in mm.
    volume : SimpleITK.Image
        The CT in HU, on the labels' grid. An :class:`~ctkit.segment.EditLog`
        passes its own volume (do not record it).
    label : int
        Value to paint (0 erases within the range).
    lower, upper : float, optional
        Inclusive HU bounds of the editable range; give one or both.
    plane : {None, "axial", "coronal", "sagittal"}
        ``None`` paints a ball; a plane paints a disc in the one slice of that
        orientation nearest the centre.
    locked : list of int
        Labels the brush must not paint over.
    over : list of int, optional
        Paint only voxels that hold one of these labels.

    Returns
    -------
    SimpleITK.Image

    Raises
    ------
    ctkit.errors.ParameterError
        No bound, ``lower > upper``, a centre outside the volume, a bad radius,
        label or plane.
    ctkit.errors.InputError
        ``volume`` is on another grid than ``labels``.

    Examples
    --------
    >>> import numpy as np
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> hu = np.zeros((1, 5, 5), np.int16); hu[:, :, 3:] = 700   # bone in the columns x >= 3
    >>> ct = array_to_image(hu); lab = array_to_image(np.zeros((1, 5, 5), np.uint8))
    >>> out = image_to_array(paint_in_range(lab, (2, 2, 0), 2.0, volume=ct, label=1, lower=300))
    >>> out[0].tolist()[2], int(out.sum())  # of the brush's 13 voxels, the 4 in bone
    ([0, 0, 0, 1, 1], 4)
    """
    g = check_labels(labels)
    check_image(volume, "volume")
    check_same_grid(labels, volume, "labels", "volume")
    value = _value(label, labels)
    lo, hi = _hu_bounds(lower, upper)
    c = check_point(center_mm, g)
    r = check_radius(radius_mm, g)
    if plane is not None and plane not in PLANE_AXIS:
        raise ParameterError(f"plane must be None (a ball) or one of {sorted(PLANE_AXIS)}, got {plane!r}")
    lk = _locked(locked)
    ov = None if over is None else [check_label_value(v, "over", allow_zero=True) for v in over]
    arr = label_array(labels)
    sl, m = ball_mask(g, c, r, plane=plane)
    if m.size:
        hu = image_to_array(volume, copy=False)[sl]
        m = m & (hu >= lo) & (hu <= hi)
        region = arr[sl]
        if lk:
            m = m & ~np.isin(region, lk)
        if ov is not None:
            m = m & np.isin(region, ov)
        region[m] = value
    return to_label_image(arr, labels, dtype=arr.dtype)


def _present(arr: np.ndarray, label) -> list[int]:
    held = label_values(arr)
    if label is None:
        if not held:
            raise InputError("the label image is empty (no nonzero voxel); there are no islands")
        return held
    lab = check_label_value(label)
    if lab not in held:
        raise InputError(f"label {lab} is not in the label image (it holds {held}); pick a label present")
    return [lab]


def islands(
    labels: sitk.Image,
    *,
    mode: str = "keep_largest",
    label: int | None = None,
    min_voxels: int | None = None,
    min_volume_mm3: float | None = None,
    at_mm=None,
    connectivity: int = 26,
) -> sitk.Image:
    """The Islands tool: connected pieces of a label kept or removed.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    mode : {"keep_largest", "remove_small", "keep_selected", "remove_selected"}
        ``"keep_largest"``: only the largest piece of each label stays;
        ``"remove_small"``: pieces below ``min_voxels`` voxels (or
        ``min_volume_mm3``) go; ``"keep_selected"``: of the label under
        ``at_mm``, only the piece there stays; ``"remove_selected"``: that
        piece goes. Removed voxels become background.
    label : int, optional
        Only this label (default: every label on its own; for the selected
        modes, the label under ``at_mm``, which must then be this one).
    min_voxels : int, optional
        ``"remove_small"``: pieces with fewer voxels are removed.
    min_volume_mm3 : float, optional
        ``"remove_small"``: pieces with a smaller volume (voxels x voxel
        volume, mm³) are removed. Give this or ``min_voxels``.
    at_mm : (float, float, float), optional
        The selected modes: the clicked point (world mm), on a labelled voxel.
    connectivity : {6, 18, 26}
        Voxel neighbourhood that makes two voxels one piece.

    Returns
    -------
    SimpleITK.Image
        Other labels' voxels are never changed.

    Raises
    ------
    ctkit.errors.ParameterError
        An unknown mode, a missing or superfluous size or point.
    ctkit.errors.InputError
        The label is not present, the click is on background or another
        label, or every piece is below the size (the label would vanish).

    Examples
    --------
    >>> import numpy as np
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> a = np.array([[[1, 1, 1, 0, 1, 0, 2, 2]]], np.uint8)
    >>> lab = array_to_image(a)
    >>> image_to_array(islands(lab)).ravel().tolist()
    [1, 1, 1, 0, 0, 0, 2, 2]
    >>> image_to_array(islands(lab, mode="remove_small", min_voxels=2)).ravel().tolist()
    [1, 1, 1, 0, 0, 0, 2, 2]
    >>> image_to_array(islands(lab, mode="keep_selected", at_mm=(4, 0, 0))).ravel().tolist()
    [0, 0, 0, 0, 1, 0, 2, 2]
    >>> image_to_array(islands(lab, mode="remove_selected", at_mm=(7, 0, 0))).ravel().tolist()
    [1, 1, 1, 0, 1, 0, 0, 0]
    """
    g = check_labels(labels)
    if mode not in ISLAND_MODES:
        raise ParameterError(f"mode must be one of {ISLAND_MODES}, got {mode!r}")
    structure = connectivity_structure(connectivity)
    sizes_given = [n for n, v in (("min_voxels", min_voxels), ("min_volume_mm3", min_volume_mm3)) if v is not None]
    if mode == "remove_small":
        if len(sizes_given) != 1:
            raise ParameterError("remove_small needs exactly one of min_voxels (a voxel count) or min_volume_mm3 "
                                 f"(mm³), got {sizes_given or 'neither'}")
    elif sizes_given:
        raise ParameterError(f"{sizes_given[0]} is for mode='remove_small', not {mode!r}; leave it out")
    selected = mode in ("keep_selected", "remove_selected")
    if selected and at_mm is None:
        raise ParameterError(f"mode={mode!r} needs at_mm, the clicked point (x, y, z) in mm on the piece")
    if not selected and at_mm is not None:
        raise ParameterError(f"at_mm is for the selected modes, not {mode!r}; leave it out")
    arr = label_array(labels)
    if selected:
        c = check_point(at_mm, g, "at_mm")
        i, j, k = np.floor(world_to_index(g, c[None])[0] + 0.5).astype(int)
        i, j, k = (int(np.clip(v, 0, n - 1)) for v, n in zip((i, j, k), g.size))
        under = int(arr[k, j, i])
        if under == 0:
            raise InputError(f"the voxel at {tuple(c)} mm ({i}, {j}, {k}) is background; click on a piece of a label")
        if label is not None and under != check_label_value(label):
            raise InputError(f"the voxel at {tuple(c)} mm holds label {under}, not {label}; click on a piece of "
                             f"label {label}")
        sl = bbox(arr == under)  # components within the label's bounding box only
        comp, _ = ndimage.label(arr[sl] == under, structure=structure)
        piece = comp == comp[k - sl[0].start, j - sl[1].start, i - sl[2].start]
        region = arr[sl]
        if mode == "keep_selected":
            region[(comp != 0) & ~piece] = 0
        else:
            region[piece] = 0
        return to_label_image(arr, labels, dtype=arr.dtype)
    targets = _present(arr, label)
    if mode == "remove_small":
        if min_voxels is not None:
            limit = validate.integer(min_voxels, "min_voxels", lo=0)
        else:
            limit = validate.non_negative(min_volume_mm3, "min_volume_mm3", unit="mm3") / g.voxel_volume
    for lab in targets:
        sl = bbox(arr == lab)  # components within the label's bounding box only
        region = arr[sl]
        comp, n = ndimage.label(region == lab, structure=structure)
        if n == 0:
            continue
        sizes = np.bincount(comp.ravel())
        if mode == "keep_largest":
            sizes[0] = 0
            drop = np.ones(n + 1, bool)
            drop[int(np.argmax(sizes))] = False
        else:
            drop = sizes < limit * (1 - 1e-9)
        drop[0] = False
        if mode == "remove_small" and drop[1:].all():
            unit = f"{min_voxels} voxels" if min_voxels is not None else f"{min_volume_mm3:g} mm³"
            raise InputError(f"every piece of label {lab} is smaller than {unit} (largest {int(sizes[1:].max())} "
                             "voxels): it would vanish; give a smaller size")
        region[drop[comp]] = 0
    return to_label_image(arr, labels, dtype=arr.dtype)


def _slab(slab, n: int, plane: str) -> tuple[int, int]:
    if slab is None:
        return 0, n - 1
    try:
        first, last = (validate.integer(v, "slab") for v in slab)
    except (TypeError, ValueError):
        raise ParameterError(f"slab must be (first, last) slice indices or None, got {slab!r}") from None
    if not 0 <= first <= last < n:
        raise ParameterError(f"slab must be (first, last) with 0 <= first <= last <= {n - 1} ({plane} slices), "
                             f"got {tuple(slab)}")
    return first, last


def scissors(
    labels: sitk.Image,
    outline_mm,
    *,
    plane: str = "axial",
    mode: str = "erase",
    label: int | None = None,
    inside: bool = True,
    slab: Sequence[int] | None = None,
    locked: Sequence[int] = (),
) -> sitk.Image:
    """The Scissors tool: cut along an outline drawn on one view, through all the slices.

    The outline, drawn on a slice of ``plane``, is swept along the plane's
    normal: every voxel whose centre projects inside the polygon (or outside
    it, with ``inside=False``) is in the prism, in every slice or in the
    slices of ``slab``.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    outline_mm : array_like, shape (n, 3)
        The outline's vertices in world mm (n >= 3, a closed polygon); only
        their position within the plane counts.
    plane : {"axial", "coronal", "sagittal"}
        The view the outline was drawn on (index planes of the image).
    mode : {"erase", "fill"}
        ``"erase"``: the prism's voxels become background (only those of
        ``label`` when given); ``"fill"``: they become ``label``.
    label : int, optional
        ``"erase"``: erase only this label (it must be present); ``"fill"``:
        the value to fill with (required).
    inside : bool
        Cut inside the outline (True) or outside it (False).
    slab : (int, int), optional
        First and last slice index (inclusive) along the normal the cut
        reaches; default all.
    locked : list of int
        Labels the cut must not change.

    Returns
    -------
    SimpleITK.Image

    Raises
    ------
    ctkit.errors.ParameterError
        An empty outline or one of fewer than 3 points, an outline enclosing
        no voxel centre, an unknown plane or mode, a bad slab, ``"fill"``
        without a label.
    ctkit.errors.InputError
        ``"erase"`` of a label not present.

    Examples
    --------
    >>> import numpy as np
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> lab = array_to_image(np.ones((4, 10, 10), np.uint8))
    >>> square = [(2, 2, 0), (6, 2, 0), (6, 6, 0), (2, 6, 0)]   # 5 x 5 voxel centres
    >>> out = image_to_array(scissors(lab, square))
    >>> [int(s.sum()) for s in out]
    [75, 75, 75, 75]
    >>> out = image_to_array(scissors(lab, square, slab=(1, 2), inside=False))
    >>> [int(s.sum()) for s in out]
    [100, 25, 25, 100]
    """
    from skimage.draw import polygon as draw_polygon

    g = check_labels(labels)
    if plane not in PLANE_AXIS:
        raise ParameterError(f"plane must be one of {sorted(PLANE_AXIS)}, got {plane!r}")
    if mode not in SCISSORS_MODES:
        raise ParameterError(f"mode must be one of {SCISSORS_MODES}, got {mode!r}")
    if not isinstance(inside, (bool, np.bool_)):
        raise ParameterError(f"inside must be True or False, got {inside!r}")
    try:
        pts = np.asarray(outline_mm, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"outline_mm must be an (n, 3) array of world mm, got {outline_mm!r}") from None
    if pts.size == 0:
        raise ParameterError("outline_mm is empty; draw an outline of at least 3 points on the view")
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ParameterError(f"outline_mm must be an (n, 3) array of finite world mm, got shape {pts.shape}")
    if len(pts) < 3:
        raise ParameterError(f"outline_mm has {len(pts)} point(s); a polygon needs at least 3")
    arr = label_array(labels)
    lk = _locked(locked)
    if mode == "fill":
        if label is None:
            raise ParameterError("mode='fill' needs label, the value to fill the prism with")
        value = _value(label, labels)
        only = None
    else:
        value = 0
        only = None if label is None else _present(arr, label)[0]
    ax = PLANE_AXIS[plane]
    first, last = _slab(slab, g.size[ax], plane)
    idx = world_to_index(g, pts)
    in_plane = [a for a in range(3) if a != ax]
    row_ax, col_ax = in_plane[1], in_plane[0]  # rows of the [z, y, x] slice run along the slower index axis
    shape2d = (g.size[row_ax], g.size[col_ax])
    rr, cc = draw_polygon(idx[:, row_ax], idx[:, col_ax], shape=shape2d)
    if rr.size == 0:
        raise ParameterError("the outline encloses no voxel centre of the slice; draw a larger outline")
    mask2d = np.zeros(shape2d, bool)
    mask2d[rr, cc] = True
    if not inside:
        mask2d = ~mask2d
    moved = np.moveaxis(arr, 2 - ax, 0)  # a view: slices along the normal first, then (row, col)
    block = moved[first:last + 1]
    m = np.broadcast_to(mask2d, block.shape)
    if only is not None:
        m = m & (block == only)
    if lk:
        m = m & ~np.isin(block, lk)
    block[m] = value
    return to_label_image(arr, labels, dtype=arr.dtype)
