"""The pure descent planner on synthetic worlds (no simulator, no truth module, no belief grid).

A tiny driver stands in for the closed loop: a capture observes every cell whose centre lies in its
footprint; at the end of a batch each observed cell without a trial at the batch's level gets one,
whose outcome is the world's ``fit`` map at that level; the belief is the conjugate Binomial
Beta(a0 + S, b0 + N - S) and the exceedance is its upper tail, computed here with scipy so the
planner is tested on known numbers; so is the outlook (the predictive success E[K], and the upper
tail after a success at every level below a cell's deepest trial). The site model maps the union
bound of three successes from Beta(3, 2) (U = 1 - 9 (1 - 0.9375) = 0.4375) just above 0.99, so such
a site is declared at risk 0.01 and a site with any failure is not.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from landsite.belief.decision import SiteModel
from landsite.config import load_config
from landsite.errors import InputError
from landsite.grid import Grid
from landsite.levels import levels_of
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
from landsite.mission.plan import PlannerSpec, survey_level
from landsite.mission.planner import MissionPlanner
from landsite.mission.planner_state import planner_state, restore_planner
from landsite.mission.sites import union_bounds
from landsite.mission.states import (
    ACTIVE_STATES,
    END_STATES,
    TRANSITIONS,
    Event,
    State,
    transition,
)
from landsite.sensing.camera import Intrinsics
from landsite.sensing.evidence import LevelClosed, Outlook
from landsite.sensing.ledger import LevelTrials

K640 = Intrinsics.from_hfov(640, 480, math.radians(90.0))
PRIOR = (3.0, 2.0)
KAPPA = 0.5
#: U of three successes from Beta(3, 2) over 9 cells is 0.4375: just declared at risk 0.01.
SITE = SiteModel([[-8.0, 0.0], [0.0, 0.5], [0.43, 0.99], [1.0, 1.0]])
U3 = 1 - 9 * (1 - stats.beta.sf(KAPPA, PRIOR[0] + 3, PRIOR[1]))


def binomial_outlook(a, b, left) -> Outlook:
    """The conjugate update's outlook of cells with posterior Beta(a, b) and ``left`` (rows, cols)
    trials still to come (none left: the confirm trial is done)."""
    return Outlook(np.where(left > 0, a / (a + b), 1.0), stats.beta.sf(KAPPA, a + left, b),
                   stats.beta.sf(KAPPA, a + (left > 0), b))


def make_spec(rows=100, cols=100, obstacles=None, **kw) -> PlannerSpec:
    grid = Grid(0.0, 0.0, 2.0, rows, cols)
    base = dict(
        grid=grid, obstacle_height=np.zeros(grid.shape) if obstacles is None else obstacles,
        intrinsics=K640, levels=(120.0, 80.0, 40.0),
        level_budget_s=(600.0, 400.0, 400.0), kappa=KAPPA, tau_feasible=0.55, risk=0.01, footprint_model=SITE,
        k=3, time_budget_s=5000.0, energy_budget_j=1e9, destination=(grid.width / 2, grid.height / 2),
        search_radius=None, widen_factor=2.0, distance_cost=0.5, transit_margin=10.0, clearance_radius=2.7,
        overlap=0.2, speed_h=10.0, speed_v=3.0, dwell_s=0.2, level_tolerance=3.0,
    )
    base.update(kw)
    return PlannerSpec(**base)


class Driver:
    """Flies a planner through a synthetic world, deterministically, and is the evidence it reads
    (exceedance, outlook and deepest level tried, from its own conjugate Binomial beliefs).

    ``fit`` is the outcome of every cell's trial at every level, or a list of one map per level.
    """

    def __init__(self, spec: PlannerSpec, fit, start=(100.0, 100.0, 120.0), prior=PRIOR):
        self.spec = spec
        n = len(spec.levels)
        maps = fit if isinstance(fit, list | tuple) else [fit] * n
        self.fit = [np.asarray(f, dtype=np.int8) for f in maps]
        self.a0, self.b0 = (np.broadcast_to(np.asarray(v, dtype=float), spec.grid.shape) for v in prior)
        self.S = np.zeros(spec.grid.shape)
        self.N = np.zeros(spec.grid.shape)
        self.tried = np.zeros((n, *spec.grid.shape), dtype=bool)
        self.pos = np.asarray(start, dtype=np.float64)
        self.observed = np.zeros(spec.grid.shape, dtype=bool)
        self.legs: list[tuple[np.ndarray, np.ndarray]] = []
        self.captures = []
        self.time = 0.0
        self.cx, self.cy = spec.grid.centres()

    @property
    def exceedance(self) -> np.ndarray:
        return stats.beta.sf(KAPPA, self.a0 + self.S, self.b0 + self.N - self.S)

    @property
    def deepest(self) -> np.ndarray:
        tried = self.tried[::-1].any(axis=0)
        return np.where(tried, len(self.tried) - 1 - np.argmax(self.tried[::-1], axis=0), -1).astype(np.int8)

    @property
    def outlook(self) -> Outlook:
        a, b = self.a0 + self.S, self.b0 + self.N - self.S
        return binomial_outlook(a, b, len(self.tried) - 1 - self.deepest.astype(np.int64))

    def planner(self) -> MissionPlanner:
        """A planner of this driver's spec reading this driver's evidence."""
        return MissionPlanner(self.spec, self)

    def seen(self, cap) -> np.ndarray:
        fw, fh = footprint_size(cap.z, self.spec.intrinsics)
        return (np.abs(self.cx - cap.x) <= fw / 2) & (np.abs(self.cy - cap.y) <= fh / 2)

    def run(self, planner: MissionPlanner | None = None, max_steps=10_000, stop=None) -> MissionPlanner:
        planner = self.planner() if planner is None else planner
        if not planner.started:
            planner.start(self.pos)
        for _ in range(max_steps):
            if planner.done or (stop is not None and stop(planner)):
                return planner
            if planner.state is State.LAND:
                planner.touched_down()
                continue
            cap = planner.next_capture()
            if cap is None:
                self.close(planner)
                continue
            for wp in planner.transit(self.pos, cap.position):
                self.legs.append((self.pos.copy(), wp.copy()))
                self.time += np.hypot(*(wp[:2] - self.pos[:2])) / 10.0 + abs(wp[2] - self.pos[2]) / 3.0
                self.pos = wp
            self.captures.append(cap)
            self.observed |= self.seen(cap)
            planner.captured()
            planner.update_totals(self.time, 200.0 * self.time, 0.0)
        raise AssertionError("mission did not end")

    def closed(self, n: int) -> LevelClosed:
        """The batch's level closes: every observed cell without a trial at level n gets one."""
        cells = np.flatnonzero(self.observed & ~self.tried[n])
        out = self.fit[n].ravel()[cells]
        self.tried[n].ravel()[cells] = True
        self.S.ravel()[cells] += out
        self.N.ravel()[cells] += 1
        self.observed[:] = False
        z = np.zeros(cells.size, np.int64)
        trials = LevelTrials(n, self.spec.levels[n], cells, out.astype(bool), z, z.astype(np.int32),
                             z.astype(np.int32))
        return LevelClosed(n, trials)

    def close(self, planner: MissionPlanner) -> None:
        planner.batch_closed(self.closed(planner.level), self.pos)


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


