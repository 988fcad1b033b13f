"""The geometric baseline (landsite.mission.geometric, geometric_run): PX4's safe_landing_planner on
depth alone.

The cell statistics against hand computations, each classification rule with a success and a
failure, PX4-Avoidance's own planner scenarios (a flat centre in rough ground, a flat half, a box on
flat ground, the binning and the blend) with their expected results, the waypoint generator's
decisions against PX4's own test values, and closed loops over
hand-built worlds of rough rubble with flat plazas. Budget: about 30-40 s on two shared cores (the
closed loops render about 20 frames per hover point).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from landsite.app.fly import fly_mission
from landsite.app.strategies import STRATEGIES, get_strategy
from landsite.app.verdict import judge
from landsite.config import load_config
from landsite.errors import InputError
from landsite.experiments.montecarlo import row_of
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.mission.geometric import (
    END_STATES,
    PATTERN,
    PX4_DEFAULTS,
    PX4_SIMULATION,
    TRANSITIONS,
    CellStats,
    Event,
    SlpParams,
    State,
    blend,
    cell_statistics,
    classify,
    find_patch,
    ground_height,
    landable,
    landing_mask,
    local_grid,
    neighbourhood,
    next_spiral_index,
    patch_cells,
    spiral_goal,
    transition,
    vote,
)
from landsite.mission.geometric_run import GeometricMission, land_waypoint
from landsite.sim.embedded import EmbeddedSimulator
from landsite.world.city import City

N = PX4_DEFAULTS.cells  # 40 cells of 0.25 m


def _stats(count, mean, var) -> CellStats:
    shape = (N, N)
    return CellStats(np.broadcast_to(np.asarray(count, np.int64), shape).copy(),
                     np.broadcast_to(np.asarray(mean, float), shape).copy(),
                     np.broadcast_to(np.asarray(var, float), shape).copy())


def _welford(values):
    """PX4's computeOnlineMeanVariance, point by point: (mean, population variance)."""
    mean = var = 0.0
    for n, x in enumerate(values, start=1):
        new = (mean * (n - 1) + x) / n
        var = (var * (n - 1) + (x - mean) * (x - new)) / n
        mean = new
    return mean, var


# ---- the grid ------------------------------------------------------------------------------


def test_local_grid_is_centred_on_the_hover_point_as_px4s():
    g = local_grid(4.2, 3.9)
    assert (g.rows, g.cols, g.cell_size) == (40, 40, 0.25)
    assert (g.x0, g.y0) == pytest.approx((-0.8, -1.1))
    i, j, _ = g.world_to_cell(4.2 + 0.1, 3.9 + 0.1)
    assert (int(i), int(j)) == (20, 20)  # the centre cell starts at the hover point
    with pytest.raises(InputError, match="finite"):
        local_grid(math.nan, 0.0)


def test_cell_statistics_are_welfords_mean_and_variance_and_bin_like_px4():
    # GIVEN PX4's binning test: points in cells (0, 0), (9, 9) (six of them), (5, 3), and two outside
    g = Grid(-0.8, -1.1, 1.0, 10, 10)  # PX4's 10 m grid of 1 m cells around (4.2, 3.9)
    z99 = [1.065, 1.047, 1.134, 1.144, 1.104, 1.110]
    pts = np.array([[-4.6, -2.1, 1.213], [15.2, -13.4, 0.987],  # outside
                    [4.2, 3.9, 1.145], [-0.5, -1.0, 1.198], [8.9, 8.6, z99[0]], [4.2, 2.0, 1.287],
                    [9.1, 8.5, z99[1]], [8.7, 8.0, z99[2]], [8.7, 8.0, z99[3]], [8.7, 8.0, z99[4]],
                    [8.7, 8.0, z99[5]], [np.nan, 1.0, 1.0]])  # a NaN point drops
    # WHEN they are binned
    s = cell_statistics(pts, g)
    # THEN (rows are y, columns x) the counts, means and variances are Welford's
    assert s.count.sum() == 9 and s.count[0, 0] == 1 and s.count[9, 9] == 6 and s.count[3, 5] == 1
    assert s.mean[0, 0] == pytest.approx(1.198) and s.mean[3, 5] == pytest.approx(1.287)
    assert s.mean[5, 5] == pytest.approx(1.145)
    mean, var = _welford(z99)
    assert s.mean[9, 9] == pytest.approx(mean, rel=1e-12) and s.var[9, 9] == pytest.approx(var, rel=1e-9)
    assert s.var[9, 9] == pytest.approx(np.mean(np.square(z99)) - np.mean(z99) ** 2, abs=1e-9)
    assert s.var[0, 0] == 0.0
    # AND cells without points are unknown, not 0
    assert np.isnan(s.mean[1, 1]) and np.isnan(s.var[1, 1]) and s.count[1, 1] == 0


