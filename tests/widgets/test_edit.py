"""EditWidget: mouse strokes through the slice canvas's events, the edit log and its replay, undo/redo, interpolation."""

import base64

import numpy as np
import pytest
import SimpleITK as sitk

from ctkit.convert import array_to_image
from ctkit.errors import InputError, ParameterError
from ctkit.segment import EditLog
from widgets.edit import EditWidget, SliceCanvas, index_to_plane, plane_to_index

from ._helpers import arr, control, front_end, mime, mouse, pixels, round_trip

SPACING = (0.5, 0.5, 2.0)
ORIGIN = (-8.0, 4.0, 10.0)
SIZE = (40, 30, 9)  # x, y, z


def volume() -> sitk.Image:
    nx, ny, nz = SIZE
    arr = np.full((nz, ny, nx), -1000, np.int16)
    arr[:, 8:22, 10:30] = 700  # a bone block
    return array_to_image(arr, spacing=SPACING, origin=ORIGIN)


def world(i, j, k) -> np.ndarray:
    return np.asarray(ORIGIN) + np.array([i, j, k], float) * np.asarray(SPACING)


@pytest.fixture
def widget():
    w = EditWidget(volume(), label=2, radius_mm=2.0, canvas_px=200)
    yield w
    w.close()


def send(w: EditWidget, typ: str, row: float, col: float, buttons: int = 1, step: float = 0) -> None:
    """A mouse message as the slice canvas's front end sends it, over pixel (row, col)."""
    mouse(w, "ctkit-edit-canvas", typ, row, col, buttons=buttons, step=step if typ == "scroll" else None)


def disc_voxels(center_ij, r_mm) -> np.ndarray:
    """Mask (ny, nx) of the voxels whose centres are within r_mm of an in-slice point (i, j)."""
    j, i = np.mgrid[0:SIZE[1], 0:SIZE[0]].astype(float)
    d2 = ((i - center_ij[0]) * SPACING[0]) ** 2 + ((j - center_ij[1]) * SPACING[1]) ** 2
    return d2 <= r_mm ** 2 * (1 + 1e-9)


def test_params_round_trip(widget):
    p = widget.get_params()
    assert p == {"label": 2, "radius_mm": 2.0, "mode": "paint", "brush": "disc", "plane": "axial", "index": 4,
                 "window": (400.0, 1800.0), "opacity": 0.45, "tool": "brush", "hu_range": None, "cut": "erase",
                 "outside": False, "slab": None, "island_click": "keep", "min_voxels": 100}
    widget.set_params(label=5, radius_mm=3.5, mode="erase", brush="ball", plane="coronal", window=(40, 400),
                      opacity=0.7, tool="scissors", hu_range=(200, 1500), cut="fill", outside=True, slab=2,
                      island_click="remove", min_voxels=7)
    p = widget.get_params()
    assert (p["plane"], p["index"], p["mode"]) == ("coronal", 15, "erase")
    assert (p["tool"], p["hu_range"], p["cut"], p["slab"]) == ("scissors", (200.0, 1500.0), "fill", 2)
    assert round_trip(EditWidget(volume(), canvas_px=100), p) == p


def test_mouse_stroke_paints_a_disc_track_in_the_slice(widget):
    seen = []
    widget.observe(seen.append)
    before_png = widget.slice_png()
    widget.set_params(index=3)
    send(widget, "button_press", 15.0, 12.0)
    send(widget, "motion_notify", 15.0, 20.0)
    send(widget, "motion_notify", 15.0, 28.0)
    send(widget, "button_release", 15.0, 28.0, buttons=0)
    labels = arr(widget.result)
    assert set(np.unique(labels)) == {0, 2}
    assert labels[[0, 1, 2, 4, 5, 6, 7, 8]].sum() == 0  # a disc brush: this slice only
    # dabs at most half a radius (1 mm = 2 voxels) apart along the drag: the union of the discs
    expected = np.zeros(labels.shape[1:], bool)
    for i in np.arange(12.0, 28.01, 2.0):
        expected |= disc_voxels((i, 15.0), 2.0)
    np.testing.assert_array_equal(labels[3] == 2, expected)
    assert widget.label_counts() == {2: int(expected.sum())}
    assert f"label 2: {int(expected.sum()):,} voxels" in control(widget, "ctkit-edit-info").value
    assert len(seen) == 1 and seen[0]["op"] == "stroke" and seen[0]["owner"] is widget
    assert int(arr(seen[0]["old"]).sum()) == 0
    assert widget.log.n_edits == len(widget.log.steps) == 9
    assert {s["op"] for s in widget.log.steps} == {"paint"}
    assert widget.can_undo and not widget.can_redo
    widget.set_params(index=3)
    assert (np.abs(pixels(before_png) - pixels(widget.slice_png())).max(axis=2) > 24).mean() > 0.01


