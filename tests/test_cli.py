"""The ctkit command: info and demo, and errors as one line, not a traceback."""

import json
import subprocess
import sys

import numpy as np
import pytest

from ctkit import write_volume
from ctkit.cli import main
from ctkit.convert import array_to_image


def run(*args):
    return subprocess.run([sys.executable, "-m", "ctkit.cli", *args], capture_output=True, text=True, encoding="utf-8")


def test_info_prints_geometry_and_hu_statistics(tmp_path, capsys):
    arr = np.full((5, 6, 7), -1000, np.int16)
    arr[2:4] = 700
    path = tmp_path / "v.nrrd"
    img = array_to_image(arr, spacing=(0.375, 0.375, 1.25), origin=(1, 2, 3))
    img.SetMetaData("Modality", "CT")
    img.SetMetaData("PatientName", "Doe^John")
    write_volume(img, path)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "7 x 6 x 5 voxels" in out and "(0.375, 0.375, 1.25) mm" in out
    assert "-1000 .. 700" in out and "Modality:" in out
    assert "Doe" not in out
    assert main(["info", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["size"] == [7, 6, 5] and d["hu_max"] == 700 and d["hu_percentiles"]["50"] == -1000


def test_errors_are_one_line_with_exit_status_2(tmp_path):
    res = run("info", str(tmp_path / "missing.nii"))
    assert res.returncode == 2
    assert "missing.nii" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.cranium
def test_demo_on_the_sample_head_ct(tmp_path, cranium_file):
    out = tmp_path / "demo"
    res = run("demo", "--data", "cranium", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "256 x 256 x 108 voxels" in res.stdout
    png = out / "slices.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    with Image.open(png) as im:
        assert im.size[0] > 600
        grey = np.asarray(im.convert("L"), float)
    assert grey.std() > 20  # a picture with content, not a blank canvas
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["hu_min"] == -1024 and summary["hu_max"] == 2986
    assert "[ctkit" in res.stderr  # progress goes to stderr
    assert "the skull" in res.stdout and "compression test: stiffness" in res.stdout
    import pyvista as pv

    from ctkit.fe.contact import mesh_pieces

    mesh = pv.read(out / "mesh.vtu")
    assert 20_000 <= mesh.n_cells <= 50_000 and mesh_pieces(mesh)[0] == 1  # the paper's range; one bone
    b = mesh.bounds  # the whole skull (about 14 x 20 x 15.5 cm in this scan), not the mandible's pieces
    assert 120 < b[1] - b[0] < 160 and 170 < b[3] - b[2] < 215 and 140 < b[5] - b[4] < 170
    assert 4.5e5 < mesh.volume < 6.5e5  # mm^3: label 2's 551 cm^3
    fe = json.loads((out / "fe.json").read_text(encoding="utf-8"))
    assert fe["axis"] == "x" and fe["contact"] == "slab" and fe["stiffness_N_per_mm"] > 0
    assert min(fe["contact_area_mm2"].values()) > 1000 and min(fe["n_fixed_nodes"], fe["n_loaded_nodes"]) >= 30


@pytest.mark.lumbar
def test_demo_default_is_a_real_lumbar_vertebra(tmp_path):
    out = tmp_path / "demo"
    res = run("demo", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "lumbar CT" in res.stdout and "122 x 101 x 112 voxels" in res.stdout
    prov = json.loads((out / "provenance.json").read_text(encoding="utf-8"))
    text = json.dumps(prov)
    assert '"method": "grow"' in text
    import pyvista as pv

    mesh = pv.read(out / "mesh.vtu")
    assert 20_000 <= mesh.n_cells <= 50_000  # the paper's range of element counts
    b = mesh.bounds  # one vertebra (L3, transverse processes 9-10 cm across), not the spine
    assert 35 < b[1] - b[0] < 115 and 30 < b[3] - b[2] < 100 and 20 < b[5] - b[4] < 50
    fe = json.loads((out / "fe.json").read_text(encoding="utf-8"))
    assert fe["stiffness_N_per_mm"] > 0


RUN_CONFIG = """
[mesh]
edge_length = 4.0
epsilon = 0.4
"""


def test_run_then_report_on_a_small_phantom(tmp_path, capsys):
    from ctkit import data

    ph = data.vertebra(size=(80, 72, 28), spacing=(1.5, 1.5, 1.5), noise_hu=0.0)
    ct = tmp_path / "ct.nrrd"
    write_volume(ph.image, ct)
    config = tmp_path / "config.toml"
    config.write_text(RUN_CONFIG)
    out = tmp_path / "run"
    assert main(["run", str(config), "--input", str(ct), "--out", str(out), "--json", "-q"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)  # nothing else on stdout
    assert captured.err == ""
    assert summary["counts"]["n_elements"] > 100
    assert [s["step"] for s in summary["steps"]][-1] == "fe"
    for name in ("surface.stl", "surface.vtp", "mesh.vtu", "mesh.inp", "report.html", "provenance.json"):
        assert (out / name).is_file()
    (out / "report.html").unlink()
    assert main(["report", str(out)]) == 0
    assert "report.html" in capsys.readouterr().out
    assert (out / "report.html").read_text(encoding="utf-8").startswith("<!doctype html>")
    # a second run resumes from the cache: every step comes from disk
    assert main(["run", str(config), "--input", str(ct), "--out", str(out), "--json", "-q"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert {s["source"] for s in again["steps"]} == {"disk"}
    # the human summary says what became of the solid model and the compression test, one line each
    assert main(["run", str(config), "--input", str(ct), "--out", str(out), "-q"]) == 0
    text = capsys.readouterr().out
    assert "  solid model: skipped (solid.enabled is false (" in text
    assert "  compression test: stiffness " in text


def test_run_with_a_bad_configuration_names_the_key(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("[surface]\ntarget_reduction = 2.0\n")
    res = run("run", str(config), "--input", str(tmp_path), "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert "surface.target_reduction" in res.stderr and "Traceback" not in res.stderr


def test_report_exports_a_notebook_with_its_stored_outputs(tmp_path, capsys):
    import nbformat

    nb = nbformat.v4.new_notebook()
    cell = nbformat.v4.new_code_cell("print('stiffness 757.7 N/mm')")
    cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text="stiffness 757.7 N/mm\n")]
    nb.cells = [nbformat.v4.new_markdown_cell("# Vertebra lesson"), cell]
    path = tmp_path / "lesson.ipynb"
    nbformat.write(nb, str(path))
    assert main(["report", str(path), "--no-execute", "--output", str(tmp_path / "out.html")]) == 0
    assert "wrote" in capsys.readouterr().out
    text = (tmp_path / "out.html").read_text(encoding="utf-8")
    assert "Vertebra lesson" in text and "stiffness 757.7 N/mm" in text
    bad = run("report", str(tmp_path / "missing.ipynb"))
    assert bad.returncode == 2 and "missing.ipynb: no such notebook" in bad.stderr
