"""The sensor model and the priors, fitted by maximum likelihood to calibration trials.

What is fitted (docs/calibration.md gives the reasoning):

* **the truth is binary**: a cell's surface is safe (landable, no transient, flat) or not;
* **the prior** of a cell of prior label L is Pr(safe) = pi_L. Across cities the share of a label's
  cells that are safe varies (the operator's map is outdated by different amounts); a beta-binomial
  fit over the cities, Beta(a_L, b_L) with mean pi_L, measures that (:func:`fit_priors`);
* **the sensor**: a cell's trials, one per level in descending altitude, follow the GBD of docs/belief.md
  with the level's hit rate d = Pr(success | safe), false-alarm rate f = Pr(success | unsafe) and
  dependence t: given the truth, the (n + 1)-th trial succeeds with probability
  (1 - t) r + t S_n / n, r = d for a safe cell and f for an unsafe one (:func:`fit_sensor`). The
  rates can differ by prior-label group (pavement, grass); :func:`likelihood_ratio_test` says
  whether that is worth its parameters.

With the truth observed, the likelihood of a cell is pi_L L1(H) or (1 - pi_L) L0(H), where L1 and L0
are the products of the GBD factors of its trials given a safe and an unsafe cell
(:func:`class_likelihoods`); the two parts are maximised apart, the sensor's with L-BFGS-B over
logits (of d, of f / d so that f < d, of t / 0.98), with 95% Wald intervals from the numerical
Hessian. The posterior that a cell is safe is then

    Pr(safe | H) = pi L1 / (pi L1 + (1 - pi) L0),

and this is exactly the paper's Pr(K > kappa | H) for a Beta(pi s, (1 - pi) s) prior in the limit
s -> 0 (a fitness that is 0 or 1), which is how the mission's belief grid carries it
(:func:`beta_prior`). :func:`simulate` draws histories from known parameters (parameter recovery).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, special, stats

from landsite.errors import InputError
from landsite.labels import BY_ID, BY_NAME

#: Largest GBD dependence fitted (theta must stay below 1).
THETA_MAX = 0.98
#: Concentration s of the belief grid's Beta(pi s, (1 - pi) s) prior: the two-point limit, within
#: about 1e-5 of the exact posterior (tests/test_calibration.py checks it).
PRIOR_CONCENTRATION = 1e-4
#: Fewest trials on safe and on unsafe cells a group needs at a level to be fitted there.
MIN_TRIALS = 20


@dataclass(frozen=True)
class Histories:
    """Trial histories of cells, as distinct patterns with counts.

    Attributes
    ----------
    labels : (P,) int
        Prior label id of each pattern.
    outcomes : (P, L) int8
        Trial outcome at each level (1 success, 0 failure, -1 no trial), levels in descending altitude.
    safe, unsafe : (P,) int64
        Cells of the pattern whose surface was truly safe / not.
    altitudes : tuple of float
        The levels (m).
    """

    labels: np.ndarray
    outcomes: np.ndarray
    safe: np.ndarray
    unsafe: np.ndarray
    altitudes: tuple[float, ...]

    @classmethod
    def from_cells(cls, labels, outcomes, truth, altitudes) -> Histories:
        """Group per-cell data ((n,) labels, (n, L) outcomes, (n,) bool truth) into patterns."""
        labels = np.asarray(labels, dtype=np.int64)
        outcomes = np.asarray(outcomes, dtype=np.int8)
        truth = np.asarray(truth, dtype=bool)
        if outcomes.ndim != 2 or outcomes.shape[0] != labels.size or truth.shape != labels.shape:
            raise InputError(f"cell histories need (n,) labels, (n, L) outcomes and (n,) truth; got "
                             f"{labels.shape}, {outcomes.shape}, {truth.shape}")
        if outcomes.shape[1] != len(altitudes):
            raise InputError(f"{outcomes.shape[1]} levels of outcomes but {len(altitudes)} altitudes")
        key = np.column_stack([labels, outcomes.astype(np.int64)])
        uniq, inverse = np.unique(key, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        safe = np.bincount(inverse, weights=truth, minlength=len(uniq)).astype(np.int64)
        total = np.bincount(inverse, minlength=len(uniq)).astype(np.int64)
        return cls(uniq[:, 0], uniq[:, 1:].astype(np.int8), safe, total - safe,
                   tuple(float(a) for a in altitudes))

    @property
    def cells(self) -> int:
        """Number of cells."""
        return int(self.safe.sum() + self.unsafe.sum())

    def select(self, mask: np.ndarray) -> Histories:
        """The patterns where ``mask`` (P,) is True."""
        return Histories(self.labels[mask], self.outcomes[mask], self.safe[mask], self.unsafe[mask],
                         self.altitudes)


def class_likelihoods(outcomes: np.ndarray, hit: np.ndarray, false_alarm: np.ndarray, theta: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """log L1 and log L0 of each history: the GBD likelihood of its trials given a safe / unsafe cell.

    Parameters
    ----------
    outcomes : (P, L) int8
        1 / 0 / -1 (no trial) per level, levels in the order they were flown.
    hit, false_alarm, theta : (P, L) float
        Each pattern's sensor model at each level.

    Returns
    -------
    (P,) float64 each.
    """
    p, levels = outcomes.shape
    log1 = np.zeros(p)
    log0 = np.zeros(p)
    n = np.zeros(p)
    s = np.zeros(p)
    with np.errstate(divide="ignore"):
        for lv in range(levels):
            o = outcomes[:, lv]
            seen = o >= 0
            win = o == 1
            rate = np.divide(s, n, out=np.zeros(p), where=n > 0)
            t = np.where(n > 0, theta[:, lv], 0.0)
            s1 = (1.0 - t) * hit[:, lv] + t * rate
            s0 = (1.0 - t) * false_alarm[:, lv] + t * rate
            log1 += np.where(seen, np.log(np.where(win, s1, 1.0 - s1)), 0.0)
            log0 += np.where(seen, np.log(np.where(win, s0, 1.0 - s0)), 0.0)
            n += seen
            s += win
    return log1, log0


@dataclass
class SensorFit:
    """A fitted sensor model and priors, with 95% intervals.

    Attributes
    ----------
    altitudes : tuple of float
    groups : dict of str -> tuple of str
        Label names of each sensor group (one group, "all", when pooled).
    hit, false_alarm, theta : dict of str -> (L,) float
        Per group, per level (theta of the first level is unused: no trial comes before it).
    hit_ci, false_alarm_ci, theta_ci : dict of str -> (L, 2) float
    trials : dict of str -> (L, 2) int
        Trials on safe and on unsafe cells per group and level.
    prior_safe : dict of str -> float
        pi_L: the share of a label's cells that are safe.
    prior_safe_ci : dict of str -> (lo, hi)
        Two-sided 95% Clopper-Pearson interval of pi_L.
    prior_cells : dict of str -> (safe, total)
    loglik : float
        Log-likelihood of the sensor part.
    parameters : int
        Free sensor parameters.
    """

    altitudes: tuple[float, ...]
    groups: dict[str, tuple[str, ...]]
    hit: dict[str, np.ndarray]
    false_alarm: dict[str, np.ndarray]
    theta: dict[str, np.ndarray]
    loglik: float
    parameters: int
    trials: dict[str, np.ndarray] = field(default_factory=dict)
    hit_ci: dict[str, np.ndarray] = field(default_factory=dict)
    false_alarm_ci: dict[str, np.ndarray] = field(default_factory=dict)
    theta_ci: dict[str, np.ndarray] = field(default_factory=dict)
    prior_safe: dict[str, float] = field(default_factory=dict)
    prior_safe_ci: dict[str, tuple[float, float]] = field(default_factory=dict)
    prior_cells: dict[str, tuple[int, int]] = field(default_factory=dict)

    def group_of(self, label: str) -> str:
        """The sensor group of a label name."""
        for g, names in self.groups.items():
            if label in names:
                return g
        raise InputError(f"label {label!r} is in no sensor group of this fit ({', '.join(self.groups)})")

    def posterior_safe(self, h: Histories) -> np.ndarray:
        """Pr(safe | trials) of each pattern of ``h`` (its labels must have a prior here)."""
        names = [BY_ID[int(i)].name for i in h.labels]
        missing = sorted(set(names) - set(self.prior_safe))
        if missing:
            raise InputError(f"no prior for label(s) {', '.join(missing)} in this fit")
        d, f, t = self.rates_of(names)
        log1, log0 = class_likelihoods(h.outcomes, d, f, t)
        pi = np.array([self.prior_safe[nm] for nm in names])
        with np.errstate(divide="ignore"):
            logit = np.log(pi) - np.log1p(-pi) + log1 - log0
        return special.expit(logit)

    def rates_of(self, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hit, false_alarm, theta), each (len(names), L), of cells with these prior label names."""
        gs = [self.group_of(nm) for nm in names]
        return (np.array([self.hit[g] for g in gs]), np.array([self.false_alarm[g] for g in gs]),
                np.array([self.theta[g] for g in gs]))


