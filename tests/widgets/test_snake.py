"""SnakeWidget: parameters, seeds by coordinates and by clicks, run / pause / reset, frames and scrubbing."""

import asyncio
import base64
import threading

import numpy as np
import pytest
import pyvista
import SimpleITK as sitk

from ctkit.convert import array_to_image, geometry, world_to_index
from ctkit.errors import InputError, ParameterError
from ctkit.segment import Sphere, intensity_region, region_competition
from widgets.snake import SnakeWidget, _Frames

from ._helpers import arr, changed, control, mime, mouse, pixels

pyvista.OFF_SCREEN = True

SPACING = (1.0, 1.0, 1.5)
ORIGIN = (5.0, -10.0, 20.0)
CENTRE = np.array([24.0, 20.0, 12.0])  # (x, y, z) voxel index of the ball's centre
RADIUS = 9.0  # mm


def ball() -> sitk.Image:
    """A 1000 HU ball (radius 9 mm) in -1000 HU, anisotropic voxels, shifted origin."""
    z, y, x = np.mgrid[0:24, 0:40, 0:48].astype(float)
    r = np.sqrt(((x - CENTRE[0]) * SPACING[0]) ** 2 + ((y - CENTRE[1]) * SPACING[1]) ** 2
                + ((z - CENTRE[2]) * SPACING[2]) ** 2)
    arr = np.where(r <= RADIUS, 1000, -1000).astype(np.int16)
    return array_to_image(arr, spacing=SPACING, origin=ORIGIN)


def world(idx) -> tuple:
    return tuple(float(v) for v in np.asarray(ORIGIN) + np.asarray(idx, float) * np.asarray(SPACING))


CENTRE_MM = world(CENTRE)


@pytest.fixture
def volume():
    return ball()


@pytest.fixture
def widget(volume):
    w = SnakeWidget(volume, lower=500, upper=3000, seeds=[(CENTRE_MM, 2.0)], every=2, view_size=(160, 160),
                    canvas_px=160)
    yield w
    w.close()


def test_params_round_trip_json_ready(widget, volume):
    import json

    widget.set_params(curvature_weight=0.35, propagation_weight=0.8, n_iter=300, every=3, radius_mm=1.5, label=2,
                      plane="coronal", window=(40, 400), opacity=0.3, lower=400, upper=2500,
                      roi=((CENTRE_MM[0] - 15, CENTRE_MM[1] - 15, CENTRE_MM[2] - 15),
                           (CENTRE_MM[0] + 15, CENTRE_MM[1] + 15, CENTRE_MM[2] + 15)))
    p, v = widget.get_params(), widget.get_view()
    assert json.loads(json.dumps(p)) == p and json.loads(json.dumps(v))
    assert p["segment__seeds"] == [[*CENTRE_MM, 2.0, 1]]
    assert (p["segment__method"], p["segment__curvature_weight"], p["segment__n_iter"], v["plane"], v["index"]) == \
        ("snake", 0.35, 300, "coronal", 20)
    assert (p["segment__fill"], p["segment__largest"], v["every"]) == ("none", False, 3)
    other = SnakeWidget(volume, view_size=(80, 80), canvas_px=80)
    try:
        assert (other.get_view()["radius_mm"], other.get_view()["label"]) == (2.0, 1)
        other.set_params(**p, **v)
        assert (other.get_params(), other.get_view()) == (p, v)
        assert other.seeds == [Sphere(CENTRE_MM, 2.0, 1)]
        with pytest.raises(ParameterError, match="segment__fill='none'"):
            other.set_params(segment__fill="3d")
        with pytest.raises(ParameterError, match="twice"):
            other.set_params(segment__n_iter=5, n_iter=5)
    finally:
        other.close()
    widget.set_params(roi="none")
    assert widget.get_view()["roi"] is None
    third = SnakeWidget(volume, seeds=[Sphere(CENTRE_MM, 1.5, 3)], view_size=(80, 80), canvas_px=80)
    try:  # the click tool starts from the last seed given
        assert (third.get_view()["radius_mm"], third.get_view()["label"]) == (1.5, 3)
    finally:
        third.close()