def test_log_replay_reproduces_the_result(widget, tmp_path):
    widget.paint(world(15, 15, 4))
    widget.set_params(mode="erase", radius_mm=1.0)
    widget.stroke([world(15, 12, 4), world(15, 18, 4)])
    widget.set_params(mode="paint", brush="ball", label=3, radius_mm=2.5)
    widget.paint(world(25, 10, 5))
    widget.undo()
    widget.paint(world(24, 11, 5))
    path = widget.log.save(tmp_path / "edits.json")
    again = EditLog.load(path).replay(volume())
    np.testing.assert_array_equal(arr(again), arr(widget.result))
    np.testing.assert_array_equal(arr(widget.replay()), arr(widget.result))
    assert arr(widget.result)[[4, 5, 6]].max(axis=(1, 2)).tolist() == [3, 3, 3]  # the ball reaches 3 slices


def test_replay_from_a_label_image_or_a_log():
    vol = volume()
    start = np.zeros(arr(vol).shape, np.uint8)
    start[:, 8:22, 10:30] = 1
    w = EditWidget(vol, array_to_image(start, reference=vol), label=2, canvas_px=100)
    try:
        w.paint(world(20, 15, 4))
        assert set(w.label_counts()) == {1, 2}
        np.testing.assert_array_equal(arr(w.replay()), arr(w.result))
    finally:
        w.close()
    log = EditLog(vol)
    log.threshold_hu(lower=200)
    w = EditWidget(vol, log, label=4, canvas_px=100)
    try:
        w.erase(world(20, 15, 4))
        w.paint(world(5, 5, 2))
        assert len(log.steps) == 1  # the log passed in is not changed
        assert [s["op"] for s in w.log.steps] == ["threshold_hu", "erase", "paint"]
        again = EditLog.from_dict(w.log.to_dict()).replay(vol)
        np.testing.assert_array_equal(arr(again), arr(w.result))
    finally:
        w.close()


def test_undo_redo(widget):
    empty = arr(widget.result)
    widget.paint(world(15, 15, 4))
    one = arr(widget.result)
    widget.stroke([world(20, 10, 4), world(26, 10, 4)])
    two = arr(widget.result)
    n1 = len(widget.log.steps)
    assert widget.undo()
    np.testing.assert_array_equal(arr(widget.result), one)
    assert len(widget.log.steps) == 1
    assert widget.undo() and not widget.undo()
    np.testing.assert_array_equal(arr(widget.result), empty)
    assert widget.log.steps == [] and widget.label_counts() == {}
    assert widget.redo() and widget.redo() and not widget.redo()
    np.testing.assert_array_equal(arr(widget.result), two)
    assert len(widget.log.steps) == n1
    widget.undo()
    widget.erase(world(15, 15, 4))  # a new change drops what could be redone
    assert not widget.can_redo
    assert control(widget, "ctkit-edit-redo").disabled and not control(widget, "ctkit-edit-undo").disabled
    control(widget, "ctkit-edit-undo").click()  # the buttons
    np.testing.assert_array_equal(arr(widget.result), one)
    control(widget, "ctkit-edit-redo").click()
    assert widget.label_counts().get(2, 0) < int((one == 2).sum())


