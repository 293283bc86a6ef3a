"""grow_from_seeds: solid labels cut at the joints, on phantoms with known truth, and its errors."""

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage

from ctkit import data
from ctkit.convert import array_to_image
from ctkit.errors import Cancelled, CTKitWarning, InputError, ParameterError
from ctkit.segment import Sphere, fill_slice_holes, grow_from_seeds, sheetness


def _blocks(joint_hu=150):
    """Two 'bones' (400 HU) along x with a one-voxel joint space at x = 17, in -100 HU tissue."""
    a = np.full((20, 12, 30), -100, np.int16)
    a[4:16, 3:9, 3:27] = 400
    a[4:16, 3:9, 17] = joint_hu
    return array_to_image(a)


SEEDS = [Sphere((6.0, 6.0, 10.0), 2.0, 1), Sphere((24.0, 6.0, 10.0), 2.0, 2)]


def test_cut_falls_in_the_joint_not_halfway():
    lab = sitk.GetArrayFromImage(grow_from_seeds(_blocks(), SEEDS, joint_sigma_mm=1.0, work_spacing_mm=1.0))
    assert (lab[4:16, 3:9, 3:16] == 1).all() and (lab[5:15, 4:8, 16] == 1).all()  # up to the joint...
    assert (lab[4:16, 3:9, 18:27] == 2).all()  # ...and beyond it
    lab0 = sitk.GetArrayFromImage(grow_from_seeds(_blocks(), SEEDS, joint_weight=0.0, work_spacing_mm=1.0))
    assert (lab0[10, 6, 15:] != 1).all()  # without the joint term the cut is halfway between the seeds


def test_hollow_low_density_interior_is_filled():
    a = np.full((24, 24, 24), -50, np.int16)
    a[4:20, 4:20, 4:20] = 500          # cortex
    a[6:18, 6:18, 6:18] = 90           # trabecular interior, far below lower_hu
    lab = sitk.GetArrayFromImage(grow_from_seeds(array_to_image(a), [Sphere((5.0, 12.0, 12.0), 1.0, 3)]))
    assert (lab[4:20, 4:20, 4:20] == 3).all() and int((lab == 3).sum()) == 16 ** 3


def test_two_vertebrae_phantom_come_out_as_two_solid_labels():
    # facet joints one voxel apart, trabecular body 90-160 HU (hollow at the bone threshold)
    ph = data.two_vertebrae(spacing=(1.0, 1.0, 1.0), size=(62, 54, 56), trabecular_hu=(90.0, 160.0),
                            cortical_hu=(500.0, 800.0), facet_gap_mm=1.0, soft_tissue_hu=10.0)
    truth = sitk.GetArrayFromImage(ph.labels)
    seeds = []
    for k in (1, 2):  # a click in the middle of each body
        d = ndimage.distance_transform_edt(np.pad(truth == k, 1))[1:-1, 1:-1, 1:-1]
        z, y, x = np.unravel_index(np.argmax(d), d.shape)
        seeds.append(Sphere(ph.image.TransformIndexToPhysicalPoint((int(x), int(y), int(z))), 2.0, k))
    lab = sitk.GetArrayFromImage(grow_from_seeds(ph.image, seeds, lower_hu=300, work_spacing_mm=1.0))
    for k in (1, 2):
        a, b = lab == k, truth == k
        assert 2 * (a & b).sum() / (a.sum() + b.sum()) > 0.88
        assert (a & (truth == 3 - k)).sum() < 0.05 * b.sum()       # the neighbour stays out
        assert (a & (truth == 3)).sum() < 0.02 * (truth == 3).sum()  # so does the disc
        assert ndimage.label(a, np.ones((3, 3, 3)))[1] == 1           # one piece
        assert ndimage.binary_fill_holes(a).sum() - a.sum() < 0.005 * a.sum()  # solid


def test_background_seed_and_unseeded_neighbour():
    img = _blocks()
    lab = sitk.GetArrayFromImage(grow_from_seeds(img, [SEEDS[0], Sphere((24.0, 6.0, 10.0), 2.0, 0)],
                                                 joint_sigma_mm=1.0, work_spacing_mm=1.0))
    assert set(np.unique(lab)) == {0, 1} and (lab[4:16, 3:9, 18:27] == 0).all()