def test_run_records_frames_and_matches_the_library(widget, volume):
    states, frames = [], []
    widget.observe(lambda c: states.append(c["new"]) if c["name"] == "state" else None)
    widget.observe(lambda c: frames.append(c["new"]) if c["name"] == "frame" else None)
    widget.run(blocking=True)
    assert widget.state == "done" and states == ["running", "done"]
    its = widget.frames
    assert its[0] == 0 and its == sorted(its) and len(its) >= 4
    assert [f[0] for f in frames] == list(range(len(its)))
    # the same call to the library gives the same labels
    speed = intensity_region(volume, lower=500, upper=3000, smoothness=50.0)
    expected = region_competition(speed, [Sphere(CENTRE_MM, 2.0)], curvature_weight=0.2, propagation_weight=1.0,
                                  n_iter=1000, every=2)
    np.testing.assert_array_equal(arr(widget.result), arr(expected))
    assert widget.report.converged and widget.report.stopped == "converged"
    # converged long before n_iter: the progress bar says the run is complete
    bar = control(widget, "ctkit-snake-progress")
    assert its[-1] < bar.max and bar.value == bar.max
    # frames grow from the seed bubble to the result
    counts = [int(arr(widget.frame(k)).sum()) for k in range(len(its))]
    z, y, x = np.mgrid[0:24, 0:40, 0:48].astype(float)
    d2 = sum(((a - c) * h) ** 2 for a, c, h in zip((x, y, z), CENTRE, SPACING))
    assert counts[0] == int((d2 <= 2.0 ** 2 + 1e-9).sum())
    assert counts == sorted(counts)
    np.testing.assert_array_equal(arr(widget.frame(-1)), arr(widget.result))
    assert "done at iteration" in control(widget, "ctkit-snake-status").value


def test_scrubbing_t_shows_recorded_frames(widget):
    widget.run(blocking=True)
    last2d, last3d = widget.slice_png(), widget.preview_png()
    assert widget.get_view()["t"] == len(widget.frames) - 1
    control(widget, "ctkit-snake-t").value = 0  # as the browser moves the slider
    assert widget.get_view()["t"] == 0
    assert changed(last2d, widget.slice_png()) > 0.01
    assert changed(last3d, widget.preview_png()) > 0.01
    assert control(widget, "ctkit-snake-t-info").value == "iteration 0"
    mid = len(widget.frames) // 2
    widget.set_params(t=mid)
    assert control(widget, "ctkit-snake-t-info").value == f"iteration {widget.frames[mid]}"
    widget.set_params(t=len(widget.frames) - 1)  # back at the end: the same pictures again
    assert changed(last2d, widget.slice_png()) == 0.0
    assert changed(last3d, widget.preview_png()) < 0.002
    with pytest.raises(ParameterError, match="frame"):
        widget.set_params(t=len(widget.frames))


def test_frames_store_changes_and_rebuild_any_frame():
    rng = np.random.default_rng(1)
    states = [np.zeros((4, 5, 6), np.uint8)]
    for _ in range(6):
        s = states[-1].copy()
        s[rng.random(s.shape) < 0.2] = rng.integers(0, 3)
        states.append(s)
    fr = _Frames((4, 5, 6))
    for i, s in enumerate(states):
        fr.add(10 * i, s)
    assert not fr.add(70, states[-1].copy())  # unchanged: no new frame, later iteration kept
    assert fr.iterations[-1] == 70
    for k in [3, 0, 5, 6, 2, 2, 4, 1]:
        np.testing.assert_array_equal(fr.get(k), states[k])


