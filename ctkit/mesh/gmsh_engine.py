"""The Gmsh engine of :func:`ctkit.mesh.tetrahedralize` (``engine="gmsh"``).

Gmsh (PyPI ``gmsh``, GPL-2.0-or-later, the optional extra ``[gmsh]``) meshes
either

- **clean surfaces**: the parts' triangles go in as discrete surfaces, one per
  set of parts that use them (a part's own skin; an interface two parts
  share), Gmsh classifies and reparametrises them (``classifySurfaces`` +
  ``createGeometry``), remeshes them at the wanted size and fills one volume
  per part, the shared surfaces bounding both neighbours, so the parts are
  conformal by construction; or
- **a STEP solid** (a :class:`ctkit.solid.SolidModel` or a ``.step`` file)
  through Gmsh's OpenCascade kernel, touching solids fragmented so that they
  share their faces (overlapping solids are refused: their overlap would be a
  volume of its own). A model whose solids were cut from one union goes in
  as an OpenCascade BRep that keeps the faces they share, and is not
  fragmented (a STEP gives each body its own copy of them).

The volumes are meshed with HXT (``Mesh.Algorithm3D = 10``) and optimised with
Gmsh's own and Netgen's optimisers. Gmsh runs in a child process: its global
state and its terminal output stay out of the caller, and a crash cannot take a
notebook kernel with it. It needs a closed, manifold, self-intersection-free
surface; fTetWild, the default engine, does not.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque

import numpy as np

from ..errors import InputError, MissingDependencyError
from .parts import Part

__all__ = ["gmsh_version", "mesh_surfaces_gmsh", "mesh_step_gmsh", "check_parts_apart", "INSTALL_HINT"]

INSTALL_HINT = "pip install ctkit-fe[gmsh]"

_WORKER = r"""
import json, math, sys, time
import numpy as np
job = json.loads(sys.argv[1])
import gmsh
t0 = time.perf_counter()
gmsh.initialize(["-noenv"], readConfigFiles=False)
gmsh.option.setNumber("General.Terminal", 0)
gmsh.model.add("ctkit")
print("CTKIT_PROGRESS 0.05 building the geometry", flush=True)
names = job["names"]
if job["kind"] == "surface":
    with np.load(job["input"]) as d:
        points, faces, group = d["points"], d["faces"], d["group"]
        group_parts = [tuple(int(x) for x in row) for row in d["group_parts"]]
    node_tags = np.arange(1, len(points) + 1)
    first = True
    for g in range(len(group_parts)):
        tag = gmsh.model.addDiscreteEntity(2)
        if first:
            gmsh.model.mesh.addNodes(2, tag, node_tags, points.ravel())
            first = False
        tri = faces[group == g]
        gmsh.model.mesh.addElementsByType(tag, 2, [], (tri + 1).ravel())
    remesh = bool(job.get("remesh", True))
    if remesh:
        gmsh.model.mesh.classifySurfaces(math.pi, True, True, math.pi)
        gmsh.model.mesh.createGeometry()
    # which parts each new surface bounds: its triangles' nodes are the input's (looked up as sorted
    # node triples, one 24-byte key per triangle)
    def rows(t):
        return np.ascontiguousarray(np.sort(np.asarray(t, dtype=np.int64).reshape(-1, 3), axis=1)).view(
            np.dtype((np.void, 24))).ravel()
    keys = rows(faces + 1)
    order = np.argsort(keys)
    keys = keys[order]
    loops = {i: [] for i in range(len(names))}
    for dim, stag in gmsh.model.getEntities(2):
        _, _, enodes = gmsh.model.mesh.getElements(2, stag)
        q = rows(enodes[0])
        at = np.minimum(np.searchsorted(keys, q), len(keys) - 1)
        hit = group[order[at[keys[at] == q]]]
        if not len(hit):
            raise SystemExit("a classified surface matches no input triangle")
        g = int(np.bincount(hit).argmax())
        for part in group_parts[g]:
            if part >= 0:
                loops[part].append(stag)
    volumes = {}
    for i in range(len(names)):
        loop = gmsh.model.geo.addSurfaceLoop(loops[i])
        volumes[gmsh.model.geo.addVolume([loop])] = i
    gmsh.model.geo.synchronize()
    # where three surfaces meet (the rim of an interface) small pockets between two parts can hide:
    # finer elements there keep their two sides apart
    rims = [c for _, c in gmsh.model.getEntities(1) if len(gmsh.model.getAdjacencies(1, c)[0]) >= 3] if remesh else []
    if rims and float(job["rim_size_fac"]) < 1.0:
        h = float(job["edge_length"])
        dist = gmsh.model.mesh.field.add("Distance")
        gmsh.model.mesh.field.setNumbers(dist, "CurvesList", rims)
        gmsh.model.mesh.field.setNumber(dist, "Sampling", 20)
        thr = gmsh.model.mesh.field.add("Threshold")
        gmsh.model.mesh.field.setNumber(thr, "InField", dist)
        gmsh.model.mesh.field.setNumber(thr, "SizeMin", h * float(job["rim_size_fac"]))
        gmsh.model.mesh.field.setNumber(thr, "SizeMax", h)
        gmsh.model.mesh.field.setNumber(thr, "DistMin", 0.5 * h)
        gmsh.model.mesh.field.setNumber(thr, "DistMax", 2.0 * h)
        gmsh.model.mesh.field.setAsBackgroundMesh(thr)
        background_field = thr
        job["min_size_fac"] = float(job["rim_size_fac"])
