"""The exact posterior of one cell: a Beta mixture from a prior and a trial history (docs/belief.md).

Trial n + 1 (after n trials with S_n successes) succeeds with probability

    (1 - t) (f + (d - f) K) + t S_n / n            (the first trial: f + (d - f) K)

with t the GBD dependence, d the hit rate and f the false-alarm rate of that trial. Each trial
multiplies the likelihood by ``e0 (1 - K) + e1 K``, so the likelihood is a polynomial of degree N held
in Bernstein form ``sum_m b_m K^m (1 - K)^(N - m)`` with b_m >= 0, and the posterior is exactly

    sum_m w_m Beta(a0 + m, b0 + N - m),     w_m proportional to b_m B(a0 + m, b0 + N - m).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import special

from landsite.belief.beta import check_kappa, check_shape_params
from landsite.errors import InputError
from landsite.validate import check_sensor


class BetaMixture:
    """A finite mixture of Beta distributions ``sum_m w_m Beta(alphas[m], betas[m])``.

    Parameters
    ----------
    weights : array_like, shape (M,)
        Component weights, >= 0, summing to 1 (within 1e-9).
    alphas, betas : array_like, shape (M,)
        Component shape parameters, finite and > 0.

    Raises
    ------
    InputError
        On mismatched lengths, a negative / non-finite weight, weights not summing to 1, or a bad
        shape parameter.

    >>> mix = BetaMixture([0.5, 0.5], [1.0, 2.0], [2.0, 1.0])
    >>> round(mix.mean(), 12), round(mix.exceedance(0.5), 12)
    (0.5, 0.5)
    """

    __slots__ = ("_alphas", "_betas", "_weights")

    def __init__(self, weights, alphas, betas) -> None:
        w = np.array(weights, dtype=np.float64, ndmin=1)
        a, b = check_shape_params(np.array(alphas, dtype=np.float64, ndmin=1),
                                  np.array(betas, dtype=np.float64, ndmin=1),
                                  names=("alphas", "betas"))
        if w.ndim != 1 or w.size == 0 or a.shape != w.shape or b.shape != w.shape:
            raise InputError(
                f"weights, alphas and betas must be non-empty 1-D arrays of one length; "
                f"got shapes {w.shape}, {a.shape}, {b.shape}"
            )
        bad = ~(np.isfinite(w) & (w >= 0))
        if np.any(bad):
            raise InputError(f"mixture weights must be finite and >= 0; got {w[bad][0].item()!r}")
        total = float(w.sum())
        if abs(total - 1.0) > 1e-9:
            raise InputError(f"mixture weights must sum to 1; they sum to {total!r}")
        for arr in (w, a, b):
            arr.flags.writeable = False
        self._weights, self._alphas, self._betas = w, a, b

    @property
    def weights(self) -> np.ndarray:
        """Component weights, shape (M,), read-only."""
        return self._weights

    @property
    def alphas(self) -> np.ndarray:
        """Component alpha parameters, shape (M,), read-only."""
        return self._alphas

    @property
    def betas(self) -> np.ndarray:
        """Component beta parameters, shape (M,), read-only."""
        return self._betas

    def __len__(self) -> int:
        return self._weights.size

    def __repr__(self) -> str:
        return (f"BetaMixture(weights={self._weights.tolist()}, alphas={self._alphas.tolist()}, "
                f"betas={self._betas.tolist()})")

    def exceedance(self, kappa):
        """Pr(K > kappa) = sum_m w_m I_{1-kappa}(betas[m], alphas[m]).

        Parameters
        ----------
        kappa : float or array_like
            Threshold(s) in the open interval (0, 1).

        Returns
        -------
        float or numpy.ndarray
            Same shape as ``kappa``.
        """
        k = check_kappa(kappa)
        live = self._weights > 0
        w, a, b = self._weights[live], self._alphas[live], self._betas[live]
        out = special.betainc(b, a, 1.0 - k[..., None]) @ w
        return float(out) if k.ndim == 0 else out

    def mean(self) -> float:
        """E[K] = sum_m w_m alphas[m] / (alphas[m] + betas[m])."""
        return float(self._weights @ (self._alphas / (self._alphas + self._betas)))

    def pdf(self, k):
        """Density at ``k`` (0 outside [0, 1]), vectorised over ``k``.

        Parameters
        ----------
        k : float or array_like
            Points; NaN is rejected.

        Returns
        -------
        float or numpy.ndarray
            Same shape as ``k``; may be ``inf`` at 0 or 1 when a component has alpha or beta < 1.
        """
        x = np.asarray(k, dtype=np.float64)
        if np.any(np.isnan(x)):
            raise InputError("pdf: k must not be NaN")
        live = self._weights > 0
        w, a, b = self._weights[live], self._alphas[live], self._betas[live]
        inside = (x >= 0) & (x <= 1)
        xi = np.where(inside, x, 0.5)[..., None]
        with np.errstate(divide="ignore", over="ignore"):
            log_pdf = special.xlogy(a - 1, xi) + special.xlog1py(b - 1, -xi) - special.betaln(a, b)
            dens = np.exp(log_pdf) @ w
        out = np.where(inside, dens, 0.0)
        return float(out) if x.ndim == 0 else out


def _per_trial(value, n: int, name: str) -> np.ndarray:
    """``value`` (a float or one per trial) as a float64 array of length ``n``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a float or one float per outcome; got {value!r}") from exc
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"{name} must be a float or one value per outcome ({n}); got shape {arr.shape}")
    return arr


