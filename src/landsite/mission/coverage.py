"""Coverage of a ranked set of cells at one level: capture points within a flight-time budget."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landsite.grid import Grid
from landsite.mission.geometry import line_of_sight, order_path, path_length
from landsite.mission.sites import box_sum, box_sum_local


@dataclass
class Coverage:
    """Capture points for one level and what they leave out.

    Attributes
    ----------
    cells : (n, 2) int64
        Grid cell (i, j) under each capture point, in flying order.
    points : (n, 2) float64
        Their (x, y) in m.
    covered : (rows, cols) bool
        Cells inside the core of some capture.
    budget_cut, no_viewpoint, low_gain : (rows, cols) bool
        Required cells left out by the budget, for want of a clear capture point with a line of
        sight, or because only captures seeing too few required cells would see them.
    estimated_time : float
        Estimated flight time of the level (s): path, the descent to it, and the captures.
    """

    cells: np.ndarray
    points: np.ndarray
    covered: np.ndarray
    budget_cut: np.ndarray
    no_viewpoint: np.ndarray
    low_gain: np.ndarray
    estimated_time: float


#: Candidate capture points tried, best first, for a line of sight to a cell before giving up on it.
VIEWPOINT_TRIES = 24
#: Share of the footprint left out at its edge when a capture is trusted to see a cell.
VIEW_EDGE = 0.05
#: Share of a core's cells a survey capture must newly see to be flown.
SURVEY_MIN_GAIN = 0.05


def plan_coverage(order: np.ndarray, required: np.ndarray, grid: Grid, half: tuple[int, int],
                  safe: np.ndarray, start: np.ndarray, altitude: float, budget_s: float,
                  speed_h: float, speed_v: float, dwell_s: float,
                  obstacle_height: np.ndarray | None = None,
                  view_half: tuple[int, int] | None = None, min_gain: int = 1) -> Coverage:
    """Greedy capture points covering ``required`` cells, best ranked first, within a time budget.

    For the best-ranked cell not yet covered, the clear viewpoint (``safe``) whose core holds it and
    the most still-required cells is chosen (ties: nearest the cell); with ``obstacle_height`` (the
    prior DSM) the point must also have a line of sight to the cell (the next best of
    :data:`VIEWPOINT_TRIES` candidates is tried otherwise), and it covers only the cells it can see
    within ``view_half`` (its footprint less a small edge), so cells hidden behind a tower get a view
    from its other side, or from a neighbouring capture. Each new point's cheapest
    insertion into the path so far is added to the estimated time; the first cell whose point would
    exceed ``budget_s`` ends the level: it and every later, uncovered cell are cut.

    Parameters
    ----------
    order : (m,) int64
        Flat indices of the required cells, best first.
    required : (rows, cols) bool
    grid : Grid
    half : (nr, nc)
        Core half-size in cells (:func:`core_half_cells`).
    safe : (rows, cols) bool
        Cells above which a capture at ``altitude`` is clear of obstacles.
    start : (3,) float
        Current position (m).
    altitude, budget_s, speed_h, speed_v, dwell_s : float
        Level altitude (m), budget (s), horizontal and vertical speeds (m/s), time per capture (s).
    obstacle_height : (rows, cols) float, optional
        Occluding heights (m) for the line-of-sight test (:func:`occluders`); None: every cell in a
        core counts as seen.
    view_half : (nr, nc), optional
        Half-size in cells of the area a capture is trusted to see with ``obstacle_height``
        (default ``half``).
    min_gain : int
        A capture must newly see at least this many required cells (e.g. one site's k x k);
        the cells only such captures would see are left out (``low_gain``).
    """
    req = np.asarray(required, dtype=bool)
    pending = req.copy()
    rows, cols = req.shape
    nr, nc = half
    start = np.asarray(start, dtype=np.float64)
    budget_cut = np.zeros_like(req)
    no_view = np.zeros_like(req)
    low_gain = np.zeros_like(req)
    covered = np.zeros_like(req)
    chosen: list[tuple[int, int]] = []
    tour = [start[:2].copy()]
    length = 0.0
    fixed = abs(float(start[2]) - altitude) / speed_v
    counts = box_sum(pending, nr, nc)
    order = np.asarray(order, dtype=np.int64)
    flat_pending = pending.reshape(-1)  # a view: follows every update of ``pending``
    pos = 0
    while pos < order.size:
        chunk = order[pos:pos + 4096]
        hit = np.flatnonzero(flat_pending[chunk])
        if not hit.size:
            pos += chunk.size
            continue
        pos += int(hit[0]) + 1
        i, j = divmod(int(chunk[hit[0]]), cols)
        r0, r1, c0, c1 = max(i - nr, 0), min(i + nr + 1, rows), max(j - nc, 0), min(j + nc + 1, cols)
        win = np.where(safe[r0:r1, c0:c1], counts[r0:r1, c0:c1], -1)
        if win.max() <= 0:
            no_view[i, j] = True
            pending[i, j] = False
            counts[r0:r1, c0:c1] -= 1
            continue
        ri, ci = np.nonzero(win > 0)
        d2 = (ri + r0 - i) ** 2 + (ci + c0 - j) ** 2
        key = -win[ri, ci].astype(np.int64) * (int(d2.max()) + 1) + d2  # most cells, then nearest
        tries = min(VIEWPOINT_TRIES if obstacle_height is not None else 1, key.size)
        top = np.argpartition(key, tries - 1)[:tries] if tries < key.size else np.arange(key.size)
        rank = top[np.argsort(key[top], kind="stable")]
        cand_i, cand_j = ri[rank] + r0, ci[rank] + c0
        if obstacle_height is not None:
            views = np.column_stack([*grid.cell_centre(cand_i, cand_j),
                                     np.full(cand_i.size, float(altitude))])
            sees = line_of_sight(views, np.full(cand_i.size, i), np.full(cand_i.size, j), obstacle_height,
                                 grid)
            if not sees.any():
                no_view[i, j] = True
                pending[i, j] = False
                counts[r0:r1, c0:c1] -= 1
                continue
            m = int(np.argmax(sees))
        else:
            m = 0
        pi, pj = int(cand_i[m]), int(cand_j[m])
        p = np.array(grid.cell_centre(pi, pj), dtype=np.float64)
        vr, vc = (nr, nc) if obstacle_height is None or view_half is None else view_half
        rr0, rr1, cc0, cc1 = max(pi - vr, 0), min(pi + vr + 1, rows), max(pj - vc, 0), min(pj + vc + 1, cols)
        seen = pending[rr0:rr1, cc0:cc1].copy()
        if obstacle_height is not None:
            wi, wj = np.nonzero(seen)
            seen[wi, wj] = line_of_sight((p[0], p[1], altitude), wi + rr0, wj + cc0, obstacle_height, grid)
        u0, u1 = max(pi - vr - nr, 0), min(pi + vr + nr + 1, rows)
        v0, v1 = max(pj - vc - nc, 0), min(pj + vc + nc + 1, cols)
        if int(seen.sum()) < min_gain:  # not worth a capture: these cells are left unseen
            low_gain[rr0:rr1, cc0:cc1] |= seen
            low_gain[i, j] = True
            pending[rr0:rr1, cc0:cc1] &= ~seen
            pending[i, j] = False
            counts[u0:u1, v0:v1] = box_sum_local(pending, nr, nc, u0, u1, v0, v1)
            continue
        # cheapest insertion into the open path
        t = np.asarray(tour)
        add_end = float(np.hypot(*(t[-1] - p)))
        if len(t) > 1:
            seg = np.hypot(*np.diff(t, axis=0).T)
            ins = np.hypot(*(t[:-1] - p).T) + np.hypot(*(t[1:] - p).T) - seg
            k = int(np.argmin(ins))
            inc, insert_at = (float(ins[k]), k + 1) if ins[k] < add_end else (add_end, len(t))
        else:
            inc, insert_at = add_end, 1
        est = fixed + (length + inc) / speed_h + (len(chosen) + 1) * dwell_s
        if est > budget_s:
            budget_cut = pending.copy()  # this cell and every later one still uncovered
            break
        tour.insert(insert_at, p)
        length += inc
        chosen.append((pi, pj))
        covered[rr0:rr1, cc0:cc1] |= seen
        pending[rr0:rr1, cc0:cc1] &= ~seen
        counts[u0:u1, v0:v1] = box_sum_local(pending, nr, nc, u0, u1, v0, v1)
    cells = np.array(chosen, dtype=np.int64).reshape(-1, 2)
    pts = np.column_stack(grid.cell_centre(cells[:, 0], cells[:, 1])) if len(cells) else np.zeros((0, 2))
    perm = order_path(pts, start[:2])
    cells, pts = cells[perm], pts[perm]
    est = fixed + path_length(pts, start[:2]) / speed_h + len(pts) * dwell_s if len(pts) else 0.0
    return Coverage(cells, pts, covered & req, budget_cut, no_view, low_gain & req, float(est))
