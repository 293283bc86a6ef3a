"""The slice viewer: orientation letters from the direction matrix, zoom/pan arithmetic, window/level,
the crosshair linking three views, keys; driven through the messages the canvas's browser front end sends."""

import numpy as np
import pytest

from ctkit.convert import array_to_image
from widgets import VolumeViewer
from widgets._base import viewgeom as vg

from ._helpers import browser_limits, control, key, mouse

CSS = "ctkit-viewer-canvas"
IDENTITY = (1, 0, 0, 0, 1, 0, 0, 0, 1)


# -- orientation --------------------------------------------------------------------------------

@pytest.mark.parametrize(("plane", "letters"), [
    ("axial", {"left": "R", "right": "L", "top": "A", "bottom": "P"}),
    ("coronal", {"left": "R", "right": "L", "top": "S", "bottom": "I"}),
    ("sagittal", {"left": "A", "right": "P", "top": "S", "bottom": "I"}),
])
def test_identity_direction_is_radiological_without_flips(plane, letters):
    assert vg.screen_flips(IDENTITY, plane) == (False, False)
    assert vg.orientation_labels(IDENTITY, plane) == letters


def test_a_flipped_direction_is_flipped_back_on_screen():
    rai = (-1, 0, 0, 0, -1, 0, 0, 0, 1)  # i runs to the patient's right, j anterior
    assert vg.screen_flips(rai, "axial") == (True, True)
    assert vg.orientation_labels(rai, "axial") == {"left": "R", "right": "L", "top": "A", "bottom": "P"}
    # shown without the flips the letters say what the picture is: upside down and mirrored
    assert vg.orientation_labels(rai, "axial", (False, False)) == {"left": "L", "right": "R", "top": "P",
                                                                   "bottom": "A"}
    feet_first = (1, 0, 0, 0, 1, 0, 0, 0, -1)  # k runs inferior
    assert vg.screen_flips(feet_first, "coronal") == (False, True)
    assert vg.orientation_labels(feet_first, "sagittal")["top"] == "S"


def test_permuted_axes_keep_their_picture_and_name_what_it_shows():
    # the volume's k axis is anterior-posterior: its "axial" slices are coronal pictures
    d = (1, 0, 0, 0, 0, 1, 0, -1, 0)
    assert vg.orientation_labels(d, "axial") == {"left": "R", "right": "L", "top": "S", "bottom": "I"}


# -- zoom, pan, window ------------------------------------------------------------------------

def test_zoom_keeps_the_point_under_the_mouse_and_stops_at_the_whole_picture():
    lim, c = (0.0, 100.0), 30.0
    a, b = vg.zoom_limits(lim, c, 4.0)
    assert (c - a) / (b - a) == pytest.approx((c - lim[0]) / (lim[1] - lim[0]))
    assert b - a == pytest.approx(25.0)
    assert vg.zoom_limits((b, a), c, 2.0) == pytest.approx((c + (b - c) / 2, c + (a - c) / 2))  # a flipped axis
    assert vg.zoom_limits((a, b), c, 0.1, full=lim) == lim
    assert vg.pan_limits((0.0, 10.0), -50.0, full=lim) == (-5.0, 5.0)  # the centre stays on the picture


def test_window_drag_presets_and_full_range():
    assert vg.drag_window((400, 1800), 20, 0, hu_per_px=10) == (400.0, 2000.0)
    assert vg.drag_window((400, 1800), 0, -20, hu_per_px=10) == (600.0, 1800.0)
    assert vg.full_range_window(-1000, 1000) == (0.0, 2000.0)


@pytest.fixture
def viewer():
    arr = np.full((12, 20, 30), -1000, np.int16)  # [z, y, x]
    arr[:, 5:15, 10:20] = 1000
    arr[3, 7, 11] = 777
    v = VolumeViewer(array_to_image(arr, spacing=(0.5, 0.5, 2.0)), window=(0, 2000))
    yield v
    v.close()