def test_cell_statistics_of_many_heights_match_the_two_pass_and_welford():
    rng = np.random.default_rng(3)
    z = rng.uniform(4.0, 10.0, 1000)
    pts = np.column_stack([np.full(1000, 0.3), np.full(1000, 0.6), z])
    s = cell_statistics(pts, Grid(0.0, 0.0, 4.0, 3, 3))
    mean, var = _welford(z)
    assert s.mean[0, 0] == pytest.approx(mean, rel=1e-12) and s.var[0, 0] == pytest.approx(var, rel=1e-9)
    assert s.var[0, 0] == pytest.approx(np.var(z), rel=1e-12)
    with pytest.raises(InputError, match=r"\(\.\.\., 3\)"):
        cell_statistics(np.zeros((5, 2)), Grid(0.0, 0.0, 4.0, 3, 3))


def test_blend_is_alpha_previous_plus_one_minus_alpha_current():
    # GIVEN PX4's combine test values, a cell seen for the first time and a cell not seen now
    prev = CellStats(np.array([[5, 5, 0, 3]]), np.array([[1.5, 5.15, np.nan, 2.0]]),
                     np.array([[0.01, 0.02, np.nan, 0.03]]))
    cur = CellStats(np.array([[7, 7, 4, 0]]), np.array([[1.0, 3.21, 0.7, np.nan]]),
                    np.array([[0.05, 0.04, 0.02, np.nan]]))
    b = blend(prev, cur, 0.9)
    assert b.mean[0, :2] == pytest.approx([0.9 * 1.5 + 0.1 * 1.0, 0.9 * 5.15 + 0.1 * 3.21])
    assert b.var[0, :2] == pytest.approx([0.9 * 0.01 + 0.1 * 0.05, 0.9 * 0.02 + 0.1 * 0.04])
    assert (b.mean[0, 2], b.var[0, 2]) == (0.7, 0.02)      # first view: taken as it is
    assert (b.mean[0, 3], b.var[0, 3]) == (2.0, 0.03)      # no points now: kept
    assert b.count.tolist() == [[7, 7, 4, 0]]              # the count is the current frame's
    assert blend(None, cur, 0.9) is cur
    # AND n identical frames after a first one leave the statistics where they are
    x = blend(cur, cur, 0.9)
    assert np.array_equal(x.mean, cur.mean, equal_nan=True)
    with pytest.raises(InputError, match="alpha"):
        blend(prev, cur, 1.5)


# ---- classification ------------------------------------------------------------------------


def test_a_cell_is_landable_with_enough_points_and_a_small_spread():
    s = CellStats(np.array([[50, 49, 100, 0]]), np.array([[0.0, 0.0, 0.0, np.nan]]),
                  np.array([[0.2 ** 2, 0.0, 0.201 ** 2, np.nan]]))
    assert landable(s).tolist() == [[True, False, False, False]]  # n >= 50 and std <= 0.2 m only


def _flat(land=True):
    return np.full((N, N), land), np.zeros((N, N))


def test_neighbourhood_accepts_a_flat_field_and_refuses_the_grid_border():
    land, mean = _flat()
    ok = neighbourhood(land, mean)
    assert ok[5:-5, 5:-5].all()
    # the border: 66 of the 121 cells lie inside the grid, not more than 70
    assert not ok[0].any() and not ok[:, -1].any()
    assert ok[1, 5:-5].all()  # 77 inside: more than 70


