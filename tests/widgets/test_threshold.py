"""ThresholdWidget and its 3-D scene: parameters, observers, pictures, result, threads."""

import asyncio
import base64
import threading

import numpy as np
import pytest
import pyvista
import SimpleITK as sitk

from ctkit.convert import array_to_image
from ctkit.errors import InputError, ParameterError
from widgets._base.scene import MainThreadRunner, Scene
from widgets.threshold import ThresholdWidget

from widgets._base.scene import png_bytes

from ._helpers import changed, control, key, mime, mouse, pixels

pyvista.OFF_SCREEN = True

ORIGIN = (10.0, -20.0, 30.0)
SPACING = (0.8, 0.8, 1.6)
CENTRE_IDX = np.array([20.0, 18.0, 10.0])  # (x, y, z) voxel of both balls' centre


def shown(w) -> bytes:
    """PNG of the picture in the slice viewer's large view (what the page's canvas shows, unzoomed)."""
    return png_bytes(w.slice_viewer.views[0].image)


def balls() -> sitk.Image:
    """Air, a soft-tissue slab, a 300 HU ball (radius 12 mm) holding a 1200 HU ball (radius 5 mm)."""
    z, y, x = np.mgrid[0:20, 0:36, 0:40].astype(float)
    r = np.sqrt(((x - CENTRE_IDX[0]) * SPACING[0]) ** 2 + ((y - CENTRE_IDX[1]) * SPACING[1]) ** 2
                + ((z - CENTRE_IDX[2]) * SPACING[2]) ** 2)
    arr = np.full(r.shape, -1000, np.int16)
    arr[:, 2:34, 2:38] = 40
    arr[r <= 12.0] = 300
    arr[r <= 5.0] = 1200
    return array_to_image(arr, spacing=SPACING, origin=ORIGIN)


@pytest.fixture
def widget():
    w = ThresholdWidget(balls(), lower=226, upper=3071)
    yield w
    w.close()


def test_defaults_and_params_round_trip(widget):
    p, v = widget.get_params(), widget.get_view()
    assert (p["segment__lower"], p["segment__upper"], v["plane"], v["index"]) == (226, 3071, "axial", 10)
    assert control(widget, "ctkit-threshold-preset").value == "bone"
    widget.set_params(lower=500, upper=2000, plane="coronal", window=(40, 400), opacity=0.3)
    p, v = widget.get_params(), widget.get_view()
    assert p == {"segment__method": "threshold", "segment__lower": 500.0, "segment__upper": 2000.0,
                 "segment__close_mm": 0.0, "segment__fill": "none", "segment__largest": False}
    assert v == {"plane": "coronal", "index": 18, "window": (40.0, 400.0), "opacity": 0.3}
    assert (widget.lower, widget.upper) == (500, 2000)
    assert control(widget, "ctkit-threshold-preset").value == "custom"
    other = ThresholdWidget(balls())
    try:
        other.set_params(**p, **v)
        assert (other.get_params(), other.get_view()) == (p, v)
        other.set_params(index=3)
        assert other.get_view()["index"] == 3 and other.get_view()["plane"] == "coronal"
        with pytest.raises(ParameterError, match="segment__fill='none'"):
            other.set_params(segment__fill="3d")
        with pytest.raises(ParameterError, match="same parameter"):
            other.set_params(segment__lower=300, lower=300)
    finally:
        other.close()


def test_slider_observers_redraw_and_notify(widget):
    seen = []
    widget.observe(seen.append)
    overlay, hist, view = shown(widget), widget.histogram_png(), widget.preview_png()
    control(widget, "ctkit-threshold-range").value = (1000, 3071)  # as the browser sets it
    assert [(c["old"], c["new"]) for c in seen] == [((226, 3071), (1000, 3071))]
    assert seen[0]["owner"] is widget
    assert changed(overlay, shown(widget)) > 0.005
    assert changed(hist, control(widget, "ctkit-histogram").value) > 0.01
    assert changed(view, control(widget, "ctkit-3d-view").value) > 0.01
    assert widget.last_update["preview_range"] == (1000, 3071)
    widget.unobserve(seen.append)
    control(widget, "ctkit-threshold-range").value = (226, 3071)
    assert len(seen) == 1
    control(widget, "ctkit-plane").value = "sagittal"  # a new plane starts in its middle slice
    assert widget.get_view()["index"] == 20
    control(widget, "ctkit-threshold-preset").value = "compact_bone"
    assert (widget.lower, widget.upper) == (662, 1988)