else:
    gmsh.option.setNumber("Geometry.OCCImportLabels", 1)
    ents = gmsh.model.occ.importShapes(job["input"])
    vols = [e for e in ents if e[0] == 3]
    gmsh.model.occ.synchronize()
    found = []
    for _, vtag in vols:
        label = gmsh.model.getEntityName(3, vtag) or ""
        found.append(label.split("/")[-1] if label else "")
    step_names = job.get("names") or []
    names = []
    for k, label in enumerate(found):
        name = label if label and label not in names else (step_names[k] if k < len(step_names) else f"part{k + 1}")
        names.append(name)
    # the solid (index in the file) each volume comes from: fragmenting touching solids makes their shared
    # faces one; overlapping solids would give their overlap as a volume of its own, in both
    parents = {vtag: [k] for k, (_, vtag) in enumerate(vols)}
    # a model whose solids were cut from one union (ctkit.solid.fit_nurbs) comes as a BRep with its shared
    # faces kept: fragmenting would only redo that cut (minutes for thousands of faces)
    if len(vols) > 1 and job.get("fragment", True):
        _, pieces = gmsh.model.occ.fragment(vols[:1], vols[1:])
        parents = {}
        for k, children in enumerate(pieces[:len(vols)]):
            for d, vtag in children:
                if d == 3:
                    parents.setdefault(vtag, []).append(k)
        gmsh.model.occ.synchronize()
        both = {vtag: p for vtag, p in parents.items() if len(p) > 1}
        if both:
            pairs = sorted({tuple(names[k] for k in p) for p in both.values()})
            lost = sum(gmsh.model.occ.getMass(3, vtag) for vtag in both)
            print("CTKIT_REFUSED " + json.dumps({"pairs": pairs, "volume_mm3": lost}), flush=True)
            gmsh.finalize()
            sys.exit(3)
    volumes = {vtag: p[0] for vtag, p in parents.items()}
h = float(job["edge_length"])
for key, value in (("Mesh.MeshSizeMax", h), ("Mesh.MeshSizeMin", h * float(job["min_size_fac"])),
                   ("Mesh.MeshSizeFromCurvature", 0), ("Mesh.MeshSizeExtendFromBoundary", 0),
                   ("Mesh.MeshSizeFromPoints", 0), ("Mesh.Algorithm3D", int(job.get("algorithm3d", 10))),
                   # at least 4 segments per curve: a small interface patch bounded by the same curves
                   # as its neighbours would otherwise be meshed with their very triangles
                   ("Mesh.MinimumCurveNodes", int(job.get("min_curve_nodes", 5))),
                   ("Mesh.Optimize", 1), ("Mesh.OptimizeNetgen", int(job["netgen"])),
                   ("General.NumThreads", int(job["threads"]))):
    gmsh.option.setNumber(key, value)
t1 = time.perf_counter()
print("CTKIT_PROGRESS 0.15 meshing the surfaces and the volumes (HXT) and optimising", flush=True)
gmsh.logger.start()