def test_painted_and_locked_labels():
    img = _blocks()
    painted = np.zeros((20, 12, 30), np.uint8)
    painted[8:12, 5:7, 22:25] = 2       # a painted seed of label 2
    painted[4:16, 3:9, 3:6] = 5         # a locked structure
    init = array_to_image(painted)
    lab = sitk.GetArrayFromImage(grow_from_seeds(img, [SEEDS[0]], initial=init, locked=[5], joint_sigma_mm=1.0,
                                             work_spacing_mm=1.0))
    assert (lab[4:16, 3:9, 3:6] == 5).all()
    assert (lab[4:16, 3:9, 6:16] == 1).all() and (lab[4:16, 3:9, 18:27] == 2).all()


def test_report_and_progress():
    seen = []
    lab, rep = grow_from_seeds(_blocks(), SEEDS, return_report=True, progress=lambda f, m: seen.append(f))
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)
    assert set(rep.volumes_mm3) == {1, 2} and sum(rep.volumes_mm3.values()) == 12 * 6 * 24
    assert "2 labels" in rep.summary()
    with pytest.raises(Cancelled):
        grow_from_seeds(_blocks(), SEEDS, progress=lambda f, m: f < 0.5)


def test_chain_end_gets_a_background_seed():
    # five bones in a row, four seeded: the fifth is background, not swallowed by the last seeded one
    a = np.full((12, 12, 64), -100, np.int16)
    for i in range(5):
        a[2:10, 2:10, 2 + 12 * i: 12 + 12 * i] = 400
        a[2:10, 2:10, 12 + 12 * i: 14 + 12 * i] = 160  # joints
    seeds = [Sphere((7.0 + 12 * i, 6.0, 6.0), 1.5, i + 1) for i in range(4)]
    lab, rep = grow_from_seeds(array_to_image(a), seeds, joint_sigma_mm=1.0, work_spacing_mm=1.0,
                               return_report=True)
    lab = sitk.GetArrayFromImage(lab)
    assert len(rep.background_seeds_mm) == 1 and rep.background_seeds_mm[0][0] > 50
    assert (lab[2:10, 2:10, 52:60] == 0).all()
    for i in range(4):
        assert (lab[2:10, 2:10, 3 + 12 * i: 11 + 12 * i] == i + 1).all()


def test_chain_end_cut_by_the_image_gets_no_background_seed_from_jittered_clicks():
    # the last bone runs out of the image (as T12 at the top of an abdominal scan); the clicks are a few
    # voxels off-centre, so their second difference bends the extrapolated step back into the last bone
    a = np.full((12, 12, 52), -100, np.int16)
    for i in range(3):
        a[2:10, 2:10, 2 + 12 * i: 12 + 12 * i] = 400
        a[2:10, 2:10, 12 + 12 * i: 14 + 12 * i] = 160  # joints
    a[2:10, 2:10, 38:] = 400
    seeds = [Sphere((x, 6.0, 6.0), 1.5, i + 1) for i, x in enumerate((7.0, 19.0, 34.0, 43.0))]
    lab, rep = grow_from_seeds(array_to_image(a), seeds, joint_sigma_mm=1.0, work_spacing_mm=1.0,
                               return_report=True)
    lab = sitk.GetArrayFromImage(lab)
    assert rep.background_seeds_mm == ()
    assert (lab[2:10, 2:10, 40:] == 4).all()  # the last bone, beyond its joint, is whole


