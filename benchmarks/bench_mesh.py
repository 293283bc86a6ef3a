"""Volume meshing of the vertebra phantom: fTetWild presets beside the Gmsh engine, quality, memory, export speed.

Run with ``python benchmarks/bench_mesh.py [--repeats 3] [--skip-50k] [--skip-two] [--engines] [--only-two]``
(about 15 minutes on 2 cores; ``--engines`` keeps only fTetWild's defaults and fast preset beside
the Gmsh rows; the Gmsh rows need the ``[gmsh]`` extra).
Every figure is measured in this one run, on the same input surface: the
vertebra phantom (C-spine acquisition of the paper's Table 1) through the
surface stage (marching cubes, windowed-sinc smoothing, decimation to about
24k triangles, smoothing again).

For each fTetWild setting it prints the element count, the ABAQUS-style
warnings and errors (:func:`ctkit.mesh.check_mesh`), the smallest dihedral
angle, the wall time of :func:`ctkit.mesh.tetrahedralize` (fTetWild in its
worker process, plus ctkit's checks), the speed-up over pytetwild's defaults
measured in this run, the peak memory of the fTetWild process, and the
largest distance between the mesh boundary and the input surface (both ways,
mm). fTetWild's element count changes from run to run (about +-7 %), and the
machine is shared, so the load average is printed with the figures.

The Gmsh engine (``engine="gmsh"``: the surface remeshed at the edge length and
filled by HXT, Netgen optimisation) runs on the same surface in the same run,
at 1.0 mm (on its default one thread, and on two) and at fTetWild's default
element count (h scaled from the 1.0 mm run by (n / n)^(1/3) towards the
defaults' first count + 7 %), each run as often as
the defaults and interleaved with them; CPU is the mesher worker's CPU time over its
threads, the fairer ratio when other jobs load the machine. Then both engines mesh the
two-vertebrae + disc phantom at its default facet gap (three conformal parts
made by :func:`ctkit.surface.label_surfaces`, the one-voxel background pockets
between touching labels closed so that they share single interface sheets;
without that the smoothed C5 and C6 skins cross and ``engine="auto"`` says so
and takes fTetWild), with each part's volume against its label's.

Then it times the export of a 50k-element two-part mesh with materials to
each format, and meshes a ~50k-element mesh to report its memory.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyvista as pv

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctkit import data  # noqa: E402
from ctkit.convert import image_to_local_grid, local_to_world  # noqa: E402
from ctkit.export import write_mesh  # noqa: E402
from ctkit.mesh import PRESETS, MeshSettings, boundary_faces, check_mesh, meshing_info, tetrahedralize  # noqa: E402
from ctkit.mesh import TET_FACES  # noqa: E402
from ctkit.mesh.parts import check_part, prepare_parts  # noqa: E402
from ctkit.mesh import check_conformity  # noqa: E402
from ctkit.mesh.gmsh_engine import gmsh_version  # noqa: E402
from ctkit.mesh.gmsh_meshing import choose_engine  # noqa: E402
from ctkit.surface import crossing_labels  # noqa: E402

TARGET_TRIANGLES = 24_000
# every run is timed: fTetWild's mesh cache (ctkit.mesh.cache) would hand back an earlier run's mesh
os.environ["CTKIT_MESH_CACHE"] = "0"


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def vertebra_surface() -> tuple[pv.PolyData, str]:
    """The phantom's bone surface, ~24k triangles; says how it was made."""
    ph = data.vertebra()
    try:
        from ctkit import surface as ctsurf  # the surface stage, when it exists

        raw = ctsurf.marching_cubes(ph.labels)
        recipe = [
            ("smooth_windowed_sinc", {"n_iter": 50, "pass_band": 0.02}),
            ("decimate", {"target_reduction": 1.0 - TARGET_TRIANGLES / raw.n_cells}),
            ("smooth_windowed_sinc", {"n_iter": 10, "pass_band": 0.1}),
        ]
        surf = ctsurf.adjust_surface(raw, recipe)
        how = ("ctkit.surface.marching_cubes + adjust_surface (its default recipe, decimation set to "
               f"{TARGET_TRIANGLES} triangles: {recipe})")
    except Exception as exc:  # noqa: BLE001 - fall back to plain VTK/fast-simplification
        import fast_simplification

        grid = image_to_local_grid(ph.labels)
        surf = grid.contour([0.5], scalars="values", method="flying_edges")
        surf = local_to_world(surf, ph.labels).triangulate().clean()
        surf = surf.connectivity("largest").extract_surface(algorithm="dataset_surface").triangulate().clean()
        surf = surf.smooth_taubin(n_iter=30, pass_band=0.05)
        p, f = fast_simplification.simplify(np.asarray(surf.points, np.float32), surf.regular_faces,
                                            target_reduction=1.0 - TARGET_TRIANGLES / surf.n_cells)
        surf = pv.PolyData.from_regular_faces(np.asarray(p, np.float64), f)
        why = type(exc).__name__ if not isinstance(exc, ImportError) else "ctkit.surface not available"
        how = (f"pyvista flying-edges contour of the label map + Taubin smoothing (30 iterations) + "
               f"fast_simplification (ctkit.surface not usable: {why})")
    return surf, how


