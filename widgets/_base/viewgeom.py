"""The arithmetic of the slice viewer: orientation from the direction matrix, zoom, pan, window/level, crosshair.

Nothing here draws; :mod:`widgets._base.slices` uses it. A plane's picture is
the one :func:`ctkit.render.plane_of` gives (rows down, columns right; for
coronal and sagittal planes row 0 is the last k slice), drawn in mm with
x = col * col_mm and y = row * row_mm. The viewer only chooses which way its
axes run, so that the picture is in radiological orientation: anterior (or
superior) at the top, the patient's left on the right of the screen.

World axes are those of SimpleITK and DICOM (LPS): +x towards the patient's
left, +y posterior, +z superior.
"""

from __future__ import annotations

# the orientation from the direction matrix is the library's: ctkit.render draws its static pictures with it
from ctkit.render import LETTERS, axis_letter, orientation_labels, plane_axes, screen_flips  # noqa: F401

__all__ = ["LETTERS", "axis_letter", "crosshair_slices", "crosshair_from_pixel", "full_range_window",
           "pan_limits", "pane_rects", "plane_axes", "screen_flips", "orientation_labels", "drag_window",
           "view_transform", "zoom_limits"]

#: Along which voxel axis (0 i, 1 j, 2 k) each plane's slices are stacked.
NORMAL = {"axial": 2, "coronal": 1, "sagittal": 0}


def zoom_limits(lim, centre: float, factor: float, *, full=None, min_span: float | None = None):
    """Axis limits zoomed by ``factor`` (> 1: closer) about ``centre``, which stays where it is on the screen.

    ``lim`` is (start, end) of the axis as drawn (end < start when the axis is
    flipped). ``full`` (the limits showing the whole picture) caps zooming out
    at them; ``min_span`` caps zooming in.

    Examples
    --------
    >>> zoom_limits((0.0, 100.0), 25.0, 2.0)
    (12.5, 62.5)
    >>> zoom_limits((100.0, 0.0), 25.0, 2.0)
    (62.5, 12.5)
    >>> zoom_limits((10.0, 60.0), 25.0, 0.25, full=(0.0, 100.0))
    (0.0, 100.0)
    """
    a, b = (float(v) for v in lim)
    f = float(factor)
    if min_span is not None and abs(b - a) / f < min_span:
        f = abs(b - a) / min_span
    a2, b2 = centre + (a - centre) / f, centre + (b - centre) / f
    if full is not None and abs(b2 - a2) >= abs(full[1] - full[0]):
        return float(full[0]), float(full[1])
    return float(a2), float(b2)


def pan_limits(lim, shift: float, *, full=None):
    """Axis limits moved by ``shift`` (data units); with ``full`` the view's centre stays on the picture.

    Examples
    --------
    >>> pan_limits((10.0, 30.0), 5.0)
    (15.0, 35.0)
    >>> pan_limits((10.0, 30.0), 500.0, full=(0.0, 100.0))
    (90.0, 110.0)
    """
    a, b = float(lim[0]) + shift, float(lim[1]) + shift
    if full is not None:
        lo, hi = min(full), max(full)
        c = 0.5 * (a + b)
        c2 = min(max(c, lo), hi)
        a, b = a + c2 - c, b + c2 - c
    return a, b


def drag_window(window, dx_px: float, dy_px: float, *, hu_per_px: float) -> tuple[float, float]:
    """(level, width) HU after a right-drag of (dx, dy) pixels (y down): right widens, up raises the level.

    Examples
    --------
    >>> drag_window((40.0, 400.0), 10, -5, hu_per_px=4.0)
    (60.0, 440.0)
    >>> drag_window((40.0, 10.0), -100, 0, hu_per_px=4.0)
    (40.0, 1.0)
    """
    level, width = (float(v) for v in window)
    return level - dy_px * hu_per_px, max(1.0, width + dx_px * hu_per_px)


def full_range_window(vmin: float, vmax: float) -> tuple[float, float]:
    """(level, width) showing every value from ``vmin`` to ``vmax``.

    Examples
    --------
    >>> full_range_window(-1024, 3071)
    (1023.5, 4095.0)
    """
    return (float(vmin) + float(vmax)) / 2.0, max(1.0, float(vmax) - float(vmin))


def crosshair_from_pixel(size_xyz, plane: str, index: int, row: float, col: float) -> tuple[int, int, int]:
    """The crosshair (i, j, k) after a click at pixel (row, col) of slice ``index`` of ``plane``.

    The two coordinates in the plane come from the click, the third is the
    slice's (clamped to the volume).

    Examples
    --------
    >>> crosshair_from_pixel((10, 20, 30), "coronal", 4, 0, 3)
    (3, 4, 29)
    """
    from ctkit.render import plane_voxel

    return plane_voxel(size_xyz, plane, index, row, col)


def crosshair_slices(ijk) -> dict[str, int]:
    """Slice of each plane through the crosshair (i, j, k).

    Examples
    --------
    >>> crosshair_slices((3, 4, 29))
    {'axial': 29, 'coronal': 4, 'sagittal': 3}
    """
    i, j, k = (int(v) for v in ijk)
    return {"axial": k, "coronal": j, "sagittal": i}


def pane_rects(n_panes: int, width: int, height: int) -> list:
    """(x, y, w, h) canvas pixels (y down) of each view: the large one, then the two small ones (None in one view).

    The three-view layout puts the large view on the left two thirds and
    the two small ones above each other on the right (``slices.js`` lays
    the canvas out the same way).

    Examples
    --------
    >>> pane_rects(3, 630, 420)
    [(0, 0, 420, 420), (420, 0, 210, 210), (420, 210, 210, 210)]
    """
    if n_panes != 3:
        return [(0, 0, int(width), int(height)), None, None]
    big, half = int(round(width * 2 / 3)), int(round(height / 2))
    return [(0, 0, big, int(height)), (big, 0, int(width) - big, half), (big, half, int(width) - big,
                                                                            int(height) - half)]


def view_transform(rect, limits) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    """Where a view's ``limits`` ((x0, x1), (y0, y1) mm) land in its ``rect``: the box and the mm -> pixel map.

    The box (x, y, w, h) has equal mm per pixel along both axes and is
    centred in the rectangle; the map (a, d, e, f) gives canvas pixels
    ``(a * x + e, d * y + f)`` (y down; x0 at the left, y0 at the bottom
    edge, so a flipped axis runs backwards).

    Examples
    --------
    >>> view_transform((0, 0, 200, 100), ((0.0, 10.0), (10.0, 0.0)))
    ((50.0, 0.0, 100.0, 100.0), (10.0, 10.0, 50.0, 0.0))
    """
    rx, ry, rw, rh = (float(v) for v in rect)
    (x0, x1), (y0, y1) = ((float(a), float(b)) for a, b in limits)
    s = min(rw / abs(x1 - x0), rh / abs(y1 - y0))
    bw, bh = s * abs(x1 - x0), s * abs(y1 - y0)
    bx, by = rx + (rw - bw) / 2, ry + (rh - bh) / 2
    ax, ay = bw / (x1 - x0), bh / (y1 - y0)
    return (bx, by, bw, bh), (ax, -ay, bx - x0 * ax, by + y1 * ay)
