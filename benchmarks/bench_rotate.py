"""Rotatable view of widgets._base.scene: export time in the kernel, HTML size, time to draw in Chromium.

Run: python benchmarks/bench_rotate.py
The peer, measured in the same run on the same meshes and styles: pyvista's own offline
export, ``Plotter.export_html`` (a standalone vtk.js page through trame-vtk), what a user
would call without ctkit; the ratio is the Scene's export time over pyvista's.
"""
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
import numpy as np
import pyvista as pv
import tempfile
import warnings
from widgets._base.scene import Scene
from ctkit.vtkjs import vtkjs_document


def pyvista_export(mesh, style, window_size=(640, 400)):
    """Seconds and bytes of pyvista's own export_html of one mesh (the peer)."""
    with tempfile.TemporaryDirectory() as tmp:
        pl = pv.Plotter(off_screen=True, window_size=list(window_size))
        pl.add_mesh(mesh, **style)
        t = time.perf_counter()
        with warnings.catch_warnings():  # pyvista 0.49 points to trame-pyvista's export_html; same exporter
            warnings.filterwarnings("ignore", message="Plotter.export_html is deprecated")
            pl.export_html(os.path.join(tmp, "view.html"))
        dt = time.perf_counter() - t
        size = os.path.getsize(os.path.join(tmp, "view.html"))
        pl.close()
    return dt, size

def surface_100k():
    from ctkit import data
    from ctkit.surface import marching_cubes
    ph = data.sphere(size=(150, 150, 150), radius_mm=51.5, noise_hu=0)
    s = marching_cubes(ph.labels, label=1)
    return s

def tets_30k():
    img = pv.ImageData(dimensions=(26, 26, 26), spacing=(1, 1, 1), origin=(-12.5, -12.5, -12.5))
    cells = img.cell_centers().points
    keep = np.flatnonzero(np.linalg.norm(cells, axis=1) <= 10.6)
    grid = img.extract_cells(keep).triangulate()
    grid.cell_data["E"] = np.linalg.norm(grid.cell_centers().points, axis=1) * 1000.0
    return grid

cases = []
s = surface_100k()
cases.append((f"surface, {s.n_cells} triangles", s, {"color": "ivory", "smooth_shading": True, "specular": 0.3}))
g = tets_30k()
cases.append((f"tet mesh, {g.n_cells} tetrahedra (E per cell)", g, {"scalars": "E", "cmap": "viridis"}))
half = g.clip("x", origin=(0.0, 0.0, 0.0), crinkle=True)
cases.append((f"tet mesh clipped at x=0 (crinkle), {half.n_cells} tetrahedra", half, {"scalars": "E", "cmap": "viridis"}))

frames = []
for label, mesh, style in cases:
    sc = Scene(window_size=(640, 400), styles={"m": style})
    t = time.perf_counter(); sc.update({"m": mesh}); render = time.perf_counter() - t
    sc.set_mode("rotate")
    times = []
    for _ in range(3):
        sc._export_job.__func__  # noqa
        t = time.perf_counter(); sc._export_job(); times.append(time.perf_counter() - t)
    doc = sc.rotate_html()
    surf = mesh.extract_surface(algorithm=None) if not isinstance(mesh, pv.PolyData) else mesh
    label += (f" (surface {surf.n_cells} triangles, {surf.n_points} points; shown in the browser "
              f"{sc.display_copies.shown} triangles{', a decimated copy' if sc.display_copies.decimated else ''})")
    peer = [pyvista_export(mesh, style) for _ in range(3)]
    peer_s, peer_bytes = statistics.median(p[0] for p in peer), peer[0][1]
    ours = statistics.median(times)
    print(f"{label}: render+PNG {render:.3f} s, export to the widget {ours:.3f} s "
          f"(median of 3), document {len(doc) / 1e6:.2f} MB, widget value {len(sc.rotate_view.value) / 1e6:.2f} MB; "
          f"pyvista export_html {peer_s:.3f} s, {peer_bytes / 1e6:.2f} MB: Scene/pyvista time "
          f"{ours / peer_s:.2f}x, size {len(doc) / peer_bytes:.2f}x")
    frames.append((label, sc.rotate_view.value))
    sc.close()

