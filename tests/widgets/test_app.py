"""PipelineApp: controls generated from the parameter specs, parameters, cached re-runs, errors, previews."""

import base64
import io

import ipywidgets as ipw
import numpy as np
import pytest
import pyvista

from ctkit import data, mesh as ctmesh, segment, surface
from ctkit.errors import CTKitError, InputError, ParameterError
from ctkit.material import LAWS
from ctkit.pipeline import PARAMS, STAGES, Pipeline
from widgets.app import STAGE_STEPS, PipelineApp

from ._helpers import control, controls, has_class, mime

pyvista.OFF_SCREEN = True

#: Small and quick: the whole pipeline (fTetWild included) runs in a few seconds.
MESH = {"mesh__edge_length": 4.0, "mesh__epsilon": 0.4}


@pytest.fixture(scope="module")
def ct():
    return data.vertebra(size=(80, 72, 28), spacing=(1.5, 1.5, 1.5), noise_hu=0.0).image


@pytest.fixture
def app(ct):
    a = PipelineApp(ct, **MESH)
    yield a
    a.close()


def counting(monkeypatch, module, name):
    calls = []
    original = getattr(module, name)

    def wrapper(*a, **k):
        calls.append(1)
        return original(*a, **k)

    monkeypatch.setattr(module, name, wrapper)
    return calls


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def changed(a: bytes, b: bytes) -> float:
    pa, pb = pixels(a), pixels(b)
    if pa.shape != pb.shape:
        return 1.0
    return float((np.abs(pa - pb).max(axis=2) > 24).mean())


def drawn(png: bytes) -> float:
    """Share of the picture that is not the white background."""
    return float((pixels(png).min(axis=2) < 230).mean())


def field(app, key: str):
    """The control of the parameter ``key`` (``stage__name``), found by its CSS class."""
    return control(app, "ctkit-app-" + key.replace("__", "-").replace("_", "-"))


def status(app, stage: str) -> str:
    """What the stage's status line says."""
    return control(app, f"ctkit-app-{stage}-status").value


def error(app) -> str:
    """What the app's error line says."""
    return control(app, "ctkit-app-error").value


def sources(app, steps):
    return [app.pipeline.results[s].source for s in steps]


# --------------------------------------------------------------------------- controls and parameters


def test_one_tab_and_one_control_per_parameter_from_the_specs(app):
    tabs = control(app, "ctkit-app-tabs")
    assert tabs.titles == STAGES and len(tabs.children) == len(STAGES)
    keys = [f"{s}__{k}" for s in STAGES for k in PARAMS[s]]
    assert len(controls(app, "ctkit-app-param")) == len(keys)
    assert all(has_class(field(app, k), "ctkit-app-param") for k in keys)
    kinds = {k: type(field(app, k)) for k in keys}
    assert kinds["surface__target_reduction"] is ipw.FloatSlider  # closed range [0, 0.999]
    assert kinds["segment__lower"] is ipw.FloatText
    assert kinds["surface__pass_band"] is ipw.FloatText  # (0, 2]: checked by the pipeline, not clamped
    assert kinds["surface__smooth_iter"] is ipw.IntText
    assert kinds["segment__largest"] is ipw.Checkbox
    assert kinds["resample__method"] is ipw.Dropdown
    assert kinds["mesh__edge_length"] is ipw.Text  # None allowed: empty text
    assert kinds["segment__seeds"] is ipw.Textarea
    assert tuple(field(app, "material__law").options) == tuple(LAWS)
    assert field(app, "mesh__edge_length").value == "4.0"
    assert field(app, "mesh__target_elements").value == ""
    w = field(app, "surface__target_reduction")
    assert has_class(w, "ctkit-app-param") and has_class(w, "ctkit-app-surface-target-reduction")
    assert w.tooltip == PARAMS["surface"]["target_reduction"].help
    assert all(has_class(control(app, f"ctkit-app-run-{s}"), "ctkit-app-run") for s in STAGES)
    # every step of the pipeline belongs to one stage's tab
    assert [st for s in STAGES for st in STAGE_STEPS[s]] == list(app.pipeline.step_keys())


