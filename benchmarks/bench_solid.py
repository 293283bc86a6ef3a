"""Solid models (ctkit.solid): B-spline patch solids fitted to the phantoms' and the head CT's bone surfaces.

Run with ``python benchmarks/bench_solid.py [--skip-cranium] [--skip-lumbar] [--only skull] [--thin-plates]`` (about 15-20 minutes
on 2 cores; needs the ``[cad]`` extra, the Debian package ``invesalius-examples`` for the head CT and
the cached real lumbar CT, ``ctkit fetch lumbar``, for its L3).

The real CTs' bones are laid out by the split-triangle fallback (the record's layout method is
printed): Instant Meshes flattens the transverse processes of the 3 mm lumbar CT's L3 (0.2-1 mm
thick after smoothing) and bridges its facet slits, and fails the same way on the head CT's thin
bones, at every patch size tried. That layout is the surface decimated by quadric error with its
topology kept (fine where the bone is thin or curved), then refined locally where the fit missed
(the surface's own triangles kept around those places): the head CT's skull, label 2 of the
shipped edit log, one part per surface component (the skull and nine loose pieces), fits at
3.5 mm patches within the default limits. ``--thin-plates`` fits a 1 mm plate at patch sizes
around its thickness (the case that used to fail).

For each surface it prints: triangles and genus of the input, patches of the solid, the fit's
time split (Instant Meshes layout, least-squares fit, sewing), OpenCascade's validity and
closedness, volume and area against the surface, the deviation between solid and surface both
ways (mean / 95 % / max mm, area-weighted, measured on a 12 x 12 grid per patch), the angle
between neighbouring patches across their seams (G1), and the STEP write/read time and size; for
several parts sharing sheets of their surfaces (two vertebrae + disc), the interfaces of solid_report:
faces the two solids share and the gap between them along the sheet (one part's patches to the
other's). Fitted one by one (the sheets decimated per part, no longer shared) the parts' patches
follow each sheet on their own; from label_surfaces (sheets shared) fit_nurbs fits the union and
cuts it by one B-spline face per sheet, so the parts share those faces (gap 0).

Targets of the vertebra phantom (issue 14): valid closed solid, volume within 0.5 %, deviation
mean <= 0.05 mm and max <= 0.3 mm, fit <= 20 s on 2 cores. The machine is shared, so the load
average is printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyvista as pv

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctkit import data, surface  # noqa: E402
from ctkit.errors import CTKitError  # noqa: E402
from ctkit.solid import fit_nurbs, read_step, solid_report, write_step  # noqa: E402


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def genus(s: pv.PolyData) -> int:
    f = s.regular_faces
    e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    return int(round((2 - (len(np.unique(f)) - len(e) + len(f))) / 2))


def wall_thickness(surf: pv.PolyData, points: np.ndarray) -> np.ndarray:
    """Distance (mm) from each point's nearest surface point inward, along the normal, to the other side."""
    normals = surf.compute_normals(cell_normals=True, point_normals=False, auto_orient_normals=False)
    cid, near = normals.find_closest_cell(points, return_closest_point=True)
    n = np.asarray(normals.cell_data["Normals"])[cid]
    out = np.full(len(points), np.nan)
    for i, (p, d) in enumerate(zip(near, n)):
        start = p - 1e-3 * d
        hits, _ = surf.ray_trace(start, start - 50.0 * d)
        if len(hits):
            out[i] = float(np.linalg.norm(hits - start, axis=1).min())
    return out


