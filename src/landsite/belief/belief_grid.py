"""The belief of every cell at once: the exact Beta-mixture posteriors of :mod:`landsite.belief.mixture`.

Cell (i, j) with prior Beta(a0, b0) and N trials holds the weights w_m (m = 0..N) of
``sum_m w_m Beta(a0 + m, b0 + (N - m))`` in an array (rows, cols, n_max + 1); components above N have
weight 0. A trial with factors (e0, e1) (see :func:`~landsite.belief.mixture.trial_factors`) updates
the weights without special functions, since (1 - K) Beta(a, b) = b / (a + b) Beta(a, b + 1) and
K Beta(a, b) = a / (a + b) Beta(a + 1, b)::

    w'_m  proportional to  e0 (b0 + N - m) w_m + e1 (a0 + m - 1) w_{m-1}.

The exceedance of the components m = m0..N of one cell needs one regularised incomplete beta (the
compiled :func:`~landsite.belief.beta.betainc`, at m0) and a recurrence, in one compiled pass over the
cells: with x = 1 - kappa, p_m = b0 + N - m and q_m = a0 + m (so p_m + q_m = a0 + b0 + N for every m),

    I_x(p - 1, q + 1) = I_x(p, q) + T(p, q),   T(p, q) = Gamma(p + q) / (Gamma(p) Gamma(q + 1))
                                                           x^(p - 1) (1 - x)^q,
    T(p - 1, q + 1) = T(p, q) (p - 1) / (q + 1) (1 - x) / x,

a sum of positive terms (no cancellation). When the priors take few distinct values (a label table),
every component's ``betainc`` is instead tabulated once per distinct prior and trial count.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict

import numba
import numpy as np
from scipy import special

from landsite.belief.beta import betainc, check_kappa, log_beta_front
from landsite.belief.mixture import BetaMixture, check_outcomes
from landsite.errors import FileFormatError, InputError
from landsite.files import atomic_path
from landsite.inputs import MiB, load_npz
from landsite.validate import check_sensor

_KIND = "landsite.BeliefGrid"
_VERSION = 1
_CACHE_SIZE = 8

# --------------------------------------------------------------------------------------------------
# compiled kernels (flat cell index c = i * cols + j)


@numba.njit(cache=True, nogil=True)
def _apply_kernel(cells, outcomes, theta, hit, false_alarm, a0, b0, weights, trials, successes,
                  history, stamp, token):  # pragma: no cover - compiled
    """Check then apply one trial per cell; returns (code, position): 0 ok, 1 repeat, 2 full."""
    n_max = history.shape[1]
    for k in range(cells.size):
        c = cells[k]
        if stamp[c] == token:
            return 1, k
        stamp[c] = token
        if trials[c] >= n_max:
            return 2, k
    for k in range(cells.size):
        c = cells[k]
        n = trials[c]
        h = outcomes[k]
        if n == 0:
            s0 = false_alarm[k]
            s1 = hit[k]
        else:
            rate = successes[c] / n
            s0 = (1.0 - theta[k]) * false_alarm[k] + theta[k] * rate
            s1 = (1.0 - theta[k]) * hit[k] + theta[k] * rate
        if h == 1:
            e0 = s0
            e1 = s1
        else:
            e0 = 1.0 - s0
            e1 = 1.0 - s1
        a = a0[c]
        b = b0[c]
        total = 0.0
        for m in range(n + 1, -1, -1):  # top down: w[m] is overwritten after w[m + 1] used it
            v = 0.0
            if m <= n:
                v += e0 * (b + (n - m)) * weights[c, m]
            if m >= 1:
                v += e1 * (a + (m - 1)) * weights[c, m - 1]
            weights[c, m] = v
            total += v
        for m in range(n + 2):
            weights[c, m] /= total
        history[c, n] = h
        trials[c] = n + 1
        successes[c] += h
    return 0, 0


@numba.njit(cache=True, nogil=True)
def _exceed_kernel(idx, a0, b0, weights, trials, kappa, out):  # pragma: no cover - compiled
    """Per cell sum_m w_m E_m: E_m0 = I_x(p, q) at the lowest component m0 with weight > 0, then upward
    by the recurrence of the module docstring (x = 1 - kappa)."""
    x = 1.0 - kappa
    log_x = math.log1p(-kappa)
    log_odds = math.log(kappa) - log_x
    odds = kappa / x
    for k in range(idx.size):
        c = idx[k]
        n = trials[c]
        m = 0
        while m < n and weights[c, m] == 0.0:
            m += 1
        p = b0[c] + (n - m)
        q = a0[c] + m
        log_front = log_beta_front(p, q, x, kappa)
        e = betainc(p, q, x, kappa, log_front)
        acc = weights[c, m] * e
        log_t = log_front - math.log(q * x)  # T(p, q) = x^p (1 - x)^q / B(p, q) / (q x)
        if log_t > -600.0:  # T is a normal float: step by its ratio
            t = math.exp(log_t)
            for mm in range(m + 1, n + 1):
                e += t
                acc += weights[c, mm] * e
                t *= (p - 1.0) / (q + 1.0) * odds
                p -= 1.0
                q += 1.0
        else:  # T underflows: step in log space so later, larger terms are not lost
            for mm in range(m + 1, n + 1):
                e += math.exp(log_t)
                acc += weights[c, mm] * e
                log_t += math.log((p - 1.0) / (q + 1.0)) + log_odds
                p -= 1.0
                q += 1.0
        out[k] = acc


@numba.njit(cache=True, nogil=True)
def _exceed_table(idx, weights, trials, prior_index, table, out):  # pragma: no cover - compiled
    """Sum_m w_m table[u, N, m] with u the cell's distinct-prior index."""
    for k in range(idx.size):
        c = idx[k]
        n = trials[c]
        row = table[prior_index[c], n]
        acc = 0.0
        for m in range(n + 1):
            acc += weights[c, m] * row[m]
        out[k] = acc