def test_interpolate_between_painted_slices(widget):
    widget.paint(world(20, 15, 1), radius_mm=3.0)
    widget.paint(world(20, 15, 6), radius_mm=3.0)
    assert widget.log.n_edits == 2
    control(widget, "ctkit-edit-interpolate").click()
    labels = arr(widget.result)
    disc = disc_voxels((20, 15), 3.0)
    for k in range(1, 7):
        np.testing.assert_array_equal(labels[k] == 2, disc)
    assert labels[0].sum() == 0 and labels[7].sum() == 0
    assert widget.log.steps[-1] == {"op": "interpolate_slices", "params": {"label": 2, "axis": "axial"}}
    widget.undo()
    assert arr(widget.result)[2:6].sum() == 0
    widget.set_params(label=7)
    control(widget, "ctkit-edit-interpolate").click()  # label 7 is nowhere: the error is shown, nothing changes
    assert "in no slice" in control(widget, "ctkit-edit-status").value and widget.log.n_edits == 2
    with pytest.raises(InputError, match="no slice"):
        widget.interpolate()


def test_scroll_moves_slices_and_other_planes_map_to_voxels(widget):
    send(widget, "scroll", 10.0, 10.0, buttons=0, step=1)
    assert widget.get_params()["index"] == 5
    send(widget, "scroll", 10.0, 10.0, buttons=0, step=-1)
    send(widget, "scroll", 10.0, 10.0, buttons=0, step=-1)
    assert widget.get_params()["index"] == 3
    send(widget, "motion_notify", 12.0, 25.0, buttons=0)  # hover: HU read-out and the brush ring
    assert control(widget, "ctkit-edit-cursor").value == "voxel (25, 12, 3): 700 HU"
    ring = control(widget, "ctkit-edit-canvas").cursor  # what the browser draws: the yellow ring
    assert ring[:2] == [12.0, 25.0] and ring[3] == "yellow"
    # coronal: superior up; a click on row 1 paints slice z = 7 at y = index
    widget.set_params(plane="coronal", index=12, radius_mm=0.6)
    send(widget, "button_press", 1.0, 20.0)
    send(widget, "button_release", 1.0, 20.0, buttons=0)
    labels = arr(widget.result)
    assert labels[7, 12, 20] == 2 and labels[:, 11].sum() == 0 and labels[:, 13].sum() == 0
    for plane in ("axial", "coronal", "sagittal"):
        ijk = plane_to_index(SIZE, plane, 3, 5.0, 7.0)
        row, col, depth = index_to_plane(SIZE, plane, ijk)
        assert (row, col, depth) == (5.0, 7.0, 3.0)


def test_bad_parameters_raise(widget):
    before = widget.get_params()
    for kwargs, match in [({"label": 0}, "label"), ({"label": 256}, "label"), ({"radius_mm": -1}, "radius"),
                          ({"mode": "fill"}, "mode"), ({"brush": "cube"}, "brush"), ({"plane": "oblique"}, "plane"),
                          ({"index": 9}, "outside 0..8"), ({"window": (40, 0)}, "width"), ({"opacity": 2}, "opacity")]:
        with pytest.raises(ParameterError, match=match):
            widget.set_params(**kwargs)
    assert widget.get_params() == before
    with pytest.raises(ParameterError, match="grid"):
        EditWidget(volume(), array_to_image(np.zeros((2, 2, 2), np.uint8)))
    with pytest.raises(ParameterError, match="uint8/uint16"):
        EditWidget(volume(), volume())
    with pytest.raises(ParameterError, match="points_mm"):
        widget.stroke([[1.0, 2.0]])


def test_static_png_and_no_display(monkeypatch):
    import IPython.display

    shown = []
    monkeypatch.setattr(IPython.display, "display", lambda *a, **k: shown.append(a))
    w = EditWidget(volume(), canvas_px=150)
    try:
        assert shown == []
        bundle = mime(w)
        png = base64.b64decode(bundle["image/png"])
        rgb = pixels(png)
        assert rgb.shape[0] > 150 and rgb.shape[1] >= 150  # the slice, the 3-D view's line below it
        np.testing.assert_array_equal(rgb[:150, :150], pixels(w.slice_png()))
        assert "application/vnd.jupyter.widget-view+json" in bundle
        assert bundle["text/plain"] == "EditWidget(label=1, radius_mm=2, edits=0)"
    finally:
        w.close()


