"""The closed loop (landsite.mission.run) and `landsite fly`, on small generated and hand-built cities.

Budget: about 1-2 minutes on two free cores (ten 200 m cities with the oracle dominate; each
hand-built 100 m world flies in about 2 s).
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from landsite.app.verdict import judge
from landsite.cli import main
from landsite.config import load_config
from landsite.errors import ConfigError, FileFormatError
from landsite.labels import label_id
from landsite.mission.events import FrameDone
from landsite.mission.reachability import check_reachability, reachability
from landsite.mission.run import Mission
from landsite.prior import prior_table
from landsite.segmentation.oracle import OracleSegmenter
from landsite.sim.embedded import EmbeddedSimulator
from landsite.world.city import City
from landsite.world.truth import block_safe, cell_safe
from worlds import (
    CLEAN_ORACLE,
    JIB,
    JIB_H,
    PLAZA_A,
    PLAZA_B,
    SMALL,
    TEX,
    TOWER,
    TOWER_H,
    jib_world,
    one_site_world,
    two_plaza_world,
)

NO_NOISE = {"flight": {"navigation_noise": False}}


def _cfg(*overrides: dict):
    """The defaults with ``overrides``, flown with the clean oracle: these worlds test the closed loop,
    with one right answer each, not the sensor."""
    merged: dict = {"oracle": dict(CLEAN_ORACLE)}
    for o in overrides:
        for k, v in o.items():
            merged.setdefault(k, {}).update(v)
    return load_config(overrides=merged)


def fly(cfg, seed: int, sim=None, **kw) -> tuple[dict, Mission]:
    """Fly a mission with the oracle; the record comes back with the evaluator's verdict in it."""
    sim = EmbeddedSimulator(cfg, seed) if sim is None else sim
    mission = Mission(cfg, sim, OracleSegmenter(sim, cfg, seed=seed), seed=seed, sensor="oracle", **kw)
    rec = mission.run()
    assert rec["site_safe"] is None  # the mission itself never knows the truth
    return judge(sim, rec), mission


# ---- a hand-built world: two plazas, a tower between them ------------------------------------

class WalkOn:
    """A scripted transient: a person steps onto ``box`` (texels r0, r1, c0, c1) at time ``t`` (s)."""

    def __init__(self, box, t: float) -> None:
        self.box, self.t, self.done = box, t, False

    def advance(self, city, t: float):
        if self.done or t < self.t:
            return []
        r0, r1, c0, c1 = self.box
        city.label[r0:r1, c0:c1] = label_id("person")
        city.height[r0:r1, c0:c1] = 1.7
        city.albedo[r0:r1, c0:c1] = (200, 30, 40)
        self.done = True
        return [self.box]


WORLD_CFG = {"flight": {"navigation_noise": False}, "mission": {"destination_x": 36.0, "destination_y": 48.0}}


def world_sim(cfg, transients=None) -> EmbeddedSimulator:
    return EmbeddedSimulator(cfg, 0, city=two_plaza_world(), transients=transients)


def _strip(record: dict) -> dict:
    out = dict(record)
    out.pop("compute_s")
    out.pop("wall_s", None)
    return out


@pytest.fixture(scope="module")
def world_ref():
    """The two-plaza world's mission, flown once for the tests that compare against it."""
    cfg = _cfg(WORLD_CFG)
    return fly(cfg, 0, sim=world_sim(cfg))


# ---- generated cities --------------------------------------------------------------------------


@pytest.mark.slow
def test_ten_small_cities_land_safely_with_the_oracle():
    # GIVEN ten 200 m cities, the oracle and the default thresholds (exact navigation)
    cfg = _cfg(SMALL, NO_NOISE)
    outcomes = []
    for seed in range(10):
        rec, _ = fly(cfg, seed)
        outcomes.append(rec["outcome"])
        # THEN no mission collides, and every landing is truly safe, declared at probability >= 1 - risk
        assert rec["outcome"] != "collision", (seed, rec["error"])
        if rec["outcome"] == "landed":
            assert rec["site_safe"] is True, (seed, rec["touchdown"])
            assert rec["site"]["score"] >= 1.0 - cfg.mission.risk
    assert outcomes.count("landed") >= 8, outcomes