def test_overlay_and_3d_preview_follow_the_range(widget):
    overlay, view = widget.overlay_png(), widget.preview_png()
    widget.set_params(lower=226, upper=3071)  # same range: same pictures
    assert changed(overlay, widget.overlay_png()) == 0.0
    widget._scene.render()
    assert changed(view, widget.preview_png()) < 0.001
    widget.set_params(lower=1000)  # only the small inner ball is left
    assert changed(overlay, widget.overlay_png()) > 0.01
    assert changed(view, widget.preview_png()) > 0.05
    # the selected voxels are coloured in the overlay: more of them at the wider range
    def coloured(png):
        rgb = pixels(png)
        return int((rgb[..., 2] - rgb[..., 0] > 30).sum())
    narrow = coloured(widget.overlay_png())
    widget.set_params(lower=226)
    assert coloured(widget.overlay_png()) > 3 * narrow > 0


def test_slice_viewer_window_wheel_and_three_views(widget):
    """The shared slice viewer: right drag sets the widget's window, the wheel steps the slice, three views
    show the range in every plane, and the static picture is the viewer's."""
    css = "ctkit-threshold-canvas"
    grey = shown(widget)
    mouse(widget, css, "button_press", 18, 20, button=2, buttons=2)
    mouse(widget, css, "motion_notify", 5, 40, button=2, buttons=2)  # right and up: wider, higher
    mouse(widget, css, "button_release", 5, 40, button=2, buttons=0)
    level, width = widget.get_view()["window"]
    assert width > 1800.0 and level > 400.0
    assert changed(grey, shown(widget)) > 0.01
    assert (widget.lower, widget.upper) == (226, 3071)  # the window is not the range
    mouse(widget, css, "scroll", 18, 20, step=1)
    assert widget.get_view()["index"] == 11
    key(widget, css, "ArrowDown")
    assert widget.get_view()["index"] == 10
    widget.slice_viewer.set_panes(3)
    coronal = widget.slice_viewer.views[1].image
    assert widget.slice_viewer.views[1].plane == "coronal"
    assert int((coronal[..., 2].astype(int) - coronal[..., 0] > 30).sum()) > 20  # the range is drawn there too
    widget.set_params(lower=2000)  # nothing in range: the small views follow
    coronal = widget.slice_viewer.views[1].image
    assert int((coronal[..., 2].astype(int) - coronal[..., 0] > 30).sum()) == 0
    assert pixels(widget.overlay_png()).shape[1] > 1.4 * pixels(widget.overlay_png()).shape[0]


def test_result_is_the_numpy_threshold_at_full_resolution(widget):
    arr = sitk.GetArrayFromImage(balls())
    for lo, hi in ((226, 3071), (300, 300), (1000, 1500), (-1000, 40)):
        widget.set_params(lower=lo, upper=hi)
        res = widget.result
        assert res.GetPixelID() == sitk.sitkUInt8
        assert res.GetSpacing() == SPACING and res.GetOrigin() == ORIGIN
        np.testing.assert_array_equal(sitk.GetArrayViewFromImage(res), ((arr >= lo) & (arr <= hi)).astype(np.uint8))
        assert widget._hist.count(lo, hi) == int(((arr >= lo) & (arr <= hi)).sum())
        assert f"{int(((arr >= lo) & (arr <= hi)).sum()):,} voxels" in control(widget, "ctkit-threshold-info").value
    widget.set_params(lower=2000, upper=3071)  # nothing in range: empty views, the result says why
    assert widget.last_update["triangles"] == 0
    with pytest.raises(InputError, match="no voxel"):
        widget.result  # noqa: B018


def test_apply_contours_at_full_resolution_in_world_mm(widget):
    preview_triangles = widget.last_update["triangles"]
    widget.apply()
    assert control(widget, "ctkit-threshold-progress").value == control(widget, "ctkit-threshold-progress").max
    assert "full resolution" in control(widget, "ctkit-3d-status").value
    surf = widget.surface
    assert surf.n_cells > 2 * preview_triangles
    # the outer ball (radius 12 mm) centred on its world position
    centre = np.asarray(ORIGIN) + CENTRE_IDX * np.asarray(SPACING)
    radii = np.linalg.norm(surf.points - centre, axis=1)
    assert abs(np.median(radii) - 12.0) < 0.6
    widget.set_params(lower=300)
    assert "preview" in control(widget, "ctkit-3d-status").value


