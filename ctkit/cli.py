"""The ``ctkit`` command: ``info``, ``demo``, ``run``, ``report``, ``batch``, ``fetch`` and ``cache clear``.

Progress goes to stderr, results to stdout (``info``, summaries) or to files
under ``--out``. Errors a user can fix end with one line on stderr and
exit status 2, not a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ._version import __version__
from .errors import CTKitError, Stopped


def _progress(quiet: bool):
    start = time.perf_counter()

    def say(msg: str) -> None:
        if not quiet:
            print(f"[ctkit {time.perf_counter() - start:6.1f}s] {msg}", file=sys.stderr, flush=True)

    return say


def _cmd_info(args) -> int:
    from .io import read_volume
    from .volume import summarize

    image = read_volume(args.path, series_uid=args.series_uid, spacing=args.spacing)
    summary = summarize(image)
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print(f"{args.path}")
        print(summary.to_text())
    return 0


def _demo_source(which: str, say):
    """The demo's input and the parameters it runs with."""
    from . import data
    from .pipeline import DEMO_PARAMS

    params = {k: dict(v) for k, v in DEMO_PARAMS[which].items()}
    if which == "lumbar":
        say("loading the real lumbar CT (totalsegmentator 2.18.0 test data, fetched once into the cache)")
        ct, _ = data.lumbar_ct()
        seeds, names = data.lumbar_seeds()
        # one click per vertebral body; the aorta of this scan has no contrast (about 40 HU), so a seed
        # there would seed nothing
        wanted = [s for s in seeds if names[s.label] in data.TARGET_VERTEBRAE]
        params["segment"]["seeds"] = [[*s.center_mm, s.radius_mm, s.label] for s in wanted]
        return ct, params, ("lumbar CT (abdomen/pelvis, 3 mm; TotalSegmentator's test scan, Apache-2.0), "
                            "L3 grown from one click per vertebra")
    if which == "cranium":
        say("loading the sample head CT (Debian package invesalius-examples)")
        path = data.cranium_path()
        params.setdefault("edit", {})["log"] = str(data.edit_log_path("cranium_mandible"))
        return path, params, ("cranium (InVesalius sample head CT): the skull, label 2 of the shipped edit log, "
                              "compressed from side to side between plates on the parietals")
    say("generating the vertebra phantom at the paper's C-spine acquisition (512x512x157)")
    ph = data.vertebra(acquisition="cspine")
    return ph.image, params, "vertebra phantom, 0.375 x 0.375 x 1.25 mm"


class _Progress:
    """Stage progress on stderr: a tqdm bar when tqdm is installed, else plain lines."""

    def __init__(self, quiet: bool, say):
        self.quiet, self.say = quiet, say
        self.bar = None
        if not quiet:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None and sys.stderr.isatty():
                from .pipeline import STAGES

                self.bar = tqdm(total=len(STAGES), file=sys.stderr, unit="stage", leave=True)

    def __call__(self, fraction: float, message: str) -> None:
        # the pipeline's progress(fraction, message): fraction over the run's stages (pl.run(): all of them)
        from .pipeline import STAGES

        check_stop()
        if self.quiet:
            return
        done = fraction * len(STAGES)
        if self.bar is not None:
            self.bar.set_description(message[:60])
            if int(done + 1e-9) > self.bar.n:
                self.bar.update(int(done + 1e-9) - self.bar.n)
            return
        if abs(done - round(done)) < 1e-9:  # a stage starts or ends
            self.say(message)

    def close(self):
        if self.bar is not None:
            self.bar.close()


_MADE: list[str] = []  # temporary folders this command made, removed when it ends


def _offscreen_env():
    import os

    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    if "VTK_WASM_DIR_OVERRIDE" not in os.environ:
        # the report's vtk.js export loads trame-vtklocal, which would otherwise try to download VTK WebAssembly
        import tempfile

        os.environ["VTK_WASM_DIR_OVERRIDE"] = tempfile.mkdtemp(prefix="ctkit-vtk-wasm-")
        _MADE.append(os.environ["VTK_WASM_DIR_OVERRIDE"])


def _clean_up() -> None:
    import os
    import shutil

    while _MADE:
        folder = _MADE.pop()
        shutil.rmtree(folder, ignore_errors=True)
        if os.environ.get("VTK_WASM_DIR_OVERRIDE") == folder:
            del os.environ["VTK_WASM_DIR_OVERRIDE"]


