"""End to end in a real browser: JupyterLab, headless Chromium, the ThresholdWidget's slider.

JupyterLab runs with comms over subshells turned on (``perCommTarget``:
JupyterLab 4.6's default; 4.7 made ``disabled`` the default), the setting
under which widget callbacks leave the kernel's main thread. The slider is moved twice: once with the kernel's own
comm routing, once with the callbacks on the subshell thread, where the 3-D
preview must go through the main-thread hand-over of :mod:`widgets._base.scene`
(a frame drawn on the subshell thread is noise, which the test would catch).
Everything the server writes goes into temporary directories; the user's
Jupyter set-up is neither read nor touched. Playwright drives Debian's
Chromium; its own browsers are never installed.
"""

import json
import shutil
import time

import numpy as np
import pytest

from tests.widgets._browser import (
    KERNEL_EXEC, changed, chromium, lab_server, open_in_lab, pixels, wait_slice_drawn, write_notebook)

_changed, _pixels = changed, pixels
NOTEBOOK_CELLS = [
    "import threading\n"
    "from ctkit import data\n"
    "from widgets.threshold import ThresholdWidget\n"
    "ph = data.vertebra(size=(128, 112, 36), spacing=(0.5, 0.5, 1.0))\n"
    "w = ThresholdWidget(ph.image, lower=226, upper=3071)\n"
    "callback_threads = []\n"
    "w.observe(lambda change: callback_threads.append(threading.current_thread().name))\n"
    "w",
]

# What the kernel reports after a slider move: the range, the render jobs, the callbacks' threads.
REPORT = ("import json; print(json.dumps({'lower': w.lower, 'jobs': w._scene.runner.stats, "
          "'threads': callback_threads}))")

# ipykernel 7.4 (and maybe other releases) routes a frontend comm message to the shell that
# last published on that comm: for a widget built in a cell, the main shell. Other 7.x kernels
# deliver it on the comm target's subshell thread, as do all for comms last used from a
# subshell. Routing by the frontend's subshell id puts the callbacks on the subshell thread,
# so that the main-thread hand-over is what renders the second move.
SUBSHELL_ROUTING = """
from ipykernel.comm.comm import BaseComm
if hasattr(BaseComm, "_reply_subshell_for"):
    BaseComm._reply_subshell_for = lambda self, data, default: default
print("ok")
"""

pytestmark = pytest.mark.slow


@pytest.fixture
def lab(tmp_path):
    """A private JupyterLab on 127.0.0.1 (random port, token); killed at the end."""
    if shutil.which("chromium") is None:
        pytest.fail("Debian chromium not found: run `bash binder/setup.sh` (installs it)")
    with lab_server(tmp_path) as lab:
        yield lab


#: The threshold widget's slice viewer: its canvas.
OVERLAY = ".ctkit-threshold-canvas canvas"
OVERLAY_READY = ("() => { const c = document.querySelector('.ctkit-threshold-canvas canvas');"
                 " return c !== null && c.width > 0 && [...document.querySelectorAll('img.ctkit-3d-view')]"
                 ".every(i => i.complete && i.naturalWidth > 0); }")

# Milliseconds from the Enter key to the first new frame of each view: the 3-D picture's img src changes, the
# slice viewer's canvas pixels differ (a checksum of every 7th byte, each animation frame).
WATCH_SRC = """(overlaySel) => {
  window.ctkitFrames = {};
  let t0 = null;
  const cv = document.querySelector(overlaySel);
  const ctx = cv.getContext("2d");
  const sum = () => { const d = ctx.getImageData(0, 0, cv.width, cv.height).data; let s = 0;
                      for (let i = 0; i < d.length; i += 7) s = (s * 31 + d[i]) | 0; return s; };
  document.addEventListener("keydown", (e) => {
    if (e.key !== "Enter") return;
    t0 = performance.now();
    const base = sum();
    const loop = () => {
      const t = performance.now() - t0;
      if (sum() !== base) { window.ctkitFrames.overlay = t; return; }
      if (t < 20000) requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }, {capture: true, once: true});
  const img = document.querySelector("img.ctkit-3d-view");
  const obs = new MutationObserver(() => {
    if (t0 === null || "3d" in window.ctkitFrames) return;
    window.ctkitFrames["3d"] = performance.now() - t0;
    obs.disconnect();
  });
  obs.observe(img, {attributes: true, attributeFilter: ["src"]});
}"""


def _move_slider(page, readout, view3d, overlay, text: str, timeout: float = 20.0) -> dict:
    """Type ``text`` into the range slider's readout; seconds until each view's pixels changed."""
    before3d, before2d = _pixels(view3d), _pixels(overlay)
    readout.click()
    page.keyboard.press("Control+A")
    page.keyboard.type(text)
    page.evaluate(WATCH_SRC, OVERLAY)
    t0 = time.perf_counter()
    page.keyboard.press("Enter")
    seen = {}
    while time.perf_counter() - t0 < timeout and len(seen) < 2:
        if "overlay" not in seen and _changed(before2d, _pixels(overlay)) > 0.01:
            seen["overlay"] = time.perf_counter() - t0
        if "3d" not in seen and _changed(before3d, _pixels(view3d)) > 0.01:
            seen["3d"] = time.perf_counter() - t0
        time.sleep(0.02)
    time.sleep(0.3)  # a later frame may follow
    seen["background"] = _background_fraction(_pixels(view3d))
    seen.update({f"{k}_frame": v / 1000 for k, v in page.evaluate("() => window.ctkitFrames").items()})
    return seen


