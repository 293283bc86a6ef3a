"""VolumeViewer: parameters, overlay and the static PNG it offers exported notebooks."""

import base64
import io

import numpy as np
import pytest

from ctkit.convert import array_to_image
from ctkit.errors import ParameterError
from widgets import VolumeViewer

from ._helpers import control, controls, mime, mouse


def volume():
    arr = np.full((10, 20, 30), -1000, np.int16)
    arr[:, 5:15, 10:20] = 1000
    return array_to_image(arr, spacing=(0.5, 0.5, 2.0))


def test_params_round_trip_and_bounds():
    v = VolumeViewer(volume())
    assert v.get_params()["index"] == 5  # middle axial slice
    v.set_params(plane="sagittal", window=(40, 400))
    p = v.get_params()
    assert p["plane"] == "sagittal" and p["index"] == 15 and p["window"] == (40.0, 400.0)
    with pytest.raises(ParameterError, match="outside 0..29"):
        v.set_params(index=30)
    with pytest.raises(ParameterError, match="window"):
        v.set_params(window="nope")


def test_png_shows_the_slice_with_square_mm_pixels():
    from PIL import Image

    v = VolumeViewer(volume(), plane="coronal", window=(0, 2000))
    im = Image.open(io.BytesIO(v.png()))
    # coronal plane: 30 columns x 0.5 mm = 15 mm wide, 10 rows x 2 mm = 20 mm high
    assert im.size[1] > im.size[0]
    g = np.asarray(im.convert("L"))
    assert g.max() == 255 and g.min() == 0
    bundle = mime(v)
    assert base64.b64decode(bundle["image/png"])[:4] == b"\x89PNG"


def test_label_overlay_on_the_same_grid_only():
    img = volume()
    lab = array_to_image((np.asarray(__import__("SimpleITK").GetArrayFromImage(img)) > 0).astype(np.uint8),
                         reference=img)
    v = VolumeViewer(img, labels=lab)
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(v.png())).convert("RGB")).astype(int)
    assert (np.abs(rgb[..., 0] - rgb[..., 2]) > 30).any()  # coloured pixels where the label is
    with pytest.raises(ParameterError, match="grid"):
        v.set_labels(array_to_image(np.zeros((2, 2, 2), np.uint8)))


def _send(v: VolumeViewer, typ: str, row: float, col: float, step: float = 0) -> None:
    """A mouse message as the slice canvas's front end sends it, over pixel (row, col) of the slice."""
    mouse(v, "ctkit-viewer-canvas", typ, row, col, buttons=0, step=step if typ == "scroll" else None)


def test_readout_under_the_mouse_names_the_voxel_its_hu_and_label():
    k, j, i = np.mgrid[0:10, 0:20, 0:30]
    arr = (i + 30 * j + 600 * k - 1000).astype(np.int16)  # every voxel's HU says where it is
    img = array_to_image(arr, spacing=(0.5, 0.5, 2.0), origin=(10.0, 20.0, 30.0))
    lab = array_to_image((i >= 15).astype(np.uint8) * 3, reference=img)
    v = VolumeViewer(img, labels=lab, canvas_px=200)
    try:
        assert len(controls(v, "ctkit-viewer-canvas")) == 1 and v.cursor is None
        _send(v, "motion_notify", 7, 21)  # axial slice 5: row = j, col = i
        assert v.cursor == {"ijk": (21, 7, 5), "world_mm": (20.5, 23.5, 40.0), "HU": 21 + 210 + 3000 - 1000,
                            "label": 3}
        readout = control(v, "ctkit-viewer-readout").value
        assert "2231 HU" in readout and "label 3" in readout
        _send(v, "scroll", 7, 21, step=1)  # the wheel steps to slice 6, the read-out follows
        assert v.get_params()["index"] == 6 and v.cursor["ijk"] == (21, 7, 6) and v.cursor["HU"] == 2831
        v.set_params(plane="coronal", index=4)  # row 0 is the top (last z) slice
        _send(v, "motion_notify", 0, 2)
        assert v.cursor["ijk"] == (2, 4, 9) and v.cursor["label"] == 0
        _send(v, "motion_notify", 500, 500)  # off the picture
        assert v.cursor is None and control(v, "ctkit-viewer-readout").value == ""
    finally:
        v.close()


def test_readout_can_be_turned_off_for_a_plain_picture():
    v = VolumeViewer(volume(), readout=False)
    assert controls(v, "ctkit-viewer-canvas") == [] and control(v, "ctkit-viewer-image").value[:4] == b"\x89PNG"
    v.set_params(index=2)
    assert v.get_params()["index"] == 2
    v.close()
