"""MaterialWidget: calibration and law to moduli, the views, and the CalculiX compression test."""

import html
import threading

import numpy as np
import pytest
import pyvista

from ctkit.convert import array_to_image
from ctkit.errors import CTKitError, InputError, ParameterError
from ctkit.fe import SolveCancelled
from ctkit.material import LAWS, Calibration, convert_density, map_material
from ctkit.mesh import orient_elements
from ctkit.pipeline import validate_params
from widgets.material import MaterialWidget

from ._helpers import changed, control, mime, round_trip

pyvista.OFF_SCREEN = True

VIEW = (220, 180)


def text(w, name: str) -> str:
    """What the widget's control ``ctkit-material-<name>`` (a readout or status line) says."""
    return control(w, f"ctkit-material-{name}").value


def ct(hu=None):
    """24^3 voxels of 1 mm: uniform ``hu``, or HU rising along x (200 + 60 HU/mm)."""
    z, y, x = np.mgrid[0:24, 0:24, 0:24]
    arr = np.full(x.shape, hu, np.int16) if hu is not None else (200 + 60 * x).astype(np.int16)
    return array_to_image(arr, spacing=(1.0, 1.0, 1.0))


def prism():
    """Positively oriented tetrahedra filling the box 2..10 x 2..10 x 2..18 mm (8 x 8 mm section, 16 mm long)."""
    grid, _ = orient_elements(pyvista.ImageData(dimensions=(5, 5, 9), spacing=(2.0, 2.0, 2.0),
                                                origin=(2.0, 2.0, 2.0)).to_tetrahedra())
    return grid


@pytest.fixture(scope="module")
def shared():
    w = MaterialWidget(prism(), ct(), view_size=(80, 60))
    yield w
    w.close()


def test_params_round_trip_observers_and_the_moduli():
    w = MaterialWidget(prism(), ct(), view_size=VIEW)
    try:
        p, v = w.get_params(), w.get_view()
        assert (v["calibration"], p["material__law"], p["material__method"], p["material__n_bins"], v["color_by"]) == \
            ("nominal", "morgan2003_vertebra", "E-integral", None, "E")
        assert (p["material__slope"], p["material__intercept"], p["material__density"]) == (0.001, 0.0, "qct")
        assert w.state == "idle" and w.fe_stale  # no solve in the constructor
        seen = []
        w.observe(seen.append)
        new = dict(calibration="linear", slope=0.0008, intercept=0.01, density="apparent", law="morgan2003_pooled",
                   method="HU-mean", n_bins=4, axis="x", strain=0.002, slab_mm=0.5, supports="fixed",
                   color_by="density", clip_axis="z", clip_position=0.3, clip_mode="exact", clip_invert=True)
        w.set_params(**new)
        assert w.get_params() == {
            "material__law": "morgan2003_pooled", "material__method": "HU-mean", "material__slope": 0.0008,
            "material__intercept": 0.01, "material__density": "apparent", "material__n_bins": 4, "material__gap": 0.0,
            "fe__axis": "x", "fe__strain": 0.002, "fe__band_mm": 0.5, "fe__supports": "fixed",
            "fe__contact": "endplate", "fe__threads": None, "fe__timeout": 600.0}
        assert w.get_view() == {"calibration": "linear", "phantom": None, "color_by": "density", "clip_axis": "z",
                                "clip_position": 0.3, "clip_mode": "exact", "clip_invert": True}
        assert len(seen) == 1 and seen[0]["new"]["n_bins"] == 4 and seen[0]["old"]["n_bins"] is None
        ref = map_material(prism(), ct(), calibration=Calibration.linear(0.0008, 0.01, "apparent"),
                           law="morgan2003_pooled", method="HU-mean", n_bins=4)
        for name in ("HU", "density", "E", "E_element", "material"):
            np.testing.assert_allclose(w.result.cell_data[name], ref.cell_data[name])
        assert len(np.unique(w.result.cell_data["E"])) == 4
        assert "4 materials" in text(w, "readout") and "morgan" in text(w, "readout").lower()
        # the two medians say which is which: the element's own E (the histogram) and its material's E
        own, binned = np.median(ref.cell_data["E_element"]), np.median(ref.cell_data["E"])
        assert f"each element's own E: {ref.cell_data['E_element'].min():.4g} / {own:.4g}" in html.unescape(text(w, "readout"))
        assert f"E of each element's material {ref.cell_data['E'].min():.4g} / {binned:.4g}" in html.unescape(text(w, "readout"))
        control(w, "ctkit-material-law").value = "keller1994_femur"  # as the browser sets it
        assert seen[-1]["old"]["law"] == "morgan2003_pooled" and seen[-1]["new"]["law"] == "keller1994_femur"
        assert "Keller" in text(w, "readout")
        control(w, "ctkit-material-calibration").value = "nominal"
        assert w.calibration == Calibration.nominal()
        assert control(w, "ctkit-material-slope").disabled and control(w, "ctkit-material-density").disabled
        assert round_trip(MaterialWidget(prism(), ct(), view_size=(80, 60)), w.get_params()) == w.get_params()
        with pytest.raises(ParameterError, match="material__gap"):
            w.set_params(material__gap=250.0, material__n_bins=0)
        with pytest.raises(ParameterError, match="fe__contact='endplate'"):
            w.set_params(fe__contact="slab")
    finally:
        w.close()


