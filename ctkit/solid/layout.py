"""Quad patch layout of a closed triangle surface (Instant Meshes' field-aligned quad remesher).

Instant Meshes (``pyinstantmeshes``) prints its whole log on the C++ standard
output and writes OBJ files to the temporary folder. It runs here in a child
process whose temporary folder is a private one, so both stay away from the
caller and a crash of the C++ code cannot take a notebook kernel with it.

The quad mesh it returns (as triangles, two per quad) is paired back into
quads, cleaned (a vertex shared by only two quads folds them onto each other:
the two become one quad) and checked: closed, manifold, consistently oriented
outward and of the same genus as the input. Coarse layouts sometimes leave
holes; a finer one is then tried.

Instant Meshes needs every part of the surface to be thicker than about a
patch: it flattens a plate thinner than that (its two sides meet in the
position field and collapse onto the same lattice points, leaving "pillows",
pairs of quads on the same four vertices) and bridges slits narrower than a
patch. A vertebra of a 3 mm CT has both (transverse processes 0.2-1 mm thick
after smoothing, facet gaps under 2 mm), at any patch size it can make. When
every Instant Meshes layout fails, the layout is made from the surface
itself instead: decimated (topology kept) to a third of the wanted patches,
each triangle split into three quads at its edge midpoints and centroid. Such
a layout has the surface's genus by construction; its patches are less
regular (more irregular vertices, so seams only nearly G1), never missing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, MissingDependencyError
from .decimate import collapse_edges

__all__ = ["QuadLayout", "quad_layout", "quad_edges", "collapse_edges", "INSTALL_HINT"]

#: weight of the quadric error against the squared edge length in the fallback layout's decimation
#: (:func:`ctkit.solid.decimate.collapse_edges`): fine where the bone is thin or curved
ERROR_WEIGHT = 1000.0

INSTALL_HINT = "pip install ctkit-fe[cad]"

# faces of the pure-quad output per requested face (Instant Meshes splits each face of its
# quad-dominant mesh into quads); measured on the vertebra phantom and a sphere: 4.1-4.3
QUADS_PER_TARGET_FACE = 4.2

_WORKER = r"""
import json, sys
import numpy as np
job = json.loads(sys.argv[1])
import pyinstantmeshes
with np.load(job["input"]) as d:
    v = np.ascontiguousarray(d["points"], dtype=np.float32)
    f = np.ascontiguousarray(d["faces"], dtype=np.int32)
qv, qf = pyinstantmeshes.remesh(v, f, target_face_count=int(job["target"]), pure_quad=True,
                                deterministic=True)
np.savez(job["output"], points=np.asarray(qv, np.float64), faces=np.asarray(qf, np.int64))
sys.stdout.flush()
"""


@dataclass(frozen=True)
class QuadLayout:
    """A closed quad mesh: ``points`` (n, 3) mm, ``quads`` (m, 4) counter-clockwise seen from outside."""

    points: np.ndarray
    quads: np.ndarray
    target: int
    attempts: int
    method: str = "instant meshes"
    problems: tuple = ()

    @property
    def n_quads(self) -> int:
        return int(len(self.quads))

    def valence(self) -> np.ndarray:
        """Number of quads (= edges, on a closed mesh) around each vertex."""
        return np.bincount(self.quads.ravel(), minlength=len(self.points))


def quad_edges(quads: np.ndarray) -> np.ndarray:
    """Unique undirected edges (k, 2) of a quad mesh, sorted vertex pairs."""
    e = np.stack([quads, np.roll(quads, -1, axis=1)], axis=-1).reshape(-1, 2)
    return np.unique(np.sort(e, axis=1), axis=0)


def _run_instant_meshes(points: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        import pyinstantmeshes  # noqa: F401  (fail early and clearly, in this process)
    except ImportError as exc:
        raise MissingDependencyError(
            f"the quad patch layout needs pyinstantmeshes (Instant Meshes): {INSTALL_HINT}"
        ) from exc
    tail: deque[str] = deque(maxlen=20)
    with tempfile.TemporaryDirectory(prefix="ctkit-quads-") as tmp:
        inp, outp = os.path.join(tmp, "input.npz"), os.path.join(tmp, "output.npz")
        np.savez(inp, points=points, faces=faces)
        env = dict(os.environ, TMPDIR=tmp, TMP=tmp, TEMP=tmp)
        job = json.dumps({"input": inp, "output": outp, "target": int(target)})
        proc = subprocess.run(
            [sys.executable, "-c", _WORKER, job],
            cwd=tmp, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, errors="replace", check=False,
        )
        tail.extend(line for line in proc.stdout.splitlines() if line.strip())
        if proc.returncode != 0 or not os.path.exists(outp):
            how = f"signal {-proc.returncode}" if proc.returncode < 0 else f"exit status {proc.returncode}"
            raise InputError(
                f"Instant Meshes stopped with {how} before giving a quad layout. Its last log lines:\n"
                + "\n".join(tail) + "\nCheck the surface (closed, manifold) or change patch_size_mm"
            )
        with np.load(outp) as res:
            return np.asarray(res["points"]), np.asarray(res["faces"])


def _pair_triangles(tris: np.ndarray) -> np.ndarray | None:
    """Quads from Instant Meshes' triangle pairs (triangles 2k and 2k+1 share an edge)."""
    if len(tris) % 2 or len(tris) == 0:
        return None
    a, b = tris[0::2], tris[1::2]
    in_b = (a[:, :, None] == b[:, None, :]).any(axis=2)  # (m, 3): vertex of a found in b
    in_a = (b[:, :, None] == a[:, None, :]).any(axis=2)
    if not ((in_b.sum(1) == 2) & (in_a.sum(1) == 2)).all():
        return None
    ia = np.argmin(in_b, axis=1)  # the vertex of a not in b
    ob = b[np.arange(len(b)), np.argmin(in_a, axis=1)]
    r = np.arange(len(a))
    return np.stack([a[r, ia], a[r, (ia + 1) % 3], ob, a[r, (ia + 2) % 3]], axis=1)


