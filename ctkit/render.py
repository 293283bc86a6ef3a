"""Static pictures of volumes (PNG through matplotlib's Agg canvas, no GUI), and off-screen VTK rendering."""

from __future__ import annotations

import math
import os

import numpy as np
import SimpleITK as sitk

from ._atomic import atomic_path
from .convert import geometry, image_to_array, world_to_index
from .errors import ParameterError

__all__ = ["WINDOWS", "PLANES", "LABEL_COLOURS", "prefer_egl", "slice_planes", "save_slices_png", "window_to_uint8", "plane_of",
           "plane_shape", "plane_spacing", "plane_to_index", "index_to_plane", "plane_voxel", "slice_rgb",
           "sphere_circles", "render_rgb", "render_png", "off_screen", "LETTERS", "axis_letter", "plane_axes",
           "screen_flips", "orientation_labels", "radiological", "draw_letters"]

#: Display windows as (level, width) in HU.
WINDOWS = {"bone": (400.0, 1800.0), "soft": (40.0, 400.0), "lung": (-600.0, 1500.0)}


def off_screen() -> None:
    """Render every later VTK / PyVista picture off screen, headless without X warnings.

    Sets ``pyvista.OFF_SCREEN`` (and ``PYVISTA_OFF_SCREEN`` for child
    processes). On Linux without a display (no ``DISPLAY`` nor
    ``WAYLAND_DISPLAY``) and with libEGL present it also sets
    ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` unless it is set already:
    VTK otherwise creates an X render window first, which prints
    ``vtkXOpenGLRenderWindow ... bad X server connection`` on stderr (a red
    box in a notebook) before it falls back to EGL. Call it before the first
    plotter; it changes nothing when a display is there.

    Examples
    --------
    >>> from ctkit import render
    >>> render.off_screen()
    >>> import pyvista
    >>> pyvista.OFF_SCREEN
    True
    """
    import pyvista

    pyvista.OFF_SCREEN = True
    os.environ["PYVISTA_OFF_SCREEN"] = "true"
    prefer_egl()


def prefer_egl() -> None:
    """Render headless through EGL (no X server warnings) when Linux has no display and EGL is there.

    Leaves an explicit ``VTK_DEFAULT_OPENGL_WINDOW`` alone; changes nothing elsewhere.
    """
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux") or "VTK_DEFAULT_OPENGL_WINDOW" in os.environ:
        return
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    if ctypes.util.find_library("EGL"):
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"


def _window(window) -> tuple[float, float]:
    if isinstance(window, str):
        if window not in WINDOWS:
            raise ParameterError(f"window {window!r} unknown; use one of {sorted(WINDOWS)} or (level, width)")
        return WINDOWS[window]
    level, width = (float(w) for w in window)
    if width <= 0:
        raise ParameterError(f"window width must be positive, got {width}")
    return level, width


#: Names of the three orthogonal planes, as the slice functions take them.
PLANES = ("axial", "coronal", "sagittal")

#: RGB colours of labels 1..10 (tab10), label 0 transparent.
LABEL_COLOURS = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
     [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]], np.uint8)


def window_to_uint8(plane: np.ndarray, level: float, width: float) -> np.ndarray:
    """Map HU to 0..255 grey through a (level, width) window (HU).

    Examples
    --------
    >>> window_to_uint8(np.array([-1000.0, 400.0, 3000.0]), *WINDOWS["bone"]).tolist()
    [0, 127, 255]
    """
    lo = level - width / 2.0
    out = (plane.astype(np.float32) - lo) * (255.0 / width)
    return np.clip(out, 0, 255).astype(np.uint8)


def plane_of(arr: np.ndarray, plane: str, index: int) -> np.ndarray:
    """One plane of a [z, y, x] array, rows going down the picture (superior up for coronal/sagittal).

    Examples
    --------
    >>> arr = np.arange(24).reshape(2, 3, 4)  # [z, y, x]
    >>> plane_of(arr, "axial", 1).shape, plane_of(arr, "coronal", 0).shape, plane_of(arr, "sagittal", 0).shape
    ((3, 4), (2, 4), (2, 3))
    """
    if plane == "axial":
        return arr[index]
    if plane == "coronal":
        return arr[::-1, index, :]
    return arr[::-1, :, index]


# --------------------------------------------------------------------------- radiological orientation
# A plane's picture as plane_of gives it is drawn in radiological orientation by flipping its
# columns and/or rows as the direction matrix says: anterior (or superior) at the top, the
# patient's left on the right of the screen. World axes are SimpleITK's and DICOM's (LPS):
# +x towards the patient's left, +y posterior, +z superior.