def generate3():
    try:
        gmsh.model.mesh.generate(3)
    except Exception as exc:  # noqa: BLE001 - HXT stopped; the surface mesh is kept for coinciding()
        return exc
    return None


# one call meshes the curves, the surfaces and the volumes: generate(3) after generate(2) meshes the
# (discrete) surfaces again, Gmsh not counting them as meshed (0.7 s of 3 s on the vertebra phantom). A
# surface mesh that needs repairing (below) is made again in a second run of this program, surfaces first
# (Gmsh meshes nothing more once HXT has stopped)
two_pass = bool(job.get("two_pass")) or job["kind"] != "surface"
if two_pass:
    gmsh.model.mesh.generate(2)
else:
    failed = generate3()


def coinciding():
    # centres of triangles meshed identically on two surfaces (two sheets meeting at a thin wedge)
    tris, owner = [], []
    for _, stag in gmsh.model.getEntities(2):
        _, _, en = gmsh.model.mesh.getElements(2, stag)
        if len(en):
            t = np.asarray(en[0], dtype=np.int64).reshape(-1, 3)
            tris.append(np.sort(t, axis=1))
            owner.append(np.full(len(t), stag))
    if not tris:
        return np.zeros((0, 3))
    t = np.concatenate(tris)
    _, inv, cnt = np.unique(t, axis=0, return_inverse=True, return_counts=True)
    dup = cnt[inv.ravel()] > 1
    if not dup.any():
        return np.zeros((0, 3))
    ntags, ncoord, _ = gmsh.model.mesh.getNodes()
    where = np.zeros(int(ntags.max()) + 1, dtype=np.int64)
    where[ntags.astype(np.int64)] = np.arange(len(ntags))
    xyz = ncoord.reshape(-1, 3)
    return xyz[where[t[dup]]].mean(axis=1)


# where two surfaces meet at a thin wedge, both can get the same ear triangle at a bend of their common
# curves (HXT then stops: "Found two overlapping facets"); mesh the surfaces finer around those places and
# again, then the volumes
n_repaired = 0
t2 = time.perf_counter()
if not two_pass and len(coinciding()):
    print("CTKIT_TWO_PASS", flush=True)
    gmsh.finalize()
    sys.exit(4)
if two_pass and job["kind"] == "surface":
    for attempt in range(3):
        spots = coinciding()
        if not len(spots):
            break
        n_repaired += len(spots)
        h = float(job["edge_length"])
        fine = h * (0.5 ** (attempt + 1))
        fields = [gmsh.model.mesh.field.add("Ball") for _ in spots]
        for f, c in zip(fields, spots):
            for k, v in (("Radius", 1.5 * h), ("Thickness", h), ("VIn", fine), ("VOut", h),
                         ("XCenter", c[0]), ("YCenter", c[1]), ("ZCenter", c[2])):
                gmsh.model.mesh.field.setNumber(f, k, float(v))
        prev = globals().get("background_field")
        fmin = gmsh.model.mesh.field.add("Min")
        gmsh.model.mesh.field.setNumbers(fmin, "FieldsList", fields + ([prev] if prev else []))
        gmsh.model.mesh.field.setAsBackgroundMesh(fmin)
        background_field = fmin
        gmsh.option.setNumber("Mesh.MeshSizeMin", min(fine, gmsh.option.getNumber("Mesh.MeshSizeMin")))
        gmsh.model.mesh.clear()
        print(f"CTKIT_REPAIR {attempt + 1} {len(spots)}", flush=True)
        gmsh.model.mesh.generate(2)
    print("CTKIT_REPAIRED", flush=True)
if two_pass:
    print("CTKIT_PROGRESS 0.45 meshing the volumes (HXT) and optimising", flush=True)
    gmsh.model.mesh.generate(3)
elif failed is not None:
    raise failed
t3 = time.perf_counter()
# the wall seconds of Gmsh's last surface and volume meshing, from its log
done = {}
for line in gmsh.logger.get():
    if line.startswith("Info: Done meshing ") and "(Wall " in line:
        done[line.split()[3]] = float(line.split("(Wall ")[1].split("s")[0])
