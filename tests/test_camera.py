"""The camera convention (docs/conventions.md), pinned on asymmetric scenes."""

import math

import numpy as np
import pytest

from landsite.errors import GeometryError, InputError
from landsite.sensing.camera import (
    BodyPose,
    Frame,
    Intrinsics,
    Mount,
    back_project,
    back_project_image,
    camera_to_world,
    euler_zyx,
    project,
)
from landsite.sensing.ground import GroundPlane, frame_ground, frame_heights

K = Intrinsics.from_hfov(640, 480, math.radians(90.0))


def test_intrinsics_from_hfov_pixel_centres():
    assert K.cx == 319.5 and K.cy == 239.5
    assert K.fx == pytest.approx(320.0) and K.fy == K.fx
    assert K.hfov == pytest.approx(math.pi / 2)
    # the left edge of pixel 0 and the right edge of pixel W-1 are at +-HFOV/2
    assert math.atan((-0.5 - K.cx) / K.fx) == pytest.approx(-math.pi / 4)
    assert math.atan((639.5 - K.cx) / K.fx) == pytest.approx(math.pi / 4)


def test_nadir_point_below_is_principal_point():
    t = camera_to_world(BodyPose(12.0, -7.0, 50.0, yaw=1.1))
    uv, z = project(np.array([12.0, -7.0, 0.0]), t, K)
    assert uv == pytest.approx([319.5, 239.5])
    assert z == pytest.approx(50.0)


