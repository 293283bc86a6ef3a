"""The HTML report: self-contained, offline, a 3-D scene that draws, and no patient name."""

import io
import json
import shutil
import tempfile
import time

import numpy as np
import pytest

from ctkit import data
from ctkit.pipeline import Pipeline
from ctkit.report import build_report, write_report
from tests.io.dicom_factory import PATIENT, write_series_sitk

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
PLANTED = "Zyxwvut^Planted"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A full run on a DICOM series that carries a patient name (planted in every slice)."""
    tmp = tmp_path_factory.mktemp("report")
    ph = data.vertebra(size=(80, 72, 28), spacing=(1.5, 1.5, 1.5), noise_hu=0.0)
    dicom = tmp / f"{PLANTED.replace('^', '_')}_series"
    PATIENT["PatientName"], saved = PLANTED, PATIENT["PatientName"]
    try:
        write_series_sitk(dicom, ph.image)
    finally:
        PATIENT["PatientName"] = saved
    assert PLANTED.encode() in next(dicom.iterdir()).read_bytes()
    pl = Pipeline(dicom, cache_dir=tmp / "cache", mesh__edge_length=4.0, mesh__epsilon=0.4)
    pl.run()
    out = tmp / "run"
    pl.save(out)
    return out


def test_report_is_one_offline_file_without_patient_names(run_dir):
    text = (run_dir / "report.html").read_text(encoding="utf-8")
    for bad in (PLANTED, "Zyxwvut", "Planted", PATIENT["PatientID"], PATIENT["PatientBirthDate"]):
        assert bad not in text
    for name in ("provenance.json", "params.toml"):
        assert "Zyxwvut" not in (run_dir / name).read_text(encoding="utf-8")
    # nothing is fetched: no external scripts, styles or images
    import re

    assert not re.search(r'<(script|link|img)[^>]+(src|href)="(https?:)?//', text)
    assert 'src="data:image/png;base64,' in text and "<iframe" in text
    for section in ("Input", "Parameters", "Stages", "Surface", "Volume mesh", "Elastic modulus", "Provenance"):
        assert f"<h2>{section}</h2>" in text or f"<h3>{section}</h3>" in text
    assert "Table 2" in text and "<td>part1</td>" in text


def test_report_can_be_rebuilt_from_the_run_folder_alone(run_dir, tmp_path):
    target = write_report(run_dir, tmp_path / "again.html", scene=False)
    text = target.read_text(encoding="utf-8")
    assert "<iframe" not in text and "Volume mesh" in text
    assert len(build_report(run_dir, scene=False)) == len(text)


@pytest.mark.slow
def test_report_opens_offline_in_chromium_and_the_3d_scene_draws(run_dir):
    std, blocked, errors, text = _open_offline(run_dir / "report.html", "#scene3d")
    assert PLANTED not in text
    assert std > 5, "the 3-D scene drew nothing"
    assert blocked == [], blocked
    assert not errors, errors


def _notebook(path, cells):
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell(c[1:]) if c.startswith("#") else nbformat.v4.new_code_cell(c)
                for c in cells]
    nbformat.write(nb, str(path))
    return path


def _open_offline(path, frame_selector):
    """Open ``path`` in headless Chromium with the network cut; the std of the scene canvas' pixels."""
    playwright = pytest.importorskip("playwright.sync_api")
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("chromium not found: run `bash binder/setup.sh` (installs the Debian package chromium)")
    from PIL import Image

    blocked, errors = [], []

    def route(r):
        if r.request.url.startswith(("file:", "data:", "about:", "blob:")):
            r.continue_()
        else:
            blocked.append(r.request.url)
            r.abort()

    with playwright.sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = p.chromium.launch_persistent_context(profile, executable_path=exe, headless=True, args=CHROMIUM_ARGS,
                                                   viewport={"width": 1200, "height": 900})
        try:
            ctx.route("**/*", route)
            page = ctx.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(path.resolve().as_uri())
            text = page.content()
            page.locator(frame_selector).first.scroll_into_view_if_needed()
            canvas = page.frame_locator(frame_selector).first.locator("canvas").first
            canvas.wait_for(timeout=20000)
            std = 0.0
            for _ in range(40):
                img = np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("RGB"), float)
                std = float(img.std(axis=(0, 1)).mean())
                if std > 5:
                    break
                time.sleep(0.25)
        finally:
            ctx.close()
    return std, blocked, errors, text


