"""End to end in a real browser: notebooks served by Voila, headless Chromium, the widgets' controls.

A private Voila server (127.0.0.1, random port, a token) with ctkit's Voila
template (``share/jupyter/voila/templates/ctkit``: no CDN assets) serves two
notebooks written into a temporary folder: one with the ThresholdWidget,
whose range slider is moved through its readout as a user would, and one
with the PipelineApp, whose surface stage is run, changed and run again from
the page; and the repository's ``notebooks/app.ipynb``, the app alone. Every
request that would leave 127.0.0.1 is recorded and refused in these tests:
none may be made (offline, Voila's lab template fetched FontAwesome from a
CDN). Voila's page talks to the kernel without subshells, so widget
callbacks run on the kernel's main thread; the tests check the pictures
either way (a frame drawn off the main thread is noise). Everything Voila
writes goes into temporary directories; the user's Jupyter set-up is
neither read nor touched. Playwright drives Debian's Chromium; its own
browsers are never installed.
"""

import json
import re
import secrets
import shutil
import sys
import time
import urllib.error
import urllib.request

import pytest

from tests.widgets._browser import REPO, chromium, free_port, local_only, server, server_env, write_notebook
from tests.widgets._browser import changed as _changed
from tests.widgets._browser import pixels as _pixels
from tests.widgets._browser import wait_slice_drawn
from tests.widgets.test_browser import OVERLAY, OVERLAY_READY, _background_fraction, _move_slider

pytestmark = pytest.mark.slow


# The report label shows what the kernel saw: the range, the callbacks' threads, the render jobs.
THRESHOLD_CELLS = [
    "import json, threading\n"
    "import ipywidgets as ipw\n"
    "from ctkit import data\n"
    "from widgets.threshold import ThresholdWidget\n"
    "ph = data.vertebra(size=(128, 112, 36), spacing=(0.5, 0.5, 1.0))\n"
    "w = ThresholdWidget(ph.image, lower=226, upper=3071)\n"
    "report = ipw.Label(value='{}')\n"
    "report.add_class('ctkit-test-report')\n"
    "threads = []\n"
    "def on_change(change):\n"
    "    threads.append(threading.current_thread().name)\n"
    "    report.value = json.dumps({'lower': change['new'][0], 'threads': threads,\n"
    "                               'jobs': w._scene.runner.stats})\n"
    "w.observe(on_change)",
    "display(w, report)",
]

APP_CELLS = [
    "from ctkit import data\n"
    "from widgets.app import PipelineApp\n"
    "ph = data.vertebra(size=(80, 72, 28), spacing=(1.5, 1.5, 1.5), noise_hu=0.0)\n"
    "app = PipelineApp(ph)\n"
    "app",
]


@pytest.fixture(scope="module")
def voila(tmp_path_factory):
    """A private Voila server on 127.0.0.1 (random port, token) serving the test notebooks; killed at the end."""
    if shutil.which("chromium") is None:
        pytest.fail("Debian chromium not found: run `bash binder/setup.sh` (installs it)")
    tmp = tmp_path_factory.mktemp("voila")
    root = tmp / "root"
    root.mkdir()
    write_notebook(root / "threshold.ipynb", THRESHOLD_CELLS)
    write_notebook(root / "app.ipynb", APP_CELLS)
    shutil.copy(REPO / "notebooks" / "app.ipynb", root / "ctkit_app.ipynb")
    dirs = {k: tmp / k.lower() for k in ("JUPYTER_CONFIG_DIR", "JUPYTER_RUNTIME_DIR", "JUPYTER_DATA_DIR",
                                         "IPYTHONDIR")}
    connections = tmp / "connections"
    for d in (*dirs.values(), connections):
        d.mkdir()
    env = server_env(dirs)
    env["CTKIT_SMALL"] = "1"  # the app notebook's small phantom
    env["JUPYTER_PATH"] = str(REPO / "share" / "jupyter")  # the checkout's "ctkit" template
    port, token = free_port(), secrets.token_hex(16)
    url = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "voila", str(root), "--no-browser", "--Voila.ip=127.0.0.1", f"--Voila.port={port}",
           "--Voila.port_retries=0", f"--Voila.token={token}", "--VoilaConfiguration.template=ctkit", f"--Voila.root_dir={root}",
           f"--Voila.connection_dir_root={connections}", "--VoilaConfiguration.show_tracebacks=True"]
    with server(cmd, cwd=root, env=env, log_path=tmp / "voila.log", ready_url=f"{url}/?token={token}",
                what="Voila"):  # Voila shuts its kernels down on SIGTERM
        yield {"url": url, "token": token, "tmp": tmp, "log": tmp / "voila.log"}


@pytest.fixture
def page(voila, tmp_path):
    with chromium(tmp_path / "chromium-profile", viewport=(1400, 1200)) as ctx:
        yield ctx.new_page()