@pytest.mark.parametrize(
    ("yaw_deg", "east_dir", "north_dir"),
    [
        (0.0, (0, -1), (-1, 0)),  # heading east: east is up, north is left
        (90.0, (1, 0), (0, -1)),  # heading north: north is up, east is right
        (180.0, (0, 1), (1, 0)),  # heading west: east is down, north is right
    ],
)
def test_yaw_direction_on_an_l_shape(yaw_deg, east_dir, north_dir):
    # An asymmetric "L": a long arm 20 m east and a short arm 10 m north of the point below.
    t = camera_to_world(BodyPose(0.0, 0.0, 100.0, yaw=math.radians(yaw_deg)))
    pts = np.array([[0.0, 0.0, 0.0], [20.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    uv, _ = project(pts, t, K)
    d_east = (uv[1] - uv[0]) / np.linalg.norm(uv[1] - uv[0])
    d_north = (uv[2] - uv[0]) / np.linalg.norm(uv[2] - uv[0])
    assert d_east == pytest.approx(east_dir, abs=1e-9)
    assert d_north == pytest.approx(north_dir, abs=1e-9)
    # scale: 20 m at 100 m altitude with fx = 320 px -> 64 px
    assert np.linalg.norm(uv[1] - uv[0]) == pytest.approx(64.0)


def test_euler_order_is_zyx_intrinsic():
    yaw, pitch, roll = 0.7, -0.3, 0.2
    r = euler_zyx(yaw, pitch, roll)
    cz, sz = math.cos(yaw), math.sin(yaw)
    cy, sy = math.cos(pitch), math.sin(pitch)
    cx, sx = math.cos(roll), math.sin(roll)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    assert r == pytest.approx(rz @ ry @ rx)
    # and it differs from the X-Y-Z order: the order is pinned
    assert not np.allclose(r, rx @ ry @ rz)


def test_positive_pitch_lowers_the_nose_so_the_camera_sees_behind():
    # nose down tilts a nadir camera backwards (west for yaw 0), so the point below appears
    # towards the forward edge of the image (the top).
    t = camera_to_world(BodyPose(0.0, 0.0, 100.0, pitch=math.radians(5.0)))
    uv, _ = project(np.array([0.0, 0.0, 0.0]), t, K)
    assert uv[0] == pytest.approx(319.5)
    assert uv[1] < 239.5 - 20
    # the optical axis hits the ground west of the drone
    centre = back_project(319.5, 239.5, 100.0 / math.cos(math.radians(5.0)), t, K)
    assert centre[0] < -8.0 and centre[2] == pytest.approx(0.0, abs=1e-9)


def test_positive_roll_raises_the_left_side():
    t = camera_to_world(BodyPose(0.0, 0.0, 100.0, roll=math.radians(5.0)))
    # banking right tilts the body's underside, and so the nadir camera, to the left of the drone
    # (north for yaw 0): the optical axis meets the ground at y > 0
    depth = 100.0 / math.cos(math.radians(5.0))
    centre = back_project(319.5, 239.5, depth, t, K)
    assert centre[1] > 8.0 and centre[2] == pytest.approx(0.0, abs=1e-9)


def test_mount_offset_and_tilt():
    mount = Mount(pitch=math.radians(30.0), offset=(0.5, 0.0, -0.2))
    t = camera_to_world(BodyPose(3.0, 4.0, 20.0, yaw=math.radians(90.0)), mount)
    # offset 0.5 m forward (north at yaw 90) and 0.2 m down
    assert t[:3, 3] == pytest.approx([3.0, 4.5, 19.8])
    # a mount pitch is about the camera's own y: it tilts the view sideways-or-forward, stays rigid
    r = t[:3, :3]
    assert r.T @ r == pytest.approx(np.eye(3))
    assert np.linalg.det(r) == pytest.approx(1.0)


@pytest.mark.parametrize("yaw", [0.0, 0.4, 2.5])
def test_project_back_project_round_trip(yaw):
    rng = np.random.default_rng(3)
    t = camera_to_world(BodyPose(5.0, -2.0, 80.0, yaw=yaw, pitch=0.05, roll=-0.04))
    pts = np.column_stack(
        [rng.uniform(-25, 35, 50), rng.uniform(-22, 18, 50), rng.uniform(0, 10, 50)]
    )
    uv, z = project(pts, t, K)
    back = back_project(uv[:, 0], uv[:, 1], z, t, K)
    assert back == pytest.approx(pts, abs=1e-9)


def test_back_project_image_flat_ground_footprint():
    h = 50.0
    t = camera_to_world(BodyPose(0.0, 0.0, h))
    pts = back_project_image(np.full((480, 640), h, np.float32), t, K)
    assert pts[..., 2] == pytest.approx(np.zeros((480, 640)), abs=1e-9)
    # pixel centres span (W - 1) px; the full footprint spans W px = 2 h tan(HFOV / 2)
    width_centres = pts[..., 1].max() - pts[..., 1].min()
    assert width_centres + h / K.fx == pytest.approx(2 * h * math.tan(math.pi / 4))


def height_above_ground(depth, t, k, altitude):
    """Heights above the navigation's ground: ``altitude`` below the camera."""
    return GroundPlane.navigation(t, altitude).heights(depth, t, k)


def test_heights_above_a_level_ground_hand_computed():
    # nadir at 50 m: planar depth d is a surface at 50 - d m, at every pixel
    t = camera_to_world(BodyPose(3.0, -2.0, 50.0, yaw=0.4))
    depth = np.full((480, 640), 50.0, np.float32)
    depth[100:200, 300:400] = 30.0
    depth[0, 0] = np.nan
    h = height_above_ground(depth, t, K, 50.0)
    assert h.dtype == np.float32 and h.shape == (480, 640)
    assert h[100:200, 300:400] == pytest.approx(np.full((100, 100), 20.0), abs=1e-5)
    assert h[300:, :] == pytest.approx(np.zeros((180, 640)), abs=1e-5)
    assert np.isnan(h[0, 0]) and np.isnan(h).sum() == 1
    # the ground is `altitude` below the camera, wherever the camera is in z (terrain, AirSim)
    t_high = camera_to_world(BodyPose(0.0, 0.0, 120.0))
    assert height_above_ground(depth, t_high, K, 50.0)[300, 0] == pytest.approx(0.0, abs=1e-5)
    # pitched by 20 deg: the optical axis meets the ground at planar depth A / cos(20 deg)
    theta = math.radians(20.0)
    t_tilt = camera_to_world(BodyPose(0.0, 0.0, 40.0, pitch=theta))
    d = np.full((480, 640), np.nan, np.float32)
    d[239:241, 319:321] = 40.0 / math.cos(theta)  # the four pixels around the principal point
    centre = height_above_ground(d, t_tilt, K, 40.0)[239:241, 319:321]
    assert np.abs(centre).max() < 40.0 * math.tan(theta) * 0.5 / K.fx + 1e-4  # half a pixel off axis
    # a frame's own heights take the ground from its depth: one flat surface 2.5 m above the
    # navigation's ground is within the estimate's tolerance of it, so it is the ground
    frame = _frame(depth=np.full((480, 640), 7.5, np.float32))
    assert frame_ground(frame).source == "plane" and frame_ground(frame).z == pytest.approx(2.5)
    assert frame_heights(frame) == pytest.approx(np.zeros((480, 640)), abs=1e-5)
    assert frame_ground(frame) is frame_ground(frame)  # estimated once


def _frame(**kw):
    args = dict(
        rgb=np.zeros((480, 640, 3), np.uint8),
        depth=np.full((480, 640), 10.0, np.float32),
        t_world_camera=camera_to_world(BodyPose(0, 0, 10)),
        intrinsics=K,
        timestamp=0.0,
        altitude=10.0,
        pose=BodyPose(0, 0, 10),
    )
    args.update(kw)
    return Frame(**args)


def test_frame_validation():
    f = _frame()
    assert f.shape == (480, 640)
    assert f.metadata()["intrinsics"]["cx"] == 319.5
    with pytest.raises(InputError, match="rgb"):
        _frame(rgb=np.zeros((480, 640, 3), np.float32))
    with pytest.raises(InputError, match="depth"):
        _frame(depth=np.zeros((480, 641), np.float32))
    with pytest.raises(InputError, match="> 0"):
        _frame(depth=np.zeros((480, 640), np.float32))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match="rotation"):
        _frame(t_world_camera=bad)
    with pytest.raises(InputError, match="finite"):
        _frame(timestamp=float("nan"))
    # NaN depth marks "no hit" and is valid
    d = np.full((480, 640), 10.0, np.float32)
    d[0, 0] = np.nan
    _frame(depth=d)


def test_bad_intrinsics():
    with pytest.raises(GeometryError, match="field of view"):
        Intrinsics.from_hfov(640, 480, 0.0)
    with pytest.raises(GeometryError, match="field of view"):
        Intrinsics.from_hfov(640, 480, math.pi)
    with pytest.raises(GeometryError, match="image size"):
        Intrinsics.from_hfov(0, 480, 1.0)
    with pytest.raises(InputError, match="finite"):
        BodyPose(0.0, float("inf"), 1.0)
