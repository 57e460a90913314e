"""Argument checks shared by the façade: every error names the argument and what was expected."""

from __future__ import annotations

import os
from typing import Any, Optional, Union

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Threads = Union[int, bool]
"""A thread count T ≥ 1, or a bool: True for one thread per core, False for 1."""
MAX_THREADS = 4096
"""The most threads a controller or a command is given (a count beyond is a typing error)."""


def as_array(
    name: str,
    value: Any,
    ndim: int,
    shape: Optional[tuple[Optional[int], ...]] = None,
    allow_inf: bool = False,
) -> FloatArray:
    """Return `value` as a C-contiguous float64 array of `ndim` dimensions, or raise.

    `shape` may hold None for a free dimension. NaN is always refused; ±inf only with `allow_inf`.
    """
    if isinstance(value, (str, bytes)) or value is None:
        raise TypeError(f"{name}: expected an array of numbers, got {type(value).__name__}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected an array of numbers, got {type(value).__name__}") from exc
    if arr.ndim == 0 and ndim == 1:
        arr = arr.reshape(1)
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D array, got shape {arr.shape}")
    if shape is not None:
        for axis, (want, got) in enumerate(zip(shape, arr.shape)):
            if want is not None and want != got:
                expected = tuple("n" if s is None else s for s in shape)
                raise ValueError(f"{name}: expected shape {expected}, got {arr.shape} (axis {axis})")
    if np.isnan(arr).any() if allow_inf else not np.isfinite(arr).all():
        what = "no NaN" if allow_inf else "finite values"
        raise ValueError(f"{name}: expected {what}, got NaN or inf")
    return np.ascontiguousarray(arr)


def as_matrix(name: str, value: Any, rows: Optional[int] = None, cols: Optional[int] = None) -> FloatArray:
    return as_array(name, value, 2, (rows, cols))


def as_vector(name: str, value: Any, length: Optional[int] = None, allow_inf: bool = False) -> FloatArray:
    return as_array(name, value, 1, (length,), allow_inf=allow_inf)


def positive_int(name: str, value: Any, minimum: int = 1, maximum: int = 10**9) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name}: expected an integer in {minimum}..{maximum}, got {type(value).__name__}")
    if not minimum <= value <= maximum:
        raise ValueError(f"{name}: expected an integer in {minimum}..{maximum}, got {value}")
    return int(value)


def positive_float(name: str, value: Any, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name}: expected a number, got {type(value).__name__}")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = "≥ 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: expected a finite number {bound}, got {value}")
    return v


def thread_count(value: Any) -> int:
    """The threads T ≥ 1 that `value` asks for (`Threads`; True: one per core)."""
    if isinstance(value, bool):
        return (os.cpu_count() or 1) if value else 1
    return positive_int("threads", value, maximum=MAX_THREADS)
