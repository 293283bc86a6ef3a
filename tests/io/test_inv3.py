"""The InVesalius project reader, on the real sample head CT and on damaged copies."""

import gzip
import io
import tarfile

import numpy as np
import pytest
import SimpleITK as sitk

from ctkit import read_volume, render
from ctkit.errors import InputError
from ctkit.io import read_inv3

pytestmark = pytest.mark.cranium


def test_cranium_volume(cranium_project):
    v = cranium_project.volume
    assert v.GetSize() == (256, 256, 108)
    np.testing.assert_allclose(v.GetSpacing(), (0.9570312, 0.9570312, 1.5))
    assert v.GetPixelID() == sitk.sitkInt16
    a = sitk.GetArrayViewFromImage(v)
    assert a.min() == -1024 and a.max() == 2986
    assert v.GetMetaData("Modality") == "CT"


def test_the_face_is_anterior_and_the_vertex_superior(cranium_project):
    """InVesalius' j axis runs towards the face: the direction says so (-y is anterior in LPS)."""
    v = cranium_project.volume
    assert v.GetDirection() == (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0) and v.GetOrigin() == (0.0, 0.0, 0.0)
    a = sitk.GetArrayViewFromImage(v)
    teeth = np.argwhere(a[:8] > 1800)  # enamel in the lowest slices: the upper teeth, (k, j, i)
    bone = np.argwhere(a > 300)
    world = lambda kji: np.array([v.TransformContinuousIndexToPhysicalPoint(q[::-1].astype(float).tolist())
                                  for q in kji[:: max(1, len(kji) // 400)]])
    assert world(teeth)[:, 1].mean() < world(bone)[:, 1].mean() - 40  # the teeth lie 4+ cm anterior of the bone
    assert bone[:, 0].max() > 100 and teeth[:, 0].max() < 8  # the skull reaches the top slices: k is superior
    mask = next(iter(cranium_project.masks.values()))
    assert mask.GetDirection() == v.GetDirection() and mask.GetOrigin() == v.GetOrigin()
    # drawn in radiological orientation: the teeth in the upper half of the axial picture, A at the top
    pic = render.slice_planes(v, index=(128, 128, 2))["axial"][0]
    assert np.nonzero((pic > 1800).any(axis=1))[0].mean() < 0.5 * pic.shape[0]
    assert render.orientation_labels(v.GetDirection(), "axial") == {"left": "R", "right": "L", "top": "A",
                                                                    "bottom": "P"}


def test_stored_bone_mask_is_exactly_the_226_3071_threshold(cranium_project):
    a = sitk.GetArrayFromImage(cranium_project.volume)
    (name, mask), = [(n, m) for n, m in cranium_project.masks.items()
                     if cranium_project.mask_thresholds[n] == (226, 3071)]
    m = sitk.GetArrayFromImage(mask).astype(bool)
    np.testing.assert_array_equal(m, (a >= 226) & (a <= 3071))
    assert m.sum() == 475759


def test_stored_surfaces_lie_on_the_bone_boundary_and_face_outward(cranium_project):
    v = cranium_project.volume
    a = sitk.GetArrayFromImage(v)
    for name, surf in cranium_project.surfaces.items():
        f, p = surf.regular_faces, np.asarray(surf.points, float)
        signed = np.einsum("ij,ij->i", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]])).sum() / 6
        assert signed == pytest.approx(cranium_project.surface_volumes_mm3[name], rel=0.01)
    bone = cranium_project.surfaces["Superfície 1"]
    idx = np.array([v.TransformPhysicalPointToIndex(tuple(map(float, q))) for q in bone.points[::97]])
    hu = a[idx[:, 2], idx[:, 1], idx[:, 0]]
    assert 100 < np.median(hu) < 400  # the iso-surface sits at the 226 HU boundary


def test_read_volume_dispatches_inv3(cranium_file):
    assert read_volume(cranium_file).GetSize() == (256, 256, 108)


def _rewrite(src, dst, *, drop=(), truncate=()):
    with tarfile.open(src) as tin, tarfile.open(dst, "w:gz") as tout:
        for m in tin.getmembers():
            if not m.isfile() or any(m.name.endswith(d) for d in drop):
                continue
            data = tin.extractfile(m).read()
            if any(m.name.endswith(t) for t in truncate):
                data = data[: len(data) // 2]
            info = tarfile.TarInfo(m.name)
            info.size = len(data)
            tout.addfile(info, io.BytesIO(data))


def test_damaged_projects_are_refused_clearly(tmp_path, cranium_file):
    cut = tmp_path / "cut.inv3"
    _rewrite(cranium_file, cut, truncate=("matrix.dat",))
    with pytest.raises(InputError, match=r"cut\.inv3.*matrix\.dat.*truncated"):
        read_inv3(cut)
    nomain = tmp_path / "nomain.inv3"
    _rewrite(cranium_file, nomain, drop=("main.plist",))
    with pytest.raises(InputError, match="main.plist"):
        read_inv3(nomain)
    junk = tmp_path / "junk.inv3"
    junk.write_bytes(gzip.compress(b"not a tar"))
    with pytest.raises(InputError, match="not an InVesalius project"):
        read_inv3(junk)