def test_neighbourhood_needs_more_than_70_landable_cells():
    land, mean = _flat(False)
    c = N // 2
    win = land[c - 5:c + 6, c - 5:c + 6].reshape(-1)
    win[:70] = True
    land[c - 5:c + 6, c - 5:c + 6] = win.reshape(11, 11)
    assert not neighbourhood(land, mean)[c, c]     # 70: refused
    land[c + 5, c + 5] = True
    assert neighbourhood(land, mean)[c, c]         # 71: accepted


def test_neighbourhood_allows_at_most_70_cells_of_another_height():
    land, mean = _flat()
    c = N // 2
    win = mean[c - 5:c + 6, c - 5:c + 6].reshape(-1)
    win[np.flatnonzero(np.arange(121) != 60)[:70]] = 0.11  # 70 of the cell's 120 neighbours
    mean[c - 5:c + 6, c - 5:c + 6] = win.reshape(11, 11)
    assert mean[c, c] == 0.0 and neighbourhood(land, mean)[c, c]      # 70 differ: accepted
    mean[c + 5, c + 5] = 0.11
    assert not neighbourhood(land, mean)[c, c]                        # 71 differ: refused
    mean[c - 5:c + 6, c - 5:c + 6] = np.where(mean[c - 5:c + 6, c - 5:c + 6] > 0, 0.09, 0.0)
    assert neighbourhood(land, mean)[c, c]                            # 0.09 m: no difference


def test_neighbourhood_replaces_the_cells_own_verdict_as_px4s_does():
    land, mean = _flat()
    c = N // 2
    land[c, c] = False  # a rough cell with the height of the field around it
    assert neighbourhood(land, mean)[c, c]
    mean[c, c] = 1.5    # a box: its height differs from all 120 neighbours
    assert not neighbourhood(land, mean)[c, c]
    assert neighbourhood(land, mean)[c, c + 1]
    no_test = SlpParams(smoothing_size=0)
    assert not neighbourhood(land, mean, no_test)[c, c] and neighbourhood(land, mean, no_test)[c, c + 1]


# ---- PX4-Avoidance's own planner scenarios (its safe-landing-planner unit tests), restated -------
# Its grid of 1 m cells 10 m wide around the drone; its negative smoothing size (no neighbourhood
# test) is our 0; the landing mask, which these tests do not use, is made to fit the small grid.


def _px4_case(**kw) -> SlpParams:
    return SlpParams(grid_size=10.0, cell_size=1.0, alpha=0.0, smoothing_land_cell=4, **kw)


def _uniform(rng, n, x, y, z_mean, z_sd):
    return np.column_stack([rng.uniform(*x, n), rng.uniform(*y, n), rng.normal(z_mean, z_sd, n)])


def test_px4_scenario_a_flat_centre_in_rough_ground_is_the_only_landable_area():
    # GIVEN PX4's "flat center": 3 m x 3 m of flat ground (sd 0.1 m) in the middle of rough ground
    # (sd 1 m) under a drone at (5, 5) m; 20 points a landable cell, no neighbourhood test
    rng = np.random.default_rng(10)
    params = _px4_case(smoothing_size=0, n_points_threshold=20, min_n_land_cells=20)
    rough = [(1000, (0, 9), (0, 3)), (1000, (0, 9), (6, 9)), (500, (0, 3), (3, 6)), (500, (6, 9), (3, 6))]
    pts = np.vstack([*(_uniform(rng, n, x, y, 0.0, 1.0) for n, x, y in rough),
                     _uniform(rng, 500, (3, 6), (3, 6), 0.0, 0.1)])
    land = classify(cell_statistics(pts, local_grid(5.0, 5.0, params)), params)
    # THEN exactly cells 3..5 x 3..5 can be landed on, as in PX4's test
    want = np.zeros((10, 10), bool)
    want[3:6, 3:6] = True
    assert np.array_equal(land, want)


def test_px4_scenario_a_flat_half_is_landable_and_the_rough_half_is_not():
    # GIVEN PX4's "flat bottom half": rough ground (mean 2 m, sd 1.5 m) west of x = 4.2 m and flat
    # ground (sd 0.05 m) east of it, under a drone at (4.2, 3.9) m; 4 points a landable cell
    rng = np.random.default_rng(10)
    params = _px4_case(smoothing_size=0, n_points_threshold=4, min_n_land_cells=4)
    pts = np.vstack([_uniform(rng, 1000, (-0.8, 4.2), (-1.1, 8.9), 2.0, 1.5),
                     _uniform(rng, 1000, (4.2, 9.2), (-1.1, 8.9), 0.0, 0.05)])
    land = classify(cell_statistics(pts, local_grid(4.2, 3.9, params)), params)
    # THEN the five western columns cannot be landed on and the five eastern ones can, every row
    assert not land[:, :5].any() and land[:, 5:].all()


def test_px4_scenario_a_box_on_flat_ground_is_refused_through_its_mean():
    # GIVEN PX4's "mean" test: flat ground (sd 0.05 m) with a 1.5 m box over the 1 m cell (4, 4),
    # a neighbourhood of 3 x 3 cells, at most one neighbour of another height
    rng = np.random.default_rng(10)
    params = _px4_case(smoothing_size=1, n_points_threshold=1, min_n_land_cells=1,
                       max_n_mean_diff_cells=1)
    pts = np.vstack([_uniform(rng, 2000, (0, 10), (0, 10), 0.0, 0.05),
                     _uniform(rng, 500, (4, 5), (4, 5), 1.5, 0.05)])
    land = classify(cell_statistics(pts, local_grid(5.0, 5.0, params)), params)
    # THEN every cell can be landed on but the box's: its mean differs from all eight neighbours,
    # while each neighbour has the box as its one differing cell
    want = np.ones((10, 10), bool)
    want[4, 4] = False
    assert np.array_equal(land, want)


def test_a_step_is_refused_only_through_the_cells_it_cuts():
    # GIVEN a 0.5 m step through flat ground, seen as cell statistics
    c = N // 2
    # WHEN the step runs along cell edges
    mean = np.where(np.arange(N)[None, :] >= c, 0.5, 0.0) * np.ones((N, 1))
    s = _stats(100, mean, 0.0)
    # THEN no cell beside it has more than 55 of 121 cells of the other height: it passes
    assert classify(s)[5:-5, 5:-5].all()
    # WHEN it cuts a column of cells in half (std 0.25 m, mean 0.25 m)
    mean[:, c] = 0.25
    var = np.zeros((N, N))
    var[:, c] = 0.25 ** 2
    ok = classify(_stats(100, mean, var))
    # THEN that column's mean differs from both sides and it is refused; its neighbours pass (66 differ)
    assert not ok[:, c].any() and ok[5:-5, c - 1].all() and ok[5:-5, c + 1].all()
    # AND a cut of 10 % (mean 0.05 m off one side, 0.45 m off the other) passes
    mean[:, c] = 0.05
    assert classify(_stats(100, mean, 0.0))[5:-5, c].all()


# ---- the waypoint generator's decisions ---------------------------------------------------


def test_votes_need_about_five_landable_frames_of_twenty():
    h = np.zeros(3)
    for k in range(20):
        h = vote(h, np.array([1, k >= 15, k >= 16]), 0.9)
    assert h[0] == pytest.approx(1 - 0.9 ** 20)
    assert (h > PX4_DEFAULTS.can_land_thr).tolist() == [True, True, False]  # 1 - 0.9^5 = 0.41, ^4 = 0.34
    with pytest.raises(InputError, match="beta"):
        vote(h, h, -0.1)


def test_landing_mask_is_px4s_circle_of_13_cells():
    m = landing_mask(6)
    assert m.shape == (13, 13) and m.sum() == 137
    assert np.array_equal(m, m.T) and np.array_equal(m, m[::-1])
    assert m[6].all() and m[:, 6].all() and not m[0, 0] and not m[0, 3] and m[0, 4]
    with pytest.raises(InputError, match="half-size"):
        landing_mask(-1)


def test_find_patch_prefers_the_patch_under_the_drone():
    mask = landing_mask(6)
    assert find_patch(np.ones((N, N), bool), mask) == (20, 20)
    assert find_patch(np.zeros((N, N), bool), mask) is None


