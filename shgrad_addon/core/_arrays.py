"""Argument conversion shared by the core API: one place decides which
array-likes are accepted and how a bad one is reported."""
from __future__ import annotations

import numpy as np

from .errors import InvalidInputError, InvalidTypeError


def real_array(value, name: str, dtype=np.float64) -> np.ndarray:
    """A C-contiguous array of `dtype` from any real (integer or float) array-like.

    Complex, boolean, object and string data are refused rather than cast:
    they are always a caller's mistake here.
    """
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise InvalidTypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=dtype)


def xyz_array(value, name: str) -> np.ndarray:
    """An (n, 3) float64 array; NaN/Inf are refused with the offending row."""
    arr = real_array(value, name)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInputError(f"{name} must have shape (n, 3), got {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InvalidInputError(f"{name}[{row}] = {arr[row].tolist()} is not finite")
    return arr


def xyz_array_unchecked(value, name: str) -> np.ndarray:
    """An (n, 3) float64 array, leaving NaN/Inf to the native call (which names
    the first bad row while it works): for per-frame calls on millions of points."""
    arr = real_array(value, name)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInputError(f"{name} must have shape (n, 3), got {arr.shape}")
    return arr


def offsets(counts) -> np.ndarray:
    """(n + 1,) int64 [0, c0, c0 + c1, ...]: where each of n runs of `counts` entries laid end
    to end starts, and (last) where they end (CSR row pointers)."""
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    out = np.zeros(counts.size + 1, np.int64)
    np.cumsum(counts, out=out[1:])
    return out
