"""End to end in a real browser, in one JupyterLab page set up as a lecturer's: figures, stderr, keys, speed, lambda.

The server and its kernel inherit none of the test process's choices (no
``MPLBACKEND``, ``PYVISTA_OFF_SCREEN``, ``VTK_DEFAULT_OPENGL_WINDOW`` nor
``PYTEST_CURRENT_TEST``), so the page shows what a student's would:

1. a matplotlib ``plt.show()`` after a slice widget was made is a picture
   (an ``<img>``), not the text ``<Figure size ... with N Axes>``;
2. the slice viewer's keys on the SnakeWidget's canvas: ``2``/``3``/``a``
   choose the plane (and stay out of JupyterLab's own ``a``: insert a cell),
   the arrows and page up/down step the slice, ``v`` toggles three views;
   its window menu's presets (soft tissue, bone) change the picture;
3. the snake's speed toggle shows the speed image (ITK-SNAP's blue where the
   bubbles shrink) and a click on it still places a bubble; the seed removed
   with the button comes back with Ctrl+Z;
4. SurfaceWidget shows the paper's lambda next to its relaxation factor, and
   a shrinking setting typed in (0.73) brings the report's warning;
5. no stderr output anywhere on the page once the 3-D views were drawn (the
   red ``vtkXOpenGLRenderWindow ... bad X server connection`` box that VTK
   prints when the kernel's first render window tries X: the SurfaceWidget,
   the first cell, makes it).

Each latency is measured in the page, from the browser event (key, click,
menu change) to the first frame whose canvas pixels differ (as in
``test_browser_slices.py``); the typed relaxation factor to the warning's
text. The medians are printed; the test checks what each action did.
"""

import json
import os
import re
import statistics
import time

import numpy as np
import pytest

from tests.widgets._browser import (
    KERNEL_EXEC, chromium, frame_latency, lab_server, open_in_lab, pixels, wait_slice_drawn, write_notebook)

pytestmark = pytest.mark.slow

CELLS = [
    "import matplotlib.pyplot as plt\n"
    "from ctkit import data\n"
    "import widgets\n"
    "ph = data.vertebra(size=(96, 88, 32), spacing=(0.6, 0.6, 1.25), noise_hu=0.0)\n"
    "surf = widgets.SurfaceWidget(ph.labels, method='laplacian', relaxation_factor=0.1, n_iter=5, reduction=50)\n"
    "surf",
    "snake = widgets.SnakeWidget(ph.image, lower=226, upper=3071, seeds=[((28.8, 26.4, 20.0), 2.0)], canvas_px=400)\n"
    "snake",
    "plt.figure(figsize=(3, 2))\n"
    "plt.plot([0, 1, 2], [2, 0, 1])\n"
    "plt.show()",
]

CANVAS = ".ctkit-snake-canvas canvas"
REPORT = ("import json; v = snake.get_view(); print(json.dumps({'plane': v['plane'], 'index': v['index'], "
          "'window': v['window'], 'panes': snake._canvas.panes, 'speed': snake._w_speed.value, "
          "'seeds': [list(s.center_mm) for s in snake.seeds]}))")
# what JupyterLab shows of a cell's stderr (the red box)
STDERR = '.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]'

# Arm a watcher: the ms from the next Enter to the first frame in which `sel`'s text holds `text`.
ARM_TEXT = """([sel, text]) => {
  window.ctkitText = null;
  document.addEventListener("keydown", (ev) => {
    if (ev.key !== "Enter") return;
    const t0 = performance.now();
    const loop = () => {
      const t = performance.now() - t0, el = document.querySelector(sel);
      if (el && el.textContent.includes(text)) { window.ctkitText = t; return; }
      if (t > 20000) { window.ctkitText = -1; return; }
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }, {capture: true, once: true});
}"""


@pytest.fixture
def lab(tmp_path):
    """A private JupyterLab whose kernels choose their matplotlib backend and VTK render window themselves.

    Without ``PYTEST_CURRENT_TEST`` too: under it ipykernel does not forward
    what C code writes to the process's stderr (VTK's warnings) to the page.
    """
    import shutil

    if shutil.which("chromium") is None:
        pytest.fail("Debian chromium not found: run `bash binder/setup.sh` (installs it)")
    with lab_server(tmp_path, drop_env=("MPLBACKEND", "PYVISTA_OFF_SCREEN", "VTK_DEFAULT_OPENGL_WINDOW",
                                        "PYTEST_CURRENT_TEST", "PYTEST_VERSION")) as lab:
        yield lab