def test_bad_parameters_raise(widget):
    before = widget.get_params(), widget.get_view()
    for kwargs, match in [
        ({"lower": 2000, "upper": 1000}, "above upper"),
        ({"lower": 226.5}, "whole number"),
        ({"upper": float("nan")}, "whole number"),
        ({"lower": "bone"}, "whole number"),
        ({"plane": "oblique"}, "plane"),
        ({"index": 20}, "outside 0..19"),
        ({"window": "nope"}, "window"),
        ({"window": (40, 0)}, "width"),
        ({"opacity": 1.5}, "opacity"),
    ]:
        with pytest.raises(ParameterError, match=match):
            widget.set_params(**kwargs)
    assert (widget.get_params(), widget.get_view()) == before
    with pytest.raises(ParameterError, match="preview_downsample"):
        ThresholdWidget(balls(), preview_downsample=0)
    with pytest.raises(ParameterError, match="3-D"):
        ThresholdWidget(sitk.Image(4, 4, sitk.sitkInt16))
    with pytest.raises(ParameterError, match="one real"):
        ThresholdWidget(sitk.Image([4, 4, 4], sitk.sitkVectorFloat32, 3))


def test_static_png_for_exported_notebooks_and_no_display(monkeypatch):
    import IPython.display

    shown = []
    monkeypatch.setattr(IPython.display, "display", lambda *a, **k: shown.append(a))
    w = ThresholdWidget(balls())
    try:
        assert shown == []
        bundle = mime(w)
        png = base64.b64decode(bundle["image/png"])
        assert png[:4] == b"\x89PNG"
        assert "application/vnd.jupyter.widget-view+json" in bundle
        assert bundle["text/plain"] == "ThresholdWidget(lower=226, upper=3071)"
        assert pixels(png).shape[1] >= pixels(w.overlay_png()).shape[1] + 400
    finally:
        w.close()


def test_float_volume_counts_are_approximate():
    img = sitk.Cast(balls(), sitk.sitkFloat32)
    w = ThresholdWidget(img, lower=226, upper=3071)
    try:
        assert "about" in control(w, "ctkit-threshold-info").value
        arr = sitk.GetArrayFromImage(img)
        np.testing.assert_array_equal(sitk.GetArrayViewFromImage(w.result), (arr >= 226).astype(np.uint8))
    finally:
        w.close()


# -- threads -------------------------------------------------------------------------------------

def test_runner_hands_only_the_latest_job_to_the_main_thread():
    ran = []

    async def main():
        runner = MainThreadRunner()
        assert runner.loop is asyncio.get_running_loop()

        def callbacks():  # a burst of slider events on another thread, the loop busy meanwhile
            for i in range(5):
                runner.submit(lambda i=i: ran.append((i, threading.current_thread() is threading.main_thread())))

        t = threading.Thread(target=callbacks)
        t.start()
        t.join()
        assert ran == []
        await asyncio.sleep(0.01)
        runner.submit(lambda: ran.append(("direct", True)))  # on the main thread: at once
        return runner.stats

    stats = asyncio.run(main())
    assert ran == [(4, True), ("direct", True)]
    assert stats == {"direct": 1, "dispatched": 1, "coalesced": 4}


def test_runner_reports_errors_of_handed_over_jobs():
    errors = []

    async def main():
        runner = MainThreadRunner(on_error=errors.append)
        t = threading.Thread(target=runner.submit, args=(lambda: 1 / 0,))
        t.start()
        t.join()
        await asyncio.sleep(0.01)

    asyncio.run(main())
    assert len(errors) == 1 and isinstance(errors[0], ZeroDivisionError)
    with pytest.raises(ZeroDivisionError):  # run directly: raised to the caller
        MainThreadRunner().submit(lambda: 1 / 0)


