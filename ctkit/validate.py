"""Checks of parameter values, shared by the library and the widgets.

Each function takes the value and the ``name`` of the parameter it is given
as, and returns the value to use (a ``float``, an ``int``, a numpy array) or
raises a :class:`ctkit.errors.ParameterError` (an :class:`~ctkit.errors.InputError`
where the caller says so, for data) whose message names the parameter, says what
it must be and what it got. ``unit`` (a bare unit such as ``"mm"``) and
``remedy`` (a hint on what to give) go into the message.

Booleans are not numbers here (``True`` is refused where a number is due), and
neither are strings: a caller that reads text converts it first.

Examples
--------
>>> from ctkit import validate
>>> validate.positive(0.5, "radius_mm", unit="mm")
0.5
>>> validate.positive(0, "radius_mm", unit="mm")
Traceback (most recent call last):
...
ctkit.errors.ParameterError: radius_mm must be a positive number of mm, got 0
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence

import numpy as np

from .errors import CTKitError, ParameterError

__all__ = ["number", "finite", "positive", "non_negative", "in_range", "integer", "choice", "boolean", "array"]


def _tail(value, remedy: str) -> str:
    return f", got {value!r}" + (f"; {remedy}" if remedy else "")


def _of(unit: str) -> str:
    return f" of {unit}" if unit else ""


def _real(value, name: str, what: str, unit: str, remedy: str, error: type[CTKitError]) -> float:
    """``float(value)`` for a real number (not a bool, not a string), else ``error``."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise error(f"{name} must be {what}{_of(unit)}{_tail(value, remedy)}")
    if isinstance(value, numbers.Real):
        return float(value)
    try:  # 0-d arrays, Decimal, Fraction...
        return float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be {what}{_of(unit)}{_tail(value, remedy)}") from None


def _signed(value, name: str, sign: str, *, value_ok, unit: str, remedy: str, error: type[CTKitError]) -> float:
    """A finite real number passing ``value_ok``; the messages say ``sign`` ("positive", "non-negative")."""
    v = _real(value, name, f"a {sign} number", unit, remedy, error)
    if not math.isfinite(v):
        raise error(f"{name} must be a {sign}, finite number{_of(unit)}{_tail(value, remedy)}")
    if not value_ok(v):
        raise error(f"{name} must be a {sign} number{_of(unit)}{_tail(value, remedy)}")
    return v


def finite(value, name: str, *, unit: str = "", remedy: str = "", error: type[CTKitError] = ParameterError) -> float:
    """A finite real number.

    Parameters
    ----------
    value : float
        The value given.
    name : str
        The parameter's name, as the caller knows it.
    unit : str, optional
        Its unit (``"mm"``, ``"HU"``), put in the message.
    remedy : str, optional
        What to give instead, appended to the message.
    error : type, optional
        The :class:`~ctkit.errors.CTKitError` to raise (default ParameterError).

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        ``value`` is not a number (a bool, a string, None) or is NaN or infinite.

    Examples
    --------
    >>> finite(3, "lower_hu")
    3.0
    >>> finite(float("nan"), "lower_hu", unit="HU")
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: lower_hu must be a finite number of HU, got nan
    """
    v = _real(value, name, "a number", unit, remedy, error)
    if not math.isfinite(v):
        raise error(f"{name} must be a finite number{_of(unit)}{_tail(value, remedy)}")
    return v


def positive(value, name: str, *, unit: str = "", remedy: str = "",
             error: type[CTKitError] = ParameterError) -> float:
    """A finite real number > 0.

    Parameters are as for :func:`finite`.

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        ``value`` is not a number, not finite, or <= 0.

    Examples
    --------
    >>> positive(2, "sigma_mm", unit="mm")
    2.0
    >>> positive(-1, "sigma_mm", unit="mm", remedy="give the Gaussian's width")
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: sigma_mm must be a positive number of mm, got -1; give the Gaussian's width
    """
    return _signed(value, name, "positive", value_ok=lambda v: v > 0, unit=unit, remedy=remedy, error=error)


def non_negative(value, name: str, *, unit: str = "", remedy: str = "",
                 error: type[CTKitError] = ParameterError) -> float:
    """A finite real number >= 0.

    Parameters are as for :func:`finite`.

    Returns
    -------
    float

    Examples
    --------
    >>> non_negative(0, "close_mm", unit="mm")
    0.0
    >>> non_negative(-0.5, "close_mm", unit="mm")
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: close_mm must be a non-negative number of mm, got -0.5
    """
    return _signed(value, name, "non-negative", value_ok=lambda v: v >= 0, unit=unit, remedy=remedy, error=error)


def number(value, name: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False, unit: str = "", remedy: str = "",
           error: type[CTKitError] = ParameterError) -> float:
    """A finite real number within optional bounds; the message names the bound crossed.

    Parameters
    ----------
    value, name, unit, remedy, error
        As for :func:`finite`.
    lo, hi : float, optional
        Lower and upper bound (None: none), in ``unit``.
    lo_open, hi_open : bool, optional
        Exclude the bound itself.

    Returns
    -------
    float

    Examples
    --------
    >>> number(0.3, "pass_band", lo=0, lo_open=True, hi=2)
    0.3
    >>> number(5, "pass_band", lo=0, lo_open=True, hi=2)
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: pass_band must be <= 2, got 5
    >>> number(0, "e_min", lo=0, lo_open=True, unit="MPa")
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: e_min must be > 0 MPa, got 0
    """
    v = finite(value, name, unit=unit, remedy=remedy, error=error)
    u = f" {unit}" if unit else ""
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise error(f"{name} must be {'>' if lo_open else '>='} {lo:g}{u}{_tail(value, remedy)}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise error(f"{name} must be {'<' if hi_open else '<='} {hi:g}{u}{_tail(value, remedy)}")
    return v


def in_range(value, name: str, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False,
             unit: str = "", remedy: str = "", error: type[CTKitError] = ParameterError) -> float:
    """A finite real number in ``[lo, hi]`` (either end excluded with ``lo_open``/``hi_open``).

    The message shows the whole interval.

    Returns
    -------
    float

    Examples
    --------
    >>> in_range(0.5, "relaxation_factor", 0, 1, lo_open=True)
    0.5
    >>> in_range(0, "relaxation_factor", 0, 1, lo_open=True)
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: relaxation_factor must be in (0, 1], got 0
    """
    rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}{' ' + unit if unit else ''}"
    v = _real(value, name, f"a number in {rng}", "", remedy, error)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise error(f"{name} must be in {rng}{_tail(value, remedy)}")
    return v


def integer(value, name: str, *, lo: int | None = None, hi: int | None = None, whole_float: bool = False,
            remedy: str = "", error: type[CTKitError] = ParameterError) -> int:
    """An integer (a Python or numpy int, not a bool) within optional bounds.

    Parameters
    ----------
    value, name, remedy, error
        As for :func:`finite`.
    lo, hi : int, optional
        Inclusive bounds (None: none).
    whole_float : bool, optional
        Also take a float with an integral value (``3.0``).

    Returns
    -------
    int

    Examples
    --------
    >>> integer(4, "num_threads", lo=1)
    4
    >>> integer(2.5, "n_iter", lo=0, hi=1000, whole_float=True)
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: n_iter must be a whole number 0..1000, got 2.5
    """
    if lo is not None and hi is not None:
        what = f"a whole number {lo}..{hi}"
    elif lo is not None:
        what = f"a whole number >= {lo}"
    elif hi is not None:
        what = f"a whole number <= {hi}"
    else:
        what = "a whole number"
    kinds = (numbers.Integral, float, np.floating) if whole_float else (numbers.Integral,)
    ok = not isinstance(value, (bool, np.bool_)) and isinstance(value, kinds)
    if ok and not isinstance(value, numbers.Integral):
        ok = math.isfinite(value) and value == int(value)
    if ok:
        n = int(value)
        ok = (lo is None or n >= lo) and (hi is None or n <= hi)
    if not ok:
        raise error(f"{name} must be {what}{_tail(value, remedy)}")
    return n


def choice(value, name: str, options: Iterable, *, error: type[CTKitError] = ParameterError):
    """One of ``options`` (compared with ``==``; unhashable values are refused, not crashed on).

    Returns
    -------
    object
        ``value`` itself.

    Examples
    --------
    >>> choice("fast", "quality", ("fast", "default"))
    'fast'
    >>> choice("best", "quality", ("fast", "default"))
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: quality 'best' unknown; use one of ('fast', 'default')
    """
    opts = tuple(options)
    try:
        ok = any(value == o for o in opts) and not isinstance(value, np.ndarray)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise error(f"{name} {value!r} unknown; use one of {opts}")
    return value


def boolean(value, name: str, *, error: type[CTKitError] = ParameterError) -> bool:
    """``True`` or ``False`` (a numpy bool too; not 0/1, not a string).

    Examples
    --------
    >>> boolean(True, "stop_at_border")
    True
    >>> boolean("yes", "stop_at_border")
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: stop_at_border must be True or False, got 'yes'
    """
    if not isinstance(value, (bool, np.bool_)):
        raise error(f"{name} must be True or False, got {value!r}")
    return bool(value)


def array(value, name: str, *, shape: Sequence[int | None] | None = None, dtype=float, finite: bool = True,
          remedy: str = "", error: type[CTKitError] = ParameterError) -> np.ndarray:
    """A numpy array of ``dtype`` with the ``shape`` asked (None in it: any length), all finite.

    Parameters
    ----------
    value : array_like
        The value given.
    name : str
        The parameter's name.
    shape : sequence of int or None, optional
        The shape required, e.g. ``(None, 3)`` for N points; None: any shape.
    dtype : numpy dtype, optional
        The type the values are converted to (default float64); None: as given.
    finite : bool, optional
        Refuse NaN and infinite values (for float types).
    remedy, error
        As for :func:`finite`; pass ``error=InputError`` for data rather than parameters.

    Returns
    -------
    numpy.ndarray

    Examples
    --------
    >>> array([[0, 0, 1]], "points", shape=(None, 3)).shape
    (1, 3)
    >>> array([1, 2], "points", shape=(None, 3))
    Traceback (most recent call last):
    ...
    ctkit.errors.ParameterError: points must be an array of shape (N, 3), got shape (2,)
    """
    want = "an array" if shape is None else \
        "an array of shape (" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
    if isinstance(value, (str, bytes)):
        raise error(f"{name} must be {want} of numbers{_tail(value, remedy)}")
    try:
        a = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise error(f"{name} must be {want} of numbers{_tail(value, remedy)}") from None
    if a.dtype == object:
        raise error(f"{name} must be {want} of numbers{_tail(value, remedy)}")
    if shape is not None and (a.ndim != len(shape) or any(s is not None and n != s for n, s in zip(a.shape, shape))):
        raise error(f"{name} must be {want}, got shape {a.shape}" + (f"; {remedy}" if remedy else ""))
    if finite and a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
        raise error(f"{name} must hold finite numbers, got {int(np.sum(~np.isfinite(a)))} NaN or infinite value(s)"
                    + (f"; {remedy}" if remedy else ""))
    return a