def test_slice_canvas_reports_mouse_events_in_pixels():
    c = SliceCanvas(size_px=100)
    try:
        c.show(np.zeros((10, 20, 3), np.uint8), (1.0, 1.0))  # 20 mm wide, 10 mm high: rows 25..75 of the canvas
        got = []
        c.on_mouse(lambda kind, row, col, event: got.append((kind, None if row is None else round(row, 2),
                                                             None if col is None else round(col, 2), event)))
        assert c.screen_of(4.5, 9.5) == pytest.approx((50, 50))  # the canvas's centre
        # the front end sends the picture pixel under the mouse (row and col None off the picture)
        for kind, rc, b in [("press", (4.5, 9.5), 1), ("move", (2.5, 14.5), 1), ("release", (2.5, 14.5), 0),
                            ("move", (None, None), 0)]:
            front_end(c.widget, {"type": "mouse", "kind": kind, "pane": 0, "row": rc[0], "col": rc[1], "x": 0,
                                 "y": 0, "button": 1, "buttons": b, "modifiers": []})
        assert [g[0] for g in got] == ["press", "drag", "release", "leave"]
        assert got[0][1:3] == (4.5, 9.5) and got[1][1:3] == (2.5, 14.5) and got[3][1:3] == (None, None)
        assert got[0][3].button == 1 and got[1][3].buttons == 1
        assert c.widget.width == c.widget.height == 100
    finally:
        c.close()


def test_a_slice_widget_leaves_pyplots_backend_alone():
    import sys

    import matplotlib

    before = matplotlib.get_backend()
    EditWidget(volume(), canvas_px=100).close()
    assert matplotlib.get_backend() == before and "ipympl.backend_nbagg" not in sys.modules


# ------------------------------------------------------------------ Segment-Editor tools (widgets/edit_tools.py)

BONE = np.zeros((SIZE[2], SIZE[1], SIZE[0]), bool)
BONE[:, 8:22, 10:30] = True  # where volume() holds 700 HU


def test_brush_paints_only_within_the_hu_range(widget):
    widget.set_params(hu_range=(0, 3000), radius_mm=3.0)
    assert control(widget, "ctkit-edit-range-on").value
    send(widget, "button_press", 8.0, 6.0)  # a stroke from soft tissue (-1000 HU) into the bone block
    send(widget, "motion_notify", 8.0, 15.0)
    send(widget, "button_release", 8.0, 15.0, buttons=0)
    labels = arr(widget.result)
    expected = np.zeros(labels.shape[1:], bool)
    for i in (6.0, 9.0, 12.0, 15.0):  # dabs half a radius (1.5 mm = 3 voxels) apart
        expected |= disc_voxels((i, 8.0), 3.0)
    np.testing.assert_array_equal(labels[4] == 2, expected & BONE[4])
    assert {s["op"] for s in widget.log.steps} == {"paint_in_range"}
    assert widget.log.steps[0]["params"]["lower"] == 0.0 and "volume" not in widget.log.steps[0]["params"]
    # the erasing brush keeps to the range too, and the log replays
    widget.set_params(mode="erase", hu_range=(-2000, -500))
    widget.erase(world(11, 8, 4))
    np.testing.assert_array_equal(arr(widget.result)[4] == 2, expected & BONE[4])
    np.testing.assert_array_equal(arr(widget.replay()), arr(widget.result))
    with pytest.raises(ParameterError, match="above upper"):
        widget.set_params(hu_range=(500, 100))
    control(widget, "ctkit-edit-range-lo").value = 900.0  # typed in: the next dab refuses the range
    control(widget, "ctkit-edit-range-hi").value = 800.0
    widget.set_params(mode="paint")
    send(widget, "button_press", 15.0, 20.0)
    send(widget, "button_release", 15.0, 20.0, buttons=0)
    assert "above upper" in control(widget, "ctkit-edit-status").value


