"""Feasible sets and sites: k x k blocks of cells over the grid, by summed-area tables.

A cell is feasible when its Pr(K > kappa) reaches tau_feasible and it lies in at least one k x k
block of such cells (a lone cell can never become a site); a site is a k x k block, scored by the
union bound 1 - sum_i (1 - e_i), which holds under any dependence between its cells.
"""

from __future__ import annotations

import numpy as np

from landsite.errors import InputError
from landsite.mission.states import Reason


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


def feasible_set(exceedance: np.ndarray, candidates: np.ndarray, tau: float, k: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Feasible cells among ``candidates`` and why the others were dropped.

    Parameters
    ----------
    exceedance : (rows, cols) float
        Pr(K > kappa) of every cell (NaN where unknown).
    candidates : (rows, cols) bool
        Cells eligible at this stage (e.g. the previous feasible set, observed at this level).
    tau : float
        tau_feasible.
    k : int
        Site edge (cells): a kept cell lies in at least one k x k block of above-tau candidates.

    Returns
    -------
    kept : (rows, cols) bool
    reason : (rows, cols) int8, a :class:`Reason` for every candidate, ``NONE`` elsewhere.
    """
    e = np.asarray(exceedance, dtype=np.float64)
    cand = np.asarray(candidates, dtype=bool)
    if e.shape != cand.shape:
        raise InputError(f"exceedance {e.shape} and candidates {cand.shape} differ in shape")
    with np.errstate(invalid="ignore"):
        above = cand & (e >= tau)
    blocks = block_all(above, k)  # (rows - k + 1, cols - k + 1) top-left corners of full blocks
    in_block = block_cover(blocks, k, above.shape)
    kept = above & in_block
    reason = np.zeros(e.shape, dtype=np.int8)
    reason[cand] = Reason.BELOW_TAU
    reason[above] = Reason.NO_BLOCK
    reason[kept] = Reason.KEPT
    return kept, reason


def block_all(mask: np.ndarray, k: int) -> np.ndarray:
    """(rows - k + 1, cols - k + 1) bool: the k x k block with that south-west cell is all True."""
    m = np.asarray(mask, dtype=bool)
    if m.shape[0] < k or m.shape[1] < k:
        return np.zeros((max(m.shape[0] - k + 1, 0), max(m.shape[1] - k + 1, 0)), dtype=bool)
    return window_sum(m.astype(np.int64), k) == k * k


def block_cover(blocks: np.ndarray, k: int, shape: tuple[int, int]) -> np.ndarray:
    """(rows, cols) bool: cells inside at least one of the k x k ``blocks`` (by south-west corner)."""
    if not blocks.size:
        return np.zeros(shape, dtype=bool)
    # cell (i, j) is covered by the corners (i - k + 1 .. i, j - k + 1 .. j)
    pad = np.zeros((shape[0] + k - 1, shape[1] + k - 1), dtype=np.int64)
    pad[k - 1:k - 1 + blocks.shape[0], k - 1:k - 1 + blocks.shape[1]] = blocks
    return window_sum(pad, k) > 0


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


def site_scores(exceedance: np.ndarray, confirmed: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Union-bound score of every k x k site and whether all its cells are confirmed.

    Parameters
    ----------
    exceedance : (rows, cols) float
        Pr(K > kappa) per cell.
    confirmed : (rows, cols) bool
        Cells with a successful trial at the confirm level (and not excluded).
    k : int
        Site edge in cells.

    Returns
    -------
    score : (rows - k + 1, cols - k + 1) float64
        1 - sum_i (1 - e_i) over the block with that south-west corner (NaN cells count as e = 0).
    valid : same shape, bool
        Every cell of the block is confirmed.

    >>> s, v = site_scores(np.full((3, 3), 0.95), np.ones((3, 3), bool), 2)
    >>> [round(float(x), 6) for x in s.ravel()]
    [0.8, 0.8, 0.8, 0.8]
    """
    e = np.nan_to_num(np.asarray(exceedance, dtype=np.float64), nan=0.0)
    if e.shape != np.shape(confirmed):
        raise InputError(f"exceedance {e.shape} and confirmed {np.shape(confirmed)} differ in shape")
    if e.shape[0] < k or e.shape[1] < k:
        z = np.zeros((max(e.shape[0] - k + 1, 0), max(e.shape[1] - k + 1, 0)))
        return z, z.astype(bool)
    score = 1.0 - window_sum(1.0 - e, k)
    return score, block_all(confirmed, k)
