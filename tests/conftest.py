import os

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
# tests measure fTetWild itself: no meshes from the user's mesh cache (tests of the cache turn it on)
os.environ.setdefault("CTKIT_MESH_CACHE", "0")
# no B-spline solid in every pipeline run (10-40 s each); tests/test_pipeline_solid.py turns it back on
os.environ.setdefault("CTKIT_SOLID", "0")
if not os.environ.get("DISPLAY"):
    # headless: render through EGL rather than trying (and warning about) an X server
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import pytest  # noqa: E402


def _cranium_path():
    from ctkit.errors import MissingDataError

    try:
        from ctkit.data import cranium_path
    except ImportError:
        return None
    try:
        return cranium_path()
    except MissingDataError:
        return None


@pytest.fixture(scope="session")
def cranium_file():
    """Path of the real sample head CT (Debian package invesalius-examples).

    The test suite's set-up installs the package, so its absence is a failure,
    not a skip.
    """
    path = _cranium_path()
    if path is None:
        pytest.fail("Cranium.inv3 not found: run `bash binder/setup.sh` (installs invesalius-examples)")
    return path


@pytest.fixture(scope="session")
def cranium_project(cranium_file):
    from ctkit.io import read_inv3

    return read_inv3(cranium_file)
