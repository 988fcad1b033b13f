"""Sites: k x k blocks of cells over the grid, by summed-area tables.

A site is a k x k block of cells; its union bound 1 - sum_i (1 - e_i) over the cells' exceedances
e_i = Pr(K_i > kappa) is a lower bound on the probability that all its cells are fit, under any
dependence between them (the site model, :mod:`landsite.belief.decision`, maps it to the
probability of a safe touchdown).
"""

from __future__ import annotations

import numpy as np

from landsite.errors import InputError


def box_sum(mask: np.ndarray, hr: int, hc: int) -> np.ndarray:
    """(rows, cols) sums of ``mask`` over the (2 hr + 1) x (2 hc + 1) box around each cell (0 outside)."""
    m = np.pad(np.asarray(mask, dtype=np.int64), ((hr, hr), (hc, hc)))
    return window_sum(m, 2 * hr + 1, 2 * hc + 1)


def box_sum_local(pending: np.ndarray, hr: int, hc: int, r0: int, r1: int, c0: int, c1: int
                   ) -> np.ndarray:
    """:func:`box_sum` for the rows r0:r1 and cols c0:c1 only."""
    rows, cols = pending.shape
    a0, a1 = max(r0 - hr, 0), min(r1 + hr, rows)
    b0, b1 = max(c0 - hc, 0), min(c1 + hc, cols)
    full = box_sum(pending[a0:a1, b0:b1], hr, hc)
    return full[r0 - a0:r1 - a0, c0 - b0:c1 - b0]


def block_all(mask: np.ndarray, k: int) -> np.ndarray:
    """(rows - k + 1, cols - k + 1) bool: the k x k block with that south-west cell is all True."""
    m = np.asarray(mask, dtype=bool)
    if m.shape[0] < k or m.shape[1] < k:
        return np.zeros((max(m.shape[0] - k + 1, 0), max(m.shape[1] - k + 1, 0)), dtype=bool)
    return window_sum(m.astype(np.int64), k) == k * k


def window_sum(a: np.ndarray, kr: int, kc: int | None = None) -> np.ndarray:
    """(rows - kr + 1, cols - kc + 1) sums of ``a`` over each kr x kc window (by south-west corner).

    The one summed-area table of the planner (``kc`` defaults to ``kr``: k x k windows).

    >>> window_sum(np.arange(6).reshape(2, 3), 2).tolist()
    [[8, 12]]
    """
    kc = kr if kc is None else kc
    sat = np.zeros((a.shape[0] + 1, a.shape[1] + 1), dtype=a.dtype)
    sat[1:, 1:] = a.cumsum(0).cumsum(1)
    return sat[kr:, kc:] - sat[:-kr, kc:] - sat[kr:, :-kc] + sat[:-kr, :-kc]


def union_bounds(exceedance: np.ndarray, k: int) -> np.ndarray:
    """(rows - k + 1, cols - k + 1): the union bound 1 - sum_i (1 - e_i) of every k x k site (by
    south-west corner) of the exceedance map ``exceedance`` (NaN cells count as e = 0).

    >>> [round(float(x), 6) for x in union_bounds(np.full((3, 3), 0.95), 2).ravel()]
    [0.8, 0.8, 0.8, 0.8]
    """
    e = np.nan_to_num(np.asarray(exceedance, dtype=np.float64), nan=0.0)
    if e.shape[0] < k or e.shape[1] < k:
        raise InputError(f"a {e.shape[0]} x {e.shape[1]} map holds no {k} x {k} site")
    return 1.0 - window_sum(1.0 - e, k)
