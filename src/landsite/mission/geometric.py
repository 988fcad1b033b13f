"""The ``geometric`` baseline: PX4-Avoidance's ``safe_landing_planner`` on the depth image alone.

A re-implementation, in NumPy, of the two nodes of PX4-Avoidance's safe landing planner (no
semantics, no prior map of labels):

* **the grid** (``safe_landing_planner.cpp``): a square grid of ``grid_size`` = 10 m of
  ``cell_size`` = 0.25 m cells around the vehicle. Each depth frame's points are binned by (x, y);
  each cell holds its point count and the mean and (population) variance of the points' heights.
  Mean and variance are blended over time, ``alpha`` * previous + (1 - alpha) * current
  (alpha = 0.9); the count is the current frame's. A cell is landable when it has at least
  ``n_points_threshold`` points and a height standard deviation of at most ``std_dev_threshold``
  = 0.2 m. Then the **neighbourhood test** over the (2 ``smoothing_size`` + 1)^2 = 11 x 11 cells
  around each cell (outside the grid: not landable, height 0) *replaces* that verdict: a cell is
  landable when more than ``min_n_land_cells`` = 70 of the 121 are, and at most
  ``max_n_mean_diff_cells`` = 70 have a mean height that differs from the cell's by more than
  ``mean_diff_thr`` = 0.1 m (:func:`classify`).
* **the waypoint generator** (``waypoint_generator.cpp``), a state machine (:data:`TRANSITIONS`,
  flown over a simulator by :class:`landsite.mission.geometric_run.GeometricMission`):
  GOTO the destination above the obstacles; ALTITUDE_CHANGE until the drone is ``loiter_height``
  = 8 m (within ``vertical_range_error`` = 0.5 m) above the ground there, the 80th percentile of the
  cell means over the central (2 ``smoothing_land_cell`` + 1)^2 = 13 x 13 cells; LOITER while 20
  grids vote, per cell, h = ``beta`` h + (1 - beta) landable (beta = 0.9, h = 0 at the start);
  EVALUATE_GRID: a cell can land where h > ``can_land_thr`` = 0.4, and the drone lands where a
  circular mask of 13 x 13 cells (centre distance < 6.5 cells) is wholly can-land, looking at the
  patch under the drone first, then at patches shifted by 1 ... 13 cells along the 8 compass
  directions (E, NE, N, NW, W, SW, S, SE, nearest first); GOTO_LAND over its centre and LAND
  straight down. When no patch passes, the drone flies a square spiral around the first loiter
  point: rings of ``spiral_width`` * 2 * ``smoothing_land_cell`` * ``cell_size`` = 6 m, ring r at
  6 r m, 8 points per ring in the same compass order, and repeats ALTITUDE_CHANGE, LOITER and
  EVALUATE_GRID at each.

Parameters are PX4's defaults (``SafeLandingPlannerNode.cfg``, ``WaypointGeneratorNode.cfg``) under
their PX4 names, in :class:`SlpParams`; only ``n_points_threshold`` differs (below).

Differences from PX4, and why
-----------------------------
1. **Camera and frames.** Our camera is a nadir RGB-D camera, 640 x 480 px, HFOV 90 deg, and frames
   are discrete captures (``sim.capture()``, 0.2 s hover each), not a point cloud at sensor rate.
   Points are back-projected with the frame's navigation transform
   (:func:`landsite.sensing.camera.back_project_image`); PX4 transforms its cloud with the vehicle's
   estimated pose in the same way. At 8 m our footprint (16 m x 12 m) covers the whole 10 m grid.
   Captures keep the north-up yaw of every strategy (``CAPTURE_YAW``); PX4 turns towards its goal,
   which changes nothing for a grid aligned with the world.
2. **n_points_threshold = 50, not 100.** A 0.25 m cell 8 m below our camera holds exactly
   (0.25 fx / 8)^2 = 100 points, and 88 at 8.5 m (the edge of ``vertical_range_error``); with the
   navigation's attitude error a capture at 8 m gives the central cells 81 ... 100. PX4's 100 would
   make every cell's verdict hinge on a few cm of altitude and a fraction of a degree. PX4's 100 is
   its setting for a real-world depth camera with several hundred points per cell (its simulation
   preset, ``slpn.yaml``, uses 1); we take half our nominal count, which still rejects cells mostly
   hidden (behind a wall, off the edge of the view).
3. **The grid is fixed at the hover setpoint.** PX4 re-centres its grid on the vehicle's position
   estimate at every cloud and blends cell by index, so cells slide by the vehicle's drift. Ours is
   axis-aligned like PX4's (ENU) and centred on the setpoint of the current hover point
   (:func:`local_grid`); the blend only ever mixes views of the same place.
4. **The blend starts at each hover altitude.** PX4 descends at 0.7 m/s at sensor rate, so when it
   starts to loiter its blended grid has long forgotten the views from higher up (0.9^n over
   hundreds of clouds) and holds the steady state of views at the loiter height. We capture only
   the frames we decide on, so the blend restarts (from the first frame, not from zeros) after every
   move, and its state at LOITER is that steady state. A cell without points in a frame keeps its
   blended mean and variance (PX4 blends it towards its reset value 0).
5. **ALTITUDE_CHANGE in steps.** PX4 creeps at 0.7 m/s and re-estimates the ground from every
   cloud; we fly straight to ground + ``loiter_height`` (at the flight model's 3 m/s, as LAND
   descends too) and capture again, at most 8 times per hover point
   (:data:`landsite.mission.geometric_run.MAX_ALTITUDE_STEPS`; PX4 has no limit). The ground
   percentile is taken over the cells with points (PX4 includes the empty cells' 0).
6. **Votes.** PX4 votes with the grid published one cycle earlier; we vote each frame's own grid:
   the ``decision_frames`` = 20 frames after the one that found the drone in range (PX4 counts grid
   sequence numbers 1 ... 20 after that grid, the same 20).
7. **Landing point.** The centre of the mask's centre cell; PX4 adds the patch's offset to the
   vehicle position, 1/2 cell from that centre.
8. **Flying between points.** Transits climb above the operator's prior DSM plus
   ``mission.transit_margin`` (:func:`landsite.mission.geometry.transit`), as every strategy's do;
   PX4 flies the spiral at the loiter altitude and relies on the avoidance stack. A spiral point is
   never approached below that clearance (ALTITUDE_CHANGE then descends on the depth data).
9. **End of the search.** PX4's spiral never ends. Ours skips points outside the area, reports
   ``no_site`` once a whole ring lies outside, and ``aborted`` when ``mission.time_budget_s`` or
   ``mission.energy_budget_j`` is spent, like every strategy.

What follows from the rules (and :mod:`tests.test_geometric` pins): a straight step is refused only
through the cells it cuts. The cells along it mix both levels, so their mean differs from both sides;
for a 0.5 m step that is more than 0.1 m when 20 to 80 % of the cell lies on either side, and the
column is then not landable. A step along cell edges leaves at most 55 of a neighbour's 121 cells
different and passes: whether the rules refuse a straight 0.5 m step depends on where the cell
edges fall (they do for 60 % of the offsets). And with no semantics, a flat roof, road or pond is as
landable as a plaza.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from landsite.errors import InputError
from landsite.grid import Grid
from landsite.mission.states import table_transition

#: The square spiral's and the patch search's compass order, (east, north) unit steps (PX4's
#: ``exploration_pattern``): E, NE, N, NW, W, SW, S, SE.
PATTERN: tuple[tuple[int, int], ...] = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1),
                                        (1, -1))


@dataclass(frozen=True)
class SlpParams:
    """The planner's parameters: PX4's defaults under PX4's names (units m, counts of cells).

    Attributes
    ----------
    n_points_threshold : int, least points of a landable cell (PX4 100; see the module docstring)
    std_dev_threshold : float, largest height standard deviation of a landable cell (m)
    smoothing_size : int, half-size of the neighbourhood test's window (cells; 0: no test)
    mean_diff_thr : float, a neighbour's mean height "differs" beyond this (m)
    max_n_mean_diff_cells : int, most differing cells in a landable cell's window
    min_n_land_cells : int, a landable cell's window holds more landable cells than this
    grid_size : float, edge of the square grid around the drone (m)
    cell_size : float, edge of a cell (m)
    alpha : float, weight of the past in the blend of means and variances
    can_land_thr : float, a cell can land when its vote exceeds this
    loiter_height : float, height of the loiter above the ground (m)
    smoothing_land_cell : int, half-size of the landing mask (cells)
    beta : float, weight of the past in the vote
    vertical_range_error : float, tolerance on the loiter height (m)
    spiral_width : float, factor of the spiral's ring spacing
    decision_frames : int, frames that vote at each hover point (PX4: 20 grid sequence numbers)
    ground_percentile : float, percentile of the central cell means taken as the ground (PX4: 80)
    """

    n_points_threshold: int = 50
    std_dev_threshold: float = 0.2
    smoothing_size: int = 5
    mean_diff_thr: float = 0.1
    max_n_mean_diff_cells: int = 70
    min_n_land_cells: int = 70
    grid_size: float = 10.0
    cell_size: float = 0.25
    alpha: float = 0.9
    can_land_thr: float = 0.4
    loiter_height: float = 8.0
    smoothing_land_cell: int = 6
    beta: float = 0.9
    vertical_range_error: float = 0.5
    spiral_width: float = 2.0
    decision_frames: int = 20
    ground_percentile: float = 80.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            lo, hi = _RANGES[f.name]
            integral = f.type == "int"
            if (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                    or (integral and v != int(v)) or not lo <= v <= hi):
                kind = "an integer" if integral else "a number"
                raise InputError(f"SlpParams.{f.name} must be {kind} in [{lo:g}, {hi:g}], got {v!r}")
        if self.cells < 2 * self.smoothing_land_cell + 1:
            raise InputError(f"the landing mask ({2 * self.smoothing_land_cell + 1} cells) does not fit "
                             f"the {self.cells}-cell grid (grid_size {self.grid_size:g} m, cell_size "
                             f"{self.cell_size:g} m)")

    @property
    def cells(self) -> int:
        """Cells along the grid's edge, ceil(grid_size / cell_size)."""
        return math.ceil(self.grid_size / self.cell_size - 1e-9)