gmsh.logger.stop()
tags, coords, _ = gmsh.model.mesh.getNodes()
index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
index[tags.astype(np.int64)] = np.arange(len(tags))
tets, owner = [], []
for vtag, part in volumes.items():
    types, _, nodes = gmsh.model.mesh.getElements(3, vtag)
    for ty, nd in zip(types, nodes):
        if ty == 4:
            t = index[np.asarray(nd, dtype=np.int64)].reshape(-1, 4)
            tets.append(t)
            owner.append(np.full(len(t), part, dtype=np.int64))
version = gmsh.__version__
gmsh.finalize()
np.savez(job["output"], points=coords.reshape(-1, 3), tets=np.concatenate(tets) if tets else np.zeros((0, 4), np.int64),
         part=np.concatenate(owner) if owner else np.zeros(0, np.int64))
import resource
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
try:  # ru_maxrss survives exec (it would be the parent's); VmHWM is this program's own
    with open("/proc/self/status") as fh:
        peak = next(float(l.split()[1]) / 1024.0 for l in fh if l.startswith("VmHWM:"))
except (OSError, StopIteration, ValueError):
    pass
print("CTKIT_DONE " + json.dumps({"version": version, "names": names, "seconds": time.perf_counter() - t0,
                                  "cpu_seconds": time.process_time(), "peak_memory_mb": peak,
                                  "geometry_seconds": t1 - t0, "surface_seconds": done.get("2D", 0.0),
                                  "volume_seconds": done.get("3D", 0.0), "repair_seconds": t3 - t2,
                                  "n_repaired": n_repaired}), flush=True)
"""


def gmsh_version() -> str | None:
    """The installed Gmsh's version, or None when the ``[gmsh]`` extra is missing."""
    try:
        import gmsh
    except ImportError:
        return None
    return str(getattr(gmsh, "__version__", "unknown"))


def _require() -> None:
    if gmsh_version() is None:
        raise MissingDependencyError(f'engine="gmsh" needs Gmsh (GPL-2.0-or-later): {INSTALL_HINT}')


def _children_cpu() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


#: seconds one repair of a surface mesh (finer triangles where two surfaces meet at a thin wedge) may take,
#: at least, and in multiples of the first run's time: at coarse sizes Gmsh's surface mesher can loop there
#: ("Impossible to recover edge"; the two-vertebrae phantom's surfaces at h 1.7-2.5 mm ran for over 15 minutes)
REPAIR_MIN_SECONDS = 60.0
REPAIR_FIRST_RUN_FACTOR = 10.0


