"""HU -> density -> modulus: calibration, laws and per-element mapping against analytic answers."""

import math

import numpy as np
import pytest
import pyvista as pv
import SimpleITK as sitk

from ctkit.convert import array_to_image, index_to_world, geometry
from ctkit.errors import CTKitWarning, InputError, ParameterError
from ctkit.material import (LAWS, Calibration, PiecewiseLaw, PowerLaw, bin_moduli, convert_density,
                            map_material, tet_sample_points)


def ct_of(fn, size=(40, 40, 40), spacing=(0.5, 0.5, 0.5)):
    """CT whose voxel values are fn(world x, y, z), as float then int16-free (float32 kept)."""
    img = array_to_image(np.zeros(tuple(reversed(size)), np.float32), spacing=spacing)
    k, j, i = np.indices(tuple(reversed(size)))
    w = index_to_world(geometry(img), np.column_stack([i.ravel(), j.ravel(), k.ravel()]))
    arr = fn(w[:, 0], w[:, 1], w[:, 2]).reshape(tuple(reversed(size))).astype(np.float32)
    return array_to_image(arr, spacing=spacing)


def cube_mesh(origin=(3.0, 3.0, 3.0), n=4, h=3.0):
    return pv.ImageData(dimensions=(n, n, n), spacing=(h, h, h), origin=origin).to_tetrahedra()


