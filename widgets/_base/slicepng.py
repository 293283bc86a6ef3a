"""The slice viewer's static picture: its views as the browser draws them, drawn with PIL.

:meth:`~widgets._base.slices.SliceViewer.png` uses it for exported
notebooks, reports and the widgets' static pictures: the same layout
(:func:`~widgets._base.viewgeom.pane_rects`), limits and overlays as
``slices.js`` draws in the browser.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .viewgeom import pane_rects, view_transform

__all__ = ["views_picture"]

_CROSS = (64, 192, 255)
_LETTER = (255, 192, 64)
_OUTLINE = (64, 224, 255)


@functools.lru_cache(maxsize=1)
def _font():
    from PIL import ImageFont

    return ImageFont.load_default(size=14)


def _view_pixels(p, box, tf) -> tuple[np.ndarray, tuple[int, int]]:
    """The picture of view ``p`` resampled (nearest voxel) onto the canvas pixels of its box; and its corner."""
    bx, by, bw, bh = box
    a, d, e, f = tf
    x0, y0 = int(math.floor(bx + 0.5)), int(math.floor(by + 0.5))
    x1, y1 = int(math.floor(bx + bw + 0.5)), int(math.floor(by + bh + 0.5))
    rmm, cmm = p.pixel_mm
    cols = np.floor(((np.arange(x0, x1) + 0.5 - e) / a) / cmm + 0.5).astype(np.int64)
    rows = np.floor(((np.arange(y0, y1) + 0.5 - f) / d) / rmm + 0.5).astype(np.int64)
    nr, nc = p.shape
    ok_c, ok_r = (cols >= 0) & (cols < nc), (rows >= 0) & (rows < nr)
    out = p.rgb[np.clip(rows, 0, nr - 1)][:, np.clip(cols, 0, nc - 1)]
    out[~ok_r] = 0
    out[:, ~ok_c] = 0
    return out, (x0, y0)


def _dashed(draw, a, b, colour, width, dash=(4, 3)) -> None:
    (xa, ya), (xb, yb) = a, b
    length = math.hypot(xb - xa, yb - ya)
    if length == 0:
        return
    ux, uy = (xb - xa) / length, (yb - ya) / length
    t = 0.0
    while t < length:
        s = min(t + dash[0], length)
        draw.line([(xa + ux * t, ya + uy * t), (xa + ux * s, ya + uy * s)], fill=colour, width=width)
        t = s + dash[1]


def _ring(draw, centre, radius, colour, style, width) -> None:
    cx, cy = centre
    if style in ("--", "dashed", ":", "dotted"):
        on, off = (6, 4) if style in ("--", "dashed") else (2, 3)
        n = max(8, int(2 * math.pi * radius / (on + off)))
        step = 2 * math.pi / n
        frac = on / (on + off)
        for k in range(n):
            a0, a1 = math.degrees(k * step), math.degrees(k * step + frac * step)
            draw.arc([cx - radius, cy - radius, cx + radius, cy + radius], a0, a1, fill=colour, width=width)
    else:
        draw.ellipse([cx - radius, cy - radius, cx + radius, cy + radius], outline=colour, width=width)


def views_picture(views, n_panes: int, size, *, circles=(), cursor=None, outline=()):
    """A PIL image of ``size`` (width, height) pixels: each visible view of ``views`` with its overlays.

    ``views`` are the viewer's panes (picture ``rgb``, ``shape``, ``pixel_mm``,
    ``limits``, ``letters``, ``cross``, ``visible``); ``circles``
    ``(row, col, radius_mm, colour, style)``, ``cursor`` ``(row, col,
    radius_mm, colour)`` and ``outline`` ((row, col) points) are drawn over the
    large view.
    """
    from PIL import Image, ImageColor, ImageDraw

    width, height = (int(v) for v in size)
    img = Image.new("RGB", (width, height), "black")
    draw = ImageDraw.Draw(img)
    font = _font()
    for n, (p, rect) in enumerate(zip(views, pane_rects(n_panes, width, height))):
        if rect is None or p.rgb is None or not p.visible or p.limits is None:
            continue
        box, tf = view_transform(rect, p.limits)
        pixels, corner = _view_pixels(p, box, tf)
        if pixels.size:
            img.paste(Image.fromarray(np.ascontiguousarray(pixels)), corner)
        a, d, e, f = tf
        rmm, cmm = p.pixel_mm

        def screen(row, col, a=a, d=d, e=e, f=f, rmm=rmm, cmm=cmm):
            return a * col * cmm + e, d * row * rmm + f

        bx, by, bw, bh = box
        if p.cross is not None:
            x, y = screen(*p.cross)
            if bx <= x <= bx + bw:
                _dashed(draw, (x, by), (x, by + bh), _CROSS, 1)
            if by <= y <= by + bh:
                _dashed(draw, (bx, y), (bx + bw, y), _CROSS, 1)
        if n == 0:
            scale = abs(a)
            for row, col, r_mm, colour, style in circles:
                _ring(draw, screen(row, col), r_mm * scale, ImageColor.getrgb(colour), style, 2)
            if cursor is not None:
                row, col, r_mm, colour = cursor
                _ring(draw, screen(row, col), r_mm * scale, ImageColor.getrgb(colour), "-", 1)
            if len(outline) > 1:
                draw.line([screen(r, c) for r, c in outline], fill=_OUTLINE, width=2)
        t = p.letters or {}
        for side, xy, anchor in (("left", (bx + 3, by + bh / 2), "lm"), ("right", (bx + bw - 3, by + bh / 2), "rm"),
                                 ("top", (bx + bw / 2, by + 2), "mt"), ("bottom", (bx + bw / 2, by + bh - 2), "mb")):
            if t.get(side):
                draw.text(xy, t[side], fill=_LETTER, font=font, anchor=anchor, stroke_width=0)
    return img
