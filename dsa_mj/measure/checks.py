"""The input checks of the measurement toolkit: each returns the checked value or raises a
ValueError that names the argument (``as_signal("u", u)``: "u contains nan or inf (first at index 3)").

Used by every module of dsa_mj/measure; the callers' records (arrays per tick, SI units) come in
as they are and leave as float (or complex) numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np


def as_signal(name: str, x, min_len: int = 1, allow_nan: bool = False,
              complex_ok: bool = False) -> np.ndarray:
    """``x`` as a 1-D float (or complex) array, or a ValueError that names it."""
    arr = np.asarray(x, dtype=complex if complex_ok else float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if arr.size < min_len:
        raise ValueError(f"{name} needs at least {min_len} samples, got {arr.size}")
    bad = ~np.isfinite(arr)
    if allow_nan:
        bad &= ~np.isnan(arr)
    if bad.any():
        what = "inf" if allow_nan else "nan or inf"
        raise ValueError(f"{name} contains {what} (first at index {np.argmax(bad)})")
    return arr


def as_number(name: str, value, positive: bool = False, allow_inf: bool = False) -> float:
    """``value`` as a finite float (``positive``: > 0; ``allow_inf``: inf allowed), or a ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {v!r}")
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v!r}")
    return v


def as_count(name: str, value, minimum: int) -> int:
    """``value`` as an int >= minimum (a number of samples or periods), or a ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def as_segment(nperseg, n: int) -> int:
    """A Welch segment length: an integer in [2, n] for a record of n samples."""
    nperseg = as_count("nperseg", nperseg, 2)
    if nperseg > n:
        raise ValueError(f"nperseg = {nperseg} exceeds the record length {n}")
    return nperseg


def same_length(**arrays: np.ndarray) -> None:
    """A ValueError listing the sizes unless every array has the same length."""
    sizes = {k: v.size for k, v in arrays.items()}
    if len(set(sizes.values())) != 1:
        listed = ", ".join(f"{k}={n}" for k, n in sizes.items())
        raise ValueError(f"arrays must have the same length: {listed}")
