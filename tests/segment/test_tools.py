"""Segment-editor tools on small phantoms with exactly known answers, and their edit-log round trip."""

import json

import numpy as np
import pytest
import SimpleITK as sitk

from ctkit.convert import array_to_image
from ctkit.errors import InputError, ParameterError
from ctkit.segment import EditLog, islands, paint_in_range, scissors


def _arr(img):
    return sitk.GetArrayFromImage(img)


# ------------------------------------------------------------------ paint within an HU range

def _half_bone(shape=(5, 9, 9)):
    hu = np.zeros(shape, np.int16)
    hu[:, :, 4:] = 1000  # bone where x >= 4
    return array_to_image(hu)


def test_paint_in_range_paints_only_inside_the_range():
    ct = _half_bone()
    lab = array_to_image(np.zeros((5, 9, 9), np.uint8))
    # the ball of radius 2 holds 33 voxel centres; 13 + 9 + 1 = 23 of them have dx >= 0 (bone)
    out = _arr(paint_in_range(lab, (4, 4, 2), 2.0, volume=ct, label=1, lower=500))
    assert int((out == 1).sum()) == 23 and not out[:, :, :4].any()
    out = _arr(paint_in_range(lab, (4, 4, 2), 2.0, volume=ct, label=1, upper=500))
    assert int((out == 1).sum()) == 10 and not out[:, :, 4:].any()
    out = _arr(paint_in_range(lab, (4, 4, 2), 2.0, volume=ct, label=1, lower=0, upper=1000))
    assert int(out.sum()) == 33
    # a disc in the axial slice: 5 + 3 + 1 voxels in bone
    out = _arr(paint_in_range(lab, (4, 4, 2), 2.0, volume=ct, label=2, lower=500, plane="axial"))
    assert int((out == 2).sum()) == 9 and out[2].any() and not out[1].any()
    # locked and over, as paint has them
    a = np.zeros((5, 9, 9), np.uint8)
    a[2, 4, 5] = 3
    a[2, 4, 6] = 4
    out = _arr(paint_in_range(array_to_image(a), (4, 4, 2), 2.0, volume=ct, label=1, lower=500, locked=[3]))
    assert out[2, 4, 5] == 3 and out[2, 4, 6] == 1 and int((out == 1).sum()) == 22
    out = _arr(paint_in_range(array_to_image(a), (4, 4, 2), 2.0, volume=ct, label=1, lower=500, over=[4]))
    assert int((out == 1).sum()) == 1 and out[2, 4, 6] == 1


@pytest.mark.parametrize("kw, error, match", [
    (dict(lower=600, upper=100), ParameterError, "above upper"),
    (dict(), ParameterError, "give lower, upper or both"),
    (dict(lower=float("nan")), ParameterError, "lower"),
    (dict(lower=0, center_mm=(40, 4, 2)), ParameterError, "outside the volume"),
    (dict(lower=0, plane="oblique"), ParameterError, "plane"),
    (dict(lower=0, label=300), ParameterError, "uint8"),
    (dict(lower=0, volume="ct"), ParameterError, "SimpleITK"),
    (dict(lower=0, volume=array_to_image(np.zeros((5, 9, 8), np.int16))), InputError, "different grids"),
])
def test_paint_in_range_refuses_bad_input(kw, error, match):
    args = dict(center_mm=(4, 4, 2), radius_mm=2.0, volume=_half_bone(), label=1)
    args.update(kw)
    lab = array_to_image(np.zeros((5, 9, 9), np.uint8))
    with pytest.raises(error, match=match):
        paint_in_range(lab, **args)


# ------------------------------------------------------------------ islands

def _pieces(spacing=(1.0, 1.0, 1.0)):
    a = np.zeros((6, 8, 8), np.uint8)
    a[0:2, 0:2, 0:2] = 1  # 8 voxels
    a[5, 7, 7] = 1  # 1 voxel
    a[3, 4, 2:5] = 1  # 3 voxels
    a[0, 6:8, 6:8] = 2  # 4 voxels
    a[5, 0, 7] = 2  # 1 voxel
    return a, array_to_image(a, spacing=spacing)


def _counts(out):
    return int((out == 1).sum()), int((out == 2).sum())


