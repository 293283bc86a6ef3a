"""Checks and helpers shared by the segmentation modules (not public API)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from ..convert import Geometry, array_to_image, geometry, image_to_array, same_grid, world_to_index
from .. import validate
from ..errors import InputError, ParameterError

_LABEL_TYPES = {sitk.sitkUInt8: np.uint8, sitk.sitkUInt16: np.uint16}

#: Index axis (0 = x, 1 = y, 2 = z) normal to each named slice plane.
PLANE_AXIS = {"sagittal": 0, "coronal": 1, "axial": 2}


@dataclass(frozen=True)
class Sphere:
    """A seed bubble: a ball of ``radius_mm`` around ``center_mm`` (world mm).

    Parameters
    ----------
    center_mm : (float, float, float)
        Centre in world (x, y, z) mm.
    radius_mm : float
        Radius in mm; positive.
    label : int
        Label value the bubble starts (1-255); 0 marks a background seed
        (taken by :func:`~ctkit.segment.grow_from_seeds` only).

    Examples
    --------
    >>> Sphere((10.0, 0.0, 5.0), 2.0)
    Sphere(center_mm=(10.0, 0.0, 5.0), radius_mm=2.0, label=1)
    """

    center_mm: tuple[float, float, float]
    radius_mm: float
    label: int = 1

    def __post_init__(self):
        c = tuple(float(v) for v in np.asarray(self.center_mm, dtype=float).ravel())
        if len(c) != 3 or not all(math.isfinite(v) for v in c):
            raise ParameterError(f"Sphere center_mm must be three finite (x, y, z) mm values, got {self.center_mm!r}")
        r = validate.positive(self.radius_mm, "Sphere radius_mm", unit="mm", remedy="give the bubble a radius in mm")
        lab = int(self.label)
        if lab != self.label or not 0 <= lab <= 255:
            raise ParameterError(
                f"Sphere label must be an integer 1-255 (or 0 for a background seed), got {self.label!r}"
            )
        object.__setattr__(self, "center_mm", c)
        object.__setattr__(self, "radius_mm", r)
        object.__setattr__(self, "label", lab)

    def to_dict(self) -> dict:
        """Plain-data form (JSON-ready)."""
        return {"center_mm": list(self.center_mm), "radius_mm": self.radius_mm, "label": self.label}

    @classmethod
    def from_dict(cls, d: dict) -> "Sphere":
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(d["center_mm"]), d["radius_mm"], d.get("label", 1))


def roi_box(roi, g: Geometry):
    """Index box ((i0, j0, k0), (i1, j1, k1)) exclusive from a world box in mm (None: the whole volume)."""
    size = np.asarray(g.size)
    if roi is None:
        return np.zeros(3, int), size.copy()
    try:
        a = np.asarray(roi, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (2, 3) or not np.all(np.isfinite(a)):
        raise ParameterError(
            f"roi must be two world corners ((x0, y0, z0), (x1, y1, z1)) in mm, got {roi!r}"
        )
    lo_w, hi_w = np.minimum(a[0], a[1]), np.maximum(a[0], a[1])
    corners = np.array([[x, y, z] for x in (lo_w[0], hi_w[0]) for y in (lo_w[1], hi_w[1])
                        for z in (lo_w[2], hi_w[2])])
    idx = world_to_index(g, corners)
    lo = np.maximum(np.floor(idx.min(axis=0) + 0.5).astype(int), 0)
    hi = np.minimum(np.floor(idx.max(axis=0) + 0.5).astype(int) + 1, size)
    if np.any(hi - lo < 3):
        raise ParameterError(
            f"roi {roi!r} mm covers less than 3 voxels along some axis of the volume "
            f"(index box {lo.tolist()} to {hi.tolist()}); give a larger box inside the image"
        )
    return lo, hi


def check_image(image, name: str = "volume") -> Geometry:
    """Geometry of a 3-D SimpleITK image, or a ParameterError naming ``name``."""
    if not isinstance(image, sitk.Image):
        raise ParameterError(f"{name} must be a SimpleITK.Image, got {type(image).__name__}")
    if image.GetDimension() != 3:
        raise ParameterError(f"{name} must be a 3-D image, got {image.GetDimension()}-D")
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise ParameterError(f"{name} must have one value per voxel, got {image.GetNumberOfComponentsPerPixel()}")
    return geometry(image)


def check_labels(labels, name: str = "labels") -> Geometry:
    """Geometry of a uint8/uint16 label image, or a ParameterError."""
    g = check_image(labels, name)
    if labels.GetPixelID() not in _LABEL_TYPES:
        raise ParameterError(
            f"{name} must be a uint8 or uint16 label image, got {labels.GetPixelIDTypeAsString()}; "
            "cast it with SimpleITK.Cast(img, SimpleITK.sitkUInt8)"
        )
    return g


def check_same_grid(a, b, name_a: str, name_b: str) -> None:
    """InputError unless two images share size, spacing, origin and direction."""
    if not same_grid(a, b):
        ga, gb = geometry(a), geometry(b)
        raise InputError(
            f"{name_a} and {name_b} are on different grids (size {ga.size} vs {gb.size}, spacing "
            f"{ga.spacing} vs {gb.spacing}, origin {ga.origin} vs {gb.origin}); resample {name_b} onto "
            f"{name_a} (SimpleITK.Resample(img, reference, interpolator=sitkNearestNeighbor)) first"
        )


def label_array(labels) -> np.ndarray:
    """A writable copy of the label voxels [z, y, x]."""
    return image_to_array(labels)


def to_label_image(arr: np.ndarray, reference: sitk.Image, dtype=None) -> sitk.Image:
    """A label image from ``arr`` on ``reference``'s grid (uint8 unless values need uint16)."""
    if dtype is None:
        if arr.dtype in (np.uint8, np.uint16):
            dtype = arr.dtype
        else:
            dtype = np.uint8 if (arr.size == 0 or int(arr.max()) <= 255) else np.uint16
    return array_to_image(np.asarray(arr, dtype=dtype), reference=reference)