def check_outcomes(outcomes) -> np.ndarray:
    """Return trial outcomes as an int8 array of 0/1, or raise naming the first bad value."""
    arr = np.asarray(outcomes)
    if not (arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.integer)
            or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(f"outcomes must be 0/1 numbers; got dtype {arr.dtype}")
    bad = (arr != 0) & (arr != 1)
    if np.any(bad):
        raise InputError(f"outcomes must each be 0 or 1; got {arr[bad].flat[0].item()!r}")
    return arr.astype(np.int8)


def trial_factors(outcomes: np.ndarray, theta: np.ndarray, hit: np.ndarray,
                  false_alarm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The factors (e0, e1) of each trial's likelihood e0 (1 - K) + e1 K, shape (N,) each.

    ``s0 = (1 - t) f + t S_n / n`` and ``s1 = (1 - t) d + t S_n / n`` (t = 0, S_n / n = 0 for the first
    trial); a success gives (s0, s1), a failure (1 - s0, 1 - s1).
    """
    n = outcomes.size
    before = np.concatenate(([0], np.cumsum(outcomes[:-1], dtype=np.int64))) if n else np.zeros(0)
    counts = np.arange(n)
    rate = np.divide(before, counts, out=np.zeros(n), where=counts > 0)
    t = np.where(counts > 0, theta, 0.0)
    s0 = (1 - t) * false_alarm + t * rate
    s1 = (1 - t) * hit + t * rate
    success = outcomes == 1
    return np.where(success, s0, 1 - s0), np.where(success, s1, 1 - s1)


def posterior(alpha: float, beta: float, outcomes: Sequence[int], theta=0.0, hit=1.0,
              false_alarm=0.0) -> BetaMixture:
    """Exact posterior of K after the trials ``outcomes`` from the prior Beta(alpha, beta).

    Parameters
    ----------
    alpha, beta : float
        Prior shape parameters, finite and > 0.
    outcomes : sequence of int, shape (N,)
        Trial outcomes 0/1, oldest first (N may be 0: the prior itself).
    theta : float or sequence of float, shape (N,)
        GBD dependence of each trial, in [0, 1) (``theta[0]`` is unused: the first trial has none).
    hit, false_alarm : float or sequence of float, shape (N,)
        Hit rate d and false-alarm rate f of each trial, 0 <= f < d <= 1.

    Returns
    -------
    BetaMixture
        N + 1 components ``Beta(alpha + m, beta + (N - m))``, m = 0..N. With theta = 0, hit = 1 and
        false_alarm = 0 every weight is 0 except that of m = S (the successes), which is exactly 1:
        the conjugate update Beta(alpha + S, beta + N - S).

    Raises
    ------
    InputError
        On a bad prior, an outcome other than 0/1, or a sensor parameter out of range.

    >>> mix = posterior(2.0, 3.0, [1, 0, 1])
    >>> mix.weights.tolist(), float(mix.alphas[2]), float(mix.betas[2])
    ([0.0, 0.0, 1.0, 0.0], 4.0, 4.0)
    """
    a0, b0 = (float(v) for v in check_shape_params(alpha, beta))
    h = check_outcomes(outcomes)
    if h.ndim != 1:
        raise InputError(f"outcomes must be a 1-D sequence; got shape {h.shape}")
    n = h.size
    t, d, f = (_per_trial(v, n, name) for v, name in
               ((theta, "theta"), (hit, "hit"), (false_alarm, "false_alarm")))
    check_sensor(t, d, f)
    e0, e1 = trial_factors(h, t, d, f)
    with np.errstate(divide="ignore"):
        log_e0, log_e1 = np.log(e0), np.log(e1)
    # Bernstein coefficients in log space: b'_m = e0 b_m + e1 b_{m-1}.
    log_b = np.zeros(1)
    for k in range(n):
        new = np.full(k + 2, -np.inf)
        new[: k + 1] = log_b + log_e0[k]
        new[1:] = np.logaddexp(new[1:], log_b + log_e1[k])
        log_b = new
    m = np.arange(n + 1)
    alphas = a0 + m
    betas = b0 + (n - m)
    log_w = log_b + special.betaln(alphas, betas)
    log_w -= special.logsumexp(log_w)
    w = np.exp(log_w)
    return BetaMixture(w / w.sum(), alphas, betas)