def explain_refusal(surf: pv.PolyData, fig: dict) -> None:
    """Which patches are off, and how thick the bone is there against the patch size."""
    per = np.asarray(fig["patch_max_mm"]) if fig.get("patch_max_mm") is not None else np.zeros(0)
    if len(per):
        q = np.percentile(per, [50, 90, 99])
        print(f"  per patch largest deviation: median {q[0]:.3f}, 90 % {q[1]:.3f}, 99 % {q[2]:.3f} mm; "
              f"over 0.25 mm {int((per > 0.25).sum())}, over 1 mm {int((per > 1.0).sum())}, over 5 mm "
              f"{int((per > 5.0).sum())} of {len(per)}")
    pts = np.asarray(surf.points)
    rng = np.random.default_rng(0)
    sample = pts[rng.choice(len(pts), size=min(2000, len(pts)), replace=False)]
    th = wall_thickness(surf, np.vstack([np.asarray(fig["worst_point"])[None], sample]))
    ok = th[1:][np.isfinite(th[1:])]
    print(f"  patch size {fig['patch_size_mm']:.2f} mm; bone wall thickness along the inward normal at the worst "
          f"place {th[0]:.2f} mm; over the surface (2000 points): median {np.median(ok):.2f} mm, "
          f"{100 * np.mean(ok < fig['patch_size_mm']):.0f} % thinner than a patch, {100 * np.mean(ok < 1.0):.0f} % "
          f"under 1 mm")


def thin_plates() -> None:
    """Why thin bone fails: a flat ellipsoid (a plate) fitted at patch sizes around its thickness."""
    print("\nthin plates: ellipsoid 30 x 30 mm, thickness t at its centre, max_refinements=0, no limits "
          "(before the quadric layout: 1 mm / 2 mm patches 1.52 mm and -7.1 %, 1 / 1 0.73 mm and -2.6 %)")
    print(f"  {'t mm':>5} {'patch mm':>8} {'patches':>7} {'layout':<16} {'dev max mm':>10} {'volume':>8} {'s':>5}")
    for half, sizes in ((2.0, (5.0, 2.0)), (0.5, (5.0, 2.0, 1.0, 0.7))):
        plate = pv.ParametricEllipsoid(15.0, 15.0, half, u_res=120, v_res=120, w_res=0).triangulate().clean()
        for size in sizes:
            t0 = time.perf_counter()
            try:
                rec = fit_nurbs(plate, patch_size_mm=size, max_refinements=0, max_deviation_mm=None,
                                max_volume_error=None).record["part1"]
            except CTKitError as exc:
                print(f"  {2 * half:>5.1f} {size:>8.1f}  refused: {str(exc)[:90]}")
                continue
            print(f"  {2 * half:>5.1f} {size:>8.1f} {rec['n_patches']:>7} {rec['layout_method'][:16]:<16} "
                  f"{rec['deviation_max_mm']:>10.2f} {100 * rec['volume_error']:>+7.1f}% "
                  f"{time.perf_counter() - t0:>5.0f}", flush=True)


def lumbar_l3() -> pv.PolyData:
    """L3 of the real lumbar CT as ``ctkit demo`` makes it: grown from one click per vertebra, DEMO_PARAMS."""
    from ctkit.pipeline import DEMO_PARAMS, Pipeline

    ct, _ = data.lumbar_ct()
    seeds, names = data.lumbar_seeds()
    params = {k: dict(v) for k, v in DEMO_PARAMS["lumbar"].items()}
    params["segment"]["seeds"] = [[*s.center_mm, s.radius_mm, s.label] for s in seeds
                                  if names[s.label] in data.TARGET_VERTEBRAE]
    return Pipeline(ct, params=params).run(until="surface")["surface"]


#: patch side on the skull (mm): about 15,000 patches over its 189,000 mm^2
SKULL_PATCH_MM = 3.5


def skull_parts() -> dict:
    """The head CT's skull (label 2 of the shipped edit log) as ``ctkit demo --data cranium`` makes its
    surface, one part per surface component, largest first (the skull, then loose bone pieces)."""
    from ctkit.pipeline import DEMO_PARAMS, Pipeline

    params = {k: dict(v) for k, v in DEMO_PARAMS["cranium"].items() if k != "solid"}
    params["edit"] = {"log": str(data.edit_log_path("cranium_mandible"))}
    params["surface"] = {**params.get("surface", {}), "label": 2}
    surf = Pipeline(data.cranium_path(), params=params).run(until="surface")["surface"]
    conn = surf.connectivity("all")
    region = np.asarray(conn.cell_data["RegionId"])
    pieces = [conn.extract_cells(region == r).extract_surface(algorithm="dataset_surface").triangulate().clean()
              for r in np.unique(region)]
    pieces.sort(key=lambda p: -p.n_cells)
    return {("skull" if i == 0 else f"skull piece {i}"): p for i, p in enumerate(pieces)}


