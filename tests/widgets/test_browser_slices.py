"""End to end in a real browser: the slice viewer's keys, zoom, pan, window and crosshair, with their latencies.

Same set-up as ``test_browser.py`` (its private JupyterLab fixture, Debian's
Chromium driven by Playwright). Each latency is measured in the page: from
the browser event (key, wheel, mouse button or move) to the first frame in
which the canvas's pixels differ. Zoom, pan and the crosshair's lines are
drawn by the viewer's front end at once; a slice step shows the slice the
kernel rendered ahead at once too, and the kernel's own frame of it follows;
a window drag goes to the kernel and comes back as a new raw picture. For the
slice step and the crosshair also the time until the kernel's new slice is
drawn (the canvas's picture count). The
medians are printed; the test checks what each action did (slice, limits,
window, crosshair), not times.
"""

import json
import os
import statistics
import time

import pytest

from tests.widgets._browser import (
    KERNEL_EXEC, REPO, chromium, frame_latency, open_in_lab, wait_slice_drawn, write_notebook)
from tests.widgets.test_browser import lab  # noqa: F401 - a fixture

pytestmark = pytest.mark.slow

CELLS = [
    "from ctkit import data\n"
    "from widgets import VolumeViewer\n"
    "ph = data.vertebra(size=(200, 180, 60), spacing=(0.35, 0.35, 0.8))\n"
    "v = VolumeViewer(ph.image, labels=ph.labels, canvas_px=480)\n"
    "v",
]

REPORT = ("import json; c = v._canvas; print(json.dumps({'params': v.get_params(), 'panes': c.panes, "
          "'limits': c.view_limits(), 'crosshair': c.crosshair, 'draw_s': c.draw_seconds, "
          "'picture_bytes': [0 if p.image is None else p.image.nbytes for p in c.views], 'cursor': v.cursor}))")


CANVAS = ".ctkit-viewer-canvas canvas"

# The canvas's pixel checksum (as _browser.FRAME_WATCH takes it) and its count of the kernel's pictures.
SUM = """(sel) => {
  const cv = document.querySelector(sel), d = cv.getContext("2d").getImageData(0, 0, cv.width, cv.height).data;
  let s = 0;
  for (let i = 0; i < d.length; i += 7) s = (s * 31 + d[i]) | 0;
  return [s, cv.dataset.pictures];
}"""


def _latency(page, event: str, action, *, picture: bool = False) -> float:
    ms = frame_latency(page, CANVAS, event, action, picture=picture, what=f"the {event}")
    time.sleep(0.15)  # let the frame settle before the next action
    return ms


def _report(page) -> dict:
    return json.loads(page.evaluate(KERNEL_EXEC, REPORT))


def _mm_at(limits, box, x, y):
    """The (x, y) mm under page point (x, y) of the one-view canvas at ``box``, with the view's ``limits``."""
    from widgets._base.viewgeom import view_transform

    _, (a, d, e, f) = view_transform((0, 0, box["width"], box["height"]), limits)
    return (x - box["x"] - e) / a, (y - box["y"] - f) / d


