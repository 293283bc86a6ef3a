"""One parameter model: a stage widget's get_params()/to_toml() run the same stage through the Pipeline and `ctkit run`.

For each stage widget: tune a value, export its TOML, run ``ctkit run`` with it on the same
phantom and compare the pipeline's output with the widget's result (labels voxel for voxel,
surface points, the mesh's quality counts, the moduli).
"""

import base64
import re

import numpy as np
import pytest
import pyvista as pv

from ctkit import data
from ctkit.cli import main
from ctkit.convert import image_to_array
from ctkit.io import read_volume, write_volume
from ctkit.mesh import check_mesh
from ctkit.pipeline import Pipeline, params_from_toml
from widgets._base.params import nest
from widgets.material import MaterialWidget
from widgets.mesh import MeshWidget
from widgets.snake import SnakeWidget
from widgets.surface import SurfaceWidget
from widgets.threshold import ThresholdWidget

from ._helpers import control, has_class

pv.OFF_SCREEN = True


@pytest.fixture(scope="module")
def ct_file(tmp_path_factory):
    ph = data.sphere(radius_mm=6.0, size=(20, 20, 20), spacing=(1.0, 1.0, 1.0))
    path = tmp_path_factory.mktemp("ct") / "ct.nrrd"
    write_volume(ph.image, path)
    return path


@pytest.fixture
def mesh_cache(tmp_path, monkeypatch):
    """fTetWild's cache on (in this test's folder): the widget and `ctkit run` then get the same mesh."""
    monkeypatch.setenv("CTKIT_MESH_CACHE", "1")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def ctkit_run(widget, ct_file, out) -> None:
    """`ctkit run` with the widget's TOML file (the compression test off, to keep it short)."""
    text = widget.to_toml()
    assert params_from_toml(text) == params_from_toml(Pipeline(params=nest(widget.get_params())).to_toml())
    config = out.parent / f"{out.name}.toml"
    config.write_text(text.replace("[fe]\n", "[fe]\nenabled = false\n"), encoding="utf-8")
    assert main(["run", str(config), "--input", str(ct_file), "--out", str(out), "-q"]) == 0


def test_threshold_widget_labels_as_ctkit_run(ct_file, tmp_path, capsys):
    w = ThresholdWidget(read_volume(ct_file))
    try:
        w.set_params(lower=300)
        link = w.download_link()
        assert has_class(link, "ctkit-params-download") and "ctkit-threshold.toml" in link.value
        payload = re.search(r"base64,([A-Za-z0-9+/=]+)", link.value).group(1)
        assert base64.b64decode(payload).decode("utf-8") == w.to_toml()
        ctkit_run(w, ct_file, tmp_path / "run")
        capsys.readouterr()
        got = image_to_array(read_volume(tmp_path / "run" / "labels.nrrd"))
        assert np.array_equal(got > 0, image_to_array(w.result) > 0)
        assert 0 < int((got > 0).sum()) < got.size
    finally:
        w.close()


def test_surface_widget_surface_as_ctkit_run(ct_file, tmp_path, capsys):
    pl = Pipeline(ct_file)
    pl.run(until="edit")
    w = SurfaceWidget(pl.outputs()["labels"], label=1, method="taubin", n_iter=15, relaxation_factor=0.5,
                      pass_band=0.1, reduction=40, view_size=(80, 60), distances=False)
    try:
        w.set_params(surface__target_reduction=0.5)  # tuned under the pipeline's name (a fraction)
        assert w.get_view()["reduction"] == 50
        ctkit_run(w, ct_file, tmp_path / "run")
        capsys.readouterr()
        got = pv.read(tmp_path / "run" / "surface.vtp")
        want = w.result
        assert (got.n_points, got.n_cells) == (want.n_points, want.n_cells)
        np.testing.assert_allclose(np.asarray(got.points), np.asarray(want.points), atol=1e-4)
    finally:
        w.close()