#: Letter of the world direction +x, -x, +y, -y, +z, -z (LPS).
LETTERS = {(0, 1): "L", (0, -1): "R", (1, 1): "P", (1, -1): "A", (2, 1): "S", (2, -1): "I"}

def axis_letter(vector) -> str:
    """Letter of the world direction closest to ``vector`` (its largest component and its sign).

    Examples
    --------
    >>> axis_letter((0, -1, 0)), axis_letter((0.2, 0.1, -0.9))
    ('A', 'I')
    """
    v = np.asarray(vector, float)
    a = int(np.argmax(np.abs(v)))
    return LETTERS[(a, 1 if v[a] >= 0 else -1)]


def plane_axes(direction, plane: str) -> tuple[np.ndarray, np.ndarray]:
    """World directions of a plane picture's columns (to the right) and rows (downwards), unit vectors.

    ``direction`` is the image's 3x3 direction matrix (9 numbers, row major,
    as SimpleITK gives it): its columns are the world directions of the i,
    j and k voxel axes.

    Examples
    --------
    >>> [v.tolist() for v in plane_axes((1, 0, 0, 0, 1, 0, 0, 0, 1), "coronal")]
    [[1.0, 0.0, 0.0], [-0.0, -0.0, -1.0]]
    """
    d = np.asarray(direction, float).reshape(3, 3)
    i, j, k = d[:, 0], d[:, 1], d[:, 2]
    if plane == "axial":
        return i, j
    if plane == "coronal":
        return i, -k
    return j, -k


def screen_flips(direction, plane: str) -> tuple[bool, bool]:
    """(flip columns, flip rows) that put a plane's picture in radiological orientation.

    Columns run to the patient's left (for the sagittal plane: posterior);
    rows run down to posterior (axial) or inferior (coronal, sagittal). The
    axis of the picture whose direction is mostly along the wanted world
    axis is flipped when it points the other way; an image whose voxel axes
    are permuted against the world axes keeps its picture and gets the
    letters of what it shows (:func:`orientation_labels`).

    Examples
    --------
    >>> screen_flips((1, 0, 0, 0, 1, 0, 0, 0, 1), "axial")
    (False, False)
    >>> screen_flips((-1, 0, 0, 0, -1, 0, 0, 0, 1), "axial")
    (True, True)
    >>> screen_flips((1, 0, 0, 0, 1, 0, 0, 0, -1), "coronal")
    (False, True)
    """
    cols, rows = plane_axes(direction, plane)
    want_col, want_row = {"axial": (0, 1), "coronal": (0, 2), "sagittal": (1, 2)}[plane]
    want_sign_row = 1 if plane == "axial" else -1  # down the screen: posterior (+y) or inferior (-z)

    def flip(v, axis, sign):
        a = int(np.argmax(np.abs(v)))
        return bool(a == axis and np.sign(v[a]) != sign)

    return flip(cols, want_col, 1), flip(rows, want_row, want_sign_row)


def orientation_labels(direction, plane: str, flips=None) -> dict[str, str]:
    """Letters at the ``left``, ``right``, ``top`` and ``bottom`` edges of a plane's picture on the screen.

    ``flips`` is (flip columns, flip rows) as the screen shows the picture
    (default: :func:`screen_flips`).

    Examples
    --------
    >>> orientation_labels((1, 0, 0, 0, 1, 0, 0, 0, 1), "axial")
    {'left': 'R', 'right': 'L', 'top': 'A', 'bottom': 'P'}
    >>> orientation_labels((1, 0, 0, 0, 1, 0, 0, 0, 1), "sagittal")
    {'left': 'A', 'right': 'P', 'top': 'S', 'bottom': 'I'}
    """
    cols, rows = plane_axes(direction, plane)
    fc, fr = screen_flips(direction, plane) if flips is None else flips
    right = -cols if fc else cols
    down = -rows if fr else rows
    return {"left": axis_letter(-right), "right": axis_letter(right), "top": axis_letter(-down),
            "bottom": axis_letter(down)}


def radiological(picture: np.ndarray, direction, plane: str) -> np.ndarray:
    """``picture`` (a plane as :func:`plane_of` gives it, rows first) flipped as :func:`screen_flips` says.

    Examples
    --------
    >>> radiological(np.array([[1, 2], [3, 4]]), (1, 0, 0, 0, -1, 0, 0, 0, 1), "axial").tolist()
    [[3, 4], [1, 2]]
    """
    fc, fr = screen_flips(direction, plane)
    out = picture
    if fr:
        out = out[::-1]
    if fc:
        out = out[:, ::-1]
    return out


# --------------------------------------------------------------------------- plane geometry

def plane_shape(size_xyz, plane: str) -> tuple[int, int]:
    """(rows, cols) of a plane of a volume of ``size_xyz`` voxels, as :func:`plane_of` shows it."""
    nx, ny, nz = size_xyz
    return {"axial": (ny, nx), "coronal": (nz, nx), "sagittal": (nz, ny)}[plane]


