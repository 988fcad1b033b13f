"""Plain Beta(a, b) beliefs: validation, mean and exceedance Pr(K > kappa), vectorised; and a compiled
scalar regularised incomplete beta for the belief grid's kernels."""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy import special

from landsite.errors import InputError

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
# Stirling series lgamma(z) - ((z - 1/2) log z - z + log(2 pi) / 2) = sum_k c_k z^(1 - 2k), c_k =
# B_2k / (2k (2k - 1)); for z >= 10 the first omitted term is below 2e-18.
_STIRLING = (1 / 12, -1 / 360, 1 / 1260, -1 / 1680, 1 / 1188, -691 / 360360, 1 / 156, -3617 / 122400)
_CF_TOL = 1e-15  # relative change of the continued fraction's convergent at which it has converged
_CF_MAX_PAIRS = 5000  # enough for shape parameters up to about 1e9
_RESCALE = 2.0**500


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

    Computed as the regularised incomplete beta ``I_{1-kappa}(beta, alpha)`` (docs/belief.md, Exceedance),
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


@numba.njit(cache=True, nogil=True)
def _stirling_rest(z):  # pragma: no cover - compiled
    """lgamma(z) - ((z - 1/2) log z - z + log(2 pi) / 2) for z > 0, to about 1e-15 absolute."""
    if z < 10.0:
        return math.lgamma(z) - (z - 0.5) * math.log(z) + z - _HALF_LOG_2PI
    r = 1.0 / (z * z)
    s = 0.0
    for k in range(len(_STIRLING) - 1, -1, -1):
        s = s * r + _STIRLING[k]
    return s / z


@numba.njit(cache=True, nogil=True)
def log_beta_front(p, q, x, y):  # pragma: no cover - compiled
    """log(x^p y^q / B(p, q)), y = 1 - x, accurate also for large p, q (scalars, compiled).

    Written as ``p log(x / x0) + q log(y / y0) + log(p q / (2 pi (p + q))) / 2`` plus Stirling remainders,
    with x0 = p / (p + q), so that no lgamma of a large argument is subtracted from another.

    Parameters
    ----------
    p, q : float
        Shape parameters, > 0.
    x, y : float
        The point in (0, 1) and 1 - x (passed separately so that either may be tiny).
    """
    s = p + q
    lam = p * y - q * x  # (p + q)(x0 - x)
    lp = p * math.log1p(-lam / p) if abs(lam) < 0.5 * p else p * math.log(x * s / p)
    lq = q * math.log1p(lam / q) if abs(lam) < 0.5 * q else q * math.log(y * s / q)
    return (lp + lq + 0.5 * math.log(p * q / s) - _HALF_LOG_2PI
            - _stirling_rest(p) - _stirling_rest(q) + _stirling_rest(s))


@numba.njit(cache=True, nogil=True)
def betainc(p, q, x, y, log_front):  # pragma: no cover - compiled
    """Regularised incomplete beta I_x(p, q) (scalars, compiled).

    The continued fraction ``x^p y^q / B(p, q) / (p + a_1 / (p + 1 + a_2 / (p + 2 + ...)))`` with
    a_(2j+1) = -(p + j)(p + q + j) x and a_2j = j (q - j) x, evaluated by the forward recurrence of its
    convergents on the side where it converges fast (x < (p + 1) / (p + q + 2)); on the other side
    I_x(p, q) = 1 - I_y(q, p), whose front factor is the same. Against mpmath, for p, q in [0.5, 60]:
    relative error below 2e-14 where I > 1e-10 and 4e-13 down to 1e-300 (the front factor's logarithm
    is large there), absolute below 3e-15; 6e-13 at p, q ~ 1e6. Steps (pairs of terms): at most ~40
    for p, q <= 60, ~4000 at 1e9.

    Parameters
    ----------
    p, q : float
        Shape parameters, > 0.
    x, y : float
        The point in (0, 1) and y = 1 - x.
    log_front : float
        ``log_beta_front(p, q, x, y)``.

    >>> round(betainc(2.0, 3.0, 0.4, 0.6, log_beta_front(2.0, 3.0, 0.4, 0.6)), 12)  # x^2 (1 + 2y + 3y^2)
    0.5248
    """
    flip = x * (p + q + 2.0) >= p + 1.0
    a, b, z = (q, p, y) if flip else (p, q, x)
    # h = den / num -> 1 / (a + a_1 / (a + 1 + ...)), the convergents num / den starting from
    # num_-1 = 1, den_-1 = 0, num_0 = a, den_0 = 1
    num_prev, num, den_prev, den = 1.0, a, 0.0, 1.0
    h = 1.0 / a
    for j in range(_CF_MAX_PAIRS):
        c = -(a + j) * (a + b + j) * z
        d = a + (2 * j + 1)
        num_prev, num = num, d * num + c * num_prev
        den_prev, den = den, d * den + c * den_prev
        c = (j + 1) * (b - (j + 1)) * z
        d = a + (2 * j + 2)
        num_prev, num = num, d * num + c * num_prev
        den_prev, den = den, d * den + c * den_prev
        if abs(num) > _RESCALE:  # keep the terms finite (exact: a power of two)
            num_prev, num, den_prev, den = (num_prev / _RESCALE, num / _RESCALE, den_prev / _RESCALE,
                                            den / _RESCALE)
        last = h
        h = den / num
        if abs(h - last) <= _CF_TOL * h:
            break
    part = math.exp(log_front) * h
    return 1.0 - part if flip else part