@pytest.mark.parametrize(
    "seeds, kw, exc, match",
    [
        ([Sphere((100.0, 6.0, 10.0), 2.0, 1)], {}, ParameterError, "outside the volume"),
        ([Sphere((6.0, 6.0, 10.0), 2.0, 1), Sphere((6.5, 6.0, 10.0), 2.0, 2)], {}, ParameterError, "same voxels"),
        ([Sphere((1.0, 1.0, 1.0), 0.6, 1)], {"air": True}, InputError, "in air"),
        ([SEEDS[0]], {"roi": ((0, 0, 0), (2.5, 2.5, 2.5))}, ParameterError, "outside the roi"),
        ([Sphere((1.0, 1.0, 1.0), 0.6, 1)], {"roi": ((0, 0, 0), (2.5, 2.5, 2.5))}, InputError, "no bone"),
        ([Sphere((6.0, 6.0, 10.0), 2.0, 0)], {}, ParameterError, "no labelled seed"),
        ([], {}, ParameterError, "seeds is empty"),
        (["not a sphere"], {}, ParameterError, "Sphere"),
        (SEEDS, {"lower_hu": float("nan")}, ParameterError, "lower_hu"),
        (SEEDS, {"fill_hu": 500}, ParameterError, "fill_hu"),
        (SEEDS, {"reach_mm": 0}, ParameterError, "reach_mm"),
        (SEEDS, {"joint_weight": -1}, ParameterError, "joint_weight"),
        (SEEDS, {"locked": [3]}, ParameterError, "no initial"),
    ],
)
def test_bad_input(seeds, kw, exc, match):
    img = _blocks()
    if kw.pop("air", False):
        a = sitk.GetArrayFromImage(img)
        a[:3, :3, :3] = -1000
        img = array_to_image(a)
    with pytest.raises(exc, match=match):
        grow_from_seeds(img, seeds, **kw)


def test_bad_volume_and_initial():
    with pytest.raises(ParameterError, match="SimpleITK.Image"):
        grow_from_seeds(np.zeros((4, 4, 4)), SEEDS)
    other = array_to_image(np.zeros((20, 12, 30), np.uint8), spacing=(2, 2, 2))
    with pytest.raises(InputError, match="different grids"):
        grow_from_seeds(_blocks(), SEEDS, initial=other)


def test_seed_in_soft_tissue_warns_and_seeds_nothing():
    with pytest.warns(CTKitWarning, match="soft"):
        lab = grow_from_seeds(_blocks(), SEEDS + [Sphere((1.0, 1.0, 1.0), 0.6, 3)], joint_sigma_mm=1.0,
                              work_spacing_mm=1.0)
    assert 3 not in set(np.unique(sitk.GetArrayFromImage(lab)))


def test_building_blocks():
    ring = np.zeros((5, 7, 7), bool)
    ring[:, 1:6, 1:6] = True
    ring[:, 3, 3] = False
    vals = np.full(ring.shape, 100.0)
    assert fill_slice_holes(ring)[2, 3, 3]
    assert not fill_slice_holes(ring, vals - 90, min_value=40)[2, 3, 3]  # a dark hole (CSF) stays open
    v = np.full((9, 9, 9), 400.0, np.float32)
    v[:, :, 4] = 100.0
    s = sheetness(v, np.ones(v.shape, bool), (1.0, 1.0, 1.0), 1.0)
    assert s[4, 4, 4] > 50 and s[4, 4, 1] < 10


@pytest.mark.lumbar
def test_real_lumbar_ct_every_vertebra_separated():
    from ctkit.segment import dice, surface_distance

    ct, ref = data.lumbar_ct()
    seeds, names = data.lumbar_seeds()
    with pytest.warns(CTKitWarning, match="soft tissue"):  # this scan's aorta has no contrast: it seeds nothing
        lab = grow_from_seeds(ct, seeds)
    L, R = sitk.GetArrayFromImage(lab), sitk.GetArrayFromImage(ref)
    scores = []
    for k, name in names.items():
        if name not in data.TARGET_VERTEBRAE:
            continue
        a = array_to_image((L == k).astype(np.uint8), reference=ct)
        b = array_to_image((R == data.REFERENCE_LABELS[name]).astype(np.uint8), reference=ct)
        d, sd = dice(a, b), surface_distance(a, b).mean
        vol = (L == k).sum() / (R == data.REFERENCE_LABELS[name]).sum()
        scores.append(d)
        # measured 0.904-0.948 Dice, 0.59-0.91 mm, volume -1 % to +7 % (T12, with body_reach, keeps less of the
        # 12th ribs' heads; L5 at 1.20 mm before facet_overlap): a regression guard
        assert d > 0.88 and sd < 1.1 and 0.93 < vol < 1.15, (name, d, sd, vol)
    assert np.mean(scores) > 0.9


