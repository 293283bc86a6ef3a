"""End to end in a real browser: turn a SurfaceWidget's rotatable 3-D view with the mouse in JupyterLab.

Same set-up as ``test_browser.py`` (its private JupyterLab fixture, Debian's
Chromium driven by Playwright, Lab's default settings). The scene's toggle is
switched to ``rotate`` with the widget callbacks on the kernel's subshell
thread, so the vtk.js export is handed to the main thread. The offline vtk.js
view must draw in its iframe, turn when the mouse drags across it, keep the
turned camera when the surface changes, and give way to the picture again.
Every request that leaves 127.0.0.1 is recorded and refused: none may be needed.
"""

import json
import time

import numpy as np
import pytest

from tests.widgets._browser import KERNEL_EXEC, chromium, drag, local_only, open_in_lab, wait_drawn, write_notebook
from tests.widgets._browser import changed as _changed
from tests.widgets._browser import pixels as _pixels
from tests.widgets.test_browser import SUBSHELL_ROUTING, lab  # noqa: F401 - lab is a fixture

pytestmark = pytest.mark.slow

CELLS = [
    "import threading\n"
    "from ctkit import data\n"
    "from widgets.surface import SurfaceWidget\n"
    "ph = data.sphere(size=(40, 40, 32), spacing=(1.0, 1.0, 1.0), radius_mm=12.0)\n"
    "w = SurfaceWidget(ph.labels, label=1, method='taubin', n_iter=10, view_size=(480, 360))\n"
    "export_threads = []\n"
    "_export = w._scene.rotate_html\n"
    "def _traced_export():\n"
    "    export_threads.append(threading.current_thread().name)\n"
    "    return _export()\n"
    "w._scene.rotate_html = _traced_export\n"
    "w",
    # a scene over the display budget: 178k triangles (two colours, to see it turn), shown as a decimated copy
    "import pyvista as pv\n"
    "from widgets._base.scene import Scene\n"
    "ball = pv.Sphere(radius=20.0, theta_resolution=300, phi_resolution=300)\n"
    "ball.cell_data['half'] = (ball.cell_centers().points[:, 0] > 5.0).astype(float)\n"
    "big = Scene(window_size=(480, 360), css_class='ctkit-big-view',\n"
    "            styles={'ball': {'scalars': 'half', 'cmap': 'coolwarm', 'show_scalar_bar': False}})\n"
    "big.update({'ball': ball})\n"
    "big.widget.add_class('ctkit-big')\n"
    "big.widget",
]

BIG = (".ctkit-big .ctkit-scene-rotate iframe")
BIG_REPORT = ("import json; c = big.display_copies; print(json.dumps({'shown': c.shown, 'full': c.full, "
              "'copy_s': c.seconds, 'interactive': c.interactive, 'export_s': big.last_export_s, 'html_bytes': len(big.rotate_view.value), "
              "'info': big.rotate_info.value, 'kernel_cells': big.actor('ball').mapper.GetInput().GetNumberOfCells()}))")

# In the vtk.js document: the time of every animation frame vtk.js draws while the mouse drags, and what it drew.
FRAME_HOOK = """() => { const it = window.global.renderWindow.getInteractor();
  window.ctkitFrames = []; window.ctkitDetails = [];
  if (!window.ctkitHooked) { it.onAnimation(() => { window.ctkitFrames.push(performance.now());
    window.ctkitDetails.push(document.body.dataset.ctkitDetail); }); window.ctkitHooked = true; }
  return true; }"""

# In the vtk.js document: triangles of the visible actors and the canvas' pixels (the full copy at rest).
NOW = "() => performance.timeOrigin + performance.now()"  # ms, the same clock in the page and its frames

SHOWN = """() => { const rw = window.global.renderWindow; let n = 0;
  rw.getRenderers().forEach((r) => r.getActors().forEach((a) => { const d = a.getMapper() && a.getMapper().getInputData();
    if (a.getVisibility() && d) n += d.getPolys().getNumberOfCells(); }));
  const t0 = performance.timeOrigin, d = document.body.dataset;
  return {triangles: n, size: rw.getViews()[0].getSize(), detail: d.ctkitDetail,
          drawn_ms: +d.ctkitDrawnMs, full_ms: +d.ctkitFullMs, drawn_at: t0 + +d.ctkitDrawnMs, full_at: t0 + +d.ctkitFullMs}; }"""


