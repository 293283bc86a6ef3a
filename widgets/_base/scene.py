"""3-D previews for the widgets: one off-screen pyvista plotter, shown as a PNG.

The "static" backend: a :class:`Scene` keeps one off-screen
:class:`pyvista.Plotter` alive for the widget's lifetime, swaps the meshes of
its actors when the parameters change (no new plotter per slider move),
takes a screenshot and puts the PNG into an :class:`ipywidgets.Image`. It
needs no server route from the browser to the kernel, so it works in
JupyterLab, Voila, Binder and exported notebooks alike.

Threads
-------
With JupyterLab 4.6 and ipykernel 7, widget callbacks run on a *subshell*
thread by default (the Lab setting ``commsOverSubshells``, ``perCommTarget``
in 4.6; JupyterLab 4.7 made ``disabled`` the default, but a user or a site
may still turn it on), while the cell
that made the widget ran on the kernel's main thread. VTK drawing from the
subshell thread gives black or garbled frames and OpenGL errors. So every
render goes through a :class:`MainThreadRunner`:

* called on the main thread (a notebook cell, plain pytest, or JupyterLab with
  comms over subshells disabled), a job runs at once;
* called on another thread, the job is handed to the main thread's asyncio
  loop with ``loop.call_soon_threadsafe``. Only the latest job waits there: a
  burst of slider events that arrives while one render is queued or running
  costs one more render, of the latest state, not one per event.

The loop is the one running on the main thread when the runner is made (a
widget is built in a cell, so on the main thread); it is also remembered
when this module is imported there, for runners made later on other threads.
A handed-over render waits while a cell is running on the main thread.
Cheap 2-D updates (numpy and PIL only) need none of this and may run on the
callback's thread.

Some ipykernel releases (7.4, for one) send a frontend's comm message to
the shell that last published on that comm, which for a widget built in a
cell is the main shell; other 7.x kernels deliver it on the comm target's
subshell thread, as do all kernels for comms last used from a subshell.
Both cases work.

Headless (Linux without ``DISPLAY``, libEGL present), the first plotter sets
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` unless it is set already,
so VTK renders through EGL without trying X first.

Rotatable view
--------------
The toggle under the picture (``picture`` / ``rotate``) switches to a view
the mouse turns in the browser: the scene's actors (the same meshes,
colours, scalars and camera) exported as an offline vtk.js document and
shown in an ``<iframe srcdoc>`` inside an :class:`ipywidgets.HTML`. It needs
no server route and loads nothing from the network (the document carries a
Content-Security-Policy that forbids it), so it works wherever the picture
does. Volume meshes are shown as their outer surface (with the cut faces of
a clipped mesh), and a scene of more than ``max_triangles`` triangles (100,000)
as decimated display copies, which the line under the view says (the
picture and every result keep the full meshes): software WebGL, what a
browser without a GPU uses, draws in proportion to the triangles. The document is
:func:`ctkit.vtkjs.vtkjs_document` (the one
vtk.js exporter, which :func:`ctkit.report.scene` uses too): the scene is
serialized with trame-vtk's own serializers and viewer
(``trame_vtk.modules.vtk.serializers``, ``trame_vtk.tools.vtksz2html``),
the code behind pyvista's ``plotter.trame.export_html``, which also starts a
trame server in the kernel (an HTTP port, and ``nest_asyncio2`` patching the
kernel's asyncio) only to call that serializer: 0.57 s per export at 100k
triangles (2 s the first time) against 0.08-0.15 s here, where the arrays
are deflated at level 1 instead of 6 (2.8 instead of 2.5 MB for a 99k-triangle
sphere).

Measured here (2 shared cores; export = kernel time, load = from the HTML
reaching the page to the scene drawn in headless Chromium):

=====================================  ===========  ======  =====
scene                                  export       HTML    load
=====================================  ===========  ======  =====
surface, 100k triangles                0.08-0.15 s  2.4 MB  1.0 s
fTetWild mesh, 25k tets, 8.5k faces    0.04 s       1.3 MB  0.6 s
the same clipped, 13k tets             0.03 s       1.2 MB  0.5 s
=====================================  ===========  ======  =====

(about 1 MB of every document is the vtk.js viewer itself). The document
draws without multisampling, and while the mouse turns the view it draws a
coarse copy (at most 10k triangles, exported with the scene) at half the
pixels, the full copy again on release; it draws that coarse copy first
(see :mod:`ctkit.vtkjs` for what a frame costs). In JupyterLab with headless
Chromium's software WebGL (SwiftShader, 480 x 360 view, 2 cores shared by
other jobs, load average 10-14; ``tests/widgets/test_browser_rotate.py``
prints these; the code before these measures in the same runs in brackets):
a 6.4k-triangle surface draws its first frame 1.5-2.9 s after the toggle
(seen in a screenshot 2.6-4.6 s after, against 4.2-4.6 s) and turns at
52-83 ms per frame (270-300 ms); a 179k-triangle sphere shown as an
81k-triangle copy (9.8k while turning) draws its coarse copy 2.8-4.3 s after
the toggle (about 1 s of it decimating and exporting), the full one 0.9-1.7 s
later (seen 4.8-8.3 s after, against 6.7-8.4 s), and turns at 63-68 ms per
frame (1.0-1.7 s). At load average 5-6: 1.1 s and 27 ms, 2.7 s and 46 ms. The export
reads VTK objects, so it runs on the main thread like a render, through a
:class:`MainThreadRunner` of its own. Exporting on every change would add
~0.1 s of main-thread time to each ~0.13 s frame at 100k triangles, and
the browser needs 0.5-1 s to load each document, so a moving slider would
show a view being loaded most of the time. Instead, while the scene changes
in rotate mode, each render updates the picture, which is shown in place of
the stale rotatable view, and the rotatable view is exported again once no
new frame came for ``rotate_delay`` seconds (0.5 by default). The camera the
user turned to is kept in the page (per scene, in the parent window) and
applied to the next export as long as the kernel's camera did not move
meanwhile (the turn buttons and resets move it, and win). Without trame-vtk
the toggle says what to install and stays on ``picture``; an export that
fails is shown under the view, not raised.

A live trame view (``live``)
---------------------------
The third mode shows the same plotter through pyvista's trame ``server``
backend (trame-pyvista): an aiohttp trame server in the kernel (started on
the main thread's loop, where every render happens) streams images rendered
in the kernel to an iframe, and mouse drags in the iframe turn the kernel's
camera. Every render of the scene (a slider move) is pushed to it. The
browser must reach the trame server: through jupyter-server-proxy
(installed with the ``widgets`` extra; the iframe loads
``<prefix><port>/index.html``, with ``/proxy/`` in JupyterLab,
``$JUPYTERHUB_SERVICE_PREFIX/proxy/`` on JupyterHub/Binder, or
``$PYVISTA_TRAME_SERVER_PROXY_PREFIX``), or directly on
``http://localhost:PORT`` (a browser on the kernel's machine: a standalone
Voila, whose server has no proxy route); see :func:`live_route`.
Measured here in JupyterLab 4.7 + headless Chromium: first frame 3-5 s
after the toggle (the trame server starts once per kernel), a drag turns
the view, a new render reaches it in 0.1-0.5 s. Exported notebooks, and a
Voila app served to another machine, keep ``picture`` / ``rotate``, which
need no server route. When trame-pyvista or anywidget is missing, the toggle says
what to install and stays on ``picture``.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import importlib.util
import io
import logging
import os
import threading
import time
import uuid
from collections.abc import Callable, Mapping

import numpy as np

from ctkit.errors import MissingDependencyError, ParameterError
from ctkit.render import prefer_egl
from ctkit.vtkjs import DISPLAY_TRIANGLES, DisplayCopies, bare_argv, require_vtkjs, vtkjs_document

from .deps import require_ipywidgets

__all__ = ["MODES", "MainThreadRunner", "Scene", "png_bytes", "vtkjs_document"]

log = logging.getLogger(__name__)

_MAIN_LOOP: asyncio.AbstractEventLoop | None = None


def _main_loop() -> asyncio.AbstractEventLoop | None:
    """The asyncio loop running on the main thread, if any is known."""
    global _MAIN_LOOP
    if threading.current_thread() is threading.main_thread():
        try:
            _MAIN_LOOP = asyncio.get_running_loop()
        except RuntimeError:
            pass
    loop = _MAIN_LOOP
    if loop is not None and loop.is_closed():
        _MAIN_LOOP = loop = None
    return loop


_main_loop()  # imported in a cell: remember the kernel's loop


class MainThreadRunner:
    """Run jobs on the main thread; from other threads, the latest job only.

    Parameters
    ----------
    on_error : callable, optional
        ``on_error(exc)`` is called when a job handed over from another thread
        raises (there is no caller to raise to); by default the error is
        logged. Jobs run directly raise to their caller.

    Attributes
    ----------
    stats : dict
        Counts of jobs run ``"direct"``, handed to the main thread
        (``"dispatched"``), and dropped because a newer one replaced them
        before they ran (``"coalesced"``).

    Examples
    --------
    >>> runner = MainThreadRunner()
    >>> out = []
    >>> runner.submit(lambda: out.append(1))  # on the main thread: runs now
    >>> out, runner.stats["direct"]
    ([1], 1)
    """

    def __init__(self, *, on_error: Callable[[BaseException], None] | None = None):
        self._loop = _main_loop()
        self._lock = threading.Lock()
        self._pending: Callable[[], object] | None = None
        self._scheduled = False
        self.on_error = on_error
        self.stats = {"direct": 0, "dispatched": 0, "coalesced": 0}

    @property
    def loop(self) -> asyncio.AbstractEventLoop | None:
        """The main thread's asyncio loop jobs are handed to (None outside a kernel)."""
        return self._loop

    def submit(self, job: Callable[[], object]) -> None:
        """Run ``job()`` now on the main thread, or queue it there from another thread.

        From another thread, a queued job that has not started yet is replaced
        by ``job``. Without a running main-thread loop (a plain script), the
        job runs at once on the calling thread.
        """
        on_main = threading.current_thread() is threading.main_thread()
        loop = self._loop
        if not on_main and loop is not None and not loop.is_closed() and loop.is_running():
            with self._lock:
                if self._pending is not None:
                    self.stats["coalesced"] += 1
                self._pending = job
                if self._scheduled:
                    return
                self._scheduled = True
            try:
                loop.call_soon_threadsafe(self._drain)
                self.stats["dispatched"] += 1
                return
            except RuntimeError:  # the loop closed meanwhile
                with self._lock:
                    self._pending, self._scheduled = None, False
        with self._lock:
            if self._pending is not None:  # an older queued job would overwrite this one's result
                self.stats["coalesced"] += 1
            self._pending = None
        self.stats["direct"] += 1
        job()

    def _drain(self) -> None:
        with self._lock:
            job, self._pending = self._pending, None
            self._scheduled = False  # jobs arriving from now on queue a new call after this one
        if job is None:
            return
        try:
            job()
        except Exception as exc:  # noqa: BLE001 - nobody to raise to on the loop
            if self.on_error is not None:
                self.on_error(exc)
            else:
                log.exception("a 3-D preview update failed")


