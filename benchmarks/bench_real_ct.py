"""Real-CT segmentation benchmark: every lumbar vertebra of the development CT, six methods, one run.

Run: python benchmarks/bench_real_ct.py [--quick]   (about 5 minutes on 2 cores; --quick skips the
512 x 512 x 157 timing and the seed-robustness trials)

Data: ``ctkit.data.lumbar_ct()``, the abdomen/pelvis CT of TotalSegmentator's tests (122 x 101 x 112
voxels of 3 mm), and its two reference label maps (``"force_split"``, ``"spine_report"``: model
outputs, not manual truth; Dice about 0.9-0.95 against manual masks). The seeds are
``ctkit.data.lumbar_seeds()``: one 4.5 mm ball at the centre of each vertebral body L5-T12, one in S1
and one in the aorta (not contrast-filled in this scan, about 40 HU), the same for every method.

1. Per vertebra (L5 ... T12), against both references: Dice, mean surface distance (mm), volume
   ratio, and each method's time, for
   * ``grow_from_seeds`` with its defaults;
   * ``region_competition`` with its defaults on ``threshold_speed(lower=100, upper=1500)`` (ITK-SNAP's
     thresholding mode, smoothness 3), and once more with budgets of 120 cm3 and 120 mm per label
     (about twice a lumbar vertebra's volume here, 1.2 times its largest span); a seed whose ball holds
     no positive speed (the aorta here) cannot grow and enters as a locked ball of its label
     (``initial=``);
   * SimpleITK's ``ThresholdSegmentationLevelSetImageFilter`` (propagation 1.0, curvature 0.2,
     ``MaximumRMSError`` 1e-7 and 2000 iterations set explicitly) fed the same threshold speed with
     thresholds 0 and 2 (so its speed is that image's value; on the CT's HU it hardly moves in 300
     iterations), from the signed distance to all seed balls; one level set has no labels, so its
     region is split among the seeds by geodesic distance inside it (scikit-image's watershed on a
     flat image);
   * scikit-image's ``watershed`` on the gradient magnitude (recursive Gaussian, sigma 2 mm) with the
     seed balls and a background marker: every voxel more than 6 mm from any voxel above 100 HU and
     connected to the volume's border (the textbook "sure background");
   * scikit-image's ``random_walker`` (beta 3, ``cg_j``) with the same markers, on a crop around the
     spine (the seeds' box plus 45 mm; the whole volume takes over a minute here).
   The sigma and beta are the best of a few values tried on this CT (printed with the results).
   Time ratios against ``grow_from_seeds``.
2. ``grow_from_seeds`` time on a 120 x 126 x 164 crop and on a 512 x 512 x 157 volume, both made by
   resampling the development CT (linear, SimpleITK) to finer voxels, and its peak memory relative to
   the volume's ``nbytes``: resident memory (Linux VmHWM, reset before the call, minus the resident
   memory before it) and tracemalloc's peak of numpy allocations.
3. Seed robustness: ``grow_from_seeds`` with every seed moved by a random 3-6 mm (fixed RNG, 5
   trials, each moved seed kept inside its structure by the ``force_split`` reference) -> min and
   mean Dice of the six vertebrae.
"""

from __future__ import annotations

import os
import re
import sys
import time
import tracemalloc
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import SimpleITK as sitk  # noqa: E402
from scipy import ndimage  # noqa: E402

from ctkit import data  # noqa: E402
from ctkit import segment as seg  # noqa: E402
from ctkit.convert import array_to_image, index_to_world, world_to_index  # noqa: E402
from ctkit.errors import InputError  # noqa: E402

LOWER_HU, UPPER_HU = 100.0, 1500.0  # bone window of the level sets and markers (keeps the 70-200 HU trabecular bone)
BUDGET_MM3 = 120e3  # about twice a lumbar vertebra here (reference: 49-68 cm3)
EXTENT_MM = 120.0  # the reference vertebrae span 54-102 mm
SITK_ITER = 2000
WATERSHED_SIGMA_MM = 2.0
RW_BETA = 3.0
TARGETS = data.TARGET_VERTEBRAE
REFERENCES = ("force_split", "spine_report")


