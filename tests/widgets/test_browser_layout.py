"""Every widget fits a 1280 x 800 JupyterLab window with the file browser open: no control is clipped.

One notebook shows each widget (small phantoms) in its own cell; the page is
1280 x 800 CSS pixels with the left sidebar's file browser open, JupyterLab's
default layout. In each widget's output the test looks for what a user sees
as a broken layout:

- a label, readout, button or toggle whose text does not fit its box
  (``scrollWidth > clientWidth``: "pict…", "slope (g/cm³/H…");
- a box that scrolls sideways (a horizontal scrollbar under a view);
- a slider track shrunk below 80 px (a 30 px drag would jump across it);
- a control reaching past the right edge of the notebook's output area.

With ``CTKIT_UPDATE_FIGURES=1`` the test also writes a screenshot of each
widget into ``notebooks/figures/`` (the pictures the README shows). Every
request that would leave 127.0.0.1 is refused.
"""

import os
import shutil
import time

import pytest

from tests.widgets._browser import REPO, chromium, lab_server, local_only, open_in_lab, write_notebook

pytestmark = pytest.mark.slow

VIEWPORT = (1280, 800)

SETUP = (
    "import numpy as np, pyvista as pv\n"
    "from ctkit import data, render\n"
    "from ctkit.convert import array_to_image\n"
    "from ctkit.mesh import orient_elements\n"
    "import widgets\n"
    "render.off_screen()\n"
    "ph = data.vertebra(size=(96, 88, 32), spacing=(0.6, 0.6, 1.25), noise_hu=0.0)\n"
    "def show(name, w):\n"
    "    w.widget.add_class(f'ctkit-layout-{name}')\n"
    "    display(w)\n"
    "    return w\n"
    "print('ready')"
)

#: name -> the cell that shows the widget
WIDGETS = {
    "threshold": "w_threshold = show('threshold', widgets.ThresholdWidget(ph.image, lower=226, upper=3071))",
    "snake": "w_snake = show('snake', widgets.SnakeWidget(ph.image, lower=226, upper=3071, "
             "seeds=[((28.8, 26.4, 20.0), 2.0)]))",
    "grow": "w_grow = show('grow', widgets.GrowWidget(ph.image, labels={1: 'bone'}, "
            "seeds=[[28.8, 10.0, 20.0, 3.0, 1]]))",  # a seed in the body
    "edit": "w_edit = show('edit', widgets.EditWidget(ph.image, ph.labels, label=1, radius_mm=3.0))",
    "surface": "w_surface = show('surface', widgets.SurfaceWidget(ph.labels, n_iter=10, reduction=50))",
    "mesh": "w_mesh = show('mesh', widgets.MeshWidget(pv.Icosphere(radius=10.0, nsub=2), edge_length=5.0))",
    "material": "block, _ = orient_elements(pv.ImageData(dimensions=(5, 5, 9), spacing=(2, 2, 2), "
                "origin=(2, 2, 2)).to_tetrahedra())\n"
                "ct = array_to_image(np.full((24, 24, 24), 1000, np.int16), spacing=(1.0, 1.0, 1.0))\n"
                "w_material = show('material', widgets.MaterialWidget(block, ct))",
    "viewer": "w_viewer = show('viewer', widgets.VolumeViewer(ph.image, labels=ph.labels))",
    "app": "w_app = show('app', widgets.PipelineApp(ph))",
}

# Everything clipped in one widget's output: [{what, text, cls, w, sw}] (CSS pixels).
CLIPPED = """(sel) => {
  const root = document.querySelector(sel);
  if (!root) return [{what: "missing", text: sel}];
  const area = root.closest(".jp-OutputArea-output") || root.parentElement;
  const right = area.getBoundingClientRect().right;
  const out = [];
  const visible = (e) => e.offsetParent !== null && e.getClientRects().length > 0;
  const name = (e) => (e.innerText || e.value || e.getAttribute("title") || "").trim().slice(0, 40);
  // the width the text needs, measured on a copy (an ellipsis hides it from scrollWidth in a label)
  const needs = (e) => {
    const st = getComputedStyle(e), s = document.createElement("span");
    s.style.cssText = "position:absolute;visibility:hidden;white-space:pre";
    s.style.font = st.font; s.style.letterSpacing = st.letterSpacing;
    s.textContent = e.innerText.trim();
    document.body.appendChild(s);
    let w = s.getBoundingClientRect().width;
    s.remove();
    for (const i of e.querySelectorAll("i")) w += i.getBoundingClientRect().width + 4;  // an icon and its gap
    return w;
  };
  for (const e of root.querySelectorAll(
      ".widget-label, .widget-label-basic, .widget-readout, button, .widget-toggle-button")) {
    const st = getComputedStyle(e);
    if (!visible(e) || !e.innerText.trim() || st.display === "inline") continue;  // inline text is never cut
    const room = e.clientWidth - parseFloat(st.paddingLeft) - parseFloat(st.paddingRight);
    const want = needs(e);
    if (e.scrollWidth > e.clientWidth || want > room + 0.5)
      out.push({what: "text cut", text: name(e), cls: e.className, w: Math.round(room), sw: Math.round(want)});
  }
  for (const e of [root, ...root.querySelectorAll("*")]) {
    if (!visible(e)) continue;
    const st = getComputedStyle(e);
    if ((st.overflowX === "auto" || st.overflowX === "scroll") && e.scrollWidth > e.clientWidth + 1)
      out.push({what: "scrollbar", text: name(e).slice(0, 20), cls: e.className, w: e.clientWidth, sw: e.scrollWidth});
    const r = e.getBoundingClientRect();
    if (r.width > 0 && r.right > right + 1 && !e.closest(".ctkit-scene-frame"))
      out.push({what: "past the edge", text: name(e).slice(0, 20), cls: e.className, w: Math.round(r.right),
                sw: Math.round(right)});
  }
  for (const e of root.querySelectorAll(".widget-slider .slider-container, .widget-hslider .slider-container")) {
    if (visible(e) && e.getBoundingClientRect().width < 80)
      out.push({what: "slider shrunk", text: name(e.closest(".widget-slider, .widget-hslider")),
                cls: e.className, w: Math.round(e.getBoundingClientRect().width), sw: 80});
  }
  return out;
}"""