def test_mesh_widget_mesh_as_ctkit_run(ct_file, tmp_path, capsys, mesh_cache):
    pl = Pipeline(ct_file)
    pl.run(until="surface")
    w = MeshWidget(pl.outputs()["surface"], view_size=(80, 60))
    try:
        w.set_params(mesh__edge_length=2.5)
        w.run(blocking=True)
        ctkit_run(w, ct_file, tmp_path / "run")
        capsys.readouterr()
        got = pv.read(tmp_path / "run" / "mesh.vtu")
        assert got.n_cells == w.result.n_cells and got.n_points == w.result.n_points
        assert check_mesh(got).table() == w.report.table()
    finally:
        w.close()


def test_material_widget_moduli_as_ctkit_run(ct_file, tmp_path, capsys, mesh_cache):
    pl = Pipeline(ct_file)
    pl.run(until="mesh")
    w = MaterialWidget(pl.outputs()["mesh"], pl.outputs()["volume"], view_size=(80, 60))
    try:
        w.set_params(material__law="keller1994_femur", material__n_bins=3, material__slope=0.0009)
        assert w.get_view()["calibration"] == "linear"
        want = np.asarray(w.result.cell_data["E"])
        assert len(np.unique(want)) == 3
        pl.set_params(**w.get_params()).run(until="material")  # in the pipeline: the same moduli
        np.testing.assert_allclose(np.asarray(pl.outputs()["mesh"].cell_data["E"]), want)
        ctkit_run(w, ct_file, tmp_path / "run")
        capsys.readouterr()
        got = pv.read(tmp_path / "run" / "mesh.vtu")
        np.testing.assert_allclose(np.sort(np.asarray(got.cell_data["E"])), np.sort(want), rtol=1e-6)
        control(w, "ctkit-material-per-element").value = True  # one modulus per element: n_bins None, gap 0
        assert w.get_params()["material__n_bins"] is None and len(np.unique(w.result.cell_data["E"])) > 3
        pl.set_params(**w.get_params()).run(until="material")
        np.testing.assert_allclose(np.asarray(pl.outputs()["mesh"].cell_data["E"]), w.result.cell_data["E"])
    finally:
        w.close()


def test_snake_widget_labels_as_ctkit_run(ct_file, tmp_path, capsys):
    ct = read_volume(ct_file)
    centre = [float(v) for v in ct.TransformContinuousIndexToPhysicalPoint([(n - 1) / 2 for n in ct.GetSize()])]
    w = SnakeWidget(ct, lower=500, upper=3000, seeds=[(tuple(centre), 2.0)], n_iter=150, view_size=(80, 80),
                    canvas_px=80)
    try:
        w.set_params(segment__curvature_weight=0.3)
        w.run(blocking=True)
        ctkit_run(w, ct_file, tmp_path / "run")
        capsys.readouterr()
        got = image_to_array(read_volume(tmp_path / "run" / "labels.nrrd"))
        want = image_to_array(w.result)
        assert np.array_equal(got, want) and want.sum() > 100
    finally:
        w.close()


