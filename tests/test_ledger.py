"""The level ledger (landsite.sensing.ledger): best view per cell per level, one trial per level."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from landsite.belief import BeliefGrid
from landsite.config import ConfigError, MissionConfig, SensingConfig, load_config
from landsite.errors import FileFormatError, InputError
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, label_id
from landsite.levels import Rates, build_levels, check_altitudes, levels_of
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world, pixel_rays
from landsite.sensing.ledger import LevelLedger
from landsite.sensing.trials import CellCounts, count_cells

K = Intrinsics(256.0, 256.0, 63.5, 47.5, 128, 96)  # GSD = h / 256: 12 x 16 m at 32 m, 24 x 32 m at 64 m
GRID = Grid(0.0, 0.0, 2.0, 60, 60)
LEVELS = [64.0, 32.0]  # altitudes (m)
RATES = [Rates(0.0, 0.9, 0.2), Rates(0.3, 0.95, 0.05)]  # their sensor models, for the belief
CELL = 30 * 60 + 30  # covers x, y in [60, 62)
SIDEWALK, FURNITURE = label_id("sidewalk"), label_id("street_furniture")


def flat_frame(x: float, y: float, h: float, frame_id: int, yaw: float = 0.0) -> Frame:
    """A capture of the flat ground z = 0 from (x, y, h)."""
    pose = BodyPose(x, y, h, yaw)
    t = camera_to_world(pose)
    dz = pixel_rays(K) @ t[2, :3]
    depth = np.where(dz < 0, -t[2, 3] / np.where(dz < 0, dz, -1.0), np.nan).astype(np.float32)
    return Frame(np.zeros((K.height, K.width, 3), np.uint8), depth, t, K, 0.0, h, pose,
                 frame_id=frame_id)


def probabilities(frame: Frame, hazard=None) -> np.ndarray:
    """One-hot P: sidewalk everywhere, street furniture over the (x0, x1, y0, y1) box ``hazard``."""
    from landsite.sensing.camera import back_project_image

    label = np.full(frame.shape, SIDEWALK)
    if hazard is not None:
        pts = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
        x0, x1, y0, y1 = hazard
        inside = (pts[..., 0] >= x0) & (pts[..., 0] < x1) & (pts[..., 1] >= y0) & (pts[..., 1] < y1)
        label[inside] = FURNITURE
    return (np.arange(NUM_CLASSES)[:, None, None] == label[None]).astype(np.float32)


def observe(ledger: LevelLedger, frame: Frame, hazard=None):
    """Offer a frame at the level its altitude gives (these tests fly no planner)."""
    counts = count_cells(frame, probabilities(frame, hazard), GRID)
    return counts, ledger.add_view(frame, counts, ledger.level_of(frame.altitude))


def new_ledger() -> LevelLedger:
    return LevelLedger(GRID, LEVELS, tolerance=3.0, n_min_fraction=0.5, rho=0.99)


def new_belief() -> BeliefGrid:
    return BeliefGrid(np.full(GRID.shape, 2.0), np.full(GRID.shape, 2.0), n_max=4)


def commit(ledger: LevelLedger, belief: BeliefGrid):
    """Close the open level and apply its trials with its rates (what the sensing pipeline does)."""
    trials = ledger.close_level()
    r = RATES[trials.level]
    belief.apply_trials(trials.cells, trials.outcomes, r.theta, r.hit, r.false_alarm)
    return trials


def n_pc_of(counts: CellCounts, cell: int) -> int:
    k = np.searchsorted(counts.cells, cell)
    return int(counts.n_pc[k]) if k < len(counts) and counts.cells[k] == cell else 0


# ------------------------------------------------------------------------------- one level


@pytest.mark.parametrize("order", ["full_first", "partial_first"])
def test_two_views_give_one_trial_from_the_view_with_more_pixels(order):
    # GIVEN at the 32 m level (GSD 0.125 m, 16 px per cell edge) a frame centred on CELL and one
    # that sees only 3/4 of it, at the image edge (its footprint starts at x = 60.5 m)
    full = flat_frame(61.0, 61.0, 32.0, frame_id=1)
    part = flat_frame(66.5, 61.0, 32.0, frame_id=2)
    ledger, belief = new_ledger(), new_belief()
    frames = [full, part] if order == "full_first" else [part, full]
    views = {f.frame_id: observe(ledger, f)[0] for f in frames}
    n_full, n_part = n_pc_of(views[1], CELL), n_pc_of(views[2], CELL)
    assert n_full == 256 and 128 <= n_part < 256  # both views count (n_min = 128)
    # THEN closing the level gives CELL exactly one trial, from the frame with more pixels
    trials = commit(ledger, belief)
    k = np.searchsorted(trials.cells, CELL)
    assert trials.cells[k] == CELL and trials.frame_ids[k] == 1 and trials.n_pc[k] == 256
    assert trials.outcomes[k]
    assert belief.trial_counts().reshape(-1)[CELL] == 1
    assert np.array_equal(np.flatnonzero(belief.trial_counts().reshape(-1)), trials.cells)
    assert trials.level == 1 and trials.altitude == LEVELS[1]


def test_a_later_better_view_replaces_an_obstructed_worse_one():
    # the first, partial view shows a hazard in CELL; the second, full view shows it clear
    ledger = new_ledger()
    _, first = observe(ledger, flat_frame(66.5, 61.0, 32.0, 5), hazard=(61.5, 62.0, 60.0, 62.0))
    assert CELL in first.cells and not first.outcomes[np.searchsorted(first.cells, CELL)]
    _, second = observe(ledger, flat_frame(61.0, 61.0, 32.0, 6))
    assert CELL in second.cells
    trials = ledger.close_level()
    k = np.searchsorted(trials.cells, CELL)
    assert trials.frame_ids[k] == 6 and trials.outcomes[k]


def test_views_below_n_min_give_no_trial():
    ledger = new_ledger()
    counts, update = observe(ledger, flat_frame(67.75, 61.0, 32.0, 3))  # sees 1/8 of CELL
    assert 0 < n_pc_of(counts, CELL) < 128
    assert CELL not in update.cells and update.n_min == pytest.approx(128.0)
    assert CELL not in ledger.close_level().cells


def test_half_covered_cell_fails_clean_cell_succeeds():
    ledger = new_ledger()
    observe(ledger, flat_frame(61.0, 61.0, 32.0, 0), hazard=(60.0, 61.0, 60.0, 62.0))
    trials = ledger.close_level()
    out = dict(zip(trials.cells.tolist(), trials.outcomes.tolist(), strict=True))
    assert out[CELL] is False and out[CELL + 2] is True
    k = np.searchsorted(trials.cells, CELL)
    assert (trials.n_pc[k], trials.n_p[k]) == (256, 128)


# ------------------------------------------------------------------------------- levels


def test_frames_between_levels_give_nothing_and_the_next_level_a_second_trial():
    ledger, belief = new_ledger(), new_belief()
    assert ledger.level_of(64.0) == 0 and ledger.level_of(61.0) == 0 and ledger.level_of(35.0) == 1
    assert ledger.level_of(60.9) is None and ledger.level_of(48.0) is None
    _, u0 = observe(ledger, flat_frame(61.0, 61.0, 64.0, 0))
    assert u0.level == 0 and CELL in u0.cells
    first = commit(ledger, belief)
    # descending: a frame at 48 m belongs to no level
    _, between = observe(ledger, flat_frame(61.0, 61.0, 48.0, 1, yaw=0.3))
    assert between.level is None and len(between.cells) == 0 and ledger.open_level is None
    _, u2 = observe(ledger, flat_frame(61.0, 61.0, 32.0, 2), hazard=(60.0, 62.0, 60.0, 61.0))
    assert u2.level == 1 and ledger.open_level == 1
    second = commit(ledger, belief)
    assert CELL in first.cells and CELL in second.cells
    assert belief.trial_counts().reshape(-1)[CELL] == 2
    assert belief.history.reshape(-1, 4)[CELL].tolist() == [1, 0, -1, -1]
    assert set(second.frame_ids.tolist()) == {2} and set(first.frame_ids.tolist()) == {0}
    assert np.array_equal(ledger.trials(0).cells, first.cells)
    assert ledger.tried(1).reshape(-1)[CELL]


def test_a_reopened_level_gives_no_second_trial():
    ledger, belief = new_ledger(), new_belief()
    observe(ledger, flat_frame(61.0, 61.0, 64.0, 0))
    first = commit(ledger, belief)
    _, again = observe(ledger, flat_frame(61.0 + 20.0, 61.0, 64.0, 1))  # overlaps the first footprint
    assert CELL not in again.cells
    second = commit(ledger, belief)
    assert not np.intersect1d(first.cells, second.cells).size and len(second) > 0
    assert belief.trial_counts().max() == 1
    merged = ledger.trials(0)
    assert len(merged) == len(first) + len(second) and np.all(np.diff(merged.cells) > 0)


def test_level_order_errors():
    ledger = new_ledger()
    with pytest.raises(InputError, match="nothing to close"):
        ledger.close_level()
    observe(ledger, flat_frame(61.0, 61.0, 64.0, 0))
    with pytest.raises(InputError, match="level 0 .* is still open"):
        observe(ledger, flat_frame(61.0, 61.0, 32.0, 1))
    with pytest.raises(InputError, match="not of frame"):
        ledger.add_view(flat_frame(61.0, 61.0, 64.0, 9), count_cells(
            flat_frame(61.0, 61.0, 64.0, 8), probabilities(flat_frame(61.0, 61.0, 64.0, 8)), GRID), 0)
    # a frame said to be of level 0 but flown off its altitude gives no view
    off = flat_frame(61.0, 61.0, 56.0, 10)
    assert ledger.view_level(off, 0) is None and ledger.view_level(off, None) is None
    assert ledger.add_view(off, count_cells(off, probabilities(off), GRID), 0).level is None
    assert ledger.view_level(flat_frame(61.0, 61.0, 62.0, 11), 0) == 0


@pytest.mark.parametrize("altitudes", [(40.0, 100.0), (100.0, 100.0), (100.0, -1.0), (), (100.0, 97.0)])
def test_one_rule_for_level_altitudes_wherever_they_are_given(altitudes):
    # the ledger and the belief levels check the same rule with the same words as the configuration
    with pytest.raises(InputError) as rule:
        check_altitudes(altitudes, tolerance=3.0)
    with pytest.raises(InputError) as ledger:
        LevelLedger(GRID, altitudes, tolerance=3.0, n_min_fraction=0.5, rho=0.99)
    with pytest.raises(InputError) as levels:
        build_levels(altitudes, [60.0], theta=0.0, hit=0.9, false_alarm=0.1, tolerance=3.0)
    words = str(rule.value).removeprefix("mission.levels")
    assert str(levels.value) == str(rule.value)
    assert str(ledger.value) == "the ledger's levels" + words


def test_bad_levels_and_parameters():
    with pytest.raises(InputError, match="strictly decreasing"):
        LevelLedger(GRID, LEVELS[::-1], tolerance=3.0, n_min_fraction=0.5, rho=0.99)
    with pytest.raises(InputError, match="not more than twice sensing.level_tolerance"):
        LevelLedger(GRID, LEVELS, tolerance=20.0, n_min_fraction=0.5, rho=0.99)
    with pytest.raises(InputError, match="n_min_fraction"):
        LevelLedger(GRID, LEVELS, tolerance=3.0, n_min_fraction=0.0, rho=0.99)
    with pytest.raises(InputError, match="false_alarm < hit"):
        Rates(0.0, 0.5, 0.6)
    with pytest.raises(InputError, match="theta"):
        Rates(1.0, 0.9, 0.1)


THREE = {"mission": {"levels": [100.0, 60.0, 30.0], "level_budget_s": [100.0]},
         "sensing": {"theta": 0.3, "hit": [0.9, 0.95, 0.97], "false_alarm": 0.1,
                     "groups": {"grass": {"labels": ["grass"], "hit": 0.8}}}}


def test_from_config_broadcasts_and_honours_the_belief_model():
    cfg = load_config(overrides=THREE)
    ledger = LevelLedger.from_config(GRID, cfg)
    assert ledger.altitudes == (100.0, 60.0, 30.0)
    levels = levels_of(cfg)
    assert [lv.rates.hit for lv in levels] == [0.9, 0.95, 0.97]
    # a single number serves every level, for the labels in no group and for a group's missing rates
    assert [(lv.rates.theta, lv.rates.false_alarm) for lv in levels] == [(0.3, 0.1)] * 3
    assert [lv.rates_of("grass") for lv in levels] == [Rates(0.3, 0.8, 0.1)] * 3
    assert [lv.rates_of("sidewalk") for lv in levels] == [lv.rates for lv in levels]
    assert ledger.tolerance == cfg.sensing.level_tolerance and ledger.rho == cfg.sensing.rho
    # the binomial belief is the paper's conjugate update: independent, error-free trials at every level
    binomial = load_config(overrides={**THREE, "mission": {**THREE["mission"], "belief": "binomial"}})
    assert [(lv.rates.theta, lv.rates.hit, lv.rates.false_alarm) for lv in levels_of(binomial)] == [
        (0.0, 1.0, 0.0)] * 3
    assert {lv.rates_of("grass") for lv in levels_of(binomial)} == {Rates(0.0, 1.0, 0.0)}


def test_the_shipped_sensor_model_has_one_rate_per_default_level():
    # GIVEN the defaults WHEN the levels are built THEN each level has its own calibrated rates
    levels = levels_of(load_config())
    assert len(levels) == len(SensingConfig().theta) == len(MissionConfig().levels)
    assert [lv.rates.hit for lv in levels] == SensingConfig().hit
    # GIVEN other levels but the default rates WHEN loaded THEN the error names the values and says why
    with pytest.raises(ConfigError) as exc:
        load_config(overrides={"mission": {"levels": [40.0, 10.0]}})
    msg = str(exc.value)
    assert "sensing.theta has 5 entries but the mission has 2 levels" in msg
    assert f"sensing.theta = [{', '.join(f'{v:g}' for v in SensingConfig().theta)}]" in msg
    assert "mission.levels = [40, 10]" in msg
    assert "calibrated per default level" in msg and "landsite calibrate" in msg and len(msg) < 280


@pytest.mark.parametrize(("overrides", "message"), [
    ({"sensing": {"hit": [0.9, 0.95]}}, "sensing.hit has 2 entries but the mission has 5 levels"),
    ({"sensing": {"false_alarm": [0.1, 1.0]}}, "sensing.false_alarm value 1.0 is out of range"),
    ({"sensing": {"hit": 0.3, "false_alarm": 0.4}}, "sensing.false_alarm = 0.4 must be below sensing.hit"),
    ({"sensing": {"groups": {"grass": {"labels": ["grass"], "hit": [0.9, 0.95]}}}},
     "sensing.groups.grass.hit has 2 entries but the mission has 5 levels"),
    ({"sensing": {"level_tolerance": 20.0}}, "100 m and 80 m are not more than twice sensing.level_tol"),
])
def test_sensor_model_errors_are_caught_when_the_configuration_loads(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=overrides)


def test_judge_applies_the_trial_rules_without_recording():
    led = new_ledger()
    frame = flat_frame(61.0, 61.0, 32.0, 0)
    counts = count_cells(frame, probabilities(frame, hazard=(60.0, 61.0, 60.0, 62.0)), GRID)
    clean = CELL + 2  # x in [64, 66): sidewalk only
    far = 5 * 60 + 5  # outside the footprint
    out = led.view_outcomes(frame, counts, np.array([[CELL, clean, far]]))
    assert out.dtype == np.int8 and out.tolist() == [[0, 1, -1]]
    assert led.open_level is None and not led.tried(1).any()  # nothing recorded
    with pytest.raises(InputError, match="cell id 3600 of frame 0 is outside the grid"):
        led.add_view(frame, CellCounts(np.array([3600]), np.array([9], np.int32), np.array([9], np.int32), 0),
                     1)


# ------------------------------------------------------------------------------- persistence


def _script():
    """A short mission: (kind, frame) steps, kind 'view' or 'close'."""
    steps = []
    for n, x in enumerate((40.0, 61.0, 82.0)):
        steps.append(("view", flat_frame(x, 61.0, 64.0, n)))
    steps.append(("close", None))
    steps.append(("view", flat_frame(61.0, 61.0, 48.0, 3)))
    for n, (x, y) in enumerate(((55.0, 61.0), (61.0, 61.0), (67.0, 55.0)), start=4):
        steps.append(("view", flat_frame(x, y, 32.0, n)))
    steps.append(("close", None))
    return steps


def _run(steps, ledger, belief):
    for kind, frame in steps:
        if kind == "view":
            observe(ledger, frame, hazard=(61.0, 61.5, 61.0, 61.5))
        else:
            commit(ledger, belief)


@pytest.mark.parametrize("cut", [2, 4, 6])
def test_save_load_resume_is_identical(tmp_path, cut):
    steps = _script()
    whole, whole_belief = new_ledger(), new_belief()
    _run(steps, whole, whole_belief)
    # interrupted after `cut` steps, saved (ledger and belief), loaded, continued
    led, bel = new_ledger(), new_belief()
    _run(steps[:cut], led, bel)
    led.save(tmp_path / "ledger.npz")
    bel.save(tmp_path / "belief.npz")
    led2 = LevelLedger.load(tmp_path / "ledger.npz", grid=GRID, altitudes=LEVELS)
    bel2 = BeliefGrid.load(tmp_path / "belief.npz")
    assert led2.open_level == led.open_level
    _run(steps[cut:], led2, bel2)
    for a, b in zip(whole.to_arrays().items(), led2.to_arrays().items(), strict=True):
        assert a[0] == b[0] and np.array_equal(a[1], b[1]), a[0]
    assert np.array_equal(whole_belief.history, bel2.history)
    assert np.array_equal(whole_belief.weights, bel2.weights)
    assert [len(r) for r in whole.records] == [len(r) for r in led2.records]


def test_load_rejects_bad_files(tmp_path):
    ledger = new_ledger()
    observe(ledger, flat_frame(61.0, 61.0, 64.0, 0))
    ledger.close_level()
    path = ledger.save(tmp_path / "l.npz")
    with pytest.raises(FileFormatError, match="saved for"):
        LevelLedger.load(path, grid=Grid(0.0, 0.0, 2.0, 60, 61))
    with pytest.raises(FileFormatError, match="levels"):
        LevelLedger.load(path, altitudes=LEVELS[:1])
    with pytest.raises(FileFormatError, match="does not exist"):
        LevelLedger.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(FileFormatError, match="is not a readable .npz archive"):
        LevelLedger.load(tmp_path / "junk.npz")
    arrays = ledger.to_arrays()
    for key, value, why in [("trial_outcomes", ~arrays["trial_outcomes"], "disagree"),
                            ("trial_cells", arrays["trial_cells"] + GRID.size, "outside the grid"),
                            ("version", np.array(99), "version"),
                            ("altitudes", np.zeros((2, 3)), "shape")]:
        bad = dict(arrays, **{key: value})
        with pytest.raises(FileFormatError, match=why):
            LevelLedger.from_arrays(bad)
    del arrays["view_frame"]
    with pytest.raises(FileFormatError, match="missing array 'view_frame'"):
        LevelLedger.from_arrays(arrays)
    np.savez(tmp_path / "obj.npz", **dict(ledger.to_arrays(), grid_crs=np.array([None], dtype=object)))
    with pytest.raises(FileFormatError):
        LevelLedger.load(tmp_path / "obj.npz")  # no pickle: object arrays are refused


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([31.0, 32.0, 34.5]),
                          st.lists(st.tuples(st.integers(0, 24), st.integers(1, 400), st.integers(0, 400)),
                                   max_size=12)),
                min_size=1, max_size=6))
def test_trial_is_the_first_view_with_most_pixels_among_those_that_count(views):
    # GIVEN frames of level 1 at slightly different altitudes, each with arbitrary pixel counts
    ledger = new_ledger()
    best: dict[int, tuple[int, int, int]] = {}
    for fid, (h, rows) in enumerate(views):
        frame = flat_frame(61.0, 61.0, h, fid)
        per_cell = {c: (n, min(p, n)) for c, n, p in rows}
        cells = np.array(sorted(per_cell), dtype=np.int64)
        counts = CellCounts(cells, np.array([per_cell[c][0] for c in cells], np.int32),
                            np.array([per_cell[c][1] for c in cells], np.int32), fid)
        ledger.add_view(frame, counts, 1)
        n_min = ledger.n_min(frame)
        for c, (n, p) in per_cell.items():
            if n >= n_min and n > best.get(c, (0, 0, -1))[0]:
                best[c] = (n, p, fid)
    # THEN each cell's one trial comes from its first counting view with the most pixels
    trials = ledger.close_level()
    assert trials.cells.tolist() == sorted(best)
    for c, n_pc, n_p, fid, out in zip(trials.cells, trials.n_pc, trials.n_p, trials.frame_ids,
                                      trials.outcomes, strict=True):
        assert (n_pc, n_p, fid) == best[int(c)]
        assert out == (n_p > 0.99 * n_pc)
