"""Validation at the public edge: convert to float64, check shape and finiteness."""

from __future__ import annotations

import math

import numpy as np


def check_array(value, name: str, shape_tail: tuple[int, ...] = (), *, min_ndim: int = 0) -> np.ndarray:
    """Return ``value`` as a finite float64 array whose trailing shape is ``shape_tail``.

    Raises ``ValueError`` naming ``name``, what was expected and what came.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected numbers, got {value!r}") from exc
    tail = len(shape_tail)
    if arr.ndim < max(tail, min_ndim) or arr.shape[arr.ndim - tail :] != shape_tail:
        want = "(..., " + ", ".join(map(str, shape_tail)) + ")" if tail else "a scalar or array"
        raise ValueError(f"{name}: expected shape {want}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite numbers, got {arr.tolist()!r}")
    return arr


def check_point(value, name: str = "point") -> np.ndarray:
    """A single point, shape (3,)."""
    arr = np.asarray(check_array(value, name))
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got shape {arr.shape}")
    return arr


def check_points(value, name: str = "points") -> np.ndarray:
    """Points shaped (..., 3)."""
    return check_array(value, name, (3,))


def check_lengths(value, name: str, n: int | None = None, *, allow_zero: bool = True) -> np.ndarray:
    """A 1-D vector of non-negative (or positive) lengths [m]."""
    arr = check_array(value, name)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(n,)"
        raise ValueError(f"{name}: expected shape {want}, got shape {arr.shape}")
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name}: expected {kind} lengths, got {arr.tolist()!r}")
    return arr


def check_scalar(value, name: str) -> float:
    """A finite real number."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(x):
        raise ValueError(f"{name}: expected a finite number, got {x!r}")
    return x


def check_vector(value, name: str, n: int | None = None) -> list[float]:
    """A short vector of finite floats as a Python list: the cheap check for single calls.

    Same contract as :func:`check_array` for shape (n,), without numpy's per-call overhead.
    """
    try:
        vals = list(map(float, value))
    except (TypeError, ValueError) as exc:
        shape = getattr(value, "shape", None)
        got = f"shape {shape}" if shape is not None else repr(value)
        want = f"({n},)" if n is not None else "(n,)"
        raise ValueError(f"{name}: expected numbers of shape {want}, got {got}") from exc
    if n is not None and len(vals) != n:
        raise ValueError(f"{name}: expected shape ({n},), got shape ({len(vals)},)")
    if not all(map(math.isfinite, vals)):
        raise ValueError(f"{name}: expected finite numbers, got {vals!r}")
    return vals