def _row(*cells):
    print("| " + " | ".join(str(c) for c in cells) + " |")


def _head(*cells):
    _row(*cells)
    _row(*["---"] * len(cells))


# --------------------------------------------------------------------------- data and scores

def load():
    """The CT, both reference label maps and the preset seeds."""
    ct, force_split = data.lumbar_ct(reference="force_split")
    _, spine_report = data.lumbar_ct(reference="spine_report")
    seeds, names = data.lumbar_seeds()
    return ct, {"force_split": force_split, "spine_report": spine_report}, seeds, names


def score(labels: np.ndarray, ct, refs: dict, names: dict) -> dict:
    """{(vertebra, reference): (Dice, mean surface distance mm, volume ratio)}; NaN for an empty label."""
    out = {}
    by_name = {n: k for k, n in names.items()}
    for ref_name, ref in refs.items():
        R = sitk.GetArrayViewFromImage(ref)
        for v in TARGETS:
            a_arr = labels == by_name[v]
            b_arr = np.asarray(R == data.REFERENCE_LABELS[v])
            a = array_to_image(a_arr.astype(np.uint8), reference=ct)
            b = array_to_image(b_arr.astype(np.uint8), reference=ct)
            try:
                sd = seg.surface_distance(a, b).mean
            except InputError:
                sd = float("nan")
            out[(v, ref_name)] = (seg.dice(a, b), sd, a_arr.sum() / b_arr.sum())
        del R
    return out


def _world(ct) -> np.ndarray:
    """World mm of every voxel centre, (N, 3) in [z, y, x] raveled order."""
    size = np.asarray(ct.GetSize())
    k, j, i = np.indices(tuple(size[::-1]))
    return index_to_world(ct, np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1))


def seed_markers(ct, seeds) -> np.ndarray:
    """int32 [z, y, x] image of the seed balls (their labels), 0 elsewhere."""
    world = _world(ct)
    mk = np.zeros(world.shape[0], np.int32)
    for s in seeds:
        mk[((world - np.asarray(s.center_mm)) ** 2).sum(axis=1) <= s.radius_mm ** 2] = s.label
    return mk.reshape(tuple(ct.GetSize())[::-1])


def seed_distance(ct, seeds) -> sitk.Image:
    """Signed distance (mm) to the nearest seed ball's surface: the bubbles' initial level set (< 0 inside)."""
    world = _world(ct)
    phi = np.full(world.shape[0], np.inf)
    for s in seeds:
        phi = np.minimum(phi, np.sqrt(((world - np.asarray(s.center_mm)) ** 2).sum(axis=1)) - s.radius_mm)
    return array_to_image(phi.reshape(tuple(ct.GetSize())[::-1]).astype(np.float32), reference=ct)


def sure_background(C: np.ndarray, spacing_zyx) -> np.ndarray:
    """Voxels more than 6 mm from every voxel at or above LOWER_HU, connected to the volume's border.

    The connection leaves out low-density pockets enclosed by bone (a vertebral body's marrow can
    hold one: a marker there floods the body), keeps the spinal canal (open along z).
    """
    far = ndimage.distance_transform_edt(C < LOWER_HU, sampling=spacing_zyx) > 6.0
    comp, _ = ndimage.label(far)
    faces = np.concatenate([comp[0].ravel(), comp[-1].ravel(), comp[:, 0].ravel(), comp[:, -1].ravel(),
                            comp[:, :, 0].ravel(), comp[:, :, -1].ravel()])
    return np.isin(comp, np.setdiff1d(np.unique(faces), [0]))


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def caught_call(fn):
    """Run fn, returning (result, seconds, [warning texts])."""
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        out, dt = timed(fn)
    return out, dt, [str(w.message) for w in rec]


# --------------------------------------------------------------------------- the methods

def run_grow(ct, seeds):
    lab, dt, msgs = caught_call(lambda: seg.grow_from_seeds(ct, seeds))
    return sitk.GetArrayFromImage(lab), dt, msgs