def beta_prior(pi: float, concentration: float = PRIOR_CONCENTRATION) -> tuple[float, float]:
    """The belief grid's Beta(alpha, beta) for a prior Pr(safe) = ``pi``: (pi s, (1 - pi) s).

    >>> [round(v, 9) for v in beta_prior(0.25, 1e-4)]
    [2.5e-05, 7.5e-05]
    """
    if not 0.0 < pi < 1.0:
        raise InputError(f"a prior Pr(safe) must be in (0, 1), got {pi!r}")
    return pi * concentration, (1.0 - pi) * concentration


def _unpack(x: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u = x.reshape(3, levels)
    d = special.expit(u[0])
    return d, d * special.expit(u[1]), THETA_MAX * special.expit(u[2])


def _pack(d, f, t) -> np.ndarray:
    def lg(v):
        return special.logit(np.clip(v, 1e-6, 1 - 1e-6))

    return np.concatenate([lg(d), lg(np.asarray(f) / np.asarray(d)), lg(np.asarray(t) / THETA_MAX)])


def _negloglik(x: np.ndarray, h: Histories) -> float:
    levels = h.outcomes.shape[1]
    d, f, t = _unpack(x, levels)
    p = h.outcomes.shape[0]
    shape = (p, levels)
    log1, log0 = class_likelihoods(h.outcomes, np.broadcast_to(d, shape), np.broadcast_to(f, shape),
                                   np.broadcast_to(t, shape))
    return -float(np.sum(h.safe * log1) + np.sum(h.unsafe * log0))


def _hessian(fun, x: np.ndarray, step: float = 1e-4) -> np.ndarray:
    """Central-difference Hessian of ``fun`` at ``x``."""
    k = x.size
    hess = np.empty((k, k))
    f0 = fun(x)
    eye = np.eye(k) * step
    for i in range(k):
        hess[i, i] = (fun(x + eye[i]) - 2.0 * f0 + fun(x - eye[i])) / step**2
        for j in range(i):
            v = (fun(x + eye[i] + eye[j]) - fun(x + eye[i] - eye[j]) - fun(x - eye[i] + eye[j])
                 + fun(x - eye[i] - eye[j])) / (4 * step**2)
            hess[i, j] = hess[j, i] = v
    return hess


def _fit_group(h: Histories, name: str, intervals: bool) -> dict:
    """Sensor parameters of one group's histories."""
    levels = h.outcomes.shape[1]
    seen = h.outcomes >= 0
    counts = np.column_stack([(h.safe[:, None] * seen).sum(axis=0), (h.unsafe[:, None] * seen).sum(axis=0)])
    for lv in range(levels):
        if counts[lv].min() < MIN_TRIALS:
            raise InputError(f"too few trials to fit sensor group {name!r} at level {lv + 1} "
                             f"({h.altitudes[lv]:g} m): {counts[lv, 0]} on safe and {counts[lv, 1]} on "
                             f"unsafe cells, at least {MIN_TRIALS} of each")
    win = h.outcomes == 1
    d0 = np.clip((h.safe[:, None] * win).sum(axis=0) / counts[:, 0], 0.05, 0.95)
    f0 = np.minimum(np.clip((h.unsafe[:, None] * win).sum(axis=0) / counts[:, 1], 0.01, 0.9), 0.9 * d0)
    x0 = _pack(d0, f0, np.full(levels, 0.2))
    res = optimize.minimize(_negloglik, x0, args=(h,), method="L-BFGS-B",
                            bounds=[(-15.0, 15.0)] * x0.size, options={"maxiter": 5000})
    d, f, t = _unpack(res.x, levels)
    out = {"hit": d, "false_alarm": f, "theta": t, "loglik": -float(res.fun), "trials": counts}
    if intervals:
        hess = _hessian(lambda v: _negloglik(v, h), res.x)
        free = np.ones(res.x.size, dtype=bool)
        free[2 * levels] = False  # theta of the first level: no trial comes before it
        cov = np.full(hess.shape, np.nan)
        cov[np.ix_(free, free)] = np.linalg.pinv(hess[np.ix_(free, free)])
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        z = stats.norm.ppf(0.975)
        lo, hi = res.x - z * se, res.x + z * se
        dlo, flo, tlo = lo.reshape(3, levels)
        dhi, fhi, thi = hi.reshape(3, levels)
        out["hit_ci"] = np.column_stack([special.expit(dlo), special.expit(dhi)])
        out["false_alarm_ci"] = np.column_stack([d * special.expit(flo), d * special.expit(fhi)])
        tci = np.column_stack([THETA_MAX * special.expit(tlo), THETA_MAX * special.expit(thi)])
        tci[0] = np.nan
        out["theta_ci"] = tci
    return out


def fit_sensor(h: Histories, groups: dict[str, tuple[str, ...]], *, intervals: bool = True) -> SensorFit:
    """Maximum-likelihood sensor model of the histories ``h``, per group, with priors pi_L.

    Parameters
    ----------
    h : Histories
    groups : dict of str -> tuple of label names
        Sensor groups; every label of ``h`` must be in one (one group: a pooled sensor).
    intervals : bool
        Also compute the 95% Wald intervals (a numerical Hessian).

    Raises
    ------
    InputError
        A label in no group, or a group with fewer than :data:`MIN_TRIALS` trials on safe or on
        unsafe cells at some level (the message names the group, the level and the counts).
    """
    names = np.array([BY_ID[int(i)].name for i in h.labels])
    for nm in sorted(set(names.tolist())):
        if not any(nm in g for g in groups.values()):
            raise InputError(f"label {nm!r} of the calibration cells is in no sensor group")
    out = SensorFit(h.altitudes, dict(groups), {}, {}, {}, 0.0, 0)
    for g, members in groups.items():
        part = _fit_group(h.select(np.isin(names, members)), g, intervals)
        out.hit[g], out.false_alarm[g], out.theta[g] = part["hit"], part["false_alarm"], part["theta"]
        out.trials[g] = part["trials"]
        out.loglik += part["loglik"]
        out.parameters += 3 * len(h.altitudes) - 1
        if intervals:
            out.hit_ci[g], out.false_alarm_ci[g] = part["hit_ci"], part["false_alarm_ci"]
            out.theta_ci[g] = part["theta_ci"]
    for nm in sorted(set(names.tolist()), key=lambda s: BY_NAME[s].id):
        sel = names == nm
        k, n = int(h.safe[sel].sum()), int(h.safe[sel].sum() + h.unsafe[sel].sum())
        out.prior_cells[nm] = (k, n)
        out.prior_safe[nm] = (k + 0.5) / (n + 1.0)  # Jeffreys: never exactly 0 or 1
        a = 0.025
        out.prior_safe_ci[nm] = (0.0 if k == 0 else float(stats.beta.ppf(a, k, n - k + 1)),
                                 1.0 if k == n else float(stats.beta.ppf(1 - a, k + 1, n - k)))
    return out


def fit_priors(safe: np.ndarray, total: np.ndarray) -> tuple[float, float]:
    """Beta(a, b) of a label's safe share across cities: the beta-binomial MLE of (k_c, n_c) counts.

    Its mean a / (a + b) is the label's prior Pr(safe); its spread is how differently outdated the
    operator's map is from city to city.
    """
    k = np.asarray(safe, dtype=np.float64)
    n = np.asarray(total, dtype=np.float64)
    if k.shape != n.shape or k.ndim != 1 or k.size < 2 or np.any(k > n) or np.any(n < 1):
        raise InputError(f"fit_priors needs >= 2 cities with 0 <= safe <= total, total >= 1; got {safe!r}, "
                         f"{total!r}")

    def nll(u):
        a, b = np.exp(u)
        return -float(np.sum(special.betaln(k + a, n - k + b) - special.betaln(a, b)))

    m = float(np.clip(k.sum() / n.sum(), 1e-3, 1 - 1e-3))
    res = optimize.minimize(nll, np.log([m * 10, (1 - m) * 10]), method="L-BFGS-B",
                            bounds=[(np.log(1e-3), np.log(1e5))] * 2)
    a, b = np.exp(res.x)
    return float(a), float(b)


def likelihood_ratio_test(pooled: SensorFit, grouped: SensorFit) -> tuple[float, int, float]:
    """(statistic, degrees of freedom, p-value) of the grouped sensor model against the pooled one."""
    stat = 2.0 * (grouped.loglik - pooled.loglik)
    df = grouped.parameters - pooled.parameters
    if df <= 0:
        raise InputError(f"the grouped fit has {grouped.parameters} parameters, the pooled "
                         f"{pooled.parameters}: it must have more")
    return stat, df, float(stats.chi2.sf(max(stat, 0.0), df))


def simulate(fitted: SensorFit, cells_per_label: dict[str, int], rng: np.random.Generator,
             observe: float = 1.0) -> Histories:
    """Draw cell histories from the model ``fitted`` (known parameters): the parameter-recovery test.

    Each cell is safe with its label's prior, and has a trial at each level with probability
    ``observe`` (then by the GBD given its truth, levels in order).
    """
    levels = len(fitted.altitudes)
    labels, outcomes, truth = [], [], []
    for nm, count in cells_per_label.items():
        g = fitted.group_of(nm)
        safe = rng.random(count) < fitted.prior_safe[nm]
        seen = rng.random((count, levels)) < observe
        o = np.full((count, levels), -1, dtype=np.int8)
        n = np.zeros(count)
        s = np.zeros(count)
        for lv in range(levels):
            t = np.where(n > 0, fitted.theta[g][lv], 0.0)
            rate = np.divide(s, n, out=np.zeros(count), where=n > 0)
            r = np.where(safe, fitted.hit[g][lv], fitted.false_alarm[g][lv])
            win = (rng.random(count) < (1 - t) * r + t * rate) & seen[:, lv]
            o[seen[:, lv], lv] = win[seen[:, lv]]
            n += seen[:, lv]
            s += win
        labels.append(np.full(count, BY_NAME[nm].id))
        outcomes.append(o)
        truth.append(safe)
    return Histories.from_cells(np.concatenate(labels), np.vstack(outcomes), np.concatenate(truth),
                                fitted.altitudes)


def success_by_level(h: Histories, fitted: SensorFit | None = None) -> dict[str, np.ndarray]:
    """Per label, the observed success frequency at each level (and, with ``fitted``, the model's:
    Pr(success at level n | the cell's earlier trials), averaged over the same cells).

    Returns label name -> (L, 3) array: observed, predicted (NaN without a fit), trials.
    """
    names = np.array([BY_ID[int(i)].name for i in h.labels])
    levels = h.outcomes.shape[1]
    out = {}
    pred_all = None if fitted is None else _predicted(h, fitted, names)
    for nm in sorted(set(names.tolist()), key=lambda s: BY_NAME[s].id):
        sel = names == nm
        w = (h.safe + h.unsafe)[sel][:, None] * (h.outcomes[sel] >= 0)
        obs = np.divide((w * (h.outcomes[sel] == 1)).sum(axis=0), w.sum(axis=0),
                        out=np.full(levels, np.nan), where=w.sum(axis=0) > 0)
        total = w.sum(axis=0)
        pred = np.full(levels, np.nan) if pred_all is None else np.divide(
            (w * pred_all[sel]).sum(axis=0), total, out=np.full(levels, np.nan), where=total > 0)
        out[nm] = np.column_stack([obs, pred, w.sum(axis=0)])
    return out


def success_given_truth(h: Histories, fitted: SensorFit) -> dict[str, np.ndarray]:
    """Per label, the success frequency at each level on truly safe and on unsafe cells, observed and
    as the model predicts it: Pr(success at level n | the cell's truth and earlier trials), which is
    hit (false alarm) blended with the earlier trials' success rate by theta. Unlike
    :func:`success_by_level` this tests the sensor model alone, whatever a city's share of safe cells.

    Returns label name -> (2, L, 3) array: [safe, unsafe] x level x (observed, predicted, trials).
    """
    names = np.array([BY_ID[int(i)].name for i in h.labels])
    levels = h.outcomes.shape[1]
    out = {}
    branch = [_predicted(h, fitted, names, truth) for truth in (True, False)]
    for nm in sorted(set(names.tolist()), key=lambda s: BY_NAME[s].id):
        sel = names == nm
        rows = []
        for weight, pred in zip((h.safe, h.unsafe), branch, strict=True):
            w = weight[sel][:, None] * (h.outcomes[sel] >= 0)
            total = w.sum(axis=0)
            ratio = {"out": np.full(levels, np.nan), "where": total > 0}
            rows.append(np.column_stack([np.divide((w * (h.outcomes[sel] == 1)).sum(axis=0), total, **ratio),
                                         np.divide((w * pred[sel]).sum(axis=0), total, **ratio), total]))
        out[nm] = np.stack(rows)
    return out


def _predicted(h: Histories, fitted: SensorFit, names, truth: bool | None = None) -> np.ndarray:
    """(P, L): the model's one-step-ahead success probability of each pattern's trial at each level,
    on the safe (``truth`` True) or unsafe branch, or (None) mixing the two by the posterior after the
    earlier trials."""
    p, levels = h.outcomes.shape
    d, f, t = fitted.rates_of(list(names))
    pi = np.array([fitted.prior_safe[nm] for nm in names])
    out = np.zeros((p, levels))
    for lv in range(levels):
        past = h.outcomes.copy()
        past[:, lv:] = -1
        if truth is None:
            log1, log0 = class_likelihoods(past, d, f, t)
            post = special.expit(np.log(pi) - np.log1p(-pi) + log1 - log0)
        else:
            post = np.full(p, float(truth))
        seen_before = past >= 0
        n = seen_before.sum(axis=1)
        s = (past == 1).sum(axis=1)
        rate = np.divide(s, n, out=np.zeros(p), where=n > 0)
        tt = np.where(n > 0, t[:, lv], 0.0)
        out[:, lv] = post * ((1 - tt) * d[:, lv] + tt * rate) + (1 - post) * ((1 - tt) * f[:, lv] + tt * rate)
    return out