def _turn(page, selector: str, start, steps: int = 12) -> dict:
    """Drag across the vtk.js view until it turns (at most 3 drags: under load a drag may not take); the frames."""
    for attempt in range(1, 4):
        f = _drag_frames(page, selector, steps)
        end = time.monotonic() + 10
        while _changed(start, _pixels(page.locator(selector))) < 0.02 and time.monotonic() < end:
            time.sleep(0.05)
        if _changed(start, _pixels(page.locator(selector))) > 0.02:
            return {**f, "drags": attempt}
    raise AssertionError(f"the view did not turn under the mouse in 3 drags: {f}")


def _drag_frames(page, selector: str, steps: int = 12) -> dict:
    """Drag across the vtk.js view; the frames drawn meanwhile, the median time between them (ms), what they drew."""
    page.locator(selector).scroll_into_view_if_needed()
    frame = page.locator(selector).element_handle().content_frame()
    frame.wait_for_function("() => document.body.dataset.ctkitFullMs", timeout=30_000)
    rest = frame.evaluate(SHOWN)
    frame.evaluate(FRAME_HOOK)
    t0 = time.perf_counter()
    drag(page, selector, 140, 40, steps=steps)
    drag_s = time.perf_counter() - t0
    frame.wait_for_function("() => document.body.dataset.ctkitDetail === 'full'", timeout=10_000)
    time.sleep(0.3)
    stamps = frame.evaluate("() => window.ctkitFrames")
    gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    return {"frames": len(stamps), "frame_ms": gaps[len(gaps) // 2] if gaps else float("nan"), "drag_s": drag_s,
            "ready_ms": float(frame.evaluate("() => document.body.dataset.ctkitReadyMs")),
            "details": sorted(set(frame.evaluate("() => window.ctkitDetails"))), "rest": rest,
            "after": frame.evaluate(SHOWN)}

REPORT = ("import json; s = w._scene; print(json.dumps({'mode': s.mode, 'exports': s.exports, "
          "'export_s': s.last_export_s, 'threads': export_threads, 'jobs': s._export_runner.stats, "
          "'html_bytes': len(s.rotate_view.value), 'note': s.note.value, 'shown': s.display_copies.shown}))")

FRAME = ".ctkit-scene-rotate iframe"


# The vtk.js document in the iframe ``sel`` has drawn its first frame with the meshes (a flag it sets).
FIRST_FRAME = """(sel) => { const f = document.querySelector(sel); const d = f && f.contentDocument;
  return !!(d && d.body && d.body.dataset.ctkitDrawnMs); }"""


def _wait_drawn(page, selector: str = FRAME, what: str = "rotatable view", timeout: float = 30.0) -> np.ndarray:
    """Pixels of the vtk.js view once drawn (its flag first: screenshots while it loads would slow it down)."""
    page.wait_for_function(FIRST_FRAME, arg=selector, timeout=timeout * 1000, polling=50)
    return wait_drawn(page, selector, what, timeout)


def _frame_flag(page) -> str | None:
    """``kept`` / ``kernel``: the camera the vtk.js document started from (None: not hooked yet)."""
    frame = page.locator(FRAME).element_handle().content_frame()
    return frame.evaluate("() => document.body && document.body.dataset.ctkitCamera || null")


def test_rotate_the_3d_view_with_the_mouse_offline(lab):  # noqa: F811 - the fixture imported above
    write_notebook(lab["root"] / "rotate.ipynb", CELLS)
    outside: list[str] = []
    with chromium(lab["tmp"] / "chromium-profile") as ctx:
        ctx.route("**/*", local_only(outside))
        page = open_in_lab(ctx, lab, "rotate.ipynb")
        picture = page.locator("img.ctkit-3d-view")
        picture.wait_for(state="visible", timeout=60_000)
        page.wait_for_function("() => { const i = document.querySelector('img.ctkit-3d-view');"
                               " return i && i.complete && i.naturalWidth > 0; }", timeout=30_000)
        assert page.locator(FRAME).count() == 0  # picture mode: no vtk.js document

        # the toggle's callback on the subshell thread: the export is handed to the main thread
        assert page.evaluate(KERNEL_EXEC, SUBSHELL_ROUTING).strip() == "ok"
        t0 = time.perf_counter()
        clicked = page.evaluate(NOW)
        page.locator(".ctkit-surface .ctkit-scene-mode button", has_text="rotate").click()
        start = _wait_drawn(page)
        shown_s = time.perf_counter() - t0
        assert not picture.is_visible()
        report = json.loads(page.evaluate(KERNEL_EXEC, REPORT))
        assert report["mode"] == "rotate" and report["exports"] >= 1, report
        assert report["threads"] and set(report["threads"]) == {"MainThread"}, report
        assert report["jobs"]["dispatched"] >= 1, report

        # a drag turns the view in the browser (no kernel round trip)
        small = _turn(page, FRAME, start)
        time.sleep(0.2)
        turned = _pixels(page.locator(FRAME))
        assert _frame_flag(page) == "kernel"

        # the surface changes: the picture shows at once, the rotatable view follows, turned as the user left it
        exports = report["exports"]
        t1 = time.perf_counter()
        page.evaluate(KERNEL_EXEC, "w.set_params(n_iter=40); print('ok')")
        end = time.monotonic() + 30
        while json.loads(page.evaluate(KERNEL_EXEC, REPORT))["exports"] == exports:
            assert time.monotonic() < end, "the rotatable view was not exported again"
            time.sleep(0.1)
        again = _wait_drawn(page)
        end = time.monotonic() + 10
        while _frame_flag(page) is None and time.monotonic() < end:
            time.sleep(0.05)
        refollow_s = time.perf_counter() - t1
        assert _frame_flag(page) == "kept"
        again = _pixels(page.locator(FRAME))
        assert _changed(turned, again) < _changed(start, again), "the turned camera was not kept"

        # back to the picture
        page.locator(".ctkit-surface .ctkit-scene-mode button", has_text="picture").click()
        picture.wait_for(state="visible", timeout=20_000)
        page.wait_for_function(f"() => !document.querySelector({json.dumps(FRAME)})", timeout=20_000)
        final = json.loads(page.evaluate(KERNEL_EXEC, REPORT))
        assert final["mode"] == "picture" and final["html_bytes"] == 0 and not final["note"], final
        print(f"\nrotatable view: toggle -> drawn {shown_s:.2f} s (kernel export {report['export_s']:.2f} s, "
              f"{report['html_bytes'] / 1e6:.2f} MB of HTML); surface change -> re-exported and drawn "
              f"{refollow_s:.2f} s; requests outside 127.0.0.1: {len(outside)}")

        # a scene over the budget: the rotatable view shows a decimated copy and says so; the kernel keeps it whole
        t2 = time.perf_counter()
        big_clicked = page.evaluate(NOW)
        page.locator(".ctkit-big .ctkit-scene-mode button", has_text="rotate").click()
        _wait_drawn(page, BIG, "decimated view", 60.0)
        big_shown_s = time.perf_counter() - t2
        big = json.loads(page.evaluate(KERNEL_EXEC, BIG_REPORT))
        assert big["full"] == big["kernel_cells"] > 150_000 and 50_000 < big["shown"] <= 100_000, big
        info = page.locator(".ctkit-big .ctkit-scene-rotate-info")
        assert info.is_visible() and "decimated copy" in info.inner_text(), big["info"]
        page.locator(BIG).scroll_into_view_if_needed()
        before = wait_drawn(page, BIG, "decimated view", 30.0)
        heavy = _turn(page, BIG, before, steps=4)
        assert heavy["frames"] >= 2 and small["frames"] >= 2, (small, heavy)
        # while the mouse turned it the view drew the coarse copy at reduced pixels; after, the full copy again
        for f, shown_full in ((small, report["shown"]), (heavy, big["shown"])):
            assert f["details"] == ["interactive"], f
            assert f["rest"]["triangles"] == f["after"]["triangles"] == shown_full, f
            assert f["after"]["detail"] == "full" and f["after"]["size"] == f["rest"]["size"] == [480, 360], f
        assert big["interactive"] <= 10_000 < big["shown"], big
        for label, what, t_click, shown_s, f, mb in (
                ("small scene", f"{report['shown']:,} triangles", clicked, shown_s, small, report["html_bytes"] / 1e6),
                ("big scene", f"{big['full']:,} triangles shown as {big['shown']:,}, {big['interactive']:,} while turning",
                 big_clicked, big_shown_s, heavy, big["html_bytes"] / 1e6)):
            r = f["rest"]
            print(f"{label} ({what}): toggle -> first frame {(r['drawn_at'] - t_click) / 1000:.2f} s, full copy "
                  f"{(r['full_at'] - t_click) / 1000:.2f} s (in the iframe from its start {r['drawn_ms'] / 1000:.2f} / "
                  f"{r['full_ms'] / 1000:.2f} s; seen drawn in a screenshot {shown_s:.2f} s; {mb:.2f} MB); drag: "
                  f"{f['frames']} frames, median {f['frame_ms']:.0f} ms per frame ({f['drag_s']:.1f} s for the mouse "
                  f"moves; {f['drags']} drag(s) to turn it)")
        print(f"big scene: decimation {big['copy_s']:.2f} s, kernel export {big['export_s']:.2f} s")
        assert outside == [], f"requests left the machine: {outside[:5]}"