def _run(job: dict, progress) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    tail: deque[str] = deque(maxlen=20)
    info = refused = None
    two_pass = False
    stalled: list[int] = []
    watchdog: threading.Timer | None = None
    t_start, cpu_start = time.perf_counter(), _children_cpu()
    env = dict(os.environ)
    # threads waiting at OpenMP barriers sleep instead of spinning: on a loaded machine spinning threads took
    # the cores from the working ones (vertebra phantom, 2 threads at load 1.8: 5.5 s spinning, 3.4 s passive)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    with subprocess.Popen(
        [sys.executable, "-c", _WORKER, json.dumps(job)], cwd=job["tmp"], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, errors="replace", bufsize=1,
    ) as proc:
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                line = line.rstrip()
                if line.startswith("CTKIT_DONE "):
                    info = json.loads(line[len("CTKIT_DONE "):])
                elif line == "CTKIT_TWO_PASS":
                    two_pass = True
                elif line.startswith("CTKIT_REPAIR"):
                    if watchdog is not None:
                        watchdog.cancel()
                    watchdog = None
                    if line != "CTKIT_REPAIRED":
                        attempt, n_spots = (int(x) for x in line.split()[1:3])
                        progress(0.3, f"repairing the surface mesh at {n_spots} places (attempt {attempt} of 3)")

                        def stop(_p=proc, _a=attempt):
                            stalled.append(_a)
                            _p.kill()

                        watchdog = threading.Timer(float(job.get("repair_limit_s") or REPAIR_MIN_SECONDS), stop)
                        watchdog.daemon = True
                        watchdog.start()
                elif line.startswith("CTKIT_REFUSED "):
                    refused = json.loads(line[len("CTKIT_REFUSED "):])
                elif line.startswith("CTKIT_PROGRESS "):
                    frac, _, msg = line[len("CTKIT_PROGRESS "):].partition(" ")
                    progress(float(frac), msg)
                else:
                    tail.append(line)
            rc = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        finally:
            if watchdog is not None:
                watchdog.cancel()
    if stalled:
        raise InputError(
            f"Gmsh's surface mesher did not finish repairing the surface mesh at edge_length={job['edge_length']:g} "
            f"mm within {float(job.get('repair_limit_s') or REPAIR_MIN_SECONDS):.0f} s (attempt {stalled[0]} of 3, where two surfaces meet at "
            "a thin wedge; at coarse sizes it can loop there): give a smaller edge_length (the two-vertebrae "
            "phantom meshes at 1.5 mm and below), or engine=\"ftetwild\" (engine=\"auto\" falls back to it)"
        )
    if two_pass and not job.get("two_pass"):
        # the surface mesh needs repairing: again, the surfaces meshed (and repaired) before the volumes; the
        # first run's time counted in
        first = time.perf_counter() - t_start
        first_cpu = _children_cpu() - cpu_start
        limit = job.get("repair_limit_s") or max(REPAIR_MIN_SECONDS, REPAIR_FIRST_RUN_FACTOR * first)
        v, c, lab, info = _run(dict(job, two_pass=True, repair_limit_s=limit), progress)
        info.update(seconds=info["seconds"] + first, cpu_seconds=info.get("cpu_seconds", 0.0) + first_cpu,
                    first_pass_seconds=first)
        return v, c, lab, info
    if refused is not None:
        pairs = "; ".join(" and ".join(p) for p in refused["pairs"])
        raise InputError(
            f"solids of {os.path.basename(job['input'])} overlap ({pairs}: {refused['volume_mm3']:.3g} mm^3 inside "
            "both): Gmsh would mesh the overlap as a part of its own. Solids meshed together must meet at "
            "coincident faces (ctkit.solid.fit_nurbs fits each part on its own, so neighbouring parts' patches "
            "cross by up to their deviation): mesh the parts' surfaces instead (tetrahedralize of "
            "surface.label_surfaces, engine=\"gmsh\"), or each solid alone"
        )
    if rc != 0 or info is None or not os.path.exists(job["output"]):
        how = f"signal {-rc}" if rc < 0 else f"exit status {rc}"
        raise InputError(
            f"Gmsh stopped with {how} before finishing. Its last output lines:\n" + "\n".join(tail)
            + "\nGmsh needs closed, manifold, self-intersection-free surfaces; engine=\"ftetwild\" "
            "accepts others (or try another edge_length)"
        )
    with np.load(job["output"]) as res:
        return (np.asarray(res["points"], np.float64), np.asarray(res["tets"], np.int64),
                np.asarray(res["part"], np.int64), info)