def test_islands_keep_largest_and_remove_small():
    a, lab = _pieces()
    assert _counts(a) == (12, 5)
    assert _counts(_arr(islands(lab))) == (8, 4)
    assert _counts(_arr(islands(lab, label=1))) == (8, 5)  # label 2 is left alone
    assert _counts(_arr(islands(lab, mode="remove_small", min_voxels=3))) == (11, 4)
    assert _counts(_arr(islands(lab, mode="remove_small", min_voxels=4, label=1))) == (8, 5)
    assert _counts(_arr(islands(lab, mode="remove_small", min_voxels=0))) == (12, 5)
    # by volume: 0.5 mm^3 voxels, 1.5 mm^3 is 3 voxels
    _, lab_half = _pieces(spacing=(0.5, 0.5, 2.0))
    assert _counts(_arr(islands(lab_half, mode="remove_small", min_volume_mm3=1.5))) == (11, 4)
    assert _counts(_arr(islands(lab_half, mode="remove_small", min_volume_mm3=1.49))) == (11, 4)
    assert _counts(_arr(islands(lab_half, mode="remove_small", min_volume_mm3=1.51))) == (8, 4)


def test_islands_selected_piece():
    a, lab = _pieces()
    out = _arr(islands(lab, mode="keep_selected", at_mm=(7, 7, 5)))
    assert _counts(out) == (1, 5) and out[5, 7, 7] == 1
    out = _arr(islands(lab, mode="remove_selected", at_mm=(0.6, 0.4, 1.2)))
    assert _counts(out) == (4, 5) and not out[0:2, 0:2, 0:2].any()
    out = _arr(islands(lab, mode="keep_selected", at_mm=(7, 0, 5), label=2))
    assert _counts(out) == (12, 1)


def test_islands_connectivity():
    a = np.zeros((1, 3, 3), np.uint8)
    a[0, 0, 0] = a[0, 1, 1] = 1  # diagonal neighbours
    a[0, 2, 2] = 1
    lab = array_to_image(a)
    assert int(_arr(islands(lab, connectivity=26)).sum()) == 3
    assert int(_arr(islands(lab, connectivity=6)).sum()) == 1
    assert int(_arr(islands(lab, mode="remove_selected", at_mm=(0, 0, 0), connectivity=6)).sum()) == 2


@pytest.mark.parametrize("kw, error, match", [
    (dict(mode="grow"), ParameterError, "mode"),
    (dict(mode="remove_small"), ParameterError, "exactly one"),
    (dict(mode="remove_small", min_voxels=2, min_volume_mm3=2.0), ParameterError, "exactly one"),
    (dict(min_voxels=2), ParameterError, "remove_small"),
    (dict(at_mm=(0, 0, 0)), ParameterError, "selected modes"),
    (dict(mode="keep_selected"), ParameterError, "needs at_mm"),
    (dict(mode="keep_selected", at_mm=(4, 4, 4)), InputError, "background"),
    (dict(mode="keep_selected", at_mm=(0, 0, 0), label=2), InputError, "holds label 1"),
    (dict(mode="keep_selected", at_mm=(99, 0, 0)), ParameterError, "outside"),
    (dict(label=7), InputError, "not in the label image"),
    (dict(mode="remove_small", min_voxels=9), InputError, "vanish"),
    (dict(mode="remove_small", min_voxels=-1), ParameterError, "min_voxels"),
    (dict(connectivity=4), ParameterError, "connectivity"),
])
def test_islands_refuses_bad_input(kw, error, match):
    _, lab = _pieces()
    with pytest.raises(error, match=match):
        islands(lab, **kw)


def test_islands_of_an_empty_image():
    with pytest.raises(InputError, match="empty"):
        islands(array_to_image(np.zeros((2, 2, 2), np.uint8)))


# ------------------------------------------------------------------ scissors

SQUARE = [(14, 2, 0), (22, 2, 0), (22, 6, 0), (14, 6, 0)]  # x 14..22 mm = i 2..6, y = j 2..6: 5 x 5 voxels


def _ones(shape=(4, 10, 10), value=1):
    return array_to_image(np.full(shape, value, np.uint8), spacing=(2.0, 1.0, 1.0), origin=(10.0, 0.0, 0.0))


