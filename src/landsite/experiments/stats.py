"""Small exact statistics for the evaluation: Clopper-Pearson intervals of a rate.

The evaluation reports rates of rare events (an unsafe touchdown, a false accept) from a few hundred
missions, where the normal approximation fails; the Clopper-Pearson interval inverts the binomial
tail exactly (through the beta quantile), so it is conservative for every n.
"""

from __future__ import annotations

import math

from scipy import stats

from landsite.errors import InputError


def _check(k: int, n: int) -> None:
    for name, v in (("k", k), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise InputError(f"{name} must be an integer >= 0, got {v!r}")
    if k > n:
        raise InputError(f"k = {k} events out of n = {n} trials: k must be <= n")


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided upper ``confidence`` bound on a rate with ``k`` events in ``n`` trials.

    The rate p with Pr(Binomial(n, p) <= k) = 1 - confidence: ``beta.ppf(confidence, k + 1, n - k)``
    (1 when k = n; NaN when n = 0). With no event in n trials it is 1 - (1 - confidence)^(1/n),
    about 3 / n at 95% (the rule of three).

    >>> round(clopper_pearson_upper(0, 100), 4)
    0.0295
    >>> round(clopper_pearson_upper(3, 100), 4)
    0.0757
    """
    _check(k, n)
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1), got {confidence!r}")
    if n == 0:
        return math.nan
    if k == n:
        return 1.0
    return float(stats.beta.ppf(confidence, k + 1, n - k))


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided ``confidence`` interval (lower, upper) on a rate with ``k`` events in ``n`` trials.

    >>> [round(v, 4) for v in clopper_pearson(5, 10)]
    [0.1871, 0.8129]
    """
    _check(k, n)
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1), got {confidence!r}")
    if n == 0:
        return math.nan, math.nan
    a = (1.0 - confidence) / 2.0
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi
