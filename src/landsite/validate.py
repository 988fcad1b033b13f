"""Small argument checks shared across landsite: finite numbers and vectors, with errors naming the value."""

from __future__ import annotations

import math

import numpy as np

from landsite.errors import InputError


def finite_number(name: str, value) -> float:
    """``value`` as a finite float, or :class:`InputError` naming ``name`` and the value.

    >>> finite_number("altitude", "12.5")
    12.5
    """
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(f):
        raise InputError(f"{name} must be finite, got {value!r}")
    return f


_AXES = {2: "(x, y)", 3: "(x, y, z)"}


def finite_vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite float64 vector of ``size`` coordinates in metres, or :class:`InputError`."""
    what = f"{size} numbers {_AXES.get(size, '')} in metres".replace("  ", " ")
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be {what}, got {value!r}") from None
    if v.shape != (size,):
        raise InputError(f"{name} must be {what}, got shape {v.shape}: {value!r}")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be finite, got {v.tolist()}")
    return v