@pytest.fixture
def offline_page(voila, tmp_path):
    """A page whose requests leaving 127.0.0.1 are refused and listed in ``page.outside``."""
    outside: list[str] = []
    with chromium(tmp_path / "chromium-profile", viewport=(1400, 1200)) as ctx:
        ctx.route("**/*", local_only(outside))
        page = ctx.new_page()
        page.outside = outside
        yield page


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args, **kwargs):
        return None


def test_the_token_is_required(voila):
    opener = urllib.request.build_opener(_NoRedirect)
    with pytest.raises(urllib.error.HTTPError) as info:
        opener.open(f"{voila['url']}/voila/render/threshold.ipynb", timeout=10)
    info.value.close()
    assert info.value.code in (302, 401, 403)  # sent to the login page, no notebook runs
    with opener.open(f"{voila['url']}/?token={voila['token']}", timeout=10) as r:
        assert r.status == 200


def _report(page) -> dict:
    return json.loads(page.locator(".ctkit-test-report").inner_text() or "{}")


def test_threshold_slider_updates_views_in_voila(voila, offline_page):
    page = offline_page
    page.goto(f"{voila['url']}/voila/render/threshold.ipynb?token={voila['token']}", timeout=120_000)
    view3d = page.locator("img.ctkit-3d-view")
    overlay = page.locator(OVERLAY).first
    readout = page.locator(".ctkit-threshold-range .widget-readout")
    view3d.wait_for(state="visible", timeout=60_000)
    page.wait_for_function(OVERLAY_READY, timeout=30_000)
    wait_slice_drawn(overlay)
    assert readout.inner_text().replace(" ", "") == "226–3071"
    first = _background_fraction(_pixels(view3d))

    times1 = _move_slider(page, readout, view3d, overlay, "900-3071")
    page.wait_for_function("() => document.querySelector('.ctkit-test-report').innerText.includes('900')",
                           timeout=10_000)
    report1 = _report(page)
    times2 = _move_slider(page, readout, view3d, overlay, "1300-3071")
    page.wait_for_function("() => document.querySelector('.ctkit-test-report').innerText.includes('1300')",
                           timeout=10_000)
    report2 = _report(page)
    for label, t in (("first move", times1), ("second move", times2)):
        ms = {k: f"{t[k] * 1000:.0f}" if k in t else "-" for k in ("overlay_frame", "3d_frame", "overlay", "3d")}
        print(f"\nVoila, {label}: slider -> new slice overlay {ms['overlay_frame']} ms (viewer canvas), -> new 3-D view "
              f"{ms['3d_frame']} ms (pixel change seen by polling screenshots: {ms['overlay']} / {ms['3d']} ms); "
              f"callbacks on {report2['threads'][-1:]}, render jobs {report2['jobs']}")
    assert readout.inner_text().replace(" ", "") == "1300–3071"
    assert (report1["lower"], report2["lower"]) == (900, 1300)
    assert first > 0.5
    for t in (times1, times2):
        assert "overlay" in t, "the slice overlay did not change within 20 s"
        assert "3d" in t, "the 3-D view did not change within 20 s"
        assert t["background"] > 0.5, "the 3-D view is garbled (rendered off the main thread?)"
    jobs = report2["jobs"]
    if report2["threads"][-1] != "MainThread":  # callbacks on another thread: renders were handed over
        assert jobs["dispatched"] > 0
    else:
        assert jobs["direct"] >= 2
    assert page.outside == [], f"requests left the machine: {page.outside[:5]}"


def _status(page, stage: str) -> str:
    return page.locator(f".ctkit-app-{stage}-status").inner_text()


def _wait_text(page, selector: str, pattern: str, timeout: float = 30.0) -> str:
    end = time.monotonic() + timeout
    text = ""
    while time.monotonic() < end:
        text = page.locator(selector).inner_text()
        if re.search(pattern, text):
            return text
        time.sleep(0.05)
    raise AssertionError(f"{selector} did not show {pattern!r} within {timeout} s; it shows {text!r}")


def _type_into(page, locator, text: str) -> None:
    locator.click()
    page.keyboard.press("Control+A")
    page.keyboard.type(text)
    page.keyboard.press("Enter")


