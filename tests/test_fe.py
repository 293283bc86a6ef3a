"""A real solver reads the exported models: CalculiX runs, errors, and results back on the mesh."""

import shutil

import numpy as np
import pytest
import pyvista as pv

from ctkit import data
from ctkit.convert import image_to_local_grid, local_to_world
from ctkit.errors import InputError, MissingDependencyError, ParameterError
from ctkit.export import write_mesh
from ctkit.fe import CalculixError, attach_results, read_dat, read_frd, run_calculix, static_step
from ctkit.mesh import TET_FACES, boundary_faces, meshing_info, tetrahedralize



@pytest.fixture(scope="module")
def ccx():
    """CalculiX is a Debian package the test set-up installs; its absence is a failure, not a skip."""
    path = shutil.which("ccx")
    if path is None:
        pytest.fail("ccx not found: run `bash binder/setup.sh` (installs calculix-ccx)")
    return path


def faces_on_plane(mesh, axis, value, tol=1e-6):
    """(cell, local face) pairs of boundary faces lying on the plane x[axis] = value."""
    bf = boundary_faces(mesh)
    cells = np.asarray(mesh.cell_connectivity).reshape(mesh.n_cells, -1)[:, :4]
    x = mesh.points[cells[bf[:, 0][:, None], TET_FACES[bf[:, 1]]]][..., axis]
    return bf[np.all(np.abs(x - value) < tol, axis=1)]


@pytest.fixture(scope="module")
def tube():
    """The hollow-cylinder phantom (cortical tube along z) meshed with the fast preset."""
    ph = data.hollow_cylinder(size=(32, 32, 40), spacing=(1.0, 1.0, 1.0), marrow_label=False)
    surf = image_to_local_grid(ph.labels).contour([0.5], scalars="values")
    surf = local_to_world(surf, ph.labels).triangulate().clean()
    return tetrahedralize(surf, edge_length=3.0, quality="fast")


def test_compression_of_the_tube_phantom(ccx, tube, tmp_path):
    # fTetWild keeps the end planes within its envelope, not exactly: select within it
    tol = meshing_info(tube)["epsilon_mm"]
    z = tube.points[:, 2]
    z0, z1 = z.min(), z.max()
    bottom = np.nonzero(z < z0 + tol)[0]
    top = np.nonzero(z > z1 - tol)[0]
    top_faces = faces_on_plane(tube, 2, z1, tol)
    assert len(top_faces) > 0
    E, p = 1000.0, 1.0
    step = static_step(fixed=["BOTTOM"], pressures={"TOP": p})
    inp = write_mesh(tube, tmp_path / "tube.inp", materials=(E, 0.3), node_sets={"BOTTOM": bottom},
                     surfaces={"TOP": top_faces}, steps=step)
    run = run_calculix(inp, threads=1)
    assert run.ok and run.returncode == 0 and run.errors == ()
    assert run.workdir == tmp_path / "tube_ccx" and run.frd.exists() and run.log_path.exists()
    res = attach_results(tube, run)
    u = res.point_data["displacement"]
    assert u.shape == (tube.n_points, 3) and np.isfinite(u).all()
    np.testing.assert_array_equal(u[bottom], 0.0)
    # equilibrium: the reaction on the fixed nodes balances the pressure on the top faces
    cells = np.asarray(tube.cell_connectivity).reshape(-1, 4)
    tri = tube.points[cells[top_faces[:, 0][:, None], TET_FACES[top_faces[:, 1]]]]
    force = p * 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    (reaction,) = [b for b in read_dat(run.dat) if b.set == "BOTTOM"]
    assert reaction.values[0, 2] == pytest.approx(force, rel=1e-3)
    # the tube shortens as a bar would: u = F L / (E A), A = volume / length
    length = z1 - z0
    area = tube.volume / length
    assert u[top, 2].mean() == pytest.approx(-force * length / (E * area), rel=0.1)
    # compression everywhere, growing with the height
    assert (u[:, 2] <= 1e-6).all()
    assert np.corrcoef(z, u[:, 2])[0, 1] < -0.95