def test_one_per_element_box_and_no_magic_zero():
    """"one per element" ticked is n_bins None (every element keeps its modulus) and greys the count, which keeps
    its value; unticked, the count bins the moduli; the older n_bins=0 still means one per element."""
    w = MaterialWidget(prism(), ct(), view_size=VIEW)
    try:
        box, count = control(w, "ctkit-material-per-element"), control(w, "ctkit-material-n-bins")
        own = map_material(prism(), ct(), calibration=Calibration.nominal(), law="morgan2003_vertebra").cell_data["E"]
        assert box.value and count.disabled and w.get_params()["material__n_bins"] is None
        np.testing.assert_allclose(w.result.cell_data["E"], own)  # each element its own modulus
        assert len(np.unique(own)) > 3 and "material_E" not in w.result.field_data
        box.value = False  # unticked by the user: the count as it stands bins the moduli
        assert not count.disabled and w.get_params()["material__n_bins"] == count.value
        count.value = 3
        assert w.get_params()["material__n_bins"] == 3 and len(w.result.field_data["material_E"]) == 3
        box.value = True  # ticked again: one modulus per element, the count greyed and kept
        assert count.disabled and count.value == 3 and w.get_params()["material__n_bins"] is None
        np.testing.assert_allclose(w.result.cell_data["E"], own)
        w.set_params(material__n_bins=2)  # from code: the box follows
        assert not box.value and not count.disabled and count.value == 2
        for every in (None, 0):  # None, and the older 0: one per element, the count kept
            w.set_params(n_bins=every)
            assert box.value and count.disabled and count.value == 2 and w.get_params()["material__n_bins"] is None
        for n_bins in (None, 4):  # both states survive get_params -> set_params and reach the pipeline's spec
            w.set_params(n_bins=n_bins)
            p = w.get_params()
            assert round_trip(MaterialWidget(prism(), ct(), view_size=(80, 60)), p) == p
            assert validate_params({"material": {"n_bins": p["material__n_bins"], "gap": p["material__gap"]}}
                                   )["material"]["n_bins"] == n_bins
    finally:
        w.close()


