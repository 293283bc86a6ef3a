"""GrowWidget: seeds by click with one label per structure, runs with progress and cancel, the pipeline's parameters."""

import json
import threading

import numpy as np
import pytest
import pyvista
import SimpleITK as sitk

from ctkit import data
from ctkit.convert import array_to_image, geometry, index_to_world
from ctkit.errors import Cancelled, ParameterError
from ctkit.pipeline import Pipeline
from ctkit.segment import Sphere, dice, grow_from_seeds
from widgets import GrowWidget
from widgets.grow import BACKGROUND, label_colour
from widgets.viewer import window_to_uint8

from ._helpers import arr, changed, control, mime, mouse, pixels

pyvista.OFF_SCREEN = True

VIEW = (160, 160)
SPACING = (2.0, 2.0, 2.5)  # the work grid of grow_from_seeds is the native one (2 mm)
ORIGIN = (40.0, 5.0, -20.0)
DIRECTION = (-1.0, 0, 0, 0, -1.0, 0, 0, 0, 1.0)  # as the lumbar CT's


def blocks() -> sitk.Image:
    """Two 'bones' (700 HU) along x touching at a one-voxel joint space (140 HU) at x index 19, in -100 HU."""
    a = np.full((14, 14, 34), -100, np.int16)
    a[3:11, 3:11, 3:31] = 700
    a[3:11, 3:11, 19] = 140
    return array_to_image(a, spacing=SPACING, origin=ORIGIN, direction=DIRECTION)


def world(ijk) -> tuple:
    return tuple(float(v) for v in index_to_world(geometry(blocks()), np.asarray([ijk], float))[0])


LEFT, RIGHT = world((6, 7, 7)), world((27, 7, 7))  # inside each block
NAMES = {1: "left", 2: "right"}


def send(w: GrowWidget, typ: str, row: float, col: float, *, button: int = 0, buttons: int = 1) -> None:
    """A mouse message as the slice canvas's front end sends it, over pixel (row, col) (button 0 = left)."""
    mouse(w, "ctkit-grow-canvas", typ, row, col, button=button, buttons=buttons)


def click(w, row, col, *, button=0):
    send(w, "button_press", row, col, button=button)
    send(w, "button_release", row, col, button=button, buttons=0)


@pytest.fixture
def widget():
    w = GrowWidget(blocks(), labels=NAMES, radius_mm=2.0, canvas_px=200, view_size=VIEW)
    yield w
    w.close()


def test_a_click_adds_a_seed_with_the_selected_label(widget):
    w = widget
    assert w.seeds == [] and w.labels == NAMES and w.get_view()["label"] == 1
    assert [o[1] for o in control(w, "ctkit-grow-label").options] == [1, 2, BACKGROUND]
    w.set_params(plane="axial", index=7, label=2)
    before = w.slice_png()
    click(w, 7.0, 27.0)  # row = y index, col = x index on an axial slice
    assert len(w.seeds) == 1
    s = w.seeds[0]
    np.testing.assert_allclose(s.center_mm, RIGHT, atol=1e-3)
    assert (s.radius_mm, s.label) == (2.0, 2)
    assert changed(before, w.slice_png()) > 0.0  # its circle is drawn
    # the background choice seeds label 0; a sagittal click goes to the voxel under it
    w.set_params(label=BACKGROUND, radius_mm=1.5)
    w.set_params(plane="sagittal", index=6)
    nz = w.volume.GetSize()[2]
    click(w, nz - 1 - 7, 7.0)  # superior up: row 0 is the last z slice
    assert len(w.seeds) == 2
    np.testing.assert_allclose(w.seeds[1].center_mm, LEFT, atol=1e-3)
    assert (w.seeds[1].radius_mm, w.seeds[1].label) == (1.5, BACKGROUND)
    assert "background" in control(w, "ctkit-grow-seeds").options[1]
    # the right button removes the seed under the mouse; undo brings it back
    click(w, nz - 1 - 7, 7.3, button=2)
    assert len(w.seeds) == 1 and w.seeds[0].label == 2
    assert w.undo() and len(w.seeds) == 2 and w.seeds[1].label == BACKGROUND
    # undo walks back through every change, then stops
    assert w.undo() and len(w.seeds) == 1
    assert w.undo() and w.seeds == []
    assert not w.undo() and control(w, "ctkit-grow-undo").disabled
    # the list's remove button removes the selected seed
    w.add_seed(LEFT, label=1)
    w.add_seed(RIGHT, label=2)
    control(w, "ctkit-grow-seeds").index = 0
    control(w, "ctkit-grow-remove").click()
    assert [s.label for s in w.seeds] == [2]


