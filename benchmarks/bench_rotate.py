"""Rotatable view of widgets._scene: export time in the kernel, HTML size, time to draw in Chromium.

Run: python benchmarks/bench_rotate.py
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
from widgets._scene import Scene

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
    label += f" (shown surface {surf.n_cells} triangles, {surf.n_points} points)"
    print(f"{label}: render+PNG {render:.3f} s, export to the widget {statistics.median(times):.3f} s "
          f"(median of 3), document {len(doc) / 1e6:.2f} MB, widget value {len(sc.rotate_view.value) / 1e6:.2f} MB")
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
