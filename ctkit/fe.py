"""Finite element runs: CalculiX (``ccx``) on exported ``.inp`` files, results back on the mesh.

The paper solved its models in ABAQUS. ctkit writes ABAQUS-style input files
(:func:`ctkit.export.write_mesh`) that the open-source solver CalculiX reads,
runs ``ccx`` on them (:func:`run_calculix`) and reads the nodal results of its
``.frd`` file back (:func:`read_frd`, :func:`attach_results`), so that a test
or a notebook can check that a real solver accepts the model and gives a
sensible answer.

CalculiX is a separate program: on Debian/Ubuntu ``sudo apt-get install
calculix-ccx``. Set ``CTKIT_CCX`` to use another ``ccx`` binary.

Units follow the mesh: mm, N, MPa. Node ``i`` of the result files is mesh
point ``i - 1`` (the numbering of :mod:`ctkit.export`).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import pyvista as pv

from .errors import CTKitError, InputError, MissingDependencyError, ParameterError

__all__ = [
    "CalculixRun",
    "CalculixError",
    "SolveCancelled",
    "run_calculix",
    "static_step",
    "FrdBlock",
    "read_frd",
    "read_dat",
    "DatBlock",
    "attach_results",
    "RESULT_NAMES",
    "FEResult",
    "compression_test",
    "von_mises",
]

_INSTALL = "sudo apt-get install calculix-ccx"

#: Names of the ``.frd`` result blocks on the mesh (:func:`attach_results`).
RESULT_NAMES = {"DISP": "displacement", "STRESS": "stress", "TOSTRAIN": "strain", "FORC": "reaction_force",
                "ERROR": "error_estimate"}


@dataclass(frozen=True)
class CalculixRun:
    """One ``ccx`` run.

    Attributes
    ----------
    status : str
        ``"completed"`` or ``"failed"``.
    returncode : int
        ccx's exit status (201 after an ``*ERROR``).
    workdir : pathlib.Path
        Folder ccx ran in; it holds the job's files.
    inp, frd, dat, log_path : pathlib.Path or None
        The input copied into ``workdir``, the results (``.frd``: nodal fields;
        ``.dat``: printed values), and ccx's output saved as ``<job>.log``.
    log : str
        ccx's standard output and error.
    errors, warnings : tuple of str
        The ``*ERROR`` and ``*WARNING`` messages of the log, one string each.
    seconds : float
        Wall-clock time of the run.
    command : tuple of str
    """

    status: str
    returncode: int
    workdir: Path
    inp: Path
    frd: Path | None
    dat: Path | None
    log_path: Path
    log: str = field(repr=False)
    errors: tuple[str, ...]
    warnings: tuple[str, ...]
    seconds: float
    command: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return self.status == "completed"


class CalculixError(CTKitError):
    """ccx stopped with an error; ``.run`` holds the :class:`CalculixRun` (log, paths)."""

    def __init__(self, message: str, run: CalculixRun | None = None):
        super().__init__(message)
        self.run = run


class SolveCancelled(CalculixError):
    """The ``progress`` callback of :func:`run_calculix` returned ``False``: ccx was stopped."""


#: ccx's stdout lines that mark the stages of a linear static run -> (fraction done, what it does next).
_CCX_STAGES = (
    ("STEP", 0.2, "reading the step"),
    ("Determining the structure of the matrix", 0.25, "setting up the matrix structure"),
    ("stiffness/mass contributions", 0.35, "assembling the stiffness matrix"),
    ("Factoring the system of equations", 0.45, "factoring the system of equations"),
    ("stress calculation", 0.9, "computing stresses"),  # the second one, after the solve
    ("Job finished", 1.0, "done"),
)


class _CcxProgress:
    """Turns ccx's stdout lines into ``progress(fraction, message)`` stages (never backwards)."""

    def __init__(self):
        self.fraction, self.message = 0.0, "starting ccx"
        self._new: list[tuple[float, str]] = [(0.0, self.message)]
        self._lock = threading.Lock()

    def feed(self, line: str) -> None:
        """Move to the stage ``line`` marks, if any."""
        for key, frac, msg in _CCX_STAGES:
            if key in line and frac > self.fraction:
                if key == "stress calculation" and self.fraction < 0.45:
                    return  # the first one comes before the solve
                with self._lock:
                    self.fraction, self.message = frac, msg
                    self._new.append((frac, msg))
                return

    def take(self) -> list[tuple[float, str]]:
        """The stages reached since the last call (each is reported, however fast ccx went through it)."""
        with self._lock:
            new, self._new = self._new, []
        return new


def _ccx(executable) -> str:
    exe = executable or os.environ.get("CTKIT_CCX") or "ccx"
    path = shutil.which(str(exe))
    if path is None:
        raise MissingDependencyError(
            f"CalculiX is not installed (no {exe!r} program on PATH): install it with `{_INSTALL}` "
            "(Debian/Ubuntu), or set CTKIT_CCX to the path of a ccx binary"
        )
    return path