def cases(skip_cranium: bool, skip_lumbar: bool = False, only: str | None = None):
    """(name, surface or (surface, fit_nurbs options), how) per benchmark surface, each built when reached."""

    def wanted(name: str) -> bool:
        return only is None or only in name

    if wanted("sphere phantom"):
        ph = data.sphere()
        yield ("sphere phantom", surface.adjust_surface(surface.marching_cubes(ph.labels)),
               "data.sphere(), marching cubes + adjust_surface defaults")
    if wanted("vertebra phantom"):
        v = data.vertebra()
        yield ("vertebra phantom", surface.adjust_surface(surface.marching_cubes(v.labels)),
               "data.vertebra(), marching cubes + adjust_surface defaults")
    if wanted("two vertebrae + disc, one by one") or wanted("two vertebrae + disc, shared"):
        two = data.two_vertebrae()
    if wanted("two vertebrae + disc, one by one"):
        sheets = surface.smooth_windowed_sinc(surface.marching_cubes_labels(two.labels), n_iter=50, pass_band=0.02)
        parts = {two.names[k]: p for k, p in surface.split_labels(sheets).items()}
        parts = {k: surface.decimate(p, target_reduction=0.5) for k, p in parts.items()}
        yield ("two vertebrae + disc, one by one", (parts, {"shared_interfaces": False}),
               "data.two_vertebrae(), marching_cubes_labels + windowed sinc, split per label, decimate 50 % per "
               "part (the sheets no longer shared: each part fitted on its own)")
    if wanted("two vertebrae + disc, shared"):
        parts = {two.names[k]: p for k, p in surface.label_surfaces(two.labels, target_reduction=0.5).items()}
        yield ("two vertebrae + disc, shared", parts,
               "data.two_vertebrae(), label_surfaces(target_reduction=0.5) (sheets shared, decimated together): "
               "the union fitted, cut by one face per shared sheet")
    if not skip_lumbar and wanted("real lumbar L3"):
        yield ("real lumbar L3", lumbar_l3(),
               "data.lumbar_ct() (3 mm), grow_from_seeds from data.lumbar_seeds(), the surface stage with "
               "DEMO_PARAMS['lumbar'] (as ctkit demo)")
    if skip_cranium:
        return
    if wanted("head CT mandible"):
        from ctkit.segment import EditLog

        vol = data.cranium()
        mandible = EditLog.load(data.edit_log_path("cranium_mandible")).replay(vol)
        recipe_m = [("remove_small_components", {"min_volume_mm3": 1.0}),
                    ("smooth_windowed_sinc", {"n_iter": 50, "pass_band": 0.02}),
                    ("decimate", {"target_reduction": 0.5}),
                    ("smooth_windowed_sinc", {"n_iter": 10, "pass_band": 0.1})]
        adj_m = surface.adjust_surface(surface.marching_cubes(mandible, label=1), recipe_m)
        jaw = adj_m.connectivity("largest").extract_surface(algorithm="dataset_surface").triangulate().clean()
        yield ("head CT mandible", jaw,
               "data.cranium() + the shipped mandible edit log, adjust_surface defaults, largest component")
    if wanted("head CT skull") or wanted("head CT skull pieces"):
        pieces = skull_parts()
        skull = pieces.pop("skull")
    if wanted("head CT skull"):
        yield ("head CT skull", ({"skull": skull}, {"patch_size_mm": SKULL_PATCH_MM, "tolerance_mm": 0.5}),
               f"label 2 (skull) of the shipped edit log, the surface stage with DEMO_PARAMS['cranium'] (as ctkit "
               f"demo --data cranium), its largest component; patch_size_mm={SKULL_PATCH_MM}, tolerance_mm=0.5")
        # pieces of 0-230 triangles: the smooth patches bulge past a convex blob's flat facets, +1-6 %
        # of a few mm^3 (a flat 0.0 mm^3 one: any), so their volume is not held to max_volume_error
    if wanted("head CT skull pieces"):
        yield ("head CT skull pieces", (pieces, {"patch_size_mm": 1.0, "max_volume_error": None}),
               f"the other {len(pieces)} components of that surface (loose bone pieces, "
               f"{sum(abs(p.volume) for p in pieces.values()):.0f} mm^3), one part each, patch_size_mm=1, "
               "max_volume_error=None")


