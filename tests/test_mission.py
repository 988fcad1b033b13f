"""The closed loop (landsite.mission.run) and `landsite fly`, on small generated and hand-built cities.

Budget: about 1-2 minutes on two free cores (ten 200 m cities with the oracle dominate).
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from landsite.cli import main
from landsite.config import load_config
from landsite.errors import ConfigError, FileFormatError
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.mission.run import Mission
from landsite.segmentation.oracle import OracleSegmenter
from landsite.sim.embedded import EmbeddedSimulator
from landsite.world.city import City

SMALL = {"city": {"size_m": 200.0}}
NO_NOISE = {"flight": {"navigation_noise": False}}


def _cfg(*overrides: dict):
    merged: dict = {}
    for o in overrides:
        for k, v in o.items():
            merged.setdefault(k, {}).update(v)
    return load_config(overrides=merged)


def fly(cfg, seed: int, sim=None, **kw) -> tuple[dict, Mission]:
    sim = EmbeddedSimulator(cfg, seed) if sim is None else sim
    mission = Mission(cfg, sim, OracleSegmenter(sim, cfg, seed=seed), seed=seed, sensor="oracle", **kw)
    return mission.run(), mission


# ---- a hand-built world: two plazas, a tower between them ------------------------------------

TEX = 0.25
PLAZA_A = (14.0, 30.0, 40.0, 56.0)  # x0, x1, y0, y1 (m)
PLAZA_B = (70.0, 86.0, 40.0, 56.0)
TOWER = (44.0, 56.0, 20.0, 80.0)
TOWER_H = 70.0


def _box(b):
    x0, x1, y0, y1 = b
    return slice(round(y0 / TEX), round(y1 / TEX)), slice(round(x0 / TEX), round(x1 / TEX))


def two_plaza_world() -> City:
    """100 m x 100 m: road, some 30 m buildings, plazas A (west) and B (east), a 70 m tower between."""
    n = round(100.0 / TEX)
    label = np.full((n, n), label_id("road"), np.uint8)
    height = np.zeros((n, n), np.float32)
    albedo = np.full((n, n, 3), 85, np.uint8)
    for b in ((2.0, 40.0, 2.0, 30.0), (60.0, 98.0, 2.0, 30.0), (2.0, 40.0, 66.0, 98.0),
              (60.0, 98.0, 66.0, 98.0)):
        label[_box(b)], height[_box(b)], albedo[_box(b)] = label_id("building"), 30.0, (120, 118, 115)
    for b in (PLAZA_A, PLAZA_B):
        label[_box(b)], height[_box(b)], albedo[_box(b)] = label_id("plaza"), 0.0, (205, 195, 185)
    t = _box(TOWER)
    label[t], height[t], albedo[t] = label_id("building"), TOWER_H, (100, 100, 110)
    return City(Grid(0.0, 0.0, TEX, n, n), height, label, albedo)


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
    return out


# ---- generated cities --------------------------------------------------------------------------


def test_ten_small_cities_land_safely_with_the_oracle():
    # GIVEN ten 200 m cities, the oracle and the default thresholds (exact navigation)
    cfg = _cfg(SMALL, NO_NOISE)
    outcomes = []
    for seed in range(10):
        rec, _ = fly(cfg, seed)
        outcomes.append(rec["outcome"])
        # THEN no mission collides, and every landing is truly safe and scored >= tau_land
        assert rec["outcome"] != "collision", (seed, rec["error"])
        if rec["outcome"] == "landed":
            assert rec["site_safe"] is True, (seed, rec["touchdown"])
            assert rec["site"]["score"] >= cfg.mission.tau_land
    assert outcomes.count("landed") >= 8, outcomes


def test_navigation_noise_run_lands_safely_within_the_error():
    cfg = _cfg(SMALL)  # navigation noise on (the default)
    assert cfg.flight.navigation_noise
    rec, _ = fly(cfg, 3)
    assert rec["outcome"] in ("landed", "no_site")
    if rec["outcome"] == "landed":
        td = rec["touchdown"]
        assert rec["site_safe"] is True
        assert td["error_m"] < 2.0 * math.hypot(cfg.flight.gnss_sigma, 40 * math.tan(math.radians(0.3))) + 1.0
        k = rec["site"]["k"]
        # the true touchdown is inside the declared site: the margin covered the error
        half = k * cfg.grid.cell_size / 2 - cfg.flight.drone_radius
        assert abs(td["true"][0] - rec["site"]["x"]) <= half and abs(td["true"][1] - rec["site"]["y"]) <= half


# ---- the hand-built world ----------------------------------------------------------------------


def test_tower_between_footprints_is_flown_over_and_a_plaza_is_found():
    cfg = _cfg(WORLD_CFG)
    rec, _ = fly(cfg, 0, sim=world_sim(cfg))
    assert rec["outcome"] == "landed" and rec["site_safe"] is True
    x0, x1, y0, y1 = PLAZA_A
    assert x0 <= rec["site"]["x"] <= x1 and y0 <= rec["site"]["y"] <= y1  # nearest the destination
    traj = np.array(rec["trajectory"])
    crossed = False
    for a, b in itertools.pairwise(traj):
        if (min(a[1], b[1]) < TOWER[1] and max(a[1], b[1]) > TOWER[0]
                and min(a[2], b[2]) < TOWER[3] and max(a[2], b[2]) > TOWER[2]):
            crossed = True
            assert min(a[3], b[3]) >= TOWER_H + cfg.mission.transit_margin - 1e-6
    # the confirm level looked at both plazas, so the tower was crossed at least once
    assert crossed
    assert any(f["level"] == 6 and f["x"] > TOWER[1] for f in rec["frames"])


def test_person_walking_onto_the_site_makes_the_hover_check_move_on():
    cfg = _cfg(WORLD_CFG)
    ref, m = fly(cfg, 0, sim=world_sim(cfg))
    first = ref["decisions"]["sites"][0]
    hover = next(f for f in ref["frames"] if f["purpose"] == "hover_check")
    last_confirm = max(f["t"] for f in ref["frames"] if f["purpose"] == "confirm")
    # the person steps onto the centre cell of the declared site between the confirm level and the check
    c, r = round(first["x"] / TEX), round(first["y"] / TEX)
    walker = WalkOn((r - 2, r + 2, c - 2, c + 2), 0.5 * (last_confirm + hover["t"]))
    rec, m = fly(cfg, 0, sim=world_sim(cfg, walker))
    assert walker.done
    sites = rec["decisions"]["sites"]
    assert sites[0]["i0"] == first["i0"] and sites[0]["j0"] == first["j0"]
    assert sites[0]["hover_check"]["passed"] is False and sites[0]["hover_check"]["failed_cells"] >= 1
    assert "check_failed" in [t["event"] for t in rec["decisions"]["transitions"]]
    assert rec["outcome"] == "landed" and rec["site_safe"] is True
    assert (rec["site"]["i0"], rec["site"]["j0"]) != (first["i0"], first["j0"])
    ci, cj = int(r * TEX // 2), int(c * TEX // 2)  # the person's cell
    i0, j0 = rec["site"]["i0"], rec["site"]["j0"]
    assert not (i0 <= ci < i0 + 3 and j0 <= cj < j0 + 3)
    assert any("failed the hover check" in w for w in m.planner.explain(ci, cj))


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
    assert rec["flight"]["frames"] >= 1 and rec["levels"][0]["trials"] > 0
    assert [t["event"] for t in rec["decisions"]["transitions"]][-2:] == ["widen", "exhausted"]


def test_budget_abort():
    cfg = _cfg(WORLD_CFG, {"mission": {"time_budget_s": 60.0}})
    rec, _ = fly(cfg, 0, sim=world_sim(cfg))
    assert rec["outcome"] == "aborted" and rec["touchdown"] is None


@pytest.mark.parametrize("stop_at", [3, 9])
def test_resume_gives_the_same_record(tmp_path, stop_at):
    cfg = _cfg(WORLD_CFG)
    ref, _ = fly(cfg, 0, sim=world_sim(cfg), state_dir=tmp_path / "ref")

    def interrupt(event, info):
        if event == "frame" and info["frames"] == stop_at:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fly(cfg, 0, sim=world_sim(cfg), state_dir=tmp_path / "cut", progress=interrupt)
    sim = world_sim(cfg)
    m = Mission(cfg, sim, OracleSegmenter(sim, cfg, seed=0), seed=0, sensor="oracle",
                state_dir=tmp_path / "cut")
    m.resume()
    assert len(m.frames) == stop_at - 1
    rec = m.run()
    assert _strip(rec) == _strip(ref)
    assert len(m.thumbs) == len(rec["frames"])
    # a resume with another seed or configuration is refused
    other = _cfg(WORLD_CFG, {"mission": {"tau_land": 0.3}})
    m2 = Mission(other, world_sim(other), OracleSegmenter(sim, other), seed=0, sensor="oracle",
                 state_dir=tmp_path / "cut")
    with pytest.raises(FileFormatError, match="config_digest"):
        m2.resume()
    with pytest.raises(FileFormatError, match="no saved mission"):
        Mission(cfg, sim, OracleSegmenter(sim, cfg), seed=0, state_dir=tmp_path / "none").resume()


# ---- `landsite fly` ------------------------------------------------------------------------------


def test_cli_fly_writes_the_outputs_and_resumes(tmp_path, capsys):
    conf = tmp_path / "small.toml"
    conf.write_text("[city]\nsize_m = 200.0\n")
    out = tmp_path / "out"
    assert main(["fly", "--seed", "2", "--config", str(conf), "--sensor", "oracle", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "sensor oracle" in err and "outcome:" in err
    rec = json.loads((out / "mission.json").read_text())
    for key in ("outcome", "site", "site_safe", "levels", "flight", "compute_s", "decisions"):
        assert key in rec
    assert [lv["altitude_m"] for lv in rec["levels"]][:6] == load_config().mission.levels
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
    ("[mission]\ntau_land = 0.9\n", "tau_land = 0.9 is unreachable"),
    ("[mission]\nclearance_margin = 0.5\n", "below 2 sigma"),
])
def test_bad_configuration_is_a_clear_error_before_flying(tmp_path, capsys, toml, message):
    conf = tmp_path / "bad.toml"
    conf.write_text(toml)
    out = tmp_path / "out"
    assert main(["fly", "--config", str(conf), "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not (out / "state").exists()
    assert main(["config", "--config", str(conf)]) == 2


def test_unwritable_out_is_a_clear_error_before_flying(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert main(["fly", "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err
    assert "cannot be created or written" in err and "building" not in err
    assert main(["fly", "--out", str(tmp_path / "fresh"), "--resume"]) == 2
    assert "no saved mission" in capsys.readouterr().err


def test_unreachable_tau_land_is_refused_by_the_mission():
    cfg = _cfg(WORLD_CFG, {"mission": {"tau_land": 0.6}})
    with pytest.raises(ConfigError, match="unreachable"):
        Mission(cfg, world_sim(cfg), OracleSegmenter(world_sim(cfg), cfg), seed=0)