def test_two_part_conformal_model_in_series(ccx, tmp_path):
    """Stiff bone below a soft disc, nu = 0, top pushed down: the bar-in-series answer.

    u_z is piecewise linear in z and the load the bar needs is delta / (L1 / E1 A + L2 / E2 A).
    fTetWild keeps the boundary within its envelope (0.05 mm here), not exactly on the
    planes, hence the tolerances.
    """
    bone = pv.Box(bounds=(0, 10, 0, 10, 0, 10), level=2).triangulate()
    disc = pv.Box(bounds=(0, 10, 0, 10, 10, 20), level=2).triangulate()
    mesh = tetrahedralize({"bone": bone, "disc": disc}, edge_length=4.0, quality="fast", epsilon=0.05)
    z = mesh.points[:, 2]
    e_bone, e_disc, delta = 1000.0, 100.0, 0.11
    step = static_step(fixed=["BOTTOM"], displacements={"TOP": (3, -delta)})
    inp = write_mesh(mesh, tmp_path / "stack.inp", materials={"bone": (e_bone, 0.0), "disc": (e_disc, 0.0)},
                     node_sets={"BOTTOM": np.nonzero(z < 0.1)[0], "TOP": np.nonzero(z > 19.9)[0]}, steps=step)
    run = run_calculix(inp, workdir=tmp_path / "work")
    assert run.workdir == tmp_path / "work"
    u = attach_results(mesh, read_frd(run.frd)).point_data["displacement"]
    # 1 MPa through both: 0.01 mm in the bone, 0.1 mm in the disc
    expected = -np.where(z <= 10.0, z / e_bone, 10.0 / e_bone + (z - 10.0) / e_disc)
    np.testing.assert_allclose(u[:, 2], expected, atol=0.03 * delta)
    (reaction,) = [b for b in read_dat(run.dat) if b.set == "BOTTOM"]
    assert reaction.values[0, 2] == pytest.approx(delta / (10.0 / (e_bone * 100.0) + 10.0 / (e_disc * 100.0)), rel=0.03)


def test_inverted_element_is_reported_with_ccx_message(ccx, tmp_path):
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]])
    bad = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3], [0, 1, 2, 4]])}, pts)  # the second is inverted
    inp = write_mesh(bad, tmp_path / "bad.inp", materials=(1000.0, 0.3), node_sets={"FIX": [0, 1, 2]},
                     steps=static_step(fixed=["FIX"], forces={"FIX": (0.0, 0.0, 0.0)}))
    with pytest.raises(CalculixError, match=r"nonpositive jacobian determinant in element 2") as err:
        run_calculix(inp)
    assert "check_mesh" in str(err.value)
    assert err.value.run.status == "failed" and err.value.run.returncode != 0
    assert "nonpositive jacobian" in err.value.run.log