def test_run_grows_labels_drawn_on_the_slice_and_in_3d(widget):
    w = widget
    w.add_seed(LEFT, label=1)
    w.add_seed(RIGHT, label=2)
    states = []
    w.observe(lambda c: states.append(c["new"]) if c["name"] == "state" else None)
    w.set_params(plane="axial", index=7)
    slice0, view0 = w.slice_png(), w.preview_png()
    assert w.state == "idle" and w.stale and "press Run" in control(w, "ctkit-grow-status").value
    w.run(blocking=True)
    assert w.state == "done" and states == ["running", "done"] and not w.stale
    expected = grow_from_seeds(blocks(), w.seeds)
    np.testing.assert_array_equal(arr(w.result), arr(expected))
    lab = arr(w.result)
    assert set(np.unique(lab)) == {0, 1, 2}
    assert (lab[7, 7, 3:19] == 1).all() and (lab[7, 7, 19:31] == 2).all()  # cut in the joint (x index 19)
    assert sorted(w.last_run["volumes_mm3"]) == [1, 2] and w.report is not None
    assert w.progress_log and w.progress_log[0][0] == 0.0
    assert "2 labels grown" in control(w, "ctkit-grow-status").value
    assert "cm&sup3;" in control(w, "ctkit-grow-legend").value
    # the labels in their colours on the slice, and in 3-D
    px = pixels(w.slice_png())
    grey = float(window_to_uint8(np.array([700]), *w.get_view()["window"])[0])  # the blocks' 700 HU
    for k in (1, 2):
        colour = np.array([int(label_colour(k)[i:i + 2], 16) for i in (1, 3, 5)])
        grey_mix = 0.55 * grey + 0.45 * colour  # under a 45 % overlay
        assert (np.abs(px - grey_mix).max(axis=2) < 30).mean() > 0.01, k
    assert changed(slice0, w.slice_png()) > 0.05
    assert changed(view0, w.preview_png()) > 0.02
    # a change of the seeds or a parameter makes the labels out of date; .result grows again
    w.set_params(segment__joint_weight=0.0)
    assert w.stale and "press Run" in control(w, "ctkit-grow-status").value
    lab0 = arr(w.result)
    assert not w.stale
    np.testing.assert_array_equal(lab0, arr(grow_from_seeds(blocks(), w.seeds, joint_weight=0.0)))
    assert (lab0 == 1).sum() < (lab == 1).sum()  # no joint term: the cut moves halfway between the seeds
    png = w.png()
    assert png[:4] == b"\x89PNG"
    bundle = mime(w)
    assert "image/png" in bundle and "GrowWidget" in bundle["text/plain"]


