"""Sites: k x k blocks of cells over the grid, by summed-area tables.

A site is a k x k block of cells; its union bound 1 - sum_i (1 - e_i) over the cells' exceedances
e_i = Pr(K_i > kappa) is a lower bound on the probability that all its cells are fit, under any
dependence between them (the site model, :mod:`landsite.belief.decision`, maps it to the
probability of a safe touchdown).

The sums of real numbers come from one summed-area table of the whole area (:func:`window_sum`,
compiled; its NumPy statement is :func:`window_sum_reference`): its rounding is that of the running
sums from the area's south-west corner, so a window's sum is the same number whatever else is
computed. Blocks of integers and booleans (the smallest depth of a site, whether every cell of it
is feasible) are exact whatever the order, and are taken as the minimum over the k x k shifts of the
array (:func:`block_min`, :func:`block_all`).
"""

from __future__ import annotations

import numba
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
    """(rows - k + 1, cols - k + 1) bool: the k x k block with that south-west cell is all True.

    >>> block_all(np.array([[1, 1, 0], [1, 1, 1]], bool), 2).tolist()
    [[True, False]]
    """
    return _blocks(np.logical_and, np.asarray(mask, dtype=bool), k, True)


def nearest_block(mask: np.ndarray, k: int, grid, point) -> tuple[int, int] | None:
    """South-west cell (i0, j0) of the all-True k x k block of ``mask`` (rows, cols) whose centre is
    nearest ``point`` (x, y) m on ``grid``; ties go to the lower (i0, j0). None when there is none.

    >>> from landsite.grid import Grid
    >>> m = np.zeros((10, 10), bool); m[0:3, 0:3] = m[6:9, 6:9] = True
    >>> nearest_block(m, 3, Grid(0, 0, 2, 10, 10), (14.0, 14.0))
    (6, 6)
    """
    i0, j0 = np.nonzero(block_all(mask, k))
    if not i0.size:
        return None
    cx, cy = grid.cell_centre(i0 + (k - 1) / 2.0, j0 + (k - 1) / 2.0)
    best = int(np.argmin(np.hypot(cx - point[0], cy - point[1])))
    return int(i0[best]), int(j0[best])


def block_min(a: np.ndarray, k: int) -> np.ndarray:
    """(rows - k + 1, cols - k + 1): the smallest value of ``a`` in each k x k block (by south-west
    corner); of ``a``'s dtype.

    >>> block_min(np.array([[3, 1, 2], [4, 5, 0]]), 2).tolist()
    [[1, 0]]
    """
    a = np.asarray(a)
    return _blocks(np.minimum, a, k, 0)


def _blocks(combine, a: np.ndarray, k: int, empty) -> np.ndarray:
    """``combine`` (an associative, commutative ufunc) over each k x k block of ``a``."""
    rows, cols = a.shape[0] - k + 1, a.shape[1] - k + 1
    if rows < 1 or cols < 1:
        return np.full((max(rows, 0), max(cols, 0)), empty, dtype=a.dtype)
    out = a[:rows, :cols].copy()
    for di in range(k):
        for dj in range(k):
            if di or dj:
                combine(out, a[di:di + rows, dj:dj + cols], out=out)
    return out


def window_sum(a: np.ndarray, kr: int, kc: int | None = None) -> np.ndarray:
    """(rows - kr + 1, cols - kc + 1) sums of ``a`` over each kr x kc window (by south-west corner).

    The one summed-area table of the planner (``kc`` defaults to ``kr``: k x k windows), compiled:
    the same running sums, in the same order, as :func:`window_sum_reference`, so the very same
    numbers.

    >>> window_sum(np.arange(6).reshape(2, 3), 2).tolist()
    [[8, 12]]
    """
    kc = kr if kc is None else kc
    a = np.ascontiguousarray(a)
    if a.dtype.kind not in "biuf" or a.ndim != 2:
        raise InputError(f"window_sum takes a 2-D array of numbers, got {a.dtype} {a.shape}")
    if a.dtype.kind in "bu" or (a.dtype.kind == "i" and a.dtype != np.int64):
        a = a.astype(np.int64)
    rows, cols = a.shape[0] - kr + 1, a.shape[1] - kc + 1
    if kr < 1 or kc < 1 or rows < 1 or cols < 1:
        raise InputError(f"a {a.shape[0]} x {a.shape[1]} array holds no {kr} x {kc} window")
    out = np.empty((rows, cols), dtype=a.dtype)
    _window_kernel(a, kr, kc, np.zeros((a.shape[0] + 1, a.shape[1] + 1), dtype=a.dtype), out)
    return out


def window_sum_reference(a: np.ndarray, kr: int, kc: int | None = None) -> np.ndarray:
    """:func:`window_sum` in plain NumPy (the summed-area table by two cumulative sums): the test
    reference."""
    kc = kr if kc is None else kc
    sat = np.zeros((a.shape[0] + 1, a.shape[1] + 1), dtype=a.dtype)
    sat[1:, 1:] = a.cumsum(0).cumsum(1)
    return sat[kr:, kc:] - sat[:-kr, kc:] - sat[kr:, :-kc] + sat[:-kr, :-kc]


@numba.njit(cache=True, nogil=True)
def _window_kernel(a, kr, kc, sat, out):  # pragma: no cover - compiled
    """The summed-area table of ``a`` into ``sat`` ((rows + 1, cols + 1), zero first row and column)
    as ``a.cumsum(0).cumsum(1)`` builds it (each column's running sum down the rows, then each row's
    running sum of those), and each window's sum from its four corners, in the reference's order."""
    rows, cols = a.shape
    column = np.zeros(cols, dtype=a.dtype)
    for i in range(rows):
        run = sat[i + 1, 0]
        for j in range(cols):
            column[j] = column[j] + a[i, j] if i else a[i, j]
            run = run + column[j] if j else column[j]
            sat[i + 1, j + 1] = run
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = sat[i + kr, j + kc] - sat[i, j + kc] - sat[i + kr, j] + sat[i, j]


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
