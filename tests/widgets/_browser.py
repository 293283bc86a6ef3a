"""What the real-browser tests share: a private Jupyter server, Debian's Chromium, pixel checks.

Servers listen on 127.0.0.1 with a random port and a token, write only into
temporary folders, and are killed (with their process group) at the end.
Playwright drives Debian's Chromium (``shutil.which("chromium")``); its own
browsers are never installed.
"""

import contextlib
import io
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]

# JupyterLab: run code in the open notebook's kernel from the page, return what it printed.
KERNEL_EXEC = """async (code) => {
  const panel = window.jupyterapp.shell.currentWidget;
  const kernel = panel.sessionContext.session.kernel;
  let out = "";
  const future = kernel.requestExecute({code, store_history: false});
  future.onIOPub = (msg) => { if (msg.header.msg_type === "stream") out += msg.content.text; };
  await future.done;
  return out;
}"""

# JupyterLab: the open notebook's kernel is connected and idle.
KERNEL_IDLE = ("() => { const w = window.jupyterapp && window.jupyterapp.shell.currentWidget;"
               " return w && w.sessionContext && w.sessionContext.session"
               " && w.sessionContext.session.kernel && w.sessionContext.session.kernel.connectionStatus"
               " === 'connected' && w.sessionContext.session.kernel.status === 'idle'; }")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_notebook(path: Path, cells) -> None:
    """A notebook of code cells, no outputs."""
    nb = {
        "nbformat": 4, "nbformat_minor": 5,
        "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
        "cells": [{"cell_type": "code", "id": f"c{i}", "metadata": {}, "execution_count": None, "outputs": [],
                   "source": src} for i, src in enumerate(cells)],
    }
    path.write_text(json.dumps(nb))


def server_env(dirs: dict) -> dict:
    """The environment of a test server: its own Jupyter folders, off-screen VTK, this checkout importable."""
    env = dict(os.environ, **{k: str(v) for k, v in dirs.items()})
    env.update(PYVISTA_OFF_SCREEN="true", MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]))
    return env


@contextlib.contextmanager
def server(cmd, *, cwd: Path, env: dict, log_path: Path, ready_url: str, what: str, on_stop=None):
    """Run ``cmd`` in its own session until the block ends; wait until ``ready_url`` answers 200."""
    log = open(log_path, "wb")
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        end = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                tail = log_path.read_text(errors="replace")[-3000:]
                raise RuntimeError(f"{what} exited with code {proc.returncode}:\n{tail}")
            try:
                with urllib.request.urlopen(ready_url, timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                if time.monotonic() > end:
                    raise TimeoutError(f"{what} did not answer {ready_url} within 60 s") from None
                time.sleep(0.25)
        yield proc
    finally:
        if proc.poll() is None:
            if on_stop is not None:
                on_stop()
            proc.send_signal(signal.SIGTERM)  # also shuts down the kernels left
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)  # the server's own session (start_new_session)
                proc.wait(timeout=5)
        log.close()


def jupyterlab_command(port: int, token: str, root: Path, app_settings: Path) -> list:
    return [sys.executable, "-m", "jupyterlab", "--ServerApp.ip=127.0.0.1", f"--ServerApp.port={port}",
            "--ServerApp.port_retries=0", f"--IdentityProvider.token={token}", "--ServerApp.open_browser=False",
            f"--ServerApp.root_dir={root}", f"--LabApp.app_settings_dir={app_settings}",
            "--LabApp.expose_app_in_browser=True", "--LabApp.news_url=", "--LabApp.extension_manager=readonly",
            "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
            *(["--ServerApp.allow_root=True"] if hasattr(os, "geteuid") and os.geteuid() == 0 else [])]


def shutdown_kernels(url: str, token: str) -> None:
    """Shut a Jupyter server's kernels down through its REST API (each kernel runs in its own session)."""
    try:
        with urllib.request.urlopen(f"{url}/api/kernels?token={token}", timeout=5) as r:
            kernels = json.load(r)
        for k in kernels:
            req = urllib.request.Request(f"{url}/api/kernels/{k['id']}?token={token}", method="DELETE")
            urllib.request.urlopen(req, timeout=15).close()
    except OSError:
        pass  # the server's SIGTERM shuts them down too; a kernel also exits with its parent


@contextlib.contextmanager
def lab_server(tmp_path: Path, *, drop_env=(), settings=None):
    """A private JupyterLab on 127.0.0.1 (random port, token) until the block ends: ``{url, token, root, tmp}``.

    Comms over subshells are on, whatever this Lab's default (4.6: on, 4.7:
    off). ``drop_env`` names variables the server and its kernels must not
    inherit (``MPLBACKEND``, ``VTK_DEFAULT_OPENGL_WINDOW``...: a lecturer's
    JupyterLab has none of the test process's choices). ``settings`` are
    further JupyterLab setting overrides (plugin id -> values).
    """
    root = tmp_path / "root"
    root.mkdir()
    dirs = {k: tmp_path / k.lower() for k in ("JUPYTER_CONFIG_DIR", "JUPYTER_RUNTIME_DIR", "JUPYTER_DATA_DIR",
                                              "JUPYTERLAB_SETTINGS_DIR", "JUPYTERLAB_WORKSPACES_DIR", "IPYTHONDIR")}
    app_settings = tmp_path / "app_settings"
    for d in (*dirs.values(), app_settings):
        d.mkdir()
    overrides = {"@jupyterlab/apputils-extension:kernels-settings": {"commsOverSubshells": "perCommTarget"},
                 **(settings or {})}
    (app_settings / "overrides.json").write_text(json.dumps(overrides))
    env = server_env(dirs)
    for name in drop_env:
        env.pop(name, None)
    port, token = free_port(), secrets.token_hex(16)
    url = f"http://127.0.0.1:{port}"
    with server(jupyterlab_command(port, token, root, app_settings), cwd=root, env=env,
                log_path=tmp_path / "lab.log", ready_url=f"{url}/api/status?token={token}", what="JupyterLab",
                on_stop=lambda: shutdown_kernels(url, token)):
        yield {"url": url, "token": token, "root": root, "tmp": tmp_path}


