"""SurfaceWidget, SnakeWidget and EditWidget responsiveness, measured kernel-side.

Run: python benchmarks/bench_interactive_stages.py

Targets (issue 7): lambda or iteration change to updated surface within
0.5 s for a ~100k-triangle surface; the snake animation at least 5 frames
per second on a 200^3 crop. Each figure is printed as a number and as a
ratio to the library call underneath.

1. Surface: the 512x512x157 vertebra phantom (``ctkit.data.vertebra``,
   scaled 1.5x so that its marching cubes surface has ~100k triangles).
   A slider event is simulated by setting the slider's value, as the
   browser's message does: on the main thread, then on another thread with
   the main thread's asyncio loop running (JupyterLab's comms over
   subshells: the update is handed to the main thread). Library call:
   ``smooth_laplacian`` with the prebuilt operator (what the widget runs),
   and without it (set-up paid each time).
2. Snake: a 200^3 crop at 0.3 mm (``ctkit.data.vertebra(size=(200,)*3)``),
   one seed bubble, the default weights. In the background (the asyncio
   loop of the main thread rendering the 3-D frames handed to it, as in a
   kernel) and blocking. Frames per second = 3-D frames rendered while the
   snake ran / run time. Library call: ``region_competition`` alone.
3. Edit: one brush dab sent as the slice canvas's mouse message on the 512x512x157
   phantom, to the new slice; library call: ``ctkit.segment.paint``.
"""

import asyncio
import os
import statistics
import threading
import time

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np  # noqa: E402
import pyvista as pv  # noqa: E402

from ctkit import data  # noqa: E402
from ctkit import segment as seg  # noqa: E402
from ctkit import surface as srf  # noqa: E402
from widgets._base.scene import MainThreadRunner  # noqa: E402
from widgets.edit import EditWidget  # noqa: E402
from widgets.snake import SnakeWidget  # noqa: E402
from widgets.surface import SurfaceWidget  # noqa: E402

pv.OFF_SCREEN = True
ROWS = []