if shutil.which("chromium"):
    from playwright.sync_api import sync_playwright
    ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"]
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=shutil.which("chromium"), headless=True, args=ARGS)
        pg = b.new_page(viewport={"width": 700, "height": 450})
        for label, frame in frames:
            for rep in range(2):
                pg.set_content("<html><body style='margin:0'></body></html>")
                t = time.perf_counter()
                pg.evaluate("(h) => { document.body.innerHTML = h; }", frame)
                pg.wait_for_function("""() => { const f = document.querySelector('iframe');
                   const d = f && f.contentDocument; return d && d.body && d.body.dataset.ctkitCamera; }""",
                   timeout=60_000, polling=20)
                drawn = time.perf_counter() - t
            print(f"{label}: browser, HTML set -> scene synchronized in the iframe {drawn:.2f} s")
        b.close()

# -- where a frame's time goes in software WebGL (the same documents, one variable changed at a time) -------------
FRAME_JS = """async (n) => {
  const rw = window.global.renderWindow, ren = rw.getRenderers().find((r) => r.getViewProps().length);
  const cam = ren.getActiveCamera(), gl = rw.getViews()[0].getContext(), px = new Uint8Array(4);
  const frame = () => { const t = performance.now(); cam.azimuth(3); ren.resetCameraClippingRange(); rw.render();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px); return performance.now() - t; };  // drawn and finished
  const med = (f) => { const x = []; for (let i = 0; i < n; i++) x.push(f()); x.sort((a, b) => a - b); return x[n >> 1]; };
  const js = () => { const t = performance.now(); cam.azimuth(3); rw.render(); return performance.now() - t; };
  frame();
  const out = {frame: med(frame), js: med(js)};
  const keep = ren.getLights().filter((l) => l.getLightType() === "HeadLight");
  ren.removeAllLights(); keep.forEach((l) => { l.setIntensity(1.0); ren.addLight(l); }); frame();
  out.one_light = med(frame);
  return out;
}"""
MSAA = ('powerPreference:"high-performance",antialias:!1})', 'powerPreference:"high-performance"})')

if shutil.which("chromium"):
    docs = []
    for res in (30, 100, 200):
        ball = pv.Sphere(radius=20.0, theta_resolution=res, phi_resolution=res)
        ball.cell_data["half"] = (ball.cell_centers().points[:, 0] > 5.0).astype(float)
        sc = Scene(window_size=(480, 360), max_triangles=None,
                   styles={"b": {"scalars": "half", "cmap": "coolwarm", "show_scalar_bar": False}})
        sc.update({"b": ball})
        docs.append((ball.n_cells, vtkjs_document(sc.plotter.render_window, max_triangles=None,
                                                  interactive_triangles=None)))
        sc.close()
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=shutil.which("chromium"), headless=True, args=ARGS)
        print(f"\nms per frame (render + finish, median of 9; load average {os.getloadavg()[0]:.1f}); "
              "the documents draw without multisampling (MSAA: WebGL's default):")
        for n, doc in docs:
            row = {}
            for label, size, msaa in (("480x360", (480, 360), False), ("480x360 MSAA", (480, 360), True),
                                      ("240x180", (240, 180), False), ("960x720", (960, 720), False)):
                pg = b.new_page(viewport={"width": size[0], "height": size[1]})
                pg.set_content(doc.replace(*MSAA) if msaa else doc)
                pg.wait_for_function("() => document.body.dataset.ctkitFullMs", timeout=60_000)
                row[label] = pg.evaluate(FRAME_JS, 9)
                pg.close()
            print(f"{n:>7,} triangles: " + ", ".join(f"{k} {v['frame']:.0f}" for k, v in row.items())
                  + f"; 480x360 with one light (not five) {row['480x360']['one_light']:.0f}"
                  + f"; the JavaScript render() call {row['480x360']['js']:.1f}")
        b.close()