def test_find_patch_searches_the_eight_directions_nearest_first():
    mask = landing_mask(6)
    # PX4's full-grid test: only one quarter can land (here the south-west one: rows and cols < 20)
    can = np.zeros((N, N), bool)
    can[:20, :20] = True
    # the first patch that fits lies 7 cells south-west (direction 6 of PATTERN)
    assert find_patch(can, mask) == (13, 13)
    assert PATTERN[5] == (-1, -1)
    # a cell the circle leaves out (a corner of its box) does not matter; one inside it does
    can = np.ones((N, N), bool)
    can[14, 14] = False            # the corner of the centre patch's 13 x 13 box
    assert find_patch(can, mask) == (20, 20)
    can[20, 20] = False            # the centre cell: a diagonal leaves it out sooner (5 cells NE,
    assert find_patch(can, mask) == (25, 25)  # 7.1 cells away) than a side (7 cells E)
    with pytest.raises(InputError, match="odd square mask"):
        find_patch(can, np.ones((4, 4), bool))


def test_ground_is_the_80th_percentile_of_the_central_cells():
    mean = np.full((N, N), 30.0)  # a roof around
    mean[14:27, 14:27] = 0.0      # the 13 x 13 central cells: ground
    assert ground_height(mean, 6) == 0.0
    mean[14:17, 14:27] = 2.0      # 39 of 169 cells (23 %) are 2 m boxes: above the 80th percentile
    assert ground_height(mean, 6) == 2.0
    mean[14:16, 14:27] = 0.0      # 13 of 169 (8 %): not
    assert ground_height(mean, 6) == 0.0
    mean[14:27, 14:27] = np.nan   # nothing seen
    assert ground_height(mean, 6) is None


def test_spiral_follows_px4s_test_waypoints():
    # PX4's goTo_repeat_spiral: anchor (10, 10), 1 m cells, spiral_width 2, smoothing_land_cell 6
    p = SlpParams(cell_size=1.0, grid_size=20.0)
    expected = [(34, 10), (34, 34), (10, 34), (-14, 34), (-14, 10), (-14, -14), (10, -14), (34, -14),
                (58, 10), (58, 58)]
    assert [spiral_goal((10.0, 10.0), n, p) for n in range(10)] == expected
    assert spiral_goal((0.0, 0.0), 16) == (18.0, 0.0)  # 6 m rings with the defaults
    assert next_spiral_index((0.0, 0.0), 7, (-20.0, -20.0, 20.0, 20.0)) == 8
    assert next_spiral_index((0.0, 0.0), 15, (-10.0, -10.0, 10.0, 10.0)) is None


def test_patch_cells_are_the_belief_cells_under_the_mask():
    g = Grid(0.0, 0.0, 2.0, 10, 10)
    local = local_grid(5.0, 5.0)            # cell (20, 20) starts at (5, 5)
    cells = patch_cells(local, (20, 20), landing_mask(6), g)
    # the mask spans x and y in [3.5, 6.75] m around (5.125, 5.125): belief cells 1 ... 3 each way,
    # but its circle does not reach into cell (1, 1) (its nearest fine cell is 7.1 cells away)
    assert cells == [[1, 2], [1, 3], [2, 1], [2, 2], [2, 3], [3, 1], [3, 2], [3, 3]]


def test_params_are_px4s_defaults_and_bad_ones_are_refused():
    p = PX4_DEFAULTS
    assert (p.std_dev_threshold, p.smoothing_size, p.mean_diff_thr, p.max_n_mean_diff_cells,
            p.min_n_land_cells, p.grid_size, p.cell_size, p.alpha) == (0.2, 5, 0.1, 70, 70, 10.0, 0.25, 0.9)
    assert (p.can_land_thr, p.loiter_height, p.smoothing_land_cell, p.beta, p.vertical_range_error,
            p.spiral_width) == (0.4, 8.0, 6, 0.9, 0.5, 2.0)
    with pytest.raises(InputError, match=r"SlpParams.alpha must be a number in \[0, 1\], got 1.2"):
        SlpParams(alpha=1.2)
    with pytest.raises(InputError, match="SlpParams.smoothing_size must be an integer"):
        SlpParams(smoothing_size=2.5)
    with pytest.raises(InputError, match="does not fit"):
        SlpParams(grid_size=3.0)


