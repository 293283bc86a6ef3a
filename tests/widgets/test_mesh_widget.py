"""MeshWidget: parameters, fTetWild runs with progress and cancel, the quality table, the cut view, highlights."""

import numpy as np
import pytest
import pyvista

from ctkit.errors import InputError, MeshingCancelled, ParameterError
from ctkit.mesh import PRESETS, check_mesh, meshing_info, orient_elements
from widgets.mesh import Cutter, MeshWidget, aim_camera

from ._helpers import changed, control, mime, pixels, round_trip

pyvista.OFF_SCREEN = True

VIEW = (220, 180)


def ball():
    return pyvista.Icosphere(radius=10.0, nsub=3)  # 20 mm across, ~1.3k triangles


def block():
    """Positively oriented tetrahedra filling a 10 x 10 x 10 mm box, two parts split at x = 5 mm."""
    grid, _ = orient_elements(pyvista.ImageData(dimensions=(6, 6, 6), spacing=(2.0, 2.0, 2.0)).to_tetrahedra())
    grid.cell_data["part"] = (grid.cell_centers().points[:, 0] > 5.0).astype(np.int32)
    grid.field_data["part_names"] = np.array(["left", "right"])
    return grid


def block_with_bad_elements():
    """``block()`` with a sliver (a warning: shape factor ~3e-5) and an inverted tetrahedron (an error)
    in front of it (towards -y, where the camera is)."""
    grid = block()
    pts = np.asarray(grid.points)
    cells = grid.cells_dict[pyvista.CellType.TETRA]
    sliver = np.array([[4, -3, 4], [6, -3, 4], [4, -3, 6], [6, -3 + 1e-5, 6]], float)
    inverted = np.array([[4, -3, 8], [6, -3, 8], [4, -1, 8], [4, -3, 10]], float)
    n = len(pts)
    cells = np.vstack([cells, [[n, n + 2, n + 1, n + 3]], [[n + 4, n + 6, n + 5, n + 7]]])
    out = pyvista.UnstructuredGrid({pyvista.CellType.TETRA: cells}, np.vstack([pts, sliver, inverted]))
    out.cell_data["part"] = np.r_[np.asarray(grid.cell_data["part"]), 0, 0].astype(np.int32)
    out.field_data["part_names"] = np.array(["left", "right"])
    return out


def orange(png: bytes) -> float:
    p = pixels(png)
    return float(((p[..., 0] > 150) & (p[..., 0] - p[..., 2] > 120) & (p[..., 1] > 60) & (p[..., 1] < 200)).mean())


def red(png: bytes) -> float:
    p = pixels(png)
    return float(((p[..., 0] > 120) & (p[..., 1] < 70) & (p[..., 2] < 70)).mean())


@pytest.fixture
def shown():
    w = MeshWidget(mesh=block(), view_size=VIEW)
    yield w
    w.close()


def test_preset_boxes_show_the_presets_values_and_no_magic_zero():
    """Edge length and envelope: "preset" ticked is None (the preset's value, shown greyed); unticked is the
    number typed, starting from the preset's."""
    w = MeshWidget(ball(), view_size=(80, 60))
    try:
        box, entry = control(w, "ctkit-mesh-edge-length-preset"), control(w, "ctkit-mesh-edge-length")
        diag = float(np.linalg.norm(np.subtract(ball().bounds[1::2], ball().bounds[0::2])))
        fast = PRESETS["fast"].edge_length_fac * diag
        assert box.value and entry.disabled and entry.value == pytest.approx(fast)
        assert f"{fast:.3g} mm" in box.tooltip
        w.set_params(quality="default")  # the entry shows the new preset's value
        assert entry.value == pytest.approx(PRESETS["default"].edge_length_fac * diag)
        box.value = False  # unticked: the preset's value becomes the parameter, to edit from
        assert not entry.disabled and w.get_params()["mesh__edge_length"] == pytest.approx(entry.value)
        entry.value = 2.5
        assert w.get_params()["mesh__edge_length"] == 2.5
        assert w.tetrahedralize_kwargs()["edge_length"] == 2.5
        box.value = True
        assert w.get_params()["mesh__edge_length"] is None and w.tetrahedralize_kwargs()["edge_length"] is None
        w.set_params(edge_length=3.0)  # from code: the box follows
        assert not box.value and entry.value == 3.0
        w.set_params(size_mode="target_elements")
        assert box.disabled and entry.disabled
    finally:
        w.close()


