"""The teaching notebooks: committed clean, parameterised alike, and run top to bottom headless.

Every notebook opens with its title and then the parameters cell (tagged ``parameters``), which reads
``CTKIT_DATA`` ("phantom" or "cranium", the real head CT) and ``CTKIT_SMALL`` ("1": small, fast sizes)
from the environment. The slow tests run each notebook in a fresh kernel with ``CTKIT_SMALL=1``, once on
the phantom and once on the head CT (marked ``cranium``), in a temporary working folder. Students press
"Run All" again and again: on the phantom (and on its real scan), a notebook that left files in its working folder runs a
second time in the same folder and must pass again (a notebook that writes nothing there meets the same
state twice, so only these pay for a second run; the files written do not depend on the data set but
for the phantom's own volume in 01 and edit log in 04). The notebooks
of :data:`REAL_DATA` are about one real scan only: their ``CTKIT_DATA`` defaults to it and they run on it
alone (``09_real_vertebra``: the lumbar CT, marked ``lumbar``).
"""

import json
import os
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
IDS = [p.stem for p in NOTEBOOKS]

#: Notebooks about one real scan: notebook -> the ``CTKIT_DATA`` they run on (and default to).
REAL_DATA = {"09_real_vertebra": "lumbar"}
TAUGHT_ON_BOTH = [p for p in NOTEBOOKS if p.stem not in REAL_DATA]
ON_REAL = [p for p in NOTEBOOKS if p.stem in REAL_DATA]

#: Lines every parameters cell holds (the convention notebooks, tests and CI share); a notebook of
#: :data:`REAL_DATA` defaults to its scan instead of "phantom".
PARAMETER_LINES = (
    'DATA = os.environ.get("CTKIT_DATA", "phantom")',
    'SMALL = os.environ.get("CTKIT_SMALL", "0") == "1"',
)


def _parameter_lines(path: Path) -> tuple[str, ...]:
    real = REAL_DATA.get(path.stem)
    if real is None:
        return PARAMETER_LINES
    return (PARAMETER_LINES[0].replace('"phantom"', f'"{real}"'),) + PARAMETER_LINES[1:]


#: The status a widget of a notebook shows once the notebook ran: notebook -> {status CSS class: text}. 07 used
#: to end on "parameters changed since; run it again" (its last cell binned the materials without a new test).
END_STATUS = {"07_materials_and_fe": {"ctkit-material-status": "compression test done"}}


def widget_texts(nb, css_class: str) -> list[str]:
    """The values, at the end of the run, of the widgets with ``css_class`` (from the saved widget state)."""
    states = nb.metadata.get("widgets", {}).get("application/vnd.jupyter.widget-state+json", {}).get("state", {})
    return [m["state"].get("value") for m in states.values() if css_class in m["state"].get("_dom_classes", ())]


def check_end_status(name: str, nb) -> None:
    """The widgets' statuses of :data:`END_STATUS` once ``nb`` (executed) ran, and no output asking for a re-run."""
    for css_class, want in END_STATUS.get(name, {}).items():
        got = widget_texts(nb, css_class)
        assert got == [want], f"{name}: the widget's status ({css_class}) at the end is {got}, not [{want!r}]"
    if name in END_STATUS:
        stale = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" for o in c.get("outputs", [])
                 if "changed since" in json.dumps(o.get("text", "")) + json.dumps(o.get("data", {}))]
        assert not stale, f"{name}: cells {stale} say parameters changed since the last run"


def _cells(path: Path) -> list[dict]:
    return json.loads(path.read_text(encoding="utf-8"))["cells"]


def _source(cell: dict) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else src


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 9, [p.name for p in NOTEBOOKS]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_is_committed_clean(path):
    nb = json.loads(path.read_text(encoding="utf-8"))
    dirty = [i for i, c in enumerate(nb["cells"]) if c.get("outputs") or c.get("execution_count")]
    assert not dirty, f"{path.name}: cells {dirty} carry outputs; clear them before committing"
    assert "widgets" not in nb.get("metadata", {}), f"{path.name}: saved widget state; clear it before committing"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_opens_with_its_title_then_the_parameters_cell(path):
    cells = _cells(path)
    assert cells and cells[0]["cell_type"] == "markdown" and _source(cells[0]).lstrip().startswith("# "), (
        f"{path.name}: the first cell must be the title (a markdown '# ...' heading)")
    code = [c for c in cells if c["cell_type"] == "code"]
    assert code, f"{path.name}: no code cell"
    first = code[0]
    assert "parameters" in first.get("metadata", {}).get("tags", []), (
        f"{path.name}: the first code cell must be the parameters cell, tagged 'parameters'")
    src = _source(first)
    missing = [line for line in _parameter_lines(path) if line not in src]
    assert not missing, f"{path.name}: the parameters cell lacks {missing}"