def _run_pipeline(pl, rf, args, say, label: str, extra=None) -> int:
    """Run ``pl``, save it into the run folder's staging area, add ``extra(staging)``, swap it in, report."""
    bar = _Progress(args.quiet, say)
    pl.progress = bar
    try:
        pl.run()
    finally:
        bar.close()
    check_stop()
    say("writing the outputs and the report")
    written = pl.save(rf.staging)
    prov = json.loads((rf.staging / "provenance.json").read_text(encoding="utf-8"))
    if extra is not None:
        written.update(extra(rf.staging))
    check_stop()  # the last moment to stop: after the swap the new run is there, whole
    rf.commit()
    written = {k: rf.final(v) for k, v in written.items()}
    if args.json:
        print(json.dumps({"data": label, "out": str(rf.out), "files": {k: str(v) for k, v in written.items()},
                          "counts": prov.get("counts"), "fe": pl.results["fe"].info if "fe" in pl.results else None,
                          "steps": [{k: s[k] for k in ("stage", "step", "source", "seconds", "peak_mb")}
                                    for s in prov["steps"]]}, indent=2))
        return 0
    print(label)
    for s in prov["steps"]:
        print(f"  {s['stage']:>9} {s['step']:<9} {s['seconds']:8.2f} s  {s['peak_mb'] or 0:8.0f} MB  ({s['source']})")
    counts = prov.get("counts", {})
    if counts:
        print("  " + ", ".join(f"{k.replace('n_', '')}: {v}" for k, v in counts.items()))
    solid = pl.results["solid"].info if "solid" in pl.results else None
    if solid is not None:
        if solid.get("status") == "completed":
            d = solid.get("deviation", {})
            print(f"  solid model: {solid.get('n_patches')} B-spline patches, deviation mean {d.get('mean_mm', 0):.3f} / "
                  f"max {d.get('max_mm_both', d.get('max_mm', 0)):.2f} mm, volume {100 * solid.get('volume_error', 0):+.2f} %")
        else:  # skipped or refused: say why in one line (the whole reason is in provenance.json and the report)
            print(f"  solid model: {solid.get('status')} ({str(solid.get('reason', '')).split('; ')[0]})")
    fe = pl.results["fe"].info if "fe" in pl.results else None
    if fe is not None:
        if fe.get("status") == "completed" and "stiffness_N_per_mm" in fe:
            print(f"  compression test: stiffness {fe['stiffness_N_per_mm']:.4g} N/mm "
                  f"({fe['displacement_mm']:.3g} mm along {fe['axis']})")
        else:
            print(f"  compression test: {fe.get('status')} ({fe.get('reason', '')})")
    print()
    for name, path in written.items():
        print(f"wrote {path}")
    return 0


def _use_cache(pl, rf, args) -> None:
    from .pipeline.cache import DiskCache

    pl.work_dir = rf.cache_dir / "work"  # ccx's and fTetWild's files, kept after a failure
    if getattr(args, "no_cache", False):
        pl.cache_dir = None
        return
    pl.cache_dir = rf.cache_dir
    DiskCache(rf.cache_dir).clean_partial()  # a killed run's half entries (we hold the folder's lock)


def _cmd_demo(args) -> int:
    from .io import read_volume, write_volume
    from .pipeline import Pipeline
    from .render import save_slices_png
    from .runfolder import RunFolder
    from .volume import summarize

    _offscreen_env()
    say = _progress(args.quiet)
    rf = RunFolder(args.out, kind="demo")  # --out problems stop here, before any work
    source, params, label = _demo_source(args.data, say)
    if isinstance(source, (str, Path)):
        rf = RunFolder(args.out, inputs=[source], kind="demo")
    image = read_volume(source) if isinstance(source, (str, Path)) else source
    summary = summarize(image)
    if not args.json:
        print(f"{label}\n{summary.to_text()}\n")
    pl = Pipeline(source, params=params)

    def extra(staging: Path) -> dict:
        files = {}
        (staging / "summary.json").write_text(json.dumps({"data": label, **summary.to_dict()}, indent=2),
                                              encoding="utf-8")
        files["summary.json"] = staging / "summary.json"
        if args.save_volume:
            write_volume(image, staging / "volume.nii.gz")
            files["volume.nii.gz"] = staging / "volume.nii.gz"
        labels = pl.outputs().get("labels")
        save_slices_png(image, staging / "slices.png", window="bone", title=label,
                        labels=labels if labels is not None and labels.GetSize() == image.GetSize() else None)
        files["slices.png"] = staging / "slices.png"
        return files

    with rf:
        _use_cache(pl, rf, args)
        return _run_pipeline(pl, rf, args, say, label, extra=extra)