@pytest.fixture(scope="module")
def shared():
    w = MeshWidget(mesh=block(), view_size=(80, 60))
    yield w
    w.close()


def test_params_round_trip_and_observers():
    w = MeshWidget(ball(), view_size=VIEW)
    try:
        assert w.state == "idle" and w.stale and w._result is None  # no fTetWild in the constructor
        assert w.get_params() == {"mesh__quality": "fast", "mesh__engine": "ftetwild", "mesh__epsilon": None,
                                  "mesh__edge_length": None, "mesh__target_elements": None,
                                  "mesh__num_threads": None}
        assert w.get_view() == {"size_mode": "edge_length", "edge_length": None, "target_elements": 30000,
                                "clip_axis": "x", "clip_position": 0.5, "clip_mode": "crinkle", "clip_invert": False,
                                "color_by": "part", "opacity": 1.0}
        seen = []
        w.observe(seen.append)
        new = {"size_mode": "target_elements", "edge_length": 2.5, "target_elements": 5000, "quality": "default",
               "epsilon": 0.1, "engine": "auto", "clip_axis": "z", "clip_position": 0.25, "clip_mode": "exact",
               "clip_invert": True,
               "color_by": "min_dihedral", "opacity": 0.5}
        w.set_params(**new)
        assert {**w.get_view(), "quality": "default", "epsilon": 0.1, "engine": "auto"} == new
        assert w.get_params() == {"mesh__quality": "default", "mesh__engine": "auto", "mesh__epsilon": 0.1,
                                  "mesh__edge_length": None, "mesh__target_elements": 5000,
                                  "mesh__num_threads": None}
        assert len(seen) == 1 and seen[0]["name"] == "params" and seen[0]["new"] == new
        assert seen[0]["old"]["quality"] == "fast"
        assert w.tetrahedralize_kwargs() == {"quality": "default", "epsilon": 0.1, "target_elements": 5000,
                                             "conformal": True, "check_input": True, "num_threads": None,
                                             "engine": "auto"}
        w.set_params(engine="gmsh")
        assert control(w, "ctkit-mesh-quality").disabled and control(w, "ctkit-mesh-epsilon").disabled
        assert w.tetrahedralize_kwargs() == {"quality": "default", "target_elements": 5000, "conformal": True,
                                             "check_input": True, "num_threads": None, "engine": "gmsh"}
        w.set_params(engine="auto")
        control(w, "ctkit-mesh-clip-position").value = 0.75  # as the browser sets it
        assert seen[-1]["old"]["clip_position"] == 0.25 and seen[-1]["new"]["clip_position"] == 0.75
        assert not control(w, "ctkit-mesh-epsilon-preset").value and not control(w, "ctkit-mesh-epsilon").disabled
        control(w, "ctkit-mesh-epsilon-preset").value = True  # ticked: the preset's envelope, shown greyed
        assert w.get_params()["mesh__epsilon"] is None and seen[-1]["old"]["epsilon"] == 0.1
        diag = float(np.linalg.norm(np.subtract(ball().bounds[1::2], ball().bounds[0::2])))
        assert control(w, "ctkit-mesh-epsilon").value == pytest.approx(PRESETS["default"].epsilon_fac * diag)
        assert control(w, "ctkit-mesh-epsilon").disabled
        w.set_params(clip_axis="z")  # no change, no event
        assert len(seen) == 5  # new, engine gmsh, engine auto, clip position, epsilon
        assert round_trip(MeshWidget(ball(), view_size=(80, 60)), w.get_params()) == w.get_params()
        other = MeshWidget(ball(), view_size=(80, 60))
        other.set_params(**w.get_params(), **w.get_view())
        assert (other.get_params(), other.get_view()) == (w.get_params(), w.get_view())
        other.close()
        with pytest.raises(ParameterError, match="give one of them"):
            w.set_params(mesh__edge_length=2.0, mesh__target_elements=100)
        with pytest.raises(ParameterError, match="same parameter"):
            w.set_params(mesh__quality="fast", quality="fast")
    finally:
        w.close()


