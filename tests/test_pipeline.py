"""Frame -> segmenter -> counts -> evidence store: ledger and belief (landsite.sensing.pipeline,
landsite.sensing.evidence)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from landsite.belief import BeliefGrid, posterior
from landsite.config import OracleConfig, load_config
from landsite.errors import InputError
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, label_id
from landsite.levels import levels_of
from landsite.segmentation.oracle import OracleSegmenter
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, back_project_image, camera_to_world
from landsite.sensing.evidence import EvidenceStore
from landsite.sensing.ledger import LevelLedger
from landsite.sensing.pipeline import STAGES, FrameUpdate, Segmenter, SensingPipeline
from worlds import CLEAN_ORACLE

K = Intrinsics.from_hfov(160, 120, math.pi / 2)  # fx = 80 px
GRID = Grid(0.0, 0.0, 2.0, 100, 100)
SIDEWALK, FURNITURE = label_id("sidewalk"), label_id("street_furniture")
HAZARD = (100.0, 101.0, 100.0, 102.0)  # the western half of cell (50, 50)
CELL = 50 * 100 + 50


def nadir(x: float, y: float, h: float, frame_id: int, k: Intrinsics = K) -> Frame:
    pose = BodyPose(x, y, h)
    return Frame(np.zeros((k.height, k.width, 3), np.uint8), np.full((k.height, k.width), h, np.float32),
                 camera_to_world(pose), k, float(frame_id), h, pose, frame_id=frame_id)


class WorldSegmenter:
    """A test segmenter: sidewalk everywhere, street furniture over HAZARD (perfect, one-hot)."""

    def __init__(self) -> None:
        self.calls = 0

    def segment(self, frame: Frame) -> np.ndarray:
        self.calls += 1
        pts = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
        x0, x1, y0, y1 = HAZARD
        x, y = pts[..., 0], pts[..., 1]
        lab = np.where((x >= x0) & (x < x1) & (y >= y0) & (y < y1), FURNITURE, SIDEWALK)
        return (np.arange(NUM_CLASSES)[:, None, None] == lab[None]).astype(np.float32)


#: The sensor model of these tests, one for every level and label (the shipped calibration has one
#: per default level, and its own groups): the tests are about the pipeline's arithmetic.
RATES = {"theta": 0.3, "hit": 0.95, "false_alarm": 0.1}


def config(levels=(40.0, 10.0), belief: str = "gbd", groups=None):
    return load_config(overrides={"mission": {"levels": list(levels), "level_budget_s": [100.0],
                                              "belief": belief},
                                  "sensing": {**RATES, "groups": groups or {}}})


PRIOR = np.full(GRID.shape, SIDEWALK)  # the prior label of every cell


def pipeline(seg, cfg, prior=PRIOR, ledger=None) -> SensingPipeline:
    """A pipeline into a fresh store: Beta(2, 2) beliefs, the configuration's levels."""
    belief = BeliefGrid(np.full(GRID.shape, 2.0), np.full(GRID.shape, 2.0), n_max=len(cfg.mission.levels))
    return SensingPipeline.from_config(seg, EvidenceStore.from_config(GRID, cfg, belief, prior_label=prior,
                                                                      ledger=ledger), cfg)


def make(levels=(40.0, 10.0), segmenter=None, belief_model: str = "gbd"):
    seg = segmenter or WorldSegmenter()
    pipe = pipeline(seg, config(levels, belief_model))
    return pipe, seg, pipe.belief