def pillows(quads: np.ndarray) -> int:
    """Pairs of quads on the same four vertices: a plate thinner than a patch, flattened by Instant Meshes."""
    _, counts = np.unique(np.sort(quads, axis=1), axis=0, return_counts=True)
    return int((counts > 1).sum())


def _remove_valence_two(quads: np.ndarray, n_points: int) -> np.ndarray:
    """Merge the two quads around each vertex that only they share: (v,a,x,b)+(v,b,y,a) -> (a,x,b,y)."""
    quads = quads.copy()
    for _ in range(100):
        val = np.bincount(quads.ravel(), minlength=n_points)
        bad = np.flatnonzero(val == 2)
        if len(bad) == 0:
            return quads
        keep = np.ones(len(quads), bool)
        changed = False
        touched = np.zeros(n_points, bool)
        for v in bad:
            rows = np.flatnonzero(keep & (quads == v).any(axis=1))
            if len(rows) != 2 or touched[quads[rows].ravel()].any():
                continue
            qa, qb = (np.roll(quads[r], -int(np.flatnonzero(quads[r] == v)[0])) for r in rows)
            # qa = (v, a, x, b), qb = (v, b, y, a)
            if qa[1] != qb[3] or qa[3] != qb[1]:
                continue
            quads[rows[0]] = (qa[1], qa[2], qa[3], qb[2])
            keep[rows[1]] = False
            touched[np.r_[qa, qb]] = True
            changed = True
        quads = quads[keep]
        if not changed:
            return quads
    return quads