def test_state_machine_table():
    for s in State:
        if s not in END_STATES and s is not State.LAND:
            assert TRANSITIONS[s, Event.BUDGET_SPENT] is State.ABORTED
            assert TRANSITIONS[s, Event.COLLIDED] is State.COLLISION
    assert transition(State.EVALUATE_GRID, Event.NO_PATCH) is State.GOTO
    assert transition(State.GOTO, Event.EXHAUSTED) is State.NO_SITE
    with pytest.raises(InputError, match="not possible"):
        transition(State.LAND, Event.BUDGET_SPENT)  # once descending, it lands


# ---- closed loops over hand-built worlds ----------------------------------------------------

TEX = 0.25
SIZE = 40.0
#: The destination: hover grids around it (and the 6 m spiral points) have their cell edges half a
#: texel off the texel edges, so each 0.25 m cell sees 2 x 2 quarter texels.
DEST = 20.125


def rubble_world(*plazas, size: float = SIZE) -> City:
    """``size`` m square of rough grass (each texel 0 ... 1.5 m high) with flat plazas (x0, x1, y0, y1,
    h) m."""
    n = round(size / TEX)
    height = np.random.default_rng(7).uniform(0.0, 1.5, (n, n)).astype(np.float32)
    label = np.full((n, n), label_id("grass"), np.uint8)
    albedo = np.full((n, n, 3), 90, np.uint8)
    for x0, x1, y0, y1, h in plazas:
        box = slice(round(y0 / TEX), round(y1 / TEX)), slice(round(x0 / TEX), round(x1 / TEX))
        label[box], height[box], albedo[box] = label_id("plaza"), h, (200, 190, 180)
    return City(Grid(0.0, 0.0, TEX, n, n), height, label, albedo)


def _fly(city: City, params: SlpParams = PX4_DEFAULTS, dest: float = DEST, land_at=None) -> dict:
    cfg = load_config(overrides={"flight": {"navigation_noise": False},
                                 "mission": {"destination_x": dest, "destination_y": dest}})
    sim = EmbeddedSimulator(cfg, 0, city=city)
    rec = GeometricMission(cfg, sim, 0, params=params, land_at=land_at).run()
    assert rec["site_safe"] is None  # the flight computer never knows the truth
    return judge(sim, rec)


def _inside(rec: dict, box) -> bool:
    x, y, _ = rec["touchdown"]["true"]
    return box[0] <= x <= box[1] and box[2] <= y <= box[3]


def test_lands_on_the_one_flat_patch_beside_the_destination():
    # GIVEN rough ground everywhere but a 5 m plaza whose edge runs 0.4 m east of the destination
    plaza = (20.5, 25.5, 18.0, 23.0, 0.0)
    rec = _fly(rubble_world(plaza))
    # THEN it lands on the plaza, found in the first grid, and the touchdown is truly safe
    assert rec["outcome"] == "landed" and _inside(rec, plaza) and rec["site_safe"] is True
    points = rec["decisions"]["hover_points"]
    assert len(points) == 1 and points[0]["patch"] is not None and points[0]["patch"] != [0, 0]
    assert abs(points[0]["loiter_altitude_m"] - points[0]["ground_m"] - 8.0) < 0.5
    assert rec["flight"]["frames"] == points[0]["frames"] == 1 + points[0]["altitude_steps"] + 20
    assert rec["site"]["cells"] and rec["site"]["declared_time_s"] <= rec["touchdown"]["time_s"]


def test_a_land_waypoint_on_the_plaza_is_flown_to_first_and_landed_on():
    # GIVEN the plaza 6 m north-east of the destination, and the LAND waypoint put on it
    plaza = (23.5, 28.75, 23.5, 28.75, 0.0)
    rec = _fly(rubble_world(plaza), land_at=(DEST + 6.0, DEST + 6.0))
    # THEN the first loiter is over the waypoint, no spiral is flown, the drone lands on the plaza,
    # and the distance is still the destination's
    points = rec["decisions"]["hover_points"]
    assert rec["decisions"]["land_waypoint"] == [DEST + 6.0, DEST + 6.0]
    assert len(points) == 1 and (points[0]["x"], points[0]["y"]) == (DEST + 6.0, DEST + 6.0)
    assert rec["outcome"] == "landed" and _inside(rec, plaza) and rec["site_safe"] is True
    x, y, _ = rec["touchdown"]["true"]
    assert rec["touchdown"]["distance_to_destination_m"] == pytest.approx(math.hypot(x - DEST, y - DEST),
                                                                          abs=0.05)
    with pytest.raises(InputError, match="LAND waypoint"):
        _fly(rubble_world(plaza), land_at=(DEST, 1e4))