def run_snake(ct, seeds, **kw):
    def go():
        speed = seg.threshold_speed(ct, lower=LOWER_HU, upper=UPPER_HU)
        s = sitk.GetArrayViewFromImage(speed)
        mk = seed_markers(ct, seeds)
        grow, locked = [], np.zeros(mk.shape, np.uint8)
        for sd in seeds:
            ball = mk == sd.label
            if ball.any() and float(s[ball].max()) > 0:
                grow.append(sd)
            else:  # cannot grow on this speed: a competitor holding its place
                locked[ball] = sd.label
        del s
        initial = array_to_image(locked, reference=ct) if locked.any() else None
        lab, rep = seg.region_competition(speed, grow, initial=initial, return_report=True, **kw)
        return lab, rep, [sd.label for sd in seeds if sd not in grow]

    (lab, rep, locked), dt, msgs = caught_call(go)
    note = rep.summary().replace("\n", "; ")
    if locked:
        note += f"; seeds locked (no positive speed in their ball): labels {locked}"
    return sitk.GetArrayFromImage(lab), dt, msgs + [note]


def run_sitk_levelset(ct, seeds, n_iter=SITK_ITER):
    def go():
        mk = seed_markers(ct, seeds)
        phi = seed_distance(ct, seeds)
        # fed the snake's own speed image with thresholds 0 and 2, its speed is that image's value: on the
        # CT's HU the speed scales with HU and the front hardly moves in 300 iterations (0.01-0.09 Dice)
        speed = seg.threshold_speed(ct, lower=LOWER_HU, upper=UPPER_HU)
        f = sitk.ThresholdSegmentationLevelSetImageFilter()
        f.SetLowerThreshold(0.0)
        f.SetUpperThreshold(2.0)
        f.SetPropagationScaling(1.0)
        f.SetCurvatureScaling(0.2)
        f.SetMaximumRMSError(1e-7)
        f.SetNumberOfIterations(n_iter)
        out = f.Execute(phi, speed)
        region = sitk.GetArrayFromImage(out) < 0
        from skimage.segmentation import watershed

        labels = watershed(np.zeros(region.shape, np.float32), np.where(region, mk, 0), mask=region)
        return labels, f.GetElapsedIterations(), f.GetRMSChange()

    (labels, its, rms), dt, msgs = caught_call(go)
    lost = [s.label for s in seeds if not (labels == s.label).any()]
    extra = f"; labels {lost} lost (their bubble vanished)" if lost else ""
    return labels, dt, msgs + [f"{its} iterations, last RMS change {rms:.2g}{extra}"]


def run_watershed(ct, seeds):
    from skimage.segmentation import watershed

    def go():
        C = sitk.GetArrayFromImage(ct).astype(np.float32)
        mk = seed_markers(ct, seeds)
        bg = max(s.label for s in seeds) + 1
        mk[sure_background(C, ct.GetSpacing()[::-1]) & (mk == 0)] = bg
        grad = sitk.GetArrayFromImage(sitk.GradientMagnitudeRecursiveGaussian(sitk.Cast(ct, sitk.sitkFloat32),
                                                                              WATERSHED_SIGMA_MM))
        lab = watershed(grad, mk)
        lab[lab == bg] = 0
        return lab

    lab, dt, msgs = caught_call(go)
    return lab, dt, msgs + [f"sigma {WATERSHED_SIGMA_MM:g} mm: the best of 1, 2, 3 and 4.5 mm tried on this CT "
                            "(at 1 mm the background floods L2: Dice 0.02)"]


def spine_crop(ct, seeds, margin_mm=45.0):
    """Index slices [z, y, x] of the seeds' bounding box plus a margin."""
    c = np.array([s.center_mm for s in seeds])
    idx = world_to_index(ct, np.concatenate([c - margin_mm, c + margin_mm]))
    size = np.asarray(ct.GetSize())
    lo = np.clip(np.floor(idx.min(axis=0)).astype(int), 0, size)
    hi = np.clip(np.ceil(idx.max(axis=0)).astype(int) + 1, 0, size)
    return tuple(slice(int(a), int(b)) for a, b in zip(lo[::-1], hi[::-1]))