def test_union_bounds_match_brute_force():
    rng = np.random.default_rng(1)
    e = rng.uniform(0.8, 1.0, (7, 9))
    u = union_bounds(e, 3)
    assert u.shape == (5, 7)
    for i in range(5):
        for j in range(7):
            assert u[i, j] == pytest.approx(1.0 - np.sum(1.0 - e[i:i + 3, j:j + 3]))
    # unknown cells (NaN) count as e = 0: a site with an unknown cell cannot score well
    e[0, 0] = np.nan
    assert union_bounds(e, 3)[0, 0] == pytest.approx(1.0 - np.sum(1.0 - np.nan_to_num(e[:3, :3])))
    with pytest.raises(InputError, match="holds no 3 x 3 site"):
        union_bounds(np.ones((2, 5)), 3)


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
    e = np.zeros(grid.shape)
    # three clusters of feasible cells; the best is farthest from the start
    e[150:160, 150:160] = 0.95
    e[20:30, 20:30] = 0.80
    e[20:30, 170:180] = 0.70
    feasible = e > 0
    flat = np.flatnonzero(feasible)
    order = flat[np.argsort(-e.ravel()[flat], kind="stable")]  # best first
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
    d = Driver(spec, one_block_world())
    p = d.run()
    assert p.state is State.LANDED
    assert (p.site.i0, p.site.j0) == (70, 20)
    # the declared number is the site model's map of the union bound of three successes
    assert p.site.union_bound == pytest.approx(U3) and p.site.score == pytest.approx(SITE.probability(U3))
    assert p.site.score >= 1 - spec.risk
    events = [t["event"] for t in p.log]
    assert events[0] == "survey_next" and events[-2:] == ["site_declared", "touched_down"]
    assert [c.purpose for c in d.captures][-1] == "confirm" and "confirm_next" in events
    # the last capture is right above the site, at the confirm level
    last = d.captures[-1]
    assert (last.x, last.y, last.z) == (p.site.x, p.site.y, 40.0)
    # the why: a cell of the site was kept at every level and landed on; an unfit cell was dropped
    why = p.explain(71, 21)
    assert any("level 3" in w and "kept" in w for w in why) and "landed on" in why[-2]
    assert any("below tau_feasible" in w for w in p.explain(40, 40))


