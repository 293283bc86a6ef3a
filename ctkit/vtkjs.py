"""Offline vtk.js documents: a VTK scene as one self-contained HTML page that turns in the browser.

:func:`vtkjs_document` serializes a render window's visible actors (meshes,
colours, scalars with their lookup tables) and cameras with trame-vtk's own
serializers and writes them into trame-vtk's offline vtk.js viewer
(``trame_vtk.modules.vtk.serializers``, ``trame_vtk.tools.vtksz2html``: the
code behind pyvista's ``plotter.trame.export_html``, without the trame server
that one starts in the process only to call the serializer). The document
needs no server and loads nothing from the network (it carries a
Content-Security-Policy that forbids it). :mod:`ctkit.report` (its
:func:`~ctkit.report.scene`) and the widgets' rotatable view both use it.

A browser without a GPU draws WebGL in software (SwiftShader): there the
draw time grows with the triangles shown. So the document shows *display
copies*: every actor whose mesh is a volume mesh shows its outer surface,
and when the scene holds more than ``max_triangles`` triangles
(:data:`DISPLAY_TRIANGLES`, 100,000) the big meshes are shown as decimated
copies (:func:`display_copy`), sharing the budget so that small meshes
(markers, seeds) stay whole. The render window's own meshes are put back
after the export: the picture and every computation keep full resolution.
:class:`DisplayCopies` keeps the copies between exports (a mesh that did not
change is not decimated again) and says how many triangles the view shows.

trame-vtk is optional (``pip install 'ctkit-fe[widgets]'``); it is imported
on first use. trame parses ``sys.argv`` when some of its modules are imported
or a server starts, and exits on options it cannot read (pytest's, for one):
:func:`bare_argv` is the one guard against that, for the library and the
widgets alike.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import re
import sys
import zipfile

from .errors import MissingDependencyError

__all__ = ["DISPLAY_TRIANGLES", "DisplayCopies", "bare_argv", "display_copy", "require_vtkjs", "vtkjs_document"]

#: Triangles an offline vtk.js document shows at most (software WebGL draws ~100k in a few tens of ms).
DISPLAY_TRIANGLES = 100_000

#: What to install for the offline vtk.js view.
NEEDS_TRAME_VTK = "the offline vtk.js view needs trame-vtk: pip install 'ctkit-fe[widgets]'"

# The exported document loads nothing from the network: vtk.js only needs inline scripts
# and styles, and data:/blob: URLs (its viewer would otherwise fetch favicons from the web).
_CSP = ("default-src 'none'; script-src 'unsafe-inline' 'unsafe-eval' blob:; style-src 'unsafe-inline'; "
        "img-src data: blob:; font-src data:; connect-src data: blob:; worker-src blob:")

# Keeps the camera the user turned to across exports of one scene, in the parent window (the
# srcdoc frame has its origin); applied when the kernel's camera is still the one it was turned
# from. The vtk.js viewer exposes its render window as window.global.renderWindow.
_CAMERA_JS = """<script>
(() => {
  const KEY = %(key)s, SIG = %(sig)s, kernel = JSON.parse(SIG);
  let store = {};
  try { store = window.parent.ctkitSceneCameras = window.parent.ctkitSceneCameras || {}; } catch (e) {}
  const near = (a, b) => a.every((v, i) => Math.abs(v - b[i]) <= 1e-6 * (1 + Math.abs(b[i])));
  let tries = 0;
  function hook() {
    const rw = window.global && window.global.renderWindow;
    const ren = rw && rw.getRenderers().find(
      (r) => r.getViewProps().length && near(r.getActiveCamera().getPosition(), kernel[0]));
    if (!ren) {
      if (++tries < 400) setTimeout(hook, 25);
      return;
    }
    const cam = ren.getActiveCamera();
    const saved = store[KEY];
    if (saved && saved.sig === SIG) {
      cam.setPosition(...saved.position);
      cam.setFocalPoint(...saved.focalPoint);
      cam.setViewUp(...saved.viewUp);
      ren.resetCameraClippingRange();
      rw.render();
    }
    cam.onModified(() => {
      store[KEY] = {sig: SIG, position: cam.getPosition(), focalPoint: cam.getFocalPoint(), viewUp: cam.getViewUp()};
    });
    document.body.dataset.ctkitCamera = saved && saved.sig === SIG ? "kept" : "kernel";
    document.body.dataset.ctkitReadyMs = Math.round(performance.now());  // from the document's start
  }
  hook();
})();
</script>
"""


@contextlib.contextmanager
def bare_argv():
    """``sys.argv`` cut to the program name meanwhile.

    trame parses ``sys.argv`` when its application modules are imported or a
    server starts, and exits on options it cannot read (such as pytest's):
    import or start trame pieces inside this block.

    Examples
    --------
    >>> import sys
    >>> with bare_argv():
    ...     len(sys.argv)
    1
    """
    argv = sys.argv
    sys.argv = argv[:1]
    try:
        yield
    finally:
        sys.argv = argv


def _vtkjs():
    """trame-vtk's scene serializers and offline viewer writer (imported on first use)."""
    try:
        with bare_argv():  # these modules do not parse it, today
            from trame_vtk.modules.vtk import serializers
            from trame_vtk.tools.vtksz2html import write_html
    except ImportError as exc:
        raise MissingDependencyError(f"{NEEDS_TRAME_VTK} ({exc})") from None
    return serializers, write_html


def require_vtkjs() -> None:
    """Raise :class:`~ctkit.errors.MissingDependencyError` (naming the extra) unless trame-vtk can be imported."""
    _vtkjs()


def _camera_signature(camera) -> str:
    return json.dumps([[round(float(v), 9) for v in vec] for vec in
                       (camera.GetPosition(), camera.GetFocalPoint(), camera.GetViewUp())])


def _drop_hidden(node: dict) -> None:
    """Leave hidden actors (and so their arrays) out of a serialized scene tree, in place."""
    deps = node.get("dependencies") or []
    hidden = {d.get("id") for d in deps if "Actor" in str(d.get("type", ""))
              and (d.get("properties") or {}).get("visibility") == 0}
    if hidden:
        refs = {f"instance:${{{h}}}" for h in hidden}
        node["dependencies"] = deps = [d for d in deps if d.get("id") not in hidden]
        node["calls"] = [c for c in node.get("calls", []) if not (len(c) > 1 and set(map(str, c[1])) & refs)]
    for d in deps:
        _drop_hidden(d)


def _surface(mesh):
    """The triangles a mesh shows: itself (a triangulated PolyData) or its outer surface."""
    import pyvista as pv

    mesh = pv.wrap(mesh)
    if not isinstance(mesh, pv.PolyData):
        mesh = mesh.extract_surface(algorithm=None, pass_pointid=False, pass_cellid=False)  # cell data kept
    if mesh.n_cells and not mesh.is_all_triangles:
        mesh = mesh.triangulate()
    return mesh


def display_copy(mesh, *, max_triangles: int = DISPLAY_TRIANGLES):
    """A copy of ``mesh`` to show in a browser: its triangulated surface, decimated to ``max_triangles`` at most.

    Decimation is quadric clustering (``vtkQuadricClustering``: one linear
    pass, about 1 s per million triangles here), with a grid sized from the
    surface's area so that one pass usually suffices. Cell data follow their
    cells; point data are taken from the nearest point of the full mesh.
    Volume meshes (``UnstructuredGrid``) become their outer surface.

    Parameters
    ----------
    mesh : pyvista.DataSet
        Surface or volume mesh, world mm.
    max_triangles : int
        Triangles the copy has at most (>= 100).

    Returns
    -------
    pyvista.PolyData
        ``mesh`` itself when it is a triangle surface within the budget, else a new surface.

    Examples
    --------
    >>> import pyvista as pv
    >>> ball = pv.Sphere(radius=10.0, theta_resolution=200, phi_resolution=200)
    >>> ball.n_cells > 50_000
    True
    >>> small = display_copy(ball, max_triangles=20_000)
    >>> 10_000 < small.n_cells <= 20_000
    True
    """
    import numpy as np
    import pyvista as pv
    from vtkmodules.vtkFiltersCore import vtkQuadricClustering

    if int(max_triangles) < 100:
        from .errors import ParameterError

        raise ParameterError(f"max_triangles must be at least 100, got {max_triangles!r}")
    surf = _surface(mesh)
    if surf.n_cells <= max_triangles:
        return surf
    b = np.asarray(surf.bounds, float)
    ext = np.maximum(b[1::2] - b[0::2], 1e-9)
    area = float(surf.area)
    # about 2.6 triangles per grid cell of side h the surface passes through (measured on spheres, bones)
    h = np.sqrt(2.6 * area / max_triangles) if area > 0 else float(ext.max()) / 100.0
    out = surf
    for _ in range(6):
        f = vtkQuadricClustering()
        f.SetInputData(surf)
        f.SetAutoAdjustNumberOfDivisions(False)
        f.SetNumberOfDivisions(*(max(1, int(np.ceil(e / h))) for e in ext))
        f.SetCopyCellData(True)
        f.Update()
        out = pv.wrap(f.GetOutput())
        if out.n_cells <= max_triangles:
            break
        h *= float(np.sqrt(out.n_cells / max_triangles)) * 1.03
    if surf.point_data and out.n_points:
        from scipy.spatial import cKDTree

        nearest = cKDTree(surf.points).query(out.points)[1]
        for name in surf.point_data.keys():
            out.point_data[name] = surf.point_data[name][nearest]
        active = surf.point_data.active_scalars_name
        if active is not None:
            out.point_data.active_scalars_name = active
    active = surf.cell_data.active_scalars_name
    if active is not None and active in out.cell_data:
        out.cell_data.active_scalars_name = active
    return out


def _budgets(counts: dict, budget: int) -> dict:
    """Share ``budget`` triangles: meshes below their fair share stay whole, the big ones split the rest."""
    out, left, remaining = {}, len(counts), int(budget)
    for k, n in sorted(counts.items(), key=lambda kv: kv[1]):
        fair = max(remaining // max(left, 1), 100)
        out[k] = min(n, fair)
        remaining -= out[k]
        left -= 1
    return out


class DisplayCopies:
    """The meshes an offline vtk.js document shows in place of a render window's own, kept between exports.

    Parameters
    ----------
    max_triangles : int or None
        Triangles the whole scene shows at most; None: every mesh whole
        (volume meshes still as their surface).

    Attributes
    ----------
    shown, full : int
        Triangles of the visible meshes in the last export: as shown, and at
        full resolution (their surfaces).
    seconds : float
        Time the last export spent making copies (0 when all were kept).

    Examples
    --------
    >>> import pyvista as pv
    >>> pl = pv.Plotter(off_screen=True, window_size=(80, 60))
    >>> _ = pl.add_mesh(pv.Sphere(theta_resolution=300, phi_resolution=300))
    >>> copies = DisplayCopies(max_triangles=20_000)
    >>> with copies.applied(pl.render_window):
    ...     pass  # export here
    >>> copies.decimated, copies.shown <= 20_000 < copies.full
    (True, True)
    >>> pl.close()
    """

    def __init__(self, max_triangles: int | None = DISPLAY_TRIANGLES):
        self.max_triangles = None if max_triangles is None else int(max_triangles)
        self._cache: dict = {}  # id(mesh) -> (mtime, surface, {budget: copy})
        self.shown = self.full = 0
        self.seconds = 0.0

    @property
    def decimated(self) -> bool:
        """Whether the last export showed fewer triangles than the full meshes have."""
        return self.shown < self.full

    def _visible_mappers(self, render_window):
        renderers = render_window.GetRenderers()
        for i in range(renderers.GetNumberOfItems()):
            props = renderers.GetItemAsObject(i).GetViewProps()
            for j in range(props.GetNumberOfItems()):
                actor = props.GetItemAsObject(j)
                mapper = actor.GetMapper() if hasattr(actor, "GetMapper") else None
                if actor.GetVisibility() and mapper is not None and mapper.GetInputDataObject(0, 0) is not None:
                    yield mapper

    @contextlib.contextmanager
    def applied(self, render_window):
        """Within the block the visible actors show their display copies; their own meshes come back after."""
        import time

        t0 = time.perf_counter()
        mappers = list(self._visible_mappers(render_window))
        surfaces, keep = {}, {}
        for m in mappers:
            mesh = m.GetInputDataObject(0, 0)
            entry = self._cache.get(id(mesh))
            if entry is None or entry[0] != mesh.GetMTime() or entry[3] is not mesh:
                entry = (mesh.GetMTime(), _surface(mesh), {}, mesh)
            self._cache[id(mesh)] = entry
            keep[id(mesh)] = entry
            surfaces[m] = entry
        self._cache = keep  # meshes no longer shown are forgotten
        counts = {m: e[1].n_cells for m, e in surfaces.items()}
        budgets = counts if self.max_triangles is None or sum(counts.values()) <= self.max_triangles             else _budgets(counts, self.max_triangles)
        originals = []
        shown = 0
        for m, (_, surf, copies, mesh) in surfaces.items():
            n = budgets[m]
            if n >= surf.n_cells:
                copy = surf
            else:
                copy = copies.get(n)
                if copy is None:
                    copies.clear()
                    copy = copies[n] = display_copy(surf, max_triangles=n)
            shown += copy.n_cells
            if copy is not mesh:
                originals.append((m, mesh))
                m.SetInputData(copy)
        self.shown, self.full = shown, sum(counts.values())
        self.seconds = time.perf_counter() - t0
        try:
            yield self
        finally:
            for m, mesh in originals:
                m.SetInputData(mesh)


def vtkjs_document(render_window, *, key: str = "", title: str = "3-D view",
                   max_triangles: int | None = DISPLAY_TRIANGLES, copies: DisplayCopies | None = None) -> str:
    """A VTK render window's scene as one self-contained, offline vtk.js HTML document.

    Parameters
    ----------
    render_window : vtkRenderWindow
        The window whose renderers, visible actors (meshes, colours, scalars
        with their lookup tables) and cameras are exported. Read only; call it
        on the thread VTK draws on.
    key : str
        Names the scene across exports: the camera the user turned to in one
        document is applied to the next with the same key, while the window's
        camera has not moved. Empty: no such memory.
    title : str
        The document's title.
    max_triangles : int or None
        Triangles the document shows at most (decimated display copies of the
        big meshes; see :class:`DisplayCopies`); None: every mesh whole.
    copies : DisplayCopies, optional
        Display copies kept between exports (its ``max_triangles`` applies);
        afterwards it tells the triangles shown.

    Returns
    -------
    str
        The HTML document (the vtk.js viewer, ~1 MB, plus the scene's arrays
        deflated and base64-encoded: ~2.8 MB at 100k triangles).

    Raises
    ------
    MissingDependencyError
        trame-vtk is not installed.

    Examples
    --------
    >>> import pyvista as pv
    >>> pl = pv.Plotter(off_screen=True, window_size=(80, 60))
    >>> _ = pl.add_mesh(pv.Sphere(radius=5.0))
    >>> doc = vtkjs_document(pl.render_window, title="ball")
    >>> "<title>ball</title>" in doc and "Content-Security-Policy" in doc
    True
    >>> pl.close()
    """
    serializers, write_html = _vtkjs()
    if copies is None:
        copies = DisplayCopies(max_triangles)
    with copies.applied(render_window):
        return _document(render_window, serializers, write_html, key=key, title=title)


def _document(render_window, serializers, write_html, *, key: str, title: str) -> str:
    serializers.initialize_serializers()
    ctx = serializers.SynchronizationContext()
    ctx.set_ignore_last_dependencies(True)  # a whole scene, not a difference to the last one
    camera = render_window.GetRenderers().GetFirstRenderer().GetActiveCamera()
    window_id = serializers.reference_id(render_window)
    scene = serializers.serialize(None, render_window, window_id, ctx, 1)
    if scene is None:
        raise RuntimeError(f"trame-vtk cannot serialize a {render_window.GetClassName()}")
    _drop_hidden(scene)
    scene["extra"] = {"vtkRefId": window_id, "centerOfRotation": camera.GetFocalPoint(),
                      "camera": serializers.reference_id(camera)}
    hashes = {}
    for entry in serializers.extract_array_hash(scene):
        hashes[entry["hash"]] = dict(**entry, content=ctx.get_cached_data_array(entry["hash"], False))
    index = json.dumps({"hashes": hashes, "scene": scene})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:  # a fixed date: the same scene gives the same document
        info = zipfile.ZipInfo("index.json", date_time=(2000, 1, 1, 0, 0, 0))
        zf.writestr(info, index, compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
    out = io.StringIO()
    write_html(buf.getvalue(), out)
    doc = out.getvalue()
    doc = re.sub(r"<title>.*?</title>", lambda _: f"<title>{html.escape(title)}</title>", doc, count=1)
    doc = doc.replace("<head>", f'<head><meta http-equiv="Content-Security-Policy" content="{_CSP}">', 1)
    doc = doc.replace("[16,32,96,160,196].forEach(", "[].forEach(", 1)  # the viewer's favicons from the web
    if key:
        js = _CAMERA_JS % {"key": json.dumps(key), "sig": json.dumps(_camera_signature(camera))}
        doc = doc.replace("</body>", js + "</body>", 1)
    return doc
