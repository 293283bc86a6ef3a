"""The HU range control every widget uses: a slider over the whole range, typed bounds, a fine mode.

A CT spans about 4,100 HU (-1024..3071), so a slider a few hundred pixels
wide moves several HU per pixel of drag: fine for finding the range, too
coarse for tuning it. :class:`HURange` puts beside the slider

- a typed entry per bound (linked both ways to the slider; a value outside
  the slider's range, or a lower bound above the upper one, is refused with
  a message saying what is allowed, and the entry goes back to the value in
  force);
- a ``fine`` toggle that swaps the slider for two sliders as wide, one per
  bound, each spanning :data:`FINE_SPAN` HU either side of its bound in 1-HU
  steps: about 0.4 HU per pixel of drag instead of about 9 over the whole
  range (measured in Chromium by ``tests/widgets/test_browser.py``).

The whole-range slider holds the value: every other part sets it, and a
widget observes it (``control.slider.observe(handler, names="value")``) as it
would a plain range slider, and sets it from code the same way.
"""

from __future__ import annotations

import html
import math
import threading

from .deps import require_ipywidgets

__all__ = ["FINE_SPAN", "HURange"]

#: HU either side of a bound that its fine slider spans.
FINE_SPAN = 100


class HURange:
    """A lower..upper HU range: whole-range slider, typed bounds and a fine mode.

    Parameters
    ----------
    value : (float, float)
        Lower and upper bound, HU (inclusive).
    limits : (float, float)
        Range of the whole-range slider, HU; :meth:`set` widens it to hold a
        value outside it.
    description : str
        Label of the slider.
    css_class : str
        CSS class of the whole-range slider; the other parts get it with a
        suffix: ``-lower`` and ``-upper`` (entries), ``-fine`` (toggle),
        ``-fine-lower`` and ``-fine-upper`` (fine sliders), ``-message``.
    integer : bool
        Whole HU (int sliders and entries) or real values (1-HU slider steps).
    slider_px : int
        Width of the whole-range slider in pixels.
    bound_names : (str, str)
        What the two bounds are called in their entries, fine sliders and
        messages (default ``("lower", "upper")``; e.g. ``("interior", "bone")``
        where the bounds are two thresholds of another meaning).

    Attributes
    ----------
    slider : ipywidgets.IntRangeSlider or FloatRangeSlider
        The whole-range slider; its ``value`` is the control's value.
    lower_text, upper_text : ipywidgets.IntText or FloatText
        The typed bounds (applied on Enter or when the entry loses focus).
    fine : ipywidgets.ToggleButton
        Fine mode on or off.
    fine_lower, fine_upper : ipywidgets.IntSlider or FloatSlider
        The fine sliders (shown in fine mode).
    message : ipywidgets.HTML
        Why a typed value was refused (empty otherwise).
    widget : ipywidgets.Box
        All of it, wrapping onto a second line when the row is too narrow.

    Examples
    --------
    >>> from widgets._base.hu import HURange
    >>> r = HURange((226, 3071), limits=(-1024, 3071), css_class="ctkit-example-range")
    >>> r.lower_text.value = 300  # typed
    >>> r.slider.value
    (300, 3071)
    >>> r.fine.value = True
    >>> r.fine_lower.min, r.fine_lower.max, r.fine_lower.step
    (200, 400, 1)
    >>> r.upper_text.value = 5000  # outside the slider's range: refused
    >>> r.slider.value, r.upper_text.value, "3071" in r.message.value
    ((300, 3071), 3071, True)
    >>> r.close()
    """

    def __init__(self, value, *, limits, description: str = "HU range", css_class: str = "ctkit-hu-range",
                 integer: bool = True, slider_px: int = 640, bound_names=("lower", "upper")):
        ipw = require_ipywidgets()
        self.integer = bool(integer)
        self.bound_names = tuple(str(n) for n in bound_names)
        if len(self.bound_names) != 2:
            from ctkit.errors import ParameterError

            raise ParameterError(f"bound_names must be two names, got {bound_names!r}")
        first, second = self.bound_names
        self._tls = threading.local()
        self._lock = threading.RLock()
        lo, hi = (self._num(v) for v in limits)
        lower, upper = (self._num(v) for v in value)
        lo, hi = min(lo, lower), max(hi, upper)
        Range = ipw.IntRangeSlider if self.integer else ipw.FloatRangeSlider
        Slider = ipw.IntSlider if self.integer else ipw.FloatSlider
        Text = ipw.IntText if self.integer else ipw.FloatText
        fmt = {} if self.integer else {"readout_format": ".0f"}
        self.slider = Range(min=lo, max=hi, value=(lower, upper), step=1, description=description,
                            continuous_update=True, layout=ipw.Layout(width=f"{int(slider_px)}px"), **fmt)
        label_px = max(44, 8 * max(len(first), len(second)))  # the names' labels are never cut
        narrow = {"description_width": f"{label_px}px"}
        entry = ipw.Layout(width=f"{96 + label_px}px")
        self.lower_text = Text(value=lower, description=first, style=narrow, layout=entry,
                               tooltip=f"type the {first} bound (HU), then Enter")
        self.upper_text = Text(value=upper, description=second, style=narrow, layout=ipw.Layout(width=entry.width),
                               tooltip=f"type the {second} bound (HU), then Enter")
        self.fine = ipw.ToggleButton(value=False, description="fine", icon="search-plus",
                                     tooltip=f"fine mode: one slider per bound, ±{FINE_SPAN} HU around it in 1-HU steps",
                                     layout=ipw.Layout(width="76px"))
        wide = {"description_width": f"{max(80, 8 * max(len(first), len(second)) + 40)}px"}
        self.fine_lower = Slider(min=lo, max=hi, value=lower, step=1, description=f"{first} (fine)", style=wide,
                                 continuous_update=True, layout=ipw.Layout(width=f"{int(slider_px)}px"), **fmt)
        self.fine_upper = Slider(min=lo, max=hi, value=upper, step=1, description=f"{second} (fine)", style=wide,
                                 continuous_update=True, layout=ipw.Layout(width=f"{int(slider_px)}px"), **fmt)
        self.message = ipw.HTML()
        self.slider.add_class(css_class)
        for part, suffix in ((self.lower_text, "lower"), (self.upper_text, "upper"), (self.fine, "fine"),
                             (self.fine_lower, "fine-lower"), (self.fine_upper, "fine-upper"),
                             (self.message, "message")):
            part.add_class(f"{css_class}-{suffix}")
        self._fine_box = ipw.VBox([self.fine_lower, self.fine_upper], layout=ipw.Layout(display="none"))
        self._centre_fine()

        self.slider.observe(self._on_slider, names=("value", "min", "max"))
        self.lower_text.observe(lambda c: self._on_text(0, c["new"]), names="value")
        self.upper_text.observe(lambda c: self._on_text(1, c["new"]), names="value")
        self.fine_lower.observe(lambda c: self._on_fine(0, c["new"]), names="value")
        self.fine_upper.observe(lambda c: self._on_fine(1, c["new"]), names="value")
        self.fine.observe(self._on_fine_toggle, names="value")

        from .controls import flow

        self.widget = ipw.VBox([flow([self.slider, self._fine_box, self.lower_text, self.upper_text, self.fine]),
                                self.message], layout=ipw.Layout(max_width="100%"))  # wraps in a narrow row

    # -- value --------------------------------------------------------------------------------
    @property
    def value(self) -> tuple:
        """(lower, upper) in HU: the whole-range slider's value."""
        return tuple(self.slider.value)

    def set(self, value) -> None:
        """Set (lower, upper) HU from code, widening the slider to hold it (the slider's observers see it)."""
        lower, upper = (self._num(v) for v in value)
        with self._lock:
            self.slider.max = max(self.slider.max, upper)
            self.slider.min = min(self.slider.min, lower)
            self.slider.value = (lower, upper)

    @property
    def disabled(self) -> bool:
        """Whether the user can change the range."""
        return self.slider.disabled

    @disabled.setter
    def disabled(self, on: bool) -> None:
        for part in (self.slider, self.lower_text, self.upper_text, self.fine, self.fine_lower, self.fine_upper):
            part.disabled = bool(on)

    def close(self) -> None:
        """Close every part."""
        from .controls import close_all

        close_all(self.widget)

    # -- internals ----------------------------------------------------------------------------
    def _num(self, v):
        v = float(v)
        return int(round(v)) if self.integer else v

    @property
    def _quiet_now(self) -> bool:
        return getattr(self._tls, "quiet", False)

    def _set_quietly(self, widget, **values) -> None:
        before = self._quiet_now
        self._tls.quiet = True
        try:
            for k, v in values.items():
                setattr(widget, k, v)
        finally:
            self._tls.quiet = before

    def _say(self, text: str) -> None:
        self.message.value = f"<span style='color:#b00'>{html.escape(text)}</span>" if text else ""

    def _centre_fine(self) -> None:
        """Each fine slider spans FINE_SPAN HU either side of its bound, without crossing the other bound."""
        lower, upper = self.slider.value
        lo, hi = self.slider.min, self.slider.max
        for part, v, a, b in ((self.fine_lower, lower, max(lo, lower - FINE_SPAN), min(upper, lower + FINE_SPAN)),
                              (self.fine_upper, upper, max(lower, upper - FINE_SPAN), min(hi, upper + FINE_SPAN))):
            if a == b:  # an empty span: ipywidgets needs min < max
                a, b = (a - 1, b) if a > lo else (a, b + 1)
            # widen first so that the value always fits, then narrow
            self._set_quietly(part, min=min(part.min, a), max=max(part.max, b))
            self._set_quietly(part, value=v)
            self._set_quietly(part, min=a, max=b)

    def _on_slider(self, change) -> None:
        """The slider moved (user or code): entries and fine sliders follow."""
        with self._lock:
            lower, upper = self.slider.value
            self._set_quietly(self.lower_text, value=lower)
            self._set_quietly(self.upper_text, value=upper)
            if not self._quiet_now or change["name"] != "value":
                self._centre_fine()
            if change["name"] == "value":
                self._say("")

    def _on_text(self, i: int, typed) -> None:
        if self._quiet_now:
            return
        with self._lock:
            value = list(self.slider.value)
            lo, hi = self.slider.min, self.slider.max
            name = self.bound_names[i]
            try:
                v = self._num(typed)
                ok = math.isfinite(float(typed))
            except (TypeError, ValueError, OverflowError):
                v, ok = None, False
            unit = "HU"
            if not ok:
                why = f"{name} must be a number of HU, got {typed!r}"
            elif not lo <= v <= hi:
                why = f"{name} {typed:g} {unit} is outside {lo:g}..{hi:g} {unit}; type a value in that range"
            elif (i == 0 and v > value[1]) or (i == 1 and v < value[0]):
                other = self.bound_names[1 - i]
                why = f"{name} {typed:g} {unit} is {'above' if i == 0 else 'below'} {other} ({value[1 - i]:g} {unit})"
            else:
                why = ""
            if why:
                self._say(why)
                self._set_quietly((self.lower_text, self.upper_text)[i], value=value[i])
                return
            value[i] = v
            self.slider.value = tuple(value)  # the owner's observers run; entries and fine sliders follow
            self._say("")

    def _on_fine(self, i: int, v) -> None:
        if self._quiet_now:
            return
        with self._lock:
            value = list(self.slider.value)
            value[i] = self._num(v)
            if value[0] > value[1]:
                return  # cannot happen by drag: each fine slider stops at the other bound
            before = self._quiet_now
            self._tls.quiet = True  # the fine sliders keep their span while dragged
            try:
                self.slider.value = tuple(value)
            finally:
                self._tls.quiet = before

    def _on_fine_toggle(self, change) -> None:
        fine = bool(change["new"])
        with self._lock:
            if fine:
                self._centre_fine()
            self.slider.layout.display = "none" if fine else None
            self._fine_box.layout.display = None if fine else "none"
