"""Argument checks whose messages name the argument, the expected and the actual value."""

from __future__ import annotations

import math
import numbers

import numpy as np

from .exceptions import DimensionError, InvalidTypeError, InvalidValueError


def readonly_float_copy(arr) -> np.ndarray:
    """A float64 copy of ``arr`` that cannot be written to (the arrays of frozen value types)."""
    out = np.array(arr, dtype=float, copy=True)
    out.setflags(write=False)
    return out


def _check_real_dtype(value, name: str) -> None:
    """Refuse booleans and complex numbers, which ``np.asarray(value, dtype=float)`` would accept or warn on."""
    kind = np.asarray(value).dtype.kind if not isinstance(value, np.ndarray) else value.dtype.kind
    if kind == "b":
        raise InvalidTypeError(f"{name} must hold real numbers, got booleans")
    if kind == "c":
        raise InvalidTypeError(f"{name} must hold real numbers, got complex values")


def as_2d_float(value, name: str, *, n_cols: int | None = None, min_rows: int = 1) -> np.ndarray:
    """Return ``value`` as a finite float64 array of shape (n_rows, n_cols).

    Raises
    ------
    DimensionError
        If the array is not 2-D, has the wrong number of columns or too few rows.
    ValueError
        If it holds NaN or infinite values.
    InvalidTypeError
        If it is not numeric, or holds booleans or complex numbers.
    """
    _check_real_dtype(value, name)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if arr.ndim != 2:
        raise DimensionError(f"{name} must be a 2-D array of shape (n_samples, n_dims), got shape {arr.shape}")
    if n_cols is not None and arr.shape[1] != n_cols:
        raise DimensionError(f"{name} must have {n_cols} columns, got shape {arr.shape}")
    if arr.shape[0] < min_rows:
        raise DimensionError(f"{name} must have at least {min_rows} rows, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InvalidValueError(f"{name} holds a non-finite value at row {bad[0]}, column {bad[1]}")
    return arr


_FLOAT64 = np.dtype(np.float64)


def as_1d_float(value, name: str, *, length: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite float64 vector, optionally of a given length."""
    if type(value) is np.ndarray and value.dtype == _FLOAT64 and value.ndim == 1 and value.shape[0] <= 16 \
            and (length is None or value.shape[0] == length) and all(map(math.isfinite, value.tolist())):
        # A short finite float vector, as it is: the per-frame arguments of the simulation's loop, where
        # numpy's dispatch for the checks below took ~4 µs a call.
        return value
    _check_real_dtype(value, name)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name} must be a numeric vector, got {type(value).__name__}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise DimensionError(f"{name} must be a vector, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise DimensionError(f"{name} must have length {length}, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise InvalidValueError(f"{name} holds non-finite values: {arr}")
    return arr


def _as_real(value, name: str) -> float:
    """``value`` as a float if it is a real number; bools and strings are not (``float("3")`` would pass)."""
    if type(value) is float:  # (the common case, without the ABC check)
        return value
    if isinstance(value, bool | np.bool_ | str | bytes) or not isinstance(value, numbers.Real):
        raise InvalidTypeError(f"{name} must be a real number, got {value!r}")
    return float(value)


def check_finite(value, name: str) -> float:
    """Return ``value`` as a float after checking it is a finite real number (not a bool or string)."""
    v = _as_real(value, name)
    if not math.isfinite(v):
        raise InvalidValueError(f"{name} must be finite, got {value!r}")
    return v


def check_positive(value, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float after checking it is a (strictly) positive, finite real number."""
    v = _as_real(value, name)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidValueError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def check_int(value, name: str, *, minimum: int = 1) -> int:
    """Return ``value`` as an int after checking it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InvalidTypeError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise InvalidValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def check_choice(value, name: str, choices) -> str:
    """Return ``value`` after checking it is one of ``choices``."""
    if value not in choices:
        raise InvalidValueError(f"{name} must be one of {sorted(choices)}, got {value!r}")
    return value