def test_a_near_site_wins_over_a_slightly_better_one_far_away_by_the_distance_cost():
    # GIVEN a 500 m x 100 m strip, the destination at x = 40 m, one fit site 21 m from it and a
    # slightly better one (a stronger prior, Beta(3.8, 2), not so strong that its confirm trial alone
    # would declare it) 400 m away; both in the search region
    shape = (50, 250)
    near, far = (23, 29), (23, 219)
    fit = one_block_world(shape, near) | one_block_world(shape, far)
    a = np.full(shape, PRIOR[0])
    a[far[0]:far[0] + 3, far[1]:far[1] + 3] = 3.8
    prior = (a, PRIOR[1])
    kw = dict(rows=50, cols=250, destination=(40.0, 50.0), search_radius=500.0)
    spec = make_spec(**kw)
    p = Driver(spec, fit, start=(40.0, 50.0, 120.0), prior=prior).run()
    # THEN the near one is chosen (the far one is better: it would be declared too)
    assert p.state is State.LANDED and (p.site.i0, p.site.j0) == near
    assert math.hypot(p.site.x - 40.0, p.site.y - 50.0) < 25.0
    # and with the drone starting above the far site it is the distance term that decides: without
    # it the far site (better, and under the drone) wins; with it, the one at the destination
    for cost, want in ((0.0, far), (5.0, near)):
        spec = make_spec(distance_cost=cost, **kw)
        q = Driver(spec, fit, start=(440.0, 50.0, 120.0), prior=prior).run()
        assert q.state is State.LANDED and (q.site.i0, q.site.j0) == want, cost


def test_a_site_its_confirm_trial_alone_would_declare_is_confirmed_next_the_levels_between_left_out():
    # GIVEN levels 120, 80 and 40 m and a fit site at the destination with a strong prior, Beta(6, 1):
    # after its survey success, a success at the confirm level alone would declare it (U = 0.965)
    shape = (100, 100)
    site = (48, 48)
    fit = one_block_world(shape, site)
    a = np.full(shape, PRIOR[0])
    a[site[0]:site[0] + 3, site[1]:site[1] + 3] = 6.0
    b = np.full(shape, PRIOR[1])
    b[site[0]:site[0] + 3, site[1]:site[1] + 3] = 1.0
    u = 1 - 9 * (1 - stats.beta.sf(KAPPA, 8.0, 1.0))
    assert SITE.probability(u) >= 0.99
    p = Driver(make_spec(), fit, prior=(a, b)).run()
    # THEN the survey comes first (a site is surveyed before it may skip: its prior alone with a
    # confirm success would pass too), then the confirm capture above it, with no batch at 80 m, and
    # the site is declared on its two trials
    assert p.state is State.LANDED and (p.site.i0, p.site.j0) == site
    assert [r["kind"] for r in p.records] == ["survey", "confirm"]
    assert p.site.union_bound == pytest.approx(u, rel=1e-9)
    # AND a site of the weaker prior, Beta(3, 2), descends level by level as before, and so does
    # this one when direct_confirm is off
    q = Driver(make_spec(), fit).run()
    assert q.state is State.LANDED and [r["kind"] for r in q.records] == ["survey", "descend", "confirm"]
    slow = Driver(make_spec(direct_confirm=False), fit, prior=(a, b)).run()
    assert (slow.site.i0, slow.site.j0) == site
    assert [r["kind"] for r in slow.records] == ["survey", "descend", "confirm"]