def _union(parts: list[Part]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All parts' triangles once: points, faces (oriented as in the first part using them), the group
    of each face and, per group, the (one or two) parts using it (-1 padded)."""
    pts = np.concatenate([p.points for p in parts])
    uniq, inv = np.unique(pts, axis=0, return_inverse=True)
    inv = inv.ravel()
    faces, owner, off = [], [], 0
    for i, p in enumerate(parts):
        faces.append(inv[p.faces + off])
        owner.append(np.full(len(p.faces), i))
        off += len(p.points)
    faces, owner = np.concatenate(faces), np.concatenate(owner)
    key = np.sort(faces, axis=1)
    _, first, tri_id = np.unique(key, axis=0, return_index=True, return_inverse=True)
    tri_id = tri_id.ravel()
    users = [[] for _ in range(len(first))]
    for t, o in zip(tri_id, owner):
        if o not in users[t]:
            users[t].append(int(o))
    if any(len(u) > 2 for u in users):
        raise InputError("a triangle is shared by more than two parts; Gmsh cannot bound the volumes with it")
    sets = [tuple(sorted(u)) + (-1,) * (2 - len(u)) for u in users]
    kinds = sorted(set(sets))
    group = np.array([kinds.index(s) for s in sets], dtype=np.int64)
    return uniq, faces[first], group, np.array(kinds, dtype=np.int64)


def check_parts_apart(parts: list[Part]) -> None:
    """Raise :class:`InputError` when the surfaces of two parts cross each other.

    Each part may be clean on its own while its skin crosses a neighbour's:
    windowed-sinc smoothing of touching labels (the two-vertebrae phantom's
    facets at its default half-slice gap) collapses the thin pockets of
    background between their contact patches, and the two skins pass through
    each other there (40 crossing triangle pairs on that phantom, about 500 of
    C5's vertices within 0.05 mm of C6's skin). Gmsh's remeshed surfaces then
    overlap and HXT stops ("Found two overlapping facets"); fTetWild meshes
    such input. Shared interface triangles (the marching_cubes_labels sheets)
    are fine.
    """
    if len(parts) < 2:
        return
    from ..surface.intersections import self_intersections

    points, faces, group, kinds = _union(parts)
    pairs = self_intersections(points, faces)
    if not len(pairs):
        return
    users = kinds[group]  # (n_faces, 2): the part(s) of each triangle
    a, b = users[pairs[:, 0]], users[pairs[:, 1]]
    cross = ~((a[:, :, None] == b[:, None, :]) & (a[:, :, None] >= 0)).any(axis=(1, 2))
    if not cross.any():
        return  # within one part: check_part reports those
    found: dict[tuple[str, str], int] = {}
    for u, w in zip(a[cross], b[cross]):
        key = tuple(sorted((parts[int(u[0])].name, parts[int(w[0])].name)))
        found[key] = found.get(key, 0) + 1
    where = points[faces[pairs[cross, 0]]].mean(axis=(0, 1))
    raise InputError(
        "the surfaces of " + ", ".join(f"{x} and {y} cross each other ({n} triangle pairs)" for (x, y), n in
                                      found.items())
        + f", around ({where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}) mm: touching labels smoothed into each "
        "other. Gmsh needs parts that meet only at shared interface triangles: make them with "
        "ctkit.surface.label_surfaces (it gives the thin pockets between touching labels to a label, so they "
        "share one interface sheet); engine=\"ftetwild\" meshes this input as it is"
    )


def mesh_surfaces_gmsh(parts: list[Part], *, edge_length: float, num_threads: int, netgen: bool = True,
                       progress=lambda f, m: None):
    """Tetrahedra of closed part surfaces by Gmsh; returns points, tets, part index per tet, info."""
    _require()
    points, faces, group, kinds = _union(parts)
    with tempfile.TemporaryDirectory(prefix="ctkit-gmsh-") as tmp:
        inp, outp = os.path.join(tmp, "input.npz"), os.path.join(tmp, "output.npz")
        np.savez(inp, points=points, faces=faces, group=group, group_parts=kinds)
        job = dict(kind="surface", input=inp, output=outp, tmp=tmp, names=[p.name for p in parts],
                   edge_length=float(edge_length), min_size_fac=1.0, rim_size_fac=1.0, netgen=bool(netgen),
                   threads=int(num_threads or 1))
        v, c, lab, info = _run(job, progress)
    info["source"] = "surfaces (classifySurfaces + createGeometry, remeshed)"
    info["interfaces"] = int(sum(1 for k in kinds if k[1] >= 0))
    return v, c, lab, info


def mesh_step_gmsh(path: str, *, names: list[str] | None, edge_length: float, num_threads: int,
                   netgen: bool = True, progress=lambda f, m: None, fragment: bool = True):
    """Tetrahedra of the solids of a STEP (or OpenCascade BRep) file by Gmsh's OpenCascade kernel.

    ``fragment=False`` takes the solids' shared faces as they are (a BRep of solids cut from one union);
    else touching solids are fragmented so that they share their faces, and overlapping ones refused."""
    _require()
    with tempfile.TemporaryDirectory(prefix="ctkit-gmsh-") as tmp:
        outp = os.path.join(tmp, "output.npz")
        job = dict(kind="step", input=str(path), output=outp, tmp=tmp, names=list(names or []),
                   edge_length=float(edge_length), min_size_fac=1.0, netgen=bool(netgen),
                   threads=int(num_threads or os.cpu_count() or 1), fragment=bool(fragment))
        v, c, lab, info = _run(job, progress)
    if str(path).lower().endswith(".brep"):
        info["source"] = ("solid model (its solids' shared faces kept, " if not fragment else "solid model (") \
            + "Gmsh's OpenCascade kernel)"
    else:
        info["source"] = f"STEP solid ({os.path.basename(str(path))}, Gmsh's OpenCascade kernel)"
    return v, c, lab, info