def _report(page) -> dict:
    return json.loads(page.evaluate(KERNEL_EXEC, REPORT))


def _latency(page, event: str, action, what: str) -> float:
    """Milliseconds from the next ``event`` (which ``action`` makes) to a changed frame of the snake's canvas."""
    return frame_latency(page, CANVAS, event, action, what=what)


def _until(page, what: str, ok, timeout: float = 10.0) -> dict:
    """The kernel's report once ``ok(report)`` holds (an AssertionError naming ``what`` with it after ``timeout``)."""
    end = time.monotonic() + timeout
    while True:
        r = _report(page)
        if ok(r):
            return r
        if time.monotonic() > end:
            raise AssertionError(f"{what}: {r}")
        time.sleep(0.05)


def _blue(rgb: np.ndarray) -> float:
    """Share of the speed image's blue (speed -1, where bubbles shrink) in a picture."""
    return float(((rgb[..., 2] - rgb[..., 0]) > 100).mean())


def test_figures_keys_speed_overlay_lambda_and_no_stderr_in_one_jupyterlab_page(lab):
    write_notebook(lab["root"] / "keys.ipynb", CELLS)
    with chromium(lab["tmp"] / "chromium-profile", viewport=(1280, 800)) as ctx:
        page = open_in_lab(ctx, lab, "keys.ipynb")
        canvas = page.locator(CANVAS).first
        canvas.wait_for(state="visible", timeout=60_000)
        wait_slice_drawn(canvas, "the snake's view")
        cells = page.locator(".jp-Notebook .jp-CodeCell")
        n_cells = cells.count()

        # 1. the figure after the slice widget: a picture in the page
        prompt = cells.nth(2).locator(".jp-InputPrompt")
        end = time.monotonic() + 30
        while time.monotonic() < end and not re.search(r"\[\d+\]", prompt.inner_text()):  # "[ ]", "[*]": not run yet
            time.sleep(0.1)
        figure = cells.nth(2).locator(".jp-OutputArea-output")
        text = " ".join(figure.all_inner_texts())
        assert "<Figure size" not in text, f"plt.show() after a slice widget printed {text!r}, not the figure"
        img = figure.locator("img")
        assert img.count() == 1 and img.evaluate("(i) => i.naturalWidth") > 100, "no figure in the page"

        # 2. the slice viewer's keys, on the canvas with the focus (no click: a click places a seed)
        ms = {}
        canvas.focus()
        start = _report(page)
        assert start["plane"] == "axial"
        for key, plane in (("2", "coronal"), ("3", "sagittal"), ("a", "axial")):
            ms.setdefault("plane keys (2, 3, a)", []).append(
                _latency(page, "keydown", lambda key=key: page.keyboard.press(key), f"key {key}"))
            _until(page, f"key {key!r} did not choose the {plane} plane", lambda r, plane=plane: r["plane"] == plane)
        assert cells.count() == n_cells, "a key on the slice view reached JupyterLab (a cell was inserted)"
        index = _report(page)["index"]
        for key, step in (("ArrowDown", -1), ("PageDown", -1), ("PageUp", 1), ("ArrowUp", 1), ("ArrowUp", 1)):
            ms.setdefault("slice keys (arrows, page up/down)", []).append(
                _latency(page, "keydown", lambda key=key: page.keyboard.press(key), f"key {key}"))
            index += step
            _until(page, f"key {key} did not step the slice to {index}", lambda r, i=index: r["index"] == i)
        width = canvas.bounding_box()["width"]
        ms["v: three views"] = [_latency(page, "keydown", lambda: page.keyboard.press("v"), "key v")]
        _until(page, "key v did not show three views", lambda r: r["panes"] == 3)
        end = time.monotonic() + 10
        while time.monotonic() < end and canvas.bounding_box()["width"] < 1.4 * width:
            time.sleep(0.05)
        assert canvas.bounding_box()["width"] > 1.4 * width, "three views did not widen the canvas"
        ms["v: three views"].append(_latency(page, "keydown", lambda: page.keyboard.press("v"), "key v again"))
        _until(page, "key v again did not go back to one view", lambda r: r["panes"] == 1)

        menu = page.locator(".ctkit-snake .ctkit-viewer-window select")
        for preset, window in (("soft tissue", [40.0, 400.0]), ("bone", [400.0, 1800.0])):
            before = pixels(canvas)
            ms.setdefault("window preset (menu)", []).append(
                _latency(page, "change", lambda p=preset: menu.select_option(p), f"preset {preset}"))
            _until(page, f"preset {preset} did not set the window {window}", lambda r, w=window: r["window"] == w)
            time.sleep(0.2)
            assert float(np.abs(pixels(canvas) - before).mean()) > 2.0, f"preset {preset}: the picture kept its grey"

        # 3. the speed image while bubbles are placed; undo of a removed seed
        grey = pixels(canvas)
        speed = page.locator(".ctkit-snake-speed")
        ms["speed toggle"] = [_latency(page, "click", speed.click, "the speed toggle")]
        _until(page, "the speed toggle is not on", lambda r: r["speed"])
        time.sleep(0.2)
        shown = pixels(canvas)
        assert _blue(grey) < 0.01 and _blue(shown) > 0.2, (_blue(grey), _blue(shown))
        n_seeds = len(_report(page)["seeds"])
        canvas.scroll_into_view_if_needed()
        box = canvas.bounding_box()
        x, y = box["x"] + box["width"] * 0.4, box["y"] + box["height"] * 0.55
        ms["click: a bubble on the speed image"] = [
            _latency(page, "mousedown", lambda: page.mouse.click(x, y), "a click on the speed image")]
        placed = _until(page, "a click on the speed image placed no seed",
                        lambda r: len(r["seeds"]) == n_seeds + 1)["seeds"]
        assert _blue(pixels(canvas)) > 0.2, "the speed image went away when a bubble was placed"
        page.locator(".ctkit-snake-remove-seed").click()
        _until(page, "the remove button did not remove the seed placed", lambda r: len(r["seeds"]) == n_seeds)
        canvas.focus()
        ms["ctrl+z: the removed seed back"] = [
            _latency(page, "keydown", lambda: page.keyboard.press("Control+z"), "ctrl+z")]
        _until(page, "ctrl+z did not bring the removed seed back", lambda r: r["seeds"] == placed)

        # 4. the paper's lambda next to the relaxation factor; a shrinking setting warns
        paper = page.locator(".ctkit-surface-lambda-paper")
        report = page.locator(".ctkit-surface-report")
        paper.wait_for(state="visible", timeout=30_000)
        assert "paper's λ ≈ 0.0167" in paper.inner_text(), paper.inner_text()  # 0.1 / 6 neighbours
        end = time.monotonic() + 20
        while time.monotonic() < end and "volume change" not in report.inner_text():
            time.sleep(0.1)
        assert "volume change" in report.inner_text() and "warning" not in report.inner_text(), report.inner_text()
        readout = page.locator(".ctkit-surface-lambda .widget-readout")
        readout.click()
        page.keyboard.press("Control+A")
        page.keyboard.type("0.73")
        page.evaluate(ARM_TEXT, [".ctkit-surface-report", "warning: the surface has shrunk"])
        page.keyboard.press("Enter")
        end = time.monotonic() + 25
        while time.monotonic() < end and page.evaluate("() => window.ctkitText") is None:
            time.sleep(0.05)
        warn_ms = page.evaluate("() => window.ctkitText")
        assert warn_ms is not None and warn_ms >= 0, f"no shrink warning at 0.73: {report.inner_text()!r}"
        assert "paper's λ ≈ 0.122" in paper.inner_text(), paper.inner_text()  # 0.73 / 6
        ms["relaxation factor typed -> shrink warning"] = [warn_ms]

        # 5. no stderr box on the page, the 3-D views drawn
        for view in page.locator("img.ctkit-3d-view").all():
            assert view.evaluate("(i) => i.complete && i.naturalWidth > 0"), "a 3-D view did not draw"
        boxes = page.locator(STDERR)
        assert boxes.count() == 0, f"stderr on the page: {boxes.all_inner_texts()}"

    print("\nslice viewer keys, menu, speed image and SurfaceWidget in the browser, event -> changed frame "
          "(ms, median of the runs):")
    for what, runs in ms.items():
        print(f"  {what}: {statistics.median(runs):.0f} ms  (runs: {', '.join(f'{v:.0f}' for v in runs)})")
    print(f"  load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
