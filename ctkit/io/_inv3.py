"""InVesalius 3 projects (``.inv3``): the CT, its masks and its surfaces.

An ``.inv3`` file is a gzipped tar holding ``main.plist`` (spacing,
orientation, the shape and dtype of ``matrix.dat``), ``matrix.dat`` (raw int16
HU, C order [z, y, x]), ``mask_N.plist``/``mask_N.dat`` (uint8, one voxel of
padding before each axis, 255 inside) and ``surface_N.plist``/``surface_N.vtp``.

ctkit returns the volume and masks in the world frame InVesalius stores its
surfaces in: x = i * sx, y = -j * sy, z = k * sz (origin 0, direction
diag(1, -1, 1)), so that the surfaces overlay the volume as they are.
InVesalius reverses the rows of every axial DICOM slice when it imports a
series (VTK draws row 0 at the bottom; its ``dcm2memmap``), so that its j
axis runs from the back of the head towards the face: anterior, -y in
SimpleITK's LPS frame. On the sample head CT the headrest lies at the lowest
j (0-110, behind the head) and the face and teeth at j = 180-230; k runs
from the upper teeth up to the vertex (+z, superior). The i axis is the DICOM columns', which InVesalius keeps:
the patient's left (+x) for a standard axial acquisition (the project does
not record the scanner's orientation, so this is what can be known). A
viewer that follows the direction matrix then shows the face at the top of
the axial view, the patient's right on the left of the screen.
"""

from __future__ import annotations

import gzip
import os
import plistlib
import tarfile
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import SimpleITK as sitk

from ..convert import array_to_image
from ..errors import InputError
from ._checks import check_spacing_values
from ._meta import clean_metadata

if TYPE_CHECKING:  # pyvista loads only when a project holds surfaces
    import pyvista as pv

_AXIAL = 1  # InVesalius' orientation code for axial acquisitions

#: Direction matrix of an axial InVesalius project's volume (row major): its j axis runs to anterior (-y).
INV3_DIRECTION = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Inv3Project:
    """What an InVesalius project holds, in one world frame (mm).

    Attributes
    ----------
    volume : SimpleITK.Image
        int16 HU.
    masks : dict of str to SimpleITK.Image
        uint8 label images (1 inside) on the volume's grid, by mask name.
    mask_thresholds : dict of str to (int, int)
        The HU threshold range InVesalius stored with each mask.
    surfaces : dict of str to pyvista.PolyData
        Triangle surfaces, by surface name, in the volume's world frame.
    surface_volumes_mm3 : dict of str to float
        The enclosed volume InVesalius stored with each surface.
    window : (float, float)
        Stored display window (width, level) in HU.
    """

    volume: sitk.Image
    masks: dict[str, sitk.Image] = field(default_factory=dict)
    mask_thresholds: dict[str, tuple[int, int]] = field(default_factory=dict)
    surfaces: dict[str, pv.PolyData] = field(default_factory=dict)
    surface_volumes_mm3: dict[str, float] = field(default_factory=dict)
    window: tuple[float, float] | None = None


def _plist(tar: tarfile.TarFile, members: dict[str, tarfile.TarInfo], name: str, path: Path) -> dict:
    if name not in members:
        raise InputError(f"{path}: the project has no {name}; is it an InVesalius 3 project?")
    try:
        return plistlib.load(tar.extractfile(members[name]))  # type: ignore[arg-type]
    except Exception:
        raise InputError(f"{path}: {name} is not a readable property list; the project is damaged") from None