# --------------------------------------------------------------------------------------------------


class BeliefGrid:
    """Exact Beta-mixture beliefs of a (rows, cols) grid of cells, at most ``n_max`` trials per cell.

    Parameters
    ----------
    alpha0, beta0 : array_like, shape (rows, cols)
        Prior Beta parameters of each cell, finite and > 0 (row i grows northward, see grid.py).
    n_max : int
        Most trials any cell may receive (one a level it was seen at), >= 1.

    Raises
    ------
    InputError
        On a bad prior value (named, with its cell), mismatched shapes or a bad ``n_max``.

    >>> g = BeliefGrid(np.full((2, 3), 2.0), np.full((2, 3), 3.0), n_max=2)
    >>> g.apply_trials(np.array([0, 4]), np.array([1, 0]))
    >>> g.trial_counts().tolist(), round(float(g.mean()[0, 0]), 12)
    ([[1, 0, 0], [0, 1, 0]], 0.5)
    """

    def __init__(self, alpha0, beta0, n_max: int) -> None:
        a0 = np.array(alpha0, dtype=np.float64, order="C")
        b0 = np.array(beta0, dtype=np.float64, order="C")
        if a0.ndim != 2 or a0.shape != b0.shape or a0.size == 0:
            raise InputError(
                f"alpha0 and beta0 must be non-empty 2-D arrays of one shape; got {a0.shape} and {b0.shape}"
            )
        for arr, name in ((a0, "alpha0"), (b0, "beta0")):
            bad = ~(np.isfinite(arr) & (arr > 0))
            if np.any(bad):
                i, j = np.argwhere(bad)[0]
                raise InputError(
                    f"{name} must be finite and > 0; got {arr[i, j].item()!r} at cell ({i}, {j})"
                )
        if isinstance(n_max, bool) or not isinstance(n_max, int | np.integer) or n_max < 1:
            raise InputError(f"n_max must be an integer >= 1; got {n_max!r}")
        rows, cols = a0.shape
        n_max = int(n_max)
        weights = np.zeros((rows, cols, n_max + 1))
        weights[..., 0] = 1.0
        self._setup(a0, b0, weights, np.zeros((rows, cols), np.int32), np.zeros((rows, cols), np.int32),
                    np.full((rows, cols, n_max), -1, np.int8))

    def _setup(self, a0, b0, weights, trials, successes, history) -> None:
        self._a0, self._b0 = a0, b0
        self._weights, self._trials, self._successes, self._history = weights, trials, successes, history
        rows, cols = a0.shape
        self._stamp = np.zeros(rows * cols, np.int64)  # last apply_trials call that touched a cell
        self._calls = 0
        self._cache: OrderedDict[float, tuple[np.ndarray, int]] = OrderedDict()
        self._tables: OrderedDict[float, np.ndarray] = OrderedDict()
        self._prior_index: np.ndarray | None = None
        self._use_table: bool | None = None

    # ---------------------------------------------------------------------------------- properties

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self._a0.shape

    @property
    def n_max(self) -> int:
        """Most trials a cell may receive."""
        return self._history.shape[2]

    @property
    def alpha0(self) -> np.ndarray:
        """Prior alpha, (rows, cols), read-only view."""
        return _readonly(self._a0)

    @property
    def beta0(self) -> np.ndarray:
        """Prior beta, (rows, cols), read-only view."""
        return _readonly(self._b0)

    @property
    def weights(self) -> np.ndarray:
        """Mixture weights, (rows, cols, n_max + 1), read-only view; component m is
        Beta(alpha0 + m, beta0 + N - m) and weights above N are 0."""
        return _readonly(self._weights)

    @property
    def history(self) -> np.ndarray:
        """Trial outcomes, (rows, cols, n_max) int8, oldest first; -1 where no trial (yet)."""
        return _readonly(self._history)

    def trial_counts(self) -> np.ndarray:
        """Number of trials N of each cell, (rows, cols) int32 (a copy)."""
        return self._trials.copy()

    def success_counts(self) -> np.ndarray:
        """Number of successful trials S of each cell, (rows, cols) int32 (a copy)."""
        return self._successes.copy()

    def last_outcomes(self) -> np.ndarray:
        """Outcome of each cell's latest trial, (rows, cols) int8; -1 where it has none."""
        last = np.take_along_axis(self._history, np.maximum(self._trials - 1, 0)[..., None], axis=2)[..., 0]
        return np.where(self._trials > 0, last, np.int8(-1)).astype(np.int8)

    # ---------------------------------------------------------------------------------- updates

    def _flat_cells(self, cells) -> np.ndarray:
        rows, cols = self.shape
        if isinstance(cells, tuple):
            if len(cells) != 2:
                raise InputError(f"cells as a tuple must be (i, j); got a tuple of {len(cells)}")
            i, j = (np.asarray(v) for v in cells)
            for arr, name, size in ((i, "i", rows), (j, "j", cols)):
                if not np.issubdtype(arr.dtype, np.integer):
                    raise InputError(f"cell index {name} must be integers; got dtype {arr.dtype}")
                bad = (arr < 0) | (arr >= size)
                if np.any(bad):
                    raise InputError(f"cell index {name} = {arr[bad].flat[0].item()} is outside [0, {size})")
            if i.shape != j.shape or i.ndim != 1:
                raise InputError(f"cell indices i and j must be 1-D of one length; got {i.shape}, {j.shape}")
            return i.astype(np.int64) * cols + j
        flat = np.asarray(cells)
        if not np.issubdtype(flat.dtype, np.integer) or flat.ndim != 1:
            raise InputError(f"cells must be a 1-D integer array of flat indices i * cols + j or a tuple "
                             f"(i, j); got dtype {flat.dtype}, shape {flat.shape}")
        bad = (flat < 0) | (flat >= rows * cols)
        if np.any(bad):
            raise InputError(f"flat cell index {flat[bad][0].item()} is outside [0, {rows * cols})")
        return flat.astype(np.int64, copy=False)

    def apply_trials(self, cells, outcomes, theta=0.0, hit=1.0, false_alarm=0.0) -> None:
        """Apply one level's trials: one trial to each of ``cells``.

        Parameters
        ----------
        cells : ndarray of int, shape (n,), or tuple (i, j) of such arrays
            Flat indices ``i * cols + j`` or row/column indices; each cell at most once.
        outcomes : array_like of 0/1, shape (n,)
            Trial outcome of each cell.
        theta, hit, false_alarm : float or (n,) float
            The level's GBD dependence in [0, 1) (ignored for a cell's first trial), hit rate and
            false-alarm rate, 0 <= false_alarm < hit <= 1: one for the level, or one per cell (the
            rates of each cell's prior-label group, ``landsite.levels.Level.rates_for``).

        Raises
        ------
        InputError
            On a bad index, a repeated cell, a cell that already has n_max trials, an outcome other
            than 0/1 or a sensor parameter out of range. Nothing is changed when it raises.
        """
        flat = self._flat_cells(cells)
        h = check_outcomes(outcomes)
        if h.shape != flat.shape:
            raise InputError(f"outcomes shape {h.shape} does not match cells shape {flat.shape}")
        rates = []
        for name, value in (("theta", theta), ("hit", hit), ("false_alarm", false_alarm)):
            v = np.asarray(value, dtype=np.float64)
            if v.ndim == 0:
                v = np.full(flat.shape, float(v))
            if v.shape != flat.shape:
                raise InputError(f"{name} must be one float for the level or one per cell ({flat.size}); "
                                 f"got shape {v.shape}")
            rates.append(np.ascontiguousarray(v))
        check_sensor(*rates)
        self._calls += 1
        rows, cols = self.shape
        code, pos = _apply_kernel(
            flat, h, *rates, self._a0.reshape(-1), self._b0.reshape(-1),
            self._weights.reshape(rows * cols, -1), self._trials.reshape(-1), self._successes.reshape(-1),
            self._history.reshape(rows * cols, -1), self._stamp, self._calls,
        )
        if code:
            i, j = divmod(int(flat[pos]), cols)
            if code == 1:
                raise InputError(f"cell ({i}, {j}) appears more than once in one apply_trials call")
            raise InputError(f"cell ({i}, {j}) already has n_max = {self.n_max} trials")

    # ---------------------------------------------------------------------------------- queries

    def _prior_table_index(self) -> np.ndarray | None:
        """Distinct-prior index of each cell when tabulating pays off, else None."""
        if self._use_table is None:
            a0, b0 = self._a0.reshape(-1), self._b0.reshape(-1)
            # a table of U (n_max + 1)(n_max + 2) / 2 betaincs pays off when it is small beside the grid
            limit = a0.size // (2 * (self.n_max + 1) * (self.n_max + 2))
            self._use_table = False
            if len(np.unique(a0)) <= limit and len(np.unique(b0)) <= limit:
                uniq, inverse = np.unique(a0 + 1j * b0, return_inverse=True)  # exact pairs
                if len(uniq) <= limit:
                    self._use_table = True
                    self._prior_index = inverse.reshape(-1).astype(np.int64)
                    self._uniq = np.stack([uniq.real, uniq.imag], axis=1)
        return self._prior_index if self._use_table else None

    def _table(self, kappa: float) -> np.ndarray:
        """table[u, N, m] = I_{1-kappa}(b_u + N - m, a_u + m) for m <= N (0 above)."""
        if kappa in self._tables:
            return self._tables[kappa]
        nm = self.n_max
        n = np.arange(nm + 1)[:, None]
        m = np.arange(nm + 1)[None, :]
        ok = m <= n
        a = self._uniq[:, 0, None, None] + np.where(ok, m, 0)
        b = self._uniq[:, 1, None, None] + np.where(ok, n - m, 0)
        table = np.where(ok, special.betainc(b, a, 1.0 - kappa), 0.0)
        self._tables[kappa] = table
        while len(self._tables) > _CACHE_SIZE:
            self._tables.popitem(last=False)
        return table

    def _compute(self, kappa: float, idx: np.ndarray) -> np.ndarray:
        """Exceedance of the flat cells ``idx`` (no cache)."""
        rows, cols = self.shape
        weights = self._weights.reshape(rows * cols, -1)
        trials = self._trials.reshape(-1)
        out = np.empty(idx.size)
        prior_index = self._prior_table_index()
        if prior_index is not None:
            _exceed_table(idx, weights, trials, prior_index, self._table(kappa), out)
            return out
        _exceed_kernel(idx, self._a0.reshape(-1), self._b0.reshape(-1), weights, trials, kappa, out)
        return out

    def exceedance(self, kappa: float, cells=None) -> np.ndarray:
        """Pr(K > kappa) of each cell (paper eq. 6), exact.

        Parameters
        ----------
        kappa : float
            Fitness threshold in (0, 1).
        cells : None, ndarray of int (n,) or tuple (i, j)
            Which cells; None means all.

        Returns
        -------
        numpy.ndarray
            (rows, cols) when ``cells`` is None, else (n,); a fresh array.

        Whole-grid results are cached per kappa (a few kappas); after ``apply_trials`` only the cells
        it touched are recomputed.
        """
        k = check_kappa(kappa)
        if k.ndim != 0:
            raise InputError(f"kappa must be one float; got shape {k.shape}")
        kappa = float(k)
        rows, cols = self.shape
        if cells is not None:
            flat = self._flat_cells(cells)
            if kappa not in self._cache:
                return self._compute(kappa, flat)
        if kappa in self._cache:
            values, version = self._cache[kappa]
            if version < self._calls:
                dirty = np.flatnonzero(self._stamp > version)
                if dirty.size:
                    values.reshape(-1)[dirty] = self._compute(kappa, dirty)
                self._cache[kappa] = (values, self._calls)
            self._cache.move_to_end(kappa)
        else:
            values = self._compute(kappa, np.arange(rows * cols, dtype=np.int64)).reshape(rows, cols)
            self._cache[kappa] = (values, self._calls)
            while len(self._cache) > _CACHE_SIZE:
                self._cache.popitem(last=False)
        return values.reshape(-1)[flat] if cells is not None else values.copy()

    def success_probability(self, cells, theta=0.0, hit=1.0, false_alarm=0.0) -> np.ndarray:
        """The predictive probability that one more trial of each of ``cells`` succeeds, (n,).

        It is the posterior mean of the trial's success probability, (1 - t)(f + (d - f) E[K]) + t S / N
        (the first trial: f + (d - f) E[K]); ``cells`` and the sensor model as in :meth:`apply_trials`.
        """
        flat = self._flat_cells(cells)
        t, d, f = (np.broadcast_to(np.asarray(v, dtype=np.float64), flat.shape)
                   for v in (theta, hit, false_alarm))
        check_sensor(t, d, f)
        n = self._trials.reshape(-1)[flat]
        s = self._successes.reshape(-1)[flat]
        first = f + (d - f) * self.mean(flat)
        rate = np.divide(s, n, out=np.zeros(flat.size), where=n > 0)
        return np.where(n > 0, (1.0 - t) * first + t * rate, first)

    def exceedance_after(self, kappa: float, cells, successes) -> np.ndarray:
        """Pr(K > kappa) of each of ``cells`` if the given trials came and all succeeded, (n,);
        nothing changes.

        ``successes`` is a sequence, in trial order, of ``(mask, theta, hit, false_alarm)``: a bool (n,)
        (which of ``cells`` get that trial) and the trial's sensor model as in :meth:`apply_trials`
        (floats or (n,)). Each cell must have room for its trials (``n_max``).
        """
        flat = self._flat_cells(cells)
        if not flat.size:
            return np.zeros(0)
        rows, cols = self.shape
        scratch = BeliefGrid.__new__(BeliefGrid)
        scratch._setup(self._a0.reshape(-1)[flat][None].copy(), self._b0.reshape(-1)[flat][None].copy(),
                       self._weights.reshape(rows * cols, -1)[flat][None].copy(),
                       self._trials.reshape(-1)[flat][None].copy(),
                       self._successes.reshape(-1)[flat][None].copy(),
                       self._history.reshape(rows * cols, -1)[flat][None].copy())
        for mask, *rates in successes:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != flat.shape:
                raise InputError(f"a trial's mask must have the cells' shape {flat.shape}, got {mask.shape}")
            sel = np.flatnonzero(mask)
            rates = [np.broadcast_to(np.asarray(v, dtype=np.float64), flat.shape)[sel] for v in rates]
            scratch.apply_trials(sel, np.ones(sel.size, np.int8), *rates)
        return scratch.exceedance(kappa)[0]

    def mean(self, cells=None) -> np.ndarray:
        """E[K] of each cell, (rows, cols); of ``cells`` only (as in :meth:`apply_trials`), (n,)."""
        m = np.arange(self.n_max + 1)
        if cells is None:
            num = np.einsum("ijm,ijm->ij", self._weights, self._a0[..., None] + m)
            return num / (self._a0 + self._b0 + self._trials)
        flat = self._flat_cells(cells)
        rows, cols = self.shape
        a0 = self._a0.reshape(-1)[flat]
        num = np.einsum("cm,cm->c", self._weights.reshape(rows * cols, -1)[flat], a0[:, None] + m)
        return num / (a0 + self._b0.reshape(-1)[flat] + self._trials.reshape(-1)[flat])

    def to_mixture(self, i: int, j: int) -> BetaMixture:
        """The posterior of cell (i, j) as a :class:`BetaMixture` of N + 1 components."""
        rows, cols = self.shape
        if not (0 <= i < rows and 0 <= j < cols):
            raise InputError(f"cell ({i}, {j}) is outside the {rows} x {cols} grid")
        n = int(self._trials[i, j])
        m = np.arange(n + 1)
        return BetaMixture(self._weights[i, j, : n + 1], self._a0[i, j] + m, self._b0[i, j] + (n - m))

    # ---------------------------------------------------------------------------------- files

    def save(self, path: str | os.PathLike) -> None:
        """Write the grid to ``path`` as .npz (no pickle), atomically: a failed write leaves any
        existing file untouched."""
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, kind=np.array(_KIND), version=np.array(_VERSION, np.int64), alpha0=self._a0,
                     beta0=self._b0, weights=self._weights, trials=self._trials,
                     successes=self._successes, history=self._history)

    @classmethod
    def load(cls, path: str | os.PathLike) -> BeliefGrid:
        """Read a grid written by :meth:`save`, validating keys, shapes, dtypes and value ranges.

        Raises
        ------
        FileFormatError
            Naming the file and exactly what is wrong (missing key, shape, dtype, negative weight,
            NaN, inconsistent counts ...).
        """
        arrays = _read_npz(path)
        _check_layout(path, arrays)
        _check_values(path, arrays)
        grid = cls.__new__(cls)
        grid._setup(*(np.ascontiguousarray(arrays[k]) for k in
                      ("alpha0", "beta0", "weights", "trials", "successes", "history")))
        return grid


