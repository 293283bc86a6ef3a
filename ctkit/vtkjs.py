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

What a frame costs there (headless Chromium, SwiftShader, 2 cores shared,
load average 7-9; ``benchmarks/bench_rotate.py`` prints these; ms per frame
drawn and finished, 1.7k / 20k / 79k triangles): 95 / 167 / 184 at 480 x 360;
213 / 203 / 773 with 4x multisampling (WebGL's default antialiasing); 57 /
106 / 187 at 240 x 180 and 288 / 282 / 844 at 960 x 720; 31 / 102 / 140 with
one light instead of pyvista's five. The viewer's JavaScript is negligible (a
``render()`` call takes 0.3-0.9 ms: nothing is uploaded again per frame);
the time goes to rasterizing and shading, in proportion to the pixels, the
samples per pixel, the lights and the triangles. Float64 points and data
arrays are sent as float32 (what WebGL draws anyway). So the document

* asks for a WebGL context without multisampling;
* carries, for scenes of more than ``interactive_triangles``
  (:data:`INTERACTIVE_TRIANGLES`) triangles, a second, coarser copy of the big
  meshes (hidden), which the page shows instead of the full copy while the
  mouse turns or zooms the view and puts back when it is released; meanwhile
  it also draws at :data:`INTERACTIVE_SCALE` (half) the width and height, the
  canvas scaled up by the browser;
* draws that coarse copy first when it loads, then the full one, whose arrays
  are packed apart (raw deflate, read by the browser's ``DecompressionStream``)
  and decoded only after that first frame.

The page marks its state on ``document.body.dataset``: ``ctkitDrawnMs`` (the
first frame with the meshes, ms from the document's start), ``ctkitFullMs``
(the full copy drawn), ``ctkitDetail`` (``first``: the coarse copy drawn first,
``interactive``: while the view turns, ``full``).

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
import zlib

from .errors import MissingDependencyError

__all__ = ["DISPLAY_TRIANGLES", "INTERACTIVE_SCALE", "INTERACTIVE_TRIANGLES", "DisplayCopies", "bare_argv", "display_copy",
           "require_vtkjs", "vtkjs_document"]

#: Triangles an offline vtk.js document shows at most, at rest.
DISPLAY_TRIANGLES = 100_000

#: Triangles it draws at most while the mouse turns the view (software WebGL: ~10 ms per 1,000 under load).
INTERACTIVE_TRIANGLES = 10_000

#: Pixels the view draws while the mouse turns it, as a fraction of its width and height (CSS scales it up).
INTERACTIVE_SCALE = 0.5

#: What to install for the offline vtk.js view.
NEEDS_TRAME_VTK = "the offline vtk.js view needs trame-vtk: pip install 'ctkit-fe[widgets]'"

# The exported document loads nothing from the network: vtk.js only needs inline scripts
# and styles, and data:/blob: URLs (its viewer would otherwise fetch favicons from the web).
_CSP = ("default-src 'none'; script-src 'unsafe-inline' 'unsafe-eval' blob:; style-src 'unsafe-inline'; "
        "img-src data: blob:; font-src data:; connect-src data: blob:; worker-src blob:")

# The page's own script. trame-vtk's viewer is patched (see _VIEWER_PATCHES) to call
# global.ctkitSynchronized(renderWindow, context) right after the scene's objects exist (their arrays
# arrive later), where LOD's [full, coarse] actor ids are looked up. The coarse copies draw first, the
# full ones once that frame is drawn; while the interactor animates (a drag, a wheel turn) the coarse
# ones are shown. The camera the user turned to is kept across exports of one scene (KEY), in the
# parent window (the srcdoc frame has its origin), and applied when the kernel's camera is still the
# one it was turned from (SIG).
_VIEW_JS = """<script>
(() => {
  const KEY = %(key)s, SIG = %(sig)s, LOD = %(lod)s, SCALE = %(scale)s, LATER = %(later)s, kernel = JSON.parse(SIG), body = document.body.dataset;
  let store = {};
  try { if (KEY) store = window.parent.ctkitSceneCameras = window.parent.ctkitSceneCameras || {}; } catch (e) {}
  const near = (a, b) => a.every((v, i) => Math.abs(v - b[i]) <= 1e-6 * (1 + Math.abs(b[i])));
  const now = () => Math.round(performance.now());  // ms from the document's start
  let done = false;
  function camera(rw) {
    const ren = rw.getRenderers().find(
      (r) => r.getViewProps().length && near(r.getActiveCamera().getPosition(), kernel[0]));
    if (!ren) return false;
    const cam = ren.getActiveCamera(), saved = KEY && store[KEY];
    if (saved && saved.sig === SIG) {
      cam.setPosition(...saved.position);
      cam.setFocalPoint(...saved.focalPoint);
      cam.setViewUp(...saved.viewUp);
      ren.resetCameraClippingRange();
    }
    if (KEY) cam.onModified(() => {
      store[KEY] = {sig: SIG, position: cam.getPosition(), focalPoint: cam.getFocalPoint(), viewUp: cam.getViewUp()};
    });
    body.ctkitCamera = saved && saved.sig === SIG ? "kept" : "kernel";
    body.ctkitReadyMs = now();
    return true;
  }
  const hasPoints = (a) => { const d = a.getMapper && a.getMapper() && a.getMapper().getInputData();
                             return !!d && d.getNumberOfPoints() > 0; };
  window.global.ctkitSynchronized = (rw, ctx) => {
    done = camera(rw);
    const pairs = LOD.map(([f, c]) => [ctx.getInstance(f), ctx.getInstance(c)]).filter(([f, c]) => f && c);
    const shown = () => rw.getRenderers().some((r) => r.getActors().some((a) => a.getVisibility() && hasPoints(a)));
    const view = rw.getViews()[0], it = rw.getInteractor();
    let still = null;  // the canvas size at rest, while the view turns at SCALE of it
    let full = !pairs.length;  // the full copies' arrays are there
    const detail = (turning) => {
      const coarse = turning || !full;
      for (const [f, c] of pairs) { f.setVisibility(!coarse); c.setVisibility(coarse); }
      if (turning && SCALE < 1 && !still) {
        still = view.getSize().slice();
        view.setSize(Math.max(1, Math.round(still[0] * SCALE)), Math.max(1, Math.round(still[1] * SCALE)));
      } else if (!turning && still) {
        view.setSize(...still);
        still = null;
      }
      body.ctkitDetail = turning ? "interactive" : full ? "full" : "first";
    };
    detail(false);  // the coarse copies first
    const showFull = () => setTimeout(() => { full = true; if (!it.isAnimating()) { detail(false); rw.render(); } }, 0);
    it.onRenderEvent(() => {
      if (!body.ctkitDrawnMs && shown()) {
        body.ctkitDrawnMs = now();
        if (!full) (LATER ? window.global.ctkitLoadLater() : Promise.resolve()).then(showFull);
      }
      if (full && !turning() && !body.ctkitFullMs && shown()) body.ctkitFullMs = now();
    });
    const turning = () => body.ctkitDetail === "interactive";
    let waited = 0;
    (function first() {  // draw as soon as the first arrays are in (the full copies' may come later)
      if (body.ctkitDrawnMs) return;
      if (shown()) rw.render(); else if (++waited < 3000) setTimeout(first, 10);  // 30 s at most: an empty scene
    })();
    it.onStartAnimation(() => detail(true));
    it.onEndAnimation(() => detail(false));  // the interactor draws once more after this
  };
  // the full copies' arrays, kept out of the scene the viewer decodes first (raw deflate of {hash: content})
  let later = null;
  const waiting = [], packed = document.getElementById("ctkit-later");  // read now: the viewer empties the body
  const laterText = packed ? packed.textContent.trim() : "";
  window.global.ctkitLater = (hash) => new Promise((res) => later ? res(later[hash]) : waiting.push([hash, res]));
  window.global.ctkitLoadLater = async () => {
    const bin = atob(laterText);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate-raw"));
    later = JSON.parse(await new Response(stream).text());
    waiting.splice(0).forEach(([hash, res]) => res(later[hash]));
    await new Promise((res) => setTimeout(res, 0));  // the viewer sets the arrays meanwhile
  };
  let tries = 0;
  (function poll() {  // without the viewer's call (another trame-vtk): the camera only
    const rw = window.global && window.global.renderWindow;
    if (done || body.ctkitReadyMs) return;
    if (!(rw && camera(rw)) && ++tries < 400) setTimeout(poll, 25);
  })();
})();
</script>
"""

# (what, text in trame-vtk's offline viewer, replacement): the context without multisampling, the
# synchronizer context and the moment the scene's objects exist handed to _VIEW_JS.
_VIEWER_PATCHES = (
    ("antialias", 'powerPreference:"high-performance"})=>{const l=typeof WebGL2',
     'powerPreference:"high-performance",antialias:!1})=>{const l=typeof WebGL2'),
    ("hook", "a.synchronize(s.scene),a.render()",
     "a.synchronize(s.scene),global.ctkitSynchronized&&global.ctkitSynchronized(n,r),a.render()"),
    ("later", "r.setFetchArrayFunction(o=>Promise.resolve(s.hashes[o].content))",
     "r.setFetchArrayFunction(o=>s.hashes[o].content==null&&global.ctkitLater?global.ctkitLater(o):"
     "Promise.resolve(s.hashes[o].content))"),
)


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


def _float32(mesh):
    """``mesh``, or a shallow copy whose float64 points and data arrays are float32 (what WebGL draws anyway).

    Halves those arrays in the document. Active normals, texture coordinates
    and vectors are left as they are.
    """
    import numpy as np

    wide = lambda a: isinstance(a, np.ndarray) and a.dtype == np.float64  # noqa: E731
    attrs = {}
    for where in ("point_data", "cell_data"):
        data = getattr(mesh, where)
        special = {data.active_normals_name, data.active_texture_coordinates_name, data.active_vectors_name} - {None}
        attrs[where] = [k for k in data.keys() if k not in special and wide(data[k])]
    if not wide(mesh.points) and not any(attrs.values()):
        return mesh
    out = mesh.copy(deep=False)
    if wide(mesh.points):
        out.points = mesh.points.astype(np.float32)
    for where, names in attrs.items():
        src, dst = getattr(mesh, where), getattr(out, where)
        active = src.active_scalars_name
        for k in names:
            dst[k] = src[k].astype(np.float32)
        if active is not None:
            dst.active_scalars_name = active
    return out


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
    interactive_triangles : int or None
        Triangles the scene draws at most while the mouse turns it: when the
        shown meshes have more, the big ones get a second, coarser copy for
        that (:data:`INTERACTIVE_TRIANGLES`); None: none.

    Attributes
    ----------
    shown, full : int
        Triangles of the visible meshes in the last export: as shown, and at
        full resolution (their surfaces).
    interactive : int
        Triangles drawn while the mouse turns the view (``shown`` when no
        coarse copy was needed).
    seconds : float
        Time the last export spent making copies (0 when all were kept).

    Examples
    --------
    >>> import pyvista as pv
    >>> pl = pv.Plotter(off_screen=True, window_size=(80, 60))
    >>> _ = pl.add_mesh(pv.Sphere(theta_resolution=300, phi_resolution=300))
    >>> copies = DisplayCopies(max_triangles=20_000, interactive_triangles=5_000)
    >>> with copies.applied(pl.render_window):
    ...     pass  # export here
    >>> copies.decimated, copies.shown <= 20_000 < copies.full, copies.interactive <= 5_000
    (True, True, True)
    >>> pl.close()
    """

    def __init__(self, max_triangles: int | None = DISPLAY_TRIANGLES, *,
                 interactive_triangles: int | None = INTERACTIVE_TRIANGLES):
        self.max_triangles = None if max_triangles is None else int(max_triangles)
        self.interactive_triangles = None if interactive_triangles is None else int(interactive_triangles)
        self._cache: dict = {}  # id(mesh) -> (mtime, surface, {budget: copy}, mesh)
        self.shown = self.full = self.interactive = 0
        self.seconds = 0.0
        self.pairs: list = []  # (actor, coarse actor) during applied()

    @property
    def decimated(self) -> bool:
        """Whether the last export showed fewer triangles than the full meshes have."""
        return self.shown < self.full

    def _visible_actors(self, render_window):
        renderers = render_window.GetRenderers()
        for i in range(renderers.GetNumberOfItems()):
            renderer = renderers.GetItemAsObject(i)
            props = renderer.GetViewProps()
            for j in range(props.GetNumberOfItems()):
                actor = props.GetItemAsObject(j)
                mapper = actor.GetMapper() if hasattr(actor, "GetMapper") else None
                if not actor.GetVisibility() or mapper is None:
                    continue
                source = mapper.GetInputAlgorithm() if mapper.GetNumberOfInputConnections(0) else None
                if source is not None:
                    source.Update()  # a pipeline's output (pyvista's scalars filter) as it would be drawn
                if mapper.GetInputDataObject(0, 0) is not None:
                    yield renderer, actor, mapper

    @staticmethod
    def _copy(entry, n: int):
        _, surf, copies, _ = entry
        if n >= surf.n_cells:
            return surf
        copy = copies.get(n)
        if copy is None:
            if len(copies) > 4:
                copies.clear()
            copy = copies[n] = display_copy(surf, max_triangles=n)
        return copy

    @contextlib.contextmanager
    def applied(self, render_window, *, coarse: bool = True):
        """Within the block the visible actors show their display copies; their own meshes come back after.

        With ``coarse`` (and ``interactive_triangles``), the renderers also hold
        a coarse actor for each big mesh (:attr:`pairs`: (actor, coarse actor)),
        removed after the block.
        """
        import time

        from vtkmodules.vtkRenderingCore import vtkActor

        t0 = time.perf_counter()
        found = list(self._visible_actors(render_window))
        entries, keep = {}, {}
        for _, _, m in found:
            mesh = m.GetInputDataObject(0, 0)
            entry = self._cache.get(id(mesh))
            if entry is None or entry[0] != mesh.GetMTime() or entry[3] is not mesh:
                entry = (mesh.GetMTime(), _float32(_surface(mesh)), {}, mesh)
            self._cache[id(mesh)] = entry
            keep[id(mesh)] = entry
            entries[m] = entry
        self._cache = keep  # meshes no longer shown are forgotten
        counts = {m: e[1].n_cells for m, e in entries.items()}
        budgets = counts if self.max_triangles is None or sum(counts.values()) <= self.max_triangles \
            else _budgets(counts, self.max_triangles)
        shown_copies = {m: self._copy(e, budgets[m]) for m, e in entries.items()}
        shown = {m: c.n_cells for m, c in shown_copies.items()}
        limit = self.interactive_triangles
        small = {m: n for m, n in shown.items()}
        if coarse and limit is not None and sum(shown.values()) > limit:
            small = _budgets(shown, limit)
        originals, added, self.pairs = [], [], []
        for renderer, actor, m in found:
            mesh = entries[m][3]
            copy = shown_copies[m]
            if copy is not mesh:
                # the producer too: the connection does not keep it alive once the mapper is given the copy
                originals.append((m, m.GetInputConnection(0, 0), m.GetInputAlgorithm()))
                m.SetInputData(copy)
            if small[m] < shown[m]:
                lo = self._copy((None, copy, entries[m][2].setdefault(("coarse", shown[m]), {}), None), small[m])
                cm = m.NewInstance()
                cm.ShallowCopy(m)
                cm.SetInputData(lo)
                ca = vtkActor()
                ca.ShallowCopy(actor)
                ca.SetMapper(cm)
                renderer.AddActor(ca)
                added.append((renderer, ca))
                self.pairs.append((actor, ca))
                small[m] = lo.n_cells
        self.shown, self.full = sum(shown.values()), sum(counts.values())
        self.interactive = sum(small.values())
        self.seconds = time.perf_counter() - t0
        try:
            yield self
        finally:
            for renderer, ca in added:
                renderer.RemoveActor(ca)
            self.pairs = []
            for m, connection, _producer in originals:
                m.SetInputConnection(connection)  # the mesh or pipeline it was given


def vtkjs_document(render_window, *, key: str = "", title: str = "3-D view",
                   max_triangles: int | None = DISPLAY_TRIANGLES,
                   interactive_triangles: int | None = INTERACTIVE_TRIANGLES,
                   copies: DisplayCopies | None = None) -> str:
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
    interactive_triangles : int or None
        Triangles it draws at most while the mouse turns the view (a coarser
        copy meanwhile, and drawn first); None: the shown copy throughout.
    copies : DisplayCopies, optional
        Display copies kept between exports (its budgets apply); afterwards it
        tells the triangles shown.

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
        copies = DisplayCopies(max_triangles, interactive_triangles=interactive_triangles)
    viewer = _viewer(write_html)
    with copies.applied(render_window, coarse=viewer["hook"]):
        return _document(render_window, serializers, viewer, copies.pairs, key=key, title=title)


def _viewer(write_html) -> dict:
    """trame-vtk's offline viewer around a placeholder, patched (see _VIEWER_PATCHES); which patches took."""
    out = io.StringIO()
    write_html(b"\x00ctkit\x00", out)
    doc = out.getvalue()
    placeholder = _b64(b"\x00ctkit\x00")
    took = {}
    for what, old, new in _VIEWER_PATCHES:
        took[what] = old in doc
        doc = doc.replace(old, new, 1)
    doc = doc.replace("[16,32,96,160,196].forEach(", "[].forEach(", 1)  # the viewer's favicons from the web
    head, _, tail = doc.partition(placeholder)
    return {"head": head, "tail": tail, **took}


def _b64(data: bytes) -> str:
    import base64

    return base64.b64encode(data).decode()


def _hide(node: dict, ids: set) -> None:
    """Mark the actors ``ids`` of a serialized scene tree invisible, in place."""
    for d in node.get("dependencies") or []:
        if d.get("id") in ids:
            d.setdefault("properties", {})["visibility"] = 0
        _hide(d, ids)


def _document(render_window, serializers, viewer: dict, pairs, *, key: str, title: str) -> str:
    serializers.initialize_serializers()
    ctx = serializers.SynchronizationContext()
    ctx.set_ignore_last_dependencies(True)  # a whole scene, not a difference to the last one
    camera = render_window.GetRenderers().GetFirstRenderer().GetActiveCamera()
    window_id = serializers.reference_id(render_window)
    scene = serializers.serialize(None, render_window, window_id, ctx, 1)
    if scene is None:
        raise RuntimeError(f"trame-vtk cannot serialize a {render_window.GetClassName()}")
    _drop_hidden(scene)
    lod = [[serializers.reference_id(a), serializers.reference_id(c)] for a, c in pairs]
    _hide(scene, {c for _, c in lod})  # the coarse copies: shown by the page while the view turns
    scene["extra"] = {"vtkRefId": window_id, "centerOfRotation": camera.GetFocalPoint(),
                      "camera": serializers.reference_id(camera)}
    later = set()
    if lod and viewer["later"]:  # the full copies' own arrays: decoded once the coarse copies are drawn
        full_ids = {f for f, _ in lod}
        later = _hashes(scene, keep=full_ids) - _hashes(scene, skip=full_ids)
    hashes, deferred = {}, {}
    for entry in serializers.extract_array_hash(scene):
        content = ctx.get_cached_data_array(entry["hash"], False)
        if entry["hash"] in later:
            deferred[entry["hash"]], content = content, None
        hashes[entry["hash"]] = dict(**entry, content=content)
    index = json.dumps({"hashes": hashes, "scene": scene})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:  # a fixed date: the same scene gives the same document
        info = zipfile.ZipInfo("index.json", date_time=(2000, 1, 1, 0, 0, 0))
        zf.writestr(info, index, compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
    doc = viewer["head"] + _b64(buf.getvalue()) + viewer["tail"]
    doc = re.sub(r"<title>.*?</title>", lambda _: f"<title>{html.escape(title)}</title>", doc, count=1)
    doc = doc.replace("<head>", f'<head><meta http-equiv="Content-Security-Policy" content="{_CSP}">', 1)
    js = _VIEW_JS % {"key": json.dumps(key), "sig": json.dumps(_camera_signature(camera)),
                     "lod": json.dumps(lod if viewer["hook"] else []), "scale": json.dumps(INTERACTIVE_SCALE),
                     "later": json.dumps(bool(deferred))}
    if deferred:
        z = zlib.compressobj(1, zlib.DEFLATED, -15)  # raw deflate, as the browser's DecompressionStream reads it
        data = z.compress(json.dumps(deferred).encode()) + z.flush()
        js = f'<script type="application/octet-stream" id="ctkit-later">{_b64(data)}</script>' + js
    return doc.replace("</body>", js + "</body>", 1)


def _hashes(node: dict, *, keep: set | None = None, skip: set = frozenset(), inside: bool = False) -> set:
    """Array hashes a serialized scene tree refers to: only under the nodes ``keep`` (all when None), none under
    the nodes ``skip``."""
    if node.get("id") in skip:
        return set()
    inside = inside or keep is None or node.get("id") in keep
    out = set()
    if inside:
        out = {e["hash"] for e in _vtkjs()[0].extract_array_hash({"properties": node.get("properties") or {}})}
    for d in node.get("dependencies") or []:
        out |= _hashes(d, keep=keep, skip=skip, inside=inside)
    return out
