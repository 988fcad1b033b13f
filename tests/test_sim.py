"""The embedded simulator: conformance, true vs navigation pose, truth of past frames, landing, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from landsite.cli import main
from landsite.config import load_config, replace
from landsite.errors import ConfigError, GeometryError, InputError, SimulatorError
from landsite.files import OUTPUT_MARK
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, label_id
from landsite.sensing.camera import camera_to_world
from landsite.sim import FlightReport, Simulator, TouchdownReport, check_simulator
from landsite.sim.embedded import EmbeddedSimulator
from landsite.world.prior_map import stale_statistics
from worlds import fresh, tower


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def exact(cfg):
    return replace(cfg, flight={"navigation_noise": False})


def test_check_simulator_on_a_hand_built_world(cfg):
    sim = EmbeddedSimulator(cfg, 0, city=tower())
    assert isinstance(sim, Simulator)
    done = check_simulator(sim, seed=4)
    assert done[-1] == "reset(seed) is deterministic" and len(done) == 10
    assert "touchdown_truth() verdict on the touchdown footprint only" in done
    assert "cells_truth() of grid cells at a past time" in done
    assert "seen_ground() of a point at a past time" in done


def test_check_simulator_on_a_seeded_city(small_cfg, small_city):
    sim = EmbeddedSimulator(small_cfg, 5, city=fresh(small_city))
    assert len(sim.transients) > 0
    check_simulator(sim, seed=1)
    prior = sim.prior_map()
    assert prior.grid == sim.grid == Grid(0.0, 0.0, 2.0, 100, 100)
    # the map the mission gets says nothing about staleness; the evaluator asks the city
    assert not {"stale_share", "n_stale", "n_pavement"} & set(vars(prior))
    stats = stale_statistics(small_city, prior)
    assert 0 < stats.n_stale < stats.n_pavement and stats.share == stats.n_stale / stats.n_pavement
    assert abs(stats.share - small_cfg.city.stale_share) <= 0.02


def test_check_simulator_catches_a_broken_adapter(cfg):
    class Leaky(EmbeddedSimulator):
        def truth(self, frame):  # coverage that does not sum to one
            return 0.5 * super().truth(frame)

    with pytest.raises(SimulatorError, match="sum to 1"):
        check_simulator(Leaky(cfg, 0, city=tower()))

    class Forgetful(EmbeddedSimulator):
        def reset(self, seed):  # ignores the seed: two missions differ
            self._calls = getattr(self, "_calls", 0) + 1
            super().reset(self._calls)

    with pytest.raises(SimulatorError, match="not deterministic"):
        check_simulator(Forgetful(cfg, 0, city=tower()))

    class Oracle(EmbeddedSimulator):
        def touchdown_truth(self, touchdown):  # judges any point: a general truth oracle
            from landsite.world.truth import footprint_truth

            x, y = (touchdown.touchdown if isinstance(touchdown, TouchdownReport) else touchdown)[:2]
            return footprint_truth(self.city, x, y, 0.5, self.cfg.truth)

    with pytest.raises(SimulatorError, match="not the touchdown"):
        check_simulator(Oracle(cfg, 0, city=tower()))

    class Astray(EmbeddedSimulator):
        def seen_ground(self, x, y, timestamp):  # answers for another point, 30 m away
            return super().seen_ground(x + 30.0, y, timestamp)

    with pytest.raises(SimulatorError, match="seen_ground"):
        check_simulator(Astray(cfg, 0, city=tower()))


def test_frames_carry_the_navigation_pose_and_the_image_the_true_one(cfg):
    sim = EmbeddedSimulator(cfg, 0, city=tower())
    sim.reset(11)
    sim.fly_to([30.0, 45.0, 60.0])
    frame = sim.capture()
    t_true = camera_to_world(sim.flight.true_pose(), sim.mount)
    bias = sim.flight.nav.bias
    np.testing.assert_allclose(frame.t_world_camera[:3, 3] - t_true[:3, 3], bias, atol=1e-9)
    assert np.linalg.norm(bias[:2]) > 0.05  # the noise is on
    assert (frame.pose.x, frame.pose.y, frame.pose.z) == pytest.approx((30.0, 45.0, 60.0))
    assert frame.altitude == pytest.approx(60.0)
    np.testing.assert_array_equal(frame.depth, sim.renderer.depth(t_true, sim.intrinsics))
    assert not np.array_equal(frame.depth, sim.renderer.depth(frame.t_world_camera, sim.intrinsics))
    np.testing.assert_array_equal(sim.truth(frame), sim.renderer.coverage(t_true, sim.intrinsics))
    assert not hasattr(frame, "truth") and not hasattr(frame, "labels")


def test_nadir_depth_over_the_plaza_and_the_roof(exact):
    sim = EmbeddedSimulator(exact, 0, city=tower())
    sim.place([20.0, 20.0, 50.0])
    f = sim.capture()
    k = f.intrinsics
    assert f.depth[k.height // 2, k.width // 2] == pytest.approx(50.0, abs=1e-3)
    sim.place([45.0, 45.0, 50.0])
    f = sim.capture()
    assert f.depth[k.height // 2, k.width // 2] == pytest.approx(20.0, abs=1e-3)
    cov = sim.truth(f)
    assert cov.shape == (NUM_CLASSES, k.height, k.width) and cov.dtype == np.float32
    assert cov[label_id("building"), k.height // 2, k.width // 2] == pytest.approx(1.0)


@pytest.mark.slow
def test_truth_of_a_past_frame_has_the_transients_where_they_were(small_cfg, small_city):
    def mission(sim, n):
        sim.reset(2)
        sim.fly_to([100.0, 100.0, 45.0])
        frames = []
        for k in range(n):
            frames.append(sim.capture())
            sim.fly_to([100.0 + 4.0 * (k + 1), 100.0, 45.0])
        return frames

    a = EmbeddedSimulator(small_cfg, 5, city=fresh(small_city))
    first = mission(a, 1)[0]
    expected = a.truth(first)  # while the world is still at that capture's time
    b = EmbeddedSimulator(small_cfg, 5, city=fresh(small_city))
    frames = mission(b, 4)
    for f in frames[1:]:
        b.truth(f)  # pushes frame 0 out of the cache
    now = b.transients.t
    assert b.transients.boxes(now) != b.transients.boxes(frames[0].timestamp)  # movers moved
    np.testing.assert_array_equal(b.truth(frames[0]), expected)
    np.testing.assert_array_equal(frames[0].rgb, first.rgb)
    assert b.transients.t == now  # the world is put back
    # truth made in the capture's own ray cast (for the oracle) is the same truth, images too
    c = EmbeddedSimulator(small_cfg, 5, city=fresh(small_city), truth_at_capture=True)
    for fb, fc in zip(frames, mission(c, 4), strict=True):
        np.testing.assert_array_equal(fc.rgb, fb.rgb)
        np.testing.assert_array_equal(c.truth(fc), b.truth(fb))


def test_view_truth_judges_the_ground_the_frame_saw():
    # GIVEN a board of 2 m road and plaza squares, a drone whose navigation is off by about 1 m, 1
    # m, 0.5 m (seed 3) and a nadir frame from 30 m
    from landsite.world.truth import cells_region_truth
    from worlds import checkerboard

    cfg = load_config(overrides={"city": {"size_m": 100.0}})
    sim = EmbeddedSimulator(cfg, 3, city=checkerboard(100.0, 2.0, odd="road", even="plaza"))
    sim.fly_to([51.0, 49.0, 30.0])
    frame = sim.capture()
    cells = np.arange(sim.grid.size)[::7]
    got = sim.view_truth(frame, cells)
    # THEN each cell is judged where its pixels truly looked: the world shifted by the navigation's
    # error of that capture (its true pose times the inverse of the navigation's)
    rec = sim._records[frame.frame_id]
    want = cells_region_truth(sim.city, sim.grid, cells, cfg.truth, rec.t_true @ np.linalg.inv(rec.t_nav))
    np.testing.assert_array_equal(got.safe, want.safe)
    assert not np.array_equal(got.surface, cells_region_truth(sim.city, sim.grid, cells, cfg.truth).surface)
    # the cell the frame puts the ground of a point in is where its pixels of that point fell
    x, y = 40.5, 60.5
    cell = sim.drone_frame_cell(frame, x, y)
    xs, ys = sim.grid.cell_centre(*divmod(cell, sim.grid.cols))
    assert abs(xs + rec.t_true[0, 3] - rec.t_nav[0, 3] - x) <= 1.0 + 0.1
    assert abs(ys + rec.t_true[1, 3] - rec.t_nav[1, 3] - y) <= 1.0 + 0.1
    with pytest.raises(SimulatorError, match="was not captured"):
        EmbeddedSimulator(cfg, 3, city=checkerboard(100.0, 2.0)).view_truth(frame, cells)


def test_seen_ground_is_where_the_last_view_put_the_ground():
    from worlds import checkerboard

    # GIVEN a drone whose navigation is off (seed 3), its attitude estimate exact
    cfg = load_config(overrides={"city": {"size_m": 100.0}, "flight": {"attitude_sigma_deg": 0.0}})
    sim = EmbeddedSimulator(cfg, 3, city=checkerboard(100.0, 2.0))
    sim.fly_to([51.0, 49.0, 30.0])
    # THEN before any view the ground under a point is where the navigation's bias then puts it
    b = sim.flight.bias_at(1.0)
    assert sim.seen_ground(40.0, 60.0, 1.0) == pytest.approx((40.0 - b[0], 60.0 - b[1]), abs=1e-9)
    frame = sim.capture()
    sim.fly_to([51.0, 49.0, 20.0])
    sim.wait(30.0)  # the bias drifts on
    # AND after a view, where that view put it: its bias of the capture, not the bias now
    bv, now = sim.flight.bias_at(frame.timestamp), sim.flight.bias_at(sim.time)
    assert np.hypot(*(bv - now)[:2]) > 0.01
    assert sim.seen_ground(40.0, 60.0, sim.time) == pytest.approx((40.0 - bv[0], 60.0 - bv[1]), abs=1e-6)
    # AND with an attitude error the view's tilt moves it further, by about altitude x tan(error)
    tilted = EmbeddedSimulator(load_config(overrides={"city": {"size_m": 100.0}}), 3,
                               city=checkerboard(100.0, 2.0))
    tilted.fly_to([51.0, 49.0, 30.0])
    f = tilted.capture()
    bt = tilted.flight.bias_at(f.timestamp)
    moved = np.subtract(tilted.seen_ground(51.0, 49.0, tilted.time), (51.0 - bt[0], 49.0 - bt[1]))
    tilt = np.hypot(f.pose.pitch, f.pose.roll)
    assert 0.0 < np.hypot(*moved) <= 30.0 * math.tan(tilt) + 0.01
    with pytest.raises(InputError, match="outside the mission so far"):
        sim.seen_ground(40.0, 60.0, sim.time + 1.0)
    with pytest.raises(InputError, match="seen_ground point"):
        sim.seen_ground(math.nan, 60.0, 1.0)


def test_cells_truth_sees_the_transients_where_they_were_then(small_cfg, small_city):
    from landsite.world.truth import cells_safe

    sim = EmbeddedSimulator(small_cfg, 5, city=fresh(small_city))
    g = sim.grid
    everything = np.arange(g.size)

    def drone_frame(t):  # the drone's frame at t: the world shifted by the navigation's bias then
        m = np.eye(4)
        m[:3, 3] = -sim.flight.bias_at(t)
        return m

    at_start = cells_safe(sim.city, g, everything, small_cfg.truth, drone_frame(0.0))  # the world at t = 0
    sim.fly_to([100.0, 100.0, 60.0])
    sim.fly_to([160.0, 100.0, 60.0])
    later = sim.transients.t  # where the world stands now (moved at the start of the last leg)
    assert 0.0 < later < sim.time
    now = cells_safe(sim.city, g, everything, small_cfg.truth, drone_frame(later))
    assert not np.array_equal(now, at_start)  # people walked, cars drove
    np.testing.assert_array_equal(sim.cells_truth(everything, 0.0), at_start)
    np.testing.assert_array_equal(sim.cells_truth(everything, later), now)
    # the drone's cells are not the world's: its navigation is 1.4 m off
    assert np.hypot(*sim.flight.bias_at(later)[:2]) > 0.1
    assert not np.array_equal(now, cells_safe(sim.city, g, everything, small_cfg.truth))
    assert sim.transients.t == later  # the world is put back
    with pytest.raises(InputError, match="outside the mission so far"):
        sim.cells_truth(everything[:3], sim.time + 5.0)
    with pytest.raises(InputError, match="not a flat index"):
        sim.cells_truth([-1], 0.0)


def test_a_segment_through_the_tower_is_a_collision(exact):
    sim = EmbeddedSimulator(exact, 0, city=tower())
    assert not sim.fly_to([20.0, 45.0, 20.0]).collision  # vertical descent beside the tower
    rep = sim.fly_to([70.0, 45.0, 20.0])
    assert isinstance(rep, FlightReport) and rep.collision
    assert rep.collision_at[0] == pytest.approx(39.5, abs=0.11)  # drone radius 0.5 m from the wall
    with pytest.raises(SimulatorError, match="crashed"):
        sim.capture()
    sim.reset(0)
    assert not sim.fly_to([70.0, 45.0, 35.0]).collision  # over the roof


def test_noisy_landings_land_within_the_stated_error(cfg):
    sim = EmbeddedSimulator(cfg, 0, city=tower())
    sigma = cfg.flight.gnss_sigma
    errors = []
    for seed in range(12):
        sim.reset(seed)
        td = sim.land([20.0, 75.0])
        assert isinstance(td, TouchdownReport) and not td.collision
        verdict = sim.touchdown_truth(td)
        assert td.touchdown[2] == 0.0 and verdict.safe and verdict.failed == ()
        assert verdict.majority_label == label_id("plaza")
        errors.append(td.error)
    errors = np.array(errors)
    assert errors.max() < 4.0 * sigma and errors.mean() > 0.1 * sigma


def test_landing_verdicts_next_to_and_on_the_tower(exact):
    sim = EmbeddedSimulator(exact, 0, city=tower())
    near = sim.land([39.0, 45.0])  # 0.5 m gap to the wall < 1 m clearance
    v = sim.touchdown_truth(near)
    assert near.error == 0.0 and not v.safe and v.failed == ("clear",)
    sim.reset(0)
    roof = sim.land([45.0, 45.0])
    assert roof.touchdown == pytest.approx((45.0, 45.0, 30.0))
    v = sim.touchdown_truth(roof.touchdown)
    assert not v.safe and "landable" in v.failed and v.majority_label == label_id("building")
    assert roof.time == pytest.approx(math.hypot(5.0, 5.0) / 10.0 + (100.0 - 30.0) / 3.0)
    sim.reset(0)
    assert sim.touchdown_truth(sim.land([30.0, 45.0])).safe
    with pytest.raises(SimulatorError, match="landed"):
        sim.land([30.0, 45.0])


def test_the_touchdown_report_holds_no_verdict_and_touchdown_truth_only_judges_the_touchdown(exact):
    import dataclasses

    assert {f.name for f in dataclasses.fields(TouchdownReport)} == {
        "commanded", "touchdown", "error", "time", "distance", "energy", "timestamp", "collision"}
    sim = EmbeddedSimulator(exact, 0, city=tower())
    with pytest.raises(SimulatorError, match="has not landed"):
        sim.touchdown_truth((20.0, 20.0, 0.0))
    td = sim.land([20.0, 20.0])
    with pytest.raises(SimulatorError, match="not the touchdown point"):
        sim.touchdown_truth((45.0, 45.0, 30.0))
    assert sim.touchdown_truth(td).safe
    sim.reset(0)
    with pytest.raises(SimulatorError, match="has not landed"):
        sim.touchdown_truth(td)  # the reset forgot it
    sim.fly_to([20.0, 45.0, 20.0])
    hit = sim.land([70.0, 45.0])  # the approach runs into the tower
    assert hit.collision
    with pytest.raises(SimulatorError, match="collided"):
        sim.touchdown_truth(hit)


def test_a_pose_outside_the_area_gives_nan_depth(exact):
    sim = EmbeddedSimulator(exact, 0, city=tower())
    sim.place([5.0, 50.0, 30.0])  # the footprint reaches 25 m beyond the west edge
    f = sim.capture()
    assert np.isnan(f.depth).any() and np.isfinite(f.depth).any()
    cov = sim.truth(f)
    assert np.all(cov[0][np.isnan(f.depth)] == 1.0)  # void where rays miss


def test_bad_inputs(cfg, exact):
    sim = EmbeddedSimulator(exact, 0, city=tower())
    with pytest.raises(GeometryError, match="at or below the ground"):
        sim.place([20.0, 20.0, -1.0])
    with pytest.raises(GeometryError, match=r"outside the flight envelope: x must be in \[0, 100\] m"):
        sim.place([-20.0, 50.0, 30.0])
    with pytest.raises(GeometryError, match="inside an object 30.00 m tall"):
        sim.place([45.0, 45.0, 12.0])
    with pytest.raises(GeometryError, match="at or below the ground"):
        sim.fly_to([20.0, 20.0, 0.0])
    with pytest.raises(InputError, match="2 numbers"):
        sim.land([20.0, 20.0, 5.0])
    with pytest.raises(InputError, match="finite"):
        sim.fly_to([20.0, math.inf, 5.0])
    frame = sim.capture()
    other = EmbeddedSimulator(exact, 0, city=tower())
    other.place([30.0, 30.0, 50.0])
    other.capture()  # its frame 0 was taken elsewhere
    with pytest.raises(SimulatorError, match="not captured by this simulator"):
        other.truth(frame)
    sim.reset(0)
    with pytest.raises(SimulatorError, match="not captured"):
        sim.truth(frame)
    with pytest.raises(GeometryError, match="inside an object"):
        EmbeddedSimulator(replace(cfg, flight={"start_x": 45.0, "start_y": 45.0, "start_altitude": 20.0}),
                          0, city=tower())
    with pytest.raises(ConfigError, match="whole number of"):
        EmbeddedSimulator(replace(cfg, grid={"cell_size": 3.0}), 0, city=tower())
    with pytest.raises(ConfigError, match="camera.hfov_deg"):
        replace(cfg, camera={"hfov_deg": 0.0})
    with pytest.raises(ConfigError, match="unknown key 'flight.altitude'"):
        replace(cfg, flight={"altitude": 10.0})


def test_cli_city_and_capture(tmp_path, monkeypatch, small_city, capsys):
    from landsite.prior import read_raster

    monkeypatch.setenv("LANDSITE_CACHE", str(tmp_path / "cache"))
    conf = tmp_path / "small.toml"
    conf.write_text("[city]\nsize_m = 200.0\n")
    out = tmp_path / "city"
    assert main(["city", "--seed", "5", "--out", str(out), "--config", str(conf)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        OUTPUT_MARK, "dsm.tif", "labels.tif", "preview.png", "prior_heights.tif", "prior_labels.tif"]
    dsm, g = read_raster(out / "dsm.tif")
    assert g.shape == (800, 800) and g.cell_size == 0.25
    np.testing.assert_array_equal(dsm, small_city.height)
    labels, _ = read_raster(out / "labels.tif")
    np.testing.assert_array_equal(labels, small_city.label)
    _prior, pg = read_raster(out / "prior_labels.tif")
    assert pg.shape == (100, 100) and pg.cell_size == 2.0
    assert Image.open(out / "preview.png").size[0] > 400

    cap = tmp_path / "cap"
    args = ["capture", "--seed", "5", "--x", "100", "--y", "90", "--altitude", "60", "--yaw", "30",
            "--out", str(cap), "--config", str(conf)]
    assert main(args) == 0
    assert sorted(p.name for p in cap.iterdir()) == [
        OUTPUT_MARK, "depth.npy", "frame.json", "labels.npy", "labels.png", "rgb.png"]
    meta = json.loads((cap / "frame.json").read_text())
    k = meta["intrinsics"]
    assert (k["width"], k["height"], k["cx"], k["cy"]) == (640, 480, 319.5, 239.5)
    assert k["fx"] == pytest.approx(320.0) and k["fy"] == pytest.approx(320.0)
    assert (meta["pose"]["x"], meta["pose"]["y"], meta["pose"]["z"]) == (100.0, 90.0, 60.0)
    assert meta["pose"]["yaw"] == pytest.approx(math.radians(30.0))
    t = np.array(meta["t_world_camera"])
    np.testing.assert_allclose(t[:3, 3], [100.0, 90.0, 60.0])
    np.testing.assert_allclose(t[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)  # nadir
    depth, lab = np.load(cap / "depth.npy"), np.load(cap / "labels.npy")
    assert depth.shape == lab.shape == (480, 640) and depth.dtype == np.float32 and lab.dtype == np.uint8
    centre = small_city.height[360, 400]  # texel under (100, 90) m
    assert depth[240, 320] == pytest.approx(60.0 - centre, abs=0.3)
    assert np.asarray(Image.open(cap / "rgb.png")).shape == (480, 640, 3)
    assert np.asarray(Image.open(cap / "labels.png")).shape == (480, 640, 3)
    assert len(np.unique(lab)) >= 3

    capsys.readouterr()
    bld = np.argwhere((small_city.label == label_id("building")) & (small_city.height > 10.0))[0]
    inside = ["capture", "--seed", "5", "--x", str((bld[1] + 0.5) * 0.25), "--y", str((bld[0] + 0.5) * 0.25),
              "--altitude", "3", "--out", str(tmp_path / "bad"), "--config", str(conf)]
    assert main(inside) == 2
    assert "inside an object" in capsys.readouterr().err
    assert main([*args[:7], "--altitude", "0", *args[9:]]) == 2
    assert "at or below the ground" in capsys.readouterr().err
    (tmp_path / "typo.toml").write_text("[flight]\nmax_speed = 3.0\n")
    assert main([*args[:-1], str(tmp_path / "typo.toml")]) == 2
    assert "unknown key 'flight.max_speed'" in capsys.readouterr().err
    (tmp_path / "fov.toml").write_text("[camera]\nhfov_deg = 0.0\n")
    assert main([*args[:-1], str(tmp_path / "fov.toml")]) == 2
    assert "camera.hfov_deg" in capsys.readouterr().err