def test_a_descent_gives_one_trial_per_level_and_reports_what_changed():
    pipe, seg, belief = make()
    # level 1 (40 m, GSD 0.5 m): two overlapping frames
    u1 = pipe.process(nadir(101.0, 101.0, 40.0, 0), 0)
    u2 = pipe.process(nadir(111.0, 101.0, 40.0, 1), 0)
    assert isinstance(u1, FrameUpdate) and u1.level == 0
    assert CELL in u1.views.cells and CELL not in u2.views.cells  # frame 1 sees it no better
    k = np.searchsorted(u1.views.cells, CELL)
    assert u1.views.n_pc[k] == 16 and u1.views.n_p[k] == 8 and not u1.views.outcomes[k]
    assert np.array_equal(u1.counts.cells, np.sort(u1.counts.cells)) and u1.frame_id == 0
    assert set(u1.timings) == set(STAGES) and u1.timings["segment"] > 0
    # descending through 25 m: between levels, not even segmented; nor is a frame said to be of
    # level 1 that is more than the tolerance (3 m) off its altitude
    calls = seg.calls
    for between in (pipe.process(nadir(101.0, 101.0, 25.0, 2), None),
                    pipe.process(nadir(101.0, 101.0, 36.9, 2), 0)):
        assert between.level is None and between.counts is None and between.views is None
    assert seg.calls == calls and pipe.ledger.open_level == 0
    # a frame of level 2 (10 m) while level 1 is open: the caller closes level 1 first
    with pytest.raises(InputError, match="level 0 .* is still open: close it first"):
        pipe.process(nadir(101.0, 101.0, 10.0, 3), 1)
    first = pipe.close_level()
    u3 = pipe.process(nadir(101.0, 101.0, 10.0, 3), 1)
    assert first.level == 0 and u3.level == 1
    assert belief.trial_counts().reshape(-1)[CELL] == 1
    assert np.array_equal(np.flatnonzero(belief.trial_counts().reshape(-1)), first.trials.cells)
    assert set(first.trials.frame_ids.tolist()) <= {0, 1}
    # the store's exceedance is the belief after the trials
    after = pipe.evidence.exceedance
    assert np.array_equal(after, belief.exceedance(config().mission.kappa)) and not after.flags.writeable
    # ... with the level's rates: a success from Beta(2, 2), then the second level's dependent trial
    assert after.reshape(-1)[CELL + 2] == pytest.approx(
        posterior(2, 2, [1], 0.0, RATES["hit"], RATES["false_alarm"]).exceedance(0.5))
    assert pipe.evidence.deepest.reshape(-1)[CELL] == 0 and pipe.evidence.deepest[0, 0] == -1
    closed = pipe.close_level()
    trials = closed.trials
    assert closed.level == trials.level == 1 and CELL in trials.cells
    hist = belief.history.reshape(-1, 2)
    assert hist[CELL].tolist() == [0, 0]  # the half-covered cell fails at both levels
    assert hist[CELL + 2].tolist() == [1, 1]  # its clean neighbour succeeds at both
    r = [RATES[k] for k in ("theta", "hit", "false_alarm")]
    assert pipe.evidence.exceedance.reshape(-1)[CELL + 2] == pytest.approx(
        posterior(2, 2, [1, 1], [0.0, r[0]], r[1], r[2]).exceedance(0.5))
    assert pipe.evidence.deepest.reshape(-1)[CELL] == 1
    assert pipe.timings["belief"] > 0 and pipe.timings["count"] > 0


def test_full_size_frame_with_the_oracle():
    class FlatTruth:
        def truth(self, frame):
            cov = np.zeros((NUM_CLASSES, *frame.shape), np.float32)
            cov[SIDEWALK] = 1.0
            cov[SIDEWALK, 200:216, 300:316] = 0.0
            cov[FURNITURE, 200:216, 300:316] = 1.0  # a 16 px object in the image centre
            return cov

    k = Intrinsics.from_hfov(640, 480, math.pi / 2)
    clean = OracleSegmenter(FlatTruth(), OracleConfig(**CLEAN_ORACLE), seed=0)
    pipe, _, belief = make(levels=(100.0, 20.0), segmenter=clean)
    up = pipe.process(nadir(101.0, 100.0, 20.0, 0, k=k), 1)
    assert up.level == 1 and len(up.counts) == 20 * 15  # 40 x 30 m, cell-aligned, 1024 px per cell
    assert np.all(up.counts.n_pc == 1024)
    trials = pipe.close_level().trials
    assert len(trials) == 20 * 15 and 1 <= np.count_nonzero(~trials.outcomes) <= 4
    assert belief.trial_counts().sum() == len(trials)