def _background_fraction(rgb: np.ndarray) -> float:
    """Share of the scene's white background: a frame drawn from the wrong thread is noise."""
    return float((rgb.min(axis=2) > 245).mean())


def test_threshold_slider_updates_views_in_jupyterlab(lab):
    write_notebook(lab["root"] / "threshold.ipynb", NOTEBOOK_CELLS)
    with chromium(lab["tmp"] / "chromium-profile") as ctx:
        page = open_in_lab(ctx, lab, "threshold.ipynb")
        view3d = page.locator("img.ctkit-3d-view")
        overlay = page.locator(OVERLAY).first
        readout = page.locator(".ctkit-threshold-range .widget-readout")
        view3d.wait_for(state="visible", timeout=60_000)
        page.wait_for_function(OVERLAY_READY, timeout=30_000)
        wait_slice_drawn(overlay)
        assert readout.inner_text().replace(" ", "") == "226–3071"

        # 1. the kernel's own routing (main shell with ipykernel 7.4)
        times1 = _move_slider(page, readout, view3d, overlay, "900-3071")
        report1 = json.loads(page.evaluate(KERNEL_EXEC, REPORT))
        # 2. callbacks on the subshell thread: the 3-D render is handed to the main thread
        assert page.evaluate(KERNEL_EXEC, SUBSHELL_ROUTING).strip() == "ok"
        times2 = _move_slider(page, readout, view3d, overlay, "1300-3071")
        report2 = json.loads(page.evaluate(KERNEL_EXEC, REPORT))
        for label, t, r in (("kernel routing", times1, report1), ("subshell routing", times2, report2)):
            keys = ("overlay_frame", "3d_frame", "overlay", "3d")
            ms = {k: f"{t[k] * 1000:.0f}" if k in t else "-" for k in keys}
            print(f"\n{label}: slider -> new slice overlay {ms['overlay_frame']} ms (viewer canvas pixels), -> new 3-D "
                  f"view {ms['3d_frame']} ms (img src; pixel change seen by polling screenshots: "
                  f"{ms['overlay']} / {ms['3d']} ms); callbacks on {r['threads'][-1:]}, render jobs {r['jobs']}")
        assert readout.inner_text().replace(" ", "") == "1300–3071"
        assert (report1["lower"], report2["lower"]) == (900, 1300)
        for t in (times1, times2):
            assert "overlay" in t, "the slice overlay did not change within 20 s"
            assert "3d" in t, "the 3-D view did not change within 20 s"
            assert t["background"] > 0.5, "the 3-D view is garbled (rendered off the main thread?)"
        assert report2["threads"][-1] != "MainThread", "the callback did not run on a subshell thread"
        assert report2["jobs"]["dispatched"] > report1["jobs"]["dispatched"]

        # HU per pixel of drag: the whole-range slider, then fine mode; typed bounds and a refused value
        coarse = _drag_hu(page, ".ctkit-threshold-range .noUi-handle-lower", 40)
        page.locator(".ctkit-threshold-range-fine").click()
        page.locator(".ctkit-threshold-range-fine-lower .noUi-handle").wait_for(state="visible", timeout=10_000)
        fine = _drag_hu(page, ".ctkit-threshold-range-fine-lower .noUi-handle", 40)
        print(f"HU per pixel of drag: whole-range slider {coarse:.2f} HU/px, fine mode {fine:.2f} HU/px "
              f"({coarse / fine:.0f}x finer)")
        assert 0 < fine and fine * 5 < coarse, (coarse, fine)
        entry = page.locator(".ctkit-threshold-range-lower input")
        entry.fill("1234")
        entry.press("Enter")
        _wait_kernel(page, "print(w.lower)", "1234")
        entry = page.locator(".ctkit-threshold-range-upper input")
        entry.fill("9999")
        entry.press("Enter")
        page.locator(".ctkit-threshold-range-message", has_text="outside").wait_for(timeout=10_000)
        assert page.evaluate(KERNEL_EXEC, "print(w.upper)").strip() == "3071"


def _wait_kernel(page, code: str, expected: str, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while (out := page.evaluate(KERNEL_EXEC, code).strip()) != expected:
        assert time.monotonic() < end, f"{code!r} printed {out!r}, not {expected!r}"
        time.sleep(0.1)


def _drag_hu(page, handle: str, dx: int) -> float:
    """Drag a slider handle ``dx`` pixels to the right; HU the lower bound moved per pixel."""
    before = int(page.evaluate(KERNEL_EXEC, "print(w.lower)"))
    box = page.locator(handle).bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for i in range(1, 11):
        page.mouse.move(x + dx * i / 10, y)
        time.sleep(0.02)
    page.mouse.up()
    end = time.monotonic() + 10
    while (after := int(page.evaluate(KERNEL_EXEC, "print(w.lower)"))) == before and time.monotonic() < end:
        time.sleep(0.1)
    time.sleep(0.3)
    after = int(page.evaluate(KERNEL_EXEC, "print(w.lower)"))
    return (after - before) / dx
