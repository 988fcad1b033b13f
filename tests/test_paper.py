"""The paper's experiments (landsite.experiments.paper, `landsite experiment`): figure 14's altitude
trials and figures 10-11's single-altitude update, on hand-built worlds whose answers are known.

Budget: about 20 s on two cores (the oracle; hand-built 40-100 m worlds and one 200 m city).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from landsite.cli import main
from landsite.config import load_config, replace
from landsite.errors import GeometryError, InputError
from landsite.experiments import paper
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.levels import Level, Rates
from landsite.mission.geometry import CAPTURE_YAW
from landsite.prior import default_prior_table
from landsite.segmentation.oracle import OracleSegmenter
from landsite.sim.embedded import EmbeddedSimulator
from landsite.world.canvas import OBJECT_KIND
from landsite.world.city import City
from worlds import CLEAN_ORACLE

TEX = 0.25
SIDEWALK, ROAD, PLAZA = label_id("sidewalk"), label_id("road"), label_id("plaza")
BUILDING, FURNITURE = label_id("building"), label_id("street_furniture")
EXACT = load_config(overrides={"flight": {"navigation_noise": False}, "oracle": CLEAN_ORACLE})
LOW, HIGH = (10.0, 20.0, 40.0), (150.0, 200.0)


def booth_world(booths, size_m: float = 40.0, road_cols: tuple[int, int] | None = None) -> City:
    """A sidewalk of ``size_m`` square (texels of 0.25 m) with 1 m x 1 m x 2.5 m phone booths at the
    texel boxes ``booths``, and optionally a road over the texel columns ``road_cols``."""
    n = round(size_m / TEX)
    label = np.full((n, n), SIDEWALK, np.uint8)
    height = np.zeros((n, n), np.float32)
    albedo = np.full((n, n, 3), 170, np.uint8)
    if road_cols is not None:
        label[:, road_cols[0]:road_cols[1]], albedo[:, road_cols[0]:road_cols[1]] = ROAD, 70
    objects = []
    for r0, r1, c0, c1 in booths:
        label[r0:r1, c0:c1], height[r0:r1, c0:c1], albedo[r0:r1, c0:c1] = FURNITURE, 2.5, (180, 30, 30)
        objects.append((OBJECT_KIND["phone_booth"], r0, r1, c0, c1))
    return City(Grid(0.0, 0.0, TEX, n, n), height, label, albedo, objects=np.array(objects, np.int32))


#: One booth wholly inside cell (10, 10) of the 2 m grid: texels 82..86 of rows and columns.
ONE_BOOTH = [(82, 86, 82, 86)]


def world_sim(city: City, cfg=EXACT) -> EmbeddedSimulator:
    return EmbeddedSimulator(cfg, 3, city=city, truth_at_capture=True)


# ---- which cell a booth gets ---------------------------------------------------------------------


def test_a_booth_inside_one_cell_gets_that_cell():
    # GIVEN a booth wholly inside cell (10, 10), on sidewalk
    city = booth_world(ONE_BOOTH)
    # WHEN its cell is chosen THEN it is (10, 10), a quarter covered, the camera above its centre
    cells, skipped = paper.booth_cells(city, Grid(0.0, 0.0, 2.0, 20, 20))
    assert skipped == 0 and len(cells) == 1
    (b,) = cells
    assert b.cell == (10, 10) and b.coverage == pytest.approx(16 / 64) and b.centre == (21.0, 21.0)
    # and its control is the nearest all-sidewalk cell that does not touch it (the first in row order)
    assert b.control == (8, 10)


def test_a_booth_astride_a_kerb_takes_the_clean_cell_or_none():
    # GIVEN a booth across cells (10, 9) and (10, 10), and a road in cell (10, 9)'s texel columns 72-76
    grid = Grid(0.0, 0.0, 2.0, 20, 20)
    city = booth_world([(82, 86, 78, 82)], road_cols=(72, 76))
    # THEN the cell with road in it is refused, whatever the booth covers there, and the clean one is kept
    (b,), skipped = paper.booth_cells(city, grid)
    assert b.cell == (10, 10) and b.coverage == pytest.approx(8 / 64) and skipped == 0
    # its control is clean sidewalk too, two cells away, not in the road's column of cells
    assert b.control == (8, 10)
    city = booth_world(ONE_BOOTH)  # sidewalk only in the booth's cell and the cells touching it
    keep = np.zeros(city.label.shape, bool)
    keep[72:96, 72:96] = True
    city.label[~keep] = ROAD
    assert paper.booth_cells(city, grid)[0][0].control is None
    # and a booth whose every cell holds road is left out
    city = booth_world([(82, 86, 82, 86)], road_cols=(86, 88))
    assert paper.booth_cells(city, grid) == ([], 1)
    with pytest.raises(InputError, match="coarsening"):
        paper.booth_cells(city, Grid(1.0, 0.0, 2.0, 20, 20))


# ---- figure 14 -----------------------------------------------------------------------------------


def test_booth_cell_fails_low_and_succeeds_high():
    # GIVEN the one-booth world, the oracle, the camera straight above the booth's cell
    sim = world_sim(booth_world(ONE_BOOTH))
    (booth,), _ = paper.booth_cells(sim.city, sim.grid)
    pipeline = paper.sensing_pipeline(OracleSegmenter(sim, EXACT, seed=3), sim, EXACT)
    # WHEN it is observed from low and high up
    trials = paper.booth_trials(sim, {"oracle": pipeline}, booth, LOW + HIGH)
    got = {t.altitude: t.outcome for t in trials if t.kind == "booth"}
    # THEN low down the booth is seen (failure), high up it is not (success: the miss of fig. 14)
    assert [got[h] for h in LOW] == [0, 0, 0]
    assert [got[h] for h in HIGH] == [1, 1]
    # while the control cell beside it, in the same frames, succeeds at every altitude
    assert [t.outcome for t in trials if t.kind == "control"] == [1] * 5
    assert {t.cell for t in trials if t.kind == "control"} == {(8, 10)}
    # and each view counts: N_pc at least half the expected (s / GSD)^2 pixels
    for t in trials:
        assert t.n_pc >= 0.5 * (2.0 / (t.altitude / sim.intrinsics.fx)) ** 2
        assert (t.n_p == t.n_pc) == (t.outcome == 1)


def test_the_trial_taken_is_the_one_a_mission_commits():
    # GIVEN one frame of the booth cell at 40 m and at 150 m
    sim = world_sim(booth_world(ONE_BOOTH))
    seg = OracleSegmenter(sim, EXACT, seed=3)
    flat = 10 * sim.grid.cols + 10
    for h, expected in ((40.0, 0), (150.0, 1)):
        sim.place([21.0, 21.0, h], CAPTURE_YAW)
        frame = sim.capture()
        # WHEN the experiment takes its trial, and a mission's pipeline with a level at h commits its own
        mine = paper.cell_trial(paper.sensing_pipeline(seg, sim, EXACT), frame, flat)
        mission = paper.sensing_pipeline(seg, sim, EXACT, levels=[Level(h, 100.0, Rates(0.0, 1.0, 0.0))])
        mission.process(frame, 0)
        committed = mission.close_level().trials
        k = int(np.flatnonzero(committed.cells == flat)[0])
        # THEN they are the same trial, from the same counts
        assert mine == (int(committed.outcomes[k]), int(committed.n_pc[k]), int(committed.n_p[k]))
        assert mine[0] == expected
    # a cell the frame did not see has no view: a 10 m frame does not reach the corner cell
    sim.place([21.0, 21.0, 10.0], CAPTURE_YAW)
    assert paper.cell_trial(paper.sensing_pipeline(seg, sim, EXACT), sim.capture(), 0) == (-1, 0, 0)


def test_altitude_trials_document_and_its_files(tmp_path):
    # GIVEN the one-booth world WHEN figure 14 is run on it with the oracle
    sim = world_sim(booth_world(ONE_BOOTH))
    events = []
    doc = paper.altitude_trials(EXACT, [sim], ["oracle"], booths=1, altitudes=LOW + HIGH,
                                progress=lambda e, info: events.append(e))
    files = paper.write_altitude_trials(doc, tmp_path)
    # THEN the JSON holds the altitudes, the success frequency per sensor and every raw trial
    saved = json.loads((tmp_path / "altitude_trials.json").read_text())
    assert saved == doc and (tmp_path / "altitude_trials.png").stat().st_size > 10_000
    assert set(files) == {"json", "png"}
    assert saved["altitudes"] == list(LOW + HIGH)
    assert saved["success_frequency"] == {"oracle": [0.0, 0.0, 0.0, 1.0, 1.0]}
    assert saved["views"] == {"oracle": [1] * 5}
    assert saved["control_success_frequency"] == {"oracle": [1.0] * 5}
    assert len(saved["trials"]) == 10 and saved["booths"][0]["cell"] == [10, 10]
    assert saved["booths"][0]["control_cell"] == [8, 10]
    assert set(saved["trials"][0]) == {"sensor", "kind", "seed", "cell", "altitude", "outcome", "n_pc",
                                       "n_p"}
    booth = [t["outcome"] for t in saved["trials"] if t["kind"] == "booth"]
    assert booth == ["failure"] * 3 + ["success"] * 2
    assert saved["rule"] == {"pixel_threshold": 0.5, "rho": 0.99, "n_min_fraction": 0.5}
    assert events == ["booth", "city"] and saved["navigation_noise"] is False


def test_altitude_trials_refuse_what_cannot_be_done():
    sim = world_sim(booth_world(ONE_BOOTH))
    with pytest.raises(InputError, match="only 1 of the 2"):
        paper.altitude_trials(EXACT, [sim], ["oracle"], booths=2, altitudes=HIGH)
    empty = [world_sim(booth_world([])) for _ in range(3)]
    with pytest.raises(InputError, match="2 cities gave only 0 of the 1"):
        paper.altitude_trials(EXACT, empty, ["oracle"], booths=1, altitudes=HIGH, max_cities=2)
    for bad in ([], [10.0, 10.0], [-5.0], [float("nan")], [2000.0]):
        with pytest.raises(InputError, match="--altitudes"):
            paper.altitude_trials(EXACT, [sim], ["oracle"], booths=1, altitudes=bad)
    with pytest.raises(InputError, match="sensors"):
        paper.altitude_trials(EXACT, [sim], ["lidar"], booths=1)
    with pytest.raises(InputError, match="--booths"):
        paper.altitude_trials(EXACT, [sim], ["oracle"], booths=0)


def test_a_booth_the_camera_cannot_get_above_is_left_out():
    # GIVEN a lowest altitude of 2 m: the camera would be inside the 2.5 m booth
    sim = world_sim(booth_world(ONE_BOOTH))
    (booth,), _ = paper.booth_cells(sim.city, sim.grid)
    pipeline = paper.sensing_pipeline(OracleSegmenter(sim, EXACT, seed=3), sim, EXACT)
    # THEN the booth gives no trials and no frame was captured
    assert paper.booth_trials(sim, {"oracle": pipeline}, booth, (2.0, 200.0)) is None
    assert sim.frames == 0
    with pytest.raises(InputError, match="only 0 of the 1"):
        paper.altitude_trials(EXACT, [sim], ["oracle"], booths=1, altitudes=(2.0, 200.0))


def test_cli_altitude_trials_on_a_small_city(tmp_path, capsys):
    out = tmp_path / "fig14"
    rc = main(["experiment", "altitude-trials", "--sensor", "oracle", "--booths", "1", "--city-size",
               "200", "--altitudes", "10,200", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    doc = json.loads((out / "altitude_trials.json").read_text())
    assert doc["sensors"] == ["oracle"] and doc["altitudes"] == [10.0, 200.0]
    booth = [t for t in doc["trials"] if t["kind"] == "booth"]
    assert len(booth) == 2 and doc["seeds"][0] == paper.DEFAULT_SEED_START
    assert booth[0]["altitude"] == 10.0 and booth[0]["outcome"] == "failure"
    assert (out / "altitude_trials.png").exists()
    assert "oracle" in capsys.readouterr().out


# ---- figures 10-11 --------------------------------------------------------------------------------


def half_and_half() -> City:
    """100 m x 100 m: plaza west of x = 50 m, 10 m buildings east of it."""
    n = round(100.0 / TEX)
    label = np.full((n, n), PLAZA, np.uint8)
    height = np.zeros((n, n), np.float32)
    albedo = np.full((n, n, 3), 200, np.uint8)
    label[:, n // 2:], height[:, n // 2:], albedo[:, n // 2:] = BUILDING, 10.0, 90
    return City(Grid(0.0, 0.0, TEX, n, n), height, label, albedo)


def test_single_altitude_updates_each_cell_once_the_right_way(tmp_path):
    # GIVEN the paper's priors (not the shipped calibration's): plaza Beta(2.5, 2) (Pr(K > 0.5) 0.60)
    # beside buildings (0.06), flown at 50 m with overlapping frames
    cfg = replace(EXACT, prior={"table": default_prior_table()})
    assert cfg.prior.table["plaza"] == (2.5, 2.0)
    sim = world_sim(half_and_half(), cfg)
    res = paper.single_altitude(cfg, sim, OracleSegmenter(sim, cfg, seed=3), altitude=50.0,
                                area_m=100.0, sensor="oracle")
    st = res.stats
    # THEN the frames overlap, yet every cell seen was updated exactly once
    assert st["frames"] == 2 and st["max_trials_per_cell"] == 1
    assert st["cells_updated"] == int((res.outcomes >= 0).sum()) > 2000
    # a success raises Pr(K > kappa), a failure lowers it, a cell without a trial keeps its prior
    ok, bad, none = res.outcomes == 1, res.outcomes == 0, res.outcomes == -1
    assert (res.posterior[ok] > res.prior[ok]).all() and (res.posterior[bad] < res.prior[bad]).all()
    assert np.array_equal(res.posterior[none], res.prior[none])
    # the plaza succeeds (but at its edge with the buildings), the roofs fail
    plaza, roofs = st["by_prior_label"]["plaza"], st["by_prior_label"]["building"]
    assert plaza["successes"] > 0.8 * plaza["cells"] and roofs["successes"] == 0
    assert plaza["posterior_exceedance_mean"] > plaza["prior_exceedance_mean"]
    assert roofs["posterior_exceedance_mean"] < roofs["prior_exceedance_mean"]
    assert st["successes"] + st["failures"] == st["cells_updated"]
    assert st["successes_truly_safe"] <= st["successes"]
    # the paper's update: the outcome is added to alpha or beta (Beta(3.5, 2) after a success)
    from landsite.belief.beta import exceedance

    i, j = np.argwhere(ok)[0]
    assert res.posterior[i, j] == pytest.approx(float(exceedance(3.5, 2.0, 0.5)))
    # the files
    paper.write_single_altitude(res, tmp_path)
    assert json.loads((tmp_path / "single_altitude.json").read_text()) == st
    assert (tmp_path / "single_altitude.png").stat().st_size > 10_000


def test_single_altitude_refuses_bad_input():
    sim = world_sim(half_and_half())
    seg = OracleSegmenter(sim, EXACT, seed=3)
    for bad in (0.0, -10.0, float("inf"), 5000.0):
        with pytest.raises(InputError, match="--altitude"):
            paper.single_altitude(EXACT, sim, seg, altitude=bad)
    with pytest.raises(InputError, match="--area"):
        paper.single_altitude(EXACT, sim, seg, area_m=0.0)
    with pytest.raises(InputError, match="--belief"):
        paper.single_altitude(EXACT, sim, seg, belief="beta")
    # every waypoint inside a 30 m tower: no view, nothing to update
    city = half_and_half()
    city.height[:] = 30.0
    sim = world_sim(city)
    with pytest.raises(GeometryError, match="no frame"):
        paper.single_altitude(EXACT, sim, OracleSegmenter(sim, EXACT, seed=3), altitude=20.0, area_m=100.0)


def test_lawnmower_covers_the_area_with_the_overlap():
    pts = paper.lawnmower((0.0, 0.0, 500.0, 300.0), (200.0, 150.0), 0.2)
    xs, ys = np.unique(pts[:, 0]), np.unique(pts[:, 1])
    assert xs[0] == 100.0 and xs[-1] == 400.0 and np.diff(xs).max() <= 160.0
    assert ys[0] == 75.0 and ys[-1] == 225.0 and np.diff(ys).max() <= 120.0
    assert len(pts) == xs.size * ys.size
    assert paper.lawnmower((0.0, 0.0, 50.0, 50.0), (200.0, 150.0), 0.2).tolist() == [[25.0, 25.0]]
    with pytest.raises(InputError, match="empty"):
        paper.lawnmower((0.0, 0.0, 0.0, 50.0), (200.0, 150.0), 0.2)


# ---- the command line -------------------------------------------------------------------------------


def test_cli_lists_the_experiments(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for name in ("altitude-trials", "single-altitude", "robustness"):
        assert name in text


@pytest.mark.parametrize(("argv", "message"), [
    (["experiment", "fig99", "--out", "{out}"], "invalid choice: 'fig99'"),
    (["experiment", "single-altitude", "--altitude", "-5", "--sensor", "oracle", "--out", "{out}"],
     "--altitude: altitude -5.0 m is out of range"),
    (["experiment", "single-altitude", "--area", "0", "--sensor", "oracle", "--out", "{out}"],
     "--area must be a length > 0 m"),
    (["experiment", "altitude-trials", "--altitudes", "10,x", "--out", "{out}"], "comma-separated numbers"),
    (["experiment", "altitude-trials", "--booths", "0", "--out", "{out}"],
     "argument --booths: the value must be an integer in [1, 10000], got 0"),
    (["experiment", "robustness", "--strategies", "ours", "--runs", "0", "--seed-start", "0",
      "--sensor", "oracle", "--out", "{out}"], "argument --runs: the value must be an integer in [1, "),
])
def test_cli_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    argv = [a.replace("{out}", str(out)) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        rc = exc.code
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
