"""Scene's rotatable view: the offline vtk.js export of the current actors, the toggle, the hand-over, errors."""

import asyncio
import base64
import html
import importlib.util
import io
import json
import re
import sys
import threading
import zipfile
import zlib

import numpy as np
import pytest
import pyvista

import widgets._base.scene as scene_mod
from ctkit.errors import ParameterError
from widgets._base.scene import MODES, Scene, vtkjs_document

from ._helpers import has_class

pyvista.OFF_SCREEN = True


def ball(radius: float = 5.0, res: int = 12) -> pyvista.PolyData:
    s = pyvista.Sphere(radius=radius, theta_resolution=res, phi_resolution=res)
    s["height"] = s.points[:, 2].copy()
    return s


@pytest.fixture
def scene():
    s = Scene(window_size=(120, 90), styles={"ball": {"scalars": "height", "cmap": "viridis"},
                                              "box": {"color": "red"}})
    yield s
    s.close()


def document(frame: str) -> str:
    """The vtk.js document inside the rotatable view's ``<iframe srcdoc>``."""
    m = re.search(r'srcdoc="([^"]*)"', frame)
    assert m, frame[:200]
    return html.unescape(m.group(1))


def index(doc: str) -> dict:
    """The serialized scene the viewer loads (its zip's index.json)."""
    m = re.search(r'base64Str = "([^"]+)"', doc)
    assert m, "no embedded scene"
    with zipfile.ZipFile(io.BytesIO(base64.b64decode(m.group(1)))) as zf:
        return json.loads(zf.read("index.json"))


def nodes(tree, vtk_type: str) -> list[dict]:
    """Every serialized object of ``vtk_type`` (e.g. vtkPolyData) in the scene tree."""
    found = []
    if isinstance(tree, dict):
        if tree.get("type") == vtk_type:
            found.append(tree)
        for v in tree.values():
            found += nodes(v, vtk_type)
    elif isinstance(tree, list):
        for v in tree:
            found += nodes(v, vtk_type)
    return found