def mesh_model(model, h: float) -> None:
    """Gmsh on the model (its shared faces kept): time, tetrahedra, ABAQUS-style check, conformity."""
    from ctkit.mesh import check_conformity, check_mesh, meshing_info, tetrahedralize

    t0 = time.perf_counter()
    try:
        tets = tetrahedralize(model, engine="gmsh", edge_length=h)
    except CTKitError as exc:
        print(f"  Gmsh at h {h:g} mm: refused after {time.perf_counter() - t0:.1f} s: {exc}", flush=True)
        return
    info, q = meshing_info(tets), check_mesh(tets)
    conf = check_conformity(tets)
    print(f"  Gmsh at h {h:g} mm: {tets.n_cells:,} tetrahedra in {time.perf_counter() - t0:.1f} s (Gmsh "
          f"{info['gmsh_seconds']:.1f} s: {info.get('source', '')}); ABAQUS-style warnings {q.n_warnings} "
          f"({q.warnings_pct:.3f} %), errors {q.n_errors}, min dihedral {q.summary()['min_dihedral']:.2f} deg; "
          f"conformal {'yes' if conf.conformal else 'no'} ({len(conf.interfaces)} interfaces)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-cranium", action="store_true", help="leave out the head CT's skull and mandible")
    ap.add_argument("--skip-lumbar", action="store_true", help="leave out the real lumbar CT's L3")
    ap.add_argument("--only", default=None, help="fit only the surfaces whose name contains this (e.g. skull)")
    ap.add_argument("--thin-plates", action="store_true", help="only the thin-plate series (why thin bone fails)")
    ap.add_argument("--mesh", type=float, default=None, metavar="H",
                    help="also mesh each model of several parts with Gmsh at edge length H mm (minutes)")
    args = ap.parse_args()
    print(f"bench_solid: {load()}")
    if args.thin_plates:
        thin_plates()
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, surf, how in cases(args.skip_cranium, args.skip_lumbar, args.only):
            surf, options = surf if isinstance(surf, tuple) else (surf, {})
            parts = surf if isinstance(surf, dict) else {"part1": surf}
            tris = sum(p.n_cells for p in parts.values())
            g = ", ".join(str(genus(p)) for p in parts.values())
            print(f"\n{name}: {how}\n  {tris:,} triangles, genus {g}", flush=True)
            t0 = time.perf_counter()
            try:
                model = fit_nurbs(surf, **options)
            except CTKitError as exc:
                t_fit = time.perf_counter() - t0
                print(f"  refused after {t_fit:.1f} s: {exc}", flush=True)
                fig = getattr(exc, "figures", None)
                if fig and isinstance(surf, pv.PolyData):
                    explain_refusal(surf, fig)
                rows.append((name, tris, 0, t_fit, "refused", *[float("nan")] * 5))
                continue
            t_fit = time.perf_counter() - t0
            rec = list({tuple(r.get("union_of") or [k]): r for k, r in model.record.items()}.values())  # a union once
            split = (sum(r["layout_s"] for r in rec), sum(r["fit_s"] for r in rec), sum(r["sew_s"] for r in rec))
            refine = sum(r["refinements"] for r in rec)
            methods = sorted({r["layout_method"] for r in rec})
            dropped = sum(r["dropped_components"] for r in rec)
            rep = solid_report(model, reference=surf)
            path = Path(tmp) / "model.step"
            t1 = time.perf_counter()
            write_step(model, path)
            t2 = time.perf_counter()
            back = read_step(path)
            t3 = time.perf_counter()
            same = abs(solid_report(back, seams=False).volume_mm3 / rep.volume_mm3 - 1)
            d, a = rep.deviation, rep.seam_angle_deg
            print(f"  {rep.n_patches} patches ({refine} refinement(s)); fit {t_fit:.1f} s "
                  f"(layout {split[0]:.1f}, least squares {split[1]:.1f}, sewing {split[2]:.1f}); "
                  f"valid {rep.is_valid}, closed {rep.is_closed}", flush=True)
            print(f"  layout: {'; '.join(methods)}"
                  + "".join(f" (why: {(r['attempts'] or [r])[0]['layout_problems'][0]})" for r in rec
                            if (r["attempts"] or [r])[0]["layout_problems"])
                  + (f"; {dropped} component(s) collapsed to a point left out" if dropped else ""))
            print(f"  volume {100 * rep.volume_error:+.3f} %, area {100 * rep.area_error:+.3f} %; deviation "
                  f"solid->surface {d['mean_mm']:.4f} / {d['p95_mm']:.4f} / {d['max_mm']:.4f} mm, "
                  f"surface->solid {d['reverse_mean_mm']:.4f} / {d['reverse_p95_mm']:.4f} / "
                  f"{d['reverse_max_mm']:.4f} mm (mean / 95 % / max)")
            unf = [u for r in rec for u in r.get("unfolds", [])]
            print(f"  crossing faces (solid_report) {rep.crossing_faces}"
                  + (f"; folds refitted: {', '.join(str(u['crossing_patches']) + ' -> ' + str(u['crossing_after']) + ' patches (' + format(u['seconds'], '.1f') + ' s)' for u in unf)}"
                     if unf else "; no fold to refit"))
            print(f"  seam angle mean {a['mean']:.2f}, 95 % {a['p95']:.2f}, max {a['max']:.1f} deg; STEP "
                  f"{path.stat().st_size / 1e6:.1f} MB, write {t2 - t1:.1f} s, read {t3 - t2:.1f} s, "
                  f"volume after the round trip {same:.1e} off")
            if isinstance(surf, dict) and len(surf) > 1:
                seen, gaps = set(), []
                for part, p in rep.parts.items():
                    for other, gap in p.get("interfaces", {}).items():
                        if (other, part) not in seen:
                            seen.add((part, other))
                            gaps.append(f"{part}-{other} {gap['shared_faces']} shared faces, {gap['gap_mean_mm']:.3f} / "
                                        f"{gap['gap_max_mm']:.3f} mm")
                print("  interfaces (solid_report; gap mean / max): " + ("; ".join(gaps) or "none found"))
                for part, r in model.record.items():
                    if r.get("union_of"):
                        sheets = ", ".join(f"{'-'.join(i['parts'])} {i['deviation_max_mm']:.3f} mm (rim "
                                           f"{i['rim_deviation_max_mm']:.3f})" for i in r["interfaces"])
                        print(f"  {part}: {r['n_patches']} faces, volume {100 * r['volume_error']:+.3f} % vs its "
                              f"surface; sheet faces' largest deviation {sheets}; sheet faces {r['interface_s']:.1f} s, "
                              f"cut and pieces assigned {r['split_s']:.1f} s ({r['cut_attempts']} attempt(s), faces "
                              f"{r['interfaces'][0]['margin_mm']:.2g} mm past the sheets)")
            if args.mesh and isinstance(surf, dict) and len(surf) > 1:
                mesh_model(model, args.mesh)
            rows.append((name, tris, rep.n_patches, t_fit, str(rep.is_valid and rep.is_closed), rep.volume_error,
                         d["mean_mm"], d["p95_mm"], max(d["max_mm"], d["reverse_max_mm"]), a["p95"]))
    print(f"\nsummary ({load()}):")
    print(f"{'surface':<22} {'triangles':>9} {'patches':>7} {'fit s':>6} {'valid+closed':>12} {'volume':>8} "
          f"{'dev mean':>8} {'dev 95%':>8} {'dev max':>8} {'seam 95%':>8}")
    for name, tris, n, t, ok, ve, dm, d95, dx, sa in rows:
        print(f"{name:<22} {tris:>9,} {n:>7} {t:>6.1f} {ok:>12} {100 * ve:>+7.3f}% {dm:>8.4f} {d95:>8.4f} "
              f"{dx:>8.4f} {sa:>7.2f}d")


if __name__ == "__main__":
    main()
