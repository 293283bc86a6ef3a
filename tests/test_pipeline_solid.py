"""The pipeline's solid stage: on with the [cad] extra, cached off the chain, model.step, the report's section."""

from __future__ import annotations

import json

import numpy as np
import pytest
import pyvista as pv

from ctkit import data, write_volume
from ctkit.errors import ParameterError
from ctkit.pipeline import Pipeline, default_params
from ctkit.pipeline import params as params_module

HAVE_CAD = params_module.cad_available()
needs_cad = pytest.mark.skipif(not HAVE_CAD, reason="the [cad] extra (cadquery-ocp-novtk, pyinstantmeshes) is "
                               "not installed")

SMALL = dict(segment__lower=700.0, surface__target_reduction=0.5)


@pytest.fixture(scope="module")
def ball():
    return data.sphere(radius_mm=6.0, size=(24, 24, 24), spacing=(1.0, 1.0, 1.0), hu=1500, background_hu=40)


@pytest.fixture(autouse=True)
def solid_by_default(monkeypatch):
    """The suite turns the stage off by default (tests/conftest.py); here it is the user's default again."""
    monkeypatch.delenv("CTKIT_SOLID", raising=False)


def test_solid_stage_is_on_exactly_when_the_cad_extra_is_installed(monkeypatch):
    assert default_params()["solid"]["enabled"] is HAVE_CAD
    for off in ("0", "off", "False"):
        monkeypatch.setenv("CTKIT_SOLID", off)
        assert default_params()["solid"]["enabled"] is False
    monkeypatch.setenv("CTKIT_SOLID", "0")
    if HAVE_CAD:
        assert Pipeline(solid__enabled=True).params["solid"]["enabled"] is True  # asked for: on
    monkeypatch.delenv("CTKIT_SOLID")
    monkeypatch.setattr(params_module, "cad_available", lambda: False)
    assert default_params()["solid"]["enabled"] is False
    with pytest.raises(ParameterError, match=r"solid\.enabled.*\[cad\].*pip install ctkit-fe\[cad\]"):
        Pipeline(solid__enabled=True)
    with pytest.raises(ParameterError, match=r"\[cad\]"):
        Pipeline.from_toml("[solid]\nenabled = true\n")
    Pipeline(solid__enabled=False)  # asking for it off is fine anywhere


def test_solid_parameters_are_fit_nurbs_keywords_with_its_defaults():
    import inspect

    pytest.importorskip("OCP", reason="the [cad] extra")
    from ctkit.solid import fit_nurbs

    sig = inspect.signature(fit_nurbs).parameters
    for name, spec in params_module.PARAMS["solid"].items():
        if name == "enabled":
            continue
        assert name in sig and sig[name].default == spec.default, name


def test_a_skipped_solid_stage_says_why(ball, monkeypatch):
    pl = Pipeline(ball.image, solid__enabled=False, **SMALL)
    out = pl.run(until="solid")
    assert "solid" not in out
    info = pl.results["solid"].info
    assert info["status"] == "skipped" and "solid.enabled is false" in info["reason"]
    if HAVE_CAD:
        monkeypatch.setenv("CTKIT_SOLID", "0")
        pl = Pipeline(ball.image, **SMALL)
        pl.run(until="solid")
        assert "CTKIT_SOLID" in pl.results["solid"].info["reason"]


@needs_cad
def test_solid_stage_runs_is_cached_off_the_chain_and_saved(ball, tmp_path):
    from ctkit.solid import read_step, solid_report

    cache = tmp_path / "cache"
    pl = Pipeline(ball.image, cache_dir=cache, mesh__edge_length=2.0, fe__enabled=False, **SMALL)
    out = pl.run(until="mesh")
    info = pl.results["solid"].info
    assert info["status"] == "completed" and info["is_valid"] and info["is_closed"]
    assert abs(info["volume_error"]) < 0.02 and info["deviation"]["max_mm_both"] < 0.25
    assert info["n_patches"] == out["solid"].n_patches > 6
    # the mesh is made from the surface: a solid parameter re-runs the solid only
    keys = pl.step_keys()
    pl.set_params(solid__tolerance_mm=0.3)
    changed = {k for k, v in pl.step_keys().items() if v != keys[k]}
    assert changed == {"solid"}
    pl.set_params(solid__tolerance_mm=0.25)
    again = Pipeline(ball.image, cache_dir=cache, mesh__edge_length=2.0, fe__enabled=False, **SMALL)
    again.run(until="mesh")
    assert again.results["solid"].source == "disk"
    assert again.outputs()["solid"].n_patches == info["n_patches"]
    # the run folder holds model.step; provenance records the stage
    run_dir = tmp_path / "run"
    written = pl.save(run_dir)
    assert written["model.step"] == run_dir / "model.step"
    back = solid_report(read_step(run_dir / "model.step"), seams=False)
    assert back.is_valid and back.volume_mm3 == pytest.approx(info["volume_mm3"], rel=1e-6)
    prov = json.loads((run_dir / "provenance.json").read_text(encoding="utf-8"))
    step = next(s for s in prov["steps"] if s["step"] == "solid")
    assert step["info"]["status"] == "completed" and prov["counts"]["n_patches"] == info["n_patches"]
    assert prov["params"]["solid"]["enabled"] is True
    # the report: the deviation figures and the patch layout picture
    html = (run_dir / "report.html").read_text(encoding="utf-8")
    assert "<h2>Solid model</h2>" in html
    d = info["deviation"]
    assert f"{d['mean_mm']:.3f} / {d['p95_mm']:.3f} / {d['max_mm']:.3f}" in html
    assert 'alt="patch layout" src="data:image/png;base64,' in html


@needs_cad
def test_a_surface_that_cannot_bound_a_solid_is_refused_and_the_run_goes_on():
    from ctkit.pipeline.steps import _step_solid

    open_cup = pv.Sphere(radius=5.0).clip(normal="z")
    p = dict(default_params()["solid"])
    outputs, info = _step_solid(None, {"surface": open_cup}, p, lambda f, m: None)
    assert outputs == {} and info["status"] == "refused" and "open (border) edges" in info["reason"]


@needs_cad
def test_ctkit_run_with_a_toml_enabling_the_solid_stage(tmp_path, capsys):
    from ctkit.cli import main

    ph = data.sphere(radius_mm=6.0, size=(24, 24, 24), spacing=(1.0, 1.0, 1.0), hu=1500, background_hu=40)
    ct = tmp_path / "ct.nrrd"
    write_volume(ph.image, ct)
    config = tmp_path / "config.toml"
    config.write_text("[segment]\nlower = 700.0\n[surface]\ntarget_reduction = 0.5\n"
                      "[solid]\nenabled = true\ntolerance_mm = 0.2\n[mesh]\nedge_length = 2.0\n"
                      "[fe]\nenabled = false\n")
    out = tmp_path / "run"
    assert main(["run", str(config), "--input", str(ct), "--out", str(out), "--json", "-q"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert "solid" in [s["step"] for s in summary["steps"]]
    prov = json.loads((out / "provenance.json").read_text(encoding="utf-8"))
    step = next(s for s in prov["steps"] if s["step"] == "solid")
    assert step["info"]["status"] == "completed" and step["info"]["tolerance_mm"] == 0.2
    assert (out / "model.step").is_file() and (out / "model.step").read_text(encoding="latin-1").startswith(
        "ISO-10303-21")
    assert "Solid model" in (out / "report.html").read_text(encoding="utf-8")
    assert np.isfinite(step["info"]["deviation"]["mean_mm"])