def test_slice_zoom_pan_window_and_crosshair_latencies_in_jupyterlab(lab):  # noqa: F811 - the fixture
    write_notebook(lab["root"] / "slices.ipynb", CELLS)
    with chromium(lab["tmp"] / "chromium-profile", viewport=(1280, 800)) as ctx:
        page = open_in_lab(ctx, lab, "slices.ipynb")
        canvas = page.locator(CANVAS).first
        canvas.wait_for(state="visible", timeout=60_000)
        wait_slice_drawn(canvas)
        box = canvas.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.click(cx, cy)  # focus the canvas for its keys
        time.sleep(0.3)
        box = canvas.bounding_box()  # where it is once its cell is active (the notebook may have scrolled)
        cx, cy = round(box["x"] + box["width"] / 2), round(box["y"] + box["height"] / 2)  # whole pixels, as events
        start = _report(page)["params"]["index"]
        ms = {}

        first, kernel = [], []
        for _ in range(4):  # the first frame (the slice the kernel rendered ahead), and the kernel's own
            count = page.evaluate(SUM, CANVAS)[1]
            first.append(_latency(page, "keydown", lambda: page.keyboard.press("ArrowUp")))
            shown = page.evaluate("() => window.ctkitSum")
            end = time.monotonic() + 10
            while time.monotonic() < end and page.evaluate(SUM, CANVAS)[1] == count:
                time.sleep(0.02)
            time.sleep(0.1)
            assert page.evaluate(SUM, CANVAS)[0] == shown, "the kernel's frame differs from the slice shown ahead"
            kernel.append(_latency(page, "keydown", lambda: page.keyboard.press("ArrowUp"), picture=True))
        ms["slice (arrow key)"] = first
        ms["slice (... the kernel's frame of it)"] = kernel
        assert _report(page)["params"]["index"] == start + 8

        full = _report(page)["limits"]

        def zoom():
            page.mouse.move(cx + 40, cy - 30)
            page.keyboard.down("Control")
            page.mouse.wheel(0, -120)
            page.keyboard.up("Control")

        ms["zoom (ctrl + wheel)"] = [_latency(page, "wheel", zoom) for _ in range(3)]
        r = _report(page)
        zoomed = r["limits"]
        assert abs(zoomed[0][1] - zoomed[0][0]) < 0.6 * abs(full[0][1] - full[0][0])
        assert r["params"]["index"] == start + 8  # the wheel with Ctrl did not step the slice
        # the point under the mouse stayed there (the browser's zoom, told to the kernel)
        assert _mm_at(zoomed, box, cx + 40, cy - 30) == pytest.approx(_mm_at(full, box, cx + 40, cy - 30), abs=0.05)

        pan = []
        page.mouse.move(cx, cy)
        page.mouse.down(button="middle")
        for k in range(3):
            pan.append(_latency(page, "mousemove", lambda k=k: page.mouse.move(cx - 30 * (k + 1), cy)))
        page.mouse.up(button="middle")
        ms["pan (middle drag)"] = pan
        panned = _report(page)["limits"]
        assert panned[0][0] > zoomed[0][0] and panned[1] == pytest.approx(zoomed[1])
        # the voxel under the mouse in the zoomed and panned view: the read-out names it
        hx, hy = cx + 70, cy + 50
        page.mouse.move(hx, hy)
        x_mm, y_mm = _mm_at(panned, canvas.bounding_box(), hx, hy)
        want = [round(x_mm / 0.35), round(y_mm / 0.35), start + 8]
        end, got = time.monotonic() + 10, None
        while time.monotonic() < end:
            got = (_report(page)["cursor"] or {}).get("ijk")
            if got is not None and list(got) == want:
                break
            time.sleep(0.1)
        assert got is not None and list(got) == want, (got, want)

        window = []
        page.mouse.move(cx, cy)
        page.mouse.down(button="right")
        for k in range(3):
            window.append(_latency(page, "mousemove", lambda k=k: page.mouse.move(cx + 25 * (k + 1), cy)))
        page.mouse.up(button="right")
        ms["window (right drag)"] = window
        assert _report(page)["params"]["window"][1] > 1800.0

        page.keyboard.press("r")  # reset the view
        page.locator(".ctkit-viewer-layout button", has_text="3 views").click()
        end = time.monotonic() + 20
        while time.monotonic() < end and canvas.bounding_box()["width"] < 1.4 * box["width"]:
            time.sleep(0.1)
        wide = canvas.bounding_box()
        assert wide["width"] > 1.4 * box["width"], "the three-view layout did not widen the canvas"
        r = _report(page)
        assert r["panes"] == 3 and r["limits"] == full
        # a click in the small coronal view (top right): the crosshair moves, the axial slice follows
        sx, sy = wide["x"] + wide["width"] * 5 / 6, wide["y"] + wide["height"] / 4
        cross, follow, seen = [], [], []
        for k in range(3):
            cross.append(_latency(page, "mousedown", lambda k=k: page.mouse.click(sx - 20 * k, sy - 15 + 20 * k)))
            seen.append(_report(page)["crosshair"])
            follow.append(_latency(page, "mousedown", lambda k=k: page.mouse.click(sx - 20 * k, sy + 5 + 20 * k),
                                   picture=True))
            seen.append(_report(page)["crosshair"])
        ms["crosshair (click in a small view: its lines)"] = cross
        ms["crosshair (... and the large view's new slice)"] = follow
        assert len({tuple(c) for c in seen}) == len(seen), f"the crosshair did not move at every click: {seen}"
        r = _report(page)
        kernel_ms = [1000 * t for t in r["draw_s"]]
        if os.environ.get("CTKIT_UPDATE_FIGURES") == "1":  # the README's picture of the three views
            page.evaluate("() => document.querySelectorAll('.Toastify').forEach((e) => e.remove())")
            count = page.evaluate(SUM, CANVAS)[1]
            page.mouse.click(sx, sy)  # the crosshair through the vertebra's middle: the axial view shows all of it
            end = time.monotonic() + 10
            while time.monotonic() < end and page.evaluate(SUM, CANVAS)[1] == count:
                time.sleep(0.05)
            page.mouse.move(wide["x"] + wide["width"] * 0.3, wide["y"] + wide["height"] * 0.45)  # the read-out
            time.sleep(1.0)
            page.screenshot(path=str(REPO / "notebooks" / "figures" / "widget_slices.png"))
        assert r["params"]["index"] == r["crosshair"][2] != start + 8

    print("\nslice viewer latencies in the browser, event -> new frame (ms, median of the runs):")
    for what, runs in ms.items():
        print(f"  {what}: {statistics.median(runs):.0f} ms  (runs: {', '.join(f'{v:.0f}' for v in runs)})")
    print(f"  the kernel's share of a frame (state and raw pictures packed and sent): median "
          f"{statistics.median(kernel_ms):.1f} ms over {len(kernel_ms)} frames; pictures of "
          f"{', '.join(f'{b / 1024:.0f}' for b in r['picture_bytes'])} KiB (raw RGB); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