def test_a_site_whose_centre_cell_fails_its_confirm_trial_is_not_declared_whatever_its_probability():
    # GIVEN the strong site of the test above, whose centre cell alone fails at the confirm level (a
    # person stepped onto the touchdown spot), and a second such site 40 m away that passes
    shape = (100, 100)
    site, other = (48, 48), (48, 68)
    fit = one_block_world(shape, site) | one_block_world(shape, other)
    confirm = fit.copy()
    confirm[site[0] + 1, site[1] + 1] = 0
    a, b = np.full(shape, PRIOR[0]), np.full(shape, PRIOR[1])
    for at in (site, other):
        a[at[0]:at[0] + 3, at[1]:at[1] + 3], b[at[0]:at[0] + 3, at[1]:at[1] + 3] = 6.0, 1.0
    # its nine cells would still make it: the centre's failure after two successes leaves U = 0.934
    u = 1 - 8 * (1 - stats.beta.sf(KAPPA, 8.0, 1.0)) - (1 - stats.beta.sf(KAPPA, 7.0, 2.0))
    assert SITE.probability(u) >= 0.99
    p = Driver(make_spec(), [fit, fit, confirm], prior=(a, b)).run()
    # THEN it is rejected for what its last view saw on the spot, and the other site is declared
    rejected = [x for x in p.site_log if not x["declared"]]
    assert [(x["i0"], x["j0"]) for x in rejected] == [site] and "the cell under the touchdown point" in \
        rejected[0]["why"] and rejected[0]["score"] >= 0.99
    assert p.state is State.LANDED and (p.site.i0, p.site.j0) == other


def test_the_planner_backtracks_to_candidates_a_budget_cut_when_the_best_fail_at_the_confirm_level():
    # GIVEN levels 120, 60, 30 m; a 22 m plaza A at the destination whose cells pass at 120 and 60 m
    # but fail at 30 m (small hazards only the confirm level resolves), and a site B 84 m away that
    # passes everywhere; a level budget at 60 m too small to cover B after A
    fit = np.zeros((100, 100), np.int8)
    fit[45:56, 45:56] = 1
    fit[90:93, 48:51] = 1
    confirm = fit.copy()
    confirm[45:56, 45:56] = 0
    spec = make_spec(levels=(120.0, 60.0, 30.0), level_budget_s=(600.0, 2.0, 400.0))
    d = Driver(spec, [fit, fit, confirm])
    p = d.run()
    # THEN the first batch at 60 m covers A and cuts B; every A site fails its confirm capture; the
    # planner goes back to 60 m for B, then confirms B and lands there
    batches = p.decisions()["batches"]
    first60 = next(b for b in batches if b["level"] == 2)
    assert first60["budget_cut"] > 0
    assert p.state is State.LANDED and (p.site.i0, p.site.j0) == (90, 48)
    back = [t for t in p.log if t["event"] == "backtrack"]
    assert len(back) == 1 and back[0]["revisit"] and back[0]["level"] == 2
    assert "back to level 2 from level 3" in back[0]["why"]
    rejected = [x for x in p.site_log if not x["declared"]]
    assert rejected and all(45 <= x["i0"] <= 53 and 45 <= x["j0"] <= 53 for x in rejected)
    # the declared site lies in the last feasible set, every cell tried at the confirm level
    ii, jj = p.site.cells()
    e = p.evidence
    assert (e.exceedance[ii, jj] >= spec.tau_feasible).all() and (e.deepest[ii, jj] == spec.confirm).all()


def test_no_safe_cell_anywhere_ends_no_site_after_every_candidate_was_tried_within_the_budget():
    spec = make_spec(search_radius=40.0)
    d = Driver(spec, np.zeros((100, 100), np.int8))
    p = d.run()
    assert p.state is State.NO_SITE
    events = [t["event"] for t in p.log]
    assert events.count("widen") >= 2 and events[-1] == "exhausted"
    assert p.log[events.index("widen")]["search_radius_m"] == 80.0
    assert "no candidate site is left in the whole area" in p.log[-1]["why"]
    # every cell of the area got its survey trial (and failed it) before the planner gave up
    assert (p.evidence.deepest >= 0).all() and (p.evidence.exceedance < spec.tau_feasible).all()
    assert p.time_s < spec.time_budget_s


def test_a_batch_end_that_never_plans_raises_instead_of_returning_nothing(monkeypatch):
    import landsite.mission.planner as planner_module

    spec = make_spec(search_radius=40.0)
    monkeypatch.setattr(planner_module, "_MAX_DECISIONS", 0)
    with pytest.raises(RuntimeError, match="the planner took 0 decisions at one batch end without planning"):
        Driver(spec, one_block_world()).planner().start(np.array([100.0, 100.0, 120.0]))


def test_widening_finds_a_site_outside_the_first_region():
    spec = make_spec(search_radius=60.0)  # the site is 101 m from the destination
    d = Driver(spec, one_block_world(at=(85, 85)))
    p = d.run()
    assert p.state is State.LANDED and (p.site.i0, p.site.j0) == (85, 85)
    assert "widen" in [t["event"] for t in p.log]