def deviation(mesh: pv.UnstructuredGrid, surf: pv.PolyData) -> tuple[float, float]:
    """Largest distance (mm) mesh boundary -> input surface and input -> mesh boundary."""
    cells = np.asarray(mesh.cell_connectivity).reshape(mesh.n_cells, -1)[:, :4]
    bf = boundary_faces(mesh)
    tri = cells[bf[:, 0][:, None], TET_FACES[bf[:, 1]]]
    nodes = np.unique(tri)
    _, cp = surf.find_closest_cell(mesh.points[nodes], return_closest_point=True)
    d1 = float(np.linalg.norm(mesh.points[nodes] - cp, axis=1).max())
    boundary = pv.PolyData.from_regular_faces(np.asarray(mesh.points), tri)
    _, cp = boundary.find_closest_cell(np.asarray(surf.points), return_closest_point=True)
    d2 = float(np.linalg.norm(np.asarray(surf.points) - cp, axis=1).max())
    return d1, d2


def run_case(label, surf, quality, kwargs):
    if quality == "gmsh":
        mesh = tetrahedralize(surf, engine="gmsh", **kwargs)
    else:
        mesh = tetrahedralize(surf, quality=quality, check_input=False, **kwargs)
    info = meshing_info(mesh)
    rep = check_mesh(mesh)
    s = rep.summary()
    if isinstance(surf, dict):
        d1 = d2 = float("nan")
    else:
        d1, d2 = deviation(mesh, surf)
    gm = info.get("engine") == "gmsh"
    return dict(label=label, n=mesh.n_cells, warn=rep.n_warnings, warn_pct=rep.warnings_pct,
                err=rep.n_errors, err_pct=rep.errors_pct, min_dih=s["min_dihedral"],
                min_face=s["min_face_angle"], max_ar=s["max_aspect_ratio"], t=info["seconds"],
                t_ftw=info["gmsh_seconds" if gm else "ftetwild_seconds"],
                cpu=info["gmsh_cpu_seconds" if gm else "ftetwild_cpu_seconds"], mem=info["peak_memory_mb"],
                dev=max(d1, d2), edge=info["edge_length_mm"], eps=info.get("epsilon_mm", float("nan")), mesh=mesh,
                phases=info.get("gmsh_phases", {}))


TWO_REDUCTION = 0.7  # the multi-label surface decimated as the vertebra's is (about 40k triangles)


def two_vertebrae_parts(gap_voxels=1) -> dict:
    """C5, C6 and disc surfaces sharing their interfaces (ctkit.surface.label_surfaces: windowed sinc 50/0.02,
    sheets decimated by TWO_REDUCTION)."""
    from ctkit import surface as ctsurf

    two = data.two_vertebrae()
    parts = ctsurf.label_surfaces(two.labels, gap_voxels=gap_voxels, n_iter=50, pass_band=0.02,
                                  target_reduction=TWO_REDUCTION, check=False)
    return {two.names[k]: p for k, p in parts.items()}