@pytest.mark.slow
def test_navigation_noise_run_lands_safely_within_the_error():
    cfg = _cfg(SMALL)  # navigation noise on (the default)
    assert cfg.flight.navigation_noise
    rec, _ = fly(cfg, 3)  # a seed that lands (pinned: the test must not pass on a no_site)
    assert rec["outcome"] == "landed" and rec["site_safe"] is True
    td = rec["touchdown"]
    tilt = cfg.mission.levels[-1] * math.tan(math.radians(cfg.flight.attitude_sigma_deg))
    sigma = math.hypot(cfg.flight.gnss_sigma, tilt)
    # exact navigation touches down exactly on the commanded point (error 0.0 m); with noise it does not
    assert 1e-3 < td["error_m"] < 2.0 * sigma + 1.0
    k = rec["site"]["k"]
    # the true touchdown is inside the declared site: the margin covered the error
    half = k * cfg.grid.cell_size / 2 - cfg.flight.drone_radius
    assert abs(td["true"][0] - rec["site"]["x"]) <= half and abs(td["true"][1] - rec["site"]["y"]) <= half
    # the trajectory is the navigation's: it ends where the drone believes it touched down, over the
    # site; the true touchdown point is recorded apart
    _, x, y, _ = rec["trajectory"][-1]
    assert (x, y) == pytest.approx((rec["site"]["x"], rec["site"]["y"]), abs=1e-6)
    assert math.hypot(x - td["true"][0], y - td["true"][1]) == pytest.approx(td["error_m"])


# ---- the hand-built world ----------------------------------------------------------------------


@pytest.mark.slow
def test_tower_between_footprints_is_flown_over_and_a_plaza_is_found(world_ref):
    cfg = _cfg(WORLD_CFG)
    rec, _ = world_ref
    assert rec["outcome"] == "landed" and rec["site_safe"] is True
    # on one of the plazas: A is 26 m nearer the destination, B under the drone after the last level,
    # and T / P_pass weighs the transit against the distance (the near-far trade: test_planner)
    assert any(x0 <= rec["site"]["x"] <= x1 and y0 <= rec["site"]["y"] <= y1
               for x0, x1, y0, y1 in (PLAZA_A, PLAZA_B))
    traj = np.array(rec["trajectory"])
    crossed = False
    for a, b in itertools.pairwise(traj):
        if (min(a[1], b[1]) < TOWER[1] and max(a[1], b[1]) > TOWER[0]
                and min(a[2], b[2]) < TOWER[3] and max(a[2], b[2]) > TOWER[2]):
            crossed = True
            assert min(a[3], b[3]) >= TOWER_H + cfg.mission.transit_margin - 1e-6
    # the levels above the confirm level looked at both plazas, so the tower was crossed at least once
    assert crossed
    above = [f for f in rec["frames"] if f["purpose"] != "confirm"]
    assert any(f["x"] > TOWER[1] for f in above) and any(f["x"] < TOWER[0] for f in above)
    # and the one confirm capture was taken right above the declared site, at the confirm level
    confirm = [f for f in rec["frames"] if f["purpose"] == "confirm"]
    assert len(confirm) == 1
    assert (confirm[0]["x"], confirm[0]["y"], confirm[0]["altitude"]) == pytest.approx(
        (rec["site"]["x"], rec["site"]["y"], cfg.mission.levels[-1]), abs=1e-6)


