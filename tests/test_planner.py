"""The pure descent planner on synthetic worlds (no simulator, no truth module, no belief grid).

A tiny driver stands in for the closed loop: a capture observes every cell whose centre lies in its
footprint; at the end of a level each observed cell gets one trial, whose outcome is the world's
``fit`` map; the belief is the conjugate Binomial Beta(a0 + S, b0 + N - S) and the exceedance is its
upper tail, computed here with scipy so the planner is tested on known numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from landsite.errors import InputError
from landsite.grid import Grid
from landsite.mission.coverage import plan_coverage
from landsite.mission.geometry import (
    core_half_cells,
    footprint_size,
    line_of_sight,
    line_of_sight_reference,
    order_path,
    path_length,
    safe_viewpoints,
    site_cells,
    transit,
)
from landsite.mission.planner import MissionPlanner, PlannerSpec
from landsite.mission.sites import block_cover, feasible_set, site_scores
from landsite.mission.states import (
    ACTIVE_STATES,
    END_STATES,
    LEVEL_STATES,
    TRANSITIONS,
    Event,
    Reason,
    State,
    transition,
)
from landsite.sensing.camera import Intrinsics

K640 = Intrinsics.from_hfov(640, 480, math.radians(90.0))
PRIOR = (3.0, 2.0)
KAPPA = 0.5


def make_spec(rows=100, cols=100, obstacles=None, **kw) -> PlannerSpec:
    grid = Grid(0.0, 0.0, 2.0, rows, cols)
    base = dict(
        grid=grid, obstacle_height=np.zeros(grid.shape) if obstacles is None else obstacles,
        intrinsics=K640, levels=(120.0, 80.0, 40.0), kappa=KAPPA, tau_feasible=0.55, tau_land=0.4,
        k=3, level_budget_s=(600.0, 400.0, 400.0), time_budget_s=5000.0, energy_budget_j=1e9,
        destination=(grid.width / 2, grid.height / 2), search_radius=None, widen_factor=2.0,
        transit_margin=10.0, clearance_radius=2.7, overlap=0.2, speed_h=10.0, speed_v=3.0, dwell_s=0.2,
        hover_check=True, max_sites=5,
    )
    base.update(kw)
    return PlannerSpec(**base)


class Driver:
    """Flies a planner through a synthetic world whose trials are the ``fit`` map, deterministically."""

    def __init__(self, spec: PlannerSpec, fit: np.ndarray, start=(100.0, 100.0, 100.0),
                 hover_fit: np.ndarray | None = None):
        self.spec, self.fit = spec, np.asarray(fit, dtype=np.int8)
        self.hover_fit = self.fit if hover_fit is None else np.asarray(hover_fit, dtype=np.int8)
        self.S = np.zeros(spec.grid.shape)
        self.N = np.zeros(spec.grid.shape)
        self.pos = np.asarray(start, dtype=np.float64)
        self.observed = np.zeros(spec.grid.shape, dtype=bool)
        self.legs: list[tuple[np.ndarray, np.ndarray]] = []
        self.captures = []
        self.time = 0.0
        cx, cy = spec.grid.centres()
        self.cx, self.cy = cx, cy

    def exceedance(self) -> np.ndarray:
        return stats.beta.sf(KAPPA, PRIOR[0] + self.S, PRIOR[1] + self.N - self.S)

    def seen(self, cap) -> np.ndarray:
        fw, fh = footprint_size(cap.z, self.spec.intrinsics)
        return (np.abs(self.cx - cap.x) <= fw / 2) & (np.abs(self.cy - cap.y) <= fh / 2)

    def run(self, planner: MissionPlanner, max_steps=10_000, stop=None) -> MissionPlanner:
        if not planner.started:
            planner.start(self.pos)
        for _ in range(max_steps):
            if planner.done or (stop is not None and stop(planner)):
                return planner
            cap = planner.next_capture()
            if cap is None:
                self.close(planner)
                continue
            for wp in planner.transit(self.pos, cap.position):
                self.legs.append((self.pos.copy(), wp.copy()))
                self.time += np.hypot(*(wp[:2] - self.pos[:2])) / 10.0 + abs(wp[2] - self.pos[2]) / 3.0
                self.pos = wp
            self.captures.append(cap)
            if cap.level >= 0:
                self.observed |= self.seen(cap)
            planner.captured()
            planner.update_totals(self.time, 200.0 * self.time, 0.0)
        raise AssertionError("mission did not end")

    def close(self, planner: MissionPlanner) -> None:
        if planner.state in LEVEL_STATES:
            lo = planner.level_outcome[planner.level]
            cells = np.flatnonzero(self.observed & (lo < 0))
            out = self.fit.ravel()[cells]
            self.S.ravel()[cells] += out
            self.N.ravel()[cells] += 1
            self.observed[:] = False
            planner.level_closed(cells, out, self.exceedance(), self.pos)
        elif planner.state == State.HOVER_CHECK:
            ii, jj = planner.site.cells()
            planner.hover_checked(self.hover_fit[ii, jj].reshape(planner.site.k, -1), self.pos)
        elif planner.state == State.LAND:
            planner.touched_down()


def one_block_world(shape=(100, 100), at=(70, 20), k=3) -> np.ndarray:
    fit = np.zeros(shape, dtype=np.int8)
    fit[at[0]:at[0] + k, at[1]:at[1] + k] = 1
    return fit


# ---- the state machine -----------------------------------------------------------------------


def test_transition_table_is_complete_and_closed():
    # GIVEN the table WHEN walked THEN every active state can be aborted or collide, end states are
    # final, every state is reachable from the survey, and every active state reaches an end state.
    for s in ACTIVE_STATES:
        assert TRANSITIONS[s, Event.BUDGET_SPENT] is State.ABORTED
        assert TRANSITIONS[s, Event.COLLIDED] is State.COLLISION
    assert not [k for k in TRANSITIONS if k[0] in END_STATES]
    reach, todo = {State.SURVEY}, [State.SURVEY]
    while todo:
        s = todo.pop()
        for (a, _), b in TRANSITIONS.items():
            if a is s and b not in reach:
                reach.add(b)
                todo.append(b)
    assert reach == set(State)
    for s in ACTIVE_STATES:  # an end state is reachable without BUDGET_SPENT / COLLIDED
        seen, todo = {s}, [s]
        while todo:
            x = todo.pop()
            for (a, e), b in TRANSITIONS.items():
                if a is x and e not in (Event.BUDGET_SPENT, Event.COLLIDED) and b not in seen:
                    seen.add(b)
                    todo.append(b)
        assert seen & {State.LANDED, State.NO_SITE}, s
    assert {e for (_, e) in TRANSITIONS} == set(Event)


def test_invalid_transition_raises():
    with pytest.raises(InputError, match="not possible in state 'survey'"):
        transition(State.SURVEY, Event.TOUCHED_DOWN)
    with pytest.raises(InputError):
        transition(State.LANDED, Event.BUDGET_SPENT)


# ---- geometry -----------------------------------------------------------------------------------


def test_footprint_and_core():
    fw, fh = footprint_size(200.0, K640)
    assert fw == pytest.approx(400.0) and fh == pytest.approx(300.0)
    nr, nc = core_half_cells(200.0, K640, 2.0, 0.2)
    assert (2 * nc + 1) * 2.0 <= 0.8 * fw < (2 * nc + 3) * 2.0
    assert (2 * nr + 1) * 2.0 <= 0.8 * fh < (2 * nr + 3) * 2.0
    with pytest.raises(InputError):
        footprint_size(-1.0, K640)
    assert site_cells(0.5, 2.2, 2.0) == 3 and site_cells(0.5, 0.5, 2.0) == 1 and site_cells(1, 2.6, 2) == 4


def test_union_bound_scores_match_brute_force():
    rng = np.random.default_rng(1)
    e = rng.uniform(0.8, 1.0, (7, 9))
    ok = rng.uniform(size=(7, 9)) < 0.8
    score, valid = site_scores(e, ok, 3)
    for i in range(5):
        for j in range(7):
            assert score[i, j] == pytest.approx(1.0 - np.sum(1.0 - e[i:i + 3, j:j + 3]))
            assert valid[i, j] == ok[i:i + 3, j:j + 3].all()
    # unknown cells (NaN) count as e = 0: a site with an unknown cell cannot score well
    e[0, 0] = np.nan
    assert site_scores(e, ok, 3)[0][0, 0] == pytest.approx(1.0 - np.sum(1.0 - np.nan_to_num(e[:3, :3])))


def test_feasible_set_reasons_and_block_support():
    e = np.full((6, 6), 0.9)
    e[0, 0] = 0.1                      # below tau
    e[3:, 3:] = 0.2                    # leaves (2, 5) ... isolated?
    cand = np.ones((6, 6), bool)
    cand[5, 0] = False                 # not a candidate
    kept, why = feasible_set(e, cand, 0.5, 3)
    assert why[0, 0] == Reason.BELOW_TAU and why[5, 0] == Reason.NONE and why[4, 4] == Reason.BELOW_TAU
    # every kept cell is inside a fully feasible 3 x 3 block
    blocks = site_scores(np.where(kept, 1.0, 0.0), kept, 3)[1]
    assert np.array_equal(block_cover(blocks, 3, kept.shape), kept)
    # a feasible cell with no full block around it is dropped as NO_BLOCK
    e2 = np.zeros((5, 5))
    e2[2, 2] = 0.9
    kept2, why2 = feasible_set(e2, np.ones((5, 5), bool), 0.5, 3)
    assert not kept2.any() and why2[2, 2] == Reason.NO_BLOCK


def test_order_path_is_short():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1000, (40, 2))
    order = order_path(pts, np.zeros(2))
    assert sorted(order.tolist()) == list(range(40))
    assert path_length(pts[order], np.zeros(2)) < 0.8 * path_length(pts, np.zeros(2))
    line = np.array([[5.0, 0], [1, 0], [3, 0], [2, 0], [4, 0]])
    assert order_path(line, np.zeros(2)).tolist() == [1, 3, 2, 4, 0]


def test_tower_between_two_footprints_is_flown_over():
    # GIVEN a 70 m tower between two capture points at 40 m
    grid = Grid(0, 0, 2.0, 50, 100)
    h = np.zeros(grid.shape)
    h[20:30, 45:55] = 70.0
    a, b = np.array([20.0, 50.0, 40.0]), np.array([180.0, 50.0, 40.0])
    wps = transit(a, b, h, grid, 2.7, 10.0)
    # THEN the drone climbs vertically above the tower plus margin, crosses, and descends vertically
    assert [w.tolist() for w in wps] == [[20, 50, 80], [180, 50, 80], [180, 50, 40]]
    # a transit that clears nothing flies straight at the higher altitude, then descends vertically
    wps2 = transit(np.array([20.0, 5.0, 120.0]), np.array([180.0, 5.0, 80.0]), h, grid, 2.7, 10.0)
    assert [w.tolist() for w in wps2] == [[180, 5, 120], [180, 5, 80]]
    with pytest.raises(InputError):
        transit(np.array([0, 0, np.nan]), b, h, grid, 2.7, 10.0)


# ---- coverage: ranking and budget cap --------------------------------------------------------


def test_coverage_ranks_and_caps_by_budget():
    grid = Grid(0, 0, 2.0, 200, 200)
    spec = make_spec(200, 200)
    e = np.zeros(grid.shape)
    # three clusters of feasible cells; the best is farthest from the start
    e[150:160, 150:160] = 0.95
    e[20:30, 20:30] = 0.80
    e[20:30, 170:180] = 0.70
    feasible = e > 0
    p = MissionPlanner(spec)
    order = p._rank(feasible, e)
    assert e.ravel()[order[0]] == 0.95 and e.ravel()[order[-1]] == 0.70
    half = core_half_cells(40.0, K640, 2.0, 0.2)
    safe = np.ones(grid.shape, bool)
    start = np.array([50.0, 50.0, 40.0])
    full = plan_coverage(order, feasible, grid, half, safe, start, 40.0, 1e6, 10.0, 3.0, 0.2)
    assert full.covered[feasible].all() and not full.budget_cut.any() and len(full.points) == 3
    # a budget that affords the best cluster and the next, but not the third
    d_best = np.hypot(*(np.array([310.0, 310.0]) - start[:2]))
    budget = (d_best + 60.0) / 10.0
    cut = plan_coverage(order, feasible, grid, half, safe, start, 40.0, budget, 10.0, 3.0, 0.2)
    assert cut.covered[150:160, 150:160].all()
    assert cut.budget_cut[20:30, 170:180].all() and not cut.covered[20:30, 170:180].any()
    assert cut.estimated_time <= budget
    # no clear viewpoint: every capture point near the best cluster is under a tower
    blocked = safe.copy()
    blocked[100:200, 100:200] = False
    nv = plan_coverage(order, feasible, grid, half, blocked, start, 40.0, 1e6, 10.0, 3.0, 0.2)
    assert nv.no_viewpoint[150:160, 150:160].all() and nv.covered[20:30, 20:30].all()


def test_line_of_sight_kernel_matches_the_reference():
    # GIVEN a random skyline WHEN rays from random viewpoints are marched THEN the compiled kernel
    # agrees with the all-samples NumPy reference (rays are sampled the same way, up to edge ties)
    rng = np.random.default_rng(5)
    grid = Grid(0, 0, 2.0, 40, 50)
    h = np.where(rng.uniform(size=grid.shape) < 0.15, rng.uniform(5, 60, grid.shape), 0.0)
    i, j = rng.integers(0, 40, 400), rng.integers(0, 50, 400)
    p = np.column_stack([rng.uniform(0, 100, 400), rng.uniform(0, 80, 400), rng.uniform(20, 120, 400)])
    fast = line_of_sight(p, i, j, h, grid)
    ref = np.array([line_of_sight_reference(p[k], [i[k]], [j[k]], h, grid)[0] for k in range(400)])
    assert (fast == ref).mean() > 0.99 and 0.1 < fast.mean() < 0.95
    # a tower between viewpoint and cell hides it; nothing hides a cell right under the camera
    h2 = np.zeros((1, 20))
    h2[0, 10] = 30.0
    g2 = Grid(0, 0, 2.0, 1, 20)
    assert line_of_sight((1.0, 1.0, 20.0), [0, 0], [15, 0], h2, g2).tolist() == [False, True]


def test_safe_viewpoints_respect_towers():
    h = np.zeros((20, 20))
    h[10, 10] = 35.0
    safe = safe_viewpoints(h, 40.0, 2.7, 10.0, 2.0)
    assert not safe[10, 10] and not safe[10, 11] and not safe[11, 11] and safe[10, 13] and safe[0, 0]


# ---- whole missions on synthetic worlds ------------------------------------------------------


def test_exactly_one_safe_site_is_found():
    spec = make_spec()
    fit = one_block_world()
    d = Driver(spec, fit)
    p = d.run(MissionPlanner(spec))
    assert p.state is State.LANDED
    assert (p.site.i0, p.site.j0) == (70, 20) and p.site.score >= spec.tau_land
    assert p.site.score == pytest.approx(1 - 9 * (1 - stats.beta.sf(KAPPA, PRIOR[0] + 3, PRIOR[1])))
    events = [t["event"] for t in p.log]
    assert events == ["feasible", "feasible_last", "site_declared", "check_passed", "touched_down"]
    assert [c.purpose for c in d.captures][-1] == "hover_check"
    # the why: a cell of the site was kept at every level and landed on; an unfit cell was dropped
    why = p.explain(71, 21)
    assert any("level 3" in w and "kept" in w for w in why) and "landed on" in why[-1]
    assert any("below tau_feasible" in w for w in p.explain(10, 10))


def test_no_landable_cell_gives_no_site_after_one_widening():
    spec = make_spec(search_radius=40.0)
    d = Driver(spec, np.zeros((100, 100), np.int8))
    p = d.run(MissionPlanner(spec))
    assert p.state is State.NO_SITE
    events = [t["event"] for t in p.log]
    assert events == ["widen", "exhausted"]
    assert p.log[0]["search_radius_m"] == 80.0 and "already widened" in p.log[-1]["why"]
    # whole area: nothing to widen
    p2 = Driver(make_spec(), np.zeros((100, 100), np.int8)).run(MissionPlanner(make_spec()))
    assert p2.state is State.NO_SITE and [t["event"] for t in p2.log] == ["exhausted"]


def test_widening_finds_a_site_outside_the_first_region():
    spec = make_spec(search_radius=60.0)  # the site is 101 m from the destination
    d = Driver(spec, one_block_world(at=(85, 85)))
    p = d.run(MissionPlanner(spec))
    assert p.state is State.LANDED and (p.site.i0, p.site.j0) == (85, 85)
    assert p.log[0]["event"] == "widen"


def test_never_lands_below_tau_land():
    # the one fit block reaches 1 - 9 (1 - 0.9375) = 0.4375 after three successes
    spec = make_spec(tau_land=0.45)
    p = Driver(spec, one_block_world()).run(MissionPlanner(spec))
    assert p.state is State.NO_SITE and "no site reaches tau_land" in p.log[-1]["why"]
    assert p.decisions()["stages"][-1]["best_score"] == pytest.approx(1 - 9 * (1 - stats.beta.sf(
        KAPPA, 6, 2)))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), tau_land=st.floats(0.05, 0.6), share=st.floats(0.0, 0.6))
def test_declared_sites_always_reach_tau_land_and_are_confirmed(seed, tau_land, share):
    rng = np.random.default_rng(seed)
    fit = (rng.uniform(size=(40, 40)) < share).astype(np.int8)
    i0, j0 = rng.integers(0, 37, 2)
    fit[i0:i0 + 3, j0:j0 + 3] = 1
    hover = fit * (rng.uniform(size=fit.shape) < 0.9)  # transients make some hover checks fail
    spec = make_spec(40, 40, tau_land=tau_land, levels=(80.0, 60.0, 40.0),
                     destination=(40.0, 40.0))
    p = Driver(spec, fit, start=(40.0, 40.0, 80.0), hover_fit=hover).run(MissionPlanner(spec))
    for entry in p.site_log:
        if entry["declared"]:
            assert entry["score"] >= tau_land
            i0, j0, k = entry["i0"], entry["j0"], entry["k"]
            assert (p.level_outcome[-1, i0:i0 + k, j0:j0 + k] == 1).all()
    if p.state is State.LANDED:
        assert p.site.score >= tau_land
        ii, jj = p.site.cells()
        assert (hover[ii, jj] == 1).all()
    else:
        assert p.state is State.NO_SITE


def test_hover_check_failure_moves_on_to_the_next_site():
    # GIVEN two fit blocks; a person walks onto the better one before the hover check
    fit = one_block_world()
    fit[20:23, 70:73] = 1
    hover = fit.copy()
    spec = make_spec(destination=(2.0 * 21.5, 2.0 * 71.5))
    hover[71, 21] = 0  # the site nearest the destination is (70, 20)
    d = Driver(spec, fit, hover_fit=hover)
    p = d.run(MissionPlanner(spec))
    assert p.state is State.LANDED and (p.site.i0, p.site.j0) == (20, 70)
    assert [t["event"] for t in p.log][-3:] == ["check_failed", "check_passed", "touched_down"]
    assert p.site_log[0]["hover_check"]["passed"] is False and p.excluded[71, 21]
    assert any("failed the hover check" in w for w in p.explain(71, 21))


def test_hover_check_off_lands_directly():
    spec = make_spec(hover_check=False)
    d = Driver(spec, one_block_world())
    p = d.run(MissionPlanner(spec))
    assert p.state is State.LANDED and "site_declared_unchecked" in [t["event"] for t in p.log]
    assert all(c.purpose != "hover_check" for c in d.captures)


def test_budget_and_collision_end_the_mission():
    spec = make_spec(time_budget_s=30.0)
    p = Driver(spec, one_block_world()).run(MissionPlanner(spec))
    assert p.state is State.ABORTED and p.log[-1]["event"] == "budget_spent"
    p2 = MissionPlanner(make_spec())
    p2.start((100.0, 100.0, 100.0))
    p2.collided((1.0, 2.0, 3.0))
    assert p2.state is State.COLLISION and p2.done and p2.next_capture() is None


def test_tower_between_capture_points_in_a_mission_is_flown_over():
    obst = np.zeros((100, 100))
    obst[:, 48:52] = 75.0  # a wall of towers through the middle, taller than the lower levels
    fit = one_block_world(at=(50, 10))
    fit[50:53, 85:88] = 1
    spec = make_spec(obstacles=obst)
    d = Driver(spec, fit)
    p = d.run(MissionPlanner(spec))
    assert p.state is State.LANDED
    for a, b in d.legs:
        if np.hypot(*(b[:2] - a[:2])) > 0:
            assert a[2] == b[2]  # horizontal legs are level; climbs and descents are vertical
            xs = np.linspace(a[0], b[0], 200)
            if (xs.min() < 104 + 3) and (xs.max() > 96 - 3):
                assert a[2] >= 85.0
    # no capture point sits under the wall
    for c in d.captures:
        assert not (96 - 2.7 <= c.x <= 104 + 2.7) or c.z >= 85


def test_state_dict_round_trip_continues_identically():
    spec = make_spec()
    fit = one_block_world()
    ref = Driver(spec, fit).run(MissionPlanner(spec))
    d = Driver(spec, fit)
    p = d.run(MissionPlanner(spec), stop=lambda q: q.state is State.CONFIRM and q.cursor == 1)
    meta, arrays = p.state_dict()
    import json

    meta = json.loads(json.dumps(meta))
    q = MissionPlanner.from_state_dict(spec, meta, arrays)
    q = d.run(q)
    assert q.state is ref.state and q.site.as_dict() == ref.site.as_dict()
    assert q.decisions() == ref.decisions()
    bad = dict(arrays, reasons=arrays["reasons"][:1])
    with pytest.raises(InputError, match="reasons"):
        MissionPlanner.from_state_dict(spec, meta, bad)


def test_bad_inputs_are_clear_errors():
    with pytest.raises(InputError, match="strictly decreasing"):
        make_spec(levels=(40.0, 80.0, 120.0))
    with pytest.raises(InputError, match="one value per level"):
        make_spec(level_budget_s=(1.0,))
    with pytest.raises(InputError, match="obstacle_height"):
        make_spec(obstacles=np.zeros((3, 3)))
    p = MissionPlanner(make_spec())
    p.start((100.0, 100.0, 100.0))
    with pytest.raises(InputError, match="only valid at the end of a level"):
        p.level_closed([], [], np.zeros((100, 100)), (0, 0, 0))
    with pytest.raises(InputError, match="already started"):
        p.start((0, 0, 0))
    while p.next_capture() is not None:
        p.captured()
    with pytest.raises(InputError, match="0 or 1"):
        p.level_closed([1], [2], np.zeros((100, 100)), (0, 0, 0))
    with pytest.raises(InputError, match="outside"):
        p.explain(-1, 0)


# ---- sensed obstacles, the descent budget, the summed-area sums -------------------------------


def test_sensed_obstacles_raise_the_map_for_transits_and_captures():
    spec = make_spec()
    p = MissionPlanner(spec)
    p.start((100.0, 100.0, 100.0))
    g = spec.grid
    # GIVEN a crane the prior does not know: sensed at 50 m in cell (50, 50) (x, y in [100, 102))
    crane = 50 * g.cols + 50
    assert p.sensed([crane, crane + 1], [50.0, -0.3]) == 1  # the ground below 0 m changes nothing
    assert p.sensed([crane], [20.0]) == 0 and p.obstacle_height[50, 50] == 50.0  # max(prior, sensed)
    assert spec.obstacle_height.max() == 0.0  # the prior stays as it was
    cells, heights = p.raised_obstacles()
    assert cells.tolist() == [crane] and heights.tolist() == [50.0]
    # THEN a transit across it climbs over it with the margin
    legs = p.transit((80.0, 101.0, 40.0), (120.0, 101.0, 40.0))
    assert [w[2] for w in legs] == [60.0, 60.0, 40.0]
    # and a planned capture point next to it is skipped, not flown into
    cap = p.next_capture()
    i, j, _ = g.world_to_cell(cap.x, cap.y)
    assert p.sensed([int(i) * g.cols + int(j)], [cap.z - 5.0]) == 1
    nxt = p.next_capture()
    assert nxt is not cap and p.stages[-1].record["skipped_unsafe"] == 1
    # a restored planner gets the same map back from raised_obstacles()
    meta, arrays = p.state_dict()
    q = MissionPlanner.from_state_dict(spec, meta, arrays)
    q.sensed(*p.raised_obstacles())
    assert np.array_equal(q.obstacle_height, p.obstacle_height) and q.next_capture() == nxt
    with pytest.raises(InputError, match="sensed height nan m of cell 7"):
        p.sensed([7], [np.nan])
    with pytest.raises(InputError, match="cell index 10000 is not a flat index"):
        p.sensed([10000], [1.0])
    # with a tolerance, the ground lifted a little by the navigation's errors raises nothing
    r = MissionPlanner(make_spec(sensed_tolerance=3.0))
    assert r.sensed([7, 8], [2.9, 3.1]) == 1 and r.raised_obstacles()[0].tolist() == [8]


def test_the_descent_is_commanded_only_when_the_budgets_cover_it():
    spec = make_spec()
    fit = one_block_world()
    d = Driver(spec, fit)
    p = d.run(MissionPlanner(spec), stop=lambda q: q.state is State.LAND)
    t = p.time_s
    assert p.descent_fits(t, 200.0 * t, 0.0, 40.0) and p.state is State.LAND
    # 40 m at 3 m/s is 13.3 s: a budget that ends during the descent aborts before it, in the air
    tight = make_spec(time_budget_s=t + 10.0)
    q = Driver(tight, fit).run(MissionPlanner(tight), stop=lambda q: q.state is State.LAND)
    assert not q.descent_fits(t, 200.0 * t, 0.0, 40.0)
    assert q.state is State.ABORTED and q.log[-1]["descent_s"] == pytest.approx(40.0 / 3.0)
    # once touched down, a spent budget changes nothing: the mission landed
    p.touched_down()
    assert not p.update_totals(1e9, 1e12, 0.0) and p.state is State.LANDED
    with pytest.raises(InputError, match="only valid in state 'land'"):
        p.descent_fits(t, 0.0, 0.0, 40.0)


def test_level_closed_errors_name_the_bad_value():
    p = MissionPlanner(make_spec())
    p.start((100.0, 100.0, 100.0))
    while p.next_capture() is not None:
        p.captured()
    e = np.zeros((100, 100))
    with pytest.raises(InputError, match=r"outcomes must be 0 or 1, got 2 for cell \(0, 5\)"):
        p.level_closed([3, 5], [1, 2], e, (0, 0, 0))
    with pytest.raises(InputError, match=r"cell \(1, 2\) \(flat 102\) got a second trial at level 1"):
        p.level_closed([102, 102], [1, 1], e, (0, 0, 0))
    with pytest.raises(InputError, match="cell index -4 is not a flat index"):
        p.level_closed([-4], [1], e, (0, 0, 0))


@settings(max_examples=20, deadline=None)
@given(rows=st.integers(1, 9), cols=st.integers(1, 9), hr=st.integers(0, 4), hc=st.integers(0, 4),
       seed=st.integers(0, 1000))
def test_box_and_window_sums_match_brute_force(rows, cols, hr, hc, seed):
    from landsite.mission.sites import box_sum, window_sum

    m = np.random.default_rng(seed).random((rows, cols)) < 0.5
    box = box_sum(m, hr, hc)
    want = np.array([[m[max(i - hr, 0):i + hr + 1, max(j - hc, 0):j + hc + 1].sum() for j in range(cols)]
                     for i in range(rows)])
    assert np.array_equal(box, want)
    k = min(rows, cols, hr + 1)
    win = window_sum(m.astype(np.int64), k)
    assert np.array_equal(win, [[m[i:i + k, j:j + k].sum() for j in range(cols - k + 1)]
                                for i in range(rows - k + 1)])