def plane_spacing(spacing_xyz, plane: str) -> tuple[float, float]:
    """(row, col) pixel size in mm of a plane."""
    sx, sy, sz = spacing_xyz
    return {"axial": (sy, sx), "coronal": (sz, sx), "sagittal": (sz, sy)}[plane]


def plane_to_index(size_xyz, plane: str, index: int, row, col) -> np.ndarray:
    """Continuous (i, j, k) voxel index of the point at (row, col) of a plane shown by ``plane_of``.

    Coronal and sagittal planes are shown with superior up (row 0 is the
    last z slice), as :func:`plane_of` draws them.

    Examples
    --------
    >>> plane_to_index((4, 3, 2), "coronal", 1, 0, 2).tolist()
    [2.0, 1.0, 1.0]
    >>> index_to_plane((4, 3, 2), "coronal", (2.0, 1.0, 1.0))
    (0.0, 2.0, 1.0)
    """
    nz = size_xyz[2]
    row, col = float(row), float(col)
    if plane == "axial":
        return np.array([col, row, float(index)])
    if plane == "coronal":
        return np.array([col, float(index), nz - 1 - row])
    return np.array([float(index), col, nz - 1 - row])


def index_to_plane(size_xyz, plane: str, ijk) -> tuple[float, float, float]:
    """(row, col, depth) of a continuous (i, j, k) index in a plane's picture; depth along the normal."""
    i, j, k = (float(v) for v in ijk)
    nz = size_xyz[2]
    if plane == "axial":
        return j, i, k
    if plane == "coronal":
        return nz - 1 - k, i, j
    return nz - 1 - k, j, i


def slice_rgb(grey: np.ndarray, labels_plane: np.ndarray | None = None, *, opacity: float = 0.45) -> np.ndarray:
    """(rows, cols, 3) uint8 picture: a grey plane with labels blended in their colours (label 0 clear)."""
    rgb = np.repeat(grey[..., None], 3, axis=2)
    if labels_plane is not None and opacity > 0:
        on = labels_plane > 0
        if on.any():
            colours = LABEL_COLOURS[(labels_plane[on].astype(np.int64) - 1) % len(LABEL_COLOURS)]
            rgb[on] = (rgb[on] * (1 - opacity) + colours * opacity).astype(np.uint8)
    return rgb


def sphere_circles(geom, plane: str, index: int, spheres) -> list[tuple[int, float, float, float]]:
    """Where slice ``index`` of ``plane`` cuts each sphere: ``(n, row, col, radius_mm)`` per sphere it crosses.

    ``geom`` is the volume's :class:`ctkit.convert.Geometry`, ``spheres``
    objects with ``center_mm`` and ``radius_mm`` (world mm; ``n`` is the
    position in the sequence); row and col are pixels of the plane as
    :func:`plane_of` shows it, the radius that of the circle of intersection.
    """
    h = {"axial": geom.spacing[2], "coronal": geom.spacing[1], "sagittal": geom.spacing[0]}[plane]
    out = []
    for n, s in enumerate(spheres):
        ijk = world_to_index(geom, np.asarray(s.center_mm, float)[None])[0]
        row, col, depth = index_to_plane(geom.size, plane, ijk)
        d = (depth - index) * h
        if abs(d) < s.radius_mm:
            out.append((n, float(row), float(col), math.sqrt(s.radius_mm ** 2 - d * d)))
    return out


def plane_voxel(size_xyz, plane: str, index: int, row, col) -> tuple[int, int, int]:
    """(i, j, k) of the voxel under pixel (row, col) of a plane shown by :func:`plane_of` (clamped to the volume)."""
    ijk = plane_to_index(size_xyz, plane, index, row, col)
    i, j, k = (int(np.clip(np.floor(v + 0.5), 0, n - 1)) for v, n in zip(ijk, size_xyz))
    return i, j, k


def render_rgb(volume_arr, plane, index, *, level, width, labels_arr=None, opacity=0.45) -> np.ndarray:
    """(rows, cols, 3) uint8 picture of one windowed plane, labels blended in colour (one pixel per voxel)."""
    labels = None if labels_arr is None else plane_of(labels_arr, plane, index)
    return slice_rgb(window_to_uint8(plane_of(volume_arr, plane, index), level, width), labels, opacity=opacity)