def test_zoom_at_a_point_pan_the_browser_s_limits_and_reset(viewer):
    c = viewer.slice_viewer
    full = c.view_limits()
    c.zoom(1.25, (8 * 0.5, 5 * 0.5))  # what Ctrl + wheel does in the browser, at pixel (5, 8)
    (x0, x1), (y0, y1) = c.view_limits()
    assert abs(x1 - x0) == pytest.approx(abs(full[0][1] - full[0][0]) / 1.25)
    assert (8 * 0.5 - x0) / (x1 - x0) == pytest.approx((8 * 0.5 - full[0][0]) / (full[0][1] - full[0][0]))
    assert control(viewer, CSS).limits[0] == [[x0, x1], [y0, y1]]  # sent to the browser
    assert viewer.get_params()["index"] == 6  # the slice did not change
    mouse(viewer, CSS, "scroll", 5, 8, step=1)  # the wheel without a modifier steps the slice
    assert viewer.get_params()["index"] == 7
    before = c.view_limits()
    c.pan(-2.0, 0.0)
    after = c.view_limits()
    assert after[0][0] < before[0][0] and after[1] == pytest.approx(before[1])
    # the browser zooms and pans by itself and tells the kernel; each plane keeps its own view
    browser_limits(viewer, CSS, 0, ((1.0, 6.0), (8.0, 3.0)))
    assert c.view_limits() == ((1.0, 6.0), (8.0, 3.0))
    mouse(viewer, CSS, "motion_notify", 4, 3, buttons=0)  # the read-out maps through the zoomed view
    assert c.readout["ijk"] == (3, 4, 7)
    viewer.set_params(plane="coronal")
    assert c.view_limits() != ((1.0, 6.0), (8.0, 3.0))
    viewer.set_params(plane="axial")
    assert c.view_limits() == ((1.0, 6.0), (8.0, 3.0))
    c.reset_view()
    assert c.view_limits() == full and control(viewer, CSS).limits[0] == [list(full[0]), list(full[1])]


def test_right_drag_sets_the_window_and_presets_too(viewer):
    c = viewer.slice_viewer
    mouse(viewer, CSS, "button_press", 10, 10, button=2, buttons=2)
    mouse(viewer, CSS, "motion_notify", 10, 20, button=2, buttons=2)
    mouse(viewer, CSS, "button_release", 10, 20, button=2, buttons=0)
    level, width = viewer.get_params()["window"]
    assert level == 0.0 and width > 2000.0
    mouse(viewer, CSS, "button_press", 10, 10, button=2, buttons=2)
    mouse(viewer, CSS, "motion_notify", 10, 20, button=2, buttons=2)
    dragged = viewer.get_params()["window"]
    assert dragged[1] > width
    mouse(viewer, CSS, "motion_notify", 10, 25, button=0, buttons=0)  # the button came up outside the canvas
    mouse(viewer, CSS, "motion_notify", 10, 28, button=0, buttons=0)
    assert viewer.get_params()["window"] == dragged
    c.set_window("full range")
    assert viewer.get_params()["window"] == (0.0, 2000.0)
    control(viewer, "ctkit-viewer-window").value = "soft tissue"
    assert viewer.get_params()["window"] == (40.0, 400.0)


def test_read_out_and_radiological_letters(viewer):
    viewer.set_params(index=3)
    mouse(viewer, CSS, "motion_notify", 7, 11, buttons=0)
    r = viewer.slice_viewer.readout
    assert r["ijk"] == (11, 7, 3) and r["HU"] == 777.0 and r["world_mm"] == (5.5, 3.5, 6.0)
    assert viewer.slice_viewer.views[0].letters == {"left": "R", "right": "L", "top": "A", "bottom": "P"}
    assert control(viewer, CSS).panes[0]["letters"] == {"left": "R", "right": "L", "top": "A", "bottom": "P"}


def test_three_views_follow_the_crosshair(viewer):
    c = viewer.slice_viewer
    c.set_panes(3)
    assert [p.plane for p in c.views[1:]] == ["coronal", "sagittal"]
    viewer.set_params(index=4)
    assert c.crosshair[2] == 4
    mouse(viewer, CSS, "button_press", 3, 12, button=0, buttons=1)  # in the large axial view
    assert c.crosshair == (12, 3, 4) and c.views[2].index == 12 and c.views[1].index == 3
    mouse(viewer, CSS, "button_press", 2, 5, pane=1, button=0, buttons=1)  # coronal: row 2 is k = 9
    assert viewer.get_params()["index"] == 9 and c.crosshair == (5, 3, 9)
    assert c.views[2].index == 5
    mouse(viewer, CSS, "scroll", 2, 5, pane=2, step=-1)  # the wheel in the sagittal view steps its slice
    assert c.crosshair[0] == 4 and c.views[2].index == 4
    assert len(c.png()) > 0


