"""Binder files agree with the package: the same dependencies and pins, the start script's environment."""

import os
import re
import subprocess
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BINDER = REPO / "binder"


def _requirement(line: str):
    m = re.fullmatch(r"\s*([A-Za-z0-9_.-]+(?:\[[A-Za-z0-9_,.-]+\])?)\s*(>=|==|~=)?\s*([0-9][^\s;#]*)?\s*", line)
    assert m, f"cannot parse requirement {line!r}"
    return m.group(1).lower().replace("_", "-"), m.group(3)


def _pyproject():
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def _requirements():
    lines = [ln.split("#")[0].strip() for ln in (BINDER / "requirements.txt").read_text().splitlines()]
    return dict(_requirement(ln) for ln in lines if ln)


def test_binder_requirements_are_the_package_and_widgets_dependencies_with_the_same_pins():
    project = _pyproject()
    wanted = dict(_requirement(d) for d in project["dependencies"] + project["optional-dependencies"]["widgets"])
    got = _requirements()
    assert got == wanted


def test_postbuild_installs_the_package_with_the_widgets_extra_and_disables_comms_over_subshells():
    text = (BINDER / "postBuild").read_text()
    assert re.search(r"pip install .*-e \"?\.\[widgets\]\"?", text)
    assert '"commsOverSubshells": "disabled"' in text
    assert os.access(BINDER / "postBuild", os.X_OK) or text.startswith("#!")


def _apt():
    return {ln.split("#")[0].strip() for ln in (BINDER / "apt.txt").read_text().splitlines()} - {""}


def test_apt_packages_include_the_solver_the_sample_ct_and_the_egl_libraries():
    assert {"calculix-ccx", "invesalius-examples", "libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libgbm1"} <= _apt()


def test_setup_script_installs_the_binder_packages():
    out = subprocess.run(["bash", "-c", "cd " + str(REPO) + " && "
                          "mapfile -t debs < <(sed -e 's/#.*//' -e '/^[[:space:]]*$/d' binder/apt.txt); "
                          "printf '%s\\n' \"${debs[@]}\""], capture_output=True, text=True, check=True).stdout
    assert set(out.split()) == _apt()
    assert "binder/apt.txt" in (BINDER / "setup.sh").read_text()


def test_the_binder_debian_packages_are_installed_here():
    missing = [p for p in sorted(_apt()) if subprocess.run(
        ["dpkg-query", "-W", "-f=${Status}", p], capture_output=True, text=True).stdout != "install ok installed"]
    assert not missing, f"run `bash binder/setup.sh`: missing Debian packages {missing}"


def test_start_script_sets_the_vtk_environment_and_runs_the_command(tmp_path):
    start = BINDER / "start"
    assert os.access(start, os.X_OK)
    env = {k: v for k, v in os.environ.items() if k not in ("VTK_DEFAULT_OPENGL_WINDOW", "VTK_WASM_DIR_OVERRIDE")}
    env["HOME"] = str(tmp_path)
    out = subprocess.run([str(start), "sh", "-c", 'echo "$VTK_DEFAULT_OPENGL_WINDOW|$VTK_WASM_DIR_OVERRIDE"'],
                         capture_output=True, text=True, env=env, check=True).stdout.strip()
    window, wasm = out.split("|")
    assert window == "vtkEGLRenderWindow"
    assert Path(wasm).is_dir() and Path(wasm).is_relative_to(tmp_path)


@pytest.mark.parametrize("name", ["requirements.txt", "apt.txt", "postBuild", "start"])
def test_binder_files_exist(name):
    assert (BINDER / name).is_file()


def test_readme_binder_badge_launches_the_source_repository_at_an_existing_notebook():
    from urllib.parse import quote

    source = _pyproject()["urls"]["Source"]
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    m = re.search(r"\(https://mybinder\.org/v2/git/([^/]+)/HEAD\?urlpath=lab/tree/([^)\s]+)\)", readme)
    assert m, "README has no mybinder.org badge"
    assert m.group(1) == quote(source, safe="")
    assert (REPO / m.group(2)).is_file()