def png_bytes(rgb: np.ndarray, *, compress_level: int = 1) -> bytes:
    """PNG bytes of an (h, w, 3) or (h, w, 4) uint8 image (fast, light compression)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


#: Direction from the focal point to the camera: in front (-y in LPS), to the right and above.
DEFAULT_VIEW = (0.55, -1.0, 0.45)

#: The views :class:`Scene` shows: the PNG picture, the offline vtk.js view the mouse turns, or the live
#: trame view rendered in the kernel.
MODES = ("picture", "rotate", "live")

_NEEDS_TRAME_VTK = "the rotatable view needs trame-vtk: pip install 'ctkit-fe[widgets]'"
_NEEDS_TRAME_PYVISTA = "the live view needs trame-pyvista and anywidget: pip install 'ctkit-fe[widgets]'"


def _live_available() -> None:
    """Raise MissingDependencyError unless the live trame view can be made here."""
    missing = [m for m in ("trame_pyvista", "anywidget", "trame_vtk") if importlib.util.find_spec(m) is None]
    if missing:
        raise MissingDependencyError(f"{_NEEDS_TRAME_PYVISTA} (missing: {', '.join(missing)})")


def live_server():
    """trame-pyvista's Jupyter server: ``(server, None)`` when it runs, else ``(server, ready_future)``.

    Main thread only, inside the kernel's running asyncio loop: the server
    is started as a task on that loop (trame-pyvista's own launcher would run
    the loop re-entrantly through nest_asyncio2, which breaks the kernel
    when called from a loop callback, as widget jobs are). trame-vtklocal,
    which the server loads, would download VTK WebAssembly at start unless
    ``VTK_WASM_DIR_OVERRIDE`` names a folder: one is made if unset.
    """
    _live_available()
    asyncio.get_running_loop()  # RuntimeError without one: no kernel to serve from
    if "VTK_WASM_DIR_OVERRIDE" not in os.environ:
        import atexit
        import shutil
        import tempfile

        os.environ["VTK_WASM_DIR_OVERRIDE"] = tempfile.mkdtemp(prefix="ctkit-vtk-wasm-")
        atexit.register(shutil.rmtree, os.environ["VTK_WASM_DIR_OVERRIDE"], ignore_errors=True)  # no litter
    import pyvista as pv

    with bare_argv():
        from trame_pyvista.jupyter import get_server, launch_server

        server = get_server(name=pv.global_theme.trame.jupyter_server_name)
        if server.running:
            return server, None
        server = launch_server(server)
    return server, server.ready


def live_route(environ=None) -> str | None:
    """The URL prefix the live view's iframe reaches the trame server through, or None for ``localhost``.

    ``$PYVISTA_TRAME_SERVER_PROXY_PREFIX`` when set; on JupyterHub/Binder
    (``$JUPYTERHUB_SERVICE_PREFIX``) jupyter-server-proxy under the user's
    prefix; in a Voila kernel (``$VOILA_BASE_URL``: Voila's own server has no
    ``/proxy/`` route) ``localhost``; else ``/proxy/`` when jupyter-server-proxy
    is installed, ``localhost`` without it.
    """
    env = os.environ if environ is None else environ
    if env.get("PYVISTA_TRAME_SERVER_PROXY_PREFIX"):
        return env["PYVISTA_TRAME_SERVER_PROXY_PREFIX"]
    hub = env.get("JUPYTERHUB_SERVICE_PREFIX")
    if hub:
        return hub.rstrip("/") + "/proxy/"
    if "VOILA_BASE_URL" in env:
        return None
    return "/proxy/" if importlib.util.find_spec("jupyter_server_proxy") is not None else None


def live_widget(plotter):
    """The live trame view of ``plotter`` (trame-pyvista's ``server`` mode) as an ipywidget; the server runs.

    Main thread only. The iframe's address follows :func:`live_route`.
    """
    prefix = live_route()
    with bare_argv():
        from trame_pyvista.jupyter import show_trame

        return show_trame(plotter, mode="server", add_menu=False, server_proxy_enabled=prefix is not None,
                          server_proxy_prefix=prefix)


class Scene:
    """Meshes in one off-screen pyvista plotter, shown as a PNG in an ipywidgets.Image.

    Parameters
    ----------
    window_size : (int, int)
        Width and height of the picture in pixels.
    background : color
        Background colour (any pyvista colour).
    styles : dict of str to dict, optional
        ``add_mesh`` keywords per mesh name (``color``, ``opacity``...).
    view_vector, viewup : (float, float, float)
        Camera direction (focal point to camera) and up direction, world axes.
    css_class : str
        CSS class of the image, a stable selector for browser tests.
    rotate : bool
        Offer the ``picture`` / ``rotate`` toggle (see the module notes).
    rotate_delay : float
        Seconds without a new frame before the rotatable view is exported
        again while the scene changes.
    max_triangles : int or None
        Triangles the rotatable view shows at most: bigger scenes are shown
        as decimated copies (:class:`ctkit.vtkjs.DisplayCopies`); None: whole.

    Attributes
    ----------
    image : ipywidgets.Image
        The picture.
    widget : ipywidgets.VBox
        The picture (or the rotatable view), buttons turning the camera about
        the up axis, the view toggle and a line for notes.
    mode_toggle : ipywidgets.ToggleButtons
        ``picture`` / ``rotate`` / ``live`` (CSS class ``ctkit-scene-mode``); in
        :attr:`widget` when ``rotate`` is true.
    rotate_view : ipywidgets.HTML
        The rotatable view, an ``<iframe srcdoc>`` holding the vtk.js document
        (CSS class ``ctkit-scene-rotate``); empty in picture mode.
    live_view : ipywidgets.Box
        Holds the live trame view (CSS class ``ctkit-scene-live``), made on the
        first switch to ``live`` and kept (hidden) until :meth:`close`.
    rotate_info : ipywidgets.HTML
        Under the rotatable view, when it shows decimated copies: how many
        triangles of how many (CSS class ``ctkit-scene-rotate-info``).
    display_copies : ctkit.vtkjs.DisplayCopies
        The display copies of the last export and their triangle counts.
    note : ipywidgets.HTML
        Why the rotatable or live view is not available, or what went wrong (CSS class ``ctkit-scene-note``).
    runner : MainThreadRunner
        Where :meth:`submit` sends its jobs.
    last_render_s : float or None
        Seconds the last render and PNG encoding took.
    last_export_s : float or None
        Seconds the last export of the rotatable view took (in the kernel).
    last_live_s : float or None
        Seconds from the last switch to ``live`` to the live view being shown
        (the first one includes starting the trame server).
    exports : int
        How many times the rotatable view was exported.

    Notes
    -----
    :meth:`update` renders and must run on the main thread: call it in a
    cell, or from a widget callback through :meth:`submit`, which hands the
    job to the main thread and keeps only the latest one queued (see the
    module notes). The plotter is made on first use, on that thread, and kept
    until :meth:`close`. :meth:`set_mode` (or the toggle) switches to the
    rotatable view; exports run on the main thread too, and while the scene
    changes they wait until it has rested for ``rotate_delay`` seconds (with
    no asyncio loop on the main thread, a script, they follow each render).

    Examples
    --------
    >>> import pyvista as pv
    >>> scene = Scene(window_size=(120, 100))
    >>> png = scene.update({"ball": pv.Sphere(radius=5.0)})
    >>> png[:4] == b"\\x89PNG", scene.image.value == png
    (True, True)
    >>> scene.set_mode("rotate")
    >>> scene.mode, "<iframe" in scene.rotate_view.value
    ('rotate', True)
    >>> scene.set_mode("picture")
    >>> scene.close()
    """

    def __init__(self, *, window_size=(400, 400), background="white", styles: Mapping[str, dict] | None = None,
                 view_vector=DEFAULT_VIEW, viewup=(0.0, 0.0, 1.0), css_class: str = "ctkit-3d-view",
                 rotate: bool = True, rotate_delay: float = 0.5, max_triangles: int | None = DISPLAY_TRIANGLES):
        ipw = require_ipywidgets()
        self.window_size = (int(window_size[0]), int(window_size[1]))
        self.background = background
        self.styles = {k: dict(v) for k, v in (styles or {}).items()}
        self._view = (np.asarray(view_vector, float), tuple(float(v) for v in viewup))
        self._plotter = None
        self._actors: dict = {}
        self._bounds = None
        self._png = b""
        self._turn_lock = threading.Lock()
        self._turn: float | None = 0.0  # degrees still to turn; None: reset the view
        self.last_render_s: float | None = None
        self.frames = 0
        self.runner = MainThreadRunner(on_error=self._on_error)
        self.on_error: Callable[[BaseException], None] | None = None
        self.image = ipw.Image(format="png", width=self.window_size[0], height=self.window_size[1])
        self.image.add_class(css_class)
        left = ipw.Button(icon="rotate-left", tooltip="turn the view left", layout=ipw.Layout(width="36px"))
        right = ipw.Button(icon="rotate-right", tooltip="turn the view right", layout=ipw.Layout(width="36px"))
        home = ipw.Button(icon="home", tooltip="reset the view", layout=ipw.Layout(width="36px"))
        left.on_click(lambda _: self.turn(-30.0))
        right.on_click(lambda _: self.turn(30.0))
        home.on_click(lambda _: self.turn(None))
        # the rotatable view
        self.rotate_delay = float(rotate_delay)
        self.last_export_s: float | None = None
        self.exports = 0
        self._mode = "picture"
        self._key = uuid.uuid4().hex[:16]  # names this scene's camera in the page
        self._export_timer: asyncio.TimerHandle | None = None
        self._export_runner = MainThreadRunner(on_error=self._on_export_error)
        rotate_tip = "turn the view with the mouse (vtk.js in the browser)"
        if importlib.util.find_spec("trame_vtk") is None:
            rotate_tip = _NEEDS_TRAME_VTK
        live_tip = "rendered in the kernel, turned with the mouse (trame; the browser reaches the kernel " \
                   "through jupyter-server-proxy)"
        try:
            _live_available()
        except MissingDependencyError as exc:
            live_tip = str(exc)
        self.mode_toggle = ipw.ToggleButtons(options=list(MODES), value="picture", tooltips=[
            "a picture rendered in the kernel", rotate_tip, live_tip], style={"button_width": "76px"})  # "picture" whole
        self.mode_toggle.add_class("ctkit-scene-mode")
        self.mode_toggle.observe(self._on_mode, names="value")
        self.rotate_view = ipw.HTML(layout=ipw.Layout(display="none"))
        self.rotate_view.add_class("ctkit-scene-rotate")
        self.display_copies = DisplayCopies(max_triangles)
        self.rotate_info = ipw.HTML(layout=ipw.Layout(display="none"))
        self.rotate_info.add_class("ctkit-scene-rotate-info")
        self.live_view = ipw.Box(layout=ipw.Layout(display="none"))
        self.live_view.add_class("ctkit-scene-live")
        self._live = None  # the trame widget, made on the first switch to "live"
        self._live_t0 = 0.0
        self.last_live_s: float | None = None
        self.note = ipw.HTML(layout=ipw.Layout(display="none"))
        self.note.add_class("ctkit-scene-note")
        buttons = [left, right, home] + ([self.mode_toggle] if rotate else [])
        # never shrunk by the row it sits in (a cut toggle, a scrollbar under the view): see controls.flow
        self.widget = ipw.VBox([self.image, self.rotate_view, self.live_view, ipw.HBox(buttons), self.note,
                                self.rotate_info],
                               layout=ipw.Layout(flex="0 0 auto"))

    # -- plotter ---------------------------------------------------------------------------
    @property
    def plotter(self):
        """The off-screen :class:`pyvista.Plotter` (made on first use)."""
        if self._plotter is None:
            prefer_egl()
            import pyvista as pv

            pl = pv.Plotter(off_screen=True, notebook=False, window_size=self.window_size)
            pl.set_background(self.background)
            self._plotter = pl
            if self._bounds is not None:
                self.reset_view(render=False)
        return self._plotter

    def set_bounds(self, bounds) -> None:
        """Frame the camera on world ``bounds`` (xmin, xmax, ymin, ymax, zmin, zmax) in mm from now on."""
        b = np.asarray(bounds, float)
        if b.shape != (6,) or not np.all(np.isfinite(b)):
            return
        self._bounds = b
        if self._plotter is not None:
            self.reset_view(render=False)

    def reset_view(self, *, render: bool = True) -> None:
        """Put the camera back on the default direction, framing the bounds."""
        pl = self.plotter
        if self._bounds is None:
            return
        b = self._bounds
        centre = 0.5 * (b[0::2] + b[1::2])
        direction = self._view[0] / np.linalg.norm(self._view[0])
        radius = max(float(np.linalg.norm(b[1::2] - b[0::2])) / 2.0, 1e-6)
        pl.camera_position = [tuple(centre + 4.0 * radius * direction), tuple(centre), self._view[1]]
        pl.renderer.ResetCamera(*b)
        pl.renderer.ResetCameraClippingRange()
        if render:
            self.render()

    def turn(self, degrees: float | None) -> None:
        """Turn the camera about the up axis by ``degrees`` (None: reset it) and render.

        Safe from any thread: the turn is remembered and applied by the next
        render on the main thread, even when a newer job replaces this one.
        """
        with self._turn_lock:
            if degrees is None:
                self._turn = None
            elif self._turn is not None:
                self._turn += float(degrees)
        self.submit(self.render)

    def _apply_turn(self) -> None:
        with self._turn_lock:
            turn, self._turn = self._turn, 0.0
        if turn is None:
            self.reset_view(render=False)
        elif turn:
            self.plotter.camera.Azimuth(turn)

    # -- content ---------------------------------------------------------------------------
    def update(self, meshes: Mapping[str, object]) -> bytes:
        """Show ``meshes`` (name -> pyvista mesh, or None to hide), render, return the PNG.

        A name seen before keeps its actor and gets the new mesh as input; an
        empty mesh hides its actor. Runs on the calling thread: the main one.
        """
        pl = self.plotter
        for name, mesh in meshes.items():
            actor = self._actors.get(name)
            empty = mesh is None or mesh.n_points == 0
            if actor is None:
                if empty:
                    continue
                style = {"color": "ivory", **self.styles.get(name, {})}
                actor = pl.add_mesh(mesh, name=name, reset_camera=False, render=False, **style)
                self._actors[name] = actor
                if self._bounds is None:
                    self.set_bounds(mesh.bounds)
            elif not empty:
                actor.mapper.SetInputData(mesh)
            actor.SetVisibility(not empty)
        return self.render()

    def actor(self, name: str):
        """The actor showing the mesh named ``name`` in :meth:`update` (None if never shown)."""
        return self._actors.get(name)

    def has_actor(self, name: str) -> bool:
        """Whether a mesh named ``name`` has been shown (has an actor)."""
        return name in self._actors

    def render(self) -> bytes:
        """Render the scene, put the PNG into :attr:`image` and return it."""
        t0 = time.perf_counter()
        pl = self.plotter
        self._apply_turn()
        pl.renderer.ResetCameraClippingRange()
        pl.render()  # screenshot() renders by itself only the first time
        rgb = pl.screenshot(return_img=True)
        png = png_bytes(rgb)
        self._png = png
        self.image.value = png
        self.frames += 1
        self.last_render_s = time.perf_counter() - t0
        if self._mode == "rotate":
            self._show(rotatable=False)  # the new picture until the rotatable view follows
            self._schedule_export()
        elif self._mode == "live" and self._live is not None:
            self._live.viewer.update()  # the trame view shows the new frame
        return png

    def submit(self, job: Callable[[], object]) -> None:
        """Run ``job`` (which may call :meth:`update`) on the main thread; see :class:`MainThreadRunner`."""
        self.runner.submit(job)

    def png(self) -> bytes:
        """The last rendered PNG (rendering one first if there is none)."""
        if not self._png:
            self.render()
        return self._png

    def _on_error(self, exc: BaseException) -> None:
        if self.on_error is not None:
            self.on_error(exc)
        else:
            log.error("a 3-D preview update failed: %s", exc, exc_info=exc)

    # -- the rotatable view ----------------------------------------------------------------
    @property
    def mode(self) -> str:
        """``"picture"`` (the PNG), ``"rotate"`` (the vtk.js view) or ``"live"`` (trame); see :meth:`set_mode`."""
        return self._mode

    def set_mode(self, mode: str) -> None:
        """Show the picture (``"picture"``), the rotatable view (``"rotate"``) or the live view (``"live"``).

        As the toggle does. Switching to ``"rotate"`` exports the scene on the
        main thread (at once when called there); switching to ``"live"`` starts
        the trame view there. When the view cannot be made (a package missing,
        an error), :attr:`note` says why and the scene stays on the picture.
        """
        if mode not in MODES:
            raise ParameterError(f"mode must be one of {', '.join(map(repr, MODES))}, got {mode!r}")
        if self.mode_toggle.value != mode:
            self.mode_toggle.value = mode  # calls _on_mode
        elif mode != self._mode:
            self._on_mode({"new": mode})

    def rotate_html(self) -> str:
        """The current scene as one offline vtk.js HTML document (see :func:`vtkjs_document`).

        Reads VTK objects: call it on the main thread (:meth:`submit` a job).
        """
        self.plotter.renderer.ResetCameraClippingRange()
        return vtkjs_document(self.plotter.render_window, key=self._key, title="rotatable 3-D view",
                              copies=self.display_copies)

    def _on_mode(self, change) -> None:
        mode = change["new"]
        if mode == "live":
            try:
                _live_available()
            except MissingDependencyError as exc:
                self._fall_back(str(exc))
                return
            self._mode = "live"
            self._live_t0 = time.perf_counter()
            self._cancel_export()
            self._set_note("")
            self.rotate_view.value = ""
            self._export_runner.submit(self._live_job)
            return
        if mode == "rotate":
            try:
                require_vtkjs()
            except MissingDependencyError as exc:
                self._fall_back(str(exc))
                return
            self._mode = "rotate"
            self._set_note("")
            self._export_runner.submit(self._export_job)
        else:
            self._mode = "picture"
            self._cancel_export()
            self._show(rotatable=False)
            self.rotate_view.value = ""  # frees the browser's WebGL context

    def _fall_back(self, why: str) -> None:
        """Back to the picture, saying why."""
        self._mode = "picture"
        self._cancel_export()
        if self.mode_toggle.value != "picture":
            self.mode_toggle.value = "picture"
        self._show()
        self.rotate_view.value = ""
        self._set_note(why)

    def _set_note(self, text: str) -> None:
        self.note.value = f'<span style="color:#a33">{html.escape(text)}</span>' if text else ""
        self.note.layout.display = None if text else "none"

    def _show(self, *, rotatable: bool = False, live: bool = False) -> None:
        self.image.layout.display = "none" if rotatable or live else None
        self.rotate_view.layout.display = None if rotatable else "none"
        self.rotate_info.layout.display = None if rotatable and self.rotate_info.value else "none"
        self.live_view.layout.display = None if live else "none"

    def _live_job(self) -> None:
        """Make (once) and show the live trame view (main thread)."""
        if self._mode != "live":
            return
        try:
            if self._live is None:
                try:
                    server, ready = live_server()
                except RuntimeError:
                    self._fall_back("the live view needs a running Jupyter kernel (an asyncio loop on the main "
                                    "thread); showing the picture")
                    return
                if ready is not None:  # starting: come back when it serves
                    ready.add_done_callback(lambda _: self._export_runner.submit(self._live_job))
                    return
                self._live = live_widget(self.plotter)
                self.live_view.children = (self._live,)
            else:
                self._live.viewer.update()
        except Exception as exc:  # noqa: BLE001 - shown under the view, not raised
            log.warning("the live 3-D view failed", exc_info=exc)
            self._fall_back(f"the live view failed ({type(exc).__name__}: {exc}); showing the picture")
            return
        if self._mode == "live":
            self._show(live=True)
        self.last_live_s = time.perf_counter() - self._live_t0

    def _schedule_export(self) -> None:
        """Export once the scene rests for ``rotate_delay`` s (at once without a main-thread loop)."""
        loop = self.runner.loop
        if loop is None or loop.is_closed() or not loop.is_running():  # a plain script: no loop to wait on
            self._export_runner.submit(self._export_job)
        elif threading.current_thread() is not threading.main_thread():
            loop.call_soon_threadsafe(self._schedule_export)
        else:
            self._cancel_export()
            self._export_timer = loop.call_later(self.rotate_delay, self._export_due)

    def _export_due(self) -> None:
        self._export_timer = None
        self._export_runner.submit(self._export_job)

    def _cancel_export(self) -> None:
        timer, self._export_timer = self._export_timer, None
        if timer is not None:
            loop = self.runner.loop
            if threading.current_thread() is threading.main_thread() or loop is None or loop.is_closed():
                timer.cancel()
            else:
                loop.call_soon_threadsafe(timer.cancel)

    def _export_job(self) -> None:
        """Export the scene into :attr:`rotate_view` and show it (main thread)."""
        if self._mode != "rotate":
            return
        t0 = time.perf_counter()
        try:
            doc = self.rotate_html()
        except Exception as exc:  # noqa: BLE001 - shown under the view, not raised
            log.warning("the rotatable 3-D view failed", exc_info=exc)
            self._fall_back(f"the rotatable view failed ({type(exc).__name__}: {exc}); showing the picture")
            return
        w, h = self.window_size
        frame = (f'<iframe class="ctkit-scene-frame" title="rotatable 3-D view" '
                 f'style="width:{w}px;height:{h}px;border:0;display:block" '
                 f'srcdoc="{html.escape(doc, quote=True)}"></iframe>')
        if self._mode != "rotate":  # switched back meanwhile
            return
        if self.rotate_view.value != frame:
            self.rotate_view.value = frame
        c = self.display_copies
        self.rotate_info.value = (f"<small>shown here: a decimated copy, {c.shown:,} of {c.full:,} triangles; the "
                                  f"picture and the results use the full mesh</small>") if c.decimated else ""
        self._show(rotatable=True)
        self.exports += 1
        self.last_export_s = time.perf_counter() - t0

    def _on_export_error(self, exc: BaseException) -> None:
        self._fall_back(f"the rotatable view failed ({type(exc).__name__}: {exc}); showing the picture")

    def close(self) -> None:
        """Free the plotter and its OpenGL context (and the live view)."""
        self._mode = "picture"
        self._cancel_export()
        if self._live is not None:
            with contextlib.suppress(Exception):
                self._live.close()
            self._live = None
        if self._plotter is not None:
            self._plotter.close()
            self._plotter = None
            self._actors.clear()