def test_a_site_below_the_risk_is_never_declared_nor_flown_to():
    # GIVEN the one fit block, which reaches U = 0.4375 after three successes: below what risk 0.009
    # needs. THEN every site is hopeless from the start (even three successes cannot lift it to
    # 1 - risk): nothing is flown, and the log says why the search ends
    spec = make_spec(risk=0.009)
    d = Driver(spec, one_block_world())
    p = d.run()
    assert p.state is State.NO_SITE and not p.site_log and not d.captures
    assert p.log[-1]["hopeless"] >= 1 and "even if every trial still to come succeeded" in p.log[-1]["why"]
    # at risk 0.01 the same block is confirmed and declared at U = 0.4375
    q = Driver(make_spec(), one_block_world()).run()
    assert q.state is State.LANDED and q.site.union_bound == pytest.approx(U3)


def test_both_numbers_are_given_and_the_risk_holds_the_one_declared_on():
    # GIVEN the one fit block (U = 0.4375 after three successes) and a P(site clear) map that
    # puts it at 0.95: footprint declared at 0.99, the whole site far less sure
    clear = SiteModel([[-8.0, 0.0], [0.43, 0.95], [1.0, 1.0]])
    unmeasured = Driver(make_spec(), one_block_world()).run()
    assert unmeasured.state is State.LANDED and unmeasured.site.p_clear is None  # no map: not given
    foot = Driver(make_spec(clear_model=clear), one_block_world()).run()
    # THEN declared on the footprint, the site carries both numbers, each its own map's
    assert foot.state is State.LANDED and foot.site.score == foot.site.p_footprint
    assert foot.site.p_footprint == pytest.approx(SITE.probability(U3))
    assert foot.site.p_clear == pytest.approx(clear.probability(U3)) and foot.site.p_clear < 0.99
    assert "P(touchdown footprint safe)" in foot.log[-2]["why"]
    # AND declared on the site the same block is hopeless at risk 0.01: P(site clear) cannot reach it
    site = Driver(make_spec(clear_model=clear, declare_on="site"), one_block_world()).run()
    assert site.state is State.NO_SITE and not site.site_log
    # AND at a risk P(site clear) can meet, it is declared on that number
    loose = Driver(make_spec(clear_model=clear, declare_on="site", risk=0.06), one_block_world()).run()
    assert loose.state is State.LANDED and loose.site.score == loose.site.p_clear
    assert "P(site clear)" in loose.log[-2]["why"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), risk=st.floats(0.005, 0.2), share=st.floats(0.0, 0.6),
       flaky=st.floats(0.0, 0.3))
def test_declared_sites_meet_the_risk_lie_in_the_last_feasible_set_and_were_confirmed(seed, risk, share,
                                                                                        flaky):
    rng = np.random.default_rng(seed)
    fit = (rng.uniform(size=(40, 40)) < share).astype(np.int8)
    i0, j0 = rng.integers(0, 37, 2)
    fit[i0:i0 + 3, j0:j0 + 3] = 1
    confirm = fit * (rng.uniform(size=fit.shape) >= flaky)  # transients fail some confirm trials
    spec = make_spec(40, 40, risk=risk, levels=(80.0, 60.0, 40.0), destination=(40.0, 40.0))
    d = Driver(spec, [fit, fit, confirm], start=(40.0, 40.0, 80.0))
    p = d.run()
    assert p.state in (State.LANDED, State.NO_SITE)
    declared = [x for x in p.site_log if x["declared"]]
    assert len(declared) == (p.state is State.LANDED)
    if p.state is State.LANDED:
        ii, jj = p.site.cells()
        assert p.site.score >= 1 - risk
        assert p.site.score == pytest.approx(SITE.probability(1 - np.sum(1 - d.exceedance[ii, jj])))
        assert d.tried[-1][ii, jj].all()  # every cell has its trial at the confirm level
        assert (d.exceedance[ii, jj] >= spec.tau_feasible).all()