def _cmd_run(args) -> int:
    from .errors import InputError
    from .pipeline import Pipeline
    from .runfolder import RunFolder

    _offscreen_env()
    say = _progress(args.quiet)
    pl = Pipeline.from_toml(Path(args.config))  # configuration problems stop here, then --out problems,
    rf = RunFolder(args.out, inputs=[args.input], kind="run")  # before any work
    if not Path(args.input).exists():
        raise InputError(f"--input {args.input}: no such file or folder; check the path")
    with rf:
        _use_cache(pl, rf, args)
        pl.set_source(args.input)
        return _run_pipeline(pl, rf, args, say, f"{args.input} with {args.config}")


def _cmd_report(args) -> int:
    from .report import export_notebook, write_report
    from .runfolder import folder_lock

    _offscreen_env()
    if str(args.run_dir).endswith(".ipynb"):
        path = export_notebook(args.run_dir, args.output, execute=not args.no_execute)
    elif args.output is None and Path(args.run_dir).is_dir():
        with folder_lock(args.run_dir, what="run folder"):  # not while a run is swapping it
            path = write_report(args.run_dir, args.output)
    else:
        path = write_report(args.run_dir, args.output)
    print(f"wrote {path}")
    return 0


def _cmd_cache(args) -> int:
    from .runfolder import clear_cache

    n, size = clear_cache(args.folder, what="folder")
    print(f"removed {n} cache entr{'y' if n == 1 else 'ies'} ({size / 1e6:.1f} MB) from {args.folder}")
    return 0


def _cmd_batch(args) -> int:
    from .batch import run_batch
    from .runfolder import check_out

    _offscreen_env()
    say = _progress(args.quiet)
    check_out(args.out, inputs=args.inputs)  # --out problems stop here, before any work

    def progress(done, total, row):
        check_stop()
        if not args.quiet:
            say(f"{done}/{total} {row['study']}: {row['status']}")

    summary = run_batch(args.config, args.inputs, args.out, scheduler=args.scheduler, n_workers=args.workers,
                        progress=progress)
    if args.json:
        print(json.dumps(summary.rows, indent=2))
    else:
        print(summary.to_text())
        print(f"\nwrote {summary.csv}\nwrote {summary.html}")
    n_ok = len(summary.rows) - summary.n_failed
    if summary.n_failed:
        for r in summary.rows:
            if r["status"] != "completed":
                print(f"ctkit batch: failed: {r['study']}: {r['error']}", file=sys.stderr)
        if n_ok and args.allow_failures:
            return 0
        return 1
    return 0


def _cmd_fetch(args) -> int:
    from .data.lumbar import fetch_lumbar

    say = _progress(args.quiet)
    say("fetching the real lumbar CT (totalsegmentator 2.18.0 sdist, pinned) into the cache")
    paths = fetch_lumbar(progress=None if args.quiet else _every_tenth(say))
    if not args.quiet:
        print(f"lumbar CT ready: {paths['ct']}")
    return 0


