"""The ground a frame sees (landsite.sensing.ground), on analytic frames whose ground is known: level and
tilted ground, a navigation altitude and attitude that are wrong, roofs, cars, water and lost rays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world
from landsite.sensing.ground import TOLERANCE_M, GroundPlane, estimate_ground, frame_ground, frame_heights

K = Intrinsics.from_hfov(640, 480, math.radians(90.0))


def analytic_depth(t_true, k, slope=(0.0, 0.0), boxes=(), nan_boxes=()):
    """Planar depth of a camera at the TRUE pose ``t_true`` over the ground z = a x + b y, with flat
    box tops ``boxes`` (x0, x1, y0, y1, top z) standing on it; rays whose ground point falls in a
    ``nan_boxes`` rectangle (x0, x1, y0, y1) return nothing (water a stereo camera cannot see)."""
    u = (np.arange(k.width) - k.cx) / k.fx
    v = (np.arange(k.height) - k.cy) / k.fy
    ray = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=-1)
    d = ray @ t_true[:3, :3].T  # world direction per unit of planar depth
    c = t_true[:3, 3]
    a, b = slope
    depth = (a * c[0] + b * c[1] - c[2]) / (d[..., 2] - a * d[..., 0] - b * d[..., 1])
    ground = c + depth[..., None] * d
    for x0, x1, y0, y1 in nan_boxes:
        gx, gy = ground[..., 0], ground[..., 1]
        depth[(gx >= x0) & (gx < x1) & (gy >= y0) & (gy < y1)] = np.nan
    for x0, x1, y0, y1, top in boxes:
        s = (top - c[2]) / d[..., 2]
        p = c + s[..., None] * d
        hit = (p[..., 0] >= x0) & (p[..., 0] < x1) & (p[..., 1] >= y0) & (p[..., 1] < y1) & (s > 0)
        depth = np.where(hit & ~(s >= depth), s, depth)  # NaN depth: the roof is still seen
    return depth.astype(np.float32)


def frame_at(true_pose: BodyPose, error=(0.0, 0.0, 0.0, 0.0), altitude=None, **world) -> Frame:
    """A frame rendered at ``true_pose`` whose navigation pose is off by ``error`` = (vertical m, yaw,
    pitch, roll rad), as the drone's frames are; its altitude the navigation's z unless given (the
    navigation's height above the ground under it, over terrain)."""
    t_true = camera_to_world(true_pose)
    dz, dyaw, dpitch, droll = error
    nav = BodyPose(true_pose.x, true_pose.y, true_pose.z + dz, true_pose.yaw + dyaw,
                   true_pose.pitch + dpitch, true_pose.roll + droll)
    t_nav = camera_to_world(nav)
    return Frame(np.zeros((K.height, K.width, 3), np.uint8), analytic_depth(t_true, K, **world),
                 t_nav, K, 0.0, float(t_nav[2, 3]) if altitude is None else altitude, nav)


def true_heights(frame_true: Frame) -> np.ndarray:
    return GroundPlane.exact().heights(frame_true.depth, frame_true.t_world_camera, K)


def test_a_wrong_altitude_and_attitude_cancel_out():
    # GIVEN flat ground with a 12 m roof and a car, seen from 55 m by a navigation 0.8 m too high,
    # 0.5 deg off in pitch and 0.4 in roll
    world = {"boxes": [(10.0, 30.0, -5.0, 15.0, 12.0), (-20.0, -15.5, 0.0, 1.8, 1.5)]}
    pose = BodyPose(0.0, 0.0, 55.0, yaw=0.3)
    err = (0.8, 0.004, math.radians(0.5), math.radians(-0.4))
    f = frame_at(pose, err, **world)
    exact = true_heights(frame_at(pose, **world))
    # WHEN the ground is estimated from the frame's own depth THEN the heights are the true ones
    g = frame_ground(f)
    assert g.source == "plane" and g.inliers >= 100 and g.rms < 1e-3  # float32 depth
    # the navigation's vertical error, found: 0.8 m, less the tilt's cosine under the camera
    tilt = math.radians(math.hypot(0.5, 0.4))
    assert g.z == pytest.approx(0.8 - 55.0 * (1 / math.cos(tilt) - 1), abs=1e-3)
    np.testing.assert_allclose(frame_heights(f), exact, atol=2e-3)
    # while the navigation's ground is off by the vertical error plus the tilt across the view
    nav = GroundPlane.navigation(f.t_world_camera, f.altitude).heights(f.depth, f.t_world_camera, K)
    assert np.abs(nav - exact).max() > 1.0 and np.median(nav - exact) == pytest.approx(0.8, abs=0.1)


def test_tilted_ground_is_fitted_as_a_plane():
    # GIVEN ground rising 5% east and 2% north, seen from 40 m with exact navigation
    world = {"slope": (0.05, 0.02), "boxes": [(95.0, 105.0, 45.0, 55.0, 14.0)]}
    pose = BodyPose(100.0, 50.0, 40.0 + 0.05 * 100.0 + 0.02 * 50.0)
    f = frame_at(pose, altitude=40.0, **world)
    g = frame_ground(f)
    assert g.source == "plane"
    assert g.slope == pytest.approx((0.05, 0.02), abs=1e-5) and g.z == pytest.approx(6.0, abs=1e-3)
    h = frame_heights(f)
    pts_on_ground = np.isclose(h, 0.0, atol=1e-3)
    assert pts_on_ground.mean() > 0.9  # everything but the roof is ground
    roof = h[~pts_on_ground]
    assert roof.min() > 14.0 - 0.05 * 105.0 - 0.02 * 55.0 - 1e-3  # the roof top over the ground below it


def test_a_frame_filled_by_one_roof_falls_back_to_the_navigation():
    # GIVEN a view from 30 m whose whole footprint is one 20 m roof
    world = {"boxes": [(-100.0, 100.0, -100.0, 100.0, 20.0)]}
    f = frame_at(BodyPose(0.0, 0.0, 30.0), (0.4, 0.0, 0.0, 0.0), **world)
    g = frame_ground(f)
    # THEN the roof, 20 m above the navigation's ground, is not taken for the ground
    assert g.source == "navigation" and g.tiles == 300 and g.z == 0.0
    # the navigation's error kept
    assert np.nanmedian(frame_heights(f)) == pytest.approx(20.0 + 0.4, abs=1e-3)
    # but a roof within the tolerance of the navigation's ground is (the kiosk failure mode)
    low = frame_at(BodyPose(0.0, 0.0, 30.0), **{"boxes": [(-100.0, 100.0, -100.0, 100.0, TOLERANCE_M - 0.5)]})
    assert frame_ground(low).source == "plane" and np.abs(frame_heights(low)).max() < 1e-3


def test_mostly_roofs_with_a_street_between():
    # GIVEN two roofs covering most of a 25 m view, a 4 m street between them along y
    world = {"boxes": [(-60.0, -2.0, -60.0, 60.0, 15.0), (2.0, 60.0, -60.0, 60.0, 9.0)]}
    f = frame_at(BodyPose(0.0, 0.0, 25.0), (-0.6, 0.0, math.radians(0.3), math.radians(0.3)), **world)
    g = frame_ground(f)
    # THEN the street is the ground; its slope across the street is pinned by the few tiles
    assert g.source in ("plane", "level") and g.z == pytest.approx(-0.6, abs=0.05)
    exact = true_heights(frame_at(BodyPose(0.0, 0.0, 25.0), **world))
    street = np.isclose(exact, 0.0, atol=1e-6)
    assert np.abs(frame_heights(f)[street]).max() < 0.1


def test_water_that_returns_no_depth_and_lost_rays():
    # GIVEN a view from 60 m half over a pond a stereo camera sees nothing of (north: the image's left)
    world = {"nan_boxes": [(-200.0, 200.0, 0.0, 200.0)], "boxes": [(20.0, 30.0, -20.0, -10.0, 6.0)]}
    f = frame_at(BodyPose(0.0, 0.0, 60.0), (0.5, 0.0, math.radians(0.3), 0.0), **world)
    g = frame_ground(f)
    assert g.source == "plane" and g.z == pytest.approx(0.5, abs=1e-3)
    h = frame_heights(f)
    assert np.isnan(h[:, :300]).all() and np.nanmax(np.abs(h[:, 340:][h[:, 340:] < 3.0])) < 2e-3
    # no depth anywhere: the navigation's ground, and every height unknown
    none = Frame(np.zeros((480, 640, 3), np.uint8), np.full((480, 640), np.nan, np.float32),
                 f.t_world_camera, K, 0.0, f.altitude, f.pose)
    assert frame_ground(none).source == "navigation" and frame_ground(none).tiles == 0
    assert np.isnan(frame_heights(none)).all()


def test_a_stray_low_point_does_not_become_the_ground():
    # GIVEN flat ground at 40 m, a pit 6 m deep over four tiles (a stair well, bad returns) and one
    # tile 1 m low
    world = {"slope": (0.0, 0.0)}
    f = frame_at(BodyPose(0.0, 0.0, 40.0), **world)
    depth = f.depth.copy()
    depth[100:140, 200:240] += 6.0
    depth[320:352, 32:64] += 1.0
    g = estimate_ground(depth, f.t_world_camera, K, f.altitude)
    assert g.source == "plane" and g.z == pytest.approx(0.0, abs=1e-3)


def test_few_ground_tiles_give_a_level_ground():
    # GIVEN a view from 25 m covered by one roof but a 2 m x 2 m yard
    world = {"boxes": [(-100.0, 100.0, -100.0, -1.0, 10.0), (-100.0, 100.0, 1.0, 100.0, 10.0),
                       (-100.0, -1.0, -1.0, 1.0, 10.0), (1.0, 100.0, -1.0, 1.0, 10.0)]}
    f = frame_at(BodyPose(0.0, 0.0, 25.0), (0.3, 0.0, 0.0, 0.0), **world)
    g = frame_ground(f)
    assert g.source == "level" and 0 < g.inliers < 8 and g.z == pytest.approx(0.3, abs=1e-3)
    assert g.slope == (0.0, 0.0)


def test_height_row_matches_the_heights():
    g = GroundPlane((0.03, -0.01), 1.5, (4.0, -2.0), "plane")
    t = camera_to_world(BodyPose(10.0, 5.0, 50.0, 0.2, 0.01, -0.02))
    depth = np.full((480, 640), 48.0, np.float32)
    h = g.heights(depth, t, K)
    row, offset = g.height_row(t)
    u, v = 100, 400
    ray = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
    p = t[:3, 3] + 48.0 * (t[:3, :3] @ ray)
    assert h[v, u] == pytest.approx(p[2] - g.at(p[0], p[1]), abs=1e-4)
    assert 48.0 * float(row @ ray) + offset == pytest.approx(p[2] - g.at(p[0], p[1]), abs=1e-9)
