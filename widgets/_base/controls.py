"""Controls of every widget: set them from code without their callbacks reacting, widen a slider, close all,
hide a picture until it has one."""

from __future__ import annotations

import contextlib


class QuietControls:
    """Mixin: ``with self._quiet(): ...`` sets controls while ``self._updating`` is true.

    The flag lives in ``self._tls`` (a ``threading.local`` the widget creates),
    so only the thread setting the controls is quieted; nested uses keep the
    outer state.
    """

    @contextlib.contextmanager
    def _quiet(self):
        before = getattr(self._tls, "updating", False)
        self._tls.updating = True
        try:
            yield
        finally:
            self._tls.updating = before

    @property
    def _updating(self) -> bool:
        return getattr(self._tls, "updating", False)


def close_all(widget) -> None:
    """Close an ipywidget and every widget inside it."""
    stack = [widget]
    while stack:
        w = stack.pop()
        stack.extend(getattr(w, "children", ()))
        w.close()


def widen_to(slider, value) -> None:
    """Set ``slider`` to ``value``, widening its range to hold it."""
    slider.max = max(slider.max, value)
    slider.min = min(slider.min, value)
    slider.value = value


def hidden_while_empty(image):
    """Show an ``ipywidgets.Image`` only while it holds a picture; returns ``image``.

    An Image without a value is drawn by the browser as a broken-picture icon
    (a mesh's histograms before the first run, the app's previews before a
    stage has run); hidden, it takes no room either.
    """
    def show(_=None):
        image.layout.display = None if image.value else "none"

    image.observe(show, names="value")
    show()
    return image


def flow(children, *, grow_min: str | None = None):
    """An HBox whose children keep their widths and wrap onto the next line when the row is too narrow.

    A plain HBox shrinks its children to the notebook's width instead: labels
    are cut ("pict…"), sliders shrink to a dot, views get scrollbars. Here each
    child keeps its own size (``flex: 0 0 auto``) and what does not fit goes
    below, so a widget fits a 1280 px window with JupyterLab's file browser
    open. With ``grow_min`` (a CSS width, e.g. ``"320px"``) the last child
    (the controls, a read-out) takes the rest of the row instead, never less
    than that: it goes below the others only when even that does not fit, and
    its long texts wrap.
    """
    import ipywidgets as ipw

    children = list(children)
    for child in children:
        child.layout.flex = "0 0 auto"
    if grow_min is not None and children:
        children[-1].layout.flex = "1 1 0%"
        children[-1].layout.min_width = grow_min
    return ipw.HBox(children, layout=ipw.Layout(flex_flow="row wrap", align_items="flex-start"))