def run_random_walker(ct, seeds, crop):
    from skimage.segmentation import random_walker

    def go():
        C = sitk.GetArrayFromImage(ct).astype(np.float32)
        mk = seed_markers(ct, seeds)
        bg = max(s.label for s in seeds) + 1
        mk[sure_background(C, ct.GetSpacing()[::-1]) & (mk == 0)] = bg
        sub = random_walker(C[crop], mk[crop], beta=RW_BETA, mode="cg_j", tol=1e-3)
        lab = np.zeros(C.shape, np.int32)
        lab[crop] = np.where(sub == bg, 0, sub)
        return lab

    lab, dt, msgs = caught_call(go)
    shape = tuple(s.stop - s.start for s in crop)[::-1]
    return lab, dt, msgs + [f"on a {shape[0]} x {shape[1]} x {shape[2]} crop (x, y, z) around the spine; beta "
                            f"{RW_BETA:g} is the best of 130 (skimage's default: mean Dice 0.42), 30, 10 and 3 tried "
                            "on this CT"]


# --------------------------------------------------------------------------- 1. the comparison

def compare(ct, refs, seeds, names):
    print("\n## 1. Every vertebra of the development CT, six methods, the same seeds")
    print(f"CT {ct.GetSize()} voxels of {ct.GetSpacing()} mm; seeds: "
          + ", ".join(f"{names[s.label]} {tuple(round(v, 1) for v in s.center_mm)}" for s in seeds)
          + f" (radius {seeds[0].radius_mm} mm)")
    crop = spine_crop(ct, seeds)
    methods = [
        ("grow_from_seeds (defaults)", lambda: run_grow(ct, seeds)),
        ("region_competition (defaults, threshold_speed 100-1500 HU)", lambda: run_snake(ct, seeds)),
        (f"region_competition + budgets ({BUDGET_MM3 / 1000:g} cm3, {EXTENT_MM:g} mm)",
         lambda: run_snake(ct, seeds, max_volume_mm3=BUDGET_MM3, max_extent_mm=EXTENT_MM)),
        ("SimpleITK ThresholdSegmentationLevelSet (+ geodesic split)", lambda: run_sitk_levelset(ct, seeds)),
        (f"skimage watershed (gradient, sigma {WATERSHED_SIGMA_MM:g} mm)", lambda: run_watershed(ct, seeds)),
        (f"skimage random_walker (beta {RW_BETA:g}, crop)", lambda: run_random_walker(ct, seeds, crop)),
    ]
    results = {}
    for name, fn in methods:
        labels, dt, notes = fn()
        results[name] = (score(labels, ct, refs, names), dt, notes)
        print(f"- {name}: {dt:.2f} s" + "".join(f"\n    note: {n}" for n in notes), flush=True)

    print("\nPer vertebra: Dice / mean surface distance (mm) / volume ratio, against force_split | spine_report")
    _head("method", *TARGETS)
    for name, (sc, _, _) in results.items():
        cells = []
        for v in TARGETS:
            a, b = sc[(v, "force_split")], sc[(v, "spine_report")]
            cells.append(f"{a[0]:.3f}/{a[1]:.2f}/{a[2]:.2f} \\| {b[0]:.3f}/{b[1]:.2f}/{b[2]:.2f}")
        _row(name, *cells)

    t_grow = results[methods[0][0]][1]
    print("\nSummary over the six vertebrae (targets: Dice >= 0.85, mean surface distance <= 1.0 mm, volume within 10 %)")
    _head("method", "time (s)", "time / grow_from_seeds", "reference", "Dice mean", "Dice min", "MSD mean (mm)",
          "MSD max (mm)", "volume ratio range", "vertebrae on target")
    for name, (sc, dt, _) in results.items():
        for r in REFERENCES:
            d = np.array([sc[(v, r)][0] for v in TARGETS])
            m = np.array([sc[(v, r)][1] for v in TARGETS])
            q = np.array([sc[(v, r)][2] for v in TARGETS])
            ok = int(np.sum((d >= 0.85) & (m <= 1.0) & (np.abs(q - 1) <= 0.1)))
            _row(name if r == REFERENCES[0] else "", f"{dt:.2f}" if r == REFERENCES[0] else "",
                 f"{dt / t_grow:.1f}x" if r == REFERENCES[0] else "", r, f"{d.mean():.3f}", f"{d.min():.3f}",
                 f"{np.nanmean(m):.2f}", f"{np.nanmax(m):.2f}", f"{q.min():.2f}-{q.max():.2f}", f"{ok}/6")
    return results


