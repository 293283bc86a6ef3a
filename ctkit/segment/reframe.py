"""An edit log moved onto another world frame of the same voxels: :func:`reframe_edit_log`.

An :class:`~ctkit.segment.EditLog` records its seeds, brush centres and
outlines in world millimetres. When the reader of a CT learns the volume's
true orientation (a direction matrix or an origin it used to get wrong), the
voxels stay where they are but every world coordinate moves; a log recorded
before no longer lands on the same voxels. :func:`reframe_edit_log` maps each
recorded point through the change of frame (voxel index -> old world ->
new world is one affine map), so that the log replays on the re-read volume
to the same label voxels. Lengths (radii, budgets, closing radii), indices
(slices, slabs, axes) and HU are left as they are; the voxel digest does not
depend on the frame and is kept.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

import numpy as np

from ..errors import ParameterError

__all__ = ["reframe_edit_log", "WORLD_POINT_PARAMS"]

#: Parameters that hold one world point (x, y, z) in mm, or a list of them.
WORLD_POINT_PARAMS = ("center_mm", "at_mm", "points", "outline_mm")


def _frame(grid: Mapping, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        spacing = np.asarray(grid["spacing"], float)
        origin = np.asarray(grid["origin"], float)
        direction = np.asarray(grid["direction"], float).reshape(3, 3)
    except (KeyError, TypeError, ValueError):
        raise ParameterError(f"{what} must give spacing, origin and direction (9 numbers), got {grid!r}") from None
    if spacing.shape != (3,) or origin.shape != (3,) or not np.allclose(direction @ direction.T, np.eye(3), atol=1e-5):
        raise ParameterError(f"{what}: spacing and origin need 3 numbers, direction an orthonormal 3x3 matrix")
    return spacing, origin, direction


def _map(point, m: np.ndarray, t: np.ndarray) -> list[float]:
    p = np.asarray(point, float)
    return [float(v) for v in m @ p + t]


def _points(value, m, t):
    """One point or a list of points, mapped; anything else returned as it is."""
    a = np.asarray(value, dtype=object)
    if a.shape == (3,):
        return _map(value, m, t)
    if a.ndim == 2 and a.shape[1] == 3:
        return [_map(p, m, t) for p in value]
    return value


def _value(name: str, value, m, t):
    if isinstance(value, dict) and "__sphere__" in value:
        s = dict(value["__sphere__"])
        s["center_mm"] = _map(s["center_mm"], m, t)
        return {"__sphere__": s}
    if isinstance(value, list) and name in ("seeds",):
        return [_value("seed", v, m, t) if isinstance(v, dict) else _map(v, m, t) for v in value]
    if name in WORLD_POINT_PARAMS and value is not None:
        return _points(value, m, t)
    if name == "roi" and value is not None:  # two corners of a box: map them, keep them lowest / highest
        corners = np.array([_map(c, m, t) for c in value])
        return [corners.min(axis=0).tolist(), corners.max(axis=0).tolist()]
    return value


def reframe_edit_log(log: Mapping[str, Any], grid: Mapping[str, Any]) -> dict:
    """The edit log ``log`` with its world coordinates moved to the frame of ``grid``.

    Parameters
    ----------
    log : dict
        An edit log as plain data (:meth:`EditLog.to_dict`, or its JSON read
        back), recorded on the grid ``log["grid"]``.
    grid : dict
        The same voxels' new grid: ``size`` and ``spacing`` as recorded, a new
        ``origin`` (mm) and ``direction`` (9 numbers, row major). A
        SimpleITK image's ``GetSize()``, ``GetSpacing()``, ``GetOrigin()`` and
        ``GetDirection()``.

    Returns
    -------
    dict
        A new log: every seed centre, brush centre, polygon and outline point
        and ROI corner mapped by ``world_new = origin_new + D_new @ D_old.T @
        (world_old - origin_old)``, ``grid`` replaced. A point on a voxel
        centre stays on that voxel's centre; where the map is a pure
        reflection (a sign of the direction flipped, origins unchanged) the
        numbers change sign exactly, so the replay gives the same voxels.

    Raises
    ------
    ParameterError
        When the two grids differ in size or spacing (that is a resampling,
        not a change of frame) or a grid is incomplete.

    Examples
    --------
    >>> log = {"grid": {"size": [4, 4, 4], "spacing": [1.0, 1.0, 1.0], "origin": [0.0, 0.0, 0.0],
    ...                 "direction": [1, 0, 0, 0, 1, 0, 0, 0, 1]},
    ...        "steps": [{"op": "paint", "params": {"center_mm": [1.0, 2.0, 3.0], "radius_mm": 1.0, "label": 1}}]}
    >>> new = reframe_edit_log(log, {"size": [4, 4, 4], "spacing": [1.0, 1.0, 1.0], "origin": [0.0, 0.0, 0.0],
    ...                               "direction": [1, 0, 0, 0, -1, 0, 0, 0, 1]})
    >>> new["steps"][0]["params"]["center_mm"]
    [1.0, -2.0, 3.0]
    """
    old = log.get("grid")
    if not old:
        raise ParameterError("the edit log records no grid; it cannot be moved to another frame")
    s_old, o_old, d_old = _frame(old, "the edit log's grid")
    s_new, o_new, d_new = _frame(grid, "grid")
    size_old = [int(v) for v in old.get("size", [])]
    size_new = [int(v) for v in grid.get("size", size_old)]
    if size_old != size_new or not np.allclose(s_old, s_new, rtol=0, atol=1e-9):
        raise ParameterError(
            f"grid size {size_new} / spacing {s_new.tolist()} differ from the log's {size_old} / {s_old.tolist()}: "
            "reframe_edit_log moves a log to another frame of the same voxels; a resampled volume needs a new log"
        )
    m = d_new @ d_old.T
    m = np.where(np.abs(m) < 1e-12, 0.0, m)  # exact zeros: an axis flip maps a coordinate to its exact negative
    t = o_new - m @ o_old
    out = copy.deepcopy(dict(log))
    out["grid"] = {"size": size_new, "spacing": [float(v) for v in s_new], "origin": [float(v) for v in o_new],
                   "direction": [float(v) for v in d_new.ravel()]}
    for step in out.get("steps", []):
        step["params"] = {k: _value(k, v, m, t) for k, v in dict(step.get("params", {})).items()}
    return out