def test_one_default_per_parameter():
    """The widgets' defaults are the pipeline's; where the pipeline differs from a library default it is a named
    preset (the surface recipe "pipeline", the mesh preset "fast")."""
    import inspect

    from ctkit.mesh import PRESETS as MESH_PRESETS
    from ctkit.pipeline import PARAMS, adjust_recipe, default_params
    from ctkit.surface import PRESETS as SURFACE_PRESETS

    assert adjust_recipe(default_params()["surface"]) == list(SURFACE_PRESETS["pipeline"])
    surf = SurfaceWidget(pv.Icosphere(radius=5.0, nsub=2), view_size=(80, 60), distances=False)
    try:  # the surface widget starts at the pipeline's decimation and final smoothing, a named preset
        assert surf.recipe == list(SURFACE_PRESETS["widget"]) == list(SURFACE_PRESETS["pipeline"])[2:]
    finally:
        surf.close()
    assert PARAMS["mesh"]["quality"].default in MESH_PRESETS
    seg, fe = PARAMS["segment"], PARAMS["fe"]
    snake = inspect.signature(SnakeWidget).parameters
    for name in ("lower", "upper", "smoothness", "curvature_weight", "propagation_weight", "n_iter"):
        assert snake[name].default == seg[name].default, name
    # the library's bone recipe (the compact-bone shell) differs from the pipeline's snake: by name
    from ctkit.segment import BoneRecipe

    piped = BoneRecipe.preset("pipeline")
    for name in ("lower", "upper", "smoothness", "curvature_weight", "propagation_weight", "n_iter", "largest"):
        assert getattr(piped, name) == seg[name].default, name
    assert (piped.close_mm or 0.0) == seg["close_mm"].default and (piped.fill or "none") == seg["fill"].default
    assert BoneRecipe.preset() == BoneRecipe() and BoneRecipe().lower != piped.lower
    thr = inspect.signature(ThresholdWidget).parameters
    assert (thr["lower"].default, thr["upper"].default) == (seg["lower"].default, seg["upper"].default)
    mat = inspect.signature(MaterialWidget).parameters
    assert (mat["strain"].default, mat["slab_mm"].default, mat["supports"].default) == \
        (fe["strain"].default, fe["band_mm"].default, fe["supports"].default)
    assert (mat["law"].default, mat["method"].default, mat["slope"].default, mat["intercept"].default,
            mat["density"].default, mat["n_bins"].default) == tuple(
        PARAMS["material"][k].default for k in ("law", "method", "slope", "intercept", "density", "n_bins"))
    mesh = inspect.signature(MeshWidget).parameters
    assert (mesh["quality"].default, mesh["engine"].default) == \
        (PARAMS["mesh"]["quality"].default, PARAMS["mesh"]["engine"].default)


def test_old_keys_of_get_params_say_where_they_went(ct_file):
    w = ThresholdWidget(read_volume(ct_file))
    try:
        p = w.get_params()
        assert p == dict(p) and "lower" not in p
        with pytest.raises(KeyError, match="use 'segment__lower'"):
            p["lower"]
        with pytest.raises(KeyError, match=r"get_view\(\)\['plane'\]"):
            p["plane"]
        with pytest.raises(KeyError, match="nothing"):
            p["nothing"]
    finally:
        w.close()
    m = MeshWidget(pv.Icosphere(radius=5.0, nsub=1), view_size=(80, 60))
    try:
        with pytest.raises(KeyError, match="use 'mesh__quality'"):
            m.get_params()["quality"]
    finally:
        m.close()


def test_edit_widget_log_as_ctkit_run(ct_file, tmp_path, capsys):
    from ctkit.errors import ParameterError
    from widgets.edit import EditWidget

    ct = read_volume(ct_file)
    w = EditWidget(ct)
    try:
        w.set_params(brush="ball")
        w.paint((9.0, 9.0, 9.0), radius_mm=4.0, label=1)
        w.erase((12.0, 9.0, 9.0), radius_mm=2.0)  # a notch
        config = tmp_path / "edit.toml"
        config.write_text(w.to_toml(tmp_path / "edits.json").replace("[fe]\n", "[fe]\nenabled = false\n"),
                          encoding="utf-8")
        assert (tmp_path / "edits.json").is_file()
        assert main(["run", str(config), "--input", str(ct_file), "--out", str(tmp_path / "run"), "-q"]) == 0
        capsys.readouterr()
        got = image_to_array(read_volume(tmp_path / "run" / "labels.nrrd"))
        assert np.array_equal(got, image_to_array(w.result)) and (got == 1).sum() > 50
    finally:
        w.close()
    started = EditWidget(ct, w.result)
    try:
        with pytest.raises(ParameterError, match="label image"):
            started.pipeline_params(tmp_path / "no.json")
    finally:
        started.close()
