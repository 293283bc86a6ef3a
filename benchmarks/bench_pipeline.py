"""The whole pipeline on the 512x512x157 vertebra phantom: per-stage time and peak memory, cached re-runs,
and a batch on a local 2-worker Dask cluster against the same studies one after another.

Run with ``python benchmarks/bench_pipeline.py [--batch 4] [--skip-batch]`` (about 3 minutes on 2 cores).

Figures, all measured in this one run:

* the first run (every step computed) with the demo's parameters, per step time and peak resident
  memory of this process (Linux VmHWM, reset before each step), plus the peak of the child
  processes (fTetWild, ccx);
* a re-run after changing only ``surface__target_reduction``: the surface adjustment and every
  stage after it re-run (the mesh too, since the surface changed), the rest comes from memory;
  the same up to the surface stage only (what an interactive view of the surface re-runs);
* a re-run of a new pipeline from the on-disk cache (an interrupted run resuming);
* the batch throughput ratio (sequential time / batch time) on ``--batch`` smaller phantoms.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from ctkit import data  # noqa: E402
from ctkit.pipeline import DEMO_PARAMS, Pipeline  # noqa: E402


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def table(pl: Pipeline) -> None:
    print(f"  {'stage':>9} {'step':<9} {'time s':>8} {'peak MB':>9}  from")
    for r in pl.results.values():
        print(f"  {r.stage:>9} {r.step:<9} {r.seconds:8.2f} {r.peak_mb or 0:9.0f}  {r.source}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=4, help="studies in the batch comparison")
    ap.add_argument("--skip-batch", action="store_true")
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    ph = data.vertebra(acquisition="cspine")
    print(f"input: vertebra phantom {ph.image.GetSize()} voxels, spacing {ph.image.GetSpacing()} mm")
    params = DEMO_PARAMS["phantom"]
    with tempfile.TemporaryDirectory() as tmp:
        pl = Pipeline(ph.image, params=params, cache_dir=Path(tmp) / "cache")
        t_first, _ = timed(pl.run)
        first_params = pl.params
        print(f"\nfirst run (all computed): {t_first:.1f} s")
        table(pl)
        n = pl.results["mesh"].info["n_elements"]
        fe = pl.results["fe"].info
        print(f"  {n} elements, {pl.results['mesh'].info['n_warnings']} warnings, "
              f"{pl.results['mesh'].info['n_errors']} errors; fe {fe.get('status')}, "
              f"stiffness {fe.get('stiffness_N_per_mm', float('nan')):.4g} N/mm")
        peak_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        peak_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f"  peak memory: this process {peak_self:.0f} MB, largest child process {peak_children:.0f} MB "
              f"(target < 4096 MB)")

        t_same, _ = timed(pl.run)
        print(f"unchanged re-run (all from memory): {t_same:.3f} s ({t_first / t_same:.0f}x faster than the first run)")

        t_surf_first = sum(r.seconds for r in pl.results.values()
                           if r.stage in ("load", "resample", "segment", "edit", "surface"))
        red = params["surface"]["target_reduction"]
        pl.set_params(surface__target_reduction=round(red - 0.1, 3))
        t_full_again, _ = timed(pl.run)
        ratio = t_first / t_full_again
        print(f"\nre-run after surface__target_reduction {red} -> {red - 0.1:.2f}: {t_full_again:.1f} s, "
              f"{ratio:.1f}x faster than the first run (target >= 5x: {'met' if ratio >= 5 else 'missed'})")
        table(pl)
        must = [r for r in pl.results.values() if r.source == "computed"]
        t_must = sum(r.seconds for r in must)
        first_steps = {r.step: r.seconds for r in pl.results.values()}
        print(f"  what a new reduction must recompute ({', '.join(r.step for r in must)}: a new surface is a new "
              f"fTetWild input, so a new mesh, new materials and a new solve) took {t_must:.1f} s now; the steps "
              f"served from the cache took {sum(v for k, v in first_steps.items() if k not in {r.step for r in must}):.1f} s "
              f"in the first run: the most any cache can give here is {t_first / max(t_must, 1e-9):.1f}x")
        pl.set_params(surface__target_reduction=round(red - 0.2, 3))
        t_surf_again, _ = timed(lambda: pl.run(until="surface"))
        print(f"\nup to the surface only, after another change of the reduction: {t_surf_again:.2f} s vs "
              f"{t_surf_first:.2f} s computed from scratch: {t_surf_first / t_surf_again:.1f}x faster "
              f"(what the surface widget and PipelineApp's surface tab re-run)")
        resumed = Pipeline(ph.image, params=first_params, cache_dir=Path(tmp) / "cache")
        t_disk, _ = timed(resumed.run)
        print(f"new pipeline resuming from the disk cache: {t_disk:.2f} s ({t_first / t_disk:.1f}x faster than "
              f"computing; sources {sorted({r.source for r in resumed.results.values()})})")

    if not args.skip_batch:
        batch(args.batch)
    return 0


def batch(n: int) -> None:
    from ctkit import write_volume
    from ctkit.batch import run_batch
    from ctkit.pipeline import params_to_toml, validate_params

    print(f"\nbatch: {n} phantoms (256x256x80 at 0.75 x 0.75 x 1.25 mm, scales 0.9-1.1)")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = []
        for i in range(n):
            ph = data.vertebra(size=(160, 140, 40), spacing=(0.75, 0.75, 1.25), scale=0.9 + 0.2 * i / max(1, n - 1),
                               seed=i)
            p = tmp / f"study{i}.nrrd"
            write_volume(ph.image, p)
            paths.append(p)
        params = validate_params({"mesh": {"quality": "fast"}})
        config = tmp / "config.toml"
        config.write_text(params_to_toml(params))
        t0 = time.perf_counter()
        for i, p in enumerate(paths):
            pl = Pipeline(p, params=params, cache_dir=tmp / f"seq{i}" / ".cache")
            pl.run()
            pl.save(tmp / f"seq{i}")
        t_seq = time.perf_counter() - t0
        summary = run_batch(config, paths, tmp / "batch", n_workers=2)
        print(f"  one after another in one process: {t_seq:.1f} s; Dask local cluster, 2 workers x 1 thread: "
              f"{summary.seconds:.1f} s (incl. cluster start); throughput ratio {t_seq / summary.seconds:.2f}x; "
              f"{len(summary.rows) - summary.n_failed}/{n} completed")
        print("  note: fTetWild uses every core in the sequential runs, so on 2 cores the ratio is bounded by "
              "the parts that run on one core (segmentation, surface, materials, report)")


if __name__ == "__main__":
    sys.exit(main())