def test_pipeline_app_reruns_only_the_changed_stage_in_voila(voila, offline_page):
    page = offline_page
    page.goto(f"{voila['url']}/voila/render/app.ipynb?token={voila['token']}", timeout=120_000)
    page.locator(".ctkit-app-run-all").wait_for(state="visible", timeout=60_000)
    page.get_by_role("tab", name="surface").click()
    view = page.locator("img.ctkit-app-surface-view")
    assert _status(page, "surface") == "extract: not run yet; adjust: not run yet"

    page.locator(".ctkit-app-run-surface").click()
    _wait_text(page, ".ctkit-app-surface-status", r"extract: computed .*adjust: computed")
    page.wait_for_function("() => { const i = document.querySelector('img.ctkit-app-surface-view');"
                           " return i && i.complete && i.naturalWidth > 0; }", timeout=30_000)
    end = time.monotonic() + 20
    while time.monotonic() < end and _background_fraction(_pixels(view)) > 0.99:
        time.sleep(0.05)
    before = _pixels(view)
    assert 0.3 < _background_fraction(before) < 0.99, "the surface preview is empty or garbled"
    n_before = int(re.search(r"adjusted: ([\d,]+)", page.locator(".ctkit-app-surface-info").inner_text())
                   .group(1).replace(",", ""))

    # a late parameter through the slider's readout: only the adjustment is out of date, then re-run
    _type_into(page, page.locator(".ctkit-app-surface-target-reduction .widget-readout"), "0.3")
    _wait_text(page, ".ctkit-app-surface-status", r"extract: computed .*adjust: parameters changed")
    t0 = time.perf_counter()
    page.locator(".ctkit-app-run-surface").click()
    _wait_text(page, ".ctkit-app-surface-status", r"extract: from memory .*adjust: computed")
    _wait_text(page, ".ctkit-app-segment-status", r"from memory")
    end = time.monotonic() + 20
    while time.monotonic() < end and _changed(before, _pixels(view)) < 0.002:
        time.sleep(0.05)
    rerun_s = time.perf_counter() - t0
    after = _pixels(view)
    assert _changed(before, after) >= 0.002, "the surface preview did not change"
    assert _background_fraction(after) > 0.3
    n_after = int(re.search(r"adjusted: ([\d,]+)", page.locator(".ctkit-app-surface-info").inner_text())
                  .group(1).replace(",", ""))
    assert n_after > 2 * n_before  # 70 % of the triangles kept instead of 20 %
    print(f"\nVoila, PipelineApp: target_reduction 0.8 -> 0.3, run to surface -> new preview in "
          f"{rerun_s * 1000:.0f} ms ({n_before:,} -> {n_after:,} triangles)")

    # a bad value: the app names the parameter
    _type_into(page, page.locator(".ctkit-app-surface-pass-band input"), "5")
    err = _wait_text(page, ".ctkit-app-error", r"surface\.pass_band")
    assert "must be <= 2" in err
    assert page.outside == [], f"requests left the machine: {page.outside[:5]}"


def test_the_app_notebook_is_the_app_alone_and_offline(voila, offline_page):
    """notebooks/app.ipynb: the app is the page (no narrative before it), drawn without the network."""
    page = offline_page
    t0 = time.perf_counter()
    page.goto(f"{voila['url']}/voila/render/ctkit_app.ipynb?token={voila['token']}", timeout=120_000)
    run_all = page.locator(".ctkit-app-run-all")
    run_all.wait_for(state="visible", timeout=60_000)
    shown_s = time.perf_counter() - t0
    box = run_all.bounding_box()
    links = page.evaluate("() => [...document.querySelectorAll('link[href], script[src]')]"
                          ".map(e => e.href || e.src).filter(u => u.startsWith('http') && !u.startsWith(location.origin))")
    # FontAwesome from Voila's own bundle: the icon font is there without the CDN stylesheet
    fa = page.evaluate("() => [...document.styleSheets].some(s => { try { return [...s.cssRules].some(r => "
                       "r instanceof CSSFontFaceRule && r.style.fontFamily.includes('Font Awesome')); }"
                       " catch (e) { return false; } })")
    print(f"\nVoila app notebook: page -> app shown {shown_s:.1f} s; the app's top at {box['y']:.0f} px; "
          f"requests outside 127.0.0.1: {len(page.outside)}")
    assert page.outside == [], f"requests left the machine: {page.outside[:5]}"
    assert links == [], links
    assert box["y"] < 500, f"the app starts {box['y']:.0f} px down the page"
    assert fa


def test_live_view_in_voila_reaches_the_kernel_on_localhost(voila, page):
    """Voila's server has no /proxy/ route: the live trame view's iframe goes to the kernel's port directly."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    from tests.widgets.test_browser_live import FRAME, _wait_changed, _wait_drawn

    page.goto(f"{voila['url']}/voila/render/threshold.ipynb?token={voila['token']}", timeout=120_000)
    picture = page.locator("img.ctkit-3d-view")
    picture.wait_for(state="visible", timeout=60_000)
    t0 = time.perf_counter()
    page.locator(".ctkit-scene-mode button", has_text="live").click()
    _wait_drawn(page)
    first_s = time.perf_counter() - t0
    assert not picture.is_visible()
    src = page.locator(FRAME).get_attribute("src")
    assert src.startswith("http://localhost:"), src
    before = _pixels(page.locator(FRAME))
    readout = page.locator(".ctkit-threshold-range .widget-readout")
    for _ in range(3):  # a keystroke can be lost while the kernel is busy starting the view: type again
        _type_into(page, readout, "1300-3071")
        try:
            page.wait_for_function("() => document.querySelector('.ctkit-test-report').innerText.includes('1300')",
                                   timeout=15_000)
            break
        except PlaywrightTimeout:
            continue
    assert _report(page).get("lower") == 1300, _report(page)
    # the kernel has the new range: its live view must push a new frame (a loaded machine takes seconds)
    slider_s = _wait_changed(page, before, timeout=60.0)
    print(f"\nVoila live view: toggle -> first frame {first_s:.2f} s; slider -> new live frame {slider_s * 1000:.0f} ms")
