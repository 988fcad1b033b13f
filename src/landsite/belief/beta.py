"""Plain Beta(a, b) beliefs: validation, mean and exceedance Pr(K > kappa), vectorised."""

from __future__ import annotations

import numpy as np
from scipy import special

from landsite.errors import InputError


def check_shape_params(alpha, beta, *, names: tuple[str, str] = ("alpha", "beta")):
    """Return ``alpha``, ``beta`` as float64 arrays, or raise if any is not a finite positive number.

    Parameters
    ----------
    alpha, beta : array_like
        Beta shape parameters (broadcastable to a common shape).
    names : tuple of str
        Names used in the error message.

    Raises
    ------
    InputError
        If a value is NaN, infinite or <= 0, or the two do not broadcast.
    """
    out = []
    for value, name in zip((alpha, beta), names, strict=True):
        arr = np.asarray(value, dtype=np.float64)
        bad = ~(np.isfinite(arr) & (arr > 0))
        if np.any(bad):
            first = arr[bad].flat[0].item() if arr.ndim else arr.item()
            raise InputError(
                f"{name} must be finite and > 0; got {first!r} ({int(np.count_nonzero(bad))} bad value(s))"
            )
        out.append(arr)
    try:
        np.broadcast_shapes(out[0].shape, out[1].shape)
    except ValueError as exc:
        raise InputError(
            f"{names[0]} shape {out[0].shape} and {names[1]} shape {out[1].shape} do not broadcast"
        ) from exc
    return out[0], out[1]


def check_kappa(kappa) -> np.ndarray:
    """Return ``kappa`` as a float64 array, or raise if any value lies outside the open interval (0, 1).

    Raises
    ------
    InputError
        If a value is NaN or outside (0, 1).
    """
    arr = np.asarray(kappa, dtype=np.float64)
    bad = ~((arr > 0) & (arr < 1))
    if np.any(bad):
        first = arr[bad].flat[0].item() if arr.ndim else arr.item()
        raise InputError(f"kappa must lie in the open interval (0, 1); got {first!r}")
    return arr


def exceedance(alpha, beta, kappa):
    """Pr(K > kappa) for K ~ Beta(alpha, beta), elementwise with broadcasting.

    Computed as the regularised incomplete beta ``I_{1-kappa}(beta, alpha)`` (DESIGN.md, eq. 6),
    which is accurate in the upper tail.

    Parameters
    ----------
    alpha, beta : array_like
        Shape parameters, finite and > 0.
    kappa : array_like
        Fitness threshold(s) in the open interval (0, 1).

    Returns
    -------
    numpy.ndarray or float
        Broadcast shape of the inputs; a Python float when all inputs are scalars.

    Raises
    ------
    InputError
        On a non-positive or non-finite shape parameter, or kappa outside (0, 1).

    >>> round(exceedance(1.0, 1.0, 0.25), 12)
    0.75
    """
    a, b = check_shape_params(alpha, beta)
    k = check_kappa(kappa)
    out = special.betainc(b, a, 1.0 - k)
    return out.item() if np.ndim(out) == 0 else out


def mean(alpha, beta):
    """Mean alpha / (alpha + beta) of Beta(alpha, beta), elementwise with broadcasting.

    >>> mean(2.0, 6.0)
    0.25
    """
    a, b = check_shape_params(alpha, beta)
    out = a / (a + b)
    return out.item() if np.ndim(out) == 0 else out