def test_geodesic_labels_is_dijkstra_on_the_26_neighbour_graph():
    from itertools import product

    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    from ctkit.segment.geodesic import geodesic_labels

    rng = np.random.default_rng(3)
    mask = rng.random((9, 10, 11)) < 0.6
    h = np.array([2.0, 1.0, 1.5])
    nodes = np.flatnonzero(mask)
    cost = 1.0 + 5.0 * rng.random(nodes.size)
    index = -np.ones(mask.size, int)
    index[nodes] = np.arange(nodes.size)
    index = index.reshape(mask.shape)
    rows, cols, w = [], [], []
    for d in product((-1, 0, 1), repeat=3):
        if d == (0, 0, 0):
            continue
        b = np.argwhere(mask) + d
        ok = np.all((b >= 0) & (b < mask.shape), axis=1)
        i = np.flatnonzero(ok)
        j = index[tuple(b[ok].T)]
        i, j = i[j >= 0], j[j >= 0]
        rows.append(i), cols.append(j), w.append(np.linalg.norm(np.array(d) * h) * 0.5 * (cost[i] + cost[j]))
    graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(nodes.size, nodes.size)).tocsr()
    src = np.array([0, nodes.size // 2, nodes.size - 1])
    ref, _, owner = dijkstra(graph, indices=src, min_only=True, return_predecessors=True)
    dist, lab = geodesic_labels(nodes, mask.shape, h, src, np.array([1, 2, 3]), node_cost=cost)
    finite = np.isfinite(ref)
    assert np.array_equal(np.isfinite(dist), finite)
    assert np.allclose(dist[finite], ref[finite], rtol=1e-6)
    # the label is that of a source at the shortest distance (ties may go either way)
    by_src = dijkstra(graph, indices=src)
    best = by_src[lab[finite] - 1, np.flatnonzero(finite)]
    assert np.allclose(best, ref[finite], rtol=1e-6)
    near, _ = geodesic_labels(nodes, mask.shape, h, src, np.array([1, 2, 3]), node_cost=cost, limit=5.0)
    assert np.allclose(near[ref <= 5.0], ref[ref <= 5.0]) and not np.isfinite(near[ref > 12.0]).any()
    start = np.array([0.0, 2.0, 7.0])  # a head start of the first sources
    ahead, _ = geodesic_labels(nodes, mask.shape, h, src, np.array([1, 2, 3]), node_cost=cost, source_dist=start)
    want = (by_src + start[:, None]).min(axis=0)
    assert np.allclose(ahead[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-6)


def _facet_phantom(contact_z: int = 14):
    """Two 'vertebrae' along z with a disc (50 HU) between the bodies and touching articular processes behind.

    The lower vertebra's superior processes rise to ``contact_z``, the upper one's inferior processes come
    down to it: bone against bone, no gap to see. The disc's middle plane is z = 14.
    """
    a = np.full((30, 26, 20), -100, np.int16)  # z, y (0 posterior), x
    a[2:12, 10:22, 4:16] = 400
    a[16:26, 10:22, 4:16] = 400
    a[12:16, 10:22, 4:16] = 50
    a[contact_z - 5:contact_z - 2, 4:10, 6:14] = 400  # pedicles of the lower vertebra
    a[23:26, 4:10, 6:14] = 400  # and of the upper one
    a[contact_z - 5:contact_z, 4:7, 6:14] = 400  # superior articular processes of the lower vertebra
    a[contact_z:23, 4:7, 6:14] = 400  # inferior articular processes of the upper vertebra
    return array_to_image(a)


def test_facet_contact_is_cut_along_the_disc_plane():
    seeds = [Sphere((10.0, 16.0, 7.0), 2.0, 1), Sphere((10.0, 16.0, 21.0), 2.0, 2)]
    kw = dict(work_spacing_mm=1.0, auto_background=False, facet_offset_mm=0.0)
    lab = sitk.GetArrayFromImage(grow_from_seeds(_facet_phantom(), seeds, **kw))
    assert (lab[9:14, 4:7, 6:14] == 1).all() and (lab[14:23, 4:7, 6:14] == 2).all()
    assert (lab[2:12, 10:22, 4:16] == 1).all() and (lab[16:26, 10:22, 4:16] == 2).all()
    # without the plane the lower vertebra takes the bottom of the upper one's processes (a shorter path)
    lab0 = sitk.GetArrayFromImage(grow_from_seeds(_facet_phantom(), seeds, facet_cut=False, **kw))
    assert (lab0[14:17, 4:7, 6:14] == 1).any()


def test_facet_contact_below_the_disc_is_cut_at_the_offset():
    # the upper vertebra's inferior processes reach 3 mm below the disc's middle plane (as in a lumbar spine)
    seeds = [Sphere((10.0, 16.0, 7.0), 2.0, 1), Sphere((10.0, 16.0, 21.0), 2.0, 2)]
    kw = dict(work_spacing_mm=1.0, auto_background=False)
    lab = sitk.GetArrayFromImage(grow_from_seeds(_facet_phantom(11), seeds, **kw))  # default offset 3 mm
    assert (lab[6:11, 4:7, 6:14] == 1).all() and (lab[11:23, 4:7, 6:14] == 2).all()
    assert (lab[2:12, 10:22, 4:16] == 1).all() and (lab[16:26, 10:22, 4:16] == 2).all()
    # the disc's plane itself gives the upper one's process tips below it to the lower vertebra
    lab0 = sitk.GetArrayFromImage(grow_from_seeds(_facet_phantom(11), seeds, facet_offset_mm=0.0, **kw))
    assert (lab0[11:14, 4:7, 6:14] == 1).any()


def test_plane_barrier_raises_the_planes_bone_beyond_the_disc_and_the_background_at_a_chain_end():
    from ctkit.segment.intervertebral import disc_planes, plane_barrier

    m = np.zeros((24, 30, 14), bool)  # z, y, x: two bodies (y 14-26) with a disc at z 10-12, an arch behind (y 2-6)
    m[2:10, 14:26, 2:12] = m[13:21, 14:26, 2:12] = True
    m[2:21, 2:6, 2:12] = True
    nodes = np.flatnonzero(m)
    z, y, _ = np.unravel_index(nodes, m.shape)
    label = np.where(z < 11.5, 1, 2)
    label[(y < 6) & (z < 4)] = 0  # background (beyond the chain's end) has taken the bottom of the arch
    centres = {1: np.array([6.0, 20, 7]), 2: np.array([17.0, 20, 7])}
    (plane,) = disc_planes(nodes, m.shape, (1.0, 1.0, 1.0), label, centres)
    assert abs(plane.point[0] - 11.0) < 0.6 and plane.normal[0] > 0.99
    on_plane = np.abs(z - plane.point[0]) <= 0.5
    for ends, raised_bg in ((set(), False), ({1}, True)):
        label_bg = label.copy()
        label_bg[(y < 6) & on_plane] = 0
        cost = np.ones(nodes.size)
        n = plane_barrier(nodes, m.shape, (1.0, 1.0, 1.0), label_bg, cost, [plane], barrier_cost=9.0,
                          background_ends=ends)
        arch = (y < 6) & on_plane
        assert n == np.count_nonzero(cost > 1) and (cost[~on_plane] == 1).all()
        assert (cost[arch] == 9.0).all() == raised_bg


def _spine_cut_by_the_image():
    """Three 'vertebrae' along z and the bottom of a fourth's articular processes at the image's top.

    Each vertebra: a body (z 2-12 + 14 i), a disc (50 HU) above it, pedicles behind and an articular column
    (y 4-7) from 3 mm below the middle of its lower disc to 3 mm below the middle of its upper one; the
    image ends at z = 44, in the disc above the third, so of the fourth only its column's bottom (z 39-44)
    is in the image, touching the third's column.
    """
    a = np.full((44, 26, 20), -100, np.int16)  # z, y (0 posterior), x
    for i in range(4):
        a[2 + 14 * i:12 + 14 * i, 10:22, 4:16] = 400
        a[12 + 14 * i:16 + 14 * i, 10:22, 4:16] = 50
        a[5 + 14 * i:8 + 14 * i, 4:10, 6:14] = 400
        a[max(14 * i - 3, 0):11 + 14 * i, 4:7, 6:14] = 400
    return array_to_image(a)


def test_chain_end_cut_by_the_image_leaves_the_unseeded_neighbours_processes_to_the_background():
    seeds = [Sphere((10.0, 16.0, 7.0 + 14 * i), 2.0, i + 1) for i in range(3)]
    kw = dict(work_spacing_mm=1.0, joint_sigma_mm=1.0)
    lab, rep = grow_from_seeds(_spine_cut_by_the_image(), seeds, return_report=True, **kw)
    lab = sitk.GetArrayFromImage(lab)
    assert rep.end_planes == 1 and rep.background_seeds_mm == () and "chain end" in rep.summary()
    # the next disc's middle, one spacing (14 mm) above z = 28: z = 42, the cut 3 mm below it
    assert (lab[39:44, 4:7, 6:14] == 0).all() and (lab[25:39, 4:7, 6:14] == 3).all()
    assert (lab[30:40, 10:22, 4:16] == 3).all()  # the end's body is whole
    lab0 = sitk.GetArrayFromImage(grow_from_seeds(_spine_cut_by_the_image(), seeds, auto_background=False, **kw))
    assert (lab0[39:44, 4:7, 6:14] == 3).all()  # without it the end vertebra takes them


def test_end_planes_and_clear_of_body():
    from ctkit.segment.intervertebral import DiscPlane, clear_of_body, end_planes

    n = np.array([1.0, 0, 0])
    a, b = DiscPlane(1, 2, np.array([10.0, 0, 0]), n, 20.0, 50), DiscPlane(2, 3, np.array([40.0, 0, 0]), n, 20.0, 50)
    assert [(p.lower, p.upper, float(p.point[0])) for p in end_planes([a, b], [1, 2, 3])] == [(0, 1, -20.0), (3, 0, 70.0)]
    assert [p.upper for p in end_planes([a, b], [1, 2, 3], skip={1})] == [0]
    # label 4 lies beyond the last plane: no plane is extrapolated past 3, which is not the chain's end
    assert [(p.lower, p.upper) for p in end_planes([a, b], [1, 2, 3, 4])] == [(0, 1)]
    assert end_planes([a], [1, 2]) == []
    # the extrapolated plane at z = 70 cuts label 3's body (up to z = 74 here): it moves to just beyond it
    m = np.zeros((80, 3, 3), bool); m[45:75] = True
    nodes = np.flatnonzero(m)
    top = clear_of_body(nodes, m.shape, (1.0, 1.0, 1.0), np.full(nodes.size, 3), end_planes([a, b], [1, 2, 3])[1])
    assert float(top.point[0]) == 74.5 and top.lower == 3 and top.upper == 0


def test_smooth_normals_lean_towards_the_neighbouring_discs():
    from ctkit.segment.intervertebral import DiscPlane, smooth_normals

    n0, n45 = np.array([1.0, 0, 0]), np.array([1.0, 1.0, 0]) / np.sqrt(2)
    chain = [DiscPlane(7, 1, np.zeros(3), n45, 20.0, 50), DiscPlane(1, 2, np.array([35.0, 0, 0]), n0, 20.0, 50),
             DiscPlane(3, 4, np.array([105.0, 0, 0]), n0, 20.0, 50)]  # 2-3 missing: the third has no neighbour
    first, second, third = smooth_normals(chain, 0.5)
    expect = (n45 + 0.5 * n0) / np.linalg.norm(n45 + 0.5 * n0)
    assert np.allclose(first.normal, expect) and abs(np.degrees(np.arccos(first.normal[0])) - 30.36) < 0.01  # 45 degrees -> 30
    assert np.allclose(second.normal, (n0 + 0.5 * n45) / np.linalg.norm(n0 + 0.5 * n45))
    assert np.allclose(third.normal, n0) and np.allclose(first.point, 0) and first.radius_mm == 20.0
    assert all(np.allclose(p.normal, q.normal) for p, q in zip(smooth_normals(chain, 0.0), chain))


def test_body_reach_cuts_a_long_rib_at_half_the_labels_reach_and_keeps_a_short_process():
    # two 'vertebrae' along z (2 mm voxels), the upper one with a thin rod 'rib' (4 x 4 mm, 120 mm long) leaving
    # its body along +x at the seed's level and a short 'transverse process' (16 mm) along -x
    a = np.full((22, 20, 135), -100, np.int16)
    a[2:10, 4:16, 60:70] = 400
    a[10:12, 4:16, 60:70] = 50
    a[12:20, 4:16, 60:70] = 400
    a[15:17, 9:11, 70:130] = 400
    a[15:17, 9:11, 52:60] = 400
    img = array_to_image(a, spacing=(2.0, 2.0, 2.0))
    seeds = [Sphere((129.0, 20.0, 12.0), 2.0, 1), Sphere((129.0, 20.0, 31.0), 2.0, 2)]  # seed at x index 64.5
    for kw in (dict(body_reach=None), dict(body_reach=4.0, min_reach_mm=30.0)):
        lab, rep = grow_from_seeds(img, seeds, return_report=True, **kw)
        L = sitk.GetArrayFromImage(lab)
        reach = rep.reach_by_label_mm.get(2, 100.0)
        if kw["body_reach"] is not None:  # 4 x the disc's radius (its cut is a 20 x 24 mm rectangle)
            assert 4.0 * 10.0 < reach < 4.0 * 15.7 and rep.reach_by_label_mm[1] == reach
        else:
            assert rep.reach_by_label_mm == {}
        # the far background starts on the rib at the reach (mm along the bone from the seed) and meets the
        # label halfway: the rib is the vertebra's up to half its reach from the seed, background beyond
        tip = 64.5 + 0.5 * reach / 2.0
        rib = L[15:17, 9:11, 70:130]
        x = np.arange(70, 130)
        assert (rib[..., x < tip - 2] == 2).all() and (rib[..., x > tip + 2] == 0).all(), (kw, reach)
        assert (L[15:17, 9:11, 52:60] == 2).all()  # the short process stays
        assert (L[12:20, 4:16, 60:70] == 2).all() and (L[2:10, 4:16, 60:70] == 1).all()


def _overlap_phantom():
    """Two 'vertebrae' along z whose articular processes overlap side by side, touching sideways (1 mm voxels).

    The lower one's superior processes (x 4-6 and 17-19) rise from its pedicles to z 14, the upper one's
    inferior processes (x 7-9 and 14-16, medial) hang down from its lamina to z 9: the disc's middle plane is
    z = 14, its plane lowered by 3 mm (z = 11) cuts both processes.
    """
    a = np.full((30, 26, 24), -100, np.int16)  # z, y (0 posterior), x
    a[2:12, 10:22, 4:20] = 400
    a[16:26, 10:22, 4:20] = 400
    a[12:16, 10:22, 4:20] = 50
    for xs in (slice(4, 7), slice(17, 20)):
        a[6:9, 4:10, xs] = 400  # pedicles of the lower vertebra
        a[6:15, 4:7, xs] = 400  # its superior articular processes
    for xs in (slice(7, 10), slice(14, 17)):
        a[23:26, 4:10, xs] = 400  # pedicles of the upper vertebra
        a[9:26, 4:7, xs] = 400  # its inferior articular processes
    a[20:26, 4:7, 7:17] = 400  # its lamina
    return array_to_image(a)


def test_facet_overlap_gives_each_process_side_by_side_to_its_own_vertebra(monkeypatch):
    import ctkit.segment.grow as grow_module

    seeds = [Sphere((12.0, 16.0, 7.0), 2.0, 1), Sphere((12.0, 16.0, 21.0), 2.0, 2)]
    kw = dict(work_spacing_mm=1.0, auto_background=False)
    lab = sitk.GetArrayFromImage(grow_from_seeds(_overlap_phantom(), seeds, **kw))
    for xs in (slice(4, 7), slice(17, 20)):
        assert (lab[6:15, 4:7, xs] == 1).all()
    for xs in (slice(7, 10), slice(14, 17)):
        assert (lab[9:26, 4:7, xs] == 2).all()
    assert (lab[2:12, 10:22, 4:20] == 1).all() and (lab[16:26, 10:22, 4:20] == 2).all()
    # the lowered plane alone cuts both processes at z = 11: the tips below and above it change sides
    monkeypatch.setattr(grow_module, "facet_overlap", lambda *a, **k: (np.zeros(0, np.int64), np.zeros(0, np.int32)))
    lab0 = sitk.GetArrayFromImage(grow_from_seeds(_overlap_phantom(), seeds, **kw))
    assert (lab0[9:11, 4:7, 7:10] == 1).all() and (lab0[11:15, 4:7, 4:7] == 2).all()