def _compact(points: np.ndarray, quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inv = np.unique(quads, return_inverse=True)
    return points[used], inv.reshape(-1, 4)


def _signed_volume(points: np.ndarray, quads: np.ndarray) -> float:
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    t = points[tri]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def layout_problems(points: np.ndarray, quads: np.ndarray, euler: int | None = None) -> list[str]:
    """What keeps a quad mesh from being a patch layout (empty when it is one)."""
    problems = []
    degenerate = int((np.sort(quads, axis=1)[:, 1:] == np.sort(quads, axis=1)[:, :-1]).any(axis=1).sum())
    if degenerate:
        problems.append(f"{degenerate} degenerate quad(s)")
    n = len(points)
    a, b = quads.ravel(), np.roll(quads, -1, axis=1).ravel()
    directed = a * n + b
    if len(np.unique(directed)) != len(directed):
        problems.append("inconsistently oriented or non-manifold quads")
    und = np.minimum(a, b) * n + np.maximum(a, b)
    _, counts = np.unique(und, return_counts=True)
    if (counts == 1).any():
        problems.append(f"{int((counts == 1).sum())} open edge(s)")
    if (counts > 2).any():
        problems.append(f"{int((counts > 2).sum())} non-manifold edge(s)")
    if euler is not None and not problems:
        chi = n - len(counts) + len(quads)
        if chi != euler:
            problems.append(f"Euler characteristic {chi} instead of the surface's {euler} (a handle closed or opened)")
    return problems


def _euler(faces: np.ndarray) -> int:
    edges = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    return int(len(np.unique(faces)) - len(edges) + len(faces))


def triangle_problems(points: np.ndarray, faces: np.ndarray, euler: int) -> list[str]:
    """What keeps a triangle mesh from being closed, manifold, oriented and of Euler characteristic ``euler``."""
    n = len(points)
    if (np.sort(faces, axis=1)[:, 1:] == np.sort(faces, axis=1)[:, :-1]).any():
        return ["degenerate triangles"]
    a, b = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
    directed = a * n + b
    if len(np.unique(directed)) != len(directed):
        return ["inconsistently oriented or non-manifold triangles"]
    if not np.isin(b * n + a, directed).all():
        return ["open edges"]
    if _euler(faces) != euler:  # also catches a pinched vertex (one vertex fewer than the unpinched surface)
        return ["the genus changed"]
    return []


def split_triangles(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Three quads per triangle (corner, edge midpoint, centroid, edge midpoint), counter-clockwise like it."""
    n = len(points)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    ue, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.ravel().reshape(3, -1).T + n  # midpoint ids of edges 01, 12, 20 per triangle
    cen = n + len(ue) + np.arange(len(faces))
    pts = np.concatenate([points, (points[ue[:, 0]] + points[ue[:, 1]]) / 2, points[faces].mean(axis=1)])
    a, b, c = faces.T
    m01, m12, m20 = inv.T
    quads = np.concatenate([np.stack([a, m01, cen, m20], 1), np.stack([b, m12, cen, m01], 1),
                            np.stack([c, m20, cen, m12], 1)])
    return pts, quads


def split_layout(points: np.ndarray, faces: np.ndarray, *, n_quads: int, euler: int,
                 keep: np.ndarray | None = None) -> QuadLayout:
    """The fallback layout: the surface decimated to about ``n_quads / 3`` triangles, topology kept, split in quads.

    ``keep`` (bool per surface vertex) marks where the surface's own
    triangles stay (local refinement): they come on top of ``n_quads``.
    """
    want = max(n_quads // 3, 4)
    n_keep = 0 if keep is None else int(np.count_nonzero(keep))
    if want < len(faces):
        dp, df = collapse_edges(points, faces, want + 2 * n_keep, error_weight=ERROR_WEIGHT, keep=keep)
        if not triangle_problems(dp, df, euler):
            qp, quads = split_triangles(dp, df)
            how = f"split triangles ({len(df)} after edge collapses" + (
                f", the surface's own kept around {n_keep} vertices)" if n_keep else ")")
            return QuadLayout(qp, quads, want, 1, method=how)
    qp, quads = split_triangles(points, faces)
    return QuadLayout(qp, quads, want, 1, method="split triangles (the whole surface)")


def quad_layout(points: np.ndarray, faces: np.ndarray, *, n_quads: int, max_attempts: int = 4,
                instant_meshes: bool = True, keep: np.ndarray | None = None) -> QuadLayout:
    """A closed quad layout of about ``n_quads`` quads on a closed triangle surface.

    Parameters
    ----------
    points, faces : numpy.ndarray
        The surface: (n, 3) mm and (m, 3) vertex indices, outward.
    n_quads : int
        Wanted number of quads (Instant Meshes gets close, not exactly).
    max_attempts : int
        Layouts with holes or a changed genus are retried with 40 % more quads;
        after ``max_attempts`` failures the layout splits the decimated
        surface's triangles (:func:`split_layout`), ``.problems`` says why.
    instant_meshes : bool
        ``False``: the split-triangle layout straight away (a finer layout of a
        surface Instant Meshes already failed on).
    keep : numpy.ndarray of bool, optional
        Vertices of the surface the split-triangle layout keeps with their
        own triangles (:func:`split_layout`).

    Returns
    -------
    QuadLayout
    """
    euler = _euler(faces)
    target = max(int(round(n_quads / QUADS_PER_TARGET_FACE)), 8)
    problems: list[str] = ["not tried (it failed on a coarser layout of this surface)"]
    for attempt in range(1, max_attempts + 1 if instant_meshes else 1):
        try:
            qv, qf = _run_instant_meshes(points, faces, target)
        except InputError as exc:  # its extraction stopped ("Internal error in extraction")
            problems = [str(exc).splitlines()[0]]
            target = int(np.ceil(target * 1.4))
            continue
        quads = _pair_triangles(qf) if qf.ndim == 2 and qf.shape[1] == 3 else (qf if qf.ndim == 2 and qf.shape[1] == 4 else None)
        if quads is None:
            problems = ["Instant Meshes returned faces that are not quads"]
        elif pillows(quads):
            problems = [f"{pillows(quads)} pair(s) of quads on the same four vertices (a plate thinner than a "
                        "patch was flattened)"]
        else:
            quads = _remove_valence_two(quads, len(qv))
            qp, quads = _compact(qv, quads)
            problems = layout_problems(qp, quads, euler)
            if not problems:
                if _signed_volume(qp, quads) < 0:
                    quads = quads[:, ::-1].copy()
                return QuadLayout(qp, np.ascontiguousarray(quads, dtype=np.int64), target, attempt)
        target = int(np.ceil(target * 1.4))
    layout = split_layout(points, faces, n_quads=n_quads, euler=euler, keep=keep)
    if layout_problems(layout.points, layout.quads, euler):  # cannot happen on a closed manifold input
        raise InputError(
            f"no closed quad patch layout of this surface: Instant Meshes failed {max_attempts} times (last: "
            f"{'; '.join(problems)}) and its split triangles do not close. Repair the surface "
            "(ctkit.surface.adjust_surface) or give a smaller patch_size_mm"
        )
    if _signed_volume(layout.points, layout.quads) < 0:
        layout = QuadLayout(layout.points, layout.quads[:, ::-1].copy(), layout.target, layout.attempts,
                            layout.method)
    tried = max_attempts if instant_meshes else 0
    return QuadLayout(layout.points, np.ascontiguousarray(layout.quads, dtype=np.int64), layout.target,
                      tried + layout.attempts, layout.method,
                      (f"Instant Meshes, {tried} attempts: {'; '.join(problems)}",))
