"""Grow from seeds: whole bones from a click in each, cut at their joints.

What 3D Slicer's Segment Editor "Grow from seeds" and ITK-SNAP's multi-label
snake are used for on real CT: one click (a :class:`~ctkit.segment.Sphere`)
in every bone wanted, and each comes back as one solid label (cortex and
low-density trabecular interior together) separated from its neighbours in
the joint space between them.

How it works
------------
1. **Bone, closed.** Voxels above ``lower_hu`` are bone. An adult vertebral
   body's trabecular interior lies at 70-200 HU, below any cortical threshold,
   so the body is a hollow shell there: holes are closed slice by slice in the
   axial, coronal and sagittal planes and in 3-D, keeping only filled voxels
   brighter than ``fill_hu`` (trabecular bone, not the fat or CSF of the
   spinal canal, which lies enclosed in every axial slice).
2. **Joint spaces.** Discs, facet, costovertebral and sacroiliac joints are
   thin dark sheets between two bright bone surfaces. Their signature is a
   large positive eigenvalue of the Hessian of the CT across the sheet
   (Descoteaux et al. 2006; Krcah et al. 2011 use the same measure to cut the
   femur from the pelvis): ``sheet = sigma^2 * lambda_max`` (HU) of the
   Gaussian-smoothed CT at ``joint_sigma_mm``, counted only where the CT is
   brighter on both sides across the sheet (a joint between two bones, not
   the outer face of one).
3. **Competition.** Every seed grows along the bone at once, through a
   shortest-path (Dijkstra) competition on the 26-neighbour voxel graph: an
   edge costs its length in mm times ``1 + joint_weight * max(sheet -
   joint_hu, 0) / 50``, so crossing a joint costs as much as tens of mm of
   bone, and a voxel goes to the label whose path to it is cheapest. The cut
   between two touching bones therefore falls in the joint between them.
4. **Facets.** At 2-3 mm voxels the facet joints between two vertebrae do
   not show (the articular processes' cortices blur into one bright contact),
   and the vertebra below takes the inferior articular processes of the one
   above by the shorter path through that contact. With ``facet_cut`` a plane
   is fitted to the middle of each disc between two consecutive seeded bones
   and continued through the posterior elements and sideways
   (:mod:`ctkit.segment.intervertebral`: beyond the disc it is lowered by
   ``facet_offset_mm``, the upper vertebra's inferior processes reaching down
   past it, and its normal leans halfway towards its neighbouring discs');
   the two labels' bone on it beyond the disc costs as much as a clear joint
   space (at a chain's end with a background seed beyond it, the background's
   bone too), and the competition runs once more. The joints themselves are
   oblique, near-sagittal: around the plane, the bone reached along the axis
   from one vertebra only (descending from the upper one's arch, ascending
   from the lower one's pedicles) is that vertebra's (``facet_overlap``).
5. **Background.** Bone that belongs to no seeded label must go somewhere:
   ``label=0`` spheres seed it explicitly; with ``auto_background`` the bone
   one step beyond each end of a chain of seeds (the next vertebra of a
   spine, extrapolated along the chain and snapped to the thickest bone
   there) and the bone more than ``reach_mm`` along the bone from every seed
   are background seeds too, so an unseeded neighbour is not swallowed (with
   ``body_reach`` and ``facet_cut``, each label's reach is a multiple of its
   discs' radius, between ``min_reach_mm`` and ``reach_mm``, and the
   competition runs again: a long bone leaving a vertebra, a rib, is its up to
   about half its reach, where the background coming back along it meets it). A
   chain end whose next bone lies beyond the scan's border gets no such seed;
   there (with ``facet_cut``) the next disc's plane is extrapolated one disc
   spacing beyond the end's last disc (:func:`~ctkit.segment.intervertebral.end_planes`)
   and the bone beyond it outside the end's body (the neighbour's processes
   reaching into the image, beyond the plane lowered by ``facet_offset_mm``)
   seeds the background, cut from the end bone by that plane as by a joint.
6. **Solid labels.** Each label's holes are filled as in 1; a label keeps its
   piece connected to its seeds.

Large, fine volumes are processed on a working grid of about
``work_spacing_mm`` (block means) and the labels carried back to every bone
voxel of the full grid, so time and memory follow the bone, not the scan:
the Hessian (slab by slab, :mod:`ctkit.segment.bonegraph`) and the shortest
paths (with no edge list, :mod:`ctkit.segment.geodesic`) are computed at the
bone voxels only. Peak memory is about three times the volume's ``nbytes``
(int16 CT) on a grid at the working spacing, less on finer ones.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import SimpleITK as sitk
from scipy import ndimage

from ..convert import Geometry, image_to_array, world_to_index
from .. import validate
from ..errors import Cancelled, CTKitWarning, InputError, ParameterError
from ._common import (
    Sphere,
    check_image,
    check_labels,
    check_same_grid,
    check_seeds,
    label_array,
    roi_box,
    to_label_image,
)
from .bonegraph import fill_slice_holes, sheetness, sheetness_at
from .geodesic import geodesic_labels
from .intervertebral import (
    DiscPlane, beyond_plane, chain_order, clear_of_body, disc_planes, end_planes, facet_overlap, plane_barrier,
    smooth_normals,
)

__all__ = ["grow_from_seeds", "GrowReport", "fill_slice_holes", "sheetness"]

_JOINT_SCALE_HU = 50.0
_AIR_HU = -300.0


@dataclass(frozen=True)
class GrowReport:
    """What :func:`grow_from_seeds` did.

    Attributes
    ----------
    volumes_mm3 : dict of int to float
        Volume of every grown label (mm^3).
    background_seeds_mm : tuple of (float, float, float)
        World positions (mm) of the background seeds placed automatically at
        the ends of the seed chain.
    far_background_voxels : int
        Bone voxels (working grid) more than ``reach_mm`` from every seed,
        taken as background.
    work_spacing_mm : (float, float, float)
        Spacing of the working grid, (x, y, z) mm.
    box_index : ((int, int, int), (int, int, int))
        The (x, y, z) index box of the volume the growth ran in (exclusive end).
    seconds : float
        Wall time.
    disc_planes : int
        Discs whose plane was continued through the facets (``facet_cut``).
    end_planes : int
        Chain ends cut by the scan's border whose unseeded neighbour's bone
        beyond the next disc's plane became background (``auto_background``
        with ``facet_cut``).
    reach_by_label_mm : dict of int to float
        The reach (mm along the bone) of every label set by ``body_reach``
        (labels not listed reached ``reach_mm``).
    stages : dict of str to float
        Seconds per stage.
    warnings : tuple of str
        Problems worth a look (a label that reached the edge of the box...).
    """

    volumes_mm3: dict
    background_seeds_mm: tuple
    far_background_voxels: int
    work_spacing_mm: tuple
    box_index: tuple
    seconds: float
    stages: dict = field(default_factory=dict)
    warnings: tuple = ()
    disc_planes: int = 0
    end_planes: int = 0
    reach_by_label_mm: dict = field(default_factory=dict)

    def summary(self) -> str:
        """A few lines for a notebook or a log."""
        vols = ", ".join(f"{k}: {v / 1000:.1f} cm3" for k, v in sorted(self.volumes_mm3.items()))
        lines = [f"grow_from_seeds: {len(self.volumes_mm3)} labels ({vols}) in {self.seconds:.2f} s"]
        if self.background_seeds_mm:
            lines.append("background seeds placed at " + ", ".join(
                "(" + ", ".join(f"{c:.1f}" for c in p) + ") mm" for p in self.background_seeds_mm))
        if self.disc_planes:
            lines.append(f"facets cut along {self.disc_planes} disc plane{'s' if self.disc_planes > 1 else ''}")
        if self.end_planes:
            lines.append(f"the bone beyond the next disc past {self.end_planes} chain end{'s' if self.end_planes > 1 else ''} "
                         "(an unseeded neighbour cut by the scan's border) is background")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


# --------------------------------------------------------------------------- building blocks

def _block_mean(arr: np.ndarray, f) -> np.ndarray:
    """Mean over f[0] x f[1] x f[2] blocks (the array is padded by edge values to a multiple)."""
    if all(int(x) == 1 for x in f):
        return np.asarray(arr, np.float32)
    shape = [int(math.ceil(s / x)) * x for s, x in zip(arr.shape, f)]
    if list(shape) != list(arr.shape):
        arr = np.pad(arr, [(0, S - s) for S, s in zip(shape, arr.shape)], mode="edge")
    a = arr.reshape(shape[0] // f[0], f[0], shape[1] // f[1], f[1], shape[2] // f[2], f[2])
    return a.mean(axis=(1, 3, 5), dtype=np.float32)


def _chain_ends(points: np.ndarray, bone: np.ndarray, h: np.ndarray) -> list[tuple[int, int, int]]:
    """Background seeds one step beyond each end of a chain of seed centres (work-grid indices).

    Each is the deepest bone voxel (distance to the bone's surface, computed in a box around the
    candidate ball) within half a step of the extrapolated position.
    """
    if len(points) < 2:
        return []
    mm = points * h
    centre = mm.mean(axis=0)
    axis = np.linalg.svd(mm - centre)[2][0]
    ordered = mm[np.argsort((mm - centre) @ axis)]
    shape = np.asarray(bone.shape)
    out = []
    for chain in (ordered, ordered[::-1]):
        step = chain[-1] - chain[-2]
        length = float(np.linalg.norm(step))
        if length == 0:
            continue
        straight = chain[-1] + step
        nxt = straight
        if len(chain) >= 3:
            # the chain's curvature, a second difference of clicked positions: a few mm of jitter in each
            # click moves it by more than that, so it may bend the step by at most a quarter of its length
            bend = step - (chain[-2] - chain[-3])
            nb = float(np.linalg.norm(bend))
            nxt = nxt + (bend if nb <= 0.25 * length else bend * (0.25 * length / nb))
        u = step / length
        extent = (shape - 1) * h
        if any(np.any(q < 0.25 * length) or np.any(q > extent - 0.25 * length) for q in (nxt, straight)):
            continue  # the next bone of the chain is not (well) inside the image
        r = 0.5 * length
        lo = np.maximum(np.floor((nxt - r) / h).astype(int), 0)
        hi = np.minimum(np.ceil((nxt + r) / h).astype(int) + 1, shape)
        if np.any(hi <= lo):
            continue
        grids = np.meshgrid(*[np.arange(a, b) * s for a, b, s in zip(lo, hi, h)], indexing="ij")
        pos = np.stack(grids, axis=-1)
        plo = np.maximum(lo - np.ceil(r / h).astype(int), 0)
        phi = np.minimum(hi + np.ceil(r / h).astype(int), shape)
        depth = ndimage.distance_transform_edt(bone[plo[0]:phi[0], plo[1]:phi[1], plo[2]:phi[2]], sampling=h)
        cand = depth[tuple(slice(a - p, b - p) for a, b, p in zip(lo, hi, plo))]
        del depth
        d2 = ((pos - nxt) ** 2).sum(-1)
        cand[d2 > r * r] = 0
        # beyond the end bone along the chain, never beside it (its own processes)
        cand[((pos - chain[-1]) @ u) < 0.6 * length] = 0
        if cand.max() <= 0:
            continue
        p = np.unravel_index(int(np.argmax(cand)), cand.shape)
        out.append(tuple(int(a + b) for a, b in zip(p, lo)))
    return out


class _WorkGrid:
    """A box of the volume, block-averaged by integer factors: index maps in both directions."""

    def __init__(self, g: Geometry, lo_xyz, hi_xyz, work_spacing_mm: float):
        self.g = g
        self.lo = np.asarray(lo_xyz, int)
        self.hi = np.asarray(hi_xyz, int)
        sp = np.asarray(g.spacing, float)
        self.f_xyz = np.maximum(1, np.floor(work_spacing_mm / sp + 1e-9).astype(int))
        self.f = tuple(int(v) for v in self.f_xyz[::-1])  # z, y, x
        self.h = (sp * self.f_xyz)[::-1]  # z, y, x mm
        self.fine_slices = tuple(slice(int(a), int(b)) for a, b in zip(self.lo[::-1], self.hi[::-1]))
        self.m = g.matrix * sp[None, :]

    def sphere_voxels(self, shape, sphere: Sphere) -> np.ndarray:
        """Work-grid voxels (flat indices) whose centres lie within the sphere."""
        c = world_to_index(self.g, np.asarray(sphere.center_mm)[None])[0]  # fine x, y, z index
        cw = (c - self.lo - (self.f_xyz - 1) / 2.0) / self.f_xyz  # work x, y, z index
        inv = np.linalg.inv(self.m * self.f_xyz[None, :])
        half = sphere.radius_mm * np.sqrt((inv ** 2).sum(axis=1)) + 1
        size = np.asarray(shape[::-1])
        lo = np.clip(np.floor(cw - half).astype(int), 0, size)
        hi = np.clip(np.ceil(cw + half).astype(int) + 1, 0, size)
        if np.any(hi <= lo):
            return np.zeros(0, np.int64)
        ii, jj, kk = np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij")
        idx = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1).astype(float)
        d = (idx - cw) @ (self.m * self.f_xyz[None, :]).T
        inside = (d ** 2).sum(axis=1) <= sphere.radius_mm ** 2
        if not inside.any():  # a sphere smaller than a work voxel: its nearest voxel
            inside = (d ** 2).sum(axis=1) == (d ** 2).sum(axis=1).min()
        sel = idx[inside].astype(int)
        return np.ravel_multi_index((sel[:, 2], sel[:, 1], sel[:, 0]), shape)

    def world_of(self, zyx) -> tuple[float, float, float]:
        k, j, i = zyx
        fine = self.lo + np.array([i, j, k]) * self.f_xyz + (self.f_xyz - 1) / 2.0
        w = np.asarray(self.g.origin) + self.m @ fine
        return tuple(round(float(v), 2) for v in w)


def _far_bone(nodes, shape, h, src_label, seed_flat, seed_lab, reach_of: dict, reach: float) -> np.ndarray:
    """Positions in ``nodes`` of the unseeded bone farther (along the bone) than its reach from every seed.

    A seed of label k reaches ``reach_of.get(k, reach)`` mm (at most ``reach``): it starts with a head
    start of ``reach`` minus that, so one shortest-path run answers for every label.
    """
    fg = seed_lab > 0
    start = np.array([reach - min(reach_of.get(int(k), reach), reach) for k in seed_lab[fg]], float)
    lim = reach * 1.0001
    reach_d, _ = geodesic_labels(nodes, shape, h, seed_flat[fg], np.ones(int(fg.sum()), np.int32), limit=lim,
                                 source_dist=start)
    far = np.flatnonzero(~(reach_d <= lim))
    del reach_d
    return far[src_label.ravel()[nodes[far]] == 0]


def _label_box(coarse: np.ndarray, f, fine_shape) -> tuple | None:
    """Fine-grid slices (of the growth box) around every labelled work voxel and its carry-back; None if none."""
    if not coarse.any():
        return None
    out = []
    for a in range(3):
        nz = np.flatnonzero(coarse.any(axis=tuple(b for b in range(3) if b != a)))
        lo = max(int(nz[0]) * f[a] - max(f) - 1, 0)  # the carry-back dilates up to max(f) fine voxels
        hi = min((int(nz[-1]) + 1) * f[a] + max(f) + 1, int(fine_shape[a]))
        out.append(slice(lo, hi))
    return tuple(out)


def _box(g: Geometry, seeds, painted_idx, roi, reach_mm: float):
    """(x, y, z) index box: seeds and painted voxels +- reach, within roi and the image."""
    size = np.asarray(g.size)
    if roi is not None:
        rlo, rhi = roi_box(roi, g)
    else:
        rlo, rhi = np.zeros(3, int), size.copy()
    pts = [world_to_index(g, np.asarray(s.center_mm)[None])[0] for s in seeds]
    if painted_idx is not None:
        pts += [painted_idx.min(axis=0), painted_idx.max(axis=0)]
    pts = np.asarray(pts, float)
    reach_idx = reach_mm / np.asarray(g.spacing)
    lo = np.floor(pts.min(axis=0) - reach_idx).astype(int)
    hi = np.ceil(pts.max(axis=0) + reach_idx).astype(int) + 1
    lo = np.maximum(lo, rlo)
    hi = np.minimum(hi, rhi)
    return lo, hi, rlo, rhi


# --------------------------------------------------------------------------- main entry

def grow_from_seeds(
    volume: sitk.Image,
    seeds: Sequence[Sphere] = (),
    *,
    initial: sitk.Image | None = None,
    locked: Sequence[int] | None = None,
    roi=None,
    lower_hu: float = 130.0,
    fill_hu: float = 40.0,
    joint_sigma_mm: float = 3.0,
    joint_weight: float = 4.0,
    joint_hu: float = 30.0,
    reach_mm: float = 100.0,
    auto_background: bool = True,
    work_spacing_mm: float = 2.0,
    facet_cut: bool = True,
    facet_offset_mm: float = 3.0,
    body_reach: float | None = 4.5,
    min_reach_mm: float = 80.0,
    progress: Callable[[float, str], object] | None = None,
    return_report: bool = False,
):
    """Grow every seeded bone to a solid label, cut from its neighbours at the joints.

    Parameters
    ----------
    volume : SimpleITK.Image
        CT in Hounsfield units.
    seeds : list of Sphere
        ``Sphere(center_mm, radius_mm, label=k)`` in world mm, several per
        label allowed; ``label=0`` spheres seed the background.
    initial : SimpleITK.Image, optional
        Painted label image on the volume's grid: its nonzero voxels are seeds
        of their label (0 stays unpainted).
    locked : list of int, optional
        Labels of ``initial`` kept exactly as painted: the growth never enters
        them. Default none.
    roi : ((x0, y0, z0), (x1, y1, z1)), optional
        World box (mm) the growth stays in.
    lower_hu : float
        Bone threshold (HU) for cortex and dense bone (default 130: the
        partial-volume boundary of cortex at 1-3 mm voxels).
    fill_hu : float
        Enclosed voxels brighter than this (HU) join the bone: the trabecular
        interior (70-200 HU in adults), not fat or CSF.
    joint_sigma_mm : float
        Scale (mm) of the joint-space (dark sheet) detector.
    joint_weight : float
        How much a joint space costs to cross (0: no joint term, the cut
        between two seeds falls halfway along the bone).
    joint_hu : float
        Sheetness (HU) below which bone is not treated as joint.
    reach_mm : float
        Bone farther than this (mm, along the bone) from every seed is
        background; it also bounds the box the growth runs in.
    auto_background : bool
        Place background seeds one step beyond each end of a chain of seeds
        (see the module notes) and on bone beyond ``reach_mm``; at an end cut
        by the scan's border, on the bone beyond the next disc's extrapolated
        plane (with ``facet_cut``).
    work_spacing_mm : float
        Finer volumes are block-averaged (by whole voxels) to about this
        spacing for the competition (on a 512 x 512 x 157 CT of 0.6-0.7 mm
        voxels: about 4 s and twice the volume's memory on 2 cores); labels
        are carried back to every full-resolution voxel. A joint space much thinner than this
        loses contrast: lower it for fine scans of tight joints (time and
        memory grow as its inverse cube).
    facet_cut : bool
        Continue the plane of each disc between consecutive seeded bones
        through their posterior elements as a joint, and give the bone of
        each facet overlap to the vertebra it runs from along the axis (see
        the notes): facet joints do not show at 2-3 mm voxels.
    facet_offset_mm : float
        Beyond its disc the cut lies this far (mm) below the disc's plane,
        towards the lower bone: a vertebra's inferior articular processes
        and laminae reach down behind the superior articular processes of
        the one below, past its disc (default 3 mm, see the module notes;
        0 continues the disc's plane itself).
    body_reach : float or None
        With ``auto_background`` and ``facet_cut``, each label of the chain
        reaches ``body_reach`` times its body's radius (mm, the mean radius
        of the cuts through its discs) along the bone, kept between
        ``min_reach_mm`` and ``reach_mm``, instead of ``reach_mm``: a smaller
        vertebra's processes end closer to its body, and the ribs leaving a
        thoracic vertebra (whose heads the growth takes up to about half the
        reach from the seed, where the far background meets it) are cut
        closer to it. Labels with no disc keep ``reach_mm``. ``None``:
        ``reach_mm`` for every label. Default 4.5, with ``min_reach_mm`` 80:
        chosen by a sweep on the development CT of
        :func:`ctkit.data.lumbar_ct` (3 mm voxels; disc radii 18-22 mm),
        where T12 keeps the heads of the 12th ribs at a reach of 100 mm (Dice
        0.909, surface distance 1.19 mm, volume 1.10) and comes to 0.920,
        0.88 mm, 1.07; ``body_reach`` 4.2, 4.5, 4.7 and 5.0 with no lower
        bound give T12 0.85, 0.88, 0.93 and 1.00 mm, L1-L5 unchanged, but with
        seeds moved 3-6 mm a disc's radius varies from 12 to 22 mm and 4.2
        drops T12 to Dice 0.68 in one trial (the far background enters its
        body): the lower bound of 80 mm keeps every trial at or above its
        value at a fixed reach of 100 mm.
    min_reach_mm : float
        Lower bound (mm) of the reach set by ``body_reach`` (``reach_mm``
        wins when smaller: it is always the largest reach).
    progress : callable, optional
        ``progress(fraction, message)``; returning ``False`` stops with
        :class:`ctkit.errors.Cancelled`.
    return_report : bool
        Also return a :class:`GrowReport`.

    Returns
    -------
    SimpleITK.Image or (SimpleITK.Image, GrowReport)
        uint8 label image on the volume's grid (uint16 when ``initial`` is):
        every seeded label a solid bone, locked labels as painted, 0 elsewhere.

    Raises
    ------
    ctkit.errors.ParameterError
        Bad parameters, no labelled seed, a seed outside the image or the
        roi, two labels seeded at the same voxel.
    ctkit.errors.InputError
        A seed in air, an roi with no bone, ``initial`` on another grid.
    ctkit.errors.Cancelled
        ``progress`` returned ``False``.

    Warns
    -----
    ctkit.errors.CTKitWarning
        A seed in soft tissue (no bone within its sphere: it seeds nothing; a
        contrast-filled vessel above ``lower_hu`` does compete).
        A label that reached the edge of the growth box (``reach_mm`` or the
        roi cut it: it may be incomplete or a leak).

    Examples
    --------
    Two touching blocks of "bone" (400 HU) with a joint space (150 HU) at
    x = 17, seeded off-centre: the cut falls in the joint, not halfway.

    >>> import numpy as np
    >>> from ctkit.convert import array_to_image, image_to_array
    >>> a = np.full((20, 12, 30), -100, np.int16); a[4:16, 3:9, 3:27] = 400; a[4:16, 3:9, 17] = 150
    >>> seeds = [Sphere((6.0, 6.0, 10.0), 2.0, 1), Sphere((24.0, 6.0, 10.0), 2.0, 2)]
    >>> lab = image_to_array(grow_from_seeds(array_to_image(a), seeds, joint_sigma_mm=1.0, work_spacing_mm=1.0))
    >>> lab[10, 6, 13:20].tolist()
    [1, 1, 1, 1, 2, 2, 2]
    >>> lab = image_to_array(grow_from_seeds(array_to_image(a), seeds, joint_weight=0.0, work_spacing_mm=1.0))
    >>> lab[10, 6, 13:20].tolist()
    [1, 1, 2, 2, 2, 2, 2]
    """
    t_start = time.perf_counter()
    stages: dict[str, float] = {}
    g = check_image(volume, "volume")
    lower = validate.finite(lower_hu, "lower_hu", unit="HU")
    fill_lo = validate.finite(fill_hu, "fill_hu", unit="HU")
    if fill_lo > lower:
        raise ParameterError(f"fill_hu ({fill_lo:g}) must not exceed lower_hu ({lower:g}): the interior fill "
                             "takes voxels darker than the bone threshold")
    sigma = validate.positive(joint_sigma_mm, "joint_sigma_mm", unit="mm")
    weight = validate.non_negative(joint_weight, "joint_weight")
    jhu = validate.finite(joint_hu, "joint_hu", unit="HU")
    reach = validate.positive(reach_mm, "reach_mm", unit="mm")
    work = validate.positive(work_spacing_mm, "work_spacing_mm", unit="mm")
    if body_reach is not None:
        body_reach = validate.positive(body_reach, "body_reach")
    min_reach = validate.positive(min_reach_mm, "min_reach_mm", unit="mm")
    facet_drop = validate.finite(facet_offset_mm, "facet_offset_mm", unit="mm")
    seeds = check_seeds(seeds, g, allow_background=True, allow_empty=initial is not None)

    def report_progress(fraction: float, message: str) -> None:
        if progress is not None and progress(float(fraction), message) is False:
            raise Cancelled(f"grow_from_seeds cancelled by the progress callback ({message})")

    report_progress(0.0, "checking seeds")
    painted = painted_idx = None
    locked_set: set[int] = set()
    out_dtype = np.uint8
    if initial is not None:
        check_labels(initial, "initial")
        check_same_grid(volume, initial, "volume", "initial")
        painted = label_array(initial)
        out_dtype = painted.dtype
        nz = np.argwhere(painted > 0)
        if nz.size:
            painted_idx = nz[:, ::-1]
        locked_set = set() if locked is None else {int(v) for v in locked}
        present = set(np.unique(painted).tolist()) - {0}
        missing = locked_set - present
        if missing:
            raise ParameterError(f"locked labels {sorted(missing)} are not in initial (it holds {sorted(present)})")
    elif locked:
        raise ParameterError("locked names labels of initial, but no initial label image was given")
    labelled = {s.label for s in seeds if s.label > 0}
    if painted is not None:
        labelled |= set(np.unique(painted).tolist()) - {0} - locked_set
    if not labelled:
        raise ParameterError(
            "no labelled seed: give at least one Sphere(center_mm, radius_mm, label>=1) in a bone "
            "(label 0 spheres only mark the background)"
        )
    if not seeds and painted_idx is None:
        raise ParameterError("initial holds no painted voxel and no seeds were given: nothing to grow from")

    lo, hi, rlo, rhi = _box(g, seeds, painted_idx, roi, reach)
    for i, s in enumerate(seeds):
        c = world_to_index(g, np.asarray(s.center_mm)[None])[0]
        if np.any(c < rlo - 0.5) or np.any(c > rhi - 0.5):
            raise ParameterError(f"seeds[{i}] centre {s.center_mm} mm lies outside the roi {roi!r}; move it or "
                                 "enlarge the roi")
    grid = _WorkGrid(g, lo, hi, work)

    # -- work grid
    t0 = time.perf_counter()
    fine = image_to_array(volume, copy=False)[grid.fine_slices]
    hu = fine if grid.f == (1, 1, 1) else _block_mean(fine, grid.f)  # the volume's own voxels when fine enough
    if hu.dtype.kind == "f" and not np.all(np.isfinite(hu)):
        raise InputError("the volume holds NaN or infinite voxels inside the growth box; clean the CT first")
    raw = hu > lower
    if not raw.any():
        raise InputError(
            f"no voxel above lower_hu = {lower:g} HU in the growth box (roi {roi!r}): there is no bone to grow "
            "in; check the roi, or lower lower_hu"
        )
    bone = fill_slice_holes(raw, hu, min_value=fill_lo)
    del raw
    stages["bone"] = time.perf_counter() - t0
    report_progress(0.15, "bone and its interior")

    # -- sources: seed spheres, painted voxels
    K_BG = 0
    top = max(labelled | {int(s.label) for s in seeds})
    src_label = np.zeros(hu.shape, np.int8 if top <= 127 else np.int32)  # 0 none, -1 background, k label
    lock_mask = None
    seed_centres = {}
    for i, s in enumerate(seeds):
        vox = grid.sphere_voxels(hu.shape, s)
        if s.label > 0:
            # a seed says its voxels are that bone: those brighter than soft tissue (halfway from fill_hu
            # to lower_hu, i.e. trabecular bone) join it, e.g. a body's hollow interior at the image's edge
            bone.ravel()[vox[hu[np.unravel_index(vox, hu.shape)] > 0.5 * (fill_lo + lower)]] = True
        in_bone = vox[bone.ravel()[vox]]
        if in_bone.size == 0:
            if s.label == K_BG:
                continue  # a background seed off the bone changes nothing
            cval = float(hu[np.unravel_index(vox, hu.shape)].mean()) if vox.size else float("nan")
            where = f"seeds[{i}] (label {s.label}) at {s.center_mm} mm, radius {s.radius_mm:g} mm,"
            if not cval >= _AIR_HU:
                raise InputError(
                    f"{where} lies in air ({cval:.0f} HU): there is no bone to grow from. Move the seed into the "
                    "bone (ctkit.convert.index_to_world converts a voxel index to mm)"
                )
            warnings.warn(
                f"{where} holds no bone (the CT there averages {cval:.0f} HU, below lower_hu = {lower:g} HU: soft "
                "tissue) and seeds nothing; move it into the bone or lower lower_hu",
                CTKitWarning,
                stacklevel=2,
            )
            continue
        want = -1 if s.label == K_BG else s.label
        prev = src_label.ravel()[in_bone]
        clash = (prev != 0) & (prev != want)
        if clash.any():
            other = int(prev[clash][0])
            raise ParameterError(
                f"seeds[{i}] (label {s.label}) overlaps a seed of label {0 if other == -1 else other} at the "
                "same voxels; two labels cannot start from one voxel: move or shrink one of them"
            )
        src_label.ravel()[in_bone] = want
        if s.label > 0:
            seed_centres.setdefault(s.label, []).append(np.unravel_index(int(in_bone[in_bone.size // 2]), hu.shape))
    if painted is not None:
        pblock = painted[grid.fine_slices]
        if any(v > 1 for v in grid.f):
            pblock = pblock[tuple(slice(x // 2, None, x) for x in grid.f)]
            pad = [(0, S - s) for S, s in zip(hu.shape, pblock.shape)]
            pblock = np.pad(pblock, pad, mode="edge")[: hu.shape[0], : hu.shape[1], : hu.shape[2]]
        for v in np.unique(pblock):
            if v == 0:
                continue
            m = pblock == v
            if int(v) in locked_set:
                lock_mask = m if lock_mask is None else (lock_mask | m)
                continue
            clash = m & (src_label != 0) & (src_label != v)
            if clash.any():
                raise ParameterError(f"painted label {int(v)} of initial overlaps a seed sphere of another label; "
                                     "remove one of them")
            src_label[m] = v
            bone |= m
            seed_centres.setdefault(int(v), []).append(tuple(np.argwhere(m)[len(np.argwhere(m)) // 2]))
    if lock_mask is not None:
        bone &= ~lock_mask
        src_label[lock_mask] = 0

    # -- automatic background
    bg_world = []
    bg_ends: set[int] = set()  # labels with a background seed beyond them
    h = grid.h
    if auto_background:
        centres = np.array([np.mean(v, axis=0) for v in seed_centres.values()], float)
        keys = list(seed_centres)
        for p in _chain_ends(centres, bone, h):
            if src_label[p] == 0:
                src_label[p] = -1
                bg_world.append(grid.world_of(p))
                bg_ends.add(keys[int(np.argmin(((centres - np.asarray(p)) ** 2).sum(axis=1)))])

    # -- joint spaces and the competition
    t0 = time.perf_counter()
    report_progress(0.25, "joint spaces")
    sheet, _ = sheetness_at(hu, bone, h, sigma)  # at the bone voxels, in np.flatnonzero(bone) order
    node_cost = 1.0 + weight * np.maximum(sheet - jhu, 0.0) / _JOINT_SCALE_HU
    del sheet
    stages["joints"] = time.perf_counter() - t0
    report_progress(0.5, "competition")
    t0 = time.perf_counter()
    nodes = np.flatnonzero(bone)
    src_flat = np.flatnonzero(src_label.ravel()[nodes])
    src_lab = src_label.ravel()[nodes[src_flat]].astype(np.int32)
    n_far = 0
    seed_flat, seed_lab = src_flat, src_lab  # the seeds alone, before any far background
    if auto_background:
        far = _far_bone(nodes, bone.shape, h, src_label, seed_flat, seed_lab, {}, reach)
        n_far = int(far.size)
        src_flat = np.concatenate([seed_flat, far])
        src_lab = np.concatenate([seed_lab, np.full(far.size, -1, np.int32)])
    _dist, node_label = geodesic_labels(nodes, bone.shape, h, src_flat, src_lab, node_cost=node_cost)
    del _dist
    node_label[node_label < 0] = 0
    label_dtype = np.uint8 if max(labelled) <= 255 else np.uint16
    coarse = np.zeros(hu.shape, label_dtype)
    coarse.ravel()[nodes] = node_label
    planes = []
    reach_of: dict = {}
    end_bg = []  # end_planes whose far side became background
    if facet_cut and weight > 0 and len(seed_centres) >= 2:
        centres_mm = {k: np.mean(v, axis=0) * h for k, v in seed_centres.items()}
        planes = disc_planes(nodes, bone.shape, h, node_label, centres_mm)
        # the plane is a joint: as costly as a clear joint space (sheetness 200 HU above joint_hu)
        barrier = 1.0 + weight * 200.0 / _JOINT_SCALE_HU
        n_beyond = 0
        refar = False
        if auto_background and planes and body_reach is not None:
            # each label's reach in proportion to its body's size (the mean radius of its discs' cuts)
            radii = {}
            for pl in planes:
                for k in (pl.lower, pl.upper):
                    radii.setdefault(k, []).append(pl.radius_mm)
            reach_of = {int(k): float(min(reach, max(min_reach, body_reach * np.mean(v)))) for k, v in radii.items()}
            far = _far_bone(nodes, bone.shape, h, src_label, seed_flat, seed_lab, reach_of, reach)
            n_far = int(far.size)
            src_flat = np.concatenate([seed_flat, far])
            src_lab = np.concatenate([seed_lab, np.full(far.size, -1, np.int32)])
            refar = True
        if auto_background and planes:
            # a chain end with no background seed beyond it (the next bone cut by the scan's border): the bone
            # beyond the next disc's plane is that unseeded neighbour's, a background source cut off by that plane
            for ep in end_planes(planes, chain_order(centres_mm), skip=bg_ends):
                ep = clear_of_body(nodes, bone.shape, h, node_label, ep)
                extra = beyond_plane(nodes, bone.shape, h, node_label, ep, offset_mm=facet_drop)
                extra = extra[src_label.ravel()[nodes[extra]] == 0]
                if extra.size:
                    end_bg.append(ep)
                    n_beyond += int(extra.size)
                    src_flat = np.concatenate([src_flat, extra])
                    src_lab = np.concatenate([src_lab, np.full(extra.size, -1, np.int32)])
        smooth = smooth_normals(planes)  # through the facets each plane leans towards its neighbours (the column)
        raised = planes and plane_barrier(nodes, bone.shape, h, node_label, node_cost, smooth,
                                          barrier_cost=barrier, background_ends=bg_ends, offset_mm=facet_drop)
        # the end plane is a joint too, for the end bone's own voxels (the background beyond it stays cheap: a
        # rib leaving the end vertebra there keeps its way to the far background)
        own = [DiscPlane(ep.lower or ep.upper, ep.lower or ep.upper, ep.point, ep.normal, ep.radius_mm, 0)
               for ep in end_bg]
        raised = plane_barrier(nodes, bone.shape, h, node_label, node_cost, own, barrier_cost=barrier,
                               offset_mm=facet_drop) or raised
        if raised or n_beyond or refar:
            _dist, node_label = geodesic_labels(nodes, bone.shape, h, src_flat, src_lab, node_cost=node_cost)
            del _dist
            node_label[node_label < 0] = 0
            coarse.ravel()[nodes] = node_label
        if planes:  # the facet overlap's bone reached along the axis from one vertebra only is that vertebra's
            pos, lab_ = facet_overlap(nodes, bone.shape, h, node_label, smooth, centres_mm, offset_mm=facet_drop)
            free = src_label.ravel()[nodes[pos]] == 0  # seeds and painted voxels keep their label
            coarse.ravel()[nodes[pos[free]]] = lab_[free]
    del node_label, node_cost
    stages["competition"] = time.perf_counter() - t0
    report_progress(0.75, "solid labels")

    # -- back to the full grid, each label solid
    t0 = time.perf_counter()
    box_shape = np.asarray(fine.shape)
    result = np.zeros(fine.shape, out_dtype)
    volumes = {}
    warnings_out = []
    voxel_mm3 = float(np.prod(g.spacing))
    edge_is_image = [(grid.lo[::-1][a] == 0, grid.hi[::-1][a] == g.size[::-1][a]) for a in range(3)]
    sub = _label_box(coarse, grid.f, box_shape)  # fine voxels the labels can reach, in the growth box
    fine_arr = None if sub is None else fine[sub]  # the volume's own voxels (a view), compared in place
    if sub is not None and any(v > 1 for v in grid.f):
        cz, cy, cx = (slice(s_.start // fx, -(-s_.stop // fx)) for s_, fx in zip(sub, grid.f))
        up = coarse[cz, cy, cx]
        for ax, fx in enumerate(grid.f):
            up = np.repeat(up, fx, axis=ax)
        off = [s_.start - c_.start * fx for s_, c_, fx in zip(sub, (cz, cy, cx), grid.f)]
        up = up[off[0]: off[0] + fine_arr.shape[0], off[1]: off[1] + fine_arr.shape[1], off[2]: off[2] + fine_arr.shape[2]]
        fine_bone = fine_arr > lower
        lab_fine = np.where(fine_bone | (fine_arr > fill_lo), up, 0).astype(label_dtype)
        del up
        # fine bone voxels just outside their work voxel's label take their labelled neighbour's
        for _ in range(max(grid.f)):
            grown = ndimage.grey_dilation(lab_fine, size=3)
            take = fine_bone & (lab_fine == 0) & (grown > 0)
            if not take.any():
                break
            lab_fine[take] = grown[take]
        del grown, take, fine_bone
    elif sub is not None:
        lab_fine = coarse[sub]
    for k in sorted(labelled) if sub is not None else ():
        m = lab_fine == k
        if not m.any():
            continue
        nzs = [np.flatnonzero(m.any(axis=tuple(b for b in range(3) if b != a))) for a in range(3)]
        sl = tuple(slice(max(int(v[0]) - 1, 0), min(int(v[-1]) + 2, s_)) for v, s_ in zip(nzs, m.shape))
        block = result[sub][sl]
        filled = fill_slice_holes(m[sl], fine_arr[sl], min_value=fill_lo) & (block == 0)
        lbl, n = ndimage.label(filled, structure=np.ones((3, 3, 3), bool))
        if n > 1:  # one piece: fragments of the carry-back, bright specks inside a dark hole are not the bone
            sizes = np.bincount(lbl.ravel())
            sizes[0] = 0
            filled = lbl == int(np.argmax(sizes))
        del lbl
        block[filled] = k
        volumes[int(k)] = float(np.count_nonzero(filled)) * voxel_mm3
        for a in range(3):
            at_lo = nzs[a][0] + sub[a].start == 0 and not edge_is_image[a][0]
            at_hi = nzs[a][-1] + sub[a].start == box_shape[a] - 1 and not edge_is_image[a][1]
            if at_lo or at_hi:
                warnings_out.append(
                    f"label {k} reaches the edge of the growth box along {'zyx'[a]} (reach_mm = {reach:g} mm or the "
                    "roi cut it): it may be incomplete or a leak; check it, enlarge reach_mm or seed its neighbours"
                )
                break
    stages["labels"] = time.perf_counter() - t0

    out = np.zeros(g.size[::-1], out_dtype)
    out[grid.fine_slices] = result
    if painted is not None and locked_set:
        keep = np.isin(painted, list(locked_set))
        out[keep] = painted[keep]
    img = to_label_image(out, volume, dtype=out_dtype)
    for w in warnings_out:
        warnings.warn(w, CTKitWarning, stacklevel=2)
    report_progress(1.0, "done")
    if not return_report:
        return img
    rep = GrowReport(
        volumes_mm3=volumes,
        background_seeds_mm=tuple(bg_world),
        far_background_voxels=n_far,
        work_spacing_mm=tuple(float(v) for v in h[::-1]),
        box_index=(tuple(int(v) for v in grid.lo), tuple(int(v) for v in grid.hi)),
        seconds=time.perf_counter() - t_start,
        stages=stages,
        warnings=tuple(warnings_out),
        disc_planes=len(planes),
        end_planes=len(end_bg),
        reach_by_label_mm=reach_of,
    )
    return img, rep