def two_vertebrae_truth() -> dict:
    """Voxel volume (mm^3) of each label of the two-vertebrae phantom."""
    from ctkit.convert import image_to_array

    two = data.two_vertebrae()
    a = image_to_array(two.labels)
    voxel = float(np.prod(two.labels.GetSpacing()))
    return {two.names[k]: float((a == k).sum() * voxel) for k in sorted(two.names)}


def table(rows, base) -> None:
    head = (f"{'setting':<34}{'elements':>9}{'warn':>6}{'warn %':>8}{'err':>5}{'err %':>7}{'min dih':>8}"
            f"{'min face':>9}{'max AR':>7}{'time s':>8}{'speed-up':>9}{'CPU s':>7}{'CPU ratio':>10}"
            f"{'mem MB':>8}{'dev mm':>7}{'runs':>5}")
    print("\n" + head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['label']:<34}{r['n']:>9}{r['warn']:>6}{r['warn_pct']:>8.3f}{r['err']:>5}{r['err_pct']:>7.3f}"
              f"{r['min_dih']:>8.2f}{r['min_face']:>9.2f}{r['max_ar']:>7.2f}{r['t']:>8.1f}{base['t'] / r['t']:>8.2f}x"
              f"{r['cpu']:>7.1f}{base['cpu'] / r['cpu']:>9.2f}x{r['mem']:>8.0f}{r['dev']:>7.3f}{r.get('runs', 1):>5}")


def export_mesh_50k() -> pv.UnstructuredGrid:
    """A 50k-element two-part tetrahedral block with a modulus per element (synthetic, deterministic)."""
    n = 22
    grid = pv.ImageData(dimensions=(n + 1, n + 1, n + 1), spacing=(1.0, 1.0, 1.0)).to_tetrahedra(tetra_per_cell=5)
    grid = grid.clean()
    cent = grid.cell_centers().points
    mesh = pv.UnstructuredGrid(grid)
    mesh.cell_data.clear()
    mesh.cell_data["part"] = (cent[:, 2] > n / 2).astype(np.int32)
    mesh.field_data["part_names"] = np.array(["C5", "disc"])
    mesh.cell_data["E"] = np.round(500.0 + 100.0 * cent[:, 0], -1)  # ~23 distinct moduli
    mesh.cell_data["nu"] = np.full(mesh.n_cells, 0.3)
    return mesh


