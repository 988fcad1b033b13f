"""The evaluation's strategies with known answers: the omniscient floor lands on the truly safe site
nearest the destination; the single-level strategies fly one level (the survey level of the start
altitude, or the confirm level) with that level's sensor model and the risk one trial can meet, and
single-low lands on the plaza nearest the destination from the confirm level alone.

Budget: about 10 s (two flights over a hand-built 100 m world with the oracle).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from landsite.app.omniscient import fly_omniscient
from landsite.app.strategies import STRATEGIES, get_strategy
from landsite.app.verdict import judge
from landsite.config import load_config
from landsite.errors import InputError
from landsite.levels import levels_of
from landsite.mission.geometry import site_cells
from landsite.mission.reachability import check_reachability
from landsite.mission.run import Mission
from landsite.segmentation.oracle import OracleSegmenter
from landsite.sim.embedded import EmbeddedSimulator
from landsite.world.truth import block_safe
from worlds import CLEAN_ORACLE, PLAZA_A, two_plaza_world

#: The two-plaza world with exact navigation and the clean oracle: one right answer.
WORLD = {"flight": {"navigation_noise": False}, "mission": {"destination_x": 36.0, "destination_y": 48.0},
         "oracle": CLEAN_ORACLE}


def test_single_level_strategies_fly_one_level_with_its_rates_and_a_risk_one_trial_can_meet():
    cfg = load_config()
    full = levels_of(cfg)
    for name, altitude in (("single-high", 100.0), ("single-low", 25.0)):  # start altitude 100 m
        one = get_strategy(name).configure(cfg, None)
        (lv,) = levels_of(one)
        ref = next(x for x in full if x.altitude == altitude)
        assert lv.altitude == altitude and lv.budget_s == ref.budget_s
        for label in ("sidewalk", "plaza", "grass"):
            assert lv.rates_of(label) == ref.rates_of(label)
        # the risk is raised only as far as one trial needs: an all-success site of the weakest label
        # the planner may choose (its prior Pr(K > kappa) at least tau_feasible) just meets it
        reach = check_reachability(one)
        worst = min(r.best_site_probability for r in reach.rows if r.label in ("sidewalk", "plaza", "grass")
                    and r.prior_exceedance >= cfg.mission.tau_feasible)
        assert 1 - one.mission.risk <= worst < 1 - one.mission.risk + 0.001
        assert one.mission.risk > cfg.mission.risk
    high = get_strategy("single-high").configure(cfg, None)
    assert high.mission.clearance_margin >= 2 * math.hypot(1.0, 100 * math.tan(math.radians(0.3)))
    with pytest.raises(InputError, match="flies"):
        get_strategy("binomial").configure(cfg, "gbd")
    assert list(STRATEGIES)[:4] == ["ours", "binomial", "single-high", "single-low"]


def test_the_omniscient_floor_lands_on_the_truly_safe_site_nearest_the_destination():
    cfg = load_config(overrides=WORLD)
    sim = EmbeddedSimulator(cfg, 0, city=two_plaza_world())
    rec = judge(sim, fly_omniscient(cfg, sim, 0))
    # THEN against every truly safe site, by brute force: none is nearer
    g = sim.grid
    k = site_cells(cfg.flight.drone_radius, cfg.mission.clearance_margin, g.cell_size)
    safe = sim.cells_truth(np.arange(g.size), 0.0).reshape(g.shape)
    i0, j0 = np.nonzero(block_safe(safe, k))
    x, y = g.cell_centre(i0 + (k - 1) / 2.0, j0 + (k - 1) / 2.0)
    nearest = np.hypot(x - 36.0, y - 48.0).min()
    assert rec["outcome"] == "landed" and rec["site_safe"] is True and rec["site_truly_safe"] is True
    assert math.hypot(rec["site"]["x"] - 36.0, rec["site"]["y"] - 48.0) == pytest.approx(nearest)
    x0, x1, y0, y1 = PLAZA_A
    assert x0 <= rec["site"]["x"] <= x1 and y0 <= rec["site"]["y"] <= y1


def test_single_low_lands_on_the_plaza_nearest_the_destination_from_the_confirm_level_alone():
    cfg = get_strategy("single-low").configure(load_config(overrides=WORLD), None)
    sim = EmbeddedSimulator(cfg, 0, city=two_plaza_world())
    mission = Mission(cfg, sim, OracleSegmenter(sim, cfg, seed=0), seed=0, sensor="oracle")
    rec = judge(sim, mission.run())
    assert rec["outcome"] == "landed" and rec["site_safe"] is True
    x0, x1, y0, y1 = PLAZA_A
    assert x0 <= rec["site"]["x"] <= x1 and y0 <= rec["site"]["y"] <= y1
    assert {f["altitude"] for f in rec["frames"]} == {25.0}  # no other level was flown
    assert rec["site"]["score"] >= 1 - cfg.mission.risk
