"""The one place where ctkit moves between images, arrays and meshes.

Conventions (decided once, used everywhere):

* A CT volume or label map is a :class:`SimpleITK.Image`. Its spacing, origin
  and direction are in (x, y, z) order and millimetres, as SimpleITK has them.
  The origin is the centre of the first voxel.
* A numpy array of voxels is indexed ``[z, y, x]`` (what
  ``SimpleITK.GetArrayFromImage`` returns). Index triples passed to the
  functions here are in (i, j, k) = (x, y, z) order, as SimpleITK's
  ``TransformIndexToPhysicalPoint`` takes them.
* A surface (:class:`pyvista.PolyData`) or volume mesh
  (:class:`pyvista.UnstructuredGrid`) has its points in world millimetres:
  ``world = origin + direction @ (spacing * index)``.

VTK's contouring and most image filters ignore a :class:`pyvista.ImageData`'s
direction matrix. Code that extracts geometry from voxels therefore works on
the *local grid* (spacing applied, origin at zero, no rotation; see
:func:`image_to_local_grid`) and moves the result to the world frame with
:func:`local_to_world`, which also keeps triangles outward when the direction
matrix is a reflection.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import SimpleITK as sitk

from .errors import ParameterError

if TYPE_CHECKING:  # pyvista (and VTK) load only where a mesh or grid is made: reading a volume needs neither
    import pyvista as pv

__all__ = [
    "Geometry",
    "geometry",
    "image_to_array",
    "array_to_image",
    "image_to_pyvista",
    "image_to_local_grid",
    "pyvista_to_image",
    "local_to_world",
    "world_to_local",
    "index_to_world",
    "world_to_index",
    "same_grid",
    "new_image",
]


@dataclass(frozen=True)
class Geometry:
    """Grid of an image: size and spacing in (x, y, z), origin in mm, direction 3x3.

    Attributes
    ----------
    size : tuple of int
        Number of voxels along x, y, z.
    spacing : tuple of float
        Voxel size along x, y, z in mm.
    origin : tuple of float
        World position (mm) of the centre of voxel (0, 0, 0).
    direction : tuple of float
        The 3x3 direction cosine matrix, row-major, as SimpleITK stores it:
        column ``c`` is the world direction of index axis ``c``.
    """

    size: tuple[int, int, int]
    spacing: tuple[float, float, float]
    origin: tuple[float, float, float]
    direction: tuple[float, ...]

    @property
    def matrix(self) -> np.ndarray:
        """Direction cosines as a (3, 3) array."""
        return np.asarray(self.direction, dtype=float).reshape(3, 3)

    @property
    def affine(self) -> np.ndarray:
        """4x4 matrix taking homogeneous (i, j, k, 1) indices to world mm."""
        a = np.eye(4)
        a[:3, :3] = self.matrix * np.asarray(self.spacing)[None, :]
        a[:3, 3] = self.origin
        return a

    @property
    def shape_zyx(self) -> tuple[int, int, int]:
        """Shape of the matching numpy array, (z, y, x)."""
        return tuple(reversed(self.size))  # type: ignore[return-value]

    @property
    def voxel_volume(self) -> float:
        """Volume of one voxel in mm^3."""
        return float(np.prod(self.spacing))

    def corners_mm(self) -> np.ndarray:
        """World positions (8, 3) of the centres of the eight corner voxels."""
        ext = np.array(self.size) - 1
        idx = np.array([[i, j, k] for i in (0, ext[0]) for j in (0, ext[1]) for k in (0, ext[2])], float)
        return index_to_world(self, idx)


def geometry(image: sitk.Image) -> Geometry:
    """Return the :class:`Geometry` of a 3-D SimpleITK image."""
    if not isinstance(image, sitk.Image):
        raise ParameterError(f"expected a SimpleITK.Image, got {type(image).__name__}")
    if image.GetDimension() != 3:
        raise ParameterError(
            f"expected a 3-D image, got {image.GetDimension()}-D; "
            "stack 2-D slices into a volume first (ctkit.read_volume does)"
        )
    return Geometry(
        size=tuple(int(s) for s in image.GetSize()),
        spacing=tuple(float(s) for s in image.GetSpacing()),
        origin=tuple(float(s) for s in image.GetOrigin()),
        direction=tuple(float(s) for s in image.GetDirection()),
    )


def same_grid(a: sitk.Image, b: sitk.Image, *, tol: float = 1e-4) -> bool:
    """True when two images share size, spacing, origin and direction (within ``tol``)."""
    ga, gb = geometry(a), geometry(b)
    return (
        ga.size == gb.size
        and np.allclose(ga.spacing, gb.spacing, rtol=tol, atol=tol)
        and np.allclose(ga.origin, gb.origin, rtol=0, atol=tol * max(1.0, max(ga.spacing)))
        and np.allclose(ga.direction, gb.direction, atol=tol)
    )


def image_to_array(image: sitk.Image, *, copy: bool = True, any_dimension: bool = False) -> np.ndarray:
    """Voxels of ``image`` as a numpy array indexed [z, y, x].

    With ``copy=False`` a read-only view is returned; keep ``image`` alive while
    the view is used (SimpleITK frees the buffer with the image). With
    ``any_dimension`` a 2-D ([y, x]) or 4-D image is taken too (readers use it
    before they know what a file holds).

    Examples
    --------
    >>> import SimpleITK as sitk
    >>> image_to_array(sitk.Image(4, 3, 2, sitk.sitkInt16)).shape
    (2, 3, 4)
    >>> image_to_array(sitk.Image(4, 3, sitk.sitkUInt8), copy=False, any_dimension=True).shape
    (3, 4)
    """
    if not any_dimension:
        geometry(image)
    elif not isinstance(image, sitk.Image):
        raise ParameterError(f"expected a SimpleITK.Image, got {type(image).__name__}")
    if copy:
        return sitk.GetArrayFromImage(image)
    view = sitk.GetArrayViewFromImage(image)
    return view


def _direction_tuple(direction) -> tuple[float, ...]:
    d = np.asarray(direction, dtype=float)
    if d.size != 9:
        raise ParameterError(f"direction must have 9 values (a 3x3 matrix), got {d.size}")
    d = d.reshape(3, 3)
    if not np.allclose(d @ d.T, np.eye(3), atol=1e-5):
        raise ParameterError("direction must be an orthonormal 3x3 matrix (direction cosines)")
    return tuple(d.ravel())


def array_to_image(
    array: np.ndarray,
    *,
    reference: sitk.Image | None = None,
    spacing=(1.0, 1.0, 1.0),
    origin=(0.0, 0.0, 0.0),
    direction=(1, 0, 0, 0, 1, 0, 0, 0, 1),
    any_dimension: bool = False,
) -> sitk.Image:
    """Make a SimpleITK image from a [z, y, x] array.

    Parameters
    ----------
    array : ndarray, shape (nz, ny, nx)
        Voxel values. Booleans become uint8.
    reference : SimpleITK.Image, optional
        Copy spacing, origin and direction from this image (its size must match).
    spacing, origin : sequence of 3 floats
        (x, y, z) voxel size and first-voxel position in mm, used without ``reference``.
    direction : sequence of 9 floats
        Row-major direction cosines, used without ``reference``.
    any_dimension : bool
        Take an array of any dimension that matches ``reference`` (needed
        then): what a reader does before it knows what a file holds.

    Examples
    --------
    >>> import numpy as np
    >>> img = array_to_image(np.zeros((4, 3, 2), np.int16), spacing=(0.5, 0.5, 2.0))
    >>> img.GetSize(), img.GetSpacing()
    ((2, 3, 4), (0.5, 0.5, 2.0))
    """
    arr = np.asarray(array)
    if any_dimension and reference is None:
        raise ParameterError("array_to_image(any_dimension=True) needs the reference image to copy the grid from")
    if arr.ndim != 3 and not any_dimension:
        raise ParameterError(f"array must be 3-D [z, y, x], got shape {arr.shape}")
    if arr.dtype == bool:
        arr = arr.astype(np.uint8)
    img = sitk.GetImageFromArray(np.ascontiguousarray(arr))
    if reference is not None:
        if tuple(reference.GetSize()) != tuple(reversed(arr.shape)):
            raise ParameterError(
                f"array shape {arr.shape} (z, y, x) does not match the reference image size "
                f"{reference.GetSize()} (x, y, z)"
            )
        img.CopyInformation(reference)
        return img
    sp = tuple(float(s) for s in spacing)
    if len(sp) != 3 or min(sp) <= 0 or not np.all(np.isfinite(sp)):
        raise ParameterError(f"spacing must be three positive (x, y, z) values in mm, got {spacing}")
    img.SetSpacing(sp)
    img.SetOrigin(tuple(float(o) for o in origin))
    img.SetDirection(_direction_tuple(direction))
    return img


def index_to_world(geom: Geometry | sitk.Image, index) -> np.ndarray:
    """World mm positions (N, 3) of (i, j, k) = (x, y, z) indices (N, 3); fractional allowed."""
    g = geom if isinstance(geom, Geometry) else geometry(geom)
    idx = np.asarray(index, dtype=float)
    # einsum, not @: numpy's BLAS path for (N, 3) x (3, 3) is several times slower on large N
    return np.einsum("...j,ij->...i", idx, g.matrix * np.asarray(g.spacing)[None, :]) + np.asarray(g.origin)


def world_to_index(geom: Geometry | sitk.Image, points) -> np.ndarray:
    """Continuous (i, j, k) indices (N, 3) of world points (N, 3) in mm."""
    g = geom if isinstance(geom, Geometry) else geometry(geom)
    pts = np.asarray(points, dtype=float)
    return np.einsum("...i,ij->...j", pts - np.asarray(g.origin), g.matrix) / np.asarray(g.spacing)


def image_to_local_grid(image: sitk.Image, *, name: str = "values") -> pv.ImageData:
    """The voxels as a :class:`pyvista.ImageData` with spacing only (origin 0, no rotation).

    Contour or threshold this grid, then move the result to world mm with
    :func:`local_to_world`. The voxel values are point data ``name``.
    """
    import pyvista as pv

    g = geometry(image)
    grid = pv.ImageData(dimensions=g.size, spacing=g.spacing, origin=(0.0, 0.0, 0.0))
    arr = sitk.GetArrayFromImage(image)
    grid.point_data[name] = arr.ravel()  # C order of [z, y, x] is x fastest, as VTK wants
    return grid


def image_to_pyvista(image: sitk.Image, *, name: str = "values") -> pv.ImageData:
    """The voxels as a :class:`pyvista.ImageData` in world mm (direction matrix set).

    Good for display and for probing world points. VTK's contour filters ignore
    the direction matrix: use :func:`image_to_local_grid` for those.
    """
    import pyvista as pv

    g = geometry(image)
    grid = pv.ImageData(dimensions=g.size, spacing=g.spacing, origin=g.origin)
    grid.direction_matrix = g.matrix
    grid.point_data[name] = sitk.GetArrayFromImage(image).ravel()
    return grid


def pyvista_to_image(grid: pv.ImageData, *, name: str | None = None) -> sitk.Image:
    """Turn a :class:`pyvista.ImageData` (point data ``name``) back into a SimpleITK image."""
    if not _is_pyvista(grid, "ImageData"):
        raise ParameterError(f"expected a pyvista.ImageData, got {type(grid).__name__}")
    if name is None:
        if not grid.point_data:
            raise ParameterError("the grid has no point data to turn into voxels")
        name = grid.point_data.keys()[0]
    if name not in grid.point_data:
        raise ParameterError(
            f"the grid has no point array {name!r}; it has {list(grid.point_data.keys())}"
        )
    nx, ny, nz = grid.dimensions
    values = np.asarray(grid.point_data[name])
    if values.ndim != 1:
        raise ParameterError(f"point array {name!r} has {values.shape[1]} components; pass a scalar array")
    return array_to_image(
        values.reshape(nz, ny, nx),
        spacing=grid.spacing,
        origin=grid.origin,
        direction=np.asarray(grid.direction_matrix).ravel(),
    )


def _transform_points(points: np.ndarray, matrix: np.ndarray, offset: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=float) @ matrix.T + offset


def _is_pyvista(obj, kind: str) -> bool:
    """Whether ``obj`` is a ``pyvista.<kind>``, without importing pyvista (such an object means it is loaded)."""
    pv = sys.modules.get("pyvista")
    return pv is not None and isinstance(obj, getattr(pv, kind))


def local_to_world(mesh_or_points, image: sitk.Image | Geometry):
    """Move local-grid geometry (spacing applied, origin 0) to world mm.

    Accepts an (N, 3) array or a pyvista mesh. A mesh is copied; when the
    direction matrix is a reflection (determinant -1) the faces of a PolyData
    are reversed so that normals keep pointing outward.
    """
    g = image if isinstance(image, Geometry) else geometry(image)
    R, t = g.matrix, np.asarray(g.origin)
    if _is_pyvista(mesh_or_points, "DataSet"):
        out = mesh_or_points.copy()
        out.points = _transform_points(out.points, R, t)
        if np.linalg.det(R) < 0 and _is_pyvista(out, "PolyData") and out.n_cells:
            faces = out.regular_faces if out.is_all_triangles else None
            if faces is not None:
                out.faces = np.column_stack([np.full(len(faces), 3), faces[:, ::-1]]).ravel()
        return out
    return _transform_points(mesh_or_points, R, t)


def world_to_local(mesh_or_points, image: sitk.Image | Geometry):
    """Inverse of :func:`local_to_world` for points or a mesh (points only; faces kept)."""
    g = image if isinstance(image, Geometry) else geometry(image)
    R, t = g.matrix, np.asarray(g.origin)
    if _is_pyvista(mesh_or_points, "DataSet"):
        out = mesh_or_points.copy()
        out.points = (np.asarray(out.points, float) - t) @ R
        return out
    return (np.asarray(mesh_or_points, float) - t) @ R


# --------------------------------------------------------------------------
# new images written in place
# --------------------------------------------------------------------------


_PIXEL_IDS = {
    np.int8: sitk.sitkInt8,
    np.uint8: sitk.sitkUInt8,
    np.int16: sitk.sitkInt16,
    np.uint16: sitk.sitkUInt16,
    np.int32: sitk.sitkInt32,
    np.uint32: sitk.sitkUInt32,
    np.int64: sitk.sitkInt64,
    np.uint64: sitk.sitkUInt64,
    np.float32: sitk.sitkFloat32,
    np.float64: sitk.sitkFloat64,
}


class _ImageBuffer:
    """The voxel buffer of a SimpleITK image as numpy sees it (writable).

    Every array made from it keeps it, and with it the image, alive: numpy
    holds it as the array's ``base``.
    """

    def __init__(self, image: sitk.Image, dtype: np.dtype):
        readonly = sitk.GetArrayViewFromImage(image)  # also makes the buffer the image's own
        self.image = image
        self.__array_interface__ = {
            "version": 3,
            "shape": readonly.shape,
            "typestr": dtype.str,
            "data": (readonly.__array_interface__["data"][0], False),
        }


def new_image(grid: Geometry | sitk.Image, dtype) -> tuple[sitk.Image, np.ndarray]:
    """A new zero-filled image and a writable [z, y, x] view of its own voxels.

    Write the voxels straight into the image instead of building a numpy
    array and copying it with :func:`array_to_image`: that saves the copy and
    a second buffer of the image's size.

    Parameters
    ----------
    grid : Geometry or SimpleITK.Image
        Size, spacing, origin and direction (x, y, z, mm) of the new image; an
        image lends its grid only (not its voxels, pixel type or metadata).
    dtype : numpy dtype
        Voxel type: ``int8`` ... ``uint64``, ``float32`` or ``float64``.

    Returns
    -------
    image : SimpleITK.Image
        Size ``grid.size`` (x, y, z), all voxels 0.
    voxels : ndarray, shape (nz, ny, nx)
        Writable, C-contiguous view of ``image``'s buffer: what is written
        here is in ``image``. The view holds a reference to ``image``, so the
        buffer stays valid as long as the view (or any array made from it)
        exists, even when ``image`` itself is no longer referenced.

    Raises
    ------
    ParameterError
        A dtype SimpleITK has no scalar pixel type for, or a grid that is not
        3-D, has a size or spacing that is not positive, or a direction that
        is not orthonormal.

    Notes
    -----
    Fill the view, then drop it before the image goes on. The view points at
    the buffer the image has now; SimpleITK shares buffers between copies
    (``sitk.Image(image)``) and gives an image a new buffer when one of them
    is changed, after which writes through the view would show in the wrong
    image, or in none.

    Examples
    --------
    >>> import numpy as np
    >>> grid = Geometry(size=(4, 3, 2), spacing=(0.5, 0.5, 1.25), origin=(0.0, 0.0, 0.0),
    ...                 direction=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))
    >>> img, voxels = new_image(grid, np.int16)
    >>> voxels.shape
    (2, 3, 4)
    >>> voxels[1, 2, 3] = 1000  # z = 1, y = 2, x = 3
    >>> del voxels
    >>> img[3, 2, 1], img.GetSpacing()
    (1000, (0.5, 0.5, 1.25))
    """
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt is None or dt.type not in _PIXEL_IDS:
        names = ", ".join(np.dtype(t).name for t in _PIXEL_IDS)
        raise ParameterError(
            f"dtype {dtype!r} has no SimpleITK scalar pixel type; use one of {names} "
            "(np.uint8 for masks and label maps)"
        )
    dt = np.dtype(dt.type)  # native byte order, as SimpleITK stores voxels
    g = grid if isinstance(grid, Geometry) else geometry(grid)
    size = tuple(int(n) for n in g.size)
    if len(size) != 3 or min(size) < 1:
        raise ParameterError(f"grid size must be three positive (x, y, z) voxel counts, got {g.size}")
    spacing = tuple(float(s) for s in g.spacing)
    if len(spacing) != 3 or min(spacing) <= 0 or not np.all(np.isfinite(spacing)):
        raise ParameterError(f"grid spacing must be three positive (x, y, z) values in mm, got {g.spacing}")
    image = sitk.Image(size, _PIXEL_IDS[dt.type])
    image.SetSpacing(spacing)
    image.SetOrigin(tuple(float(o) for o in g.origin))
    image.SetDirection(_direction_tuple(g.direction))
    return image, np.asarray(_ImageBuffer(image, dt))
