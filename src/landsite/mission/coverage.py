"""Coverage of a ranked set of cells at one level: capture points within a flight-time budget."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landsite.grid import Grid
from landsite.mission.geometry import line_of_sight, order_path, path_length, travel_time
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
    exceed ``budget_s`` ends the level: it and every later, uncovered cell are cut (the first point
    is always taken, so a batch always flies at least one capture).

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
    plan = _Planning(np.asarray(required, dtype=bool), grid, half, safe, np.asarray(start, dtype=np.float64),
                     altitude, speed_h, speed_v, dwell_s, obstacle_height,
                     half if obstacle_height is None or view_half is None else view_half, min_gain)
    for i, j in plan.next_required(np.asarray(order, dtype=np.int64)):
        candidates = plan.viewpoints(i, j)
        if candidates is None:
            plan.drop(i, j, plan.no_view)
            continue
        pi, pj = candidates
        seen = plan.seen_from(pi, pj)
        if int(seen.sum()) < plan.min_gain:  # not worth a capture: these cells are left unseen
            plan.leave_out(i, j, pi, pj, seen)
            continue
        if not plan.add(pi, pj, seen, budget_s):
            break  # this cell and every later one still uncovered are cut by the budget
    return plan.result()


class _Planning:
    """The state of one :func:`plan_coverage` run, and its steps."""

    def __init__(self, required, grid: Grid, half, safe, start, altitude: float, speed_h: float,
                 speed_v: float, dwell_s: float, obstacle_height, view_half, min_gain: int) -> None:
        self.req, self.grid, self.clear, self.start = required, grid, safe, start
        self.altitude, self.dwell_s = float(altitude), float(dwell_s)
        self.speed_h, self.speed_v = float(speed_h), float(speed_v)
        self.obstacles, self.min_gain = obstacle_height, int(min_gain)
        self.nr, self.nc = half
        self.vr, self.vc = view_half
        self.pending = required.copy()
        self.no_view = np.zeros_like(required)
        self.low_gain = np.zeros_like(required)
        self.covered = np.zeros_like(required)
        self.budget_cut = np.zeros_like(required)
        self.chosen: list[tuple[int, int]] = []
        self.tour = [start[:2].copy()]
        self.length = 0.0
        self.climb = abs(float(start[2]) - self.altitude)
        self.counts = box_sum(self.pending, self.nr, self.nc)

    def next_required(self, order: np.ndarray):
        """The still-pending required cells (i, j), best ranked first (skips covered ones)."""
        flat = self.pending.reshape(-1)  # a view: follows every update of ``pending``
        cols = self.req.shape[1]
        pos = 0
        while pos < order.size:
            chunk = order[pos:pos + 4096]
            hit = np.flatnonzero(flat[chunk])
            if not hit.size:
                pos += chunk.size
                continue
            pos += int(hit[0]) + 1
            yield divmod(int(chunk[hit[0]]), cols)

    def _window(self, i: int, j: int, hr: int, hc: int) -> tuple[int, int, int, int]:
        rows, cols = self.req.shape
        return max(i - hr, 0), min(i + hr + 1, rows), max(j - hc, 0), min(j + hc + 1, cols)

    def viewpoints(self, i: int, j: int) -> tuple[int, int] | None:
        """The clear capture cell whose core holds (i, j) and the most pending cells (ties: nearest),
        with a line of sight to (i, j) when there is an obstacle map; None if there is none."""
        r0, r1, c0, c1 = self._window(i, j, self.nr, self.nc)
        win = np.where(self.clear[r0:r1, c0:c1], self.counts[r0:r1, c0:c1], -1)
        if win.max() <= 0:
            return None
        ri, ci = np.nonzero(win > 0)
        d2 = (ri + r0 - i) ** 2 + (ci + c0 - j) ** 2
        key = -win[ri, ci].astype(np.int64) * (int(d2.max()) + 1) + d2  # most cells, then nearest
        tries = min(VIEWPOINT_TRIES if self.obstacles is not None else 1, key.size)
        top = np.argpartition(key, tries - 1)[:tries] if tries < key.size else np.arange(key.size)
        rank = top[np.argsort(key[top], kind="stable")]
        cand_i, cand_j = ri[rank] + r0, ci[rank] + c0
        if self.obstacles is None:
            return int(cand_i[0]), int(cand_j[0])
        views = np.column_stack([*self.grid.cell_centre(cand_i, cand_j), np.full(cand_i.size, self.altitude)])
        sees = line_of_sight(views, np.full(cand_i.size, i), np.full(cand_i.size, j), self.obstacles,
                             self.grid)
        if not sees.any():
            return None
        m = int(np.argmax(sees))
        return int(cand_i[m]), int(cand_j[m])

    def seen_from(self, pi: int, pj: int) -> np.ndarray:
        """The pending cells a capture above cell (pi, pj) sees (its view window, lines of sight)."""
        rr0, rr1, cc0, cc1 = self._window(pi, pj, self.vr, self.vc)
        seen = self.pending[rr0:rr1, cc0:cc1].copy()
        if self.obstacles is not None:
            p = self.grid.cell_centre(pi, pj)
            wi, wj = np.nonzero(seen)
            seen[wi, wj] = line_of_sight((float(p[0]), float(p[1]), self.altitude), wi + rr0, wj + cc0,
                                         self.obstacles, self.grid)
        return seen

    def _forget(self, pi: int, pj: int, seen: np.ndarray) -> None:
        """The cells ``seen`` from (pi, pj) are pending no more; refresh the counts around them."""
        rr0, rr1, cc0, cc1 = self._window(pi, pj, self.vr, self.vc)
        self.pending[rr0:rr1, cc0:cc1] &= ~seen
        u0, u1, v0, v1 = self._window(pi, pj, self.vr + self.nr, self.vc + self.nc)
        self.counts[u0:u1, v0:v1] = box_sum_local(self.pending, self.nr, self.nc, u0, u1, v0, v1)

    def drop(self, i: int, j: int, why: np.ndarray) -> None:
        """Give up on cell (i, j), marking it in ``why``."""
        why[i, j] = True
        self.pending[i, j] = False
        r0, r1, c0, c1 = self._window(i, j, self.nr, self.nc)
        self.counts[r0:r1, c0:c1] -= 1

    def leave_out(self, i: int, j: int, pi: int, pj: int, seen: np.ndarray) -> None:
        """Only a low-gain capture would see (i, j): leave it and the cells that capture sees."""
        rr0, rr1, cc0, cc1 = self._window(pi, pj, self.vr, self.vc)
        self.low_gain[rr0:rr1, cc0:cc1] |= seen
        self.low_gain[i, j] = True
        self.pending[i, j] = False
        self._forget(pi, pj, seen)

    def add(self, pi: int, pj: int, seen: np.ndarray, budget_s: float) -> bool:
        """Insert the capture above (pi, pj) where it lengthens the open path least; False (and the
        pending cells cut) when that would take the estimated time over ``budget_s``. The first
        capture is always taken: a batch's budget counts from where it starts."""
        p = np.array(self.grid.cell_centre(pi, pj), dtype=np.float64)
        t = np.asarray(self.tour)
        add_end = float(np.hypot(*(t[-1] - p)))
        if len(t) > 1:
            seg = np.hypot(*np.diff(t, axis=0).T)
            ins = np.hypot(*(t[:-1] - p).T) + np.hypot(*(t[1:] - p).T) - seg
            k = int(np.argmin(ins))
            inc, insert_at = (float(ins[k]), k + 1) if ins[k] < add_end else (add_end, len(t))
        else:
            inc, insert_at = add_end, 1
        est = (travel_time(self.length + inc, self.climb, self.speed_h, self.speed_v)
               + (len(self.chosen) + 1) * self.dwell_s)
        if est > budget_s and self.chosen:
            self.budget_cut = self.pending.copy()
            return False
        self.tour.insert(insert_at, p)
        self.length += inc
        self.chosen.append((pi, pj))
        rr0, rr1, cc0, cc1 = self._window(pi, pj, self.vr, self.vc)
        self.covered[rr0:rr1, cc0:cc1] |= seen
        self._forget(pi, pj, seen)
        return True

    def result(self) -> Coverage:
        """The captures in flying order (nearest neighbour + 2-opt from the start) and what was left out."""
        cells = np.array(self.chosen, dtype=np.int64).reshape(-1, 2)
        pts = (np.column_stack(self.grid.cell_centre(cells[:, 0], cells[:, 1])) if len(cells)
               else np.zeros((0, 2)))
        perm = order_path(pts, self.start[:2])
        cells, pts = cells[perm], pts[perm]
        est = (travel_time(path_length(pts, self.start[:2]), self.climb, self.speed_h, self.speed_v)
               + len(pts) * self.dwell_s if len(pts) else 0.0)
        return Coverage(cells, pts, self.covered & self.req, self.budget_cut, self.no_view,
                        self.low_gain & self.req, float(est))