def meshes(doc: str) -> list[tuple[int, list[str]]]:
    """(points, point/cell array names) of each exported mesh, sorted."""
    out = []
    for pd in nodes(index(doc)["scene"], "vtkPolyData"):
        props = pd["properties"]
        out.append((props["points"]["size"] // 3, sorted(f["name"] for f in props.get("fields", []))))
    return sorted(out)


def test_default_mode_is_the_picture(scene):
    png = scene.update({"ball": ball()})
    assert MODES == ("picture", "rotate", "live") and scene.mode == "picture"
    assert png[:4] == b"\x89PNG" and scene.image.value == png
    assert scene.rotate_view.value == "" and scene.rotate_view.layout.display == "none"
    assert scene.image.layout.display is None
    assert scene.exports == 0 and scene.last_export_s is None
    assert scene.mode_toggle.value == "picture" and has_class(scene.mode_toggle, "ctkit-scene-mode")
    assert has_class(scene.rotate_view, "ctkit-scene-rotate")
    assert has_class(scene.live_view, "ctkit-scene-live") and scene.live_view.layout.display == "none"
    row = scene.widget.children[3]
    assert scene.mode_toggle in row.children and len(row.children) == 4  # turn left, right, home, toggle
    plain = Scene(window_size=(60, 40), rotate=False)
    assert plain.mode_toggle not in plain.widget.children[3].children
    plain.close()


def test_rotate_exports_the_current_actors(scene):
    b = ball()
    scene.update({"ball": b, "box": pyvista.Cube(center=(8.0, 0.0, 0.0))})
    scene.set_mode("rotate")
    assert scene.mode == "rotate" and scene.mode_toggle.value == "rotate"
    assert scene.exports == 1 and scene.last_export_s > 0
    assert scene.image.layout.display == "none" and scene.rotate_view.layout.display is None
    frame = scene.rotate_view.value
    assert frame.startswith("<iframe") and 'style="width:120px;height:90px' in frame
    doc = document(frame)
    assert "OfflineLocalView" in doc and "Content-Security-Policy" in doc
    assert "[16,32,96,160,196].forEach(" not in doc  # the viewer's favicons from the web are not added
    got = meshes(doc)
    assert (b.n_points, ["Normals", "height"]) in got
    assert any(n == 24 or n == 8 for n, _ in got)  # the cube (8 points, or 24 with normals split)
    # the same camera and colours as the picture
    cam = scene.plotter.camera
    (exported,) = [c for c in nodes(index(doc)["scene"], "vtkOpenGLCamera")
                   if np.allclose(c["properties"]["position"], cam.position)]
    assert np.allclose(exported["properties"]["focalPoint"], cam.focal_point)
    colours = [p["properties"].get("diffuseColor") for p in nodes(index(doc)["scene"], "vtkOpenGLProperty")]
    assert [1.0, 0.0, 0.0] in [list(np.round(c, 6)) for c in colours if c]
    lut = nodes(index(doc)["scene"], "vtkLookupTable")
    assert lut and np.allclose(lut[0]["properties"]["valueRange"], [b["height"].min(), b["height"].max()])


def test_rotate_view_follows_changes_and_switches_back(scene):
    scene.update({"ball": ball(res=12)})
    scene.set_mode("rotate")
    first = scene.rotate_view.value
    assert meshes(document(first))[0][0] == ball(res=12).n_points
    scene.update({"ball": ball(res=20)})  # no main-thread loop: exported again at once
    assert scene.exports == 2
    assert meshes(document(scene.rotate_view.value))[0][0] == ball(res=20).n_points
    scene.turn(90.0)  # a new camera: a new document
    assert scene.exports == 3 and scene.rotate_view.value != first
    before = scene.rotate_view.value
    scene.render()  # nothing changed: the same document, byte for byte
    assert scene.exports == 4 and scene.rotate_view.value == before

    scene.set_mode("picture")
    assert scene.mode == "picture" and scene.rotate_view.value == ""
    assert scene.image.layout.display is None and scene.rotate_view.layout.display == "none"
    png = scene.update({"ball": ball(res=8)})
    assert scene.exports == 4 and scene.image.value == png  # no export in picture mode
    scene.mode_toggle.value = "rotate"  # the toggle does what set_mode does
    assert scene.mode == "rotate" and meshes(document(scene.rotate_view.value))[0][0] == ball(res=8).n_points
    with pytest.raises(ParameterError, match="mode must be one of"):
        scene.set_mode("spin")


def test_hidden_actors_are_left_out(scene):
    scene.update({"ball": ball(res=12), "box": pyvista.Cube(center=(8.0, 0.0, 0.0))})
    scene.set_mode("rotate")
    assert len(meshes(document(scene.rotate_view.value))) == 2
    scene.update({"box": None})  # hidden, its actor kept
    doc = document(scene.rotate_view.value)
    assert meshes(doc) == [(ball(res=12).n_points, ["Normals", "height"])]
    (ren,) = [r for r in nodes(index(doc)["scene"], "vtkOpenGLRenderer") if r.get("dependencies")
              and any("Actor" in d["type"] for d in r["dependencies"])]
    ids = {d["id"] for d in ren["dependencies"]}
    assert all(c[1][0][len("instance:${"):-1] in ids for c in ren["calls"])  # no call names a dropped actor


def test_volume_mesh_is_exported_as_its_surface(scene):
    grid = pyvista.ImageData(dimensions=(5, 4, 3)).cast_to_unstructured_grid().triangulate()
    grid.cell_data["E"] = np.arange(grid.n_cells, dtype=float)
    scene.styles["ball"] = {"scalars": "E"}
    scene.update({"ball": grid})
    scene.set_mode("rotate")
    ((points, names),) = meshes(document(scene.rotate_view.value))
    assert points == grid.extract_surface(algorithm=None).n_points  # the outer surface's points only
    assert "E" in names


def test_document_is_deterministic_and_keyed():
    pl = pyvista.Plotter(off_screen=True, window_size=(80, 60))
    try:
        pl.add_mesh(ball())
        pl.render()
        a = vtkjs_document(pl.render_window)
        assert a == vtkjs_document(pl.render_window)
        assert 'const KEY = "",' in a  # no key: no camera memory
        keyed = vtkjs_document(pl.render_window, key="k1", title="a <ball>")
        assert '"k1"' in keyed and "<title>a &lt;ball&gt;</title>" in keyed
    finally:
        pl.close()


def test_export_errors_are_shown_not_raised(scene, monkeypatch):
    scene.update({"ball": ball()})

    def broken(*args, **kwargs):
        raise RuntimeError("no serializer today")

    monkeypatch.setattr(scene_mod, "vtkjs_document", broken)
    scene.set_mode("rotate")  # does not raise
    assert scene.mode == "picture" and scene.mode_toggle.value == "picture"
    assert "no serializer today" in scene.note.value and scene.note.layout.display is None
    assert scene.image.layout.display is None and scene.rotate_view.value == ""
    monkeypatch.undo()
    scene.set_mode("rotate")  # works again; the note goes
    assert scene.mode == "rotate" and scene.note.value == "" and scene.exports == 1


def test_without_trame_vtk_the_toggle_stays_on_the_picture(scene, monkeypatch):
    monkeypatch.setitem(sys.modules, "trame_vtk.tools.vtksz2html", None)  # import fails
    scene.update({"ball": ball()})
    scene.mode_toggle.value = "rotate"
    assert scene.mode == "picture" and scene.mode_toggle.value == "picture"
    assert "pip install 'ctkit-fe[widgets]'" in html.unescape(scene.note.value)
    assert scene.exports == 0


def test_live_view_needs_a_kernel_loop_and_trame_pyvista(scene, monkeypatch):
    """Without a running asyncio loop on the main thread (a script, pytest) the live view says so and
    stays on the picture; without trame-pyvista the toggle says what to install. (It is drawn, turned and
    followed in a real JupyterLab by tests/widgets/test_browser_live.py.)"""
    scene.update({"ball": ball()})
    scene.set_mode("live")
    assert scene.mode == "picture" and scene.mode_toggle.value == "picture"
    assert "running Jupyter kernel" in scene.note.value and scene.image.layout.display is None
    assert scene.live_view.layout.display == "none" and scene.live_view.children == ()
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "trame_pyvista" else real(name, *a))
    scene.set_mode("live")
    assert scene.mode == "picture" and "trame-pyvista" in scene.note.value and "pip install" in scene.note.value
    monkeypatch.undo()
    scene.set_mode("rotate")  # the other views still work
    assert scene.mode == "rotate" and scene.note.value == ""
    scene.set_mode("picture")


def test_exports_wait_for_the_scene_to_rest_and_run_on_the_main_thread():
    threads = []

    async def main():
        s = Scene(window_size=(80, 60), rotate_delay=0.15)  # built on the main thread, its loop running
        real = s.rotate_html

        def traced():
            threads.append(threading.current_thread().name)
            return real()

        s.rotate_html = traced
        s.update({"ball": ball(res=8)})
        t = threading.Thread(target=lambda: setattr(s.mode_toggle, "value", "rotate"), name="subshell")
        t.start()
        t.join()
        assert s.exports == 0  # handed to the main thread, not run on the callback's
        await asyncio.sleep(0.05)
        assert s.exports == 1 and threads == ["MainThread"]
        for res in (10, 12, 14):  # a slider moving: pictures at once, one export once it rests
            s.update({"ball": ball(res=res)})
            assert s.image.layout.display is None and s.rotate_view.layout.display == "none"
            await asyncio.sleep(0.03)
        assert s.exports == 1
        await asyncio.sleep(0.3)
        assert s.exports == 2 and s.rotate_view.layout.display is None
        assert meshes(document(s.rotate_view.value))[0][0] == ball(res=14).n_points
        s.update({"ball": ball(res=8)})
        s.set_mode("picture")  # a pending export is dropped
        await asyncio.sleep(0.3)
        assert s.exports == 2
        return s

    s = asyncio.run(main())
    try:
        assert threads == ["MainThread", "MainThread"]
        assert s._export_runner.stats["dispatched"] == 1
    finally:
        s.close()


def test_live_route_follows_the_server_the_page_came_from():
    from widgets._base.scene import live_route

    assert live_route({"PYVISTA_TRAME_SERVER_PROXY_PREFIX": "/lab/proxy/"}) == "/lab/proxy/"
    assert live_route({"JUPYTERHUB_SERVICE_PREFIX": "/user/ada/"}) == "/user/ada/proxy/"
    assert live_route({"VOILA_BASE_URL": "/"}) is None  # a standalone Voila has no proxy route: localhost
    assert live_route({}) == "/proxy/"  # JupyterLab with jupyter-server-proxy (a widgets dependency)


def test_big_scenes_show_decimated_copies_and_keep_their_own_meshes():
    """Over ``max_triangles`` the rotatable view shows decimated copies (the budget shared so that small meshes
    stay whole, cell and point data kept) and says so; the plotter keeps the full meshes."""
    big = pyvista.Sphere(radius=10.0, theta_resolution=150, phi_resolution=150)  # 44,400 triangles
    big["height"] = big.points[:, 2].copy()
    big.cell_data["part"] = (big.cell_centers().points[:, 0] > 0).astype(float)
    marker = pyvista.Cube(center=(15.0, 0.0, 0.0)).triangulate()  # 12 triangles
    s = Scene(window_size=(120, 90), styles={"big": {"scalars": "part"}, "marker": {"color": "red"}},
              max_triangles=10_000)
    try:
        s.update({"big": big, "marker": marker})
        s.set_mode("rotate")
        c = s.display_copies
        assert c.decimated and c.full == big.n_cells + 12 and 9_000 < c.shown <= 10_000
        assert "decimated copy" in s.rotate_info.value and f"{c.full:,}" in s.rotate_info.value
        assert s.rotate_info.layout.display is None  # shown under the rotatable view
        shown = meshes(document(s.rotate_view.value))
        assert shown[0][0] == marker.n_points  # the marker whole
        assert 4_000 < shown[1][0] < 6_000 and "part" in shown[1][1]  # the cell data shown kept
        assert s.actor("big").mapper.GetInput().GetNumberOfCells() == big.n_cells  # the plotter's mesh is whole
        first = s.display_copies.seconds
        s.set_mode("picture")
        assert s.rotate_info.layout.display == "none"
        s.set_mode("rotate")  # exported again; the meshes did not change: the copies are reused
        assert s.display_copies.shown == c.shown and s.display_copies.seconds < max(first, 0.01)
        s.set_mode("picture")
    finally:
        s.close()
    whole = Scene(window_size=(120, 90), max_triangles=None)
    try:
        whole.update({"big": big})
        whole.set_mode("rotate")
        assert not whole.display_copies.decimated and whole.rotate_info.value == ""
    finally:
        whole.close()


def test_display_copy_keeps_within_budget_and_checks_it():
    from ctkit.errors import ParameterError
    from ctkit.vtkjs import display_copy

    big = pyvista.Sphere(radius=10.0, theta_resolution=200, phi_resolution=200)
    big["height"] = big.points[:, 2].copy()
    big.cell_data["id"] = np.arange(big.n_cells, dtype=float)
    for budget in (2_000, 30_000):
        small = display_copy(big, max_triangles=budget)
        assert 0.6 * budget < small.n_cells <= budget and small.is_all_triangles
        assert np.allclose(small["height"], small.points[:, 2], atol=1.0)  # from the nearest full point
        assert small.cell_data["id"].max() < big.n_cells
        assert np.allclose(small.bounds, big.bounds, atol=0.5)  # the same shape
    assert display_copy(big, max_triangles=10**6) is big
    with pytest.raises(ParameterError, match="max_triangles"):
        display_copy(big, max_triangles=10)


def test_big_scene_carries_a_hidden_coarse_copy_to_turn():
    from ctkit.render import prefer_egl
    from ctkit.vtkjs import DisplayCopies

    prefer_egl()
    big = pyvista.Sphere(radius=10.0, theta_resolution=120, phi_resolution=120)  # 28k triangles
    big.cell_data["E"] = np.linspace(1.0, 2.0, big.n_cells)  # float64
    marker = ball(res=8)
    pl = pyvista.Plotter(off_screen=True, window_size=(80, 60))
    try:
        a_big = pl.add_mesh(big, scalars="E")
        pl.add_mesh(marker, color="red")
        pl.render()
        copies = DisplayCopies(max_triangles=20_000, interactive_triangles=4_000)
        doc = vtkjs_document(pl.render_window, copies=copies)
        assert copies.shown <= 20_000 < copies.full and copies.interactive <= 4_000
        scene_tree = index(doc)["scene"]
        actors = [a for a in nodes(scene_tree, "vtkOpenGLActor")]
        hidden = [a["id"] for a in actors if a["properties"].get("visibility") == 0]
        assert len(actors) == 3 and len(hidden) == 1  # the big mesh twice (one hidden), the marker
        lod = json.loads(re.search(r"LOD = (\[.*?\]), SCALE", doc).group(1))
        assert len(lod) == 1 and lod[0][1] == hidden[0] and lod[0][0] in {a["id"] for a in actors}
        cells = sorted(p["properties"]["polys"]["size"] // 4 for p in nodes(scene_tree, "vtkPolyData"))
        assert cells[0] == marker.n_cells and cells[1] <= 4_000 - marker.n_cells < cells[2] <= 20_000
        # the full copy's arrays come after the scene the viewer decodes first: raw deflate of {hash: content}
        idx = index(doc)
        deferred = {h for h, e in idx["hashes"].items() if e["content"] is None}
        packed = re.search(r'<script type="application/octet-stream" id="ctkit-later">([^<]+)</script>', doc)
        later = json.loads(zlib.decompress(base64.b64decode(packed.group(1)), -15))
        assert deferred and set(later) == deferred and all(later.values())
        types = {e["type"] for e in idx["hashes"].values()}
        assert "Float32Array" in types and "Float64Array" not in types  # E and the points sent as float32
        assert big.cell_data["E"].dtype == np.float64  # the scene's own mesh untouched
        full_actor = next(a for a in actors if a["id"] == lod[0][0])
        assert deferred == {h for h in deferred if h in json.dumps(full_actor)}  # the full copy's own arrays only
        assert pl.renderer.GetActors().GetNumberOfItems() == 2  # the coarse actor was only lent to the export
        source = a_big.mapper.GetInputAlgorithm()  # pyvista's scalars filter, fed the mesh, as before the export
        assert source is not None and source.GetInputDataObject(0, 0) is big
        whole = vtkjs_document(pl.render_window, max_triangles=None, interactive_triangles=None)
        assert "LOD = []" in whole
    finally:
        pl.close()