def test_pause_and_continue_in_the_background(volume, monkeypatch):
    from widgets._base.scene import Scene

    render_threads, scenes = [], []
    real = Scene.render

    def render(scene):
        render_threads.append(threading.current_thread().name)
        scenes.append(scene)
        return real(scene)

    monkeypatch.setattr(Scene, "render", render)

    async def main():
        w = SnakeWidget(volume, lower=500, upper=3000, seeds=[(CENTRE_MM, 2.0)], every=1, view_size=(120, 120),
                        canvas_px=120)
        del render_threads[:], scenes[:]  # count from here on
        w.observe(lambda c: w.pause() if c["name"] == "frame" and c["new"][0] == 3 else None)
        w.run()
        assert w.state == "running"
        while w.running:
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.05)  # the last 3-D frame, handed to this loop
        paused_at = w.frames[-1]
        state = w.state
        w.run()
        while w.running:
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.05)
        return w, state, paused_at

    w, state, paused_at = asyncio.run(main())
    try:
        assert state == "paused" and 3 <= paused_at < 10
        assert w.state == "done"
        its = w.frames
        assert its == sorted(its) and its[-1] > paused_at
        np.testing.assert_array_equal(arr(w.result), (arr(volume) > 0).astype(np.uint8))
        assert render_threads and set(render_threads) == {"MainThread"}
        assert len(set(map(id, scenes))) == 1 and scenes[0].runner.stats["dispatched"] >= 1
    finally:
        w.close()


def test_reset_and_parameter_changes_rerun(widget, volume):
    widget.run(blocking=True)
    n = len(widget.frames)
    widget.reset()
    assert widget.state == "idle" and widget.frames == []
    assert "no frames yet" in control(widget, "ctkit-snake-t-info").value
    first = arr(widget.result)  # runs again
    assert len(widget.frames) == n
    widget.set_params(curvature_weight=0.0, seeds=[(CENTRE_MM, 3.0)])
    second = arr(widget.result)  # parameters changed since: runs again
    speed = intensity_region(volume, lower=500, upper=3000)
    expected = region_competition(speed, [Sphere(CENTRE_MM, 3.0)], curvature_weight=0.0, every=2)
    np.testing.assert_array_equal(second, arr(expected))
    assert first.sum() > 0


def test_seeds_by_coordinates_and_by_clicks(widget):
    assert len(widget.seeds) == 1
    widget.set_params(plane="axial", index=int(CENTRE[2]))

    def send(typ, row, col, buttons=1):  # as the browser sends it: figure pixels, y from the top
        mouse(widget, "ctkit-snake-canvas", typ, row, col, buttons=buttons)

    widget.set_params(radius_mm=1.5, label=2)
    send("button_press", 18.0, 30.0)  # click mode "add"
    send("button_release", 18.0, 30.0, buttons=0)
    assert len(widget.seeds) == 2
    s = widget.seeds[1]
    np.testing.assert_allclose(s.center_mm, world((30.0, 18.0, CENTRE[2])), atol=0.51)
    assert (s.radius_mm, s.label) == (1.5, 2)
    control(widget, "ctkit-snake-click").value = "move"
    send("button_press", 22.0, 20.0)
    send("motion_notify", 21.0, 26.0)  # dragged
    send("button_release", 21.0, 26.0, buttons=0)
    assert len(widget.seeds) == 2
    np.testing.assert_allclose(widget.seeds[1].center_mm, world((26.0, 21.0, CENTRE[2])), atol=0.51)
    # the text fields follow the selected seed; typing in them moves it
    assert abs(control(widget, "ctkit-snake-seed-x").value - widget.seeds[1].center_mm[0]) < 1e-9
    control(widget, "ctkit-snake-seed-radius").value = 2.5
    assert widget.seeds[1].radius_mm == 2.5
    control(widget, "ctkit-snake-seeds").index = 0
    control(widget, "ctkit-snake-seed-z").value = CENTRE_MM[2] + 1.5
    assert widget.seeds[0].center_mm[2] == CENTRE_MM[2] + 1.5
    before = widget.slice_png()
    widget.remove_seed(1)
    assert len(widget.seeds) == 1 and changed(before, widget.slice_png()) > 0.0
    # two competing labels: both grow, the result holds both
    widget.add_seed(world(CENTRE + [5, 0, 0]), radius_mm=1.5, label=2)
    labels = arr(widget.result)
    assert set(np.unique(labels)) == {0, 1, 2}