@pytest.mark.parametrize("key, value", [
    ("edge_length", -1.0), ("edge_length", "big"), ("epsilon", 0.0), ("target_elements", 5),
    ("target_elements", 1.5), ("quality", "best"), ("engine", "tetgen"), ("size_mode", "volume"), ("clip_axis", "w"),
    ("clip_position", 1.5), ("clip_mode", "slice"), ("clip_invert", "yes"), ("color_by", "E"), ("opacity", 0.0),
])
def test_bad_parameters_name_the_parameter(shared, key, value):
    before = shared.get_params(), shared.get_view()
    with pytest.raises(ParameterError, match=key):
        shared.set_params(**{"clip_position" if key != "clip_position" else "opacity": 0.1, key: value})
    assert (shared.get_params(), shared.get_view()) == before  # checked before anything changes


def test_unknown_parameter_and_inputs():
    w = MeshWidget(mesh=block(), view_size=(80, 60))
    try:
        with pytest.raises(ParameterError, match="edge_mm"):
            w.set_params(edge_mm=2.0)
        with pytest.raises(ParameterError, match="mesh only"):
            w.run()
    finally:
        w.close()
    with pytest.raises(ParameterError, match="surface_or_parts"):
        MeshWidget()
    with pytest.raises(ParameterError, match="surface_or_parts"):
        MeshWidget(np.zeros((3, 3)))


def test_run_gives_mesh_quality_table_and_histograms():
    w = MeshWidget(ball(), edge_length=4.0, epsilon=0.2, view_size=VIEW)
    try:
        before = w.preview_png()
        seen = []
        w.observe(seen.append)
        w.run(blocking=True)
        assert w.state == "done" and not w.stale
        mesh, report = w.result, w.report
        assert mesh.n_cells > 200 and report.n_elements == mesh.n_cells and report.n_errors == 0
        info = meshing_info(mesh)
        assert info["edge_length_mm"] == pytest.approx(4.0) and info["epsilon_mm"] == pytest.approx(0.2)
        assert list(mesh.cell_data) == ["part"]  # the metrics shown are not written into the result
        table = control(w, "ctkit-mesh-quality-table").value
        assert "<table" in table and "part1" in table and f"<td>{mesh.n_cells}</td>" in table
        assert w.histograms_png()[:4] == b"\x89PNG" and control(w, "ctkit-mesh-histograms").value == w.histograms_png()
        fractions = [f for f, _ in w.progress_log]
        assert fractions[-1] == 1.0 and fractions == sorted(fractions) and len(fractions) > 3
        assert control(w, "ctkit-mesh-progress").value == 1.0
        states = [(c["old"], c["new"]) for c in seen if c["name"] == "state"]
        assert states == [("idle", "running"), ("running", "done")]
        assert [c["new"] for c in seen if c["name"] == "result"] == [mesh.n_cells]
        assert f"{mesh.n_cells:,} elements" in control(w, "ctkit-mesh-status").value
        assert w.last_run["engine"] == "fTetWild" and " by fTetWild;" in control(w, "ctkit-mesh-status").value
        assert changed(before, w.preview_png()) > 0.02  # the cut mesh replaced the input surface
        w.set_params(edge_length=3.0)
        assert w.stale and "press Run" in control(w, "ctkit-mesh-status").value
        bundle = mime(w)
        assert "image/png" in bundle and "MeshWidget" in bundle["text/plain"]
    finally:
        w.close()