@contextlib.contextmanager
def chromium(profile: Path, viewport=(1400, 1000)):
    """A headless Debian Chromium context (Playwright)."""
    import shutil

    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=shutil.which("chromium"), headless=True, args=CHROMIUM_ARGS,
            viewport={"width": viewport[0], "height": viewport[1]})
        try:
            yield ctx
        finally:
            ctx.close()


def open_in_lab(ctx, lab: dict, name: str):
    """Open notebook ``name`` of the ``lab`` fixture, wait for its kernel, run all cells; the page."""
    page = ctx.new_page()
    page.goto(f"{lab['url']}/lab/tree/{name}?token={lab['token']}")
    page.wait_for_function(KERNEL_IDLE, timeout=60_000)
    page.evaluate("() => window.jupyterapp.commands.execute('notebook:run-all-cells')")
    return page


def pixels(locator) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(locator.screenshot())).convert("RGB")).astype(np.int16)


def wait_slice_drawn(locator, what: str = "the slice viewer", timeout: float = 30.0) -> None:
    """Wait for a slice view's first frame (the slice, not the black canvas); fail naming ``what``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and pixels(locator).std() < 10:
        time.sleep(0.1)
    assert pixels(locator).std() >= 10, f"the slice never showed in {what}"


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels that differ by more than 24 grey levels in some channel."""
    if a.shape != b.shape:
        return 1.0
    return float((np.abs(a - b).max(axis=2) > 24).mean())


def drawn(rgb: np.ndarray) -> bool:
    """A rendered scene: more than 2% of the pixels differ from the white background, and not one colour."""
    return float((rgb.min(axis=2) < 235).mean()) > 0.02 and float(rgb.std()) > 5.0


def wait_drawn(page, selector: str, what: str, timeout: float = 30.0) -> np.ndarray:
    """Pixels of the one visible element ``selector`` once it shows a drawn scene."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        el = page.locator(selector)
        if el.count() == 1 and el.is_visible():
            rgb = pixels(el)
            if drawn(rgb):
                return rgb
        time.sleep(0.05)
    raise AssertionError(f"the {what} did not draw within {timeout} s")


def drag(page, selector: str, dx: float, dy: float, steps: int = 12, pause: float = 0.02) -> None:
    """Drag the mouse from the middle of ``selector`` by (dx, dy) pixels."""
    box = page.locator(selector).bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for i in range(1, steps + 1):
        page.mouse.move(x + dx * i / steps, y + dy * i / steps)
        time.sleep(pause)
    page.mouse.up()


def local_only(outside: list):
    """A Playwright route handler that lets 127.0.0.1 (and data:, blob:, file:, about:) through and
    refuses, recording it in ``outside``, every request that would leave the machine."""
    from urllib.parse import urlsplit

    def gate(route):
        url = route.request.url
        parts = urlsplit(url)
        if parts.scheme in ("data", "blob", "file", "about") or parts.hostname == "127.0.0.1":
            route.continue_()
        else:
            outside.append(url)
            route.abort()

    return gate


# Arm a watcher: the ms from the next `event` on the page to the first frame whose canvas pixels differ
# (or, with `picture`, in which the canvas drew a new picture from the kernel).
FRAME_WATCH = """([sel, event, picture]) => {
  const cv = document.querySelector(sel);
  const ctx = cv.getContext("2d");
  const sum = () => { const d = ctx.getImageData(0, 0, cv.width, cv.height).data; let s = 0;
                      for (let i = 0; i < d.length; i += 7) s = (s * 31 + d[i]) | 0; return s; };
  const mark = () => picture ? cv.dataset.pictures : sum();
  window.ctkitLatency = null;
  const on = () => {
    const t0 = performance.now(), base = mark();
    const loop = () => {
      const t = performance.now() - t0;
      if (mark() !== base) { window.ctkitLatency = t; window.ctkitSum = sum(); return; }
      if (t > 5000) { window.ctkitLatency = -1; return; }
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  };
  document.addEventListener(event, on, {capture: true, once: true});
}"""


def frame_latency(page, selector: str, event: str, action, *, picture: bool = False, what: str = "") -> float:
    """Milliseconds from the next ``event`` on the page (which ``action`` makes) to the first new frame of the
    canvas at ``selector`` (with ``picture``, the first new picture from the kernel); an AssertionError
    naming ``what`` when none comes."""
    page.evaluate(FRAME_WATCH, [selector, event, picture])
    action()
    end = time.monotonic() + 10
    while time.monotonic() < end:
        ms = page.evaluate("() => window.ctkitLatency")
        if ms is not None:
            assert ms >= 0, f"no new frame after {what or event}"
            return ms
        time.sleep(0.02)
    raise AssertionError(f"no new frame after {what or event}")