@pytest.mark.slow
def test_an_executed_notebook_exports_to_one_offline_html_file_whose_scene_draws(tmp_path):
    import re

    from ctkit.report import export_notebook

    nb = _notebook(tmp_path / "lesson.ipynb", [
        "# A lesson\nThe bone of a phantom, $E = a \\rho^b$.",
        "import pyvista as pv\nfrom ctkit.report import scene\nscene(pv.Sphere(radius=5.0), title='ball')",
        # a slice widget made before the figure must not turn it into '<Figure size ...>' text
        "import numpy as np\nfrom ctkit.convert import array_to_image\nfrom widgets import VolumeViewer\n"
        "v = VolumeViewer(array_to_image(np.zeros((4, 8, 8), np.int16)))",
        "import matplotlib.pyplot as plt\nplt.plot([1, 2, 3]); plt.show()",
        "import ipywidgets as w\nw.IntSlider(3)",
    ])
    before = nb.read_bytes()
    out = export_notebook(nb, env={"CTKIT_SMALL": "1"})
    assert out == tmp_path / "lesson.html" and nb.read_bytes() == before
    text = out.read_text(encoding="utf-8")
    assert not re.search(r'<(script|link|img)[^>]+(src|href)="(https?:)?//', text)
    assert "A lesson" in text and 'src="data:image/png;base64,' in text and 'class="ctkit-scene"' in text
    assert "&lt;Figure size" not in text and "<Figure size" not in text
    assert "application/vnd.jupyter.widget-view+json" not in text
    std, blocked, errors, _ = _open_offline(out, "iframe.ctkit-scene")
    assert std > 5, "the 3-D scene drew nothing"
    assert blocked == [], blocked
    assert not errors, errors


def test_a_failing_notebook_names_the_cell_and_writes_nothing(tmp_path):
    from ctkit.errors import InputError
    from ctkit.report import export_notebook

    nb = _notebook(tmp_path / "broken.ipynb", ["x = 1", "raise ValueError('no bone here')"])
    with pytest.raises(InputError, match=r"cell 1 failed.*ValueError: no bone here"):
        export_notebook(nb)
    assert not (tmp_path / "broken.html").exists()
    (tmp_path / "junk.ipynb").write_text("not json", encoding="utf-8")
    with pytest.raises(InputError, match="junk.ipynb: not a readable Jupyter notebook"):
        export_notebook(tmp_path / "junk.ipynb")
    with pytest.raises(InputError, match="would overwrite the notebook"):
        export_notebook(nb, nb, execute=False)


@pytest.fixture(scope="module")
def edited_run(tmp_path_factory):
    """A run whose input CT and edit log sit in folders with telling names."""
    import SimpleITK as sitk

    from ctkit.segment import EditLog

    tmp = tmp_path_factory.mktemp("hygiene")
    ph = data.vertebra(size=(80, 72, 28), spacing=(1.5, 1.5, 1.5), noise_hu=0.0)
    private = tmp / "Qwertzu_private_folder"
    private.mkdir()
    ct = private / "ct.nii.gz"
    sitk.WriteImage(ph.image, str(ct), True)
    log = EditLog(ph.image)
    log.threshold_hu(lower=226.0)
    log.erase(center_mm=(5.0, 5.0, 5.0), radius_mm=2.0)
    edits = log.save(private / "my_edits.json")
    pl = Pipeline(ct, cache_dir=tmp / "cache", mesh__edge_length=4.0, mesh__epsilon=0.4, edit__log=str(edits))
    pl.run()
    out = tmp / "run"
    pl.save(out)
    return out, private, edits


def test_reports_and_provenance_hold_no_local_paths_nor_stray_output(edited_run):
    import hashlib
    import os
    import re
    from pathlib import Path

    out, private, edits = edited_run
    forbidden = {str(private), str(private.parent), str(out), str(Path.home()), os.getcwd(), "Qwertzu"}
    forbidden = {f for f in forbidden if len(f) > 4}  # "/" or "/root" alone would match anything
    for name in ("report.html", "provenance.json", "fe.json"):
        text = (out / name).read_text(encoding="utf-8")
        for bad in forbidden:
            assert bad not in text, (name, bad)
    prov = json.loads((out / "provenance.json").read_text(encoding="utf-8"))
    # the edit log is recorded by its name and hash, not by where it was
    assert prov["params"]["edit"]["log"] == "my_edits.json"
    assert prov["edit_log_file"] == {"name": "my_edits.json",
                                     "sha256": hashlib.sha256(edits.read_bytes()).hexdigest()}
    text = (out / "report.html").read_text(encoding="utf-8")
    assert "<td>edit.log</td><td>my_edits.json</td>" in text
    # no stray output: the material notes under the modulus histogram are text, not numbers
    assert not re.search(r"<p class='note'>\s*[-\d.]+\s*</p>", text)
    assert "Morgan" in text and "points per element" in text