# --------------------------------------------------------------------------- 2. size and memory

def resampled(ct, size, spacing, center_mm=None):
    """The CT resampled (linear) onto a grid of ``size`` voxels of ``spacing`` mm, same direction.

    Centred on ``center_mm`` (a crop) or, by default, covering the CT's own box.
    """
    d = np.asarray(ct.GetDirection(), float).reshape(3, 3)
    size = np.asarray(size, int)
    sp = np.asarray(spacing, float)
    if center_mm is None:
        old_sp = np.asarray(ct.GetSpacing(), float)
        corner = np.asarray(ct.GetOrigin()) - d @ (old_sp / 2)
        origin = corner + d @ (sp / 2)
    else:
        origin = np.asarray(center_mm, float) - d @ (sp * (size - 1) / 2)
    return sitk.Resample(ct, [int(v) for v in size], sitk.Transform(), sitk.sitkLinear, tuple(origin), tuple(sp),
                         ct.GetDirection(), -1024.0, ct.GetPixelID())


def _status_kib(field: str) -> int | None:
    try:
        return int(re.search(fr"{field}:\s+(\d+)", Path("/proc/self/status").read_text()).group(1))
    except (OSError, AttributeError):
        return None


def _reset_hwm() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def make_volume(kind: str):
    """The development CT ("dev"), a 120x126x164 crop at 2 mm ("crop") or 512x512x157 ("big"); and the seeds."""
    ct, _, seeds, _ = load()
    if kind == "crop":
        center = np.mean([s.center_mm for s in seeds], axis=0)
        ct = resampled(ct, (120, 126, 164), (2.0, 2.0, 2.0), center)
    elif kind == "big":
        ext = np.asarray(ct.GetSize()) * np.asarray(ct.GetSpacing())
        ct = resampled(ct, (512, 512, 157), ext / np.array([512, 512, 157]))
    return ct, seeds


def _rss_peak_child(kind: str, queue) -> None:
    """In a fresh process: resident memory peak of one grow_from_seeds call above what was resident before."""
    vol, seeds = make_volume(kind)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seg.grow_from_seeds(make_volume("dev")[0], seeds)  # imports and first-call caches, on a small volume
        if not _reset_hwm() or _status_kib("VmRSS") is None:
            queue.put(None)
            return
        before = _status_kib("VmRSS")
        seg.grow_from_seeds(vol, seeds)
        queue.put((_status_kib("VmHWM") - before) * 1024)


def rss_peak(kind: str):
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_rss_peak_child, args=(kind, q))
    p.start()
    out = q.get()
    p.join()
    return out


def grow_cost(kind: str, label: str):
    """Time of grow_from_seeds, its resident peak (fresh process) and tracemalloc peak."""
    vol, seeds = make_volume(kind)
    nbytes = sitk.GetArrayViewFromImage(vol).nbytes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t, c = time.perf_counter(), time.process_time()
        seg.grow_from_seeds(vol, seeds)
        dt, cpu = time.perf_counter() - t, time.process_time() - c
        tracemalloc.start()
        out = seg.grow_from_seeds(vol, seeds)
        _, traced = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        del out
    rss = rss_peak(kind)
    _row(label, "x".join(str(v) for v in vol.GetSize()), "x".join(f"{v:.3f}" for v in vol.GetSpacing()),
         f"{dt:.2f}", f"{cpu:.2f}", f"{nbytes / 2**20:.1f}",
         "n/a" if rss is None else f"{rss / 2**20:.0f} ({rss / nbytes:.1f}x)", f"{traced / 2**20:.0f} ({traced / nbytes:.1f}x)")
    return dt