def _ones_widget(**kw):
    vol = volume()
    return EditWidget(vol, array_to_image(np.ones(arr(vol).shape, np.uint8), reference=vol), label=1,
                      canvas_px=200, **kw)


def test_scissors_cut_along_a_mouse_outline_through_all_slices():
    w = _ones_widget(tool="scissors")
    try:
        # an outline over rows (j) 10..18 and columns (i) 12..20: 9 x 9 voxel centres in every slice
        send(w, "button_press", 10.0, 12.0)
        for row, col in [(10.0, 16.0), (10.0, 20.0), (14.0, 20.0), (18.0, 20.0), (18.0, 16.0)]:
            send(w, "motion_notify", row, col)
        send(w, "button_release", 18.0, 12.0, buttons=0)
        labels = arr(w.result)
        assert int(labels.sum()) == labels.size - 9 * 81 and not labels[:, 10:19, 12:21].any()
        assert w.log.steps[-1]["op"] == "scissors" and w.label_counts() == {1: labels.size - 9 * 81}
        assert w.undo() and int(arr(w.result).sum()) == labels.size
        # a slab of one slice each side of slice 4, filling label 3 outside the outline
        w.set_params(slab=1, cut="fill", outside=True, label=3)
        w.scissors_pixels([(10.0, 12.0), (10.0, 20.0), (18.0, 20.0), (18.0, 12.0)])
        labels = arr(w.result)
        assert [int((s == 3).sum()) for s in labels] == [0, 0, 0] + [SIZE[0] * SIZE[1] - 81] * 3 + [0, 0, 0]
        assert w.log.steps[-1]["params"]["slab"] == [3, 5]
        np.testing.assert_array_equal(arr(w.replay()), labels)
        with pytest.raises(ParameterError, match="at least 3"):
            w.scissors_pixels([(1.0, 1.0), (5.0, 5.0)])
        send(w, "button_press", 3.0, 3.0)  # a click without a drag cuts nothing
        send(w, "button_release", 3.0, 3.0, buttons=0)
        np.testing.assert_array_equal(arr(w.result), labels)
    finally:
        w.close()


def test_islands_by_click_and_buttons():
    vol = volume()
    a = np.zeros(arr(vol).shape, np.uint8)
    a[2:5, 10:14, 12:16] = 1  # 48 voxels
    a[4, 20, 30] = 1  # 1 voxel
    a[6:8, 2:4, 2:5] = 1  # 12 voxels
    a[1, 25, 35] = 2
    w = EditWidget(vol, array_to_image(a, reference=vol), label=1, canvas_px=200, tool="islands")
    try:
        w.set_params(index=4)
        send(w, "button_press", 20.0, 30.0)  # keep the one voxel clicked
        send(w, "button_release", 20.0, 30.0, buttons=0)
        assert w.label_counts() == {1: 1, 2: 1}
        w.undo()
        w.set_params(island_click="remove")
        send(w, "button_press", 11.0, 13.0)  # remove the 48-voxel piece
        send(w, "button_release", 11.0, 13.0, buttons=0)
        assert w.label_counts() == {1: 13, 2: 1}
        w.undo()
        send(w, "button_press", 0.0, 0.0)  # background: the message, nothing changes
        assert "background" in control(w, "ctkit-edit-status").value and w.label_counts() == {1: 61, 2: 1}
        control(w, "ctkit-edit-min-voxels").value = 12
        control(w, "ctkit-edit-remove-small").click()
        assert w.label_counts() == {1: 60, 2: 1}
        control(w, "ctkit-edit-keep-largest").click()
        assert w.label_counts() == {1: 48, 2: 1}
        assert [s["op"] for s in w.log.steps] == ["islands", "islands"] and w.log.n_undo == 2
        np.testing.assert_array_equal(arr(w.replay()), arr(w.result))
        w.set_params(label=5)
        control(w, "ctkit-edit-keep-largest").click()
        assert "not in the label image" in control(w, "ctkit-edit-status").value
    finally:
        w.close()