def test_the_land_waypoint_is_the_prior_maps_nearest_plaza_or_grass_site():
    # GIVEN a prior map of buildings with a grass site far away, a plaza site nearer the destination
    # and a grass patch too small for a site (2 x 2 cells of 2 m; a site is 3 x 3)
    cfg = load_config(overrides={"mission": {"destination_x": 50.0, "destination_y": 50.0}})
    grid = Grid(0.0, 0.0, 2.0, 50, 50)
    prior = np.full(grid.shape, label_id("building"), np.uint8)
    prior[5:8, 5:8] = label_id("grass")
    prior[20:23, 30:33] = label_id("plaza")
    prior[24:26, 24:26] = label_id("grass")
    # THEN the waypoint is the plaza site's centre; with no open site, there is none
    assert land_waypoint(cfg, prior, grid) == (63.0, 43.0)
    prior[20:23, 30:33] = label_id("sidewalk")
    assert land_waypoint(cfg, prior, grid) == (13.0, 13.0)
    prior[:] = label_id("building")
    assert land_waypoint(cfg, prior, grid) is None


def test_geometric_lands_at_the_operators_waypoint_and_geometric_centre_at_the_destination():
    cfg = load_config(overrides={"city": {"size_m": 200.0}})
    way, centre = (fly_mission(cfg, 3, strategy=s) for s in ("geometric", "geometric-centre"))
    sim = EmbeddedSimulator(cfg, 3)
    want = land_waypoint(cfg, sim.prior_map().label, sim.grid)
    assert want is not None and tuple(way["decisions"]["land_waypoint"]) == want
    assert centre["decisions"]["land_waypoint"] == centre["destination"] == way["destination"]
    assert centre["decisions"]["hover_points"][0]["x"] == centre["destination"][0]


def test_spiral_search_finds_a_flat_patch_away_from_the_destination():
    # GIVEN a plaza around the spiral's second point, 6 m north-east of the destination
    plaza = (23.5, 28.75, 23.5, 28.75, 0.0)
    rec = _fly(rubble_world(plaza))
    # THEN the destination's grid and the east point's have no patch, the north-east one has
    points = rec["decisions"]["hover_points"]
    assert [p["spiral_index"] for p in points] == [None, 0, 1]
    assert [p["patch"] is None for p in points] == [True, True, False]
    assert (points[1]["x"], points[1]["y"]) == (DEST + 6.0, DEST)
    assert (points[2]["x"], points[2]["y"]) == (DEST + 6.0, DEST + 6.0)
    assert rec["outcome"] == "landed" and _inside(rec, plaza) and rec["site_safe"] is True


def test_refuses_a_plaza_with_a_half_metre_step_and_lands_on_a_flat_one():
    # GIVEN a 5 m plaza under the destination with a 0.5 m step through its middle (each half 2.5 m,
    # narrower than the 3.25 m mask, so a landing there would straddle the step), and a flat plaza
    # around the spiral's first point, 6 m east
    low, high = (17.75, 20.25, 17.75, 22.75, 0.0), (20.25, 22.75, 17.75, 22.75, 0.5)
    flat = (23.75, 28.75, 17.75, 22.75, 0.0)
    rec = _fly(rubble_world(low, high, flat))
    # THEN the stepped plaza is not chosen; the flat one is
    points = rec["decisions"]["hover_points"]
    assert points[0]["patch"] is None and points[0]["can_land_cells"] > 0
    assert rec["outcome"] == "landed" and _inside(rec, flat) and rec["site_safe"] is True
    assert len(points) == 2
    # AND it is the step that was refused: the same plaza without it is landed on, under the destination
    rec = _fly(rubble_world((17.75, 22.75, 17.75, 22.75, 0.0), flat))
    assert rec["outcome"] == "landed" and len(rec["decisions"]["hover_points"]) == 1
    assert _inside(rec, (17.75, 22.75, 17.75, 22.75))