def check_label_value(value, name: str = "label", *, allow_zero: bool = False) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be an integer label value, got {value!r}") from None
    if v != value or v < (0 if allow_zero else 1) or v > 65535:
        lo = 0 if allow_zero else 1
        raise ParameterError(f"{name} must be an integer label value {lo}-65535, got {value!r}")
    return v


def check_point(point_mm, g: Geometry, name: str = "center_mm") -> np.ndarray:
    """Three finite world (x, y, z) mm values inside the volume, or a ParameterError naming ``name``."""
    try:
        c = np.asarray(point_mm, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be three finite (x, y, z) values in mm, got {point_mm!r}") from None
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ParameterError(f"{name} must be three finite (x, y, z) values in mm, got {point_mm!r}")
    idx = world_to_index(g, c[None])[0]
    if np.any(idx < -0.5) or np.any(idx > np.asarray(g.size) - 0.5):
        raise ParameterError(
            f"{name} {tuple(c)} mm lies outside the volume (continuous index {tuple(np.round(idx, 1))}, "
            f"size {g.size}); give a point inside the image"
        )
    return c


def check_radius(radius_mm, g: Geometry, name: str = "radius_mm", *, allow_zero: bool = False) -> float:
    """A radius in mm that is positive and no larger than the volume's extent."""
    r = (validate.non_negative if allow_zero else validate.positive)(radius_mm, name, unit="mm")
    extent = max((n - 1) * s for n, s in zip(g.size, g.spacing))
    diag = math.sqrt(sum(((n - 1) * s) ** 2 for n, s in zip(g.size, g.spacing)))
    if r > max(diag, extent):
        raise ParameterError(
            f"{name} = {r:g} mm is larger than the volume (extent {extent:.1f} mm, diagonal {diag:.1f} mm); "
            "give a radius in mm that fits in the image"
        )
    return r


def check_seeds(seeds, g: Geometry, *, allow_background: bool = False, allow_empty: bool = False) -> list[Sphere]:
    """Validate a list of Sphere seeds against the grid of the image.

    ``label=0`` (background) seeds are refused unless ``allow_background``.
    """
    if isinstance(seeds, Sphere):
        seeds = [seeds]
    try:
        seeds = list(seeds)
    except TypeError:
        raise ParameterError(f"seeds must be a list of Sphere(center_mm, radius_mm), got {type(seeds).__name__}") from None
    if not seeds and not allow_empty:
        raise ParameterError("seeds is empty: place at least one Sphere(center_mm, radius_mm) in the structure")
    out = []
    for i, s in enumerate(seeds):
        if not isinstance(s, Sphere):
            raise ParameterError(f"seeds[{i}] must be a Sphere(center_mm, radius_mm), got {s!r}")
        if s.label == 0 and not allow_background:
            raise ParameterError(
                f"seeds[{i}] has label 0, a background seed, which this function does not take; "
                "give it a label 1-255 (background seeds are for ctkit.segment.grow_from_seeds)"
            )
        check_radius(s.radius_mm, g, f"seeds[{i}].radius_mm")
        idx = world_to_index(g, np.asarray(s.center_mm)[None])[0]
        lo, hi = -0.5, np.asarray(g.size) - 0.5
        if np.any(idx < lo) or np.any(idx > hi):
            raise ParameterError(
                f"seeds[{i}] centre {s.center_mm} mm lies outside the volume (continuous index "
                f"{tuple(round(float(v), 1) for v in idx)}, size {g.size}); place it inside the image "
                "(ctkit.convert.index_to_world converts voxel indices to mm)"
            )
        out.append(s)
    return out


def ball_mask(g: Geometry, center_mm, radius_mm: float, *, plane: str | None = None, box=None):
    """Voxels whose centres lie within ``radius_mm`` of ``center_mm``.

    Returns ``(slices, mask)``: a [z, y, x] tuple of slices into the full
    array and the boolean mask over that block. With ``plane`` the ball is cut
    to the one slice (axial/coronal/sagittal index plane) nearest the centre.
    ``box`` optionally limits the block to ((i0, j0, k0), (i1, j1, k1)) (exclusive).
    """
    c = np.asarray(center_mm, dtype=float)
    cidx = world_to_index(g, c[None])[0]
    # Half-extent of the ball in index units along each axis (direction may rotate).
    m = g.matrix * np.asarray(g.spacing)[None, :]
    inv = np.linalg.inv(m)
    half = radius_mm * np.sqrt((inv ** 2).sum(axis=1))
    lo = np.floor(cidx - half).astype(int)
    hi = np.ceil(cidx + half).astype(int) + 1
    size = np.asarray(g.size)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, size)
    if box is not None:
        lo = np.maximum(lo, box[0])
        hi = np.minimum(hi, box[1])
    if plane is not None:
        ax = PLANE_AXIS[plane]
        k = int(np.floor(cidx[ax] + 0.5))
        lo[ax], hi[ax] = max(k, lo[ax]), min(k + 1, hi[ax])
    if np.any(hi <= lo):
        return (slice(0, 0),) * 3, np.zeros((0, 0, 0), bool)
    ii = np.arange(lo[0], hi[0])
    jj = np.arange(lo[1], hi[1])
    kk = np.arange(lo[2], hi[2])
    K, J, I = np.meshgrid(kk, jj, ii, indexing="ij")
    idx = np.stack([I.ravel(), J.ravel(), K.ravel()], axis=1).astype(float)
    d = (idx - cidx) @ m.T
    if plane is not None:
        # distance within the slice only: drop the component along the plane normal
        n = m[:, PLANE_AXIS[plane]] / np.linalg.norm(m[:, PLANE_AXIS[plane]])
        d = d - np.outer(d @ n, n)
    inside = (d ** 2).sum(axis=1) <= radius_mm ** 2 * (1 + 1e-9)
    sl = (slice(lo[2], hi[2]), slice(lo[1], hi[1]), slice(lo[0], hi[0]))
    return sl, inside.reshape(K.shape)