#: Allowed ranges (PX4's .cfg ranges; ``smoothing_size`` 0 turns the test off as PX4's -1 does).
_RANGES = {"n_points_threshold": (0, 5000), "std_dev_threshold": (0, 1), "smoothing_size": (0, 100),
           "mean_diff_thr": (0, 1), "max_n_mean_diff_cells": (0, 100), "min_n_land_cells": (0, 100),
           "grid_size": (1, 20), "cell_size": (0.1, 10), "alpha": (0, 1), "can_land_thr": (0, 1),
           "loiter_height": (1, 12), "smoothing_land_cell": (0, 100), "beta": (0, 1),
           "vertical_range_error": (0, 4), "spiral_width": (1, 10), "decision_frames": (1, 1000),
           "ground_percentile": (0, 100)}

#: PX4-Avoidance's defaults (with our n_points_threshold).
PX4_DEFAULTS = SlpParams()
#: PX4-Avoidance's simulation preset: what its Gazebo launch file loads over the defaults
#: (``n_points_threshold`` 1, for the simulator's dense, exact depth; ``loiter_height`` 7 m).
PX4_SIMULATION = SlpParams(n_points_threshold=1, loiter_height=7.0)


# --------------------------------------------------------------------------------------------
# The grid: statistics, blend, classification
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CellStats:
    """Per-cell statistics of the local grid, each (n, n), rows northward.

    Attributes
    ----------
    count : int64, points in the cell (of the latest frame)
    mean : float64, mean height of its points (m); NaN where the cell never had a point
    var : float64, population variance of the heights (m^2); NaN where the cell never had a point
    """

    count: np.ndarray
    mean: np.ndarray
    var: np.ndarray