def test_the_status_says_which_mesher_ran_and_why_auto_chose_it():
    pytest.importorskip("gmsh", reason="the [gmsh] extra is part of the test set-up")
    w = MeshWidget(ball(), edge_length=4.0, engine="auto", view_size=(80, 60))
    try:
        w.run(blocking=True)
        status = control(w, "ctkit-mesh-status").value
        assert meshing_info(w.result)["engine"] == "gmsh" and w.last_run["engine"] == "Gmsh"
        assert " by Gmsh (auto: every surface is closed, manifold and free of self-intersections);" in status
        w.set_params(engine="ftetwild")  # asked for: no reason to give
        w.run(blocking=True)
        assert w.last_run == {**w.last_run, "engine": "fTetWild", "engine_reason": ""}
        assert " by fTetWild;" in control(w, "ctkit-mesh-status").value
    finally:
        w.close()
    holed = ball().clip(normal="z", origin=(0, 0, 8.0))  # open: auto takes fTetWild and says why
    w = MeshWidget(holed, edge_length=4.0, engine="auto", view_size=(80, 60))
    try:
        w.run(blocking=True)
        assert w.last_run["engine"] == "fTetWild"
        assert "by fTetWild (auto: part &#x27;part1&#x27; is not a clean closed surface" in \
            control(w, "ctkit-mesh-status").value
    finally:
        w.close()


def test_button_runs_in_the_background_and_cancel_stops_it():
    w = MeshWidget(ball(), edge_length=4.0, view_size=VIEW)
    try:
        control(w, "ctkit-mesh-run").click()
        assert w.wait(60)
        assert w.state == "done"
        first, first_epsilon = w.result, w.get_params()["mesh__epsilon"]
        w.set_params(epsilon=0.05)  # a longer run
        control(w, "ctkit-mesh-run").click()
        control(w, "ctkit-mesh-cancel").click()
        assert w.wait(60)
        assert w.state == "cancelled" and w._result is first and w.stale
        assert "cancelled" in control(w, "ctkit-mesh-status").value and control(w, "ctkit-mesh-error").value == ""
        with pytest.raises(MeshingCancelled, match="press Run or call run"):  # not a silent re-mesh
            w.result  # noqa: B018
        assert w.state == "cancelled" and w._result is first
        w.set_params(epsilon=first_epsilon)  # back to the parameters of the mesh kept
        assert w.result is first
    finally:
        w.close()


def test_ctkit_errors_are_shown_not_raised_from_the_button():
    w = MeshWidget(ball(), edge_length=50.0, view_size=VIEW)  # longer than the 20 mm ball
    try:
        control(w, "ctkit-mesh-run").click()
        assert w.wait(60)
        assert w.state == "failed" and "edge_length" in control(w, "ctkit-mesh-error").value
        with pytest.raises(ParameterError, match="edge_length"):
            w.run(blocking=True)  # from code it is raised too
    finally:
        w.close()
    open_surface = ball().clip(normal="z", origin=(0, 0, 5.0))  # a hole at the top
    w = MeshWidget(open_surface, edge_length=4.0, view_size=VIEW)
    try:
        control(w, "ctkit-mesh-run").click()
        assert w.wait(60)
        assert w.state == "failed" and "not closed" in control(w, "ctkit-mesh-error").value
        with pytest.raises(InputError):
            w.result  # noqa: B018
    finally:
        w.close()