def test_the_slices_either_side_go_ahead_and_are_dropped_when_the_picture_changes(viewer):
    canvas = control(viewer, CSS)
    viewer.set_params(index=3)
    shape = viewer.slice_viewer.views[0].image.shape
    assert canvas.ahead == {"plane": "axial", "lo": 2, "hi": 4}
    assert canvas.ahead_hi != canvas.pic0  # slice 3 (shown) holds the 777 HU voxel, slice 4 does not
    sent = {i: np.frombuffer(getattr(canvas, name), np.uint8).reshape(shape).copy()
            for name, i in (("ahead_lo", 2), ("ahead_hi", 4))}
    for i, picture in sent.items():  # what went ahead is the picture the kernel draws when the slice is shown
        viewer.set_params(index=i)
        assert viewer.slice_viewer.views[0].image.tolist() == picture.tolist()
    viewer.set_params(index=0)
    assert canvas.ahead == {"plane": "axial", "lo": None, "hi": 1} and canvas.ahead_lo == b""
    viewer.set_params(window=(1000, 400))  # the same slice, a new picture (1000 HU grey): the ones ahead are stale
    assert canvas.ahead == {} and canvas.ahead_hi == b""


def test_keys_step_the_slice_switch_the_plane_and_undo():
    from widgets._base.slices import SliceViewer

    arr = np.zeros((6, 8, 10), np.int16)
    v = VolumeViewer(array_to_image(arr))
    undone = []
    c: SliceViewer = v.slice_viewer
    c.on_undo(lambda: undone.append(1))
    key(v, CSS, "ArrowUp")
    assert v.get_params()["index"] == 4
    key(v, CSS, "PageDown")
    key(v, CSS, "PageDown")
    assert v.get_params()["index"] == 2
    key(v, CSS, "2")
    assert v.get_params()["plane"] == "coronal"
    key(v, CSS, "ctrl+z")
    assert undone == [1]
    v.close()


def test_a_volume_stored_feet_first_is_shown_head_up():
    arr = np.zeros((6, 8, 10), np.int16)
    v = VolumeViewer(array_to_image(arr, direction=(1, 0, 0, 0, 1, 0, 0, 0, -1)), plane="coronal")
    (_, _), (y0, y1) = v.slice_viewer.view_limits()
    assert y0 < y1  # row 0 (the last k slice: the feet) at the bottom of the screen
    assert v.slice_viewer.views[0].letters["top"] == "S"
    v.close()


def test_the_edit_widget_paints_in_three_views_and_ctrl_z_undoes():
    from widgets.edit import EditWidget

    arr = np.full((8, 16, 16), -1000, np.int16)
    w = EditWidget(array_to_image(arr), label=1, radius_mm=2.0, canvas_px=120)
    w.slice_viewer.set_panes(3)
    css = "ctkit-edit-canvas"
    mouse(w, css, "button_press", 8, 8, button=0, buttons=1)
    mouse(w, css, "button_release", 8, 8, button=0, buttons=0)
    assert w.log.n_edits == 1
    coronal = w.slice_viewer.views[1].image
    assert (np.abs(coronal.astype(int) - coronal[0, 0].astype(int)).max(axis=2) > 20).any()  # the paint shows
    key(w, css, "ctrl+z")
    assert w.log.labels is not None and int(sitk_sum(w.log.labels)) == 0
    w.close()


def sitk_sum(img):
    import SimpleITK as sitk

    return sitk.GetArrayViewFromImage(img).sum()


def test_the_snake_shows_its_speed_image_and_undoes_a_removed_seed():
    from widgets.snake import SnakeWidget

    arr = np.full((8, 24, 24), -1000, np.int16)
    arr[:, 6:18, 6:18] = 1500
    w = SnakeWidget(array_to_image(arr), lower=500, upper=3000, seeds=[((12.0, 12.0, 4.0), 2.0)],
                    view_size=(60, 60), canvas_px=120)
    grey = w.slice_viewer.views[0].image.copy()
    control(w, "ctkit-snake-speed").value = True
    speed = w.slice_viewer.views[0].image
    assert not np.array_equal(grey, speed)
    assert tuple(speed[1, 1]) == (20, 60, 230)  # -1000 HU: speed -1, blue
    assert tuple(speed[12, 12]) == (255, 255, 255)  # 1500 HU, well inside the range: speed +1, white
    w.remove_seed(0)
    assert w.seeds == []
    key(w, "ctkit-snake-canvas", "ctrl+z")
    assert len(w.seeds) == 1 and w.seeds[0].radius_mm == 2.0
    assert w.undo_seed() is False  # nothing left to take back
    w.close()