def _messages(log: str, tag: str) -> tuple[str, ...]:
    """``*ERROR ...`` / ``*WARNING ...`` blocks: the tagged line and its indented continuation."""
    out, cur = [], None
    for line in log.splitlines():
        if tag in line:
            if cur:
                out.append(" ".join(cur))
            cur = [line.strip()]
        elif cur is not None and line.strip() and line.startswith(" ") and "*" not in line.strip()[:1]:
            cur.append(line.strip())
        elif cur is not None:
            out.append(" ".join(cur))
            cur = None
    if cur:
        out.append(" ".join(cur))
    return tuple(" ".join(m.split()) for m in out)


def run_calculix(
    inp_path: str | os.PathLike,
    *,
    workdir: str | os.PathLike | None = None,
    timeout: float | None = None,
    threads: int | None = None,
    executable: str | None = None,
    progress: Callable[[float, str], object] | None = None,
) -> CalculixRun:
    """Run CalculiX's ``ccx`` on an ``.inp`` file in a work folder.

    Parameters
    ----------
    inp_path : str or path-like
        The input file (e.g. from :func:`ctkit.export.write_mesh` with ``steps``).
    workdir : str or path-like, optional
        Folder to run in (created if missing); the input is copied there and
        ccx writes ``<job>.frd``, ``.dat``, ``.sta``, ``.cvg`` and the log
        ``<job>.log`` beside it. Default: ``<input folder>/<job>_ccx``. Results
        of an earlier run of the same job there are removed first.
    timeout : float, optional
        Seconds before the run is stopped (a :class:`CalculixError`).
    threads : int, optional
        Threads for ccx's solver (``OMP_NUM_THREADS``, ``CCX_NPROC_EQUATION_SOLVER``);
        default ccx's own choice.
    executable : str, optional
        The ccx program; default ``$CTKIT_CCX`` or ``ccx`` on PATH.
    progress : callable, optional
        ``progress(fraction, message)`` is called as ccx moves through its
        stages (matrix structure, stiffness assembly, factoring, stresses;
        read from its output) and at least every 0.5 s while it runs;
        returning ``False`` stops ccx and raises :class:`SolveCancelled`.

    Returns
    -------
    CalculixRun
        ``status == "completed"``, the paths of the result files and the log.

    Raises
    ------
    ctkit.errors.MissingDependencyError
        ccx is not installed (the message gives ``sudo apt-get install calculix-ccx``).
    ctkit.errors.InputError
        The input file does not exist or is not an ``.inp`` file.
    CalculixError
        ccx reported an ``*ERROR`` (quoted in the message, e.g. "nonpositive
        jacobian determinant in element 7"), exited abnormally, produced no
        results or ran out of time. ``err.run`` has the log and paths.
    SolveCancelled
        ``progress`` returned ``False`` (a :class:`CalculixError`).

    Examples
    --------
    >>> import tempfile, os, numpy as np, pyvista as pv
    >>> from ctkit.export import write_mesh
    >>> tet = pv.UnstructuredGrid({10: np.array([[0, 1, 2, 3]])},
    ...                           np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    >>> step = static_step(fixed=["BASE"], forces={"TIP": (0.0, 0.0, -1.0)})
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     inp = write_mesh(tet, os.path.join(tmp, "tet.inp"), materials=(1000.0, 0.3),
    ...                      node_sets={"BASE": [0, 1, 2], "TIP": [3]}, steps=step)
    ...     run = run_calculix(inp)
    ...     u = read_frd(run.frd)[0]
    >>> run.status, u.name, u.values.shape
    ('completed', 'DISP', (4, 3))
    """
    src = Path(inp_path)
    if not src.is_file():
        raise InputError(f"CalculiX input {src} does not exist")
    if src.suffix.lower() != ".inp":
        raise InputError(f"CalculiX reads .inp files; {src.name} is not one")
    if timeout is not None:
        try:
            timeout = float(timeout)
        except (TypeError, ValueError):
            raise ParameterError(f"timeout must be a number of seconds, got {timeout!r}") from None
        if not timeout > 0:
            raise ParameterError(f"timeout must be > 0 seconds, got {timeout!r}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1):
        raise ParameterError(f"threads must be a positive integer, got {threads!r}")
    if progress is not None and not callable(progress):
        raise ParameterError("progress must be callable as progress(fraction, message)")
    exe = _ccx(executable)
    job = src.stem
    wd = Path(workdir) if workdir is not None else src.parent / f"{job}_ccx"
    if not wd.parent.exists():
        raise ParameterError(f"cannot make work folder {wd}: {wd.parent} does not exist")
    wd.mkdir(exist_ok=True)
    inp = wd / f"{job}.inp"
    if not (inp.exists() and os.path.samefile(inp, src)):
        shutil.copyfile(src, inp)
    for ext in (".frd", ".dat", ".sta", ".cvg", ".12d", ".log"):
        stale = wd / f"{job}{ext}"
        if stale.exists():
            stale.unlink()
    env = dict(os.environ)
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(int(threads))
        env["CCX_NPROC_EQUATION_SOLVER"] = str(int(threads))
        env["CCX_NPROC_STIFFNESS"] = str(int(threads))
    cmd = (exe, "-i", job)
    t0 = time.perf_counter()
    log, rc, timed_out, cancelled = _run_ccx(cmd, wd, env, timeout, progress)
    seconds = time.perf_counter() - t0
    log_path = wd / f"{job}.log"
    log_path.write_text(log)
    frd, dat = wd / f"{job}.frd", wd / f"{job}.dat"
    if timed_out or cancelled:
        for partial in (frd, dat):  # ccx was stopped mid-write: no half-written results
            partial.unlink(missing_ok=True)
    errors, warnings = _messages(log, "*ERROR"), _messages(log, "*WARNING")
    finished = "Job finished" in log
    ok = rc == 0 and finished and not errors and not timed_out and not cancelled
    run = CalculixRun(
        status="completed" if ok else ("cancelled" if cancelled else "failed"),
        returncode=int(rc),
        workdir=wd,
        inp=inp,
        frd=frd if frd.exists() else None,
        dat=dat if dat.exists() else None,
        log_path=log_path,
        log=log,
        errors=errors,
        warnings=warnings,
        seconds=seconds,
        command=cmd,
    )
    if cancelled:
        raise SolveCancelled(f"CalculiX on {src.name} was stopped by the progress callback after {seconds:.1f} s "
                             f"(while {cancelled}). Log so far: {log_path}", run)
    if not ok:
        if timed_out:
            why = f"did not finish within {timeout:g} s"
        elif errors:
            why = "reported: " + " | ".join(errors[:3])
        else:
            last = " | ".join(line.strip() for line in log.strip().splitlines()[-5:])
            why = f"exited with status {rc} without finishing the job; last lines: {last}"
        hint = ""
        if any("jacobian" in e.lower() for e in errors):
            hint = (" (an element is inverted or degenerate: check the mesh with ctkit.mesh.check_mesh; "
                    "ctkit.mesh.tetrahedralize orients every element positively)")
        raise CalculixError(f"CalculiX on {src.name} {why}{hint}. Full log: {log_path}", run)
    return run


def _run_ccx(cmd, wd, env, timeout, progress):
    """Run ccx; its output, return code, whether it timed out, and the stage it was cancelled in (or None).

    stdout and stderr are read on threads (so ccx never blocks on a full
    pipe); the main loop watches the clock and calls ``progress``.
    """
    if progress is not None and shutil.which("stdbuf"):
        cmd = ("stdbuf", "-oL", "-eL", *cmd)  # ccx's lines as it prints them, not when its buffer fills
    proc = subprocess.Popen(cmd, cwd=wd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            errors="replace", env=env, stdin=subprocess.DEVNULL)
    out: list[str] = []
    err: list[str] = []
    stages = _CcxProgress()

    def read(stream, into, watch):
        for line in stream:
            into.append(line)
            if watch:
                stages.feed(line)
        stream.close()

    readers = [threading.Thread(target=read, args=(proc.stdout, out, True), daemon=True),
               threading.Thread(target=read, args=(proc.stderr, err, False), daemon=True)]
    for t in readers:
        t.start()
    t0 = time.perf_counter()
    timed_out, cancelled = False, None
    last_call = 0.0
    try:
        while proc.poll() is None:
            if timeout is not None and time.perf_counter() - t0 > timeout:
                timed_out = True
                break
            if progress is not None:
                now = time.perf_counter()
                new = stages.take()
                if not new and now - last_call >= 0.5:
                    new = [(stages.fraction, stages.message)]
                for frac, message in new:
                    last_call = now
                    if progress(min(frac, 0.99), f"CalculiX: {message} ({now - t0:.1f} s)") is False:
                        cancelled = message
                        break
                if cancelled:
                    break
            try:
                proc.wait(timeout=0.05)  # returns as soon as ccx ends
            except subprocess.TimeoutExpired:
                pass
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        for t in readers:
            t.join(5.0)
    text = "".join(out)
    if err:
        text += "\n" + "".join(err)
    rc = -9 if timed_out else proc.returncode
    if progress is not None and not (timed_out or cancelled) and rc == 0:
        for frac, message in stages.take():  # the stages of the last moments
            if frac < 1.0:
                progress(frac, f"CalculiX: {message}")
        progress(1.0, "CalculiX: done")
    return text, rc, timed_out, cancelled


# --------------------------------------------------------------------------- steps


def _dofs(value, where: str) -> dict[int, float]:
    if isinstance(value, Mapping):
        items = value.items()
    else:
        try:
            items = [tuple(value)]
        except TypeError:
            raise ParameterError(f"{where}: give {{dof: value}} or (dof, value), got {value!r}") from None
        if len(items[0]) != 2:
            raise ParameterError(f"{where}: give {{dof: value}} or (dof, value), got {value!r}")
    out = {}
    for dof, v in items:
        if dof not in (1, 2, 3):
            raise ParameterError(f"{where}: degrees of freedom are 1, 2, 3 (x, y, z), got {dof!r}")
        out[int(dof)] = float(v)
    return out


def static_step(
    *,
    fixed: Sequence[str] = (),
    displacements: Mapping[str, object] | None = None,
    forces: Mapping[str, Sequence[float]] | None = None,
    pressures: Mapping[str, float] | None = None,
    node_output: Sequence[str] = ("U", "RF"),
    element_output: Sequence[str] = ("S", "E"),
    print_reactions: bool = True,
) -> str:
    """A linear static ``*STEP`` for CalculiX/ABAQUS, as text for :func:`ctkit.export.write_mesh`.

    Parameters
    ----------
    fixed : list of str
        Node sets held in x, y and z.
    displacements : dict, optional
        Node set -> ``{dof: value}`` or ``(dof, value)``: prescribed
        displacements in mm (dof 1, 2, 3 = x, y, z).
    forces : dict, optional
        Node set -> (fx, fy, fz) in N applied to **every** node of the set
        (``*CLOAD``); divide a total force by the number of nodes.
    pressures : dict, optional
        Element-face surface -> pressure in MPa (``*DLOAD``, positive pushes
        into the elements), e.g. on ``S_<part>`` or a surface of your own.
    node_output, element_output : list of str
        ``*NODE FILE`` and ``*EL FILE`` requests written to the ``.frd`` file.
    print_reactions : bool
        Print the total reaction force of every fixed or displaced set to the
        ``.dat`` file (``*NODE PRINT, TOTALS=ONLY``; :func:`read_dat`).

    Examples
    --------
    >>> print(static_step(fixed=["BOTTOM"], displacements={"TOP": (3, -0.1)}), end="")
    *STEP
    *STATIC
    *BOUNDARY
    BOTTOM, 1, 3
    TOP, 3, 3, -0.1
    *NODE FILE
    U, RF
    *EL FILE
    S, E
    *NODE PRINT, NSET=BOTTOM, TOTALS=ONLY
    RF
    *NODE PRINT, NSET=TOP, TOTALS=ONLY
    RF
    *END STEP
    """
    if isinstance(fixed, str):
        fixed = [fixed]
    lines = ["*STEP", "*STATIC"]
    bc = [f"{n}, 1, 3" for n in fixed]
    for nset, value in (displacements or {}).items():
        for dof, v in _dofs(value, f"displacements[{nset!r}]").items():
            bc.append(f"{nset}, {dof}, {dof}, {v:.9g}")
    if bc:
        lines += ["*BOUNDARY"] + bc
    if forces:
        lines.append("*CLOAD")
        for nset, f in forces.items():
            try:
                fx = [float(v) for v in f]
            except (TypeError, ValueError):
                raise ParameterError(f"forces[{nset!r}] must be (fx, fy, fz) in N, got {f!r}") from None
            if len(fx) != 3:
                raise ParameterError(f"forces[{nset!r}] must be (fx, fy, fz) in N, got {f!r}")
            lines += [f"{nset}, {d + 1}, {v:.9g}" for d, v in enumerate(fx) if v != 0]
    if pressures:
        lines.append("*DLOAD")
        lines += [f"{s}, P, {float(p):.9g}" for s, p in pressures.items()]
    if node_output:
        lines += ["*NODE FILE", ", ".join(node_output)]
    if element_output:
        lines += ["*EL FILE", ", ".join(element_output)]
    if print_reactions:
        for nset in list(fixed) + list((displacements or {}).keys()):
            lines += [f"*NODE PRINT, NSET={nset}, TOTALS=ONLY", "RF"]
    lines.append("*END STEP")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class FrdBlock:
    """One nodal result block of a CalculiX ``.frd`` file.

    Attributes
    ----------
    name : str
        ccx's name: ``DISP`` (mm), ``STRESS`` (MPa, xx yy zz xy yz zx),
        ``TOSTRAIN`` (total strain, same order), ``FORC`` (reaction forces, N),
        ``ERROR``...
    step, increment : int
        Step and increment numbers (1-based, as ccx counts).
    time : float
        Step time of the block.
    components : tuple of str
        Component names, e.g. ``("D1", "D2", "D3")``.
    nodes : ndarray of int, shape (n,)
        1-based node ids (mesh point ``id - 1``).
    values : ndarray, shape (n, len(components))
    """

    name: str
    step: int
    increment: int
    time: float
    components: tuple
    nodes: np.ndarray = field(repr=False)
    values: np.ndarray = field(repr=False)

    def on_points(self, n_points: int) -> np.ndarray:
        """Values at mesh points ``0..n_points-1`` (NaN where the block has no value), (n_points, k)."""
        out = np.full((n_points, len(self.components)), np.nan)
        idx = self.nodes - 1
        ok = (idx >= 0) & (idx < n_points)
        out[idx[ok]] = self.values[ok]
        return out


def _frd_values(text: str, width: int = 12) -> list[float]:
    out = []
    for i in range(0, len(text.rstrip()), width):
        chunk = text[i:i + width].strip()
        if chunk:
            out.append(float(chunk))
    return out


def read_frd(path: str | os.PathLike) -> list[FrdBlock]:
    """Nodal result blocks of a CalculiX ``.frd`` file (ASCII), in file order.

    Parameters
    ----------
    path : str or path-like
        The ``.frd`` file of a run (``CalculixRun.frd``).

    Returns
    -------
    list of FrdBlock
        One per result block (``DISP``, ``STRESS``, ``TOSTRAIN``, ``FORC``...)
        and step. Blocks CalculiX writes per element are not read.

    Raises
    ------
    ctkit.errors.InputError
        Missing file, or lines that do not follow the ``.frd`` layout (the
        message names the line).

    Examples
    --------
    See :func:`run_calculix`.
    """
    p = Path(path) if path is not None else None
    if p is None or not p.is_file():
        raise InputError(f"CalculiX result file {p} does not exist (did the run complete?)")
    blocks = []
    step = inc = 0
    t = 0.0
    cur = None
    with open(p, "r", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            try:
                if line.startswith("    1PSTEP"):
                    tok = line.split()
                    inc, step = int(tok[2]), int(tok[3])
                elif line.startswith("  100C"):
                    t = float(line[12:24])
                elif line.startswith(" -4"):
                    cur = dict(name=line[5:13].strip(), comps=[], nodes=[], values=[])
                elif line.startswith(" -5") and cur is not None:
                    name = line[5:13].strip()
                    if name != "ALL":  # the magnitude pseudo-component carries no column
                        cur["comps"].append(name)
                elif line.startswith(" -1") and cur is not None:
                    cur["nodes"].append(int(line[3:13]))
                    cur["values"].append(_frd_values(line[13:]))
                elif line.startswith(" -2") and cur is not None and cur["values"]:
                    cur["values"][-1].extend(_frd_values(line[13:]))
                elif line.startswith(" -3") and cur is not None:
                    k = len(cur["comps"])
                    vals = np.array([v[:k] for v in cur["values"]], dtype=np.float64).reshape(-1, k)
                    blocks.append(FrdBlock(cur["name"], step, inc, t, tuple(cur["comps"]),
                                           np.asarray(cur["nodes"], np.int64), vals))
                    cur = None
            except (ValueError, IndexError) as exc:
                raise InputError(f"{p.name}, line {lineno}: not a CalculiX .frd result line ({exc}): "
                                 f"{line.rstrip()[:80]!r}") from None
    return blocks


@dataclass(frozen=True, eq=False)
class DatBlock:
    """One printed block of a CalculiX ``.dat`` file.

    Attributes
    ----------
    quantity : str
        E.g. ``"displacements (vx,vy,vz)"`` or ``"total force (fx,fy,fz)"``.
    set : str
        The node or element set.
    time : float
    ids : ndarray of int or None
        Node (element) ids of the rows; None for totals.
    values : ndarray, shape (n, k)
    """

    quantity: str
    set: str
    time: float
    ids: np.ndarray | None = field(repr=False)
    values: np.ndarray = field(repr=False)


def read_dat(path: str | os.PathLike) -> list[DatBlock]:
    """Blocks printed to a CalculiX ``.dat`` file (``*NODE PRINT``, ``*EL PRINT``), in file order.

    Totals (``TOTALS=ONLY``, e.g. the reaction force on a fixed set) come as a
    block with ``ids=None`` and one row.

    Examples
    --------
    >>> import tempfile, os
    >>> text = (" total force (fx,fy,fz) for set FIX and time  0.1000000E+01\\n\\n"
    ...         "       -1.000000E-01  2.000000E-02  1.000000E+02\\n")
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = os.path.join(tmp, "job.dat")
    ...     with open(path, "w") as fh:
    ...         _ = fh.write(text)
    ...     block = read_dat(path)[0]
    >>> block.quantity, block.set, block.values.tolist()
    ('total force (fx,fy,fz)', 'FIX', [[-0.1, 0.02, 100.0]])
    """
    p = Path(path) if path is not None else None
    if p is None or not p.is_file():
        raise InputError(f"CalculiX .dat file {p} does not exist (did the run complete?)")
    blocks = []
    cur = None

    def close():
        if cur is not None and cur["rows"]:
            rows = cur["rows"]
            k = min(len(r) for r in rows)
            arr = np.array([r[:k] for r in rows], dtype=np.float64)
            total = cur["quantity"].startswith("total")
            ids = None if total else arr[:, 0].astype(np.int64)
            vals = arr if total else arr[:, 1:]
            blocks.append(DatBlock(cur["quantity"], cur["set"], cur["time"], ids, vals))

    for line in p.read_text(errors="replace").splitlines():
        s = line.strip()
        if not s:
            continue
        if " for set " in s and " and time " in s:
            close()
            q, rest = s.split(" for set ", 1)
            name, tt = rest.split(" and time ", 1)
            cur = dict(quantity=q.strip(), set=name.strip(), time=float(tt.split()[0]), rows=[])
            continue
        if cur is None:
            continue
        try:
            cur["rows"].append([float(v) for v in s.split()])
        except ValueError:
            close()
            cur = None
    close()
    return blocks


def attach_results(mesh: pv.UnstructuredGrid, results, *, step: int | None = None) -> pv.UnstructuredGrid:
    """A copy of ``mesh`` with CalculiX's nodal results as point data.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        The mesh that was exported (node ``i`` = point ``i - 1``).
    results : CalculixRun, path of a ``.frd`` file, or list of FrdBlock
    step : int, optional
        Which step (ccx's 1-based number); default the last.

    Returns
    -------
    pyvista.UnstructuredGrid
        With ``point_data["displacement"]`` (mm, (n, 3)), ``["stress"]`` (MPa,
        xx yy zz xy yz zx), ``["strain"]``, ``["reaction_force"]`` (N) for the
        blocks present (names in :data:`RESULT_NAMES`; other blocks keep ccx's
        name in lower case). Nodes without a value get NaN.

    Raises
    ------
    ctkit.errors.InputError
        The results hold more nodes than the mesh (not the same model), or no
        block for ``step``.
    """
    if isinstance(results, CalculixRun):
        blocks = read_frd(results.frd)
    elif isinstance(results, (str, os.PathLike)):
        blocks = read_frd(results)
    else:
        blocks = list(results)
    if not blocks:
        raise InputError("the CalculiX results hold no nodal block (request *NODE FILE / *EL FILE output)")
    steps = sorted({b.step for b in blocks})
    want = steps[-1] if step is None else int(step)
    chosen = [b for b in blocks if b.step == want]
    if not chosen:
        raise InputError(f"no results for step {want}; the file has steps {steps}")
    n = mesh.n_points
    out = mesh.copy()
    for b in chosen:
        if len(b.nodes) and b.nodes.max() > n:
            raise InputError(
                f"result block {b.name} has node {int(b.nodes.max())} but the mesh has {n} points: "
                "these results belong to another model"
            )
        values = b.on_points(n)
        out.point_data[RESULT_NAMES.get(b.name, b.name.lower())] = values[:, 0] if values.shape[1] == 1 else values
    return out


# -- compression test -------------------------------------------------------------------------------

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class FEResult:
    """Result of :func:`compression_test`.

    Attributes
    ----------
    mesh : pyvista.UnstructuredGrid
        The model with ``point_data`` ``displacement`` (mm), ``stress`` (MPa,
        xx yy zz xy yz zx), ``von_mises`` (MPa), ``strain_energy_density``
        (mJ/mm^3 = MPa), and ``cell_data`` ``von_mises`` (mean of the element's nodes).
    run : CalculixRun
    axis : str
    reaction_force_N : float
        Compressive force carried (positive), from the reactions on the loaded set.
    displacement_mm : float
        Shortening of the model along the axis (positive): the prescribed
        value, or the mean displacement of the loaded nodes under force control.
    stiffness_N_per_mm : float
        ``reaction_force_N / displacement_mm``.
    n_fixed, n_loaded : int
        Nodes in the fixed and loaded sets.
    settings : dict
        Everything the test was run with (plain data, for reports).
    """

    mesh: pv.UnstructuredGrid = field(repr=False)
    run: CalculixRun = field(repr=False)
    axis: str
    reaction_force_N: float
    displacement_mm: float
    stiffness_N_per_mm: float
    n_fixed: int
    n_loaded: int
    settings: dict = field(default_factory=dict, repr=False)

    def summary(self) -> str:
        vm = np.asarray(self.mesh.point_data["von_mises"])
        return (f"compression along {self.axis}: {self.reaction_force_N:.4g} N at {self.displacement_mm:.4g} mm, "
                f"stiffness {self.stiffness_N_per_mm:.4g} N/mm; von Mises median {np.nanmedian(vm):.3g} MPa, "
                f"95th percentile {np.nanpercentile(vm, 95):.3g} MPa, max {np.nanmax(vm):.3g} MPa")


def von_mises(stress) -> np.ndarray:
    """Von Mises stress of (n, 6) tensors ordered xx yy zz xy yz zx (MPa)."""
    s = np.asarray(stress, dtype=float)
    xx, yy, zz, xy, yz, zx = s.T
    return np.sqrt(0.5 * ((xx - yy) ** 2 + (yy - zz) ** 2 + (zz - xx) ** 2) + 3.0 * (xy**2 + yz**2 + zx**2))


def _node_set(spec, points: np.ndarray, axis: int, slab: float, what: str) -> np.ndarray:
    coord = points[:, axis]
    if isinstance(spec, str):
        if spec == "bottom":
            ids = np.nonzero(coord <= coord.min() + slab)[0]
        elif spec == "top":
            ids = np.nonzero(coord >= coord.max() - slab)[0]
        else:
            raise ParameterError(f"{what}={spec!r}: use 'bottom', 'top', or node ids / a boolean mask over the points")
    else:
        arr = np.asarray(spec)
        if arr.dtype == bool:
            if arr.shape != (len(points),):
                raise ParameterError(f"{what}: a mask needs one value per mesh point ({len(points)}), got {arr.shape}")
            ids = np.nonzero(arr)[0]
        else:
            ids = np.unique(arr.astype(np.int64).ravel())
            if ids.size and (ids.min() < 0 or ids.max() >= len(points)):
                raise ParameterError(f"{what}: node ids must be 0..{len(points) - 1}")
    if ids.size == 0:
        raise ParameterError(
            f"the {what} node set is empty (slab_mm={slab:g} along {'xyz'[axis]}); "
            "increase slab_mm or pass the nodes explicitly")
    return ids


def compression_test(
    mesh: pv.UnstructuredGrid,
    *,
    axis: str = "z",
    force_N: float | None = None,
    displacement_mm: float | None = None,
    fixed="bottom",
    loaded="top",
    slab_mm: float = 1.0,
    supports: str = "frictionless",
    materials=None,
    solver: str = "calculix",
    workdir: str | os.PathLike | None = None,
    threads: int | None = None,
    timeout: float | None = None,
    progress: Callable[[float, str], object] | None = None,
) -> FEResult:
    """Compress a meshed bone between two plates and solve it with CalculiX.

    The nodes within ``slab_mm`` of the lowest and highest coordinate along
    ``axis`` form the fixed and loaded sets (or pass node ids / masks). The
    loaded set is pushed towards the fixed one by ``displacement_mm`` or by a
    total ``force_N`` shared equally by its nodes.

    Parameters
    ----------
    mesh : pyvista.UnstructuredGrid
        Tetrahedra in mm with ``cell_data["E"]`` (MPa) and optionally ``["nu"]``
        (from :func:`ctkit.material.map_material`), or pass ``materials``.
    axis : {"x", "y", "z"}
    force_N, displacement_mm : float
        Exactly one, positive = compression. Default: a displacement of 0.1%
        of the model's length along the axis.
    fixed, loaded : "bottom", "top", or node ids / boolean mask
    slab_mm : float
        Thickness of the end slabs that form the default node sets.
    supports : {"frictionless", "fixed"}
        ``"frictionless"``: the plates only act along the axis (one node is
        pinned and one more held sideways, to remove rigid motions), which
        gives the textbook E*A/L of a prism; ``"fixed"``: both plates hold
        their nodes in all directions (bonded potting).
    materials : optional
        Passed to :func:`ctkit.export.write_mesh` (e.g. ``(E, nu)``).
    workdir : path, optional
        Where the ``.inp`` and ccx's files go; default a new temporary folder
        (removed after the results are read). Give one to keep the files.
    threads, timeout : optional
        Passed to :func:`run_calculix`.
    progress : callable, optional
        ``progress(fraction, message)`` while the model is written (to 5 %),
        solved (ccx's stages, see :func:`run_calculix`; to 90 %) and its
        results read; returning ``False`` stops the test and raises
        :class:`SolveCancelled`.

    Returns
    -------
    FEResult

    Raises
    ------
    ctkit.errors.ParameterError
        Bad axis, both or neither of force and displacement negative, empty node sets.
    ctkit.fe.CalculixError
        ccx failed (its message quoted) or is not installed; :class:`SolveCancelled`
        when ``progress`` returned ``False``.
    """
    import tempfile

    from .export import write_mesh

    if solver != "calculix":
        raise ParameterError(f"solver {solver!r} unknown; ctkit runs 'calculix' (ccx)")
    if axis not in _AXES:
        raise ParameterError(f"axis {axis!r} unknown; use 'x', 'y' or 'z'")
    if supports not in ("frictionless", "fixed"):
        raise ParameterError(f"supports {supports!r} unknown; use 'frictionless' or 'fixed'")
    if force_N is not None and displacement_mm is not None:
        raise ParameterError("give force_N or displacement_mm, not both")
    if not isinstance(mesh, pv.UnstructuredGrid) or mesh.n_cells == 0:
        raise ParameterError("mesh must be a non-empty pyvista.UnstructuredGrid of tetrahedra")
    if materials is None and "E" not in mesh.cell_data:
        raise ParameterError(
            "the mesh has no cell_data['E']; map materials first (ctkit.material.map_material) "
            "or pass materials=(E_MPa, nu)")
    if not slab_mm > 0:
        raise ParameterError(f"slab_mm must be positive, got {slab_mm}")
    if progress is not None and not callable(progress):
        raise ParameterError("progress must be callable as progress(fraction, message)")

    def stage(fraction: float, message: str) -> None:
        if progress is not None and progress(fraction, message) is False:
            raise SolveCancelled(f"the compression test was stopped by the progress callback ({message})")

    from .mesh import orient_elements

    mesh, n_flipped = orient_elements(mesh)
    a = _AXES[axis]
    pts = np.asarray(mesh.points, dtype=float)
    length = float(np.ptp(pts[:, a]))
    if displacement_mm is None and force_N is None:
        displacement_mm = 1e-3 * length
    value = float(displacement_mm if displacement_mm is not None else force_N)
    if not value > 0:
        raise ParameterError(
            f"{'displacement_mm' if displacement_mm is not None else 'force_N'} must be positive (compression), got {value}")
    fixed_ids = _node_set(fixed, pts, a, slab_mm, "fixed")
    loaded_ids = _node_set(loaded, pts, a, slab_mm, "loaded")
    if np.intersect1d(fixed_ids, loaded_ids).size:
        raise ParameterError("the fixed and loaded node sets overlap; reduce slab_mm or pass the sets explicitly")
    # the loaded set moves towards the fixed one
    sign = -1.0 if pts[loaded_ids, a].mean() > pts[fixed_ids, a].mean() else 1.0
    dof = a + 1
    node_sets = {"FIXED": fixed_ids, "LOADED": loaded_ids}
    displacements: dict = {}
    fixed_sets: list[str] = []
    if supports == "fixed":
        fixed_sets.append("FIXED")
    else:
        displacements["FIXED"] = {dof: 0.0}
        fp = pts[fixed_ids]
        centre = fp.mean(axis=0)
        pin = fixed_ids[np.argmin(np.linalg.norm(fp - centre, axis=1))]
        side = [d for d in range(3) if d != a]
        far = fixed_ids[np.argmax(np.abs(fp[:, side[0]] - pts[pin, side[0]]))]
        node_sets["PIN"] = np.array([pin])
        node_sets["PIN2"] = np.array([far])
        fixed_sets.append("PIN")
        displacements["PIN2"] = {side[1] + 1: 0.0}
    forces = None
    if displacement_mm is not None:
        displacements["LOADED"] = {dof: sign * value}
    else:
        f = np.zeros(3)
        f[a] = sign * value / loaded_ids.size
        forces = {"LOADED": tuple(f)}
    step = static_step(fixed=fixed_sets, displacements=displacements, forces=forces,
                       node_output=("U", "RF"), element_output=("S", "E"), print_reactions=True)
    own_dir = workdir is None
    folder = Path(tempfile.mkdtemp(prefix="ctkit-fe-")) if own_dir else Path(workdir)
    folder.mkdir(parents=True, exist_ok=True)
    try:
        stage(0.0, "writing the CalculiX model")
        inp = write_mesh(mesh, folder / "compression.inp", node_sets=node_sets, materials=materials,
                         steps=step, heading="ctkit compression test")
        stage(0.05, "starting CalculiX")
        ccx_progress = None if progress is None else (lambda f, m: progress(0.05 + 0.85 * f, m))
        run = run_calculix(inp, workdir=folder / "ccx", threads=threads, timeout=timeout, progress=ccx_progress)
        stage(0.9, "reading the results")
        out = attach_results(mesh, run)
        totals = {b.set.upper(): b.values[0] for b in read_dat(run.dat) if b.ids is None}
        which = "LOADED" if displacement_mm is not None else "FIXED"
        if which not in totals:
            raise CalculixError(f"ccx printed no reaction total for the {which} set; see {run.log_path}", run)
        reaction = abs(float(totals[which][a]))
        if displacement_mm is not None:
            shortening = value
        else:
            u = np.asarray(out.point_data["displacement"])[loaded_ids, a]
            shortening = abs(float(np.nanmean(u)))
            reaction = value if not np.isfinite(reaction) or reaction == 0 else reaction
        stress = np.asarray(out.point_data["stress"], dtype=float)
        vm = von_mises(stress)
        out.point_data["von_mises"] = vm
        if "strain" in out.point_data:
            e = np.asarray(out.point_data["strain"], dtype=float)
            # ccx writes tensor (not engineering) shear strains
            out.point_data["strain_energy_density"] = 0.5 * (
                np.sum(stress[:, :3] * e[:, :3], axis=1) + 2.0 * np.sum(stress[:, 3:] * e[:, 3:], axis=1))
        cells, _ = _cell_nodes(out)
        out.cell_data["von_mises"] = np.nanmean(vm[cells], axis=1)
        if own_dir:
            run = _detach(run)
    finally:
        if own_dir:
            shutil.rmtree(folder, ignore_errors=True)
    settings = {"axis": axis, "supports": supports, "slab_mm": slab_mm, "elements_reoriented": n_flipped,
                "force_N": force_N, "displacement_mm": displacement_mm if force_N is None else None,
                "fixed": fixed if isinstance(fixed, str) else f"{fixed_ids.size} nodes",
                "loaded": loaded if isinstance(loaded, str) else f"{loaded_ids.size} nodes"}
    result = FEResult(out, run, axis, reaction, shortening, reaction / shortening,
                      int(fixed_ids.size), int(loaded_ids.size), settings)
    if progress is not None:
        progress(1.0, f"done: stiffness {result.stiffness_N_per_mm:.4g} N/mm")
    return result


def _cell_nodes(mesh: pv.UnstructuredGrid):
    cd = mesh.cells_dict
    key = pv.CellType.TETRA if pv.CellType.TETRA in cd else pv.CellType.QUADRATIC_TETRA
    return np.asarray(cd[key])[:, :4], key


def _detach(run: CalculixRun) -> CalculixRun:
    """The run record with file paths cleared (its temporary folder is gone)."""
    from dataclasses import replace

    return replace(run, frd=None, dat=None)