def local_grid(x: float, y: float, params: SlpParams = PX4_DEFAULTS) -> Grid:
    """The ``grid_size`` m square grid of ``cell_size`` cells centred on (x, y) m.

    Cell (n // 2, n // 2) has its south-west corner at (x, y), as PX4's centre cell has.

    >>> local_grid(100.0, 50.0)
    Grid(x0=95.0, y0=45.0, cell_size=0.25, rows=40, cols=40, crs=None)
    """
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError(f"grid centre must be finite (x, y) m, got ({x!r}, {y!r})")
    n = params.cells
    return Grid(float(x) - n // 2 * params.cell_size, float(y) - n // 2 * params.cell_size,
                params.cell_size, n, n)


def cell_statistics(points: np.ndarray, grid: Grid) -> CellStats:
    """Count, mean and population variance of the heights of ``points`` binned into ``grid``.

    ``points`` is (..., 3) world points (m); rows with a NaN and points outside the grid are
    dropped. The result equals Welford's running update, point by point, as PX4 computes it; here it
    is two passes over the binned points (mean, then squared deviations), as stable and vectorised.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise InputError(f"points must be (..., 3) world points in m, got shape {p.shape}")
    p = p.reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    i, j, inside = grid.world_to_cell(p[:, 0], p[:, 1])
    flat = (i * grid.cols + j)[inside]
    z = p[inside, 2]
    count = np.bincount(flat, minlength=grid.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(flat, weights=z, minlength=grid.size) / count
        dev = z - mean[flat]
        var = np.bincount(flat, weights=dev * dev, minlength=grid.size) / count
    return CellStats(count.reshape(grid.shape), mean.reshape(grid.shape), var.reshape(grid.shape))


def blend(previous: CellStats | None, current: CellStats, alpha: float) -> CellStats:
    """PX4's temporal blend: mean and variance ``alpha`` * previous + (1 - alpha) * current.

    The count is the current frame's. A cell seen for the first time takes the current values; a
    cell without points now keeps the previous ones. ``previous`` None: the blend starts here.
    """
    if not 0.0 <= alpha <= 1.0:
        raise InputError(f"alpha must be in [0, 1], got {alpha!r}")
    if previous is None:
        return current
    if previous.mean.shape != current.mean.shape:
        raise InputError(f"cannot blend grids of shapes {previous.mean.shape} and {current.mean.shape}")
    now = current.count > 0
    had = np.isfinite(previous.mean)

    def mix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.where(now, np.where(had, alpha * a + (1.0 - alpha) * b, b), a)

    return CellStats(current.count, mix(previous.mean, current.mean), mix(previous.var, current.var))


def landable(stats: CellStats, params: SlpParams = PX4_DEFAULTS) -> np.ndarray:
    """(n, n) bool: at least ``n_points_threshold`` points and std <= ``std_dev_threshold`` m."""
    with np.errstate(invalid="ignore"):
        return (stats.count >= params.n_points_threshold) & (np.sqrt(stats.var) <= params.std_dev_threshold)


def neighbourhood(land: np.ndarray, mean: np.ndarray, params: SlpParams = PX4_DEFAULTS) -> np.ndarray:
    """PX4's neighbourhood test, which replaces each cell's verdict: (n, n) bool.

    In the (2 s + 1)^2 window around each cell (s = ``smoothing_size``; outside the grid counts as
    not landable with height 0 m, a cell without points has height 0 m, PX4's reset value), more
    than ``min_n_land_cells`` cells are ``land`` and at most ``max_n_mean_diff_cells`` have a mean
    differing from the cell's by more than ``mean_diff_thr`` m. s = 0: ``land`` unchanged.
    """
    land = np.asarray(land, dtype=bool)
    mean = np.asarray(mean, dtype=np.float64)
    if land.ndim != 2 or land.shape != mean.shape:
        raise InputError(f"land and mean must be equal 2-D shapes, got {land.shape} and {mean.shape}")
    s = params.smoothing_size
    if s == 0:
        return land.copy()
    w = 2 * s + 1
    h = np.nan_to_num(mean, nan=0.0)
    n_land = sliding_window_view(np.pad(land.astype(np.int64), s), (w, w)).sum(axis=(-2, -1))
    window = sliding_window_view(np.pad(h, s), (w, w))
    n_diff = (np.abs(window - h[:, :, None, None]) > params.mean_diff_thr).sum(axis=(-2, -1))
    return (n_land > params.min_n_land_cells) & (n_diff <= params.max_n_mean_diff_cells)


def classify(stats: CellStats, params: SlpParams = PX4_DEFAULTS) -> np.ndarray:
    """(n, n) bool, PX4's ``isLandingPossible``: :func:`landable`, then :func:`neighbourhood`."""
    return neighbourhood(landable(stats, params), stats.mean, params)


# --------------------------------------------------------------------------------------------
# The waypoint generator's decisions
# --------------------------------------------------------------------------------------------


def vote(h: np.ndarray, land: np.ndarray, beta: float) -> np.ndarray:
    """One vote per cell: ``beta`` h + (1 - ``beta``) land, (n, n) float64."""
    if not 0.0 <= beta <= 1.0:
        raise InputError(f"beta must be in [0, 1], got {beta!r}")
    return beta * np.asarray(h, dtype=np.float64) + (1.0 - beta) * np.asarray(land, dtype=np.float64)


def landing_mask(half: int) -> np.ndarray:
    """(2 half + 1)^2 bool: cells whose centre lies closer than half + 1/2 cells to the centre's.

    >>> landing_mask(6).sum(), landing_mask(6)[6].all(), landing_mask(6)[0, 3]
    (np.int64(137), np.True_, np.False_)
    """
    if isinstance(half, bool) or not isinstance(half, int | np.integer) or half < 0:
        raise InputError(f"mask half-size must be an integer >= 0 cells, got {half!r}")
    o = np.arange(-half, half + 1)
    return np.hypot(o[:, None], o[None, :]) < half + 0.5


def find_patch(can_land: np.ndarray, mask: np.ndarray) -> tuple[int, int] | None:
    """Centre cell (row, col) of the first patch whose ``mask`` cells all can land, or None.

    First the patch centred on cell (n // 2, n // 2), under the drone; then, for i = 1, 2, ...,
    (1 + n - m) // 2 - 1 (m the mask's edge: 1 ... 13 for PX4's grid), the patches shifted by i cells
    along each direction of :data:`PATTERN` in turn.
    """
    can_land = np.asarray(can_land, dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    n, m = can_land.shape[0], mask.shape[0]
    if can_land.ndim != 2 or can_land.shape[1] != n or mask.shape != (m, m) or m % 2 == 0 or m > n:
        raise InputError(f"find_patch needs a square grid and a smaller odd square mask, got "
                         f"{can_land.shape} and {mask.shape}")
    half, c = m // 2, n // 2

    def fits(r: int, q: int) -> bool:
        if r - half < 0 or q - half < 0 or r + half >= n or q + half >= n:
            return False
        return bool(np.all(can_land[r - half:r + half + 1, q - half:q + half + 1][mask]))

    if fits(c, c):
        return c, c
    for i in range(1, (1 + n - m) // 2):
        for de, dn in PATTERN:
            if fits(c + dn * i, c + de * i):
                return c + dn * i, c + de * i
    return None


def ground_height(mean: np.ndarray, half: int, percentile: float = 80.0) -> float | None:
    """The ground under the drone (m): the ``percentile`` of the cell means over the central
    (2 half + 1)^2 cells, by PX4's rank round(p / 100 N) among the N cells with points; None if none.

    >>> ground_height(np.arange(25.0).reshape(5, 5), 1)
    17.0
    """
    mean = np.asarray(mean, dtype=np.float64)
    if not 0.0 <= percentile <= 100.0:
        raise InputError(f"percentile must be in [0, 100], got {percentile!r}")
    c = mean.shape[0] // 2
    if mean.ndim != 2 or c - half < 0 or c + half >= mean.shape[1]:
        raise InputError(f"a central {2 * half + 1}-cell square does not fit a grid of shape {mean.shape}")
    v = mean[c - half:c + half + 1, c - half:c + half + 1]
    v = np.sort(v[np.isfinite(v)])
    if not v.size:
        return None
    return float(v[min(math.floor(percentile / 100.0 * v.size + 0.5), v.size - 1)])


def spiral_goal(anchor, n: int, params: SlpParams = PX4_DEFAULTS) -> tuple[float, float]:
    """(x, y) m of the n-th point (n = 0, 1, ...) of the square spiral around ``anchor`` (x, y) m.

    Ring r = 1 + n // 8 at r ``spiral_width`` 2 ``smoothing_land_cell`` ``cell_size`` m (6 r m with
    PX4's defaults), direction :data:`PATTERN` [n % 8].

    >>> [spiral_goal((0.0, 0.0), n) for n in (0, 1, 8)]
    [(6.0, 0.0), (6.0, 6.0), (12.0, 0.0)]
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise InputError(f"spiral index must be an integer >= 0, got {n!r}")
    d = params.spiral_width * (1 + n // 8) * 2 * params.smoothing_land_cell * params.cell_size
    de, dn = PATTERN[n % 8]
    return float(anchor[0]) + de * d, float(anchor[1]) + dn * d


def next_spiral_index(anchor, after: int, bounds: tuple[float, float, float, float],
                      params: SlpParams = PX4_DEFAULTS) -> int | None:
    """The first spiral index > ``after`` whose point lies inside ``bounds`` (x_min, y_min, x_max,
    y_max) m; None once a whole ring lies outside (every later ring then does too).

    >>> next_spiral_index((3.0, 3.0), -1, (0.0, 0.0, 20.0, 20.0))  # E is inside
    0
    >>> next_spiral_index((3.0, 3.0), 2, (0.0, 0.0, 20.0, 20.0))   # NW, W, SW, S, SE are outside
    8
    >>> next_spiral_index((3.0, 3.0), 9, (0.0, 0.0, 10.0, 10.0)) is None
    True
    """
    x0, y0, x1, y1 = bounds
    n = after + 1
    while True:
        ring = range(n - n % 8, n - n % 8 + 8)
        inside = [k for k in ring if x0 <= spiral_goal(anchor, k, params)[0] <= x1
                  and y0 <= spiral_goal(anchor, k, params)[1] <= y1]
        if not inside:
            return None
        later = [k for k in inside if k >= n]
        if later:
            return later[0]
        n = ring.stop


def patch_cells(local: Grid, centre: tuple[int, int], mask: np.ndarray, grid: Grid) -> list[list[int]]:
    """Cells [i, j] of ``grid`` (the 2 m belief grid) that the mask's cells of ``local``, centred on
    cell ``centre`` (row, col), overlap; sorted."""
    half = mask.shape[0] // 2
    r, c = np.nonzero(mask)
    r, c = r + centre[0] - half, c + centre[1] - half
    eps = 1e-9 * local.cell_size
    xs = local.x0 + c * local.cell_size
    ys = local.y0 + r * local.cell_size
    out = set()
    for dx in (eps, local.cell_size - eps):
        for dy in (eps, local.cell_size - eps):
            i, j, inside = grid.world_to_cell(xs + dx, ys + dy)
            out.update(zip(i[inside].tolist(), j[inside].tolist(), strict=True))
    return [[a, b] for a, b in sorted(out)]


# --------------------------------------------------------------------------------------------
# The state machine
# --------------------------------------------------------------------------------------------


class State(enum.Enum):
    """PX4's states (``SLPState``) and the end states; the last four end a mission."""

    GOTO = "goto"
    ALTITUDE_CHANGE = "altitude_change"
    LOITER = "loiter"
    EVALUATE_GRID = "evaluate_grid"
    GOTO_LAND = "goto_land"
    LAND = "land"
    LANDED = "landed"
    NO_SITE = "no_site"
    ABORTED = "aborted"
    COLLISION = "collision"


class Event(enum.Enum):
    """What moves the state machine."""

    ARRIVED = "arrived"            # over the goal
    ALTITUDE_STEP = "altitude_step"  # not at the loiter height yet: moved, look again
    IN_RANGE = "in_range"          # at the loiter height above the ground
    UNSETTLED = "unsettled"        # no ground seen, or too many altitude changes: next spiral point
    VOTED = "voted"                # decision_frames frames voted
    PATCH_FOUND = "patch_found"
    NO_PATCH = "no_patch"          # next spiral point
    EXHAUSTED = "exhausted"        # the spiral left the area
    TOUCHED_DOWN = "touched_down"
    BUDGET_SPENT = "budget_spent"
    COLLIDED = "collided"


END_STATES = frozenset({State.LANDED, State.NO_SITE, State.ABORTED, State.COLLISION})
#: States in which the budget is checked and a collision can happen (LAND is committed).
FLYING_STATES = tuple(s for s in State if s not in END_STATES and s is not State.LAND)

_S, _E = State, Event
#: The state machine: (state, event) -> next state (PX4's ``chooseNextState`` plus the end states).
TRANSITIONS: dict[tuple[State, Event], State] = {
    (_S.GOTO, _E.ARRIVED): _S.ALTITUDE_CHANGE,
    (_S.GOTO, _E.EXHAUSTED): _S.NO_SITE,
    (_S.ALTITUDE_CHANGE, _E.ALTITUDE_STEP): _S.ALTITUDE_CHANGE,
    (_S.ALTITUDE_CHANGE, _E.IN_RANGE): _S.LOITER,
    (_S.ALTITUDE_CHANGE, _E.UNSETTLED): _S.GOTO,
    (_S.LOITER, _E.VOTED): _S.EVALUATE_GRID,
    (_S.EVALUATE_GRID, _E.PATCH_FOUND): _S.GOTO_LAND,
    (_S.EVALUATE_GRID, _E.NO_PATCH): _S.GOTO,
    (_S.GOTO_LAND, _E.ARRIVED): _S.LAND,
    (_S.LAND, _E.TOUCHED_DOWN): _S.LANDED,
    (_S.LAND, _E.COLLIDED): _S.COLLISION,
    **{(s, _E.BUDGET_SPENT): _S.ABORTED for s in FLYING_STATES},
    **{(s, _E.COLLIDED): _S.COLLISION for s in FLYING_STATES},
}
del _S, _E


def transition(state: State, event: Event) -> State:
    """The state after ``event`` in ``state``; :class:`InputError` if the table has no such move."""
    return table_transition(TRANSITIONS, state, event)
