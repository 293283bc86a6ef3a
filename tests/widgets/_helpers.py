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
    """A mouse message on the slice canvas carrying ``css_class``, as ipympl's front end sends it.

    ``row``, ``col``: the pixel of the picture shown (in the figure's axes number ``pane``); sent in figure
    pixels, y from the top. ``typ``: ``button_press``, ``button_release``, ``motion_notify`` or ``scroll``
    (with ``step``). ``button`` as the browser numbers them (0 left, 1 middle, 2 right).
    """
    canvas = control(widget, css_class)
    ax = canvas.figure.axes[pane]
    image = ax.images[0]
    left, right, bottom, top = image.get_extent()
    rows, cols = image.get_array().shape[:2]
    x, y = ax.transData.transform((col * (right - left) / cols, row * abs(bottom - top) / rows))
    h = canvas.get_renderer().height
    msg = {"type": typ, "x": float(x), "y": float(h - y), "button": button, "buttons": buttons,
           "modifiers": list(modifiers)}
    if step is not None:
        msg["step"] = step
    front_end(canvas, msg)


def key(widget, css_class: str, name: str) -> None:
    """A key press on the canvas carrying ``css_class`` as ipympl's front end sends it (``"ArrowUp"``, ``"ctrl+z"``)."""
    mods, _, k = name.rpartition("+")
    canvas = control(widget, css_class)
    front_end(canvas, {"type": "key_press", "key": (mods + "+" if mods else "") + "k" + k})


def front_end(canvas, msg: dict) -> None:
    """Hand the ipympl ``canvas`` the message ``msg`` as its browser front end does."""
    handle = getattr(canvas, "_handle_message")  # ipympl's entry for the front end's messages
    handle(canvas, msg, [])
