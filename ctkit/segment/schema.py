"""The schema of an edit log's JSON, checked on load before anything is replayed.

An edit log written by hand or by another version, or damaged, must fail on
load with the step and field named, not later with a ``TypeError`` from deep
inside an operation. :func:`check_edit_log` checks the top-level fields, each
step's operation, its parameter names against the operation's signature (no
unknown, none missing, no wall-clock limits or callbacks) and each value's
type against the signature's annotation.
"""

from __future__ import annotations

import inspect
import math
import re
from typing import Any, Callable, Mapping

from ..errors import InputError

__all__ = ["check_edit_log", "TOP_LEVEL_FIELDS"]

#: field -> what it must be, for the messages
TOP_LEVEL_FIELDS = {
    "format": "the string 'ctkit-edit-log'",
    "version": "an integer",
    "grid": "an object with size, spacing, origin and direction",
    "volume_sha256": "a SHA-256 hex digest (64 characters) or null",
    "names": "an object mapping label values to names",
    "n_edits": "an integer",
    "steps": "a list of {op, params} objects",
}
_SLOT_PARAMS = {"initial": "labels", "speed": "speed"}
_NOT_REPLAYABLE = {"iter_callback", "max_time", "return_report"}
_LOG_PARAMS = {"volume"}  # passed by the log itself (its CT), never recorded


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def _is_sphere(v) -> bool:
    return isinstance(v, Mapping) and set(v) == {"__sphere__"} and isinstance(v["__sphere__"], Mapping)


def _mapping_items(v):
    if isinstance(v, Mapping) and set(v) == {"__dict__"} and isinstance(v["__dict__"], list):
        if all(isinstance(kv, list) and len(kv) == 2 for kv in v["__dict__"]):
            return v["__dict__"]
        return None
    if isinstance(v, Mapping):
        return list(v.items())
    return None


def _checker(annotation: str) -> tuple[Callable[[Any], bool], str] | None:
    """A value check and its description for a (string) annotation; None when anything goes."""
    text = str(annotation).replace(" ", "")
    if text in ("", "inspect._empty", "<class'inspect._empty'>"):
        return None
    options = text.split("|")
    optional = "None" in options
    options = [o for o in options if o != "None"]
    checks: list[tuple[Callable[[Any], bool], str]] = []
    for o in options:
        if o == "float":
            checks.append((_is_number, "a finite number"))
        elif o == "int":
            checks.append((_is_int, "an integer"))
        elif o == "bool":
            checks.append((lambda v: isinstance(v, bool), "true or false"))
        elif o == "str":
            checks.append((lambda v: isinstance(v, str), "a string"))
        elif re.fullmatch(r"Sequence\[int\]", o):
            checks.append((lambda v: isinstance(v, list) and all(_is_int(x) for x in v), "a list of integers"))
        elif re.fullmatch(r"Sequence\[Sphere\]", o):
            checks.append((lambda v: isinstance(v, list) and all(_is_sphere(x) for x in v),
                           'a list of {"__sphere__": {...}} seeds'))
        elif re.fullmatch(r"Mapping\[int,int\]", o):
            checks.append((lambda v: (items := _mapping_items(v)) is not None
                           and all(_is_int(a) and _is_int(b) for a, b in items), "a mapping of integers to integers"))
        else:
            return None  # a type the log does not constrain
    if not checks:
        return None

    def check(v) -> bool:
        return (optional and v is None) or any(c(v) for c, _ in checks)

    return check, " or ".join(d for _, d in checks) + (" or null" if optional else "")