def test_scissors_cuts_the_prism_through_every_slice():
    out = _arr(scissors(_ones(), SQUARE))
    assert [int(s.sum()) for s in out] == [75, 75, 75, 75]
    assert not out[:, 2:7, 2:7].any() and out[:, 1, 2:7].all() and out[:, 2:7, 7].all()
    # the depth of the outline's points does not matter, only their place in the plane
    tilted = [(x, y, z) for (x, y, _), z in zip(SQUARE, (0, 3, 1, 2))]
    assert np.array_equal(_arr(scissors(_ones(), tilted)), out)
    out = _arr(scissors(_ones(), SQUARE, inside=False))
    assert [int(s.sum()) for s in out] == [25, 25, 25, 25]
    out = _arr(scissors(_ones(), SQUARE, slab=(1, 2)))
    assert [int(s.sum()) for s in out] == [100, 75, 75, 100]
    out = _arr(scissors(_ones(), SQUARE, slab=(3, 3), inside=False))
    assert [int(s.sum()) for s in out] == [100, 100, 100, 25]


def test_scissors_in_the_other_planes():
    # coronal: an outline in (x, z), x 14..22 mm (i 2..6) by z 0..3 (k 0..3), swept along y
    outline = [(14, 0, 0), (22, 0, 0), (22, 0, 3), (14, 0, 3)]
    out = _arr(scissors(_ones(), outline, plane="coronal"))
    assert int(out.sum()) == 400 - 5 * 4 * 10 and not out[:, :, 2:7].any()
    # sagittal: (y, z) = j 1..3 by k 1..2, swept along x
    outline = [(0, 1, 1), (0, 3, 1), (0, 3, 2), (0, 1, 2)]
    out = _arr(scissors(_ones(), outline, plane="sagittal", slab=(0, 4)))
    assert int(out.sum()) == 400 - 3 * 2 * 5 and not out[1:3, 1:4, 0:5].any() and out[1:3, 1:4, 5:].all()


def test_scissors_fill_erase_one_label_and_locked():
    empty = _ones(value=0)
    out = _arr(scissors(empty, SQUARE, mode="fill", label=2, slab=(1, 2)))
    assert int((out == 2).sum()) == 50 and out[1:3, 2:7, 2:7].all()
    a = np.ones((4, 10, 10), np.uint8)
    a[:, :, 5:] = 3
    img = array_to_image(a, spacing=(2.0, 1.0, 1.0), origin=(10.0, 0.0, 0.0))
    out = _arr(scissors(img, SQUARE, label=3))  # i 5, 6 of label 3 go, label 1 stays
    assert int((out == 3).sum()) == 4 * (50 - 10) and int((out == 1).sum()) == 200
    out = _arr(scissors(img, SQUARE, mode="fill", label=2, locked=[3]))
    assert int((out == 2).sum()) == 4 * 15 and int((out == 3).sum()) == 200


@pytest.mark.parametrize("outline, kw, error, match", [
    ([], {}, ParameterError, "empty"),
    (SQUARE[:2], {}, ParameterError, "at least 3"),
    ([(14, 2, 0), (22, 2, 0), (np.nan, 6, 0)], {}, ParameterError, "finite"),
    ([(14, 2), (22, 2), (22, 6)], {}, ParameterError, r"\(n, 3\)"),
    ("abc", {}, ParameterError, "outline_mm"),
    ([(14.2, 2.2, 0), (14.8, 2.2, 0), (14.5, 2.8, 0)], {}, ParameterError, "encloses no voxel"),
    (SQUARE, dict(plane="oblique"), ParameterError, "plane"),
    (SQUARE, dict(mode="cut"), ParameterError, "mode"),
    (SQUARE, dict(mode="fill"), ParameterError, "needs label"),
    (SQUARE, dict(label=5), InputError, "not in the label image"),
    (SQUARE, dict(slab=(2, 1)), ParameterError, "slab"),
    (SQUARE, dict(slab=(0, 4)), ParameterError, "slab"),
    (SQUARE, dict(slab=(0, 1.5)), ParameterError, "slab"),
    (SQUARE, dict(inside="yes"), ParameterError, "inside"),
])
def test_scissors_refuses_bad_input(outline, kw, error, match):
    with pytest.raises(error, match=match):
        scissors(_ones(), outline, **kw)