@pytest.mark.parametrize("key, value", [
    ("calibration", "guess"), ("slope", 0.0), ("slope", "x"), ("intercept", float("nan")), ("density", "wet"),
    ("phantom", [[1, 2, 3, 4, 0.5]]), ("phantom", [[1, 2, 3, -4, 0.5], [1, 2, 3, 4, 1.0]]), ("law", "wolff"),
    ("method", "median"), ("n_bins", -1), ("n_bins", 2.5), ("axis", "w"), ("strain", 0.0), ("strain", 0.9),
    ("slab_mm", 0.0), ("supports", "glued"), ("color_by", "stress"), ("clip_position", -0.1),
])
def test_bad_parameters_name_the_parameter(shared, key, value):
    before = shared.get_params(), shared.get_view()
    with pytest.raises(ParameterError, match=key):
        shared.set_params(**{"n_bins" if key != "n_bins" else "strain": 3 if key != "n_bins" else 0.01,
                             key: value})
    assert (shared.get_params(), shared.get_view()) == before


def test_phantom_calibration_needs_and_fits_the_inserts(shared):
    with pytest.raises(ParameterError, match="phantom"):
        shared.set_params(calibration="phantom")
    with pytest.raises(ParameterError, match="unknown parameter"):
        shared.set_params(lawname="x")
    # two inserts of the CT (HU 200 + 60 x): at x = 5 mm (500 HU) and x = 15 mm (1100 HU)
    rows = [[5.0, 12.0, 12.0, 0.6, 0.4], [15.0, 12.0, 12.0, 0.6, 1.0]]
    w = MaterialWidget(prism(), ct(), calibration="phantom", phantom=rows, density="apparent", view_size=(80, 60))
    try:
        cal = w.calibration
        assert cal.slope == pytest.approx(0.001) and cal.intercept == pytest.approx(-0.1)
        assert cal.r2 == pytest.approx(1.0)
        hu = np.asarray(w.result.cell_data["HU"])
        np.testing.assert_allclose(w.result.cell_data["density"], 0.001 * hu - 0.1, atol=1e-6)
        assert w.get_view()["phantom"] == rows
        assert "r^2 1.0000" in text(w, "readout")
        control(w, "ctkit-material-phantom").value = "5 12 12 0.6 0.5\n15 12 12 0.6 1.1"  # typed in the box
        assert w.get_view()["phantom"] == [[5, 12, 12, 0.6, 0.5], [15, 12, 12, 0.6, 1.1]]
        assert w.calibration.intercept == pytest.approx(0.0)
        control(w, "ctkit-material-phantom").value = "5 12 12"  # not enough numbers: shown, the last good inserts kept
        assert "phantom" in text(w, "error") and w.get_view()["phantom"][0] == [5, 12, 12, 0.6, 0.5]
    finally:
        w.close()


def test_colouring_and_cut_change_the_view():
    w = MaterialWidget(prism(), ct(), clip_mode="crinkle", clip_axis="x", view_size=VIEW)
    try:
        a = w.preview_png()
        assert "E (MPa)" in w.colour_bars
        w.set_params(color_by="HU")
        assert changed(a, w.preview_png()) > 0.02 and w.colour_bars == ("HU",)
        w.set_params(color_by="density")
        assert changed(a, w.preview_png()) > 0.02
        w.set_params(color_by="E", calibration="linear", slope=0.0002)  # E 12x lower, on the same colour scale
        assert changed(a, w.preview_png()) > 0.02
        w.set_params(calibration="nominal")
        assert changed(a, w.preview_png()) < 0.003
        w.set_params(clip_position=0.2)
        assert changed(a, w.preview_png()) > 0.01
        w.set_params(color_by="von_mises", clip_position=0.5)  # no test yet: E, with a note
        assert changed(a, w.preview_png()) < 0.003 and "compression test" in text(w, "status")
        assert w.histogram_png()[:4] == b"\x89PNG"
    finally:
        w.close()