def test_params_round_trip_through_a_pipeline(widget):
    w = widget
    w.add_seed(LEFT, label=1)
    w.add_seed(RIGHT, label=2)
    w.add_seed(world((12, 7, 7)), radius_mm=1.0, label=BACKGROUND)
    w.set_params(segment__lower_hu=200, segment__fill_hu=20.0, segment__joint_weight=6, segment__reach_mm=80.0)
    p = w.get_params()
    assert json.loads(json.dumps(p)) == p
    assert set(p) == {"segment__method", "segment__seeds", "segment__lower_hu", "segment__fill_hu",
                      "segment__joint_weight", "segment__reach_mm"}
    assert p["segment__method"] == "grow"
    assert p["segment__seeds"] == [[*LEFT, 2.0, 1], [*RIGHT, 2.0, 2], [*world((12, 7, 7)), 1.0, 0]]
    assert (p["segment__lower_hu"], p["segment__joint_weight"]) == (200.0, 6.0)
    pl = Pipeline(blocks()).set_params(**p)
    assert pl.params["segment"]["method"] == "grow" and pl.params["segment"]["seeds"] == p["segment__seeds"]
    assert Pipeline.from_toml(w.to_toml()).params == pl.params  # the file ctkit run reads
    labels = pl.run(until="segment")["labels"]
    np.testing.assert_array_equal(arr(labels), arr(w.result))
    # and back into another widget
    other = GrowWidget(blocks(), canvas_px=120, view_size=(80, 80))
    try:
        other.set_params(**p)
        assert other.get_params() == p
        assert other.labels == {1: "label 1", 2: "label 2"}
        assert other.seeds[2] == Sphere(world((12, 7, 7)), 1.0, 0)
    finally:
        other.close()
    # the defaults are the pipeline's
    fresh = GrowWidget(blocks(), canvas_px=120, view_size=(80, 80))
    try:
        defaults = Pipeline(blocks()).params["segment"]
        got = fresh.get_params()
        assert all(got[f"segment__{n}"] == defaults[n] for n in ("lower_hu", "fill_hu", "joint_weight", "reach_mm"))
    finally:
        fresh.close()


def test_bad_parameters_name_what_is_wrong(widget):
    w = widget
    with pytest.raises(ParameterError, match="segment.joint_weight"):
        w.set_params(segment__joint_weight=-1.0)
    with pytest.raises(ParameterError, match="fill_hu"):
        w.set_params(segment__fill_hu=500.0)
    with pytest.raises(ParameterError, match="'grow'"):
        w.set_params(segment__method="snake")
    with pytest.raises(ParameterError, match="unknown parameter"):
        w.set_params(segment__lower=100)
    with pytest.raises(ParameterError, match="label 7"):
        w.set_params(label=7)
    with pytest.raises(ParameterError, match="radius"):
        w.set_params(segment__seeds=[[0.0, 0.0, 0.0, -1.0, 1]])
    with pytest.raises(ParameterError, match="seed"):
        w.run()  # nothing seeded
    w.add_seed(LEFT, label=BACKGROUND)
    with pytest.raises(ParameterError, match="background"):
        w.run()
    assert w.get_params()["segment__joint_weight"] == 4.0  # nothing changed
    # a control given a bad value says why and goes back
    control(w, "ctkit-grow-fill-hu").value = 900.0  # the interior typed above the bone threshold
    assert "interior 900 HU is above bone (130 HU)" in control(w, "ctkit-grow-hu-message").value
    assert control(w, "ctkit-grow-fill-hu").value == 40.0 and w.get_params()["segment__fill_hu"] == 40.0
    # the library's errors come back in the error line from the button
    w.set_params(segment__seeds=[[1000.0, 0.0, 0.0, 2.0, 1]])  # outside the image
    control(w, "ctkit-grow-run").click()
    assert w.wait(60)
    assert w.state == "failed" and "outside" in control(w, "ctkit-grow-error").value
    # a new label, named in the box, is offered for clicks
    control(w, "ctkit-grow-new-name").value = "middle"
    control(w, "ctkit-grow-add-label").click()
    assert w.labels[3] == "middle" and w.get_view()["label"] == 3