def test_missing_ccx_says_how_to_install(tmp_path, monkeypatch):
    inp = tmp_path / "x.inp"
    inp.write_text("*HEADING\n")
    with pytest.raises(MissingDependencyError, match="sudo apt-get install calculix-ccx"):
        run_calculix(inp, executable="ccx-that-does-not-exist")
    monkeypatch.delenv("CTKIT_CCX", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(MissingDependencyError, match="calculix-ccx"):
        run_calculix(inp)


def test_bad_arguments(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        run_calculix(tmp_path / "none.inp")
    other = tmp_path / "model.txt"
    other.write_text("")
    with pytest.raises(InputError, match=".inp"):
        run_calculix(other)
    inp = tmp_path / "m.inp"
    inp.write_text("*HEADING\n")
    with pytest.raises(ParameterError, match="timeout"):
        run_calculix(inp, timeout=0)
    with pytest.raises(ParameterError, match="threads"):
        run_calculix(inp, threads=0)
    with pytest.raises(ParameterError, match="degrees of freedom"):
        static_step(displacements={"TOP": (4, 0.1)})
    with pytest.raises(ParameterError, match="fx, fy, fz"):
        static_step(forces={"TOP": (1.0, 2.0)})



def test_progress_follows_ccx_stages_and_false_stops_it(ccx, tube, tmp_path):
    from ctkit.fe import SolveCancelled, compression_test

    seen = []
    res = compression_test(tube, materials=(1000.0, 0.3), progress=lambda f, m: seen.append((f, m)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and fractions[-1] == 1.0
    text = " | ".join(m for _, m in seen)
    # ccx's own stages, read from its output as it prints them
    for stage in ("writing the CalculiX model", "factoring the system of equations", "computing stresses",
                  "reading the results", "done: stiffness"):
        assert stage in text, text
    assert res.stiffness_N_per_mm > 0

    # a callback that says stop: ccx is stopped, no half-written results are left, the error says so
    with pytest.raises(SolveCancelled, match="stopped by the progress callback") as err:
        compression_test(tube, materials=(1000.0, 0.3), workdir=tmp_path / "stop",
                         progress=lambda f, m: "starting ccx" not in m)
    run = err.value.run
    assert run.status == "cancelled" and run.frd is None and run.dat is None
    assert not list((tmp_path / "stop" / "ccx").glob("*.frd"))
    with pytest.raises(ParameterError, match="progress"):
        run_calculix(tmp_path / "stop" / "compression.inp", progress="yes")


FRD = """\
    1C
    2C                             4                                     1
 -1         1 0.00000E+00 0.00000E+00 0.00000E+00
 -3
    1PSTEP                         1           1           1
  100CL  101 1.000000000           4                     0    1           1
 -4  DISP        4    1
 -5  D1          1    2    1    0
 -5  D2          1    2    2    0
 -5  D3          1    2    3    0
 -5  ALL         1    2    0    0    1ALL
 -1         1 0.00000E+00 0.00000E+00 0.00000E+00
 -1         4-2.60000E-03-2.60000E-03-7.42857E-04
 -3
    1PSTEP                         2           1           1
  100CL  101 1.000000000           4                     0    1           1
 -4  STRESS      6    1
 -5  SXX         1    4    1    1
 -5  SYY         1    4    2    2
 -5  SZZ         1    4    3    3
 -5  SXY         1    4    1    2
 -5  SYZ         1    4    2    3
 -5  SZX         1    4    3    1
 -1         4-4.28571E-01-4.28571E-01-1.00000E+00 0.00000E+00-1.00000E+00-1.00000E+00
 -3
 9999
"""


def test_read_frd_fixed_width_values(tmp_path):
    path = tmp_path / "job.frd"
    path.write_text(FRD)
    disp, stress = read_frd(path)
    assert disp.name == "DISP" and disp.components == ("D1", "D2", "D3") and disp.step == 1
    assert disp.time == 1.0
    np.testing.assert_array_equal(disp.nodes, [1, 4])
    np.testing.assert_allclose(disp.values[1], [-2.6e-3, -2.6e-3, -7.42857e-4])
    assert stress.components == ("SXX", "SYY", "SZZ", "SXY", "SYZ", "SZX")
    np.testing.assert_allclose(stress.values[0], [-0.428571, -0.428571, -1.0, 0.0, -1.0, -1.0])
    on = disp.on_points(5)
    assert np.isnan(on[1]).all() and on[3, 2] == pytest.approx(-7.42857e-4)
    mesh = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3]])}, np.eye(4, 3))
    res = attach_results(mesh, path)
    assert res.point_data["displacement"].shape == (4, 3) and res.point_data["stress"].shape == (4, 6)
    small = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 1]])}, np.eye(3))
    with pytest.raises(InputError, match="another model"):
        attach_results(small, path)
    with pytest.raises(InputError, match="step 5"):
        attach_results(mesh, path, step=5)