def _run(path: Path, workdir: Path, data: str, **env_extra) -> float:
    """Execute ``path`` in a fresh kernel with CTKIT_DATA=data, CTKIT_SMALL=1; returns the seconds it took."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    env = dict(os.environ)
    env.update(CTKIT_DATA=data, CTKIT_SMALL="1", PYVISTA_OFF_SCREEN="true", **env_extra)
    # the kernel runs in a temporary folder: make the repository's packages importable from there
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    # as in a lecturer's JupyterLab: the notebook chooses its headless render window itself
    # (ctkit.render.off_screen, the widgets' scenes); conftest's choice for the test process stays out
    if os.environ.get("VTK_DEFAULT_OPENGL_WINDOW") == "vtkEGLRenderWindow" and not env.get("DISPLAY"):
        env.pop("VTK_DEFAULT_OPENGL_WINDOW")
    # under PYTEST_CURRENT_TEST ipykernel does not forward what C code writes to stderr (VTK's warnings)
    env.pop("PYTEST_CURRENT_TEST", None)
    client = NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(workdir)}})
    t0 = time.perf_counter()
    client.execute(env=env)  # raises CellExecutionError, with the cell and its traceback, on the first error
    seconds = time.perf_counter() - t0
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, f"{path.name} ({data}): {errors[0].get('ename')}: {errors[0].get('evalue')}"
    # a figure shown as its repr, not its picture (a slice widget's ipympl import before the first inline figure did that)
    textual = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" for o in c.get("outputs", [])
               if o.get("output_type") in ("display_data", "execute_result") and set(o.get("data", {})) == {"text/plain"}
               and o["data"]["text/plain"].startswith("<Figure size")]
    assert not textual, f"{path.name} ({data}): cells {textual} show '<Figure size ...>' instead of the figure"
    # VTK's complaint about a render window made for a display that is not there (a red box on the page)
    noisy = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" for o in c.get("outputs", [])
             if o.get("output_type") == "stream" and o.get("name") == "stderr" and "RenderWindow" in o.get("text", "")]
    assert not noisy, f"{path.name} ({data}): cells {noisy} print a VTK render window warning on stderr"
    check_end_status(path.stem, nb)
    return seconds


def _written(workdir: Path) -> list[str]:
    """The files a notebook left in its working folder, relative to it."""
    return sorted(str(p.relative_to(workdir)) for p in workdir.rglob("*") if p.is_file())


@pytest.mark.slow
@pytest.mark.parametrize("path", TAUGHT_ON_BOTH, ids=[p.stem for p in TAUGHT_ON_BOTH])
def test_notebook_runs_on_the_phantom(path, tmp_path, record_property):
    record_property("seconds", round(_run(path, tmp_path, "phantom"), 1))
    written = _written(tmp_path)
    record_property("written", len(written))
    if written:  # "Run All" a second time in the same folder: the files of the first run are there
        seconds = _run(path, tmp_path, "phantom")
        record_property("seconds_second_run", round(seconds, 1))
        print(f"{path.stem}: second run over {len(written)} files of the first: {seconds:.1f} s")


@pytest.mark.slow
@pytest.mark.cranium
@pytest.mark.parametrize("path", TAUGHT_ON_BOTH, ids=[p.stem for p in TAUGHT_ON_BOTH])
def test_notebook_runs_on_the_cranium(path, tmp_path, cranium_file, record_property):
    record_property("seconds", round(_run(path, tmp_path, "cranium", CTKIT_CRANIUM=str(cranium_file)), 1))


@pytest.mark.slow
@pytest.mark.lumbar
@pytest.mark.parametrize("path", ON_REAL, ids=[p.stem for p in ON_REAL])
def test_notebook_runs_on_its_real_scan(path, tmp_path, record_property):
    assert REAL_DATA[path.stem] == "lumbar"  # the only real scan such a notebook uses so far
    record_property("seconds", round(_run(path, tmp_path, "lumbar"), 1))
    if _written(tmp_path):  # "Run All" twice, as on the phantom
        record_property("seconds_second_run", round(_run(path, tmp_path, "lumbar"), 1))


def test_every_real_data_notebook_exists():
    assert set(REAL_DATA) <= set(IDS), sorted(set(REAL_DATA) - set(IDS))
