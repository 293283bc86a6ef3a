"""End to end in a real browser: two clicks seed two bones on the GrowWidget's slice in JupyterLab, Run grows them.

Same set-up as ``test_browser_edit.py`` (the private JupyterLab of
``test_browser.py``, comms over subshells, Debian's Chromium): the clicks go
from the slice viewer's canvas over the widget's comm to the kernel, the label is
chosen in the widget's dropdown, and the Run button grows the labels in a
background thread whose slice and 3-D views come back to the page.
"""

import json
import time

import pytest

from tests.widgets._browser import KERNEL_EXEC, chromium, open_in_lab, write_notebook
from tests.widgets._browser import changed as _changed
from tests.widgets._browser import pixels as _pixels
from tests.widgets.test_browser import lab  # noqa: F401 - a fixture

pytestmark = pytest.mark.slow

# two 700 HU blocks side by side along x, a 140 HU joint at x index 30; 2 mm voxels (the work grid's)
CELLS = [
    "import numpy as np\n"
    "from ctkit.convert import array_to_image\n"
    "from widgets import GrowWidget\n"
    "a = np.full((14, 40, 60), -100, np.int16); a[3:11, 8:32, 5:55] = 700; a[3:11, 8:32, 30] = 140\n"
    "w = GrowWidget(array_to_image(a, spacing=(2.0, 2.0, 2.5)), labels={1: 'left', 2: 'right'}, radius_mm=3.0,\n"
    "               index=7, canvas_px=400, view_size=(300, 300))\n"
    "w",
]

REPORT = ("import json, numpy as np, SimpleITK as sitk\n"
          "lab = sitk.GetArrayFromImage(w._result) if w._result is not None else None\n"
          "print(json.dumps({'seeds': [[round(v, 1) for v in s.center_mm] + [s.label] for s in w.seeds], "
          "'state': w.state, 'current': w._w_label.value, 'labels': [] if lab is None else sorted(np.unique(lab).tolist()), "
          "'left': None if lab is None else int(lab[7, 20, 15]), 'right': None if lab is None else int(lab[7, 20, 45])}))")


def _report(page) -> dict:
    return json.loads(page.evaluate(KERNEL_EXEC, REPORT))


def test_click_two_seeds_and_grow_them_in_jupyterlab(lab):  # noqa: F811 - the fixture imported above
    write_notebook(lab["root"] / "grow.ipynb", CELLS)
    with chromium(lab["tmp"] / "chromium-profile") as ctx:
        page = open_in_lab(ctx, lab, "grow.ipynb")
        canvas = page.locator(".ctkit-grow-canvas canvas").first
        canvas.wait_for(state="visible", timeout=60_000)
        end = time.monotonic() + 30  # the first frame: the blocks grey on black
        while time.monotonic() < end and (_pixels(canvas).max(axis=2) > 60).mean() < 0.05:
            time.sleep(0.1)
        assert (_pixels(canvas).max(axis=2) > 60).mean() > 0.05, "the slice never showed in the viewer's canvas"
        box = canvas.bounding_box()
        # the 60 x 40 voxel slice (120 x 80 mm) fills the width of the square figure, centred in height

        def at(col):
            return box["x"] + box["width"] * (col + 0.5) / 60, box["y"] + box["height"] / 2

        page.mouse.click(*at(15))  # label 1, "left", is selected
        page.locator(".ctkit-grow-label select").select_option(label="2: right")
        end = time.monotonic() + 30  # the choice reaches the kernel before the next click does
        while time.monotonic() < end and _report(page)["current"] != 2:
            time.sleep(0.2)
        page.mouse.click(*at(45))
        rep, end = {}, time.monotonic() + 20
        while time.monotonic() < end:
            rep = _report(page)
            if len(rep["seeds"]) == 2:
                break
            time.sleep(0.2)
        assert [s[3] for s in rep["seeds"]] == [1, 2], rep
        assert abs(rep["seeds"][0][0] - 30.0) <= 2.0 and abs(rep["seeds"][1][0] - 90.0) <= 2.0  # x in mm

        before = _pixels(canvas)
        t0 = time.perf_counter()
        page.locator(".ctkit-grow-run").click()
        end = time.monotonic() + 60
        while time.monotonic() < end:
            rep = _report(page)
            if rep["state"] in ("done", "failed"):
                break
            time.sleep(0.2)
        grown_s = time.perf_counter() - t0
        assert rep["state"] == "done" and rep["labels"] == [0, 1, 2], rep
        assert (rep["left"], rep["right"]) == (1, 2)
        page.locator(".ctkit-grow-status", has_text="labels grown").wait_for(timeout=90_000)
        end = time.monotonic() + 20  # the labels come to the slice in the page
        while time.monotonic() < end and _changed(before, _pixels(canvas)) < 0.05:
            time.sleep(0.1)
        assert _changed(before, _pixels(canvas)) > 0.05
        print(f"\nRun -> labels grown (background thread, read from the kernel): {grown_s:.1f} s")

        # the bone threshold typed into the HU range reaches the kernel; the labels are then out of date
        entry = page.locator(".ctkit-grow-lower-hu input")
        entry.fill("400")
        entry.press("Enter")
        end, p = time.monotonic() + 20, None
        while time.monotonic() < end:
            p = json.loads(page.evaluate(KERNEL_EXEC, "import json; print(json.dumps(w.get_params()))"))
            if p["segment__lower_hu"] == 400.0:
                break
            time.sleep(0.2)
        assert p["segment__lower_hu"] == 400.0 and p["segment__fill_hu"] == 40.0, p
        page.locator(".ctkit-grow-status", has_text="changed since").wait_for(timeout=20_000)
        readout = page.locator(".ctkit-grow-hu .widget-readout").inner_text().replace(" ", "")
        assert readout == "40–400", readout
        print(f"typed bone threshold 400 HU -> kernel and slider ({readout})")