def test_params_round_trip_through_the_app_the_controls_and_toml(app, ct):
    app.set_params(segment__lower=250.0, surface__target_reduction=0.6, mesh__target_elements=3000,
                   segment__seeds=[[1.0, 2.0, 3.0, 4.0]], fe__axis="x", segment__largest=False)
    p = app.get_params()
    assert p == app.pipeline.get_params()
    assert (p["segment__lower"], p["surface__target_reduction"], p["mesh__target_elements"]) == (250.0, 0.6, 3000)
    assert field(app, "segment__lower").value == 250.0 and field(app, "surface__target_reduction").value == 0.6
    assert field(app, "mesh__target_elements").value == "3000"
    assert field(app, "segment__seeds").value == "1.0, 2.0, 3.0, 4.0"
    assert field(app, "fe__axis").value == "x" and field(app, "segment__largest").value is False
    other = PipelineApp(Pipeline(ct))
    try:
        other.set_params(**p)
        assert other.get_params() == p
        assert other.to_toml() == app.to_toml() == app.pipeline.to_toml()
        other.load_toml(Pipeline().to_toml())  # back to the defaults
        assert other.get_params() == Pipeline().get_params()
        assert field(other, "mesh__target_elements").value == ""
    finally:
        other.close()
    # export button: the text area and the download link carry the TOML
    control(app, "ctkit-app-export").click()
    assert control(app, "ctkit-app-toml").value == app.to_toml()
    b64 = control(app, "ctkit-app-download").value.split("base64,")[1].split("'")[0]
    assert base64.b64decode(b64).decode() == app.to_toml()
    # edited TOML applied back
    toml = control(app, "ctkit-app-toml")
    toml.value = toml.value.replace("target_reduction = 0.6", "target_reduction = 0.75")
    control(app, "ctkit-app-apply-toml").click()
    assert app.get_params()["surface__target_reduction"] == 0.75
    assert field(app, "surface__target_reduction").value == 0.75


def test_a_control_change_sets_the_pipeline_parameter(app):
    field(app, "surface__target_reduction").value = 0.65  # as the browser sets it
    assert app.pipeline.get_params()["surface__target_reduction"] == 0.65
    field(app, "mesh__edge_length").value = "3.5"
    assert app.pipeline.get_params()["mesh__edge_length"] == 3.5
    field(app, "mesh__edge_length").value = ""
    assert app.pipeline.get_params()["mesh__edge_length"] is None
    field(app, "segment__seeds").value = "10, 20, 30, 2.5\n\n1 2 3 4"
    assert app.pipeline.get_params()["segment__seeds"] == [[10.0, 20.0, 30.0, 2.5], [1.0, 2.0, 3.0, 4.0]]
    field(app, "segment__largest").value = False
    field(app, "segment__method").value = "snake"
    field(app, "surface__smooth_iter").value = 7
    field(app, "load__spacing").value = "0.5, 0.5, 1.25"
    p = app.pipeline.get_params()
    assert (p["segment__largest"], p["segment__method"], p["surface__smooth_iter"]) == (False, "snake", 7)
    assert p["load__spacing"] == [0.5, 0.5, 1.25]
    assert app.errors == {} and error(app) == ""


def test_a_bad_value_shows_an_error_naming_the_parameter(app):
    w = field(app, "surface__pass_band")
    w.value = 5.0  # the pipeline allows (0, 2]
    assert app.pipeline.get_params()["surface__pass_band"] == 0.02  # kept its last valid value
    assert "surface.pass_band must be <= 2" in app.errors["surface__pass_band"]
    assert "surface.pass_band" in error(app)
    assert has_class(w, "ctkit-app-invalid")
    with pytest.raises(ParameterError, match=r"surface\.pass_band.*fix surface__pass_band"):
        app.run(until="segment")
    control(app, "ctkit-app-run-surface").click()  # the button shows it, raises nothing
    assert "surface.pass_band" in error(app) and "surface__pass_band" not in app.pipeline.results
    field(app, "mesh__edge_length").value = "two"
    assert app.errors["mesh__edge_length"].startswith("mesh.edge_length must be a number")
    field(app, "segment__seeds").value = "1, 2, x, 4"
    assert "segment.seeds: seed 1" in app.errors["segment__seeds"]
    field(app, "mesh__target_elements").value = "2.5"
    assert "mesh.target_elements must be an integer" in app.errors["mesh__target_elements"]
    # fixing the values clears the errors
    w.value = 0.1
    field(app, "mesh__edge_length").value = "4"
    field(app, "segment__seeds").value = ""
    field(app, "mesh__target_elements").value = ""
    assert app.errors == {} and error(app) == "" and not has_class(w, "ctkit-app-invalid")
    assert app.get_params()["surface__pass_band"] == 0.1
    # from code, set_params raises
    with pytest.raises(ParameterError, match=r"surface\.pass_band"):
        app.set_params(surface__pass_band=5.0)
    with pytest.raises(ParameterError, match="did you mean 'target_reduction'"):
        app.set_params(surface__target_reduktion=0.5)
    assert app.get_params()["surface__pass_band"] == 0.1