def test_bad_segmenter_output_and_bad_wiring():
    class Float64:
        def segment(self, frame):
            return np.full((NUM_CLASSES, *frame.shape), 1.0 / NUM_CLASSES)

    pipe, _, _ = make(segmenter=Float64())
    with pytest.raises(InputError, match="float32"):
        pipe.process(nadir(101.0, 101.0, 40.0, 0), 0)
    assert pipe.ledger.open_level is None  # nothing was recorded
    _, seg, belief = make()
    ledger = LevelLedger.from_config(GRID, config())
    levels = levels_of(config())
    store = EvidenceStore(ledger, belief, levels=levels, prior_label=PRIOR)
    with pytest.raises(InputError, match="segment"):
        SensingPipeline(object(), store)
    with pytest.raises(InputError, match="evidence must be an EvidenceStore, got LevelLedger"):
        SensingPipeline(seg, ledger)
    with pytest.raises(InputError, match="LevelLedger"):
        EvidenceStore(object(), belief, levels=levels, prior_label=PRIOR)
    small = BeliefGrid(np.full((3, 3), 2.0), np.full((3, 3), 2.0), n_max=2)
    with pytest.raises(InputError, match="shape"):
        EvidenceStore(ledger, small, levels=levels, prior_label=PRIOR)
    with pytest.raises(InputError, match="needs the levels' sensor models and the cells' prior labels"):
        EvidenceStore(ledger, belief)
    with pytest.raises(InputError, match="not the ledger's"):
        EvidenceStore(ledger, belief, levels=levels[:1], prior_label=PRIOR)
    with pytest.raises(InputError, match="Frame"):
        SensingPipeline(seg, store).process(np.zeros((4, 4)), 0)
    with pytest.raises(InputError, match="level must be an index in 0..1, got 2"):
        SensingPipeline(seg, store).process(nadir(101.0, 101.0, 40.0, 0), 2)
    with pytest.raises(InputError, match="an evidence store without a belief grid has no exceedance"):
        EvidenceStore(ledger).exceedance  # noqa: B018 - the property raises
    assert isinstance(seg, Segmenter)


def test_pose_outside_the_grid_and_no_valid_depth():
    pipe, _, belief = make()
    far = pipe.process(nadir(-900.0, -900.0, 40.0, 0), 0)
    assert far.level == 0 and len(far.counts) == 0 and len(far.views.cells) == 0
    f = nadir(101.0, 101.0, 40.0, 1)
    blind = Frame(f.rgb, np.full(f.shape, np.nan, np.float32), f.t_world_camera, K, 1.0, 40.0, f.pose,
                  frame_id=1)
    assert len(pipe.process(blind, 0).counts) == 0
    assert len(pipe.close_level().trials) == 0 and belief.trial_counts().sum() == 0


def test_from_config_is_the_one_construction_path_and_honours_the_belief_model():
    gbd, _, _ = make()
    binomial, _, belief = make(belief_model="binomial")
    theta = config().sensing.theta
    gl, bl = gbd.evidence.levels, binomial.evidence.levels
    assert [lv.rates.theta for lv in gl] == [theta, theta] and theta > 0
    assert [(lv.rates.hit, lv.rates.false_alarm) for lv in gl] == [(RATES["hit"], RATES["false_alarm"])] * 2
    assert [(lv.rates.theta, lv.rates.hit, lv.rates.false_alarm) for lv in bl] == [(0, 1, 0)] * 2
    assert binomial.ledger.altitudes == (40.0, 10.0)
    # a saved ledger is taken as it is, if it has the configuration's grid and levels
    again = pipeline(WorldSegmenter(), config(belief="binomial"), ledger=binomial.ledger)
    assert again.ledger is binomial.ledger
    with pytest.raises(InputError, match="not those of the configuration"):
        EvidenceStore.from_config(GRID, config(levels=(40.0, 20.0)), belief, prior_label=PRIOR,
                                  ledger=binomial.ledger)


