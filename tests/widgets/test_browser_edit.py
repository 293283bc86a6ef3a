"""End to end in a real browser: paint one stroke on the EditWidget's slice with the mouse in JupyterLab,
then drive each Segment-Editor tool by mouse on the same widget (brush within an HU range, scissors,
islands, undo) and watch the 3-D view of the label follow.

Same set-up as ``test_browser.py`` (its private JupyterLab fixture, Debian's
Chromium driven by Playwright, Lab's default settings): the mouse events go
from the slice viewer's canvas in the browser over the widget's comm to the kernel,
which paints through the edit log and sends the new slice back.
"""

import json
import re
import time

import pytest

from tests.widgets._browser import KERNEL_EXEC, chromium, open_in_lab, write_notebook
from tests.widgets._browser import changed as _changed
from tests.widgets._browser import pixels as _pixels
from tests.widgets.test_browser import lab  # noqa: F401 - a fixture

pytestmark = pytest.mark.slow

CELLS = [
    "from ctkit import data\n"
    "from widgets.edit import EditWidget\n"
    "ph = data.sphere(size=(64, 64, 24), radius_mm=12.0)\n"
    "w = EditWidget(ph.image, label=2, radius_mm=2.5, canvas_px=400)\n"
    "w",
]

REPORT = ("import json, numpy as np, SimpleITK as sitk\n"
          "print(json.dumps({'counts': {str(k): v for k, v in w.label_counts().items()}, "
          "'edits': w.log.n_edits, 'steps': len(w.log.steps), "
          "'replay_ok': bool(np.array_equal(sitk.GetArrayFromImage(w.replay()), sitk.GetArrayFromImage(w.result))), "
          "'truth': int(sitk.GetArrayViewFromImage(w.result).sum())}))")


def _count(text: str) -> int:
    m = re.search(r"label 2: ([\d,]+) voxels", text)
    return int(m.group(1).replace(",", "")) if m else -1


def test_paint_one_stroke_with_the_mouse_in_jupyterlab(lab):  # noqa: F811 - the fixture imported above
    write_notebook(lab["root"] / "edit.ipynb", CELLS)
    with chromium(lab["tmp"] / "chromium-profile") as ctx:
        page = open_in_lab(ctx, lab, "edit.ipynb")
        canvas = page.locator(".ctkit-edit-canvas canvas").first
        info = page.locator(".ctkit-edit-info")
        canvas.wait_for(state="visible", timeout=60_000)
        # the first frame: the ball (1000 HU) bright on the black background
        end = time.monotonic() + 30
        while time.monotonic() < end and (_pixels(canvas).min(axis=2) > 200).mean() < 0.05:
            time.sleep(0.1)
        before = _pixels(canvas)
        assert (before.min(axis=2) > 200).mean() > 0.05, "the slice never showed in the viewer's canvas"
        info.wait_for(state="visible", timeout=10_000)
        assert _count(info.inner_text()) == 0

        box = canvas.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        t0 = time.perf_counter()
        page.mouse.move(cx - 60, cy)
        page.mouse.down()
        for dx in range(-50, 61, 10):
            page.mouse.move(cx + dx, cy + dx / 4)
            time.sleep(0.02)
        page.mouse.up()
        count, end = 0, time.monotonic() + 20
        while time.monotonic() < end:
            count = _count(info.inner_text())
            if count > 0:
                break
            time.sleep(0.05)
        readout_s = time.perf_counter() - t0
        assert count > 0, f"the label count did not change: {info.inner_text()!r}"
        # the painted track shows in the canvas (label 2's orange over the grey)
        end = time.monotonic() + 10
        while time.monotonic() < end and _changed(before, _pixels(canvas)) < 0.01:
            time.sleep(0.05)
        after = _pixels(canvas)
        assert _changed(before, after) > 0.01
        assert ((after[..., 0] - after[..., 2]) > 60).mean() > 0.005

        report = json.loads(page.evaluate(KERNEL_EXEC, REPORT))
        assert report["counts"] == {"2": count}
        assert report["edits"] == report["steps"] >= 2  # one paint step per brush dab
        assert report["replay_ok"]
        assert report["truth"] == 2 * count
        print(f"\nmouse stroke -> label count in the read-out: {readout_s * 1000:.0f} ms "
              f"({report['edits']} dabs, {count} voxels)")
        _drive_tools(page, canvas, info)


def _count_of(text: str, label: int) -> int:
    """Voxels of ``label`` in the read-out ("label 3: 1,234 voxels ... other labels 2: 5,678, 4: 9"); -1: absent."""
    counts = {int(k): int(v.replace(",", "")) for k, v in re.findall(r"(\d+): (\d{1,3}(?:,\d{3})*)", text)}
    return counts.get(label, -1)