def _describe(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_grid(grid, where: str) -> None:
    if not isinstance(grid, Mapping):
        raise InputError(f"{where}: field 'grid' must be {TOP_LEVEL_FIELDS['grid']}, got {_describe(grid)}")
    for key, n, positive in (("size", 3, True), ("spacing", 3, True), ("origin", 3, False), ("direction", 9, False)):
        if key not in grid:
            continue
        v = grid[key]
        ok = isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)
        if ok and positive:
            ok = all(x > 0 for x in v) and (key != "size" or all(_is_int(x) for x in v))
        if not ok:
            kind = "positive integers" if key == "size" else "positive numbers" if positive else "finite numbers"
            raise InputError(f"{where}: field 'grid.{key}' must be {n} {kind}, got {_describe(v)}")
    extra = sorted(set(grid) - {"size", "spacing", "origin", "direction"})
    if extra:
        raise InputError(f"{where}: field 'grid' has unknown entries {extra}; it holds size, spacing, origin, direction")


def check_edit_log(d: Any, registry: Mapping[str, tuple], *, version: int, source: str = "the edit log") -> None:
    """Refuse an edit log whose JSON does not follow the schema, naming the step and field.

    Parameters
    ----------
    d : object
        The decoded JSON.
    registry : mapping
        Operation name -> (function, input slot, output slot), as
        :class:`ctkit.segment.EditLog` knows them.
    version : int
        The newest format version this ctkit reads.
    source : str
        Names the log (its path) in messages.

    Raises
    ------
    ctkit.errors.InputError
        The first problem found, e.g. ``"log.json: step 3 (paint): field
        'radius' is not a parameter of paint; it takes center_mm, radius_mm,
        label, plane, locked, over"``.

    Examples
    --------
    >>> from ctkit.segment.edit import _registry
    >>> check_edit_log({"format": "ctkit-edit-log", "version": 1, "steps": [
    ...     {"op": "threshold_hu", "params": {"lower": 200}}]}, _registry(), version=1)
    >>> check_edit_log({"format": "ctkit-edit-log", "version": "1.5", "steps": []}, _registry(), version=1)
    Traceback (most recent call last):
    ...
    ctkit.errors.InputError: the edit log: field 'version' must be an integer from 1 to 1, got '1.5'
    """
    if not isinstance(d, Mapping):
        raise InputError(f"{source}: an edit log is a JSON object, got {type(d).__name__}")
    if d.get("format") != "ctkit-edit-log":
        raise InputError(f"{source}: not a ctkit edit log (the 'format' field is missing or different)")
    unknown = sorted(set(d) - set(TOP_LEVEL_FIELDS))
    if unknown:
        raise InputError(f"{source}: unknown field(s) {unknown}; an edit log holds {sorted(TOP_LEVEL_FIELDS)}")
    v = d.get("version")
    if not _is_int(v) or not 1 <= v:
        raise InputError(f"{source}: field 'version' must be an integer from 1 to {version}, got {_describe(v)}")
    if v > version:
        raise InputError(f"{source}: edit log version {v} is newer than this ctkit reads ({version}); upgrade ctkit")
    if "grid" in d:
        _check_grid(d["grid"], source)
    sha = d.get("volume_sha256")
    if sha is not None and not (isinstance(sha, str) and re.fullmatch(r"[0-9a-f]{64}", sha)):
        raise InputError(f"{source}: field 'volume_sha256' must be {TOP_LEVEL_FIELDS['volume_sha256']}, got {_describe(sha)}")
    names = d.get("names", {})
    if not isinstance(names, Mapping) or not all(
            isinstance(k, str) and k.isdigit() and 1 <= int(k) <= 65535 and isinstance(n, str) for k, n in names.items()):
        raise InputError(f"{source}: field 'names' must be {TOP_LEVEL_FIELDS['names']} (e.g. {{\"1\": \"C5\"}}), "
                         f"got {_describe(names)}")
    if "n_edits" in d and not _is_int(d["n_edits"]):
        raise InputError(f"{source}: field 'n_edits' must be an integer, got {_describe(d['n_edits'])}")
    steps = d.get("steps")
    if not isinstance(steps, list):
        raise InputError(f"{source}: field 'steps' must be {TOP_LEVEL_FIELDS['steps']}, got {_describe(steps)}")
    for i, step in enumerate(steps):
        _check_step(i, step, registry, source)