def _every_tenth(say):
    last = [-1]

    def progress(fraction, message):
        step = int(fraction * 10)
        if step != last[0]:
            last[0] = step
            say(message)
        return True

    return progress


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ctkit", description="CT stack to bone finite element model.")
    parser.add_argument("--version", action="version", version=f"ctkit {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="describe a CT volume (no patient fields)")
    info.add_argument("path", help="DICOM folder, NIfTI/MHA/NRRD file, .inv3 project or image-stack folder")
    info.add_argument("--series-uid", default=None, help="series to read from a DICOM folder")
    info.add_argument("--spacing", type=float, nargs=3, metavar=("SX", "SY", "SZ"), default=None,
                      help="voxel size in mm (required for 2-D image stacks)")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(func=_cmd_info)

    demo = sub.add_parser("demo", help="run the whole pipeline on built-in sample data")
    demo.add_argument("--out", default="ctkit-demo", help="output folder (default: ./ctkit-demo)")
    demo.add_argument("--data", choices=("lumbar", "cranium", "phantom"), default="lumbar",
                      help="the real lumbar CT (default; L3 grown from one click per vertebra), the real head CT "
                           "(the skull from the shipped edit log, compressed side to side) or the vertebra phantom")
    demo.add_argument("--save-volume", action="store_true", help="also write the volume as NIfTI")
    demo.add_argument("--no-cache", action="store_true", help="compute every step again (no OUT/.cache)")
    demo.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    demo.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    demo.set_defaults(func=_cmd_demo)

    run = sub.add_parser("run", help="run the pipeline with a TOML configuration")
    run.add_argument("config", help="TOML parameters ([stage] tables, see ctkit.pipeline.PARAMS)")
    run.add_argument("--input", required=True, help="CT input (DICOM folder, NIfTI/MHA/NRRD/.inv3, image stack)")
    run.add_argument("--out", required=True, help="output folder (never the input)")
    run.add_argument("--no-cache", action="store_true",
                     help="compute every step again, neither reading nor writing OUT/.cache")
    run.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    run.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    run.set_defaults(func=_cmd_run)

    report = sub.add_parser("report", help="(re)write the HTML report of a run folder, or export a notebook "
                            "to one offline HTML file")
    report.add_argument("run_dir", help="output folder of ctkit run / demo, or a notebook (.ipynb)")
    report.add_argument("--output", default=None,
                        help="HTML file (default: RUN_DIR/report.html, or the notebook's name with .html)")
    report.add_argument("--no-execute", action="store_true",
                        help="notebooks: convert the stored outputs instead of running the notebook first")
    report.set_defaults(func=_cmd_report)

    batch = sub.add_parser("batch", help="the pipeline over a cohort, one Dask task per study")
    batch.add_argument("config", help="TOML parameters")
    batch.add_argument("inputs", nargs="+", help="one CT input per study")
    batch.add_argument("--out", required=True, help="output folder (a sub-folder per study, summary.csv/html)")
    batch.add_argument("--scheduler", default=None, help="address of a running Dask scheduler "
                       "(default: a local cluster)")
    batch.add_argument("--workers", type=int, default=2, help="workers of the local cluster (default 2)")
    batch.add_argument("--allow-failures", action="store_true",
                       help="exit 0 when at least one study completed, even if others failed (default: exit 1 "
                       "when any study failed); the failures are in summary.csv either way")
    batch.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    batch.add_argument("--json", action="store_true", help="the summary rows as JSON on stdout")
    batch.set_defaults(func=_cmd_batch)

    fetch = sub.add_parser("fetch", help="download sample data into the cache (lumbar: the real spine CT)")
    fetch.add_argument("dataset", choices=("lumbar",), help="lumbar: TotalSegmentator's example abdomen CT "
                       "with its reference labels (PyPI sdist totalsegmentator==2.18.0, about 38 MB once)")
    fetch.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    fetch.set_defaults(func=_cmd_fetch)

    cache = sub.add_parser("cache", help="manage the step cache of a run or batch folder")
    cache_sub = cache.add_subparsers(dest="action", required=True)
    clear = cache_sub.add_parser("clear", help="remove FOLDER/.cache (and its studies' caches)")
    clear.add_argument("folder", help="the --out folder of ctkit run, demo or batch")
    clear.set_defaults(func=_cmd_cache)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"ctkit: warning: {message}", file=sys.stderr)


#: The first stop signal received (raising from a signal handler could land inside a C extension's import or
#: call and crash the interpreter: the handler only records it, and the run stops at its next checkpoint).
_STOP: dict = {"signum": None}


def _stop(signum, frame):
    import os

    if _STOP["signum"] is None:
        _STOP["signum"] = signum
        os.write(2, b"ctkit: stopping at the next step (send the signal again to stop at once)\n")
        return
    from .runfolder import abandon_all  # a second signal: tidy up what we staged and leave now

    abandon_all()
    _clean_up()
    os.write(2, b"ctkit: stopped at once; the output folder was left as it was\n")
    os._exit(128 + signum)


def check_stop() -> None:
    """Raise :class:`Stopped` when a stop signal arrived (called at the run's checkpoints)."""
    if _STOP["signum"] is not None:
        raise Stopped(_STOP["signum"])


def main(argv=None) -> int:
    import signal
    import threading
    import warnings

    parser = build_parser()
    args = parser.parse_args(argv)
    previous, warnings.showwarning = warnings.showwarning, _show_warning
    handlers = {}
    _STOP["signum"] = None
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT, getattr(signal, "SIGHUP", None)):
            if sig is not None:
                handlers[sig] = signal.signal(sig, _stop)
    try:
        return args.func(args)
    except CTKitError as exc:
        print(f"ctkit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system refused (full, read-only...): one line, not a traceback
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"ctkit {args.command}: error: {exc.strerror or exc}{where}; check the folder's free space and "
              "permissions", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ctkit {args.command}: interrupted; the output folder was left as it was", file=sys.stderr)
        return 130
    except Stopped as stop:
        name = signal.Signals(stop.signum).name
        print(f"ctkit {args.command}: stopped by {name}; the output folder was left as it was", file=sys.stderr)
        return 128 + stop.signum
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        warnings.showwarning = previous
        _clean_up()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