def test_each_cell_gets_the_rates_of_its_prior_label_group():
    # GIVEN grass with its own (poor) sensor model and pavement with the default one
    cfg = config(groups={"lawn": {"labels": ["grass"], "hit": 0.6, "false_alarm": 0.4}})
    prior = PRIOR.copy()
    prior[:, 51:] = label_id("grass")  # the prior map: grass east of x = 102 m
    pipe = pipeline(WorldSegmenter(), cfg, prior)
    pipe.process(nadir(101.0, 101.0, 40.0, 0), 0)
    closed = pipe.close_level()
    # THEN the same success moves a grass cell less than a pavement cell, each by its own rates
    e = pipe.evidence.exceedance.reshape(-1)
    pavement, grass = 50 * 100 + 49, 50 * 100 + 52
    for c in (pavement, grass):
        assert closed.trials.outcomes[np.searchsorted(closed.trials.cells, c)]
    s = cfg.sensing
    assert e[pavement] == pytest.approx(posterior(2, 2, [1], 0, s.hit, s.false_alarm).exceedance(0.5))
    assert e[grass] == pytest.approx(posterior(2, 2, [1], 0, 0.6, 0.4).exceedance(0.5))
    assert e[pavement] > e[grass] > 0.5


def test_check_judges_cells_with_the_ledger_rules_and_records_nothing():
    pipe, seg, belief = make()
    frame = nadir(101.0, 101.0, 10.0, 0)  # level 2, GSD 0.125 m: 256 px per cell
    out, upd = pipe.check(frame, np.array([CELL, CELL + 1, 0]))
    assert out.tolist() == [0, 1, -1] and out.dtype == np.int8  # half hazard; clean; not seen
    assert upd.views is None and upd.level is None and seg.calls == 1
    assert pipe.ledger.open_level is None and belief.trial_counts().sum() == 0
    # the counts carry the sensed surface height of each cell: the flat ground, z = 0
    z = upd.counts.surface_z
    assert np.allclose(z, 0.0, atol=1e-9) and len(z) == len(upd.counts) and pipe.min_points == 3


def test_close_level_of_a_batch_with_no_view_or_another_level_open():
    pipe, _, belief = make()
    before = belief.exceedance(config().mission.kappa)
    # GIVEN a batch at level 2 that gave no view (no frame) WHEN it closes THEN no trials, of level 2,
    # and the belief's exceedance as it is
    empty = pipe.close_level(1)
    assert empty.level == empty.trials.level == 1 and empty.trials.altitude == 10.0
    assert len(empty.trials) == 0 and len(empty.trials.outcomes) == 0
    assert np.array_equal(pipe.evidence.exceedance, before)
    assert pipe.ledger.open_level is None and pipe.ledger.records == () and belief.trial_counts().sum() == 0
    # a frame between the levels opens none: the batch still closes empty
    assert pipe.process(nadir(101.0, 101.0, 25.0, 0), None).level is None
    assert pipe.close_level(0).level == 0 and len(pipe.close_level(0).trials) == 0
    # GIVEN level 1 open WHEN a level-2 batch closes THEN an error naming both, and nothing changes
    pipe.process(nadir(101.0, 101.0, 40.0, 1), 0)
    with pytest.raises(InputError, match=r"level 1 \(40 m\) is open, not level 2 \(10 m\)"):
        pipe.close_level(1)
    assert pipe.ledger.open_level == 0 and belief.trial_counts().sum() == 0
    with pytest.raises(InputError, match="level must be an index in 0..1, got 2"):
        pipe.close_level(2)
    # the open level's own batch closes it, with its trials applied
    closed = pipe.close_level(0)
    assert closed.level == 0 and CELL in closed.trials.cells and pipe.ledger.open_level is None
    assert belief.trial_counts().sum() == len(closed.trials) > 0
    assert not np.array_equal(pipe.evidence.exceedance, before)