def test_seed_circles_drawn_in_the_slice(widget):
    idx = int(CENTRE[2])
    widget.set_params(index=idx)
    circles = widget._seed_circles("axial", idx)
    assert len(circles) == 1
    row, col, r, _, _ = circles[0]
    assert (row, col, r) == pytest.approx((CENTRE[1], CENTRE[0], 2.0))
    assert widget._seed_circles("axial", idx + 2) == []  # 3 mm away from a 2 mm seed
    # coronal: superior up, the seed on the same spot
    row, col, depth = __import__("widgets.edit", fromlist=["x"]).index_to_plane(
        (48, 40, 24), "coronal", world_to_index(geometry(widget.volume), np.asarray(CENTRE_MM)[None])[0])
    assert (row, col, depth) == pytest.approx((23 - CENTRE[2], CENTRE[0], CENTRE[1]))


def test_errors_are_reported(volume):
    w = SnakeWidget(volume, lower=500, upper=3000, view_size=(80, 80), canvas_px=80)
    try:
        with pytest.raises(ParameterError, match="seed"):
            w.run()
        for kwargs, match in [({"curvature_weight": -1}, "curvature"), ({"propagation_weight": 0}, "propagation"),
                              ({"n_iter": 2.5}, "n_iter"), ({"every": 0}, "every"), ({"lower": 4000}, "above"),
                              ({"seeds": [((0, 0, 0), -1.0)]}, "radius"), ({"plane": "x"}, "plane"),
                              ({"roi": (1, 2)}, "roi"), ({"window": "nope"}, "window"), ({"label": 300}, "label")]:
            with pytest.raises(ParameterError, match=match):
                w.set_params(**kwargs)
        w.set_params(seeds=[(world((2, 2, 2)), 1.0)])  # in the air: the speed is negative there
        w.run(blocking=True)
        assert w.state == "idle" and "negative" in control(w, "ctkit-snake-status").value
        with pytest.raises(InputError, match="negative"):
            w.result  # noqa: B018
    finally:
        w.close()


def test_leak_warning_is_shown_not_raised(volume):
    w = SnakeWidget(volume, lower=-2000, upper=3000, seeds=[(CENTRE_MM, 2.0)], n_iter=200, every=10,
                    view_size=(80, 80), canvas_px=80)
    try:
        w.run(blocking=True)
        assert "border" in control(w, "ctkit-snake-status").value
    finally:
        w.close()


def test_static_png_and_no_display(monkeypatch, volume):
    import IPython.display

    shown = []
    monkeypatch.setattr(IPython.display, "display", lambda *a, **k: shown.append(a))
    w = SnakeWidget(volume, seeds=[(CENTRE_MM, 2.0)], view_size=(100, 100), canvas_px=100)
    try:
        assert shown == []
        bundle = mime(w)
        assert base64.b64decode(bundle["image/png"])[:4] == b"\x89PNG"
        assert "application/vnd.jupyter.widget-view+json" in bundle
        assert bundle["text/plain"].startswith("SnakeWidget(1 seeds")
        assert pixels(w.png()).shape[1] == 200
    finally:
        w.close()


def test_the_speed_window_is_the_shared_hu_range_control(widget, volume):
    """Slider, typed bounds and fine mode set the snake's lower/upper; a speed given disables them."""
    slider = control(widget, "ctkit-snake-range")
    assert slider.value == (500.0, 3000.0) and slider.step == 1
    control(widget, "ctkit-snake-range-lower").value = 612.0  # typed
    assert widget.get_params()["segment__lower"] == 612.0 and slider.value == (612.0, 3000.0)
    control(widget, "ctkit-snake-range-fine").value = True
    fine = control(widget, "ctkit-snake-range-fine-upper")
    assert (fine.min, fine.max) == (2900.0, 3071.0)
    fine.value = 2950.0
    assert widget.get_params()["segment__upper"] == 2950.0
    widget.set_params(lower=-5000)  # from code: the slider widens
    assert slider.min == -5000 and control(widget, "ctkit-snake-range-lower").value == -5000
    speed = intensity_region(volume, lower=500, upper=3000)
    given = SnakeWidget(volume, speed=speed, view_size=(80, 80), canvas_px=80)
    try:
        assert control(given, "ctkit-snake-range").disabled and control(given, "ctkit-snake-range-upper").disabled
    finally:
        given.close()