def _raw(tar, members, name, path, dtype, shape) -> np.ndarray:
    if name not in members:
        raise InputError(f"{path}: the project refers to {name}, which it does not contain")
    data = tar.extractfile(members[name]).read()
    expected = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if len(data) != expected:
        raise InputError(
            f"{path}: {name} holds {len(data)} bytes, but shape {tuple(shape)} of {np.dtype(dtype).name} "
            f"needs {expected}; the project is truncated or damaged"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _read_polydata(path: Path) -> pv.PolyData:
    import pyvista as pv  # loaded only for a project with surfaces

    return pv.read(path)


def _triangles_only(mesh: pv.PolyData) -> pv.PolyData:
    """The surface's points and triangles (InVesalius' stored normals and id arrays left behind)."""
    import pyvista as pv

    tri = mesh.triangulate().clean()
    out = pv.PolyData()
    out.points = np.array(tri.points, dtype=np.float64)
    faces = tri.regular_faces
    out.faces = np.column_stack([np.full(len(faces), 3), faces]).ravel()
    return out


def read_inv3(path: str | os.PathLike) -> Inv3Project:
    """Read an InVesalius 3 project: the CT in HU, its masks and its surfaces.

    Parameters
    ----------
    path : path
        The ``.inv3`` file.

    Returns
    -------
    Inv3Project

    Examples
    --------
    >>> from ctkit import data
    >>> project = read_inv3(data.cranium_path())  # doctest: +SKIP
    >>> project.volume.GetSize()  # doctest: +SKIP
    (256, 256, 108)
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    try:
        tar = tarfile.open(p, "r:*")
    except (tarfile.TarError, OSError):
        raise InputError(f"{p}: not an InVesalius project (expected a gzipped tar archive)") from None
    try:
        with tar:
            project = _read_project(tar, p)
            _read_to_end(tar)
    except EOFError:
        raise InputError(
            f"{p}: the project archive is truncated (its compressed stream ends early); copy it again"
        ) from None
    except (tarfile.TarError, zlib.error, OSError) as err:
        why = "the CRC-32 check failed" if "CRC" in str(err) else "its compressed data or tar structure are invalid"
        raise InputError(f"{p}: the project archive is damaged ({why}); copy it again") from None
    return project


def _read_to_end(tar: tarfile.TarFile) -> None:
    """Read the compressed stream to its end, so that gzip checks its CRC-32 and length."""
    fileobj = tar.fileobj
    if isinstance(fileobj, gzip.GzipFile):
        while fileobj.read(1 << 20):
            pass


def _read_project(tar: tarfile.TarFile, p: Path) -> Inv3Project:
    members = {Path(m.name).name: m for m in tar.getmembers() if m.isfile()}
    main = _plist(tar, members, "main.plist", p)
    try:
        mat = main["matrix"]
        shape = tuple(int(s) for s in mat["shape"])  # (z, y, x)
        dtype = np.dtype(mat["dtype"])
        sx, sy, sz = (float(s) for s in main["spacing"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{p}: main.plist lacks the matrix shape, dtype or spacing; the project is damaged") from None
    check_spacing_values([sx, sy, sz], what=str(p), field="the spacing in main.plist",
                         remedy="the project is damaged: save it again from InVesalius")
    orientation = int(main.get("orientation", _AXIAL))
    if orientation != _AXIAL:
        raise InputError(
            f"{p}: stored in InVesalius orientation {orientation} (not axial); ctkit reads axial "
            "projects only. Export the volume from InVesalius as NIfTI or DICOM instead"
        )
    arr = _raw(tar, members, mat["filename"], p, dtype, shape)
    volume = array_to_image(arr.astype(np.int16), spacing=(sx, sy, sz), direction=INV3_DIRECTION)
    clean_metadata(volume, {"Modality": main.get("modality")}, source="invesalius")

    masks, thresholds = {}, {}
    for key in sorted(main.get("masks", {}), key=int):
        mp = _plist(tar, members, main["masks"][key], p)
        mshape = tuple(int(s) for s in mp["mask_shape"])
        m = _raw(tar, members, mp["mask_file"], p, np.uint8, mshape)[1:, 1:, 1:]
        if m.shape != shape:
            raise InputError(f"{p}: mask {mp.get('name', key)!r} has shape {m.shape}, volume {shape}")
        name = str(mp.get("name", f"mask {key}"))
        masks[name] = array_to_image((m > 127).astype(np.uint8), reference=volume)
        if "threshold_range" in mp:
            lo, hi = mp["threshold_range"]
            thresholds[name] = (int(lo), int(hi))

    surfaces, surface_volumes = {}, {}
    with tempfile.TemporaryDirectory(prefix="ctkit-inv3-") as tmp:
        for key in sorted(main.get("surfaces", {}), key=int):
            sp = _plist(tar, members, main["surfaces"][key], p)
            vtp = sp.get("polydata")
            if vtp not in members:
                raise InputError(f"{p}: surface {key} refers to {vtp}, which the project does not contain")
            out = Path(tmp) / f"surface_{int(key)}.vtp"
            out.write_bytes(tar.extractfile(members[vtp]).read())
            try:
                mesh = _read_polydata(out)
            except Exception:
                raise InputError(f"{p}: {vtp} is not a readable VTK PolyData file") from None
            mesh = _triangles_only(mesh)  # in the volume's world frame already, facing outward
            name = str(sp.get("name", f"surface {key}"))
            surfaces[name] = mesh
            if "volume" in sp:
                surface_volumes[name] = float(sp["volume"])
    window = None
    if "window_width" in main and "window_level" in main:
        window = (float(main["window_width"]), float(main["window_level"]))
    return Inv3Project(volume, masks, thresholds, surfaces, surface_volumes, window)