def test_a_start_below_the_top_level_surveys_at_the_highest_level_it_reaches_under_the_ceiling():
    # GIVEN levels up to 200 m, a ceiling of 120 m, and a drone starting at 90 m
    cfg = load_config(overrides={"mission": {"levels": [200.0, 150.0, 100.0, 60.0, 25.0], "ceiling_m": 120.0},
                                 "sensing": {"theta": 0.3, "hit": 0.9, "false_alarm": 0.1, "groups": {}}})
    levels = levels_of(cfg)
    # THEN no level above the ceiling is flown, and the confirm level still resolves a 1 m hazard
    assert [lv.altitude for lv in levels] == [100.0, 60.0, 25.0]
    gsd = 2 * 25.0 * math.tan(math.radians(cfg.camera.hfov_deg) / 2) / cfg.camera.width
    assert cfg.mission.hazard_size / gsd >= cfg.mission.hazard_pixels
    # (a block with a stronger prior, Beta(4, 2): two successes reach the risk)
    prior = (np.where(one_block_world() == 1, 4.0, PRIOR[0]), PRIOR[1])
    spec = make_spec(levels=tuple(lv.altitude for lv in levels), level_budget_s=(600.0, 400.0, 400.0))
    assert survey_level(spec.levels, 90.0, 3.0) == 1 and survey_level(spec.levels, 98.0, 3.0) == 0
    assert survey_level(spec.levels, 10.0, 3.0) == 2
    d = Driver(spec, one_block_world(), start=(100.0, 100.0, 90.0), prior=prior)
    p = d.run()
    assert p.state is State.LANDED and p.survey == 1
    assert max(c.z for c in d.captures) == 60.0 and max(w[2] for _, w in d.legs) <= 90.0
    # a ceiling under the confirm level is refused when the configuration loads
    with pytest.raises(Exception, match="ceiling_m = 20 m is below the confirm level 25 m"):
        load_config(overrides={"mission": {"ceiling_m": 20.0}})


def test_budget_and_collision_end_the_mission():
    spec = make_spec(time_budget_s=30.0)
    p = Driver(spec, one_block_world()).run()
    assert p.state is State.ABORTED and p.log[-1]["event"] == "budget_spent"
    p2 = Driver(make_spec(), one_block_world()).planner()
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
    p = d.run()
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


def test_saved_planner_state_round_trip_continues_identically():
    spec = make_spec(level_budget_s=(600.0, 2.0, 400.0))
    fit = np.zeros((100, 100), np.int8)
    fit[45:56, 45:56] = 1
    fit[90:93, 48:51] = 1
    confirm = fit.copy()
    confirm[45:56, 45:56] = 0
    worlds = [fit, fit, confirm]
    ref = Driver(spec, worlds).run()
    d = Driver(spec, worlds)
    # stop in the middle of a batch at level 2, after a backtrack
    p = d.run(stop=lambda q: any(t["event"] == "backtrack" for t in q.log))
    meta, arrays = planner_state(p)
    assert set(arrays).isdisjoint({"depth", "exceedance", "outlook_success", "outlook_best"})  # evidence
    meta = json.loads(json.dumps(meta))
    q = restore_planner(spec, meta, arrays, d)
    q = d.run(q)
    assert q.state is ref.state and q.site.as_dict() == ref.site.as_dict()
    assert q.decisions() == ref.decisions()
    bad = dict(arrays, reason_cells=arrays["reason_cells"][:1])
    with pytest.raises(InputError, match="reasons"):
        restore_planner(spec, meta, bad, d)
    with pytest.raises(InputError, match="saved planner array 'skipped'"):
        restore_planner(spec, meta, dict(arrays, skipped=arrays["skipped"][:3]), d)


def test_bad_inputs_are_clear_errors():
    with pytest.raises(InputError, match="strictly decreasing"):
        make_spec(levels=(40.0, 80.0, 120.0))
    with pytest.raises(InputError, match="one value per level"):
        make_spec(level_budget_s=(1.0,))
    with pytest.raises(InputError, match="obstacle_height"):
        make_spec(obstacles=np.zeros((3, 3)))
    with pytest.raises(InputError, match="risk must be in"):
        make_spec(risk=0.0)
    with pytest.raises(InputError, match="footprint_model must be a SiteModel"):
        make_spec(footprint_model=[[0, 0], [1, 1]])
    with pytest.raises(InputError, match="declare_on must be one of footprint, site"):
        make_spec(declare_on="cells")
    with pytest.raises(InputError, match="declare_on 'site' needs a clear_model"):
        make_spec(declare_on="site")
    with pytest.raises(InputError, match="distance_cost"):
        make_spec(distance_cost=-1.0)
    d = Driver(make_spec(), one_block_world())
    with pytest.raises(InputError, match="the evidence's exceedance must be an array of the grid's shape"):
        MissionPlanner(make_spec(), object())
    with pytest.raises(InputError, match=r"the evidence's exceedance must be .* \(100, 100\), got \(3, 3\)"):
        MissionPlanner(make_spec(), Driver(make_spec(rows=3, cols=3), one_block_world((3, 3), (0, 0))))
    p = d.planner()
    p.start((100.0, 100.0, 120.0))
    with pytest.raises(InputError, match="only valid at the end of a batch"):
        p.batch_closed(d.closed(0), (0, 0, 0))
    with pytest.raises(InputError, match="already started"):
        p.start((0, 0, 0))
    while p.next_capture() is not None:
        p.captured()
    with pytest.raises(InputError, match="level 2 was closed, the batch flew level 1"):
        p.batch_closed(d.closed(1), (0, 0, 0))
    with pytest.raises(InputError, match="outside"):
        p.explain(-1, 0)