def test_no_flat_patch_in_the_area_ends_the_spiral_with_no_site():
    # GIVEN a 24 m area of rubble with the stepped plaza under its centre, and votes cut to 2 frames
    # (beta 0.5) to keep the test short
    low, high = (9.75, 12.25, 9.75, 14.75, 0.0), (12.25, 14.75, 9.75, 14.75, 0.5)
    rec = _fly(rubble_world(low, high, size=24.0), SlpParams(decision_frames=2, beta=0.5), dest=12.125)
    # THEN the drone flies the whole first ring (6 m), the three points of the second ring (12 m) that
    # lie inside the area (W, SW, S: spiral indices 12, 13, 14), and reports no site: the third ring
    # (18 m) lies wholly outside
    points = rec["decisions"]["hover_points"]
    assert [p["spiral_index"] for p in points] == [None, *range(8), 12, 13, 14]
    assert (points[9]["x"], points[9]["y"]) == (0.125, 12.125)
    assert all(p["patch"] is None for p in points)
    assert rec["outcome"] == "no_site" and rec["site"] is None and rec["touchdown"] is None
    assert "left the area" in rec["decisions"]["why"]


def test_geometric_is_a_registered_strategy_that_flies_a_generated_city(tmp_path):
    s = STRATEGIES["geometric"]
    assert (s.uses_network, s.sensor, s.resumable) == (False, "depth", False)
    cfg = load_config(overrides={"city": {"size_m": 200.0}})
    rec = fly_mission(cfg, 3, strategy="geometric", out=tmp_path)
    assert rec["strategy"] == "geometric" and rec["sensor"] == "depth" and rec["belief"] is None
    assert rec["outcome"] in ("landed", "no_site", "aborted", "collision")
    for key in ("seed", "weights_sha256", "config_digest", "site", "site_safe", "touchdown", "destination",
                "error", "decisions", "flight", "compute_s", "trajectory"):
        assert key in rec
    assert set(rec["flight"]) == {"time_s", "path_length_m", "energy_j", "frames", "processing_latency_s",
                                  "computing_s", "waited_s"}
    # every frame decides the next move: the drone waited the whole latency of each
    fl = rec["flight"]
    assert fl["waited_s"] == pytest.approx(fl["computing_s"]) == pytest.approx(
        fl["frames"] * cfg.flight.processing_latency_s)
    assert (tmp_path / "mission.json").exists() and (tmp_path / "descent.gif").exists()
    row = row_of(rec)  # the evaluation's row of it
    assert row["strategy"] == "geometric" and row["declared_score"] is None and row["frames"] >= 21
    with pytest.raises(InputError, match="no belief model"):
        fly_mission(cfg, 3, strategy="geometric", belief="binomial")


def test_geometric_sim_flies_pxs_simulation_preset_at_the_same_waypoint():
    # GIVEN PX4's simulation preset: one point makes a cell, the loiter is 7 m above the ground
    strat = get_strategy("geometric-sim")
    assert strat.params == PX4_SIMULATION and strat.anchor == "waypoint"
    assert (PX4_SIMULATION.n_points_threshold, PX4_SIMULATION.loiter_height) == (1, 7.0)
    assert dataclasses.replace(PX4_SIMULATION, n_points_threshold=50, loiter_height=8.0) == PX4_DEFAULTS
    assert strat.describe(None)["loiter_height_m"] == 7.0
    # THEN it flies to the operator's waypoint and loiters 7 m above the ground it sees there
    cfg = load_config(overrides={"city": {"size_m": 200.0}})
    rec = fly_mission(cfg, 3, strategy="geometric-sim")
    sim = EmbeddedSimulator(cfg, 3)
    assert tuple(rec["decisions"]["land_waypoint"]) == land_waypoint(cfg, sim.prior_map().label, sim.grid)
    first = rec["decisions"]["hover_points"][0]
    assert abs(first["loiter_altitude_m"] - first["ground_m"] - 7.0) <= PX4_SIMULATION.vertical_range_error
    # its site is its own landing mask, 13 cells of 0.25 m, judged whole
    if rec["site"] is not None:
        assert rec["site"]["patch_half_m"] == 1.625 and rec["site_cells_safe"] in (0, 1)
        assert row_of(rec)["site_cells"] == 1