def test_sample_points_are_an_exact_rule_for_linear_fields():
    for n in (1, 8, 64, 512):
        b = tet_sample_points(n)
        assert b.shape[1] == 4 and np.all(b >= 0)
        np.testing.assert_allclose(b.sum(axis=1), 1.0)
        np.testing.assert_allclose(b.mean(axis=0), 0.25)
    # second moments converge to the exact 1/10 (quadratic fields)
    errs = [abs((tet_sample_points(n)[:, 1] ** 2).mean() - 0.1) for n in (8, 64, 512)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3


def test_constant_hu_gives_the_law_value():
    ct = ct_of(lambda x, y, z: np.full_like(x, 800.0))
    cal = Calibration.linear(0.0008, 0.01, density="apparent")
    law = LAWS["morgan2003_vertebra"]
    out = map_material(cube_mesh(), ct, calibration=cal, law=law)
    expected = 4730.0 * (0.0008 * 800 + 0.01) ** 1.56
    np.testing.assert_allclose(out.cell_data["E"], expected, rtol=0.005)
    np.testing.assert_allclose(out.cell_data["HU"], 800.0, rtol=1e-6)
    assert set(out.cell_data.keys()) >= {"HU", "density", "E", "nu"}
    assert "Morgan" in out.field_data["material_law"][0]


def mean_power_over_tet(f, b):
    """Exact mean of f^b over a tetrahedron with (distinct) linear vertex values f (divided differences)."""
    total = 0.0
    for i in range(4):
        denom = np.prod([f[i] - f[j] for j in range(4) if j != i])
        total += f[i] ** (b + 3) / denom
    return 6.0 * total / ((b + 1) * (b + 2) * (b + 3))


def test_linear_ramp_matches_the_analytic_integral_of_the_law():
    grad = np.array([40.0, 17.0, 9.0])  # HU per mm, not axis-aligned: vertex values all differ
    ct = ct_of(lambda x, y, z: 200.0 + grad[0] * x + grad[1] * y + grad[2] * z)
    cal = Calibration.linear(0.001, 0.05, density="apparent")
    law = PowerLaw(3000.0, 2.0, density="apparent")
    mesh = cube_mesh()
    out = map_material(mesh, ct, calibration=cal, law=law, method="E-integral")
    pts = np.asarray(mesh.points, float)
    tets = mesh.cells_dict[pv.CellType.TETRA]
    rho_vertices = cal(200.0 + pts @ grad)[tets]
    exact = np.array([3000.0 * mean_power_over_tet(r, 2.0) for r in rho_vertices])
    np.testing.assert_allclose(out.cell_data["E"], exact, rtol=0.01)
    # averaging HU first underestimates E for a convex law (Jensen): the bias the E-integral avoids
    hu_mean = map_material(mesh, ct, calibration=cal, law=law, method="HU-mean")
    assert np.all(hu_mean.cell_data["E"] <= out.cell_data["E"] + 1e-9)


def test_sampling_reads_only_the_mesh_box_with_the_same_values_as_the_whole_volume():
    """HU come from the box the mesh reaches; at the volume's last voxels too, they equal full-volume interpolation."""
    from scipy import ndimage

    rng = np.random.default_rng(3)
    arr = rng.normal(300.0, 200.0, (20, 22, 24)).astype(np.float32)
    ct = array_to_image(arr, spacing=(0.5, 0.5, 0.5))
    for origin in ((0.0, 0.0, 0.0), (4.0, 5.0, 3.0), (11.5 - 3.0, 10.5 - 3.0, 9.5 - 3.0)):  # last: ends on the far corner
        mesh = cube_mesh(origin=origin, n=3, h=1.5)
        out = map_material(mesh, ct, calibration=Calibration.nominal(), law="morgan2003_vertebra", n_samples=8)
        pts = np.asarray(mesh.points, float)[mesh.cells_dict[pv.CellType.TETRA]]
        world = np.einsum("sk,mkd->msd", tet_sample_points(8), pts).reshape(-1, 3)
        idx = np.clip(world / 0.5, 0, np.array([23, 21, 19]))[:, ::-1].T
        full = ndimage.map_coordinates(arr, idx, order=1, mode="nearest", prefilter=False).reshape(-1, 8).mean(axis=1)
        np.testing.assert_allclose(out.cell_data["HU"], full, rtol=1e-6, atol=1e-3)


def test_density_conversions_and_calibration_definitions():
    assert float(convert_density(1.0, "ash", "apparent")) == pytest.approx(1 / 0.6)
    r = np.array([0.1, 0.5, 1.2])
    np.testing.assert_allclose(convert_density(convert_density(r, "qct", "apparent"), "apparent", "qct"), r)
    cal = Calibration.linear(0.001, 0.0, density="qct").to("apparent")
    np.testing.assert_allclose(cal(np.array([0.0, 1000.0])), convert_density([0.0, 1.0], "qct", "apparent"))
    with pytest.raises(ParameterError, match="density"):
        convert_density(1.0, "wet", "ash")


def test_calibration_from_phantom_inserts():
    # five inserts along x with HU = 1000 * rho + 20 (plus noise)
    rhos = [0.0, 0.1, 0.2, 0.4, 0.8]
    arr = np.zeros((20, 20, 110), np.float32)
    rng = np.random.default_rng(1)
    for n, rho in enumerate(rhos):
        arr[:, :, n * 22:(n + 1) * 22] = 1000 * rho + 20
    arr += rng.normal(0, 5, arr.shape).astype(np.float32)
    ct = array_to_image(arr, spacing=(1, 1, 1))
    rois = [((n * 22 + 11, 10, 10), 4.0) for n in range(5)]
    cal = Calibration.from_phantom(ct, rois, rhos)
    assert cal.slope == pytest.approx(0.001, rel=0.01)
    assert cal.intercept == pytest.approx(-0.02, abs=0.003)
    assert cal.r2 > 0.999
    with pytest.raises(ParameterError, match="at least two"):
        Calibration.from_phantom(ct, rois[:1], rhos[:1])
    with pytest.raises(ParameterError, match="one ROI per insert"):
        Calibration.from_phantom(ct, rois, rhos[:3])
    with pytest.raises(ParameterError, match="holds no voxel"):
        Calibration.from_phantom(ct, [((500, 500, 500), 2.0), rois[1]], rhos[:2])


def test_piecewise_law_and_presets():
    low = PowerLaw(1000.0, 1.0, density="apparent")
    high = PowerLaw(2000.0, 2.0, density="apparent")
    pw = PiecewiseLaw((low, high), (0.5,))
    np.testing.assert_allclose(pw(np.array([0.25, 1.0])), [250.0, 2000.0])
    with pytest.raises(ParameterError, match="breaks"):
        PiecewiseLaw((low, high), ())
    for name, preset in LAWS.items():
        assert preset.reference, name
        assert preset(1.0) > 0


def test_binning_by_count_and_by_gap():
    E = np.array([100.0, 105.0, 300.0, 310.0, 900.0, 50.0])
    idx, vals = bin_moduli(E, gap=20.0)
    assert len(vals) == 4 and idx[0] == idx[1] and idx[2] == idx[3] and idx[5] == 0
    idx, vals = bin_moduli(E, n_bins=3)
    assert len(vals) == 3 and np.all(np.diff(vals) > 0)
    with pytest.raises(ParameterError, match="exactly one"):
        bin_moduli(E)
    ct = ct_of(lambda x, y, z: 100.0 + 30.0 * x)
    out = map_material(cube_mesh(), ct, calibration=Calibration.nominal(), law="morgan2003_pooled", n_bins=4)
    assert len(np.unique(out.cell_data["E"])) == 4
    assert "E_element" in out.cell_data and out.field_data["material_E"].size == 4


def test_bad_input():
    ct = ct_of(lambda x, y, z: np.full_like(x, 500.0), size=(10, 10, 10))
    inside = cube_mesh(origin=(1.0, 1.0, 1.0), n=2, h=2.0)
    with pytest.raises(InputError, match="outside the CT volume"):
        map_material(cube_mesh(origin=(50.0, 0, 0)), ct, calibration=Calibration.nominal(), law="morgan2003_pooled")
    with pytest.raises(ParameterError, match="method"):
        map_material(inside, ct, calibration=Calibration.nominal(), law="morgan2003_pooled", method="mean")
    with pytest.raises(ParameterError, match="presets"):
        map_material(inside, ct, calibration=Calibration.nominal(), law="hooke")
    with pytest.raises(ParameterError, match="slope must be positive"):
        Calibration.linear(-0.001, 0.0)
    with pytest.raises(ParameterError, match="tetrahedra"):
        map_material(pv.ImageData(dimensions=(3, 3, 3)).cast_to_unstructured_grid(), ct,
                     calibration=Calibration.nominal(), law="morgan2003_pooled")
    # a law that goes negative in the data range is refused, naming the range; validate=False floors it
    neg = PowerLaw(100.0, 1.0, c=-500.0, density="qct", e_min=1.0)
    with pytest.raises(ParameterError, match=r"at or below 0.*densities 0\.5"):
        map_material(inside, ct, calibration=Calibration.nominal(), law=neg)
    neg = PowerLaw(100.0, 1.0, c=-500.0, density="qct", e_min=1.0, validate=False)
    with pytest.warns(CTKitWarning, match="floored at e_min"):
        out = map_material(inside, ct, calibration=Calibration.nominal(), law=neg)
    assert np.all(out.cell_data["E"] == 1.0)
    before = inside.copy()
    map_material(inside, ct, calibration=Calibration.nominal(), law="morgan2003_pooled")
    assert inside == before and "E" not in inside.cell_data  # the input is untouched
