"""End to end in a real browser: paint one stroke on the EditWidget's slice with the mouse in JupyterLab.

Same set-up as ``test_browser.py`` (its private JupyterLab fixture, Debian's
Chromium driven by Playwright, Lab's default settings): the mouse events go
from ipympl's canvas in the browser over the widget's comm to the kernel,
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
        assert (before.min(axis=2) > 200).mean() > 0.05, "the slice never showed in the ipympl canvas"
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