def test_a_failing_stage_is_shown_in_the_app_and_only_raised_from_code(app):
    field(app, "segment__lower").value = 2500.0  # above every voxel (at most 1629 HU): nothing segmented
    control(app, "ctkit-app-run-surface").click()
    assert "segment: " in error(app) and "no voxel lies in [2500, 3071] HU" in error(app)
    assert "failed" in status(app, "segment") and control(app, "ctkit-app-progress").bar_style == "danger"
    assert app.last_run["error"].startswith("segment: ")
    assert [s for s in ("load", "resample") if s in app.pipeline.results] == ["load", "resample"]
    with pytest.raises(InputError, match="no voxel lies in"):
        app.run(until="segment")
    field(app, "segment__lower").value = 226.0
    app.run(until="segment")
    assert error(app) == "" and "failed" not in status(app, "segment")
    assert control(app, "ctkit-app-progress").value == 1.0 and control(app, "ctkit-app-progress").bar_style == "success"
    with pytest.raises(ParameterError, match="not a stage"):
        app.run(until="surfac")


# --------------------------------------------------------------------------- cached runs


def test_a_late_change_reruns_only_the_later_stages(ct, tmp_path, monkeypatch):
    seg = counting(monkeypatch, segment, "threshold_hu")
    mc = counting(monkeypatch, surface, "marching_cubes")
    tets = counting(monkeypatch, ctmesh, "tetrahedralize")
    seen = []
    pl = Pipeline(ct, cache_dir=tmp_path / "cache", progress=lambda s, f, m: seen.append(s), **MESH)
    app = PipelineApp(pl)
    try:
        control(app, "ctkit-app-run-all").click()
        all_steps = [st for s in STAGES for st in STAGE_STEPS[s]]
        assert sources(app, all_steps) == ["computed"] * len(all_steps)
        assert (len(seg), len(mc), len(tets)) == (1, 1, 1)
        assert set(seen) == set(STAGES)  # the pipeline's own progress callback still hears
        assert control(app, "ctkit-app-progress").value == 1.0
        assert all("computed in" in status(app, s) for s in STAGES)
        assert app.pipeline.results["fe"].info["status"] == "completed"
        fe_info, mesh_info = control(app, "ctkit-app-fe-info").value, control(app, "ctkit-app-mesh-info").value
        assert "stiffness" in fe_info and "von Mises" in fe_info
        assert "ctkit-app-quality" in mesh_info and "elements" in mesh_info
        views = {s: app.preview_png(s) for s in STAGES}
        assert all(views[s][:4] == b"\x89PNG" for s in STAGES)
        for s in ("surface", "mesh", "material", "fe"):
            assert drawn(views[s]) > 0.05, s
        assert all(control(app, f"ctkit-app-{s}-colourbar").value[:4] == b"\x89PNG" for s in ("material", "fe"))
        stats = dict(app.stats)
        n_08 = app.pipeline.results["adjust"].info["n_triangles"]

        # a solver parameter: only fe runs again
        field(app, "fe__strain").value = 0.02
        assert "run again" in status(app, "fe") and "run again" not in status(app, "material")
        control(app, "ctkit-app-run-fe").click()
        assert sources(app, all_steps[:-1]) == ["memory"] * (len(all_steps) - 1)
        assert app.pipeline.results["fe"].source == "computed"
        assert (len(seg), len(mc), len(tets)) == (1, 1, 1)
        assert app.last_run["steps"]["fe"]["source"] == "computed"
        assert "from memory" in status(app, "mesh")
        assert app.stats["slice_renders"] == stats["slice_renders"]
        assert app.stats["renders_3d"] == stats["renders_3d"] + 1  # the fe view only

        # a decimation parameter: surface adjustment onwards; the extraction and the segmentation are kept
        field(app, "surface__target_reduction").value = 0.5
        assert "extract: from memory" in status(app, "surface")
        assert "adjust: parameters changed since the last run" in status(app, "surface")
        app.run(until="mesh")
        assert sources(app, ["load", "resample", "segment", "edit", "extract"]) == ["memory"] * 5
        assert sources(app, ["adjust", "mesh"]) == ["computed", "computed"]
        assert (len(seg), len(mc), len(tets)) == (1, 1, 2)
        assert "material" not in app.pipeline.results  # stale, removed by the pipeline
        assert status(app, "material") == "not run yet"
        assert changed(views["surface"], app.preview_png("surface")) > 0.001
        assert app.pipeline.results["adjust"].info["n_triangles"] > 2 * n_08  # 50 % kept instead of 20 %
    finally:
        app.close()
    assert pl.progress is not None and pl.progress.__name__ == "<lambda>"  # given back on close