@pytest.mark.slow
def test_person_walking_onto_the_site_before_its_confirm_capture_makes_the_planner_move_on(world_ref):
    cfg = _cfg(WORLD_CFG)
    ref, _ = world_ref
    first = ref["site"]
    confirm = next(f for f in ref["frames"] if f["purpose"] == "confirm")
    last_level = max(f["t"] for f in ref["frames"] if f["purpose"] != "confirm")
    # GIVEN a person who steps onto the centre cell of the reference's site after the last level above
    # the confirm level flew, before the confirm capture right above the site
    c, r = round(first["x"] / TEX), round(first["y"] / TEX)
    walker = WalkOn((r - 2, r + 2, c - 2, c + 2), 0.5 * (last_level + confirm["t"]))
    rec, m = fly(cfg, 0, sim=world_sim(cfg, walker))
    assert walker.done
    # THEN the confirm capture sees the person: the same site is judged and rejected, not declared
    sites = rec["decisions"]["sites"]
    assert (sites[0]["i0"], sites[0]["j0"]) == (first["i0"], first["j0"]) and sites[0]["declared"] is False
    assert sites[0]["score"] < 1.0 - cfg.mission.risk or sites[0]["min_exceedance"] < cfg.mission.tau_feasible
    assert "rejected after its confirm capture" in " ".join(t["why"] for t in rec["decisions"]["transitions"])
    # AND the mission moves on and lands safely on another site, clear of the person's cell
    assert rec["outcome"] == "landed" and rec["site_safe"] is True
    assert (rec["site"]["i0"], rec["site"]["j0"]) != (first["i0"], first["j0"])
    assert [s["declared"] for s in sites].count(True) == 1 and sites[-1]["declared"] is True
    ci, cj = int(r * TEX // 2), int(c * TEX // 2)  # the person's cell
    i0, j0 = rec["site"]["i0"], rec["site"]["j0"]
    assert not (i0 <= ci < i0 + 3 and j0 <= cj < j0 + 3)
    why = m.planner.explain(ci, cj)
    assert any(w.startswith(f"batch {confirm['batch']}, level {len(cfg.mission.levels)}") and "kept" not in w
               for w in why), why


def test_no_landable_cell_gives_no_site():
    # GIVEN a stale prior: the operator's map shows both plazas, but both are construction sites now
    cfg = _cfg(WORLD_CFG, {"mission": {"search_radius": 30.0}})
    w = two_plaza_world()
    truth = w.label.copy()
    truth[truth == label_id("plaza")] = label_id("construction")
    city = City(w.grid, w.height, truth, w.albedo, prior_label=w.label)
    rec, _ = fly(cfg, 0, sim=EmbeddedSimulator(cfg, 0, city=city))
    # THEN the drone looks, finds nothing, widens the region once, looks again, and gives up
    assert rec["outcome"] == "no_site" and rec["site"] is None and rec["touchdown"] is None
    assert rec["flight"]["frames"] >= 1 and rec["batches"][0]["trials"] > 0
    assert [t["event"] for t in rec["decisions"]["transitions"]][-2:] == ["widen", "exhausted"]


def test_budget_abort():
    # the descent level by level (a site straight to its confirm view lands inside the budget)
    cfg = _cfg(WORLD_CFG, {"mission": {"time_budget_s": 60.0, "direct_confirm": False}})
    rec, _ = fly(cfg, 0, sim=world_sim(cfg))
    assert rec["outcome"] == "aborted" and rec["touchdown"] is None


@pytest.mark.slow
@pytest.mark.parametrize("stop_at", [2, 3])
def test_resume_gives_the_same_record(tmp_path, stop_at, world_ref):
    cfg = _cfg(WORLD_CFG)
    ref, _ = world_ref  # three frames: the survey's two and the confirm capture

    def interrupt(event):
        if isinstance(event, FrameDone) and event.frames == stop_at:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fly(cfg, 0, sim=world_sim(cfg), state_dir=tmp_path / "cut", progress=interrupt)
    sim = world_sim(cfg)
    m = Mission(cfg, sim, OracleSegmenter(sim, cfg, seed=0), seed=0, sensor="oracle",
                state_dir=tmp_path / "cut")
    m.resume()
    assert len(m.frames) == stop_at - 1
    rec = m.run()
    rec = judge(sim, rec)
    assert _strip(rec) == _strip(ref)
    assert np.array_equal(m.planner.obstacles.height, world_ref[1].planner.obstacles.height)
    assert len(m.thumbs) == len(rec["frames"])
    # a resume with another seed or configuration is refused
    other = _cfg(WORLD_CFG, {"mission": {"risk": 0.02}})
    m2 = Mission(other, world_sim(other), OracleSegmenter(sim, other), seed=0, sensor="oracle",
                 state_dir=tmp_path / "cut")
    with pytest.raises(FileFormatError, match="config_digest"):
        m2.resume()
    with pytest.raises(FileFormatError, match="no saved mission"):
        Mission(cfg, sim, OracleSegmenter(sim, cfg), seed=0, state_dir=tmp_path / "none").resume()


# ---- `landsite fly` ------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_fly_writes_the_outputs_and_resumes(tmp_path, capsys):
    conf = tmp_path / "small.toml"
    conf.write_text("[city]\nsize_m = 200.0\n[oracle]\n"  # the clean oracle: this seed lands
                    + "".join(f"{k} = {json.dumps(v)}\n" for k, v in CLEAN_ORACLE.items()))
    out = tmp_path / "out"
    assert main(["fly", "--seed", "2", "--config", str(conf), "--sensor", "oracle", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "sensor oracle" in err and "outcome:" in err
    rec = json.loads((out / "mission.json").read_text())
    for key in ("outcome", "site", "site_safe", "batches", "phases", "level_closes", "flight", "compute_s",
                "decisions"):
        assert key in rec
    assert rec["weights_sha256"] is None  # the oracle has no weights
    assert rec["levels_flown"] == load_config().mission.flown_levels()
    # every batch flown is a phase with its planned and flown time, and the landing is the last
    flown = [b for b in rec["batches"] if "time_end_s" in b]
    assert [p.get("batch") for p in rec["phases"]] == [b["batch"] for b in flown] + [None]
    assert rec["phases"][-1]["phase"] == "landing" and all(p["flown_s"] > 0 for p in rec["phases"])
    assert sum(b["frames"] for b in rec["batches"]) == rec["flight"]["frames"]
    assert set(rec["compute_s"]) >= {"render", "segment", "trials", "belief", "plan", "total"}
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 4 and "<script" not in html and "http" not in html
    import imageio.v3 as iio

    assert iio.imread(out / "descent.gif", index=None).shape[0] == rec["flight"]["frames"]
    # --resume on the finished mission replays it and writes the same record
    assert main(["fly", "--seed", "2", "--config", str(conf), "--sensor", "oracle", "--out", str(out),
                 "--resume"]) == 0
    assert _strip(json.loads((out / "mission.json").read_text())) == _strip(rec)


@pytest.mark.parametrize(("toml", "message"), [
    ("[mission]\nkappa = 2.0\n", "mission.kappa = 2.0 is out of range"),
    ("[mission]\nflying_height = 3\n", "unknown key 'mission.flying_height'"),
    ("[mission]\nlevels = [200.0, 100.0, 60.0]\nlevel_budget_s = [300.0]\n", "too high to resolve"),
    ("[mission]\nlevels = [100.0, 200.0, 40.0]\nlevel_budget_s = [300.0]\n", "strictly decreasing"),
    ("[mission]\nlevels = [100.0, 0.0]\nlevel_budget_s = [300.0]\n", "every altitude must be > 0 m"),
    ("[mission]\nlevels = []\n", "mission.levels is empty: at least the confirm level is needed"),
    ("[mission]\nrisk = 0.0001\n", "mission.risk = 0.0001 cannot be met"),
    ("[mission]\nclearance_margin = 0.5\n", "below 2 sigma"),
    ("[sensing]\ntheta = [0.1, 0.2]\n", "sensing.theta has 2 entries but the mission has 5 levels"),
    ("[sensing]\nhit = 0.3\nfalse_alarm = 0.4\n", "sensing.false_alarm = 0.4 must be below sensing.hit"),
    ("[sensing]\nlevel_tolerance = 20.0\n", "not more than twice sensing.level_tolerance"),
    ("[prior.table]\nsidewalk = [40.0, 1.0]\n", "met by a prior alone"),
])
def test_bad_configuration_is_a_clear_error_before_flying(tmp_path, capsys, toml, message):
    conf = tmp_path / "bad.toml"
    conf.write_text(toml)
    out = tmp_path / "out"
    assert main(["fly", "--config", str(conf), "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not (out / "state").exists()
    assert main(["config", "--config", str(conf)]) == 2


def test_missing_configured_weights_are_a_clear_error_before_flying(tmp_path, capsys):
    conf = tmp_path / "w.toml"
    conf.write_text('[segmentation]\nweights = "no/such/bisenet.pt"\n')
    assert main(["fly", "--config", str(conf), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "segmentation.weights = 'no/such/bisenet.pt' is not a file" in err and "building" not in err


def test_unwritable_out_is_a_clear_error_before_flying(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert main(["fly", "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err
    assert "cannot be created or written" in err and "building" not in err
    assert main(["fly", "--out", str(tmp_path / "fresh"), "--resume"]) == 2
    assert "no saved mission" in capsys.readouterr().err


def test_unreachable_risk_is_refused_by_the_mission():
    cfg = _cfg(WORLD_CFG, {"mission": {"risk": 0.0001}})
    with pytest.raises(ConfigError, match="cannot be met"):
        Mission(cfg, world_sim(cfg), OracleSegmenter(world_sim(cfg), cfg), seed=0)


# ---- the touchdown, the stale crane, the one safe site, wiring -----------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("when", ["during the descent", "after the touchdown"])
def test_a_touchdown_always_ends_as_landed(world_ref, when):
    # GIVEN the reference mission: the land command at t_cmd, the touchdown at t_down
    ref, _ = world_ref
    t_cmd, t_down = ref["trajectory"][-2][0], ref["trajectory"][-1][0]
    cfg0 = _cfg(WORLD_CFG)
    descent = cfg0.mission.levels[-1] / cfg0.flight.max_vertical_speed  # from the confirm level (25 m)
    assert ref["outcome"] == "landed" and t_down - t_cmd == pytest.approx(descent, rel=0.05)
    # the landing is the record's last phase: planned and flown as the descent from the confirm level
    assert ref["phases"][-1] == {"phase": "landing", "planned_s": pytest.approx(descent),
                                 "flown_s": pytest.approx(t_down - t_cmd)}
    budget = t_cmd + 0.5 * (t_down - t_cmd) if when == "during the descent" else t_down + 1.0
    cfg = _cfg(WORLD_CFG, {"mission": {"time_budget_s": budget}})
    rec, m = fly(cfg, 0, sim=world_sim(cfg))
    if when == "during the descent":
        # THEN the budget is checked before the descent is commanded: aborted in the air, no touchdown
        assert rec["outcome"] == "aborted" and rec["touchdown"] is None and rec["site"] is None
        assert rec["site_safe"] is None and not any(c[0] == "land" for c in m.commands)
        assert "descent" in rec["decisions"]["transitions"][-1]["why"]
        assert "landing" not in [p["phase"] for p in rec["phases"]]  # never flown
    else:
        # a touchdown is landed, whatever its descent cost
        assert rec["outcome"] == "landed" and rec["site_safe"] is True
    # never an aborted mission with a touchdown
    assert (rec["outcome"] == "landed") == (rec["touchdown"] is not None)


@pytest.mark.slow
def test_a_stale_crane_is_sensed_and_flown_over(monkeypatch):
    cfg = _cfg(NO_NOISE, {"mission": {"direct_confirm": False}})  # every level flown, the jib between
    sim = EmbeddedSimulator(cfg, 0, city=jib_world())
    assert sim.prior_map().height.max() == 0.0  # the operator's map does not know the jib
    rec, m = fly(cfg, 0, sim=sim)
    # THEN the depth of the frames raised the obstacle map over the jib, and no leg went through it
    assert rec["outcome"] == "landed" and rec["site_safe"] is True and rec["error"] is None
    assert sum(f.get("obstacles_raised", 0) for f in rec["frames"]) > 0
    jj = slice(round(JIB[0] / 2), round(JIB[1] / 2))
    assert m.planner.obstacles.height[10:40, jj].min() >= JIB_H - 1.0
    assert m.spec.obstacle_height[10:40, jj].max() == 0.0  # the prior is as it was
    traj = np.array(rec["trajectory"])
    crossings = [(a, b) for a, b in itertools.pairwise(traj)
                 if min(a[1], b[1]) < JIB[1] and max(a[1], b[1]) > JIB[0]]
    assert crossings and all(min(a[3], b[3]) >= JIB_H + cfg.mission.transit_margin - 1.0
                             for a, b in crossings)
    # and without sensed heights the same mission flies into it at the confirm level
    from landsite.mission.obstacles import ObstacleMap

    monkeypatch.setattr(ObstacleMap, "sense", lambda self, cells, heights: 0)
    blind, _ = fly(cfg, 0, sim=EmbeddedSimulator(cfg, 0, city=jib_world()))
    assert blind["outcome"] == "collision"


@pytest.mark.parametrize("world", ["jib", "city"])
def test_the_planner_flies_what_its_whole_area_computation_flies(monkeypatch, world):
    """The planner's sums come from compiled summed-area tables, its blocks from shifted minima, and
    its obstacle maps are refreshed where a frame raised them: the same missions, to the bit, as the
    plain whole-area statements of each (a sensed jib; a generated city with the noisy oracle)."""
    from numpy.lib.stride_tricks import sliding_window_view

    from landsite.mission import obstacles, planner, sites

    cfg = _cfg(NO_NOISE) if world == "jib" else load_config(overrides=SMALL)

    def flown() -> dict:
        sim = EmbeddedSimulator(cfg, 4, city=jib_world() if world == "jib" else None)
        return _strip(fly(cfg, 4, sim=sim)[0])

    fast = flown()
    assert world != "jib" or sum(f["obstacles_raised"] for f in fast["frames"]) > 0
    for module in (sites, planner):
        monkeypatch.setattr(module, "window_sum", sites.window_sum_reference)
    monkeypatch.setattr(planner, "block_min", lambda a, k: sliding_window_view(a, (k, k)).min(axis=(2, 3)))
    monkeypatch.setattr(planner, "block_all", lambda m, k: sites.window_sum_reference(
        np.asarray(m, np.int64), k) == k * k)
    monkeypatch.setattr(obstacles, "refresh_box",
                        lambda out, source, fn, reach, box: np.copyto(out, fn(source)))
    assert flown() == fast


def test_a_world_with_exactly_one_safe_site_finds_it_in_the_closed_loop():
    # the one safe site is sidewalk: at the calibrated defaults its best site (a success per cell at
    # each of the five levels a 100 m start flies) reaches 0.994 >= 0.99 (the reachability table)
    cfg = _cfg(NO_NOISE)
    assert "sidewalk" in [r.label for r in check_reachability(cfg).rows if r.best_site_probability >= 0.99]
    city = one_site_world()
    sim = EmbeddedSimulator(cfg, 0, city=city)
    safe_sites = np.argwhere(block_safe(cell_safe(city, sim.grid, cfg), 3))
    assert safe_sites.tolist() == [[23, 7]]  # truth: one site, and only one
    rec, _ = fly(cfg, 0, sim=sim)
    assert rec["outcome"] == "landed" and rec["site_safe"] is True
    assert (rec["site"]["i0"], rec["site"]["j0"]) == (23, 7)
    # after the survey exactly one candidate site is left, and it is the only site ever judged
    descend = [b for b in rec["batches"] if b["kind"] == "descend"]
    assert descend and all(b["candidates"] == 1 for b in descend)
    assert [(s["i0"], s["j0"], s["declared"]) for s in rec["decisions"]["sites"]] == [(23, 7, True)]


def test_the_mission_builds_its_evidence_for_the_belief_model():
    cfg = _cfg(WORLD_CFG, {"mission": {"belief": "binomial"}})
    sim = world_sim(cfg)
    m = Mission(cfg, sim, OracleSegmenter(sim, cfg), seed=0)
    # the paper's conjugate update: independent, error-free trials (theta 0, hit 1, false alarm 0)
    rates = [lv.rates for lv in m.levels]
    assert [(r.theta, r.hit, r.false_alarm) for r in rates] == [(0.0, 1.0, 0.0)] * len(cfg.mission.levels)
    assert m.pipeline.evidence is m.evidence and m.planner.evidence is m.evidence
    assert m.evidence.ledger is m.ledger and m.evidence.belief is m.belief and m.evidence.levels == m.levels
    assert m.ledger.altitudes == tuple(cfg.mission.levels)
    gbd = Mission(_cfg(WORLD_CFG), sim, OracleSegmenter(sim, cfg), seed=0)
    assert [lv.rates.theta for lv in gbd.levels] == list(cfg.sensing.theta)


def test_make_segmenter_passes_the_segmentation_configuration(monkeypatch):
    import landsite.segmentation.segmenter as segmenter
    from landsite.app.parts import make_segmenter

    got = []

    class Recorder:
        def __init__(self, cfg):
            got.append(cfg)

    monkeypatch.setattr(segmenter, "BiSeNetSegmenter", Recorder)
    cfg = _cfg({"segmentation": {"threads": 3, "batch_frames": 2, "weights": "mine.pt"}})
    make_segmenter("bisenet", None, cfg, 0)
    assert got == [cfg.segmentation]


def test_reachability_table_and_a_risk_met_by_a_prior_alone():
    from scipy import stats

    from landsite.belief.decision import SiteModel

    # the binomial belief (a perfect sensor whatever the rates say): L successes give Beta(a + L, b)
    # exactly, and a site of k x k such cells is safe with probability g(1 - k^2 Pr(p < kappa))
    cfg = _cfg({"mission": {"belief": "binomial"}})
    table = prior_table(cfg.prior.table)
    reach = reachability(cfg, table)
    g = SiteModel(cfg.mission.site_maps(3)[0])
    row = next(r for r in reach.rows if r.label == "sidewalk")
    a, b = table["sidewalk"]
    n, k = len(cfg.mission.levels), reach.k  # a 100 m start flies every default level, 100 m down
    assert n == reach.levels == 5 and k == 3
    # with a 120 m level above them, a 100 m start still flies five, a 120 m start six
    six = {"mission": {"belief": "binomial", "levels": [120.0, 100.0, 80.0, 55.0, 40.0, 25.0]},
           "sensing": {"theta": 0.3, "hit": 0.9, "false_alarm": 0.05, "groups": {}}}
    assert reachability(_cfg(six), table).levels == 5
    high = reachability(_cfg(six, {"flight": {"start_altitude": 120.0}}), table)
    assert high.levels == 6 and next(r for r in high.rows if r.label == "sidewalk").best_exceedance == \
        pytest.approx(stats.beta.sf(0.5, a + 6, b), rel=1e-9)
    assert row.prior_exceedance == pytest.approx(stats.beta.sf(0.5, a, b), rel=1e-9)
    assert row.best_exceedance == pytest.approx(stats.beta.sf(0.5, a + n, b), rel=1e-9)
    assert row.prior_site_probability == pytest.approx(
        float(g.probability(1 - k * k * stats.beta.cdf(0.5, a, b))), rel=1e-9)
    assert row.best_site_probability == pytest.approx(
        float(g.probability(1 - k * k * stats.beta.cdf(0.5, a + n, b))), rel=1e-9)
    assert reach.best.best_site_probability == max(r.best_site_probability for r in reach.rows
                                                   if not r.transient)
    assert reach.best.best_site_probability >= 1 - cfg.mission.risk and not reach.problems()
    assert "verdict: OK" in reach.format()
    # both numbers at best, each by its own map: the declared one is the footprint's by default, and
    # P(site clear) is given once a calibration measured its map (the shipped one has), not before
    assert reach.declared == "P(touchdown footprint safe)" and row.best_footprint_probability == \
        row.best_site_probability
    u_best = 1 - k * k * stats.beta.cdf(0.5, a + n, b)
    assert row.best_clear_probability == pytest.approx(
        float(SiteModel(cfg.mission.site_maps(k)[1]).probability(u_best)), rel=1e-9)
    unmeasured = reachability(_cfg({"mission": {"belief": "binomial", "clear_calibration": None}}), table)
    assert all(r.best_clear_probability is None for r in unmeasured.rows)
    clear = [[0.0, 0.0], [0.9, 0.5], [1.0, 0.999]]
    on_site = reachability(_cfg({"mission": {"belief": "binomial", "declare_on": "site",
                                             "clear_calibration": {3: clear}}}), table)
    site_row = next(r for r in on_site.rows if r.label == "sidewalk")
    assert on_site.declared == "P(site clear)"
    assert site_row.best_site_probability == site_row.best_clear_probability == pytest.approx(
        float(SiteModel(clear).probability(u_best)), rel=1e-9)
    assert "declared when P(site clear) >= 0.99" in on_site.format()
    with pytest.raises(ConfigError, match="declare_on = 'site' needs mission.clear_calibration"):
        _cfg({"mission": {"declare_on": "site", "clear_calibration": None}})
    # a prior that alone meets the risk is refused: the observations would not matter
    easy = _cfg({"prior": {"table": {"sidewalk": [40.0, 1.0]}}})
    with pytest.raises(ConfigError, match=r"met by a prior alone: 3 x 3 sidewalk cells have P\(touchdown "
                                          r"footprint safe\) 0.99"):
        check_reachability(easy)
