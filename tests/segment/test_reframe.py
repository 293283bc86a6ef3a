"""Edit logs moved onto another world frame of the same voxels replay to the same labels."""

import json
import warnings

import numpy as np
import pytest
import SimpleITK as sitk

from ctkit import data
from ctkit.convert import array_to_image
from ctkit.errors import ParameterError
from ctkit.segment import EditLog, Sphere
from ctkit.segment.reframe import reframe_edit_log

IDENTITY = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def _grid(image):
    return {"size": list(image.GetSize()), "spacing": list(image.GetSpacing()), "origin": list(image.GetOrigin()),
            "direction": list(image.GetDirection())}


def _same_voxels(image, *, origin, direction):
    out = sitk.Image(image)
    out.SetOrigin(origin)
    out.SetDirection(direction)
    return out


def _replay(d, volume):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a snake reaching the border says so; not the point here
        return sitk.GetArrayFromImage(EditLog.from_dict(d).replay(volume))


@pytest.mark.parametrize("direction", [(1, 0, 0, 0, -1, 0, 0, 0, 1), (-1, 0, 0, 0, -1, 0, 0, 0, 1),
                                       (0, 1, 0, 1, 0, 0, 0, 0, 1)], ids=["flip-y", "flip-xy", "swap-xy"])
def test_every_recorded_point_follows_the_voxels(direction):
    z, y, x = np.indices((14, 20, 18))
    arr = np.where((x - 8.5) ** 2 + (y - 9) ** 2 / 1.6 + (z - 7) ** 2 < 30, 900, -700).astype(np.int16)
    arr[:, :, 15:] = 900  # a second piece, which keep_components_touching drops
    vol = array_to_image(arr, spacing=(0.7, 0.6, 1.1), origin=(3.0, -2.0, 5.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = EditLog(vol, names={1: "ball", 2: "patch"})
        log.intensity_region(lower=200, upper=3000)
        log.region_competition(seeds=[Sphere((9.0, 3.4, 12.7), 1.2, label=1), Sphere((13.3, 1.6, 9.4), 0.8, label=2)],
                               n_iter=15, roi=((2.0, -3.0, 4.0), (14.0, 11.0, 22.0)))
        log.paint(center_mm=(8.6, 5.3, 11.6), radius_mm=1.4, label=2, over=[1])
        log.fill_polygon(slice_index=6, points=[(5.1, 1.0, 11.6), (9.3, 1.2, 11.6), (7.0, 6.1, 11.6)], label=2)
        log.scissors(outline_mm=[(4.0, -1.0, 11.6), (7.5, -1.0, 11.6), (7.5, 2.5, 11.6)], plane="axial", slab=(3, 9))
        log.erase(center_mm=(7.2, 4.1, 9.4), radius_mm=1.0, plane="axial")
        log.keep_components_touching(seeds=[(9.0, 3.4, 12.7)], label=1)
    before = _replay(log.to_dict(), vol)
    assert len(np.unique(before)) >= 3  # labels 1 and 2 both there: the test can see a miss

    moved = _same_voxels(vol, origin=(-40.0, 7.5, 2.25), direction=direction)
    d = reframe_edit_log(log.to_dict(), _grid(moved))
    assert d["grid"]["direction"] == [float(v) for v in direction] and d["volume_sha256"] == log.to_dict()["volume_sha256"]
    np.testing.assert_array_equal(_replay(d, moved), before)
    with pytest.raises(Exception, match="grid"):  # the old frame's log on the new frame's volume: refused
        EditLog.from_dict(log.to_dict()).replay(moved)


def test_a_resampled_grid_is_refused():
    d = {"grid": {"size": [4, 4, 4], "spacing": [1.0] * 3, "origin": [0.0] * 3, "direction": IDENTITY}, "steps": []}
    with pytest.raises(ParameterError, match="resampled"):
        reframe_edit_log(d, {"size": [4, 4, 4], "spacing": [0.5, 1.0, 1.0], "origin": [0.0] * 3, "direction": IDENTITY})
    with pytest.raises(ParameterError, match="no grid"):
        reframe_edit_log({"steps": []}, d["grid"])


@pytest.mark.cranium
def test_the_shipped_log_was_moved_exactly_to_the_head_cts_frame(cranium_project):
    """The log was recorded when read_inv3 gave the identity direction; moved back, both replay alike."""
    vol = cranium_project.volume
    assert vol.GetDirection() == (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0) and vol.GetOrigin() == (0.0, 0.0, 0.0)
    shipped = json.loads(data.edit_log_path("cranium_mandible").read_text(encoding="utf-8"))
    assert shipped["grid"] == _grid(vol)
    old_frame = _same_voxels(vol, origin=(0.0, 0.0, 0.0), direction=IDENTITY)
    recorded = reframe_edit_log(shipped, _grid(old_frame))
    assert reframe_edit_log(recorded, _grid(vol)) == shipped  # the map and its inverse are exact
    seeds = {tuple(s["__sphere__"]["center_mm"]) for st in recorded["steps"] for s in st["params"].get("seeds", [])}
    assert (119.63, 26.8, 93.0) in seeds  # a skull seed as it was recorded (y = j * 0.957 mm then)
    for d in (shipped, recorded):  # a short snake: every seed and brush still has to land on its voxels
        for st in d["steps"]:
            if st["op"] == "region_competition":
                st["params"]["n_iter"] = 40
    np.testing.assert_array_equal(_replay(shipped, vol), _replay(recorded, old_frame))