def test_cut_position_axis_mode_and_colouring_change_the_view(shown):
    cutter = Cutter(shown.result)  # the mesh shown
    a = shown.preview_png()
    x = np.asarray(shown.result.points)[shown.result.cells_dict[pyvista.CellType.TETRA], 0]
    assert shown.last_update["n_cells_shown"] == int((x.min(axis=1) <= cutter.position_mm("x", 0.5)).sum())
    shown.set_params(clip_position=0.9)
    b = shown.preview_png()
    assert changed(a, b) > 0.01
    shown.set_params(clip_position=0.5, clip_mode="exact")
    assert changed(a, shown.preview_png()) > 0.002  # the cut face runs through the elements
    shown.set_params(clip_mode="crinkle", clip_axis="z")
    assert changed(a, shown.preview_png()) > 0.01
    shown.set_params(clip_axis="x", color_by="scaled_jacobian")
    assert changed(a, shown.preview_png()) > 0.02
    assert "scaled Jacobian" in shown.colour_bars
    shown.set_params(color_by="part")
    assert shown.colour_bars == ()
    assert changed(a, shown.preview_png()) < 0.003  # back where it started
    shown.set_params(clip_mode="off")
    assert shown.last_update["n_cells_shown"] == shown.result.n_cells


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_the_cut_view_frames_a_long_block_whole(axis):
    # 8 x 8 x 16 mm (the material widget's prism, 2:1): seen side on, a fixed zoom cut its ends off
    box = pyvista.Box(bounds=(2.0, 10.0, 2.0, 10.0, 2.0, 18.0))
    pl = pyvista.Plotter(off_screen=True, window_size=(160, 120))
    try:
        pl.set_background("white")
        pl.add_mesh(box, color="black", lighting=False, reset_camera=False)
        aim_camera(pl, box.bounds, axis=axis)
        dark = np.asarray(pl.screenshot(return_img=True)).max(axis=2) < 128
    finally:
        pl.close()
    rows, cols = np.nonzero(dark)
    assert rows.size, "nothing drawn"
    # every edge of the block is inside the picture, with a margin, and it fills it (not a dot far away)
    assert rows.min() >= 2 and rows.max() <= 117 and cols.min() >= 2 and cols.max() <= 157, (
        axis, (rows.min(), rows.max()), (cols.min(), cols.max()))
    assert max((rows.max() - rows.min()) / 120, (cols.max() - cols.min()) / 160) > 0.75


def test_flagged_elements_are_highlighted():
    bad = block_with_bad_elements()
    report = check_mesh(bad)
    assert report.warning_ids.tolist() == [bad.n_cells - 2] and report.error_ids.tolist() == [bad.n_cells - 1]
    w = MeshWidget(mesh=bad, clip_mode="off", view_size=VIEW)
    clean = MeshWidget(mesh=block(), clip_mode="off", view_size=VIEW)
    try:
        assert w.state == "done" and not w.stale
        assert w.highlighted["warnings"].tolist() == report.warning_ids.tolist()
        assert w.highlighted["errors"].tolist() == report.error_ids.tolist()
        legend = control(w, "ctkit-mesh-legend").value
        assert "1 warnings" in legend and "1 errors" in legend
        png = w.preview_png()
        assert orange(png) > 0.002 and red(png) > 0.002
        assert orange(clean.preview_png()) == 0.0 and red(clean.preview_png()) == 0.0
        w.set_params(clip_mode="crinkle", clip_position=0.0)  # almost all cut away: the flagged ones stay
        png = w.preview_png()
        assert orange(png) > 0.002 and red(png) > 0.002
    finally:
        w.close()
        clean.close()


def test_a_background_run_renders_on_the_kernel_loop():
    import asyncio
    import threading

    async def main():
        w = MeshWidget(ball(), edge_length=4.0, view_size=VIEW)
        before = w.preview_png()
        renders = []
        original = w._view_job

        def job():
            renders.append(threading.current_thread() is threading.main_thread())
            original()

        w._view_job = job
        control(w, "ctkit-mesh-run").click()
        for _ in range(600):  # up to 60 s
            await asyncio.sleep(0.1)
            if w.state != "running" and renders:
                break
        return w, before, renders

    w, before, renders = asyncio.run(main())
    try:
        assert w.state == "done" and renders and all(renders)  # rendered on the main thread, by its loop
        assert w._scene.runner.stats["dispatched"] >= 1
        assert changed(before, w.preview_png()) > 0.02
    finally:
        w.close()
