"""Manual editing of label images, and the edit log that replays a segmentation.

The editing operations are what a slice painter needs: :func:`paint` and
:func:`erase` a ball (or a disc in one slice), :func:`fill_polygon` in one
slice, :func:`interpolate_slices` between edited slices, :func:`relabel` and
:func:`merge`. Each is a pure function returning a new label image.

An :class:`EditLog` records a whole segmentation, from the raw CT to the
final labels: the threshold or intensity region filter, the snake with its
seeds, the clean-up and the manual edits, each as an operation name and its
parameters (plain JSON: no image data). :meth:`EditLog.replay` runs the steps
again on the original volume and reproduces the result bit for bit.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from .._atomic import atomic_path
from ..convert import geometry, image_to_array, world_to_index
from ..errors import CTKitError, InputError, ParameterError
from ._common import (
    PLANE_AXIS,
    Sphere,
    ball_mask,
    check_image,
    check_label_value,
    check_labels,
    check_point,
    check_radius,
    connectivity_structure,
    label_array,
    label_values,
    to_label_image,
)
from .history import UndoHistory
from .schema import check_edit_log

__all__ = [
    "paint",
    "erase",
    "fill_polygon",
    "interpolate_slices",
    "relabel",
    "merge",
    "EditLog",
    "MANUAL_EDITS",
]


def _plane(plane):
    if plane is None:
        return None
    if plane not in PLANE_AXIS:
        raise ParameterError(f"plane must be None (a ball) or one of {sorted(PLANE_AXIS)}, got {plane!r}")
    return plane


_center = check_point  # the brush centre (and relabel's at_mm): a world point inside the volume


def _locked(locked) -> list[int]:
    return [check_label_value(v, "locked") for v in (locked or ())]


def paint(
    labels: sitk.Image,
    center_mm,
    radius_mm: float,
    *,
    label: int,
    plane: str | None = None,
    locked: Sequence[int] = (),
    over: Sequence[int] | None = None,
) -> sitk.Image:
    """Paint a ball (or a disc in one slice) with ``label``.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    center_mm : (float, float, float)
        Brush centre in world mm.
    radius_mm : float
        Brush radius in mm.
    label : int
        Value to paint (0 paints background, like :func:`erase`).
    plane : {None, "axial", "coronal", "sagittal"}
        ``None`` paints a ball; a plane paints a disc in the one slice of that
        orientation (index plane k, j or i) nearest the centre.
    locked : list of int
        Labels the brush must not paint over.
    over : list of int, optional
        Paint only voxels that hold one of these labels ("draw over" mode:
        ``over=[1]`` with ``label=2`` gives the label-1 voxels in the brush to
        label 2 and leaves background alone). Default: every voxel not locked.

    Returns
    -------
    SimpleITK.Image

    Examples
    --------
    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> lab = array_to_image(np.zeros((5, 5, 5), np.uint8))
    >>> int(image_to_array(paint(lab, (2, 2, 2), 1.0, label=3)).sum())  # 7 voxels of value 3
    21
    >>> int(image_to_array(paint(lab, (2, 2, 2), 1.0, label=1, plane="axial")).sum())
    5
    """
    g = check_labels(labels)
    value = check_label_value(label, allow_zero=True)
    if labels.GetPixelID() == sitk.sitkUInt8 and value > 255:
        raise ParameterError(f"label {value} does not fit a uint8 label image; cast it to uint16 first")
    c = _center(center_mm, g)
    r = check_radius(radius_mm, g)
    lk = _locked(locked)
    ov = None if over is None else [check_label_value(v, "over", allow_zero=True) for v in over]
    arr = label_array(labels)
    sl, m = ball_mask(g, c, r, plane=_plane(plane))
    if m.size:
        region = arr[sl]
        if lk:
            m = m & ~np.isin(region, lk)
        if ov is not None:
            m = m & np.isin(region, ov)
        region[m] = value
    return to_label_image(arr, labels, dtype=arr.dtype)


def erase(
    labels: sitk.Image,
    center_mm,
    radius_mm: float,
    *,
    label: int | None = None,
    plane: str | None = None,
) -> sitk.Image:
    """Set a ball (or a disc in one slice) to background.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    center_mm : (float, float, float)
        Eraser centre in world mm.
    radius_mm : float
        Eraser radius in mm.
    label : int, optional
        Erase only this label's voxels (default: any label).
    plane : {None, "axial", "coronal", "sagittal"}
        ``None``: a ball; else a disc in the one slice nearest the centre.

    Returns
    -------
    SimpleITK.Image

    Examples
    --------
    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> lab = array_to_image(np.ones((5, 5, 5), np.uint8))
    >>> int(image_to_array(erase(lab, (2, 2, 2), 1.0)).sum())
    118
    """
    g = check_labels(labels)
    c = _center(center_mm, g)
    r = check_radius(radius_mm, g)
    only = None if label is None else check_label_value(label)
    arr = label_array(labels)
    sl, m = ball_mask(g, c, r, plane=_plane(plane))
    if m.size:
        region = arr[sl]
        if only is not None:
            m = m & (region == only)
        region[m] = 0
    return to_label_image(arr, labels, dtype=arr.dtype)


def fill_polygon(
    labels: sitk.Image,
    slice_index: int,
    points,
    *,
    label: int,
    plane: str = "axial",
    locked: Sequence[int] = (),
) -> sitk.Image:
    """Fill a polygon drawn in one slice with ``label``.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    slice_index : int
        Index of the slice along the plane's normal (k for axial, j for
        coronal, i for sagittal).
    points : array_like, shape (n, 3)
        Polygon vertices in world mm (n >= 3); they are projected onto the
        slice. Voxels whose centres fall inside the polygon are filled.
    label : int
        Value to fill with.
    plane : {"axial", "coronal", "sagittal"}
        Slice orientation (index planes of the image).
    locked : list of int
        Labels not to paint over.

    Returns
    -------
    SimpleITK.Image

    Examples
    --------
    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> lab = array_to_image(np.zeros((3, 10, 10), np.uint8))
    >>> square = [(2, 2, 0), (6, 2, 0), (6, 6, 0), (2, 6, 0)]
    >>> out = image_to_array(fill_polygon(lab, 1, square, label=1))
    >>> int(out[1].sum()), int(out[0].sum())
    (25, 0)
    """
    from skimage.draw import polygon as draw_polygon

    g = check_labels(labels)
    value = check_label_value(label, allow_zero=True)
    if plane not in PLANE_AXIS:
        raise ParameterError(f"plane must be one of {sorted(PLANE_AXIS)}, got {plane!r}")
    ax = PLANE_AXIS[plane]
    n_ax = g.size[ax]
    if not isinstance(slice_index, (int, np.integer)) or isinstance(slice_index, bool) or not 0 <= slice_index < n_ax:
        raise ParameterError(f"slice_index must be an integer 0-{n_ax - 1} for the {plane} plane, got {slice_index!r}")
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 3 or not np.all(np.isfinite(pts)):
        raise ParameterError(f"points must be an (n, 3) array of world mm with n >= 3, got shape {pts.shape}")
    idx = world_to_index(g, pts)
    in_plane = [a for a in range(3) if a != ax]  # index axes (i, j, k) spanning the slice
    # rows/cols of the 2-D slice of the [z, y, x] array: the slower axis is the row
    row_ax, col_ax = in_plane[1], in_plane[0]
    rr, cc = draw_polygon(idx[:, row_ax], idx[:, col_ax], shape=(g.size[row_ax], g.size[col_ax]))
    arr = label_array(labels)
    np_ax = 2 - ax
    sl = [slice(None)] * 3
    sl[np_ax] = int(slice_index)
    plane2d = arr[tuple(sl)]  # view, axes ordered (row_ax, col_ax) in numpy order
    if rr.size:
        cur = plane2d[rr, cc]
        ok = ~np.isin(cur, _locked(locked)) if locked else np.ones(cur.shape, bool)
        plane2d[rr[ok], cc[ok]] = value
    return to_label_image(arr, labels, dtype=arr.dtype)


def _signed_distance_2d(mask: np.ndarray, h2) -> np.ndarray:
    inside = ndimage.distance_transform_edt(mask, sampling=h2)
    outside = ndimage.distance_transform_edt(~mask, sampling=h2)
    return np.where(mask, -inside, outside)


def interpolate_slices(labels: sitk.Image, label: int, *, axis=2) -> sitk.Image:
    """Fill the slices between edited slices of ``label`` by shape-based interpolation.

    Along ``axis``, every run of slices without ``label`` lying between two
    slices that hold it is filled from the two bounding slices: the in-plane
    signed distance maps (mm) of the two outlines are interpolated linearly
    and the negative part kept (shape-based interpolation). Only background
    voxels are filled.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    label : int
        The label to interpolate.
    axis : {0, 1, 2, "sagittal", "coronal", "axial"}
        Index axis the slices are stacked along (0 = x ... 2 = z; axial = 2).

    Returns
    -------
    SimpleITK.Image

    Examples
    --------
    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> a = np.zeros((5, 9, 9), np.uint8); a[0, 2:7, 2:7] = 1; a[4, 2:7, 2:7] = 1
    >>> out = image_to_array(interpolate_slices(array_to_image(a), 1))
    >>> [int(s.sum()) for s in out]
    [25, 25, 25, 25, 25]
    """
    g = check_labels(labels)
    lab = check_label_value(label)
    if isinstance(axis, str):
        if axis not in PLANE_AXIS:
            raise ParameterError(f"axis must be 0, 1, 2 or one of {sorted(PLANE_AXIS)}, got {axis!r}")
        axis = PLANE_AXIS[axis]
    if axis not in (0, 1, 2):
        raise ParameterError(f"axis must be 0 (x), 1 (y) or 2 (z), got {axis!r}")
    arr = label_array(labels)
    np_ax = 2 - axis
    m = np.moveaxis(arr == lab, np_ax, 0)
    out = np.moveaxis(arr, np_ax, 0)  # view into arr
    has = np.flatnonzero(m.reshape(m.shape[0], -1).any(axis=1))
    if has.size == 0:
        raise InputError(f"label {lab} is in no slice; paint it in at least two slices first")
    h = np.asarray(g.spacing[::-1], float)
    h2 = tuple(np.delete(h, np_ax))
    for k0, k1 in zip(has[:-1], has[1:]):
        if k1 - k0 < 2:
            continue
        d0 = _signed_distance_2d(m[k0], h2)
        d1 = _signed_distance_2d(m[k1], h2)
        for k in range(k0 + 1, k1):
            t = (k - k0) / (k1 - k0)
            fill = ((1 - t) * d0 + t * d1) < 0
            sl = out[k]
            sl[fill & (sl == 0)] = lab
    return to_label_image(arr, labels, dtype=arr.dtype)


def relabel(
    labels: sitk.Image,
    mapping: Mapping[int, int],
    *,
    at_mm=None,
    connectivity: int = 26,
) -> sitk.Image:
    """Change label values: ``mapping`` {old: new}; unlisted values are kept.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    mapping : dict of int to int
        Old value -> new value (0 removes a label).
    at_mm : (float, float, float), optional
        Relabel only the connected piece under this world point (which must
        hold one of the mapping's old labels): "give this piece to label k".
    connectivity : {6, 18, 26}
        Neighbourhood of the connected piece for ``at_mm``.

    Returns
    -------
    SimpleITK.Image

    Examples
    --------
    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> lab = array_to_image(np.array([[[1, 0, 1, 2]]], np.uint8))
    >>> image_to_array(relabel(lab, {1: 5})).ravel().tolist()
    [5, 0, 5, 2]
    >>> image_to_array(relabel(lab, {1: 5}, at_mm=(2, 0, 0))).ravel().tolist()
    [1, 0, 5, 2]
    """
    g = check_labels(labels)
    if not isinstance(mapping, Mapping) or not mapping:
        raise ParameterError(f"mapping must be a non-empty dict {{old: new}}, got {mapping!r}")
    mp = {check_label_value(k, "mapping key", allow_zero=False): check_label_value(v, "mapping value", allow_zero=True)
          for k, v in mapping.items()}
    arr = label_array(labels)
    if arr.dtype == np.uint8 and max(mp.values()) > 255:
        raise ParameterError("a new label value above 255 does not fit a uint8 label image; cast it to uint16 first")
    present = set(label_values(arr))
    missing = sorted(set(mp) - present)
    if missing:
        raise InputError(f"labels {missing} are not in the label image (it holds {sorted(present)})")
    if at_mm is not None:
        c = _center(at_mm, g, "at_mm")
        i, j, k = np.floor(world_to_index(g, c[None])[0] + 0.5).astype(int)
        old = int(arr[k, j, i])
        if old not in mp:
            raise InputError(
                f"the voxel at {tuple(c)} mm holds label {old}, not one of {sorted(mp)}; point at the piece to relabel"
            )
        comp, _ = ndimage.label(arr == old, structure=connectivity_structure(connectivity))
        arr[comp == comp[k, j, i]] = mp[old]
        return to_label_image(arr, labels, dtype=arr.dtype)
    lut = np.arange(int(arr.max()) + 1, dtype=arr.dtype)
    for k, v in mp.items():
        lut[k] = v
    return to_label_image(lut[arr], labels, dtype=arr.dtype)


def merge(labels: sitk.Image, sources: Sequence[int], *, into: int | None = None) -> sitk.Image:
    """Merge several labels into one.

    Parameters
    ----------
    labels : SimpleITK.Image
        uint8/uint16 label image.
    sources : list of int
        Labels to merge.
    into : int, optional
        Resulting label value; default the first of ``sources``.

    Returns
    -------
    SimpleITK.Image

    Examples
    --------
    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> lab = array_to_image(np.array([[[1, 2, 3]]], np.uint8))
    >>> image_to_array(merge(lab, [2, 3])).ravel().tolist()
    [1, 2, 2]
    """
    try:
        src = [check_label_value(v, "sources") for v in sources]
    except TypeError:
        raise ParameterError(f"sources must be a list of label values, got {sources!r}") from None
    if not src:
        raise ParameterError("sources is empty; give the labels to merge")
    target = src[0] if into is None else check_label_value(into, "into")
    return relabel(labels, {v: target for v in src})


# --------------------------------------------------------------------------- edit log

#: Operations that count as manual edits in an :class:`EditLog`.
MANUAL_EDITS = ("paint", "erase", "fill_polygon", "interpolate_slices", "relabel", "merge",
                "paint_in_range", "islands", "scissors")


def _registry():
    from . import cleanup, labels as labels_mod, snake, threshold, tools

    # name -> (function, input slot, output slot)
    return {
        "threshold_hu": (threshold.threshold_hu, "volume", "labels"),
        "intensity_region": (threshold.intensity_region, "volume", "speed"),
        "region_competition": (snake.region_competition, "speed", "labels"),
        "keep_largest_component": (cleanup.keep_largest_component, "labels", "labels"),
        "keep_components_touching": (cleanup.keep_components_touching, "labels", "labels"),
        "remove_islands": (cleanup.remove_islands, "labels", "labels"),
        "fill_holes": (cleanup.fill_holes, "labels", "labels"),
        "close": (cleanup.close, "labels", "labels"),
        "open": (cleanup.open, "labels", "labels"),
        "split_label": (labels_mod.split_label, "labels", "labels"),
        "paint": (paint, "labels", "labels"),
        "erase": (erase, "labels", "labels"),
        "fill_polygon": (fill_polygon, "labels", "labels"),
        "interpolate_slices": (interpolate_slices, "labels", "labels"),
        "relabel": (relabel, "labels", "labels"),
        "merge": (merge, "labels", "labels"),
        "paint_in_range": (tools.paint_in_range, "labels", "labels"),
        "islands": (tools.islands, "labels", "labels"),
        "scissors": (tools.scissors, "labels", "labels"),
    }


_NOT_REPLAYABLE = {"iter_callback", "max_time", "return_report"}
_IMAGE_PARAMS = {"initial", "speed"}  # image-valued parameters: recorded as a reference to a slot
_LOG_VOLUME = "volume"  # a keyword an operation reads the CT from (paint_in_range): the log passes its own


def _encode(v):
    if isinstance(v, Sphere):
        return {"__sphere__": v.to_dict()}
    if isinstance(v, sitk.Image):
        raise ParameterError("an edit log records parameters only; pass images through the log's slots")
    if isinstance(v, Mapping):
        return {"__dict__": [[_encode(k), _encode(x)] for k, x in v.items()]}
    if isinstance(v, (list, tuple)):
        return [_encode(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_encode(x) for x in v.tolist()]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise ParameterError(f"cannot record a parameter of type {type(v).__name__} in an edit log")


def _decode(v):
    if isinstance(v, dict):
        if "__sphere__" in v:
            return Sphere.from_dict(v["__sphere__"])
        if "__dict__" in v:
            return {_decode(k): _decode(x) for k, x in v["__dict__"]}
        if "__slot__" in v:
            return v  # resolved by the log
        return {k: _decode(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_decode(x) for x in v]
    return v


def _digest(volume: sitk.Image) -> str:
    arr = image_to_array(volume, copy=False)
    h = hashlib.sha256()
    h.update(str(arr.dtype).encode())
    h.update(str(arr.shape).encode())
    h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


class EditLog(UndoHistory):
    """A replayable record of a segmentation, from the raw CT to the labels.

    The log holds three slots: ``volume`` (the CT it was made on), ``speed``
    (the last speed image) and ``labels`` (the current label image). Each
    :meth:`apply` runs one operation on its input slot, stores the result in
    its output slot and records the operation's name and parameters. Every
    operation is also a method: ``log.paint(center_mm=..., radius_mm=...,
    label=...)`` is ``log.apply("paint", center_mm=..., ...)``.

    For ``region_competition`` and ``split_label`` the speed image and the
    current labels are taken from the slots: pass ``initial=True`` to start
    from the current labels, ``speed=True`` to give ``split_label`` the
    current speed image.

    Steps recorded in a ``with log.change("stroke"):`` block are one change
    that :meth:`undo` takes back and :meth:`redo` makes again (see
    :class:`ctkit.segment.history.UndoHistory`).

    Parameters
    ----------
    volume : SimpleITK.Image
        The CT volume (HU) the segmentation starts from.
    names : dict of int to str, optional
        Names of the labels the log produces (stored with it).

    Examples
    --------
    >>> import numpy as np, SimpleITK as sitk
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> vol = array_to_image(np.where(np.arange(1000).reshape(10, 10, 10) % 10 < 5, 500, -500).astype(np.int16))
    >>> log = EditLog(vol)
    >>> lab = log.threshold_hu(lower=0)
    >>> lab = log.erase(center_mm=(2, 5, 5), radius_mm=1.5)
    >>> log.n_edits, [s["op"] for s in log.steps]
    (1, ['threshold_hu', 'erase'])
    >>> again = EditLog.from_dict(log.to_dict()).replay(vol)
    >>> bool((image_to_array(again) == image_to_array(lab)).all())
    True
    """

    FORMAT = "ctkit-edit-log"
    VERSION = 1

    def __init__(self, volume: sitk.Image, *, names: Mapping[int, str] | None = None):
        g = check_image(volume, "volume")
        self._volume = volume
        self._grid = {
            "size": list(g.size),
            "spacing": list(g.spacing),
            "origin": list(g.origin),
            "direction": list(g.direction),
        }
        self._sha = _digest(volume)
        self.names = {int(k): str(v) for k, v in (names or {}).items()}
        self.steps: list[dict] = []
        self.speed: sitk.Image | None = None
        self.labels: sitk.Image | None = None

    # -- recording
    @property
    def volume(self) -> sitk.Image:
        """The CT volume the log works on."""
        return self._volume

    @property
    def n_edits(self) -> int:
        """Number of manual edits (see :data:`MANUAL_EDITS`) in the log."""
        return sum(1 for s in self.steps if s["op"] in MANUAL_EDITS)

    def __len__(self) -> int:
        return len(self.steps)

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        if name in _registry():
            def op(**params):
                return self.apply(name, **params)

            op.__name__ = name
            op.__doc__ = f"Run :func:`ctkit.segment.{name}` on the log's slots and record it."
            return op
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    def _resolve(self, op: str, params: dict) -> dict:
        kw = dict(params)
        for key in _IMAGE_PARAMS & set(kw):
            ref = kw[key]
            if isinstance(ref, dict) and "__slot__" in ref:
                ref = ref["__slot__"]
            if ref is True or ref in ("labels", "speed"):
                slot = {True: "labels" if key == "initial" else "speed"}.get(ref, ref)
                value = getattr(self, slot)
                if value is None:
                    raise InputError(f"step {op!r} uses the current {slot}, but there are none yet")
                kw[key] = value
            elif ref is None or ref is False:
                kw.pop(key)
            else:
                raise ParameterError(f"{op}: {key} must be True (the log's current image) or None, got {ref!r}")
        return kw

    def apply(self, op: str, **params):
        """Run operation ``op`` on the log's slots, record it, and return its result.

        Parameters
        ----------
        op : str
            One of the names in :meth:`operations`.
        **params
            The operation's parameters (besides its image input), JSON-able
            values or Spheres; ``initial=True`` / ``speed=True`` refer to the
            current labels / speed image. A recorded step's parameters
            (``step["params"]`` of another log, as stored in its JSON) are
            accepted as they are: ``log.apply(step["op"], **step["params"])``.
        """
        reg = _registry()
        if op not in reg:
            raise ParameterError(f"unknown operation {op!r}; the log knows {sorted(reg)}")
        if _LOG_VOLUME in params:
            raise ParameterError(f"{op}: the log passes its own CT as {_LOG_VOLUME}; leave it out")
        bad = sorted(_NOT_REPLAYABLE & set(params))
        if bad:
            raise ParameterError(
                f"{op}: {bad} cannot be replayed (wall-clock limits and callbacks); record the step without them"
            )
        record = {}
        for k, v in params.items():
            if k in _IMAGE_PARAMS:
                if isinstance(v, sitk.Image):
                    raise ParameterError(f"{op}: pass {k}=True to use the log's current image, not an image")
                recorded = isinstance(v, Mapping) and "__slot__" in v
                record[k] = {"__slot__": ("labels" if k == "initial" else "speed")} if v is True or recorded else None
            else:
                record[k] = _encode(_decode(v))  # recorded values ({"__sphere__": ...}) come back as they were
        result = self._run(op, _decode(record))
        self.steps.append({"op": op, "params": record})
        return result

    def _run(self, op: str, params: dict):
        fn, src, dst = _registry()[op]
        data = self._volume if src == "volume" else getattr(self, src)
        if data is None:
            if src == "labels":
                data = to_label_image(np.zeros(geometry(self._volume).shape_zyx, np.uint8), self._volume)
            else:
                raise InputError(f"step {op!r} needs a {src} image; run intensity_region first")
        kw = self._resolve(op, params)
        if src != "volume" and _LOG_VOLUME in inspect.signature(fn).parameters:
            kw[_LOG_VOLUME] = self._volume
        result = fn(data, **kw)
        setattr(self, dst, result)
        return result

    @staticmethod
    def operations() -> list[str]:
        """Names of the operations a log can record."""
        return sorted(_registry())

    # -- persistence
    def to_dict(self) -> dict:
        """The log as plain data (JSON-ready)."""
        return {
            "format": self.FORMAT,
            "version": self.VERSION,
            "grid": self._grid,
            "volume_sha256": self._sha,
            "names": {str(k): v for k, v in sorted(self.names.items())},
            "n_edits": self.n_edits,
            "steps": self.steps,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the log as JSON (atomically); returns the path."""
        p = Path(path)
        text = json.dumps(self.to_dict(), indent=1, ensure_ascii=False)
        with atomic_path(p) as tmp:
            tmp.write_text(text + "\n", encoding="utf-8")
        return p

    @classmethod
    def from_dict(cls, d: Mapping, *, source: str = "the edit log") -> "_LoadedLog":
        """A log read back from :meth:`to_dict`'s data, ready to :meth:`replay`.

        The data are checked against the log's schema first
        (:func:`ctkit.segment.schema.check_edit_log`): an unknown operation or
        parameter, a missing parameter, a wrong type or version is an
        ``InputError`` naming the step and field. ``source`` names the log in
        messages (:meth:`load` passes its path).
        """
        check_edit_log(d, _registry(), version=cls.VERSION, source=source)
        return _LoadedLog(d)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "_LoadedLog":
        """Read a log written by :meth:`save`."""
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputError(f"{p}: no such edit log") from None
        except IsADirectoryError:
            raise InputError(f"{p}: is a folder; give the edit log's .json file") from None
        except UnicodeDecodeError:
            raise InputError(f"{p}: not a JSON edit log (not UTF-8 text)") from None
        except (OSError, ValueError) as exc:
            raise InputError(f"{p}: not a JSON edit log ({exc})") from None
        return cls.from_dict(d, source=str(p))


class _LoadedLog:
    """A recorded :class:`EditLog` read back from JSON."""

    def __init__(self, d: Mapping):
        self.grid = dict(d.get("grid", {}))
        self.volume_sha256 = d.get("volume_sha256")
        self.names = {int(k): v for k, v in dict(d.get("names", {})).items()}
        self.steps = [dict(op=s["op"], params=dict(s.get("params", {}))) for s in d["steps"]]

    @property
    def n_edits(self) -> int:
        """Number of manual edits in the log."""
        return sum(1 for s in self.steps if s["op"] in MANUAL_EDITS)

    def __len__(self) -> int:
        return len(self.steps)

    def replay(self, volume: sitk.Image, *, check_volume: bool = True, upto: int | None = None) -> sitk.Image:
        """Run the recorded steps on ``volume``; returns the final label image.

        Parameters
        ----------
        volume : SimpleITK.Image
            The CT the log was recorded on.
        check_volume : bool
            Refuse a volume whose grid or voxels differ from the recorded one.
        upto : int, optional
            Replay only the first ``upto`` steps.
        """
        g = check_image(volume, "volume")
        if check_volume:
            grid = {"size": list(g.size), "spacing": list(g.spacing), "origin": list(g.origin),
                    "direction": list(g.direction)}
            same = all(np.allclose(grid[k], self.grid.get(k, []), atol=1e-6) for k in grid) if self.grid else True
            if not same:
                raise InputError(
                    f"the volume's grid {grid} is not the one the edit log was recorded on ({self.grid}); "
                    "replay it on the original CT"
                )
            if self.volume_sha256 and _digest(volume) != self.volume_sha256:
                raise InputError(
                    "the volume's voxels differ from those the edit log was recorded on; replay it on the "
                    "original CT (or pass check_volume=False)"
                )
        log = EditLog(volume, names=self.names)
        steps = self.steps if upto is None else self.steps[:upto]
        for i, s in enumerate(steps):
            try:
                log._run(s["op"], _decode(s["params"]))
            except CTKitError as err:
                raise type(err)(f"edit log step {i} ({s['op']}): {err}") from None
            except (TypeError, ValueError, KeyError) as err:
                raise InputError(f"edit log step {i} ({s['op']}): its parameters do not fit the operation "
                                 f"({type(err).__name__}: {err}); fix the step in the log") from None
            log.steps.append(s)
        if log.labels is None:
            raise InputError("the edit log produced no label image (it has no labelling step)")
        return log.labels
