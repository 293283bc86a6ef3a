"""What the widget tests share: pictures (PNG bytes) as pixels, how much two of them differ, round trips."""

import contextlib
import io

import numpy as np
import SimpleITK as sitk


def pixels(png: bytes) -> np.ndarray:
    """(rows, cols, 3) int16 RGB of a PNG."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def changed(a: bytes, b: bytes) -> float:
    """Fraction of pixels differing by more than 24 grey levels (in some channel) between two PNGs of one size."""
    pa, pb = pixels(a), pixels(b)
    assert pa.shape == pb.shape
    return float((np.abs(pa - pb).max(axis=2) > 24).mean())


def arr(img: sitk.Image) -> np.ndarray:
    """The voxels of an image, [z, y, x]."""
    return sitk.GetArrayFromImage(img)


def round_trip(widget, params: dict) -> dict:
    """What ``widget`` (another one, closed after) gives back once set to ``params``."""
    with contextlib.closing(widget):
        widget.set_params(**params)
        return widget.get_params()


def controls(widget, css_class: str) -> list:
    """Every control under ``widget`` (a stage widget's ``.widget`` tree, or an ipywidget) carrying ``css_class``."""
    found, stack = [], [widget if hasattr(widget, "children") or not hasattr(widget, "widget") else widget.widget]
    while stack:
        w = stack.pop()
        if has_class(w, css_class):
            found.append(w)
        stack.extend(getattr(w, "children", ()))
    return found


def control(widget, css_class: str):
    """The one control of ``widget`` (its ``.widget`` tree) carrying ``css_class``, as a browser test finds it."""
    found = controls(widget, css_class)
    assert len(found) == 1, f"{len(found)} controls with class {css_class!r}"
    return found[0]


def has_class(w, css_class: str) -> bool:
    """Whether the ipywidget ``w`` carries ``css_class`` (what ``add_class`` gave it; the page's selector)."""
    return css_class in getattr(w, "_dom_classes", ())


def mime(obj) -> dict:
    """The MIME bundle Jupyter shows for ``obj`` (through IPython's display formatter)."""
    from IPython.core.formatters import DisplayFormatter

    return DisplayFormatter().format(obj)[0]


def mouse(widget, css_class: str, typ: str, row: float, col: float, *, button: int = 0, buttons: int = 1,
          step: float | None = None, pane: int = 0, modifiers=()) -> None:
    """A mouse message on the slice canvas carrying ``css_class``, as its browser front end (``slices.js``) sends it.

    ``row``, ``col``: the pixel of the picture shown in view number ``pane``; the message also carries the
    canvas pixel (x, y from the top left) the front end computes from the view's limits. ``typ``:
    ``button_press``, ``button_release``, ``motion_notify`` or ``scroll`` (with ``step``). ``button`` as the
    browser numbers them (0 left, 1 middle, 2 right).
    """
    from widgets._base.viewgeom import pane_rects, view_transform

    canvas = control(widget, css_class)
    p = canvas.panes[pane]
    rect = pane_rects(canvas.n_panes, canvas.width, canvas.height)[pane]
    _, (a, d, e, f) = view_transform(rect, canvas.limits[pane])
    x, y = a * col * p["cmm"] + e, d * row * p["rmm"] + f
    on = -0.5 <= row <= p["rows"] - 0.5 and -0.5 <= col <= p["cols"] - 0.5
    kind = {"button_press": "press", "button_release": "release", "motion_notify": "move", "scroll": "scroll"}[typ]
    msg = {"type": "mouse", "kind": kind, "pane": pane, "row": float(row) if on else None,
           "col": float(col) if on else None, "x": float(x), "y": float(y),
           "button": 0 if kind == "scroll" else button + 1, "buttons": buttons, "modifiers": list(modifiers)}
    if step is not None:
        msg["step"] = step
    front_end(canvas, msg)


def key(widget, css_class: str, name: str) -> None:
    """A key press on the canvas carrying ``css_class`` as its front end sends it (``"ArrowUp"``, ``"ctrl+z"``)."""
    mods, _, k = name.rpartition("+")
    k = {"ArrowUp": "up", "ArrowDown": "down", "PageUp": "pageup", "PageDown": "pagedown"}.get(k, k.lower())
    front_end(control(widget, css_class), {"type": "key", "key": (mods + "+" if mods else "") + k})


def browser_limits(widget, css_class: str, pane: int, limits) -> None:
    """The front end zoomed or panned view ``pane`` of the canvas carrying ``css_class`` to ``limits`` (mm)."""
    canvas = control(widget, css_class)
    lims = list(canvas.limits)
    lims[pane] = [list(limits[0]), list(limits[1])]
    canvas.set_state({"limits": lims})  # what ipywidgets does with the front end's state update


def front_end(canvas, msg: dict) -> None:
    """Hand the slice ``canvas`` the custom message ``msg`` as its browser front end sends it over the comm."""
    canvas._handle_msg({"content": {"data": {"method": "custom", "content": msg}}, "buffers": []})