# ---- sensed obstacles, the descent budget -----------------------------------------------------


def test_sensed_obstacles_raise_the_map_for_transits_and_captures():
    spec = make_spec()
    d = Driver(spec, one_block_world())
    p = d.planner()
    p.start((100.0, 100.0, 120.0))
    g = spec.grid
    # GIVEN a crane the prior does not know: sensed at 50 m in cell (50, 50) (x, y in [100, 102))
    crane = 50 * g.cols + 50
    assert p.obstacles.sense([crane, crane + 1], [50.0, -0.3]) == 1  # the ground below 0 m changes nothing
    assert p.obstacles.sense([crane], [20.0]) == 0 and p.obstacles.height[50, 50] == 50.0  # max(prior, sens.)
    assert spec.obstacle_height.max() == 0.0  # the prior stays as it was
    cells, heights = p.obstacles.raised()
    assert cells.tolist() == [crane] and heights.tolist() == [50.0]
    # THEN a transit across it climbs over it with the margin
    legs = p.transit((80.0, 101.0, 40.0), (120.0, 101.0, 40.0))
    assert [w[2] for w in legs] == [60.0, 60.0, 40.0]
    # and a planned capture point next to it is skipped, not flown into
    cap = p.next_capture()
    i, j, _ = g.world_to_cell(cap.x, cap.y)
    assert p.obstacles.sense([int(i) * g.cols + int(j)], [cap.z - 5.0]) == 1
    nxt = p.next_capture()
    assert nxt is not cap and p.records[-1]["skipped_unsafe"] == 1
    # a restored planner gets the same map back from raised_obstacles()
    meta, arrays = planner_state(p)
    q = restore_planner(spec, meta, arrays, d)
    q.obstacles.sense(*p.obstacles.raised())
    assert np.array_equal(q.obstacles.height, p.obstacles.height) and q.next_capture() == nxt
    with pytest.raises(InputError, match="sensed height nan m of cell 7"):
        p.obstacles.sense([7], [np.nan])
    with pytest.raises(InputError, match="cell index 10000 is not a flat index"):
        p.obstacles.sense([10000], [1.0])
    # with a tolerance, the ground lifted a little by the navigation's errors raises nothing
    r = MissionPlanner(make_spec(sensed_tolerance=3.0), d)
    assert r.obstacles.sense([7, 8], [2.9, 3.1]) == 1 and r.obstacles.raised()[0].tolist() == [8]


def test_the_descent_is_commanded_only_when_the_budgets_cover_it():
    spec = make_spec()
    fit = one_block_world()
    d = Driver(spec, fit)
    p = d.run(stop=lambda q: q.state is State.LAND)
    t = p.time_s
    assert p.descent_fits(t, 200.0 * t, 0.0, 40.0) and p.state is State.LAND
    # 40 m at 3 m/s is 13.3 s: a budget that ends during the descent aborts before it, in the air
    tight = make_spec(time_budget_s=t + 10.0)
    q = Driver(tight, fit).run(stop=lambda q: q.state is State.LAND)
    assert not q.descent_fits(t, 200.0 * t, 0.0, 40.0)
    assert q.state is State.ABORTED and q.log[-1]["descent_s"] == pytest.approx(40.0 / 3.0)
    # once touched down, a spent budget changes nothing: the mission landed
    p.touched_down()
    assert not p.update_totals(1e9, 1e12, 0.0) and p.state is State.LANDED
    with pytest.raises(InputError, match="only valid in state 'land'"):
        p.descent_fits(t, 0.0, 0.0, 40.0)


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