def connectivity_structure(connectivity) -> np.ndarray:
    """3x3x3 structuring element for 6 (faces), 18 or 26 (full) connectivity."""
    from scipy import ndimage

    rank = {6: 1, 18: 2, 26: 3}.get(connectivity)
    if rank is None:
        raise ParameterError(f"connectivity must be 6, 18 or 26 (neighbours of a voxel), got {connectivity!r}")
    return ndimage.generate_binary_structure(3, rank)


def label_values(arr: np.ndarray) -> list[int]:
    """Sorted nonzero label values present in ``arr``."""
    if arr.dtype == np.uint8:
        counts = np.bincount(arr.ravel(), minlength=256)
        return [int(v) for v in np.nonzero(counts)[0] if v != 0]
    vals = np.unique(arr)
    return [int(v) for v in vals if v != 0]


def bbox(mask: np.ndarray, margin: int = 0):
    """Slices [z, y, x] of the bounding box of ``mask`` grown by ``margin`` voxels, or None if empty."""
    if not mask.any():
        return None
    out = []
    for ax in range(3):
        other = tuple(a for a in range(3) if a != ax)
        nz = np.nonzero(mask.any(axis=other))[0]
        out.append(slice(max(0, int(nz[0]) - margin), min(mask.shape[ax], int(nz[-1]) + 1 + margin)))
    return tuple(out)