def median_time(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def row(name, t, target, lib_name, t_lib, unit="ms"):
    ROWS.append((name, t, target, lib_name, t_lib, unit))


def print_rows(title):
    print(f"\n## {title}")
    print(f"{'step (median)':<60} {'value':>9} {'target':>8} {'library call':<36} {'lib':>8} {'ratio':>6}")
    for name, t, target, lib, t_lib, unit in ROWS:
        if unit == "ms":
            val, tgt = f"{t * 1000:7.1f}ms", f"{target * 1000:6.0f}ms" if target else ""
            lib_s = f"{t_lib * 1000:6.1f}ms" if t_lib else ""
            ratio = f"{t / t_lib:6.2f}" if t_lib else ""
        else:  # frames per second: ratio of times (run / library)
            val, tgt = f"{t:6.1f}fps", f"{target:5.0f}fps" if target else ""
            lib_s = f"{t_lib[0]:6.2f}s" if t_lib else ""
            ratio = f"{t_lib[1] / t_lib[0]:6.2f}" if t_lib else ""
        print(f"{name:<60} {val:>9} {tgt:>8} {lib:<36} {lib_s:>8} {ratio:>6}")
    ROWS.clear()


# --------------------------------------------------------------------------- surface

def bench_surface():
    t0 = time.perf_counter()
    ph = data.vertebra(scale=1.5)
    t_ph = time.perf_counter() - t0
    t0 = time.perf_counter()
    w = SurfaceWidget(ph.labels, label=1, method="laplacian", n_iter=20, relaxation_factor=0.1,
                      view_size=(640, 400))
    t_build = time.perf_counter() - t0
    raw = w.raw
    lams = [0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.3, 0.1]
    iters = [10, 20, 30, 40, 50, 25, 15, 5, 20, 35]

    def slider(widget_slider, values):
        out = []
        for v in values:
            t0 = time.perf_counter()
            widget_slider.value = v
            out.append(w.last_update["done"] - t0)
        return out

    lam_t = slider(w._w_lambda, lams)
    it_t = slider(w._w_iter, iters)
    smooth_s = w.last_update["smooth_s"]
    render_s = w.last_update["render_s"]
    assert w.stats["operators"] == 1, w.stats
    w._w_method.value = "taubin"
    taubin_t = slider(w._w_lambda, [0.3, 0.5, 0.6, 0.4, 0.5])
    w._w_method.value = "laplacian"
    w._w_lambda.value = 0.1
    w._w_iter.value = 20

    op = srf.laplacian_operator(raw)
    lib_op = median_time(lambda: srf.smooth_laplacian(raw, n_iter=20, relaxation_factor=0.1, operator=op))
    lib_noop = median_time(lambda: srf.smooth_laplacian(raw, n_iter=20, relaxation_factor=0.1))
    lib_taubin = median_time(lambda: srf.smooth_taubin(raw, n_iter=20, relaxation_factor=0.5, operator=op))

    # reduction change: decimate, build the operator, smooth, render
    red_t = []
    for r in (50, 70, 80):
        t0 = time.perf_counter()
        w._w_reduction.value = r
        red_t.append(w.last_update["done"] - t0)
    lib_dec = median_time(lambda: srf.decimate(raw, target_reduction=0.7), repeat=3)
    w._w_reduction.value = 0
    tris = w.last_update["triangles"]

    # the report (distance to the raw surface), measured when the sliders rest
    w._w_iter.value = 30
    t0 = time.perf_counter()
    w.wait()
    t_report = time.perf_counter() - t0
    lib_report = median_time(lambda: srf.surface_report(w.result, reference=raw, self_intersections=False), 3)

    # slider on another thread, the main loop running: the update is handed to the main thread
    async def threaded():
        w._scene.runner = MainThreadRunner(on_error=w._scene.runner.on_error)
        lat = []
        for v in [0.2, 0.35, 0.5, 0.25, 0.15, 0.45]:
            done = w.last_update.get("done")
            t0 = time.perf_counter()
            th = threading.Thread(target=setattr, args=(w._w_lambda, "value", v))
            th.start()
            th.join()
            while w.last_update.get("done") == done:
                await asyncio.sleep(0.001)
            lat.append(w.last_update["done"] - t0)
        return lat

    lat = asyncio.run(threaded())
    w.close()
    print(f"\nphantom 512x512x157 vertebra x1.5 ({t_ph:.1f} s to make); raw surface {raw.n_cells:,} triangles "
          f"(after reduction 0: {tris:,}); widget built in {t_build:.2f} s; of a lambda move: smoothing "
          f"{smooth_s * 1000:.0f} ms, render + PNG {render_s * 1000:.0f} ms")
    row("lambda -> updated 3-D surface (Laplacian, 20 it., main)", statistics.median(lam_t), 0.5,
        "smooth_laplacian(operator=op), 20 it.", lib_op)
    row("   same, ratio to the call without the operator", statistics.median(lam_t), None,
        "smooth_laplacian, set-up each time", lib_noop)
    row("iterations -> updated 3-D surface (Laplacian, 5-50 it., main)", statistics.median(it_t), 0.5,
        "smooth_laplacian(operator=op), 20 it.", lib_op)
    row("lambda -> updated 3-D surface (Taubin, 20 pairs, main)", statistics.median(taubin_t), 0.5,
        "smooth_taubin(operator=op), 20 pairs", lib_taubin)
    row("lambda on a callback thread -> 3-D (main-thread hand-over)", statistics.median(lat), 0.5,
        "smooth_laplacian(operator=op), 20 it.", lib_op)
    row("reduction % -> decimate + operator + smooth + render", statistics.median(red_t), None,
        "decimate(target_reduction=0.7)", lib_dec)
    row("report with distances to the raw surface (sliders at rest)", t_report, None,
        "surface_report(reference=raw)", lib_report)
    print_rows("SurfaceWidget (target: lambda or iteration change -> updated surface within 500 ms)")


# --------------------------------------------------------------------------- snake

def bench_snake():
    t0 = time.perf_counter()
    ph = data.vertebra(size=(200, 200, 200), spacing=(0.3, 0.3, 0.3))
    t_ph = time.perf_counter() - t0
    bc = np.asarray(ph.params["body_center_mm"])
    seed = (tuple(bc + [0.0, -7.0, 0.0]), 1.5)
    rec = seg.BoneRecipe()
    speed = seg.intensity_region(ph.image, lower=rec.lower, upper=rec.upper, smoothness=rec.smoothness)
    seeds = [seg.Sphere(*seed)]
    t0 = time.perf_counter()
    lib_out, lib_rep = seg.region_competition(speed, seeds, return_report=True)
    t_lib = time.perf_counter() - t0
    t0 = time.perf_counter()
    seg.region_competition(speed, seeds, iter_callback=lambda i, im: None, every=5)
    t_lib_cb = time.perf_counter() - t0

    async def background(every):
        w = SnakeWidget(ph.image, speed=speed, seeds=[seed], every=every, view_size=(420, 420))
        renders, frames = [], []
        real = w._scene.render

        def render():
            out = real()
            renders.append(time.perf_counter())
            return out

        w._scene.render = render
        w.observe(lambda c: frames.append((time.perf_counter(), c["new"][1])) if c["name"] == "frame" else None)
        t0 = time.perf_counter()
        w.run()
        while w.running:
            await asyncio.sleep(0.002)
        t_run = time.perf_counter() - t0
        await asyncio.sleep(0.5)  # the last frame at full resolution
        shown = w.last_update["frames_shown"]
        n_frames = len(w.frames)
        # frame rate in each stage: propagation, then the level set
        p_iter = w.report.propagation_iterations
        t_split = next((t for t, it in frames if it > p_iter), frames[-1][0])
        t_end = frames[-1][0]
        stage1 = sum(1 for t in renders if t0 <= t < t_split) / max(t_split - t0, 1e-9)
        stage2 = sum(1 for t in renders if t_split <= t <= t_end) / max(t_end - t_split, 1e-9)
        # scrubbing back: the t slider to the new 3-D view (full resolution)
        scrub = []
        for k in (n_frames // 4, n_frames // 2, 3 * n_frames // 4, n_frames - 2):
            t0 = time.perf_counter()
            w._w_t.value = k
            scrub.append(time.perf_counter() - t0)
        crop = w._frames.get(n_frames // 2)
        img = w._full_image(crop)
        t_mc = median_time(lambda: srf.marching_cubes(img), 3)
        return w, t_run, shown, n_frames, scrub, t_mc, (stage1, stage2)

    w2, t_run2, shown2, _, _, _, stages2 = asyncio.run(background(2))
    w2.close()
    w, t_run, shown, n_frames, scrub, t_mc, stages = asyncio.run(background(5))
    import SimpleITK as sitk

    same = bool(np.array_equal(sitk.GetArrayFromImage(w.result), sitk.GetArrayFromImage(lib_out)))
    contour_s, render_s, tris = w.last_update["contour_s"], w.last_update["render_s"], w.last_update["triangles"]
    w.reset()
    t0 = time.perf_counter()
    w.run(blocking=True)
    t_block = time.perf_counter() - t0
    w.close()
    print(f"\ncrop 200^3 at 0.3 mm ({t_ph:.1f} s to make); snake: {lib_rep.iterations} iterations, "
          f"{lib_rep.volumes_mm3[1] / 1000:.2f} mL; {n_frames} frames recorded (every 5 iterations); "
          f"widget result identical to the library's: {same}; last frame {tris:,} triangles "
          f"(contour {contour_s * 1000:.0f} ms, render {render_s * 1000:.0f} ms); region_competition with a "
          f"no-op callback every 5 iterations: {t_lib_cb:.2f} s")
    row("snake animation, every=5, background run (3-D frames / s)", shown / t_run, 5,
        "region_competition: run time vs library", (t_lib, t_run), unit="fps")
    row("   during propagation / during the level set", stages[0], None, f"level set: {stages[1]:.1f} fps",
        None, unit="fps")
    row("   frames recorded (slice view and t slider) / s", n_frames / t_run, None,
        "region_competition: run time vs library", (t_lib, t_run), unit="fps")
    row("snake animation, every=2, background run (3-D frames / s)", shown2 / t_run2, 5,
        "region_competition: run time vs library", (t_lib, t_run2), unit="fps")
    row("   during propagation / during the level set", stages2[0], None, f"level set: {stages2[1]:.1f} fps",
        None, unit="fps")
    row("snake run blocking (3-D once a second)", n_frames / t_block, None,
        "region_competition: run time vs library", (t_lib, t_block), unit="fps")
    row("t slider -> frame shown (slice + full-resolution 3-D)", statistics.median(scrub), None,
        "marching_cubes of that frame", t_mc)
    print_rows("SnakeWidget (target: animation >= 5 frames per second on a 200^3 crop)")


# --------------------------------------------------------------------------- edit

def bench_edit():
    ph = data.vertebra()
    w = EditWidget(ph.image, label=1, radius_mm=2.0, canvas_px=480)
    canvas = w._canvas.widget
    bc = np.asarray(ph.params["body_center_mm"])
    idx = np.floor(seg_world_to_index(ph.image, bc) + 0.5).astype(int)
    w.set_params(index=int(idx[2]))

    def message(kind, row_px, col_px, buttons):  # as the canvas's front end (slices.js) sends it
        x, y = w._canvas.screen_of(row_px, col_px)
        msg = {"type": "mouse", "kind": kind, "pane": 0, "row": row_px, "col": col_px, "x": x, "y": y, "button": 1,
               "buttons": buttons, "modifiers": []}
        canvas._handle_msg({"content": {"data": {"method": "custom", "content": msg}}, "buffers": []})

    press, release, undo = [], [], []
    for n in range(6):
        r, c = float(idx[1] + 3 * n - 8), float(idx[0])
        t0 = time.perf_counter()
        message("press", r, c, 1)
        t1 = time.perf_counter()
        message("release", r, c, 0)
        t2 = time.perf_counter()
        w.undo()
        t3 = time.perf_counter()
        press.append(t1 - t0)
        release.append(t2 - t1)
        undo.append(t3 - t2)
    lab = w.result
    center = w.pixel_to_world(float(idx[1]), float(idx[0]))
    t_lib = median_time(lambda: seg.paint(lab, center, 2.0, label=1, plane="axial"))
    w.close()
    row("mouse press -> dab painted, slice redrawn (512x512x157)", statistics.median(press), None,
        "paint(plane='axial'), one dab", t_lib)
    row("mouse release -> stroke committed (undo record, counts)", statistics.median(release), None,
        "paint(plane='axial'), one dab", t_lib)
    row("undo", statistics.median(undo), None, "paint(plane='axial'), one dab", t_lib)
    print_rows("EditWidget")


def seg_world_to_index(image, point):
    from ctkit.convert import world_to_index

    return world_to_index(image, np.asarray(point, float)[None])[0]


def main() -> None:
    bench_surface()
    bench_snake()
    bench_edit()


if __name__ == "__main__":
    main()