@settings(max_examples=40, deadline=None)
@given(rows=st.integers(1, 30), cols=st.integers(1, 30), k=st.integers(1, 6), seed=st.integers(0, 10_000))
def test_compiled_window_sums_are_the_summed_area_tables_to_the_bit(rows, cols, k, seed):
    from numpy.lib.stride_tricks import sliding_window_view

    from landsite.mission.sites import block_all, block_min, window_sum, window_sum_reference

    rng = np.random.default_rng(seed)
    kr, kc = min(k, rows), min(k + seed % 3, cols)
    # GIVEN reals over six orders of magnitude (and a few NaN): THEN the very numbers of the reference
    a = rng.random((rows, cols)) * 10.0 ** rng.uniform(-3, 3, (rows, cols))
    a[rng.random((rows, cols)) < 0.03] = np.nan
    got, want = window_sum(a, kr, kc), window_sum_reference(a, kr, kc)
    assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True)
    ints = rng.integers(-1, 6, (rows, cols)).astype(np.int8)
    assert np.array_equal(window_sum(ints, kr, kc), window_sum_reference(ints.astype(np.int64), kr, kc))
    # blocks: the smallest value, and all True, of every kb x kb block
    kb = min(k, rows, cols)
    assert np.array_equal(block_min(ints, kb), sliding_window_view(ints, (kb, kb)).min(axis=(2, 3)))
    mask = rng.random((rows, cols)) < 0.9
    assert np.array_equal(block_all(mask, kb), sliding_window_view(mask, (kb, kb)).all(axis=(2, 3)))
    assert block_all(mask, max(rows, cols) + 1).size == 0
    with pytest.raises(InputError, match="holds no"):
        window_sum(a, rows + 1)


@settings(max_examples=40, deadline=None)
@given(rows=st.integers(1, 40), cols=st.integers(1, 40), seed=st.integers(0, 10_000))
def test_obstacle_maps_refreshed_in_a_box_are_the_whole_area_maps(rows, cols, seed):
    from landsite.mission.geometry import clearance_height, clearance_reach, occluders, refresh_box

    rng = np.random.default_rng(seed)
    h = np.where(rng.random((rows, cols)) < 0.3, rng.uniform(0, 40, (rows, cols)), 0.0)
    occ, clear = occluders(h), clearance_height(h, 2.7, 2.0)
    # GIVEN a box of the map raised (at the area's edge or inside it)
    i0, j0 = int(rng.integers(0, rows)), int(rng.integers(0, cols))
    i1, j1 = int(rng.integers(i0 + 1, rows + 1)), int(rng.integers(j0 + 1, cols + 1))
    h[i0:i1, j0:j1] = np.maximum(h[i0:i1, j0:j1], rng.uniform(0, 60, (i1 - i0, j1 - j0)))
    # WHEN only the box is refreshed THEN both maps are those of the whole area, to the bit
    refresh_box(occ, h, occluders, 2, (i0, i1, j0, j1))
    box = (i0, i1, j0, j1)
    refresh_box(clear, h, lambda x: clearance_height(x, 2.7, 2.0), clearance_reach(2.7, 2.0), box)
    assert np.array_equal(occ, occluders(h)) and np.array_equal(clear, clearance_height(h, 2.7, 2.0))
    # and a reach too short for the filter is not enough (the checker can fail)
    if rows > 6 and cols > 6:
        g = np.zeros((rows, cols))
        stale = clearance_height(g, 2.7, 2.0)
        g[3, 3] = 10.0
        refresh_box(stale, g, lambda x: clearance_height(x, 2.7, 2.0), 0, (3, 4, 3, 4))
        assert not np.array_equal(stale, clearance_height(g, 2.7, 2.0))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), frames=st.integers(1, 4))
def test_the_obstacle_map_reads_as_the_whole_area_after_any_frames(seed, frames):
    from landsite.mission.geometry import clearance_height, occluders
    from landsite.mission.obstacles import ObstacleMap

    rng = np.random.default_rng(seed)
    g = Grid(0.0, 0.0, 2.0, 24, 30)
    prior = np.where(rng.random(g.shape) < 0.2, rng.uniform(0, 30, g.shape), 0.0)
    om = ObstacleMap(prior, g, clearance_radius=2.7, tolerance=0.5)
    # GIVEN frames that sense heights over random cells, read or not in between
    for _ in range(frames):
        cells = rng.choice(g.size, int(rng.integers(1, 40)), replace=False)
        up = om.sense(cells, rng.uniform(-1, 40, cells.size))
        assert 0 <= up <= cells.size
        if rng.random() < 0.5:
            om.clearance()
    # THEN the map is max(prior, sensed over the tolerance), what it derives is that of the whole map,
    # the prior is as it was, and a fresh map given what was raised is the same map
    assert np.all(om.height >= prior) and not np.shares_memory(om.height, prior)
    assert np.array_equal(om.occluders(), occluders(om.height))
    assert np.array_equal(om.clearance(), clearance_height(om.height, 2.7, 2.0))
    again = ObstacleMap(prior, g, clearance_radius=2.7, tolerance=0.5)
    again.sense(*om.raised())
    assert np.array_equal(again.height, om.height)