def _check_step(i: int, step, registry: Mapping[str, tuple], source: str) -> None:
    where = f"{source}: step {i}"
    if not isinstance(step, Mapping):
        raise InputError(f"{where} must be an object {{\"op\": ..., \"params\": {{...}}}}, got {_describe(step)}")
    extra = sorted(set(step) - {"op", "params"})
    if extra:
        raise InputError(f"{where}: unknown field(s) {extra}; a step holds 'op' and 'params'")
    op = step.get("op")
    if op not in registry:
        raise InputError(f"{where}: operation {_describe(op)} unknown; the log knows {sorted(registry)}")
    where = f"{where} ({op})"
    params = step.get("params", {})
    if not isinstance(params, Mapping):
        raise InputError(f"{where}: field 'params' must be an object of parameter values, got {_describe(params)}")
    fn = registry[op][0]
    sig = inspect.signature(fn)
    accepted = [a for a in list(sig.parameters)[1:] if a not in _LOG_PARAMS]  # the first: the image the log passes
    for name in params:
        if name in _LOG_PARAMS and name in sig.parameters:
            raise InputError(f"{where}: field {name!r} is the log's own CT, not a recorded parameter; remove it")
        if name in _NOT_REPLAYABLE:
            raise InputError(f"{where}: field {name!r} cannot be replayed (wall-clock limits and callbacks); "
                             "remove it from the step")
        if name not in accepted:
            raise InputError(f"{where}: field {name!r} is not a parameter of {op}; it takes "
                             f"{', '.join(a for a in accepted if a not in _NOT_REPLAYABLE)}")
    for name in accepted:
        p = sig.parameters[name]
        if name not in params:
            if p.default is inspect.Parameter.empty and name not in _SLOT_PARAMS:
                raise InputError(f"{where}: field {name!r} is missing; {op} needs it")
            continue
        value = params[name]
        if name in _SLOT_PARAMS:
            slot = _SLOT_PARAMS[name]
            if not (value is None or value is False or value is True
                    or (isinstance(value, Mapping) and value.get("__slot__") in ("labels", "speed") and len(value) == 1)):
                raise InputError(f"{where}: field {name!r} must be {{\"__slot__\": \"{slot}\"}} (the log's current "
                                 f"{slot}) or null, got {_describe(value)}")
            continue
        checker = _checker(p.annotation)
        if checker is not None and not checker[0](value):
            raise InputError(f"{where}: field {name!r} must be {checker[1]}, got {_describe(value)}")
        if name == "seeds" and isinstance(value, list):
            for k, seed in enumerate(value):
                point = isinstance(seed, list) and len(seed) == 3 and all(_is_number(x) for x in seed)
                if not (point and checker is None):  # keep_components_touching also takes (x, y, z) points
                    _check_sphere(seed, f"{where}: field 'seeds[{k}]'")


def _check_sphere(seed, where: str) -> None:
    if not _is_sphere(seed):
        raise InputError(f'{where} must be {{"__sphere__": {{"center_mm": [x, y, z], "radius_mm": r, "label": n}}}}, '
                         f"got {_describe(seed)}")
    s = seed["__sphere__"]
    c = s.get("center_mm")
    if not (isinstance(c, list) and len(c) == 3 and all(_is_number(x) for x in c)):
        raise InputError(f"{where}: 'center_mm' must be three finite numbers (mm), got {_describe(c)}")
    r = s.get("radius_mm")
    if not (_is_number(r) and r > 0):
        raise InputError(f"{where}: 'radius_mm' must be a positive number (mm), got {_describe(r)}")
    lab = s.get("label", 1)
    if not (_is_int(lab) and 0 <= lab <= 255):
        raise InputError(f"{where}: 'label' must be an integer 1-255 (0 for a background seed), got {_describe(lab)}")
    extra = sorted(set(s) - {"center_mm", "radius_mm", "label"})
    if extra:
        raise InputError(f"{where}: unknown entries {extra}")