def _readonly(arr: np.ndarray) -> np.ndarray:
    view = arr.view()
    view.flags.writeable = False
    return view


_DTYPES = {"kind": None, "version": np.dtype(np.int64), "alpha0": np.dtype(np.float64),
           "beta0": np.dtype(np.float64), "weights": np.dtype(np.float64), "trials": np.dtype(np.int32),
           "successes": np.dtype(np.int32), "history": np.dtype(np.int8)}


#: Largest belief grid file read (bytes): 512 MiB, a 2500 x 2500 grid of 6 levels.
FILE_LIMIT = 512 * MiB


def _read_npz(path) -> dict[str, np.ndarray]:
    return load_npz(path, "belief grid file", FILE_LIMIT)


def _check_layout(path, arrays: dict[str, np.ndarray]) -> None:
    for key in _DTYPES:
        if key not in arrays:
            raise FileFormatError(f"{path}: missing key {key!r} (found {sorted(arrays)})")
    extra = sorted(set(arrays) - set(_DTYPES))
    if extra:
        raise FileFormatError(f"{path}: unexpected key(s) {extra}")
    kind = arrays["kind"]
    if kind.dtype.kind != "U" or kind.shape != () or str(kind) != _KIND:
        raise FileFormatError(f"{path}: 'kind' is {kind!r}, expected {_KIND!r}")
    for key, dtype in _DTYPES.items():
        if dtype is not None and arrays[key].dtype != dtype:
            raise FileFormatError(f"{path}: {key!r} has dtype {arrays[key].dtype}, expected {dtype}")
    if arrays["version"].shape != () or int(arrays["version"]) != _VERSION:
        raise FileFormatError(f"{path}: format version {arrays['version']!r}, expected {_VERSION}")
    a0 = arrays["alpha0"]
    if a0.ndim != 2 or a0.size == 0:
        raise FileFormatError(f"{path}: 'alpha0' has shape {a0.shape}, expected a non-empty (rows, cols)")
    if arrays["history"].ndim != 3 or arrays["history"].shape[2] < 1:
        raise FileFormatError(f"{path}: 'history' has shape {arrays['history'].shape}, "
                              f"expected (rows, cols, n_max) with n_max >= 1")
    n_max = arrays["history"].shape[2]
    expected = {"beta0": a0.shape, "trials": a0.shape, "successes": a0.shape,
                "weights": (*a0.shape, n_max + 1), "history": (*a0.shape, n_max)}
    for key, shape in expected.items():
        if arrays[key].shape != shape:
            raise FileFormatError(f"{path}: {key!r} has shape {arrays[key].shape}, expected {shape} "
                                  f"(from 'alpha0' {a0.shape} and n_max = {n_max})")