def _wait(what: str, ok, timeout: float = 20.0) -> float:
    """Seconds until ``ok()`` is true (an AssertionError naming ``what`` after ``timeout``)."""
    t0 = time.perf_counter()
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if ok():
            return time.perf_counter() - t0
        time.sleep(0.03)
    raise AssertionError(f"{what} did not happen within {timeout} s")  # the read-outs: see the page's text


def _path(page, points) -> None:
    page.mouse.move(*points[0])
    page.mouse.down()
    for p in points[1:]:
        page.mouse.move(*p)
        time.sleep(0.02)
    page.mouse.up()


TOOLS_REPORT = (
    "import json, numpy as np, SimpleITK as sitk\n"
    "from scipy import ndimage\n"
    "lab = sitk.GetArrayFromImage(w.result); hu = sitk.GetArrayViewFromImage(w.volume)\n"
    "print(json.dumps({'ops': [s['op'] for s in w.log.steps], 'n3': int((lab == 3).sum()), "
    "'n3_out_of_range': int(((lab == 3) & ((hu < 226) | (hu > 3071))).sum()), "
    "'pieces2': int(ndimage.label(lab == 2, structure=np.ones((3, 3, 3)))[1]), "
    "'replay_ok': bool(np.array_equal(sitk.GetArrayFromImage(w.replay()), lab)), "
    "'last': w.last_update}))")


def _drive_tools(page, canvas, info) -> None:
    """Each tool by mouse on the widget the stroke was painted on; prints each one's latency."""
    view3d = page.locator("img.ctkit-edit-3d")
    view3d.wait_for(state="visible", timeout=10_000)

    def centre():  # the canvas's middle on the screen now (typing in a control may scroll the page)
        canvas.scroll_into_view_if_needed()
        box = canvas.bounding_box()
        return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

    n2 = _count_of(info.inner_text(), 2)
    times = {}
    # 1. the brush within the HU range, label 3, dragged across the ball's edge (1000 HU in, -1000 HU out)
    label = page.locator(".ctkit-edit-label input")
    label.fill("3")
    label.press("Enter")
    page.locator(".ctkit-edit-range-on input").check()
    _wait("label 3 chosen", lambda: "label 3:" in info.inner_text())
    shot3d = _pixels(view3d)
    cx, cy = centre()
    t0 = time.perf_counter()
    _path(page, [(cx + 40 + dx, cy - 30) for dx in range(0, 71, 10)])
    _wait("the range stroke", lambda: _count_of(info.inner_text(), 3) > 0)
    times["brush in HU range"] = time.perf_counter() - t0
    # 2. scissors: a square outline across the first stroke cuts it in two, through every slice
    page.locator(".ctkit-edit-tool button", has_text="scissors").click()
    cx, cy = centre()
    t0 = time.perf_counter()
    _path(page, [(cx - 25, cy - 40), (cx + 5, cy - 40), (cx + 5, cy + 40), (cx - 25, cy + 40)])
    _wait("the scissors' cut", lambda: 0 < _count_of(info.inner_text(), 2) < n2)
    times["scissors"] = time.perf_counter() - t0
    times["3-D view after scissors"] = _wait(
        "the 3-D view following the edits", lambda: _changed(shot3d, _pixels(view3d)) > 0.002) + times["scissors"]
    # 3. islands: keep the piece of label 2 clicked (on the stroke's right part); the left part goes
    page.locator(".ctkit-edit-tool button", has_text="islands").click()
    label.fill("2")
    label.press("Enter")
    _wait("label 2 chosen", lambda: "label 2:" in info.inner_text())
    cut = _count_of(info.inner_text(), 2)
    cx, cy = centre()
    t0 = time.perf_counter()
    page.mouse.click(cx + 45, cy + 45 / 4)
    _wait("the island kept", lambda: 0 < _count_of(info.inner_text(), 2) < cut)
    times["islands: keep selected"] = time.perf_counter() - t0
    kept = _count_of(info.inner_text(), 2)
    # 4. undo brings the other piece back
    t0 = time.perf_counter()
    page.locator(".ctkit-edit-undo").click()
    _wait("undo", lambda: _count_of(info.inner_text(), 2) == cut)
    times["undo"] = time.perf_counter() - t0
    page.locator(".ctkit-edit-redo").click()
    _wait("redo", lambda: _count_of(info.inner_text(), 2) == kept)
    report = json.loads(page.evaluate(KERNEL_EXEC, TOOLS_REPORT))
    assert {"paint_in_range", "scissors", "islands"} <= set(report["ops"]), report["ops"]
    assert report["n3"] > 0 and report["n3_out_of_range"] == 0  # the range brush painted bone only
    assert report["pieces2"] == 1 and report["replay_ok"]
    assert report["last"]["triangles"] > 0
    print("tools by mouse -> read-out (ms): " + ", ".join(f"{k} {v * 1000:.0f}" for k, v in times.items())
          + f"; kernel: 3-D update {report['last']['surface_s'] * 1000:.0f} ms "
          f"({report['last']['triangles']} triangles), last tool {report['last']['tool_s'] * 1000:.0f} ms")
