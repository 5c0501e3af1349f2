"""Small checks shared by the core: finite arrays and positive scalars, with named errors, and
the magnitude the per-step divergence checks use."""

from __future__ import annotations

import math

import numpy as np

from softmj.errors import SoftMJError


def finite_array(
    value: object, name: str, error: type[SoftMJError], dtype: type = float
) -> np.ndarray:
    """Return `value` as a new read-only array, refusing NaN or inf with a message naming `name`."""
    array = np.array(value, dtype=dtype)
    # The sum is finite iff every entry is (barring overflow): one pass on the usual path.
    finite = array.dtype.kind != "f" or math.isfinite(float(array.sum()))
    if not finite and not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[:5].tolist()
        raise error(f"{name} must be finite, got NaN or inf at index {bad}")
    array.setflags(write=False)
    return array


def positive(value: float, name: str, error: type[SoftMJError], allow_zero: bool = False) -> float:
    """Return `value` as float if it is finite and > 0 (or >= 0), else raise `error` naming it."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise error(f"{name} must be finite, got {value!r}")
    if number < 0 or (number == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise error(f"{name} must be {bound}, got {value!r}")
    return number


def largest_magnitude(values: np.ndarray) -> float:
    """max |v| over the entries of a float array (0 for an empty one), NaN if an entry is NaN
    or inf: the divergence checks of every step."""
    if values.size == 0:
        return 0.0
    largest = float(np.abs(values).max())  # NaN if an entry is
    return largest if math.isfinite(largest) else math.nan