def render_png(volume_arr, spacing, plane, index, *, level, width, labels_arr=None, opacity=0.45,
               max_size=512, direction=None) -> bytes:
    """PNG bytes of one windowed plane, scaled to square pixels in mm, labels blended in colour.

    With the volume's ``direction`` (9 numbers) the picture is flipped into
    radiological orientation (:func:`radiological`); without it, it is as
    :func:`plane_of` gives it.
    """
    import io

    from PIL import Image

    rgb = render_rgb(volume_arr, plane, index, level=level, width=width, labels_arr=labels_arr, opacity=opacity)
    if direction is not None:
        rgb = np.ascontiguousarray(radiological(rgb, direction, plane))
    row_mm, col_mm = plane_spacing(spacing, plane)
    h_mm, w_mm = rgb.shape[0] * row_mm, rgb.shape[1] * col_mm
    scale = max_size / max(h_mm, w_mm)
    size = (max(1, int(round(w_mm * scale))), max(1, int(round(h_mm * scale))))
    img = Image.fromarray(rgb).resize(size, Image.Resampling.NEAREST)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


# --------------------------------------------------------------------------- pictures of volumes

def slice_planes(volume: sitk.Image, *, index=None, orient: bool = True) -> dict[str, tuple[np.ndarray, float]]:
    """Axial, coronal and sagittal planes through ``index`` (x, y, z; default: centre).

    Returns name -> (2-D array with rows going down the picture, pixel aspect
    height/width for display). With ``orient`` (the default) each plane is
    flipped into radiological orientation as the volume's direction matrix
    says (:func:`radiological`; :func:`orientation_labels` gives the letters
    at its edges); without it the planes are as :func:`plane_of` gives them.

    Examples
    --------
    >>> from ctkit.convert import array_to_image
    >>> img = array_to_image(np.arange(24, dtype=np.int16).reshape(2, 3, 4), direction=(1, 0, 0, 0, -1, 0, 0, 0, 1))
    >>> slice_planes(img, index=(0, 0, 0))["axial"][0][:, 0].tolist()  # j runs to anterior: shown upwards
    [8, 4, 0]
    """
    g = geometry(volume)
    i, j, k = (s // 2 for s in g.size) if index is None else (int(v) for v in index)
    for axis, (v, n) in enumerate(zip((i, j, k), g.size)):
        if not 0 <= v < n:
            raise ParameterError(f"slice index {v} along axis {'xyz'[axis]} is outside 0..{n - 1}")
    arr = image_to_array(volume)  # [z, y, x]
    sx, sy, sz = g.spacing
    planes = {
        "axial": (plane_of(arr, "axial", k), sy / sx),
        "coronal": (plane_of(arr, "coronal", j), sz / sx),
        "sagittal": (plane_of(arr, "sagittal", i), sz / sy),
    }
    if orient:
        planes = {name: (radiological(pic, g.direction, name), aspect) for name, (pic, aspect) in planes.items()}
    return planes


def draw_letters(ax, letters: dict) -> None:
    """The orientation letters (:func:`orientation_labels`) at the edges of a matplotlib image axes."""
    style = dict(transform=ax.transAxes, color="yellow", fontsize=10, fontweight="bold")
    for side, (x, y, ha, va) in {"left": (0.01, 0.5, "left", "center"), "right": (0.99, 0.5, "right", "center"),
                                 "top": (0.5, 0.99, "center", "top"), "bottom": (0.5, 0.01, "center", "bottom")}.items():
        if letters.get(side):
            ax.text(x, y, letters[side], ha=ha, va=va, **style)


def save_slices_png(volume: sitk.Image, path: str | os.PathLike, *, window="bone", index=None,
                    labels: sitk.Image | None = None, title: str | None = None, dpi: int = 100) -> None:
    """Write the three orthogonal mid-planes of ``volume`` side by side as a PNG.

    Parameters
    ----------
    volume : SimpleITK.Image
        CT in HU.
    path : path
        PNG file, written atomically.
    window : str or (level, width)
        A preset of :data:`WINDOWS` or HU values.
    index : (i, j, k), optional
        Voxel the planes pass through; default the centre.
    labels : SimpleITK.Image, optional
        Label map drawn over the slices in colour.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    level, width = _window(window)
    planes = slice_planes(volume, index=index)
    overlay = slice_planes(labels, index=index) if labels is not None else None
    fig = Figure(figsize=(12, 4.4), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    for ax, (name, (img, aspect)) in zip(axes, planes.items()):
        ax.imshow(img, cmap="gray", vmin=level - width / 2, vmax=level + width / 2,
                  aspect=aspect, interpolation="nearest")
        if overlay is not None:
            lab = overlay[name][0].astype(float)
            ax.imshow(np.ma.masked_equal(lab, 0), cmap="tab10", vmin=0, vmax=10, alpha=0.45,
                      aspect=aspect, interpolation="nearest")
        draw_letters(ax, orientation_labels(volume.GetDirection(), name))
        ax.set_title(name)
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.94) if title else None)  # the title above the planes' own
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
