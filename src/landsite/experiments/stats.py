"""Small exact statistics for the evaluation: Clopper-Pearson intervals of a rate, and the tests of
a declared probability.

The evaluation reports rates of rare events (an unsafe touchdown, a false accept) from a few hundred
missions, where the normal approximation fails; the Clopper-Pearson interval inverts the binomial
tail exactly (through the beta quantile), so it is conservative for every n.

Whether the declared probabilities can be believed is tested over every declaration, not bin by
bin (a bin of a few dozen landings, all safe, cannot fail any check): :func:`declared_risk_test`,
one-sided and exact (the number of unsafe touchdowns against the Poisson-binomial distribution of
the declared risks), and :func:`spiegelhalter`, two-sided (calibration in either direction). Each
states its power at the number of declarations it had: the chance it would have rejected had every
true risk been 2 or 3 times the declared one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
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


def poisson_binomial_pmf(ps) -> np.ndarray:
    """Pr(K = k), k = 0..n, for K the number of events among independent trials with event
    probabilities ``ps`` (n,) (the Poisson-binomial distribution), exactly by convolution.

    >>> poisson_binomial_pmf([0.5, 0.5]).round(4).tolist()
    [0.25, 0.5, 0.25]
    """
    p = _probabilities(ps)
    pmf = np.zeros(p.size + 1)
    pmf[0] = 1.0
    for n, q in enumerate(p, start=1):  # after n trials, pmf[:n + 1] holds Pr(K = 0..n)
        pmf[1:n + 1] = pmf[1:n + 1] * (1.0 - q) + pmf[:n] * q
        pmf[0] *= 1.0 - q
    return pmf


def _declarations(risks, unsafe) -> tuple[np.ndarray, np.ndarray]:
    """Declared risks (n,) float64 in [0, 1] and their outcomes (n,) bool, checked to pair up."""
    r = _probabilities(risks)
    y = np.asarray(unsafe, dtype=bool).ravel()
    if y.shape != r.shape:
        raise InputError(f"{r.size} declared risks but {y.size} outcomes: one of each per declaration")
    return r, y


def _tail(ps) -> np.ndarray:
    """Pr(K >= k), k = 0..n, of the Poisson-binomial of event probabilities ``ps``."""
    return np.cumsum(poisson_binomial_pmf(ps)[::-1])[::-1]


def _probabilities(ps) -> np.ndarray:
    p = np.asarray(ps, dtype=np.float64).ravel()
    bad = ~((p >= 0.0) & (p <= 1.0))  # NaN too
    if bad.any():
        raise InputError(f"event probabilities must be in [0, 1], got {float(p[bad][0])!r}")
    return p


@dataclass(frozen=True)
class RiskTest:
    """The one-sided test that a strategy's declarations are not riskier than they said.

    H0: declaration i ends in an unsafe touchdown with probability at most its declared risk r_i
    (1 - its declared probability). The statistic is the number of unsafe touchdowns K; under the
    boundary of H0 it is Poisson-binomial in the r_i, and ``p_value`` = Pr(K >= unsafe). ``power``
    is the chance the test rejects at ``alpha`` when every true risk is ``m`` x its declared one,
    for each multiplier m.
    """

    declarations: int
    unsafe: int
    mean_risk: float
    p_value: float
    critical: int
    alpha: float
    power: dict[float, float]

    @property
    def rejected(self) -> bool:
        """The declarations were riskier than declared (at level ``alpha``)."""
        return self.p_value <= self.alpha


def declared_risk_test(risks, unsafe, alpha: float = 0.05, multipliers=(2.0, 3.0)) -> RiskTest:
    """:class:`RiskTest` of declarations with declared risks ``risks`` (n,) and outcomes ``unsafe``
    (n,) bool (the touchdown was not truly safe)."""
    r, y = _declarations(risks, unsafe)
    if not 0.0 < alpha < 1.0:
        raise InputError(f"alpha must be in (0, 1), got {alpha!r}")
    sf = _tail(r)
    sf[0] = 1.0
    k = int(y.sum())
    critical = int(np.argmax(sf <= alpha)) if (sf <= alpha).any() else r.size + 1
    power = {}
    for m in multipliers:
        alt = _tail(np.minimum(r * float(m), 1.0))
        power[float(m)] = float(alt[critical]) if critical <= r.size else 0.0
    return RiskTest(int(r.size), k, float(r.mean()) if r.size else math.nan, float(min(sf[k], 1.0)),
                    critical, float(alpha), power)


@dataclass(frozen=True)
class Spiegelhalter:
    """Spiegelhalter's calibration statistic over every declaration, two-sided.

    Z = sum (y_i - r_i)(1 - 2 r_i) / sqrt(sum (1 - 2 r_i)^2 r_i (1 - r_i)), y_i = 1 for an unsafe
    touchdown and r_i its declared risk: 0 in expectation when the risks are calibrated, negative when
    they overstate the risk, positive when they understate it. Rare events make its normal
    approximation poor, so ``p_value`` is Pr(|Z| >= |z|) over ``draws`` outcomes drawn from the
    declared risks themselves (seeded, so the same declarations give the same number); ``power`` as
    in :class:`RiskTest`, against the same draws' critical |Z|.
    """

    declarations: int
    z: float
    p_value: float
    alpha: float
    power: dict[float, float]


def spiegelhalter(risks, unsafe, alpha: float = 0.05, multipliers=(2.0, 3.0), draws: int = 20_000,
                  seed: int = 0) -> Spiegelhalter:
    """:class:`Spiegelhalter` of declarations with declared risks ``risks`` (n,) and outcomes
    ``unsafe`` (n,) bool."""
    r, y = _declarations(risks, unsafe)
    w = 1.0 - 2.0 * r
    scale = math.sqrt(float(np.sum(w * w * r * (1.0 - r))))
    if not 0.0 < alpha < 1.0 or draws < 1:
        raise InputError(f"alpha must be in (0, 1) and draws >= 1, got {alpha!r} and {draws!r}")
    if scale == 0.0:  # no declaration, or every declared risk 0 or 1: nothing to test
        return Spiegelhalter(int(r.size), math.nan, math.nan, float(alpha),
                             {float(m): math.nan for m in multipliers})

    rng = np.random.default_rng(seed)

    def drawn(p: np.ndarray) -> np.ndarray:  # |Z| of ``draws`` outcomes drawn with risks p, in chunks
        rows = max(1, _DRAW_CELLS // max(r.size, 1))
        return np.concatenate([np.abs(((rng.random((min(rows, draws - a), r.size)) < p) - r) @ w / scale)
                               for a in range(0, draws, rows)])

    z = float((y - r) @ w / scale)
    null = drawn(r)
    critical = float(np.quantile(null, 1.0 - alpha))
    power = {float(m): float(np.mean(drawn(np.minimum(r * float(m), 1.0)) > critical)) for m in multipliers}
    return Spiegelhalter(int(r.size), z, float(np.mean(null >= abs(z))), float(alpha), power)


#: Outcomes drawn at once by :func:`spiegelhalter` (bounds its memory: 8 bytes each).
_DRAW_CELLS = 4_000_000
