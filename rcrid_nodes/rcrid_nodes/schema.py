"""One validator for every configuration format (issue 11, "structure").

Plans, pipeline configurations, weights, controllers, rig parameter files, topic maps and
plant files are all mappings of keys to numbers, integers, strings and matrices, read by
:mod:`rcrid_nodes.config_io`'s safe loader. Their checks are these few functions, so every
format refuses the same faults with the same words: a mapping with unknown or missing keys,
a bool where a number belongs, a value outside its range, a non-finite number, a ragged or
non-numeric matrix. Each function raises ``error(f"{where}: {message}")``, ``error`` being
the format's own :class:`~rcrid_nodes.errors.RcridError` subclass, and never shows more of
the input than :func:`~rcrid_nodes.config_io.short_repr` does.

Example:
-------
>>> from rcrid_nodes.errors import ParameterError
>>> integer(3, "order", ParameterError, lo=1, hi=200)
3
>>> number(True, "confidence", ParameterError)
Traceback (most recent call last):
...
rcrid_nodes.errors.ParameterError: confidence: must be a number, got True
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np

from rcrid_nodes.config_io import clip, short_repr

__all__ = ["integer", "is_number", "mapping", "matrix", "number"]


def _raise(error: type[Exception], where: str, message: str) -> None:
    raise error(f"{where}: {message}" if where else message)


def is_number(value: Any) -> bool:
    """True for an int or float (numpy scalars included), False for a bool or anything else."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)))


def mapping(d: Any, where: str, error: type[Exception], allowed: Collection[str],
            required: Collection[str] = ()) -> Mapping[str, Any]:
    """Check that ``d`` is a mapping with keys among ``allowed`` and every ``required`` key.

    Parameters
    ----------
    d : object
        The parsed value.
    where : str
        Location named in the message (e.g. ``"plan: experiments[2]"``).
    error : type
        Exception class raised (the format's ``RcridError`` subclass).
    allowed, required : collection of str
        Keys accepted, and keys that must be present.

    Returns
    -------
    Mapping
        ``d`` itself.

    Raises
    ------
    error
        ``d`` is not a mapping, has an unknown key (the allowed ones listed) or misses a
        required one.
    """
    if not isinstance(d, Mapping):
        _raise(error, where, f"must be a mapping, got {type(d).__name__}")
    unknown = sorted((k for k in d if k not in allowed), key=str)
    if unknown:
        _raise(error, where, f"unknown keys {short_repr(unknown)}; allowed: {sorted(allowed)}")
    missing = [k for k in required if k not in d]
    if missing:
        _raise(error, where, f"missing keys {missing}")
    return d


def integer(value: Any, where: str, error: type[Exception], lo: int | None = None,
            hi: int | None = None) -> int:
    """An integer (not a bool, not a float) in ``[lo, hi]``.

    Raises
    ------
    error
        Not an integer, or outside the range (the range named).
    """
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        _raise(error, where, f"must be an integer, got {short_repr(value)}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = (f"in [{lo}, {hi}]" if lo is not None and hi is not None
               else f">= {lo}" if lo is not None else f"<= {hi}")
        _raise(error, where, f"must be {rng}, got {short_repr(v)}")
    return v


def number(value: Any, where: str, error: type[Exception], lo: float | None = None,
           hi: float | None = None, *, lo_open: bool = False) -> float:
    """A finite number (int or float, not a bool) in ``[lo, hi]`` (``(lo, hi]`` if ``lo_open``).

    Raises
    ------
    error
        Not a number, not finite (an int too large for a float included), or outside the
        range (the range named).
    """
    if not is_number(value):
        _raise(error, where, f"must be a number, got {short_repr(value)}")
    v = math.inf if abs(value) > 1.7976931348623157e308 else float(value)
    if not math.isfinite(v):
        _raise(error, where, f"must be finite, got {v}")
    below = lo is not None and (v <= lo if lo_open else v < lo)
    if below or (hi is not None and v > hi):
        left = "(" if lo_open else "["
        rng = (f"in {left}{lo:g}, {hi:g}]" if lo is not None and hi is not None
               else (f"> {lo:g}" if lo_open else f">= {lo:g}") if lo is not None
               else f"<= {hi:g}")
        _raise(error, where, f"must be {rng}, got {v!r}")
    return v


def matrix(value: Any, where: str, error: type[Exception], *, max_size: int | None = None,
           allow_empty: bool = False) -> np.ndarray:
    """A 2-D matrix of finite numbers from a list of rows (or an array).

    Parameters
    ----------
    value : object
        List of equally long lists of numbers, or an array.
    where, error
        As for :func:`mapping`.
    max_size : int, optional
        Most rows and most columns accepted (checked before converting: a huge nested list
        is refused without building it).
    allow_empty : bool
        Accept ``[]`` (a ``0 x 0`` matrix, e.g. the ``A`` of a static system).

    Returns
    -------
    numpy.ndarray
        ``float64`` array of shape ``(rows, columns)``.

    Raises
    ------
    error
        Not a list of rows, ragged rows, more than ``max_size`` rows or columns, a
        non-number or a non-finite entry (its position named).
    """
    if isinstance(value, np.ndarray):
        rows = value.tolist() if value.ndim == 2 else value
    else:
        rows = value
    if not isinstance(rows, (list, tuple)):
        _raise(error, where, f"must be a list of rows, got {short_repr(value)}")
    if not rows:
        if allow_empty:
            return np.zeros((0, 0))
        _raise(error, where, "must be a non-empty list of rows")
    if max_size is not None and len(rows) > max_size:
        _raise(error, where, f"has {len(rows)} rows, more than {max_size}")
    width = None
    for i, row in enumerate(rows):
        if not isinstance(row, (list, tuple)):
            _raise(error, where, f"row {i} must be a list of numbers, got {short_repr(row)}")
        if width is None:
            width = len(row)
            if max_size is not None and width > max_size:
                _raise(error, where, f"has {width} columns, more than {max_size}")
        if len(row) != width:
            _raise(error, where, f"row {i} has {len(row)} entries, row 0 has {width}")
        for j, v in enumerate(row):
            if not is_number(v):
                _raise(error, f"{where}[{i}][{j}]", f"must be a number, got {short_repr(v)}")
    try:
        m = np.array(rows, dtype=float).reshape(len(rows), width or 0)
    except (TypeError, ValueError, OverflowError) as exc:
        _raise(error, where, f"is not a numeric matrix: {clip(str(exc))}")
    bad = np.argwhere(~np.isfinite(m))
    if bad.size:
        i, j = (int(x) for x in bad[0])
        _raise(error, f"{where}[{i}][{j}]", f"must be finite, got {float(m[i, j])!r}")
    return m