def _check_values(path, arrays: dict[str, np.ndarray]) -> None:
    def fail(key, mask, what):
        where = tuple(int(v) for v in np.argwhere(mask)[0])
        raise FileFormatError(f"{path}: {key!r} {what}: {arrays[key][where].item()!r} at index {where}")

    for key in ("alpha0", "beta0"):
        arr = arrays[key]
        if np.any(np.isnan(arr)):
            fail(key, np.isnan(arr), "holds NaN")
        if np.any(~(np.isfinite(arr) & (arr > 0))):
            fail(key, ~(np.isfinite(arr) & (arr > 0)), "must be finite and > 0")
    w, n, s, h = arrays["weights"], arrays["trials"], arrays["successes"], arrays["history"]
    n_max = h.shape[2]
    if np.any(np.isnan(w)):
        fail("weights", np.isnan(w), "holds NaN")
    if np.any(~np.isfinite(w)):
        fail("weights", ~np.isfinite(w), "holds an infinite value")
    if np.any(w < 0):
        fail("weights", w < 0, "holds a negative weight")
    if np.any((n < 0) | (n > n_max)):
        fail("trials", (n < 0) | (n > n_max), f"must lie in [0, n_max = {n_max}]")
    if np.any((h < -1) | (h > 1)):
        fail("history", (h < -1) | (h > 1), "must hold -1 (no trial), 0 or 1")
    done = np.arange(n_max) < n[..., None]
    if np.any(done != (h >= 0)):
        fail("history", done != (h >= 0), "does not match 'trials' (outcomes first, then -1)")
    if np.any(s != (h == 1).sum(axis=2)):
        fail("successes", s != (h == 1).sum(axis=2), "does not match the successes in 'history'")
    above = np.arange(n_max + 1) > n[..., None]
    if np.any(above & (w != 0)):
        fail("weights", above & (w != 0), "is non-zero above the cell's trial count")
    total = w.sum(axis=2)
    off = np.abs(total - 1.0) > 1e-9
    if np.any(off):
        i, j = (int(v) for v in np.argwhere(off)[0])
        raise FileFormatError(f"{path}: 'weights' of cell ({i}, {j}) sum to {total[i, j].item()!r}, not 1")