def test_compression_test_runs_calculix_and_shows_von_mises():
    hu = 1000
    w = MaterialWidget(prism(), ct(hu), strain=0.001, slab_mm=0.5, view_size=VIEW)
    try:
        e_view = w.preview_png()
        seen = []
        w.observe(seen.append)
        w.run(blocking=True)
        res = w.fe_result
        rho = float(convert_density(Calibration.nominal()(hu), "qct", "apparent"))
        E = float(LAWS["morgan2003_vertebra"](rho))
        np.testing.assert_allclose(w.result.cell_data["E"], E, rtol=1e-9)
        # a prism between frictionless plates: k = E A / L, exactly for linear tetrahedra
        assert res.stiffness_N_per_mm == pytest.approx(E * 8.0 * 8.0 / 16.0, rel=1e-3)
        assert res.displacement_mm == pytest.approx(0.016)
        assert np.nanmedian(res.mesh.point_data["von_mises"]) == pytest.approx(E * 0.001, rel=1e-3)
        assert w.state == "done" and not w.fe_stale and w.get_view()["color_by"] == "von_mises"
        assert w.colour_bars == ("von Mises (MPa)",)
        assert changed(e_view, w.preview_png()) > 0.02
        assert "N/mm" in text(w, "stiffness") and text(w, "progress") == 1.0
        names = [c["name"] for c in seen]
        assert names[:2] == ["state", "state"] and "fe_result" in names and names[-1] == "params"
        assert w.fe_changed() == [] and text(w, "status") == "compression test done"
        w.set_params(color_by="E", clip_position=0.4)  # the view alone: the test stays current
        assert w.fe_changed() == [] and text(w, "status") == "compression test done"
        w.set_params(strain=0.002)
        assert w.fe_stale and "run again" in text(w, "stiffness")
        assert w.fe_changed() == ["strain"] and "strain changed since; run it again" in text(w, "status")
        control(w, "ctkit-material-run").click()  # the button: in the background
        assert w.wait(60) and not w.fe_stale
        assert w.fe_result.displacement_mm == pytest.approx(0.032)
        assert "image/png" in mime(w)
        # the progress bar followed ccx's own stages
        stages = " | ".join(m for _, m in w.progress_log)
        assert "factoring the system of equations" in stages and w.progress_log[-1][0] == 1.0
    finally:
        w.close()


def test_cancel_stops_calculix_and_keeps_the_last_result():
    w = MaterialWidget(prism(), ct(1000), strain=0.001, slab_mm=0.5, view_size=VIEW)
    try:
        w.run(blocking=True)
        first = w.fe_result
        assert control(w, "ctkit-material-cancel").disabled
        w.set_params(strain=0.002)
        started = threading.Event()
        orig = w._progress

        def progress(fraction, message):  # cancel as soon as ccx has started, as the button would
            if "CalculiX" in message and not started.is_set():
                started.set()
                assert not control(w, "ctkit-material-cancel").disabled
                control(w, "ctkit-material-cancel").click()
            return orig(fraction, message)

        w._progress = progress
        w.run()
        assert w.wait(60)
        assert started.is_set() and w.state == "cancelled" and w.fe_stale
        assert "cancelled" in text(w, "status")
        assert control(w, "ctkit-material-cancel").disabled and not control(w, "ctkit-material-run").disabled
        with pytest.raises(SolveCancelled, match="press Run or call run"):  # not a silent new solve
            w.fe_result  # noqa: B018
        assert w.state == "cancelled"
        assert w._fe is first  # the last result stays
        w._progress = orig
        w.run(blocking=True)  # and a new run works
        assert w.state == "done" and w.fe_result.displacement_mm == pytest.approx(0.032)
    finally:
        w.close()


def test_errors_are_shown_not_raised(monkeypatch):
    outside = prism().translate((40.0, 0.0, 0.0), inplace=False)  # not inside the CT
    w = MaterialWidget(outside, ct(), view_size=(80, 60))
    try:
        assert "outside the CT" in text(w, "error")
        with pytest.raises(InputError, match="outside the CT"):
            w.result  # noqa: B018
    finally:
        w.close()
    monkeypatch.setenv("CTKIT_CCX", "/nonexistent/ccx")
    w = MaterialWidget(prism(), ct(), view_size=(80, 60))
    try:
        control(w, "ctkit-material-run").click()
        assert w.wait(60)
        assert w.state == "failed" and "ccx" in text(w, "error").lower()
        with pytest.raises(CTKitError):
            w.run(blocking=True)
    finally:
        w.close()