def test_the_outlook_is_each_cells_confirm_success_and_best_case_by_its_own_rates():
    # GIVEN grass with its own (poor) sensor model, pavement with the default one, two levels
    cfg = config(groups={"lawn": {"labels": ["grass"], "hit": 0.6, "false_alarm": 0.4}})
    prior = PRIOR.copy()
    prior[:, 51:] = label_id("grass")
    pipe = pipeline(WorldSegmenter(), cfg, prior)
    s = cfg.sensing
    rates = {"pavement": (s.theta, s.hit, s.false_alarm), "grass": (s.theta, 0.6, 0.4)}
    # before any trial: the first trial's success f + (d - f) E[K], the best case two successes, and
    # the confirm trial alone one success (the first trial: no theta)
    o = pipe.evidence.outlook
    o = type(o)(o.success.copy(), o.best.copy(), o.confirmed.copy())  # the store's change at a close
    assert o.success[0, 0] == pytest.approx(s.false_alarm + (s.hit - s.false_alarm) * 0.5)
    assert o.best[0, 60] == pytest.approx(posterior(2, 2, [1, 1], [0, s.theta], 0.6, 0.4).exceedance(0.5))
    assert o.confirmed[0, 60] == pytest.approx(posterior(2, 2, [1], [0], 0.6, 0.4).exceedance(0.5))
    pipe.process(nadir(101.0, 101.0, 40.0, 0), 0)
    pipe.close_level()
    outlook = pipe.evidence.outlook
    # THEN after level 1 each tried cell's outlook is that of its confirm trial, by its group's rates
    pavement, grass, untried = (50, 49), (50, 52), (0, 0)
    for cell, group in ((pavement, "pavement"), (grass, "grass")):
        t, d, f = rates[group]
        mean = posterior(2, 2, [1], 0, d, f).mean()
        assert outlook.success[cell] == pytest.approx((1 - t) * (f + (d - f) * mean) + t)
        want = posterior(2, 2, [1, 1], [0, t], d, f).exceedance(0.5)
        assert outlook.best[cell] == pytest.approx(want)
        assert outlook.confirmed[cell] == pytest.approx(want)  # the confirm level is the one left
    assert outlook.best[untried] == pytest.approx(o.best[untried])
    # the half-covered cell failed: its best case is one success after the failure
    assert outlook.best.reshape(-1)[CELL] == pytest.approx(
        posterior(2, 2, [0, 1], [0, s.theta], s.hit, s.false_alarm).exceedance(0.5))
    # after the confirm level its cells have nothing left: success 1, best = the exceedance
    pipe.process(nadir(101.0, 101.0, 10.0, 1), 1)
    done = pipe.close_level().trials.cells
    last = pipe.evidence.outlook
    assert np.all(last.success.reshape(-1)[done] == 1.0)
    assert np.array_equal(last.best.reshape(-1)[done], pipe.evidence.exceedance.reshape(-1)[done])
    assert np.array_equal(last.confirmed.reshape(-1)[done], pipe.evidence.exceedance.reshape(-1)[done])


def test_a_store_restored_from_its_ledger_says_what_the_flown_one_says_to_the_bit(tmp_path):
    # GIVEN a store that took three closes (two levels, the first opened again), saved as its ledger
    cfg = config(groups={"lawn": {"labels": ["grass"], "hit": 0.6, "false_alarm": 0.4}})
    prior = PRIOR.copy()
    prior[:, 51:] = label_id("grass")
    pipe = pipeline(WorldSegmenter(), cfg, prior)
    for fid, (x, level) in enumerate(((101.0, 0), (121.0, 0), (101.0, 1), (141.0, 0))):
        if pipe.evidence.open_level not in (None, level):
            pipe.close_level()
        pipe.process(nadir(x, 101.0, (40.0, 10.0)[level], fid), level)
    pipe.process(nadir(161.0, 101.0, 40.0, 9), 0)  # a view of the open level, not yet a trial
    pipe.ledger.save(tmp_path / "ledger.npz")
    # WHEN a fresh belief is brought up to the saved ledger
    saved = LevelLedger.load(tmp_path / "ledger.npz")
    again = pipeline(WorldSegmenter(), cfg, prior, ledger=saved)
    a, b = pipe.evidence, again.evidence
    # THEN belief, exceedance, outlook and deepest level are the flown store's, bit for bit
    assert len(saved.records) == 2 and again.evidence.open_level == 0
    for x, y in ((a.belief.weights, b.belief.weights), (a.belief.history, b.belief.history),
                 (a.exceedance, b.exceedance), (a.deepest, b.deepest),
                 (a.outlook.success, b.outlook.success), (a.outlook.best, b.outlook.best)):
        assert np.array_equal(x, y)
    # and both close the open level alike
    assert np.array_equal(pipe.close_level().trials.cells, again.close_level().trials.cells)
    assert np.array_equal(a.exceedance, b.exceedance)
    # a belief that already holds trials is not brought up to a ledger a second time
    with pytest.raises(InputError, match="needs a belief grid without any"):
        EvidenceStore.from_config(GRID, cfg, a.belief, prior_label=prior, ledger=saved)