def scaling(ct, seeds, quick):
    print("\n## 2. grow_from_seeds on larger grids (the development CT resampled, linear, with SimpleITK)")
    center = np.mean([s.center_mm for s in seeds], axis=0)
    print(f"crop: 2 mm voxels, centred on the seeds' mean ({', '.join(f'{float(v):.1f}' for v in center)}) mm; "
          "512 x 512 x 157: the CT's whole box at finer voxels; the seeds unchanged (world mm). "
          "Peak RSS: in a fresh process, VmHWM reset before the call minus VmRSS before it; tracemalloc sees numpy's "
          "buffers only; both relative to the volume's nbytes (int16)")
    print(f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (the CPU time of the process is "
          "what an idle machine would take, near enough)")
    _head("volume", "size (x, y, z)", "spacing (mm)", "time (s)", "CPU time (s)", "volume nbytes (MiB)",
          "peak RSS above start (MiB)",
          "tracemalloc peak (MiB)")
    grow_cost("dev", "development CT as is")
    grow_cost("crop", "120x126x164 crop (resampled to 2 mm)")
    if not quick:
        grow_cost("big", "512x512x157 (resampled to finer voxels)")


# --------------------------------------------------------------------------- 3. seed robustness

def robustness(ct, refs, seeds, names, trials=5, lo_mm=3.0, hi_mm=6.0, rng_seed=12):
    print(f"\n## 3. Seed robustness: every seed moved by a random {lo_mm:g}-{hi_mm:g} mm, {trials} trials "
          f"(numpy default_rng({rng_seed})), kept inside its structure (force_split)")
    rng = np.random.default_rng(rng_seed)
    R = sitk.GetArrayFromImage(refs["force_split"])
    size = np.asarray(ct.GetSize())
    mins, means = [], []
    _head("trial", "largest move (mm)", "Dice min", "Dice mean", "Dice per vertebra (L5..T12)")
    for t in range(trials):
        moved, moves = [], []
        for s in seeds:
            want = data.REFERENCE_LABELS[names[s.label]]
            for _ in range(10000):
                u = rng.normal(size=3)
                dist = rng.uniform(lo_mm, hi_mm)
                c = np.asarray(s.center_mm) + dist * u / np.linalg.norm(u)
                i, j, k = np.floor(world_to_index(ct, c[None])[0] + 0.5).astype(int)
                if np.all((0 <= np.array([i, j, k])) & (np.array([i, j, k]) < size)) and R[k, j, i] == want:
                    break
            else:
                raise RuntimeError(f"no moved position inside {names[s.label]} after 10000 draws")
            moved.append(seg.Sphere(tuple(c), s.radius_mm, s.label))
            moves.append(dist)
        labels, _, _ = run_grow(ct, moved)
        sc = score(labels, ct, {"force_split": refs["force_split"]}, names)
        d = [sc[(v, "force_split")][0] for v in TARGETS]
        mins.append(min(d))
        means.append(float(np.mean(d)))
        _row(t + 1, f"{max(moves):.1f}", f"{min(d):.3f}", f"{np.mean(d):.3f}", " ".join(f"{x:.3f}" for x in d))
    print(f"seed robustness: grow_from_seeds Dice over {trials} trials x 6 vertebrae: min {min(mins):.3f}, "
          f"mean {np.mean(means):.3f} (seeds moved {lo_mm:g}-{hi_mm:g} mm)")


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    t0 = time.perf_counter()
    ct, refs, seeds, names = load()
    compare(ct, refs, seeds, names)
    scaling(ct, seeds, quick)
    if not quick:
        robustness(ct, refs, seeds, names)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