@pytest.fixture
def lab(tmp_path):
    """A private JupyterLab on 127.0.0.1 whose notebooks lay out every cell (no windowing): an off-screen
    cell is measured as it would be on screen."""
    if shutil.which("chromium") is None:
        pytest.fail("Debian chromium not found: run `bash binder/setup.sh` (installs it)")
    with lab_server(tmp_path, settings={
            "@jupyterlab/notebook-extension:tracker": {"windowingMode": "none"},
            "@jupyterlab/apputils-extension:notification": {"fetchNews": "false", "checkForUpdates": False}}) as lab:
        yield lab


def _wait_rendered(page, name: str, timeout: float = 120.0) -> None:
    """Until the widget is on the page and its visible pictures have arrived (at most ``timeout`` s)."""
    sel = f".ctkit-layout-{name}"
    page.wait_for_selector(sel, state="attached", timeout=timeout * 1000)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if page.evaluate("(sel) => { const imgs = [...document.querySelector(sel).querySelectorAll('img')]"
                         ".filter(i => i.offsetParent !== null);"
                         " return imgs.every(i => i.complete) && (imgs.length === 0 || imgs.some("
                         "i => i.naturalWidth > 0)); }", sel):
            return
        time.sleep(0.2)


def test_no_widget_control_is_clipped_at_1280x800_with_the_file_browser_open(lab, tmp_path):  # noqa: F811
    write_notebook(lab["root"] / "layout.ipynb", [SETUP, *WIDGETS.values()])
    update = os.environ.get("CTKIT_UPDATE_FIGURES") == "1"
    outside: list[str] = []
    problems, seconds = {}, {}
    with chromium(tmp_path / "chromium-profile", viewport=VIEWPORT) as ctx:
        ctx.route("**/*", local_only(outside))
        t0 = time.perf_counter()
        page = open_in_lab(ctx, lab, "layout.ipynb")
        page.evaluate("() => window.jupyterapp.commands.execute('filebrowser:activate')")
        page.wait_for_selector(".jp-FileBrowser", state="visible", timeout=30_000)
        sidebar = page.locator("#jp-left-stack").bounding_box()
        for name in WIDGETS:
            sel = f".ctkit-layout-{name}"
            page.wait_for_selector(sel, state="attached", timeout=120_000)
            page.evaluate("(sel) => document.querySelector(sel).scrollIntoView({block: 'start'})", sel)
            _wait_rendered(page, name)
            seconds[name] = time.perf_counter() - t0
            page.wait_for_timeout(300)  # late layout passes
            problems[name] = page.evaluate(CLIPPED, sel)
            if update:  # the window a student sees: the file browser and the widget from its top
                page.screenshot(path=str(REPO / "notebooks" / "figures" / f"widget_{name}.png"))
    print(f"\nlayout at {VIEWPORT[0]}x{VIEWPORT[1]}, file browser open ({sidebar['width']:.0f} px): "
          + ", ".join(f"{n} shown at {s:.1f} s" for n, s in seconds.items()))
    for name, found in problems.items():
        print(f"  {name}: {len(found)} clipped" + "".join(f"\n    {p}" for p in found[:12]))
    assert sidebar["width"] > 150, "the file browser is not open"
    assert outside == [], outside[:5]
    bad = {n: p for n, p in problems.items() if p}
    assert not bad, f"clipped controls: { {n: p[:4] for n, p in bad.items()} }"