def test_3d_view_of_the_label_follows_the_edits(widget):
    assert "no voxel yet" in control(widget, "ctkit-edit-3d-info").value
    widget.paint(world(20, 15, 4), radius_mm=3.0)
    first = widget.surface_png()
    rgb = pixels(first)
    assert (rgb.min(axis=2) < 235).mean() > 0.002  # the disc drawn on white
    assert "triangles" in control(widget, "ctkit-edit-3d-info").value and widget.last_update["triangles"] > 0
    widget.set_params(brush="ball", radius_mm=4.0)
    widget.paint(world(20, 15, 4))
    assert (np.abs(pixels(widget.surface_png()) - rgb).max(axis=2) > 24).mean() > 0.002  # grown in 3-D
    # the static picture (exported notebooks, reports) holds the 3-D view under the slice, as the widget does
    still = pixels(widget.png())
    view3d = pixels(widget.surface_png())
    top = pixels(widget.slice_png()).shape[0]
    np.testing.assert_array_equal(still[top:top + view3d.shape[0], :view3d.shape[1]], view3d)
    widget.undo()
    widget.undo()
    assert widget.last_update["triangles"] == 0 and "no voxel" in control(widget, "ctkit-edit-3d-info").value


def test_scissors_all_slices_box_and_no_magic_zero():
    """"all slices" ticked is slab None (the cut goes through every slice) and greys the slab number, which keeps
    its value; unticked, the number is the slab; the older slab=0 still means every slice."""
    w = _ones_widget(tool="scissors")
    square = [(10.0, 12.0), (10.0, 20.0), (18.0, 20.0), (18.0, 12.0)]  # 9 x 9 voxel centres a slice
    try:
        box, depth = control(w, "ctkit-edit-scissors-all"), control(w, "ctkit-edit-scissors-depth")
        assert box.value and depth.disabled and w.get_params()["slab"] is None
        box.value = False  # unticked by the user: the number as it stands is the slab
        assert not depth.disabled and w.get_params()["slab"] == depth.value == 1
        depth.value = 2
        box.value = True  # ticked again: every slice, the number greyed and kept
        assert depth.disabled and depth.value == 2 and w.get_params()["slab"] is None
        w.scissors_pixels(square)
        assert [int(s.sum()) for s in arr(w.result)] == [SIZE[0] * SIZE[1] - 81] * SIZE[2]
        assert w.log.steps[-1]["params"].get("slab") is None
        w.undo()
        w.set_params(slab=1)  # from code: the box follows
        assert not box.value and not depth.disabled and depth.value == 1
        w.scissors_pixels(square)
        assert w.log.steps[-1]["params"]["slab"] == [3, 5]
        assert [int(s.sum()) for s in arr(w.result)] == [SIZE[0] * SIZE[1]] * 3 + [SIZE[0] * SIZE[1] - 81] * 3 \
            + [SIZE[0] * SIZE[1]] * 3
        for every in (None, 0):  # None, and the older 0: every slice, the number kept
            w.set_params(slab=every)
            assert box.value and depth.disabled and depth.value == 1 and w.get_params()["slab"] is None
        for slab in (None, 3):  # both states survive get_params -> set_params
            w.set_params(slab=slab)
            assert round_trip(_ones_widget(), w.get_params())["slab"] == slab
    finally:
        w.close()


def test_bad_tool_parameters_raise(widget):
    before = widget.get_params()
    for kwargs, match in [({"tool": "lasso"}, "tool"), ({"hu_range": (1, 2, 3)}, "hu_range"),
                          ({"hu_range": (float("nan"), 2)}, "hu_range"), ({"cut": "tear"}, "cut"),
                          ({"slab": -1}, "slab"), ({"island_click": "grab"}, "island_click"),
                          ({"min_voxels": 0}, "min_voxels"), ({"outside": "yes"}, "outside"),
                          ({"lasso": 1}, "unknown parameter")]:
        with pytest.raises(ParameterError, match=match):
            widget.set_params(**kwargs)
    assert widget.get_params() == before