def test_tools_do_not_modify_their_input():
    ct = _half_bone()
    lab = array_to_image(np.ones((5, 9, 9), np.uint8))
    before = _arr(lab)
    paint_in_range(lab, (4, 4, 2), 2.0, volume=ct, label=2, lower=500)
    islands(lab, mode="remove_selected", at_mm=(0, 0, 0))
    scissors(lab, [(2, 2, 0), (6, 2, 0), (6, 6, 0)])
    assert np.array_equal(_arr(lab), before)


# ------------------------------------------------------------------ in the edit log

def test_tools_in_the_edit_log_undo_save_and_replay(tmp_path):
    ct = _half_bone((6, 9, 9))
    log = EditLog(ct)
    log.threshold_hu(lower=500)  # x >= 4: 6 x 9 x 5 = 270 voxels
    with log.change("paint"):
        log.paint_in_range(center_mm=(4, 4, 3), radius_mm=2.0, label=2, lower=500)
    after_paint = _arr(log.labels)
    assert int((after_paint == 2).sum()) == 13 + 9 + 1  # the ball's voxels in bone, dx >= 0
    with log.change("scissors"):
        log.scissors(outline_mm=np.array([(6, 0, 0), (8, 0, 0), (8, 8, 0), (6, 8, 0)]), slab=[0, 1])
    assert int((_arr(log.labels) == 1).sum()) == 270 - 23 - 2 * 9 * 3  # i 6..8 of slices 0 and 1 go
    with log.change("islands"):
        log.islands(mode="remove_selected", at_mm=(4, 4, 3))
    result = _arr(log.labels)
    assert _counts(result) == (193, 0)
    assert log.n_edits == 3 and [s["op"] for s in log.steps] == ["threshold_hu", "paint_in_range", "scissors",
                                                                    "islands"]
    path = log.save(tmp_path / "tools.json")
    d = json.loads(path.read_text(encoding="utf-8"))
    assert "volume" not in d["steps"][1]["params"] and d["steps"][2]["params"]["slab"] == [0, 1]
    assert np.array_equal(_arr(EditLog.load(path).replay(ct)), result)
    assert np.array_equal(_arr(EditLog.load(path).replay(ct, upto=2)), after_paint)
    # undo takes each tool back, voxel for voxel, and the log still replays to what is shown
    states = []
    for _ in range(3):
        log.undo()
        states.append(_arr(log.labels))
        again = EditLog.from_dict(log.to_dict()).replay(ct)
        assert np.array_equal(_arr(again), states[-1])
    assert int((states[-1] == 1).sum()) == 270 and not (states[-1] == 2).any()
    log.redo()
    assert np.array_equal(_arr(log.labels), after_paint)


def test_the_log_passes_its_own_ct_to_paint_in_range(tmp_path):
    ct = _half_bone()
    log = EditLog(ct)
    with pytest.raises(ParameterError, match="its own CT"):
        log.paint_in_range(center_mm=(4, 4, 2), radius_mm=2.0, label=1, lower=500, volume=ct)
    log.paint_in_range(center_mm=(4, 4, 2), radius_mm=2.0, label=1, lower=500)
    d = log.to_dict()
    d["steps"][0]["params"]["volume"] = {"__slot__": "labels"}
    with pytest.raises(InputError, match="the log's own CT"):
        EditLog.from_dict(d)
    d["steps"][0]["params"].pop("volume")
    d["steps"][0]["params"]["lower"] = "500"
    with pytest.raises(InputError, match="'lower' must be a finite number"):
        EditLog.from_dict(d)
    d["steps"][0]["params"]["lower"] = 500
    d["steps"] += [{"op": "scissors", "params": {"outline_mm": [[0, 0, 0], [4, 0, 0], [4, 4, 0]], "slab": "all"}}]
    with pytest.raises(InputError, match="'slab' must be a list of integers"):
        EditLog.from_dict(d)
    d["steps"][-1] = {"op": "islands", "params": {"mode": "remove_small", "min_voxels": 2.5}}
    with pytest.raises(InputError, match="'min_voxels' must be an integer"):
        EditLog.from_dict(d)