def two_section() -> None:
    """Both engines on the two-vertebrae + disc phantom at its default facet gap."""
    print("\ntwo vertebrae + disc (three conformal parts, the phantom's default facet gap), both engines, "
          "same input:")
    t = time.perf_counter()
    folded = two_vertebrae_parts(gap_voxels=0)
    print(f"  without gap closing (surface nets + windowed sinc 50/0.02 + decimate_sheets {TWO_REDUCTION}; "
          f"phantom and surfaces "
          f"{time.perf_counter() - t:.1f} s): "
          f"crossing label pairs {crossing_labels(folded)}")
    engine, why = choose_engine("auto", prepare_parts(folded), True)
    print(f"    engine=\"auto\" would run {engine}: {why[:200]}")
    t = time.perf_counter()
    parts = two_vertebrae_parts(gap_voxels=1)
    print(f"  ctkit.surface.label_surfaces (one-voxel pockets between labels closed, same smoothing and "
          f"decimation, "
          f"phantom and surfaces {time.perf_counter() - t:.1f} s incl. the crossing check): "
          f"{', '.join(f'{k} {v.n_cells} triangles, {v.volume:.0f} mm^3' for k, v in parts.items())}; "
          f"crossing label pairs {crossing_labels(parts)}")
    engine, why = choose_engine("auto", prepare_parts(parts), True)
    print(f"    engine=\"auto\" runs {engine}: {why[:200]}")
    two_rows = [run_case("two: pytetwild defaults", parts, "default", {}),
                run_case("two: Gmsh, h 1.0 mm", parts, "gmsh", dict(edge_length=1.0)),
                run_case("two: Gmsh, h 1.1 mm", parts, "gmsh", dict(edge_length=1.1))]
    table(two_rows, two_rows[0])
    truth = two_vertebrae_truth()
    for r in two_rows:
        conf = check_conformity(r["mesh"])
        vol = r["mesh"].compute_cell_sizes(length=False, area=False)["Volume"]
        part = np.asarray(r["mesh"].cell_data["part"])
        per = ", ".join(f"{n} {vol[part == i].sum():.0f} mm^3 ({vol[part == i].sum() / truth[n] - 1:+.1%} vs "
                        f"the label)" for i, n in enumerate(truth))
        print(f"  {r['label']}: conformal {conf.conformal}; {per}")
    d = two_rows[0]
    for g in two_rows[1:]:
        ok = d["t"] / g["t"] >= 10 and g["n"] >= d["n"] and g["err"] == 0 and g["warn_pct"] <= 0.1
        print(f"  Gmsh vs fTetWild defaults (two vertebrae + disc, {g['label']}): {d['t'] / g['t']:.1f}x wall, "
              f"{d['cpu'] / g['cpu']:.1f}x CPU, {g['n']} vs {d['n']} elements, {g['err']} errors, "
              f"{g['warn_pct']:.3f}% warnings, min dihedral {g['min_dih']:.2f} vs {d['min_dih']:.2f} deg -> "
              f"{'met' if ok else 'NOT met'} (>= 10x at >= the element count)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-50k", action="store_true", help="skip the ~50k-element memory run")
    ap.add_argument("--skip-two", action="store_true", help="skip the two-vertebrae + disc comparison")
    ap.add_argument("--engines", action="store_true",
                    help="only fTetWild's defaults and fast preset beside the Gmsh rows (the engine comparison)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of the defaults and of the fast preset, interleaved (medians reported)")
    ap.add_argument("--only-two", action="store_true", help="only the two-vertebrae + disc comparison")
    args = ap.parse_args(argv)

    print(f"start: {load()}")
    if args.only_two:
        if gmsh_version() is None:
            print("the two-vertebrae comparison needs the [gmsh] extra")
            return 1
        two_section()
        print(f"\nend: {load()}")
        return 0
    t0 = time.perf_counter()
    surf, how = vertebra_surface()
    print(f"input: vertebra phantom surface, {surf.n_cells} triangles, {surf.n_points} points "
          f"({time.perf_counter() - t0:.1f} s); made with {how}")
    t0 = time.perf_counter()
    part = prepare_parts(surf)[0]
    try:
        check_part(part)
        verdict = "closed, manifold, no self-intersection"
    except Exception as exc:  # noqa: BLE001 - report, mesh anyway
        verdict = f"refused by check_input: {exc}"
    print(f"input check ({time.perf_counter() - t0:.2f} s): {verdict}")
    diag = float(np.linalg.norm(np.ptp(surf.points, axis=0)))
    print(f"bounding-box diagonal {diag:.1f} mm; fast preset = {PRESETS['fast']}")

    fast = PRESETS["fast"].as_dict()
    cases = [
        ("pytetwild defaults", "default", {}),
        ('"fast" preset', "fast", {}),
        ("stop energy 20", MeshSettings(stop_energy=20.0), {}),
        ("coarsen", MeshSettings(coarsen=True), {}),
        ("envelope 2e-3", MeshSettings(epsilon_fac=2e-3), {}),
        ("input decimated 2/3 first", MeshSettings(presimplify=2.0 / 3.0), {}),
        ('"fast", stop energy 20', MeshSettings(**{**fast, "stop_energy": 20.0}), {}),
        ('"fast", input decimated 80 %', MeshSettings(**{**fast, "presimplify": 0.8}), {}),
        ('"fast", no input decimation', MeshSettings(**{**fast, "presimplify": 0.0}), {}),
        ('"fast", 2 optimisation passes', MeshSettings(**{**fast, "num_opt_iter": 2}), {}),
        ('"fast", stop energy 10', MeshSettings(**{**fast, "stop_energy": 10.0}), {}),
        ('"fast", envelope 3e-3', MeshSettings(**{**fast, "epsilon_fac": 3e-3}), {}),
        ('"fast" at the defaults\' count', "fast", dict(edge_length=0.02 * diag)),
    ]
    if args.engines:
        cases = cases[:2]
    have_gmsh = gmsh_version() is not None
    gmsh_10 = ("Gmsh (HXT + Netgen), h 1.0 mm", "gmsh", dict(edge_length=1.0))
    # Gmsh's default is one thread (ctkit.mesh.gmsh_meshing.GMSH_SURFACE_THREADS); the same on two beside it
    gmsh_10_2 = ("Gmsh, h 1.0 mm, 2 threads", "gmsh", dict(edge_length=1.0, num_threads=2))
    if have_gmsh:
        cases += [gmsh_10, gmsh_10_2]
    else:
        print("Gmsh rows left out: the [gmsh] extra is not installed")
    runs: dict[str, list] = {}

    def run_all(order):
        for label, quality, kw in order:
            r = run_case(label, surf, quality, kw)
            runs.setdefault(label, []).append(r)
            ph = ", ".join(f"{k.replace('_seconds', '')} {v:.2f} s" for k, v in r["phases"].items())
            print(f"  done {label}: {r['n']} elements in {r['t']:.1f} s, mesher CPU {r['cpu']:.1f} s"
                  f"{f' (Gmsh: {ph})' if ph else ''} ({load()})", flush=True)

    run_all(cases)
    again = [cases[0], cases[1]]
    if have_gmsh:
        # Gmsh at the defaults' element count: h scaled by (n / n)^(1/3) from the 1.0 mm run towards the
        # defaults' first count + 7 % (fTetWild's run-to-run spread), rounded down to 0.01 mm
        n_def = 1.07 * runs[cases[0][0]][0]["n"]
        h = math.floor(100.0 * (runs[gmsh_10[0]][0]["n"] / n_def) ** (1.0 / 3.0)) / 100.0
        matched = (f"Gmsh, h {h:.2f} mm (defaults' count)", "gmsh", dict(edge_length=h))
        cases.append(matched)
        run_all([matched])
        again += [gmsh_10, gmsh_10_2, matched]
    # the defaults, the fast preset and Gmsh again, interleaved, so that they see the same load
    run_all(again * (max(args.repeats, 1) - 1))
    rows = []
    for label, _, _ in cases:
        rs = runs[label]
        r = dict(rs[0])
        for k in ("t", "cpu"):
            r[k] = float(np.median([x[k] for x in rs]))
        r["runs"] = len(rs)
        r["n_range"] = (min(x["n"] for x in rs), max(x["n"] for x in rs))
        r["warn_max"] = max(x["warn"] for x in rs)
        r["err_max"] = max(x["err"] for x in rs)
        worst = max(rs, key=lambda x: (x["err"], x["warn"]))  # the table shows each setting's worst run
        for k in ("warn", "warn_pct", "err", "err_pct"):
            r[k] = worst[k]
        r["min_dih"], r["min_face"] = min(x["min_dih"] for x in rs), min(x["min_face"] for x in rs)
        r["max_ar"], r["dev"] = max(x["max_ar"] for x in rs), max(x["dev"] for x in rs)
        rows.append(r)
    table(rows, rows[0])
    print(f"(elements of the first run, the range below; warnings, errors and quality the worst of the runs; "
          f"time = median wall time of tetrahedralize incl. worker "
          f"start and checks; CPU = median CPU time of the mesher's worker process over its threads (fTetWild or "
          f"Gmsh, incl. the worker's imports), less sensitive to the other jobs on this machine; dev = largest "
          f"boundary/input distance both ways, mm; {load()})")
    for r in rows:
        if r["runs"] > 1:
            walls = ", ".join(f"{x['t']:.1f}" for x in runs[r["label"]])
            cpus = ", ".join(f"{x['cpu']:.1f}" for x in runs[r["label"]])
            warns = ", ".join(str(x["warn"]) for x in runs[r["label"]])
            dihs = ", ".join(f"{x['min_dih']:.1f}" for x in runs[r["label"]])
            print(f"  {r['label']}: {r['runs']} runs, elements {r['n_range'][0]}..{r['n_range'][1]}, "
                  f"warnings {warns}, errors up to {r['err_max']}, min dihedral {dihs} deg, wall {walls} s, "
                  f"CPU {cpus} s")

    fast = rows[1]
    default = rows[0]
    inrange = [r for r in rows if 25_000 <= r["n"] <= 50_000]
    print("\ntargets:")
    ok_q = default["err"] == 0 and default["warn_pct"] <= 0.1 and 25_000 <= default["n"] <= 50_000
    print(f"  quality (defaults): {default['n']} elements, {default['err']} errors, {default['warn_pct']:.3f}% "
          f"warnings -> {'met' if ok_q else 'NOT met'}")
    for r in inrange:
        if r is default:
            continue
        ok = r["err"] == 0 and r["warn_pct"] <= 0.1
        print(f"  quality ({r['label']}): {r['n']} elements, {r['err']} errors, {r['warn_pct']:.3f}% warnings -> "
              f"{'met' if ok else 'NOT met'}; {default['t'] / r['t']:.2f}x the defaults' speed")
    same = fast["err_max"] <= default["err_max"] and fast["warn_max"] <= default["warn_max"]
    ratio, cpu_ratio = default["t"] / fast["t"], default["cpu"] / fast["cpu"]
    print(f"  speed (fast vs defaults, same input, this run): {ratio:.2f}x wall (median of {fast['runs']}), "
          f"{cpu_ratio:.2f}x CPU; errors {fast['err_max']} vs {default['err_max']}, warnings {fast['warn_max']} vs "
          f"{default['warn_max']} -> {'met' if ratio >= 3 and same else 'NOT met'} "
          f"(fast has {fast['n']} elements, defaults {default['n']})")
    n_most = default["n_range"][1]  # Gmsh's fewest elements against the most of the defaults' runs
    for r in rows:
        if r["label"].startswith("Gmsh"):
            good = r["n_range"][0] >= n_most and r["err_max"] == 0 and r["warn_pct"] <= 0.1
            wall, cpu = default["t"] / r["t"], default["cpu"] / r["cpu"]
            verdict = ", ".join(f"{'met' if good and x >= 10 else 'NOT met'} by {what}"
                                for what, x in (("wall", wall), ("CPU", cpu)))
            print(f"  Gmsh vs fTetWild defaults ({r['label']}): {wall:.1f}x wall ({r['t']:.1f} vs {default['t']:.1f} s), "
                  f"{cpu:.1f}x CPU ({r['cpu']:.1f} vs {default['cpu']:.1f} s) (medians), "
                  f"{r['n_range'][0]}..{r['n_range'][1]} vs {default['n_range'][0]}..{n_most} elements, "
                  f"{r['err_max']} errors, {r['warn_pct']:.3f}% warnings, min dihedral {r['min_dih']:.1f} vs "
                  f"{default['min_dih']:.1f} deg -> {verdict} (>= 10x at >= the most elements of the defaults' runs)")

    if have_gmsh and not args.skip_two:
        two_section()

    # memory of a ~50k-element mesh
    if not args.skip_50k:
        big = run_case('"fast", ~50k elements', surf, "fast", dict(edge_length=0.014 * diag))
        print(f"\nmemory: {big['n']} elements, fTetWild process peak {big['mem']:.0f} MB, "
              f"{big['t']:.1f} s; this process peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB"
              f" -> {'met' if big['mem'] < 4096 else 'NOT met'} (< 4 GB)")

    # export speed, 50k elements
    mesh = export_mesh_50k()
    print(f"\nexport of {mesh.n_cells} elements, {mesh.n_points} nodes, 2 parts, "
          f"{len(np.unique(mesh.cell_data['E']))} materials:")
    with tempfile.TemporaryDirectory() as tmp:
        for ext in (".inp", ".feb", ".vtu", ".msh"):
            path = os.path.join(tmp, "model" + ext)
            times = []
            for _ in range(3):
                t = time.perf_counter()
                write_mesh(mesh, path, overwrite=True)
                times.append(time.perf_counter() - t)
            size = os.path.getsize(path) / 1e6
            note = f" -> {'met' if min(times) <= 2.0 else 'NOT met'} (<= 2 s)" if ext == ".inp" else ""
            print(f"  {ext:<5} {np.median(times):6.2f} s (median of 3), {size:6.1f} MB{note}")
    print(f"\nend: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