def test_hu_range_sets_both_thresholds(widget):
    """The HU range (slider, typed bounds, fine mode) is fill_hu .. lower_hu; set_params moves it."""
    w = widget
    hu = control(w, "ctkit-grow-hu")
    assert hu.value == (40.0, 130.0) and control(w, "ctkit-grow-fill-hu").description == "interior"
    seen = []
    w.observe(lambda ch: seen.append(ch["name"]))
    hu.value = (60.0, 250.0)  # as the browser sets it
    p = w.get_params()
    assert (p["segment__fill_hu"], p["segment__lower_hu"]) == (60.0, 250.0) and seen == ["params"]
    control(w, "ctkit-grow-lower-hu").value = 300.0  # typed bone threshold
    assert w.get_params()["segment__lower_hu"] == 300.0 and hu.value == (60.0, 300.0)
    control(w, "ctkit-grow-hu-fine").value = True
    fine = control(w, "ctkit-grow-hu-fine-upper")
    assert fine.description == "bone (fine)" and (fine.min, fine.max) == (200.0, 400.0)
    fine.value = 310.0
    assert w.get_params()["segment__lower_hu"] == 310.0
    w.set_params(segment__lower_hu=180.0, segment__fill_hu=20.5)  # from code: the controls follow
    assert hu.value == (20.5, 180.0) and control(w, "ctkit-grow-fill-hu").value == 20.5


def test_cancel_stops_the_run_and_keeps_the_last_labels(widget):
    w = widget
    w.add_seed(LEFT, label=1)
    w.add_seed(RIGHT, label=2)
    w.run(blocking=True)
    first = w._result
    w.set_params(segment__reach_mm=50.0)
    started = threading.Event()
    orig = w._progress

    def progress(fraction, message):  # cancel at the first report, as the button would
        if not started.is_set():
            started.set()
            assert not control(w, "ctkit-grow-cancel").disabled and control(w, "ctkit-grow-run").disabled
            control(w, "ctkit-grow-cancel").click()
        return orig(fraction, message)

    w._progress = progress
    control(w, "ctkit-grow-run").click()  # in the background
    assert w.wait(60)
    assert started.is_set() and w.state == "cancelled" and w.stale
    assert w._result is first and "cancelled" in control(w, "ctkit-grow-status").value
    assert control(w, "ctkit-grow-error").value == ""
    assert control(w, "ctkit-grow-cancel").disabled and not control(w, "ctkit-grow-run").disabled
    w._progress = lambda f, m: False  # a blocking run stopped by its progress
    with pytest.raises(Cancelled):
        w.result  # noqa: B018
    w._progress = orig
    w.run(blocking=True)
    assert w.state == "done" and not w.stale


def test_seeds_given_and_the_slice_through_the_first(widget):
    seeds = [Sphere(RIGHT, 2.0, 2), [*LEFT, 2.0, 5]]
    w = GrowWidget(blocks(), seeds=seeds, labels={2: "right"}, plane="sagittal", canvas_px=120, view_size=(80, 80))
    try:
        assert w.labels == {2: "right", 5: "label 5"}
        assert w.get_view()["index"] == 27 and w.get_view()["radius_mm"] == 2.0  # through the first seed
        assert not w.undo()  # the seeds given are where undo stops
    finally:
        w.close()


@pytest.mark.lumbar
def test_lumbar_ct_l3_from_the_preset_clicks():
    ct, ref = data.lumbar_ct()
    seeds, names = data.lumbar_seeds()
    w = GrowWidget(ct, seeds=seeds, labels=names, plane="sagittal", canvas_px=200, view_size=VIEW)
    try:
        w.run(blocking=True)
        assert w.state == "done"
        assert any("label 8" in m for m in w.warnings)  # the aorta seed holds no bone (no contrast agent)
        L3 = next(k for k, n in names.items() if n == "L3")
        l3 = sitk.Equal(w.result, L3)
        assert dice(l3, sitk.Equal(ref, data.REFERENCE_LABELS["L3"])) > 0.85
        labels = Pipeline(ct).set_params(**w.get_params())
        with pytest.warns(Warning, match="label 8"):
            out = labels.run(until="segment")["labels"]
        np.testing.assert_array_equal(arr(out), arr(w.result))
    finally:
        w.close()