def test_slider_on_another_thread_renders_3d_on_the_main_thread(monkeypatch):
    render_threads, scenes = [], []
    real_render = Scene.render

    def render(scene):
        render_threads.append(threading.current_thread().name)
        scenes.append(scene)
        return real_render(scene)

    monkeypatch.setattr(Scene, "render", render)

    async def main():
        w = ThresholdWidget(balls())  # built on the main thread, its loop running (as in a cell)
        del render_threads[:], scenes[:]  # count from here on
        before3d, before2d = w.preview_png(), shown(w)
        t = threading.Thread(target=lambda: setattr(control(w, "ctkit-threshold-range"), "value", (1000, 3071)), name="subshell")
        t.start()
        t.join()
        overlay_now = shown(w)  # drawn on the callback's thread already
        queued = w.last_update["preview_range"]
        await asyncio.sleep(0.01)
        return w, before3d, before2d, overlay_now, queued

    w, before3d, before2d, overlay_now, queued = asyncio.run(main())
    try:
        assert changed(before2d, overlay_now) > 0.005
        assert queued == (226, 3071)  # not rendered on the callback's thread
        assert w.last_update["preview_range"] == (1000, 3071)
        assert render_threads == ["MainThread"]
        assert changed(before3d, w.preview_png()) > 0.05
        assert len(set(map(id, scenes))) == 1 and scenes[0].runner.stats["dispatched"] == 1
    finally:
        w.close()


def test_scene_keeps_its_plotter_and_turns():
    scene = Scene(window_size=(160, 120))
    try:
        a = scene.update({"ball": pyvista.Sphere(radius=5.0), "box": pyvista.Cube(center=(8, 0, 0))})
        plotter = scene.plotter
        b = scene.update({"ball": pyvista.Sphere(radius=2.0), "box": None})
        assert scene.plotter is plotter
        assert changed(a, b) > 0.05
        assert not scene.actor("box").GetVisibility()
        scene.update({"box": pyvista.Cube(center=(8, 0, 0))})
        c = scene.png()
        scene.turn(90.0)
        assert changed(c, scene.png()) > 0.01
        scene.turn(None)  # back to the default view
        assert changed(c, scene.png()) < 0.001
    finally:
        scene.close()


def test_typed_bounds_and_fine_mode_drive_the_range(widget):
    """The range's typed entries and fine sliders set it like the slider; refused values say why."""
    seen = []
    widget.observe(seen.append)
    lower, upper = control(widget, "ctkit-threshold-range-lower"), control(widget, "ctkit-threshold-range-upper")
    lower.value = 1000  # typed, then Enter
    assert (widget.lower, widget.upper) == (1000, 3071) and seen[-1]["new"] == (1000, 3071)
    message = control(widget, "ctkit-threshold-range-message")
    for typed, why in ((5000, "outside -1024..3071 HU"), (900, "below lower (1000 HU)")):
        upper.value = typed
        assert upper.value == 3071 and widget.upper == 3071 and why in message.value
    lower.value = 4000
    assert lower.value == 1000 and "outside" in message.value
    widget.set_params(lower=300)  # from code: the entries follow, the message goes
    assert (lower.value, message.value) == (300, "")

    # fine mode: one slider per bound, 100 HU either side in 1-HU steps, never crossing the other bound
    control(widget, "ctkit-threshold-range-fine").value = True
    fine_lo, fine_hi = control(widget, "ctkit-threshold-range-fine-lower"), control(widget, "ctkit-threshold-range-fine-upper")
    assert (fine_lo.min, fine_lo.max, fine_lo.step, fine_lo.value) == (200, 400, 1, 300)
    assert (fine_hi.min, fine_hi.max, fine_hi.value) == (2971, 3071, 3071)
    assert control(widget, "ctkit-threshold-range").layout.display == "none"
    fine_lo.value = 342
    assert (widget.lower, lower.value, fine_lo.min) == (342, 342, 200)  # the span stays put while dragged
    widget.set_params(lower=2000, upper=2050)  # a new range: the fine sliders centre on it
    assert (fine_lo.min, fine_lo.max, fine_hi.min, fine_hi.max) == (1900, 2050, 2000, 2150)
    control(widget, "ctkit-threshold-range-fine").value = False
    assert control(widget, "ctkit-threshold-range").layout.display is None
    assert [c["new"] for c in seen][-3:] == [(300, 3071), (342, 3071), (2000, 2050)]