# --------------------------------------------------------------------------- views


def test_previews_static_picture_and_no_display_in_the_constructor(ct, capsys):
    app = PipelineApp(ct, surface__target_reduction=0.5)
    try:
        assert capsys.readouterr().out == ""
        empty = app.png()
        assert empty[:4] == b"\x89PNG" and app.preview_png("load") == b""
        bundle = mime(app)
        assert "application/vnd.jupyter.widget-view+json" in bundle and "image/png" in bundle
        assert "none" in bundle["text/plain"]
        app.run(until="surface")
        load, seg = app.preview_png("load"), app.preview_png("segment")
        assert changed(load, seg) > 0.01  # the label overlay
        assert (pixels(seg)[..., 2] - pixels(seg)[..., 0] > 40).mean() > 0.01  # blue label colour
        tab = control(app, "ctkit-app-tabs").children[STAGES.index("segment")]
        index, plane = control(tab, "ctkit-slice-index"), control(tab, "ctkit-plane")
        index.value = 2
        assert changed(seg, app.preview_png("segment")) > 0.01
        plane.value = "coronal"
        assert index.value == app.result["volume"].GetSize()[1] // 2  # the middle of the resampled CT's rows
        assert app.preview_png("mesh") == b""
        full = app.png()
        assert pixels(full).shape[0] > pixels(empty).shape[0]
        bundle = mime(app)
        assert "surface" in bundle["text/plain"] and base64.b64decode(bundle["image/png"])[:4] == b"\x89PNG"
        assert set(app.result) >= {"volume", "labels", "surface_raw", "surface"}
        with pytest.raises(ParameterError, match="stage 'meshes' unknown"):
            app.preview_png("meshes")
    finally:
        app.close()


def test_a_pipeline_without_input_says_so(tmp_path):
    app = PipelineApp(Pipeline())
    try:
        assert "no input" in status(app, "load")
        with pytest.raises(CTKitError, match="no input"):
            app.run()
        assert "no input" in error(app)
    finally:
        app.close()
    with pytest.raises(ParameterError, match="cache_dir"):
        PipelineApp(Pipeline(), cache_dir=tmp_path)


def test_a_run_from_a_callback_thread_renders_3d_on_the_main_thread(ct, monkeypatch):
    import asyncio
    import threading

    from widgets._base.scene import Scene

    render_threads, scenes = [], []
    real_render = Scene.render

    def render(scene):
        render_threads.append(threading.current_thread().name)
        scenes.append(scene)
        return real_render(scene)

    monkeypatch.setattr(Scene, "render", render)

    async def main():
        app = PipelineApp(ct)  # built on the main thread, its loop running (as in a cell)
        del render_threads[:], scenes[:]  # count from here on
        t = threading.Thread(target=control(app, "ctkit-app-run-surface").click, name="subshell")
        t.start()
        t.join()
        queued = (app.preview_png("segment"), app.preview_png("surface"))
        await asyncio.sleep(0.05)
        return app, queued

    app, (segment_view, surface_view) = asyncio.run(main())
    try:
        assert segment_view[:4] == b"\x89PNG"  # 2-D: drawn on the callback's thread
        assert surface_view == b""  # 3-D: handed to the main thread
        assert render_threads == ["MainThread"]
        assert drawn(app.preview_png("surface")) > 0.05
        assert len(set(map(id, scenes))) == 1 and scenes[0].runner.stats["dispatched"] == 1
    finally:
        app.close()


def test_slice_preview_follows_the_volume_direction():
    """A volume whose j axis runs the other way is drawn flipped: anterior up, as the slice viewer shows it."""
    import SimpleITK as sitk

    from widgets.app.previews import SliceView

    arr = np.zeros((3, 8, 8), np.int16)
    arr[:, :2, :] = 1000  # bright rows at low j
    pictures = {}
    for name, direction in {"identity": (1, 0, 0, 0, 1, 0, 0, 0, 1), "flipped": (1, 0, 0, 0, -1, 0, 0, 0, 1)}.items():
        img = sitk.GetImageFromArray(arr)
        img.SetDirection(direction)
        view = SliceView(ipw, "load", max_size=64)
        view.set_data(name, img, None)
        pictures[name] = pixels(view.image.value)[..., 0].astype(int)
    top, bottom = (pictures["identity"][:8].mean(), pictures["identity"][-8:].mean())
    assert top - bottom > 100  # the bright rows (low j) at the top without a flip
    np.testing.assert_array_equal(pictures["flipped"], pictures["identity"][::-1])
