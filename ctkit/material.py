"""From CT intensity to elastic modulus per element: calibration, density-modulus laws, mapping.

The chain is HU -> density (a calibration, ideally fitted to a phantom scanned
with the patient) -> elastic modulus (an empirical power law for the site and
density definition) -> one modulus per tetrahedron. Densities are in g/cm^3,
moduli in MPa.

Density definitions (they differ by tens of percent; a law is only valid
with the one it was fitted to):

* ``"qct"``: equivalent mineral density from a QCT calibration phantom
  (K2HPO4 or hydroxyapatite equivalent);
* ``"ash"``: ash density (mineral mass per bulk volume);
* ``"apparent"``: wet apparent density (wet mass per bulk volume).

Conversions (Schileo et al. 2008, J Biomech 41:2483-2491):
``rho_ash = 0.877 * rho_qct + 0.079`` and ``rho_ash / rho_app = 0.6``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pyvista as pv
import SimpleITK as sitk

from .convert import geometry, image_to_array, world_to_index
from .errors import CTKitWarning, InputError, ParameterError

__all__ = [
    "DENSITY_KINDS",
    "convert_density",
    "Calibration",
    "PowerLaw",
    "PiecewiseLaw",
    "LAWS",
    "law",
    "tet_sample_points",
    "map_material",
    "bin_moduli",
]

DENSITY_KINDS = ("qct", "ash", "apparent")
_ASH_PER_QCT = (0.877, 0.079)  # rho_ash = a * rho_qct + b
_ASH_PER_APP = 0.6


def convert_density(rho, source: str, target: str):
    """Convert densities (g/cm^3) between ``"qct"``, ``"ash"`` and ``"apparent"``.

    Uses Schileo et al. (2008): ``rho_ash = 0.877 rho_qct + 0.079`` and
    ``rho_ash = 0.6 rho_app``.

    Examples
    --------
    >>> round(float(convert_density(1.0, "qct", "apparent")), 4)
    1.5933
    """
    for name, kind in (("source", source), ("target", target)):
        if kind not in DENSITY_KINDS:
            raise ParameterError(f"{name} density {kind!r} unknown; use one of {DENSITY_KINDS}")
    rho = np.asarray(rho, dtype=float)
    if source == target:
        return rho
    a, b = _ASH_PER_QCT
    ash = {"qct": lambda r: a * r + b, "ash": lambda r: r, "apparent": lambda r: _ASH_PER_APP * r}[source](rho)
    return {"qct": lambda r: (r - b) / a, "ash": lambda r: r, "apparent": lambda r: r / _ASH_PER_APP}[target](ash)


@dataclass(frozen=True)
class Calibration:
    """A linear HU -> density calibration, ``rho = slope * HU + intercept`` (g/cm^3).

    Attributes
    ----------
    slope : float
        g/cm^3 per HU.
    intercept : float
        g/cm^3 at 0 HU.
    density : {"qct", "ash", "apparent"}
        The density definition the calibration gives.
    r2 : float or None
        Coefficient of determination of the fit (phantom calibrations).
    source : str
        Where the numbers come from.
    """

    slope: float
    intercept: float
    density: str = "qct"
    r2: float | None = None
    source: str = "user"

    def __post_init__(self):
        if not (math.isfinite(self.slope) and math.isfinite(self.intercept)):
            raise ParameterError(f"calibration slope and intercept must be finite, got {self.slope}, {self.intercept}")
        if self.slope <= 0:
            raise ParameterError(
                f"calibration slope must be positive (density rises with HU), got {self.slope}"
            )
        if self.density not in DENSITY_KINDS:
            raise ParameterError(f"density {self.density!r} unknown; use one of {DENSITY_KINDS}")

    @classmethod
    def linear(cls, slope: float, intercept: float, density: str = "qct") -> "Calibration":
        """A calibration from known coefficients (e.g. the scanner's phantom report)."""
        return cls(float(slope), float(intercept), density, None, "linear")

    @classmethod
    def nominal(cls) -> "Calibration":
        """An approximation for scans without a phantom: 0 g/cm^3 at 0 HU, 1 g/cm^3 per 1000 HU (QCT-equivalent).

        Real scanners differ by 10-20%: calibrate with a phantom where the
        moduli matter.
        """
        return cls(0.001, 0.0, "qct", None, "nominal (1 g/cm^3 per 1000 HU)")

    @classmethod
    def from_phantom(cls, volume: sitk.Image, rois, known_densities: Sequence[float], *,
                     density: str = "qct") -> "Calibration":
        """Fit the line to the mean HU of calibration-phantom inserts.

        Parameters
        ----------
        volume : SimpleITK.Image
            CT (HU) showing the phantom.
        rois : list of (center_mm, radius_mm) spheres, or a label image
            One region per insert; for a label image, labels 1..n in the order
            of ``known_densities``.
        known_densities : sequence of float
            Each insert's density in g/cm^3.

        Returns
        -------
        Calibration
            With ``r2`` of the fit.
        """
        rho = np.asarray(known_densities, dtype=float)
        if rho.size < 2:
            raise ParameterError(
                f"a calibration needs at least two inserts of different density, got {rho.size}"
            )
        means = _roi_means(volume, rois, rho.size)
        if np.ptp(means) == 0:
            raise ParameterError("all calibration inserts have the same mean HU; check the ROIs")
        slope, intercept = np.polyfit(means, rho, 1)
        pred = slope * means + intercept
        ss_res = float(np.sum((rho - pred) ** 2))
        ss_tot = float(np.sum((rho - rho.mean()) ** 2))
        r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0
        return cls(float(slope), float(intercept), density, r2, f"phantom fit over {rho.size} inserts")

    def __call__(self, hu):
        """Density (g/cm^3) of HU values."""
        return self.slope * np.asarray(hu, dtype=float) + self.intercept

    def to(self, density: str) -> "Calibration":
        """The same calibration giving another density definition (the relations are linear)."""
        d0 = convert_density(self.intercept, self.density, density)
        d1 = convert_density(self.slope + self.intercept, self.density, density)
        return Calibration(float(d1 - d0), float(d0), density, self.r2, f"{self.source}, as {density}")


def _roi_means(volume: sitk.Image, rois, n: int) -> np.ndarray:
    arr = image_to_array(volume).astype(float)
    if isinstance(rois, sitk.Image):
        lab = image_to_array(rois)
        if lab.shape != arr.shape:
            raise ParameterError("the ROI label image is not on the volume's grid")
        means = []
        for k in range(1, n + 1):
            sel = lab == k
            if not sel.any():
                raise ParameterError(f"calibration ROI label {k} is empty")
            means.append(arr[sel].mean())
        return np.array(means)
    rois = list(rois)
    if len(rois) != n:
        raise ParameterError(f"{len(rois)} ROIs for {n} known densities; give one ROI per insert")
    g = geometry(volume)
    k, j, i = np.indices(arr.shape)
    means = []
    for idx, (center, radius) in enumerate(rois):
        c = world_to_index(g, np.asarray(center, float)[None])[0]
        r_vox = float(radius) / np.asarray(g.spacing)
        d2 = ((i - c[0]) / r_vox[0]) ** 2 + ((j - c[1]) / r_vox[1]) ** 2 + ((k - c[2]) / r_vox[2]) ** 2
        sel = d2 <= 1.0
        if not sel.any():
            raise ParameterError(f"calibration ROI {idx} (centre {tuple(center)} mm) holds no voxel; is it inside the volume?")
        means.append(arr[sel].mean())
    return np.array(means)


@dataclass(frozen=True)
class PowerLaw:
    """E = c + a * rho^b  (E in MPa, rho in g/cm^3 of the law's density definition).

    Attributes
    ----------
    a, b, c : float
        Coefficient, exponent and offset.
    density : str
        Density definition the law was fitted to.
    nu : float
        Poisson's ratio to use with it.
    e_min : float
        Floor (MPa) for near-empty elements (partial volume, marrow).
    reference : str
        Citation.
    validate : bool
        Refuse a law no bone follows: a coefficient ``a`` or exponent ``b``
        that is not above 0 (the modulus would not rise with density), and,
        when mapping, moduli at or below 0 for positive densities or above
        1e6 MPa. Pass ``validate=False`` to use such a law on purpose (its
        moduli are then floored at ``e_min`` with a warning). NaN and
        infinite parameters are refused either way.

    Examples
    --------
    >>> PowerLaw(4730.0, 1.56)(0.5).round(1)
    np.float64(1604.2)
    >>> PowerLaw(4730.0, -1.56)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: PowerLaw exponent b = -1.56: ...
    """

    a: float
    b: float
    c: float = 0.0
    density: str = "apparent"
    nu: float = 0.3
    e_min: float = 1.0
    reference: str = ""
    validate: bool = True

    def __post_init__(self):
        if self.density not in DENSITY_KINDS:
            raise ParameterError(f"density {self.density!r} unknown; use one of {DENSITY_KINDS}")
        for name in ("a", "b", "c", "e_min"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
                raise ParameterError(f"PowerLaw {name} must be a finite number, got {value!r}")
        if not 0 <= self.nu < 0.5:
            raise ParameterError(f"Poisson's ratio nu must be in [0, 0.5), got {self.nu}")
        if not self.e_min > 0:
            raise ParameterError(
                f"PowerLaw e_min = {self.e_min:g} MPa: the floor for near-empty elements must be above 0 "
                "(a zero modulus makes the FE model singular); the usual value is 1 MPa"
            )
        if self.validate:
            for name, value, meaning in (("coefficient a", self.a, "MPa"), ("exponent b", self.b, "")):
                if not value > 0:
                    raise ParameterError(
                        f"PowerLaw {name} = {value:g}{' ' + meaning if meaning else ''}: the modulus of bone rises "
                        "with density, so a and b must be above 0 (e.g. Morgan 2003 vertebra: a = 4730 MPa, "
                        "b = 1.56); pass validate=False to use this law on purpose"
                    )

    def __call__(self, rho):
        rho = np.asarray(rho, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):  # only an overridden law (b <= 0) meets 0 ** b
            return self.c + self.a * np.power(np.clip(rho, 0.0, None), self.b)

    def describe(self) -> str:
        """One-line formula with units and reference."""
        off = f"{self.c:g} + " if self.c else ""
        return f"E = {off}{self.a:g} * rho_{self.density}^{self.b:g} MPa ({self.reference or 'user law'})"


@dataclass(frozen=True)
class PiecewiseLaw:
    """Different power laws over density ranges: ``laws[i]`` applies for ``breaks[i-1] <= rho < breaks[i]``.

    All pieces must share one density definition. ``breaks`` has one entry
    fewer than ``laws``.
    """

    laws: tuple[PowerLaw, ...]
    breaks: tuple[float, ...]
    reference: str = ""
    nu: float = 0.3
    e_min: float = 1.0
    validate: bool = True

    def __post_init__(self):
        if not all(isinstance(p, PowerLaw) for p in self.laws):
            raise ParameterError("the pieces of a PiecewiseLaw must be PowerLaw objects")
        if not all(isinstance(b, (int, float, np.floating, np.integer)) and math.isfinite(b) and b > 0
                   for b in self.breaks):
            raise ParameterError(f"breaks must be finite densities above 0 g/cm^3, got {self.breaks}")
        if not (math.isfinite(self.e_min) and self.e_min > 0):
            raise ParameterError(f"PiecewiseLaw e_min must be a finite modulus above 0 MPa, got {self.e_min}")
        if not 0 <= self.nu < 0.5:
            raise ParameterError(f"Poisson's ratio nu must be in [0, 0.5), got {self.nu}")
        if len(self.laws) != len(self.breaks) + 1:
            raise ParameterError(f"{len(self.laws)} laws need {len(self.laws) - 1} breaks, got {len(self.breaks)}")
        if any(b1 <= b0 for b0, b1 in zip(self.breaks, self.breaks[1:])):
            raise ParameterError(f"breaks must increase, got {self.breaks}")
        if len({law.density for law in self.laws}) != 1:
            raise ParameterError("all pieces of a piecewise law must use the same density definition")
        if self.validate:
            for k, rho in enumerate(self.breaks):
                below, above = float(self.laws[k](rho)), float(self.laws[k + 1](rho))
                if above < below * (1 - 1e-2):
                    raise ParameterError(
                        f"PiecewiseLaw drops from {below:.4g} to {above:.4g} MPa at the break rho = {rho:g} g/cm^3; "
                        "the modulus of bone rises with density: check the pieces and breaks "
                        "(or pass validate=False to use this law on purpose)"
                    )

    @property
    def density(self) -> str:
        return self.laws[0].density

    def __call__(self, rho):
        rho = np.asarray(rho, dtype=float)
        piece = np.searchsorted(np.asarray(self.breaks), rho, side="right")
        out = np.empty_like(rho)
        for i, law_i in enumerate(self.laws):
            sel = piece == i
            out[sel] = law_i(rho[sel])
        return out

    def describe(self) -> str:
        parts = [law_i.describe() for law_i in self.laws]
        return f"piecewise at rho = {self.breaks}: " + "; ".join(parts)


_MORGAN = "Morgan, Bayraktar & Keaveny 2003, J Biomech 36:897-904"
#: Cited density-modulus laws (MPa, g/cm^3).
LAWS: dict[str, PowerLaw] = {
    "morgan2003_vertebra": PowerLaw(4730.0, 1.56, density="apparent", reference=_MORGAN + ", vertebra"),
    "morgan2003_femoral_neck": PowerLaw(6850.0, 1.49, density="apparent", reference=_MORGAN + ", femoral neck"),
    "morgan2003_trochanter": PowerLaw(15010.0, 2.18, density="apparent", reference=_MORGAN + ", greater trochanter"),
    "morgan2003_tibia": PowerLaw(15520.0, 1.93, density="apparent", reference=_MORGAN + ", proximal tibia"),
    "morgan2003_pooled": PowerLaw(8920.0, 1.83, density="apparent", reference=_MORGAN + ", pooled sites"),
    "keller1994_femur": PowerLaw(10500.0, 2.29, density="ash",
                                 reference="Keller 1994, J Biomech 27:1159-1168, femur (ash density)"),
}


def law(name: str) -> PowerLaw:
    """A preset of :data:`LAWS` by name, with a clear error for unknown names."""
    if name not in LAWS:
        raise ParameterError(f"law {name!r} unknown; presets are {sorted(LAWS)}")
    return LAWS[name]


def _red_refine(tets: np.ndarray) -> np.ndarray:
    """Bey's red refinement: every tetrahedron (k, 4, 4) into 8 children of equal volume."""
    x0, x1, x2, x3 = (tets[:, i] for i in range(4))
    m = lambda a, b: (a + b) / 2.0  # noqa: E731
    x01, x02, x03, x12, x13, x23 = m(x0, x1), m(x0, x2), m(x0, x3), m(x1, x2), m(x1, x3), m(x2, x3)
    children = [
        (x0, x01, x02, x03), (x01, x1, x12, x13), (x02, x12, x2, x23), (x03, x13, x23, x3),
        # the inner octahedron, cut along its x02-x13 diagonal
        (x01, x02, x03, x13), (x01, x02, x12, x13), (x02, x03, x13, x23), (x02, x12, x13, x23),
    ]
    return np.concatenate([np.stack(c, axis=1) for c in children])


def tet_sample_points(n: int) -> np.ndarray:
    """Barycentric coordinates (N, 4) of equal-weight points filling a tetrahedron evenly.

    The points are the centroids of the 8^L equal-volume children of L
    levels of red refinement, with N = 1, 8, 64 or 512 the first of these at
    least ``n`` (capped at 512). Averaging over them is exact for fields
    linear inside the element and converges as N grows; the same points
    serve every element (vectorised sampling).

    Examples
    --------
    >>> tet_sample_points(27).shape
    (64, 4)
    """
    if n < 1:
        raise ParameterError(f"n_samples must be at least 1, got {n}")
    tets = np.eye(4)[None]  # vertices as barycentric coordinates
    while len(tets) < min(int(n), 512):
        tets = _red_refine(tets)
    return tets.mean(axis=1)


def _tets(mesh: pv.UnstructuredGrid) -> np.ndarray:
    if not isinstance(mesh, pv.UnstructuredGrid):
        raise ParameterError(f"mesh must be a pyvista.UnstructuredGrid of tetrahedra, got {type(mesh).__name__}")
    if mesh.n_cells == 0:
        raise ParameterError("the mesh has no elements")
    cells = mesh.cells_dict
    tet_types = [k for k in cells if k in (pv.CellType.TETRA, pv.CellType.QUADRATIC_TETRA)]
    if len(tet_types) != 1 or sum(len(v) for v in cells.values()) != mesh.n_cells:
        raise ParameterError("map_material needs a mesh of tetrahedra only (linear or quadratic)")
    return np.asarray(cells[tet_types[0]])[:, :4]


def _sample_hu(volume: sitk.Image, world: np.ndarray) -> np.ndarray:
    """Trilinear HU at world points (..., 3); raises when points fall outside the volume."""
    from scipy import ndimage

    g = geometry(volume)
    shape = world.shape[:-1]
    idx = world_to_index(g, world.reshape(-1, 3))
    size = np.asarray(g.size, float)
    tol = 0.5 + 1e-6
    outside = np.any((idx < -tol) | (idx > size - 1 + tol), axis=1)
    if outside.any():
        bad = np.unique(np.nonzero(outside.reshape(shape[0], -1).any(axis=1))[0])
        lo, hi = g.corners_mm().min(axis=0), g.corners_mm().max(axis=0)
        raise InputError(
            f"{bad.size} elements (first: {bad[:5].tolist()}) sample outside the CT volume "
            f"(voxel centres span {np.round(lo, 2).tolist()} .. {np.round(hi, 2).tolist()} mm); "
            "map materials with the CT the mesh was made from, or crop the mesh"
        )
    idx = np.clip(idx, 0, size - 1)
    # Only the box the points reach (with the upper interpolation neighbour) is converted to float:
    # a vertebra's mesh touches a few percent of a 512x512 scan.
    lo = np.floor(idx.min(axis=0)).astype(np.intp) if len(idx) else np.zeros(3, np.intp)
    hi = np.minimum(np.floor(idx.max(axis=0)).astype(np.intp) + 2, np.asarray(g.size)) if len(idx) else lo + 1
    view = image_to_array(volume, copy=False)
    box = view[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]].astype(np.float32)
    coords = (idx - lo)[:, ::-1].T  # (z, y, x) rows for map_coordinates, in the box
    vals = ndimage.map_coordinates(box, coords, order=1, mode="nearest", prefilter=False)
    del view
    return vals.reshape(shape)


def _default_samples(mesh: pv.UnstructuredGrid, tets: np.ndarray, volume: sitk.Image) -> int:
    """Points per element: about 4 per voxel the median element covers, 8..64 (see tet_sample_points)."""
    p = np.asarray(mesh.points, float)
    e = p[tets]
    vol = np.abs(np.einsum("ij,ij->i", e[:, 1] - e[:, 0], np.cross(e[:, 2] - e[:, 0], e[:, 3] - e[:, 0]))) / 6.0
    voxels = float(np.median(vol)) / geometry(volume).voxel_volume
    return int(np.clip(math.ceil(4 * voxels), 8, 64))


def map_material(
    mesh: pv.UnstructuredGrid,
    volume: sitk.Image,
    *,
    calibration: Calibration,
    law,
    method: str = "E-integral",
    n_samples: int | None = None,
    n_bins: int | None = None,
    gap: float | None = None,
) -> pv.UnstructuredGrid:
    """Give every tetrahedron a CT-based density and elastic modulus.

    Each element is sampled at ``n_samples`` equal-weight points
    (:func:`tet_sample_points`), with trilinear interpolation in the CT.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        Tetrahedra in the CT's world frame (mm).
    volume : SimpleITK.Image
        The CT in HU.
    calibration : Calibration
        HU -> density. Converted to the law's density definition when they differ.
    law : PowerLaw, PiecewiseLaw or str
        Density -> modulus, or a preset name of :data:`LAWS`.
    method : {"E-integral", "HU-mean", "density-mean"}
        ``"E-integral"`` averages the modulus over the element (Bonemat's
        third mode: unbiased for a non-linear law); ``"HU-mean"`` and
        ``"density-mean"`` average HU or density first and apply the law once.
    n_samples : int, optional
        Points per element; default about four per voxel the median element
        covers, between 8 and 64.
    n_bins, gap : optional
        Group moduli into materials for solvers that want one material per
        group (see :func:`bin_moduli`). Then ``E`` holds the group's modulus,
        ``E_element`` the element's own, ``material`` the group index.

    Returns
    -------
    pyvista.UnstructuredGrid
        A copy with ``cell_data`` ``HU`` (mean HU), ``density`` (g/cm^3, the
        law's definition), ``E`` (MPa) and ``nu``, and ``field_data``
        recording the calibration, law and method.

    Examples
    --------
    >>> import pyvista as pv
    >>> from ctkit import data
    >>> ph = data.sphere(size=(24, 24, 24), hu=1000, background_hu=1000)
    >>> mesh = pv.ImageData(dimensions=(4, 4, 4), spacing=(3, 3, 3), origin=(7, 7, 7)).to_tetrahedra()
    >>> out = map_material(mesh, ph.image, calibration=Calibration.nominal(), law="morgan2003_vertebra")
    >>> round(float(out.cell_data["HU"].mean()))
    1000
    """
    methods = ("E-integral", "HU-mean", "density-mean")
    if method not in methods:
        raise ParameterError(f"method {method!r} unknown; use one of {methods}")
    if not isinstance(calibration, Calibration):
        raise ParameterError("calibration must be a ctkit.material.Calibration (e.g. Calibration.linear(...))")
    if isinstance(law, str):
        law = globals()["law"](law)
    if not isinstance(law, (PowerLaw, PiecewiseLaw)):
        raise ParameterError("law must be a PowerLaw, a PiecewiseLaw or a preset name")
    tets = _tets(mesh)
    n = _default_samples(mesh, tets, volume) if n_samples is None else int(n_samples)
    bary = tet_sample_points(n)
    pts = np.asarray(mesh.points, float)
    corners = pts[tets]  # (m, 4, 3)
    world = np.einsum("sk,mkd->msd", bary, corners)  # (m, n, 3)
    hu = _sample_hu(volume, world)
    cal = calibration if calibration.density == law.density else calibration.to(law.density)
    rho = cal(hu)
    hu_mean = hu.mean(axis=1)
    if method == "E-integral":
        E = law(rho).mean(axis=1)
        rho_el = rho.mean(axis=1)
    elif method == "HU-mean":
        rho_el = cal(hu_mean)
        E = law(rho_el)
    else:
        rho_el = rho.mean(axis=1)
        E = law(rho_el)
    E = _checked_moduli(E, rho_el, law)
    out = mesh.copy()
    out.cell_data["HU"] = hu_mean
    out.cell_data["density"] = rho_el
    out.cell_data["nu"] = np.full(out.n_cells, law.nu)
    out.field_data["material_law"] = [law.describe()]
    out.field_data["material_calibration"] = [
        f"rho_{cal.density} = {cal.slope:.6g} * HU + {cal.intercept:.6g} g/cm^3 ({cal.source})"]
    out.field_data["material_method"] = [f"{method}, {n} points per element"]
    if n_bins is not None or gap is not None:
        index, values = bin_moduli(E, n_bins=n_bins, gap=gap)
        out.cell_data["E_element"] = E
        out.cell_data["material"] = index
        out.cell_data["E"] = values[index]
        out.field_data["material_E"] = values
    else:
        out.cell_data["E"] = E
    return out


#: No material is stiffer than this (MPa; diamond is about 1.1e6): larger moduli mean wrong units or coefficients.
E_MAX_MPA = 1e6


def _checked_moduli(E: np.ndarray, rho: np.ndarray, law) -> np.ndarray:
    """Floor near-empty elements at ``e_min``; refuse moduli no bone has (unless ``law.validate`` is False)."""
    empty = ~(rho > 0)  # no mineral: the law gives c (or nothing), the floor is what such elements get
    nonpositive = (~np.isfinite(E) | (E <= 0)) & ~empty
    huge = np.isfinite(E) & (E > E_MAX_MPA)
    wrong = nonpositive | huge
    if wrong.any():
        sel = rho[wrong]
        what = (f"{int(wrong.sum())} of {E.size} elements with densities {float(np.min(sel)):.3g}.."
                f"{float(np.max(sel)):.3g} g/cm^3 ({law.density})")
        if law.validate:
            raise ParameterError(
                f"the law {law.describe()} gives moduli at or below 0, undefined, or above {E_MAX_MPA:g} MPa for "
                f"{what}; check its coefficients (in MPa and g/cm^3) and the calibration, or pass "
                "validate=False to use the law on purpose"
            )
        if nonpositive.any():
            warnings.warn(f"the law gives moduli at or below 0 or undefined for {what}; floored at "
                          f"e_min = {law.e_min} MPa", CTKitWarning, stacklevel=3)
    return np.where(~np.isfinite(E) | (E < law.e_min), law.e_min, E)


def bin_moduli(E, *, n_bins: int | None = None, gap: float | None = None):
    """Group moduli into a few materials.

    Parameters
    ----------
    E : array (m,)
        Element moduli (MPa).
    n_bins : int, optional
        That many groups of (nearly) equal element count.
    gap : float, optional
        Bonemat's modulus gap (MPa): sorted moduli are cut into groups whose
        spread is at most ``gap``.

    Returns
    -------
    index : int array (m,)
        Group of each element, 0..k-1 in increasing modulus.
    values : float array (k,)
        Each group's modulus: the mean of its elements.
    """
    E = np.asarray(E, dtype=float)
    if (n_bins is None) == (gap is None):
        raise ParameterError("give exactly one of n_bins or gap")
    order = np.argsort(E, kind="stable")
    s = E[order]
    if n_bins is not None:
        if int(n_bins) < 1:
            raise ParameterError(f"n_bins must be at least 1, got {n_bins}")
        k = min(int(n_bins), E.size)
        group_sorted = np.minimum((np.arange(E.size) * k) // E.size, k - 1)
    else:
        if not gap > 0:
            raise ParameterError(f"gap must be a positive modulus difference in MPa, got {gap}")
        group_sorted = np.empty(E.size, dtype=np.int64)
        g, start = 0, s[0]
        for i, v in enumerate(s):
            if v - start > gap:
                g, start = g + 1, v
            group_sorted[i] = g
    index = np.empty(E.size, dtype=np.int64)
    index[order] = group_sorted
    counts = np.bincount(index)
    values = np.bincount(index, weights=E) / counts
    return index, values
