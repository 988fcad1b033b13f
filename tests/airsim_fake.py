"""A local AirSim for the tests: a real msgpack-RPC socket server that answers the AirSim methods the
adapter uses, over a hand-built landsite world.

The server speaks the wire protocol itself (plain ``socket`` + ``msgpack``: requests
``[0, id, method, params]``, responses ``[1, id, error, result]``), so the real ``cosysairsim`` client
talks to it over TCP; its answers are built from the installed ``cosysairsim`` types
(``MultirotorState``, ``ImageResponse``, ``Pose`` ...). The world behind it flies with landsite's
flight model (exact navigation) and renders with landsite's renderer at the true pose.

AirSim's conventions are written out here independently of ``landsite.sim.ned``, so that a wrong
sign or axis there cannot cancel out: NED (north, east, down) from the NED origin, the vehicle's FRD
attitude and the camera's own axes (x optical, y right, z down) as NED Euler angles, quaternions
(w, x, y, z) by the textbook formula.
"""

from __future__ import annotations

import math
import socket
import socketserver
import threading
import time

import cosysairsim as airsim
import msgpack
import numpy as np

from landsite.config import replace
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.sensing.camera import Intrinsics, Mount, camera_to_world
from landsite.world.city import City
from landsite.world.flight import FlightModel
from landsite.world.render import Renderer

TEX = 0.25
#: Where the NED origin (the vehicle's start) lies in landsite's world (m).
ORIGIN = (20.0, 40.0, 0.0)
#: Depth AirSim reports where nothing was hit (beyond any airsim.max_depth of the tests).
NO_HIT = 65504.0
#: AirSim's clock at reset (ns), so that the adapter must subtract it.
CLOCK0_NS = 7_000_000_000


def plaza_world() -> City:
    """100 m x 100 m of road; a plaza on [10, 34] x [30, 54] m; a 40 m tower on [60, 80] x [60, 90] m
    (north-east: the world is asymmetric); a 12 m building on [40, 50] x [5, 25] m."""
    n = round(100.0 / TEX)
    label = np.full((n, n), label_id("road"), np.uint8)
    height = np.zeros((n, n), np.float32)
    albedo = np.full((n, n, 3), 85, np.uint8)

    def box(x0, x1, y0, y1):
        return slice(round(y0 / TEX), round(y1 / TEX)), slice(round(x0 / TEX), round(x1 / TEX))

    label[box(10, 34, 30, 54)], albedo[box(10, 34, 30, 54)] = label_id("plaza"), (205, 195, 185)
    b = box(60, 80, 60, 90)
    label[b], height[b], albedo[b] = label_id("building"), 40.0, (100, 100, 110)
    b = box(40, 50, 5, 25)
    label[b], height[b], albedo[b] = label_id("building"), 12.0, (140, 120, 110)
    return City(Grid(0.0, 0.0, TEX, n, n), height, label, albedo)


def ned(p) -> list[float]:
    """landsite ENU point -> NED (north, east, down) from :data:`ORIGIN`."""
    return [float(p[1] - ORIGIN[1]), float(p[0] - ORIGIN[0]), float(-(p[2] - ORIGIN[2]))]


def quaternion(yaw: float, pitch: float, roll: float) -> airsim.Quaternionr:
    """NED Euler angles (rad; yaw clockwise from north, pitch nose up) -> AirSim quaternion."""
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return airsim.Quaternionr(x_val=sr * cp * cy - cr * sp * sy, y_val=cr * sp * cy + sr * cp * sy,
                              z_val=cr * cp * sy - sr * sp * cy, w_val=cr * cp * cy + sr * sp * sy)


def vector(p) -> airsim.Vector3r:
    return airsim.Vector3r(*(float(v) for v in p))


class FakeAirSim:
    """The AirSim API methods the adapter calls, over ``city`` (one multirotor, one camera).

    ``width`` x ``height`` px and ``fov_deg`` play settings.json's CaptureSettings; ``calls`` counts
    the methods called. Faults for the tests: ``die_after_images`` (the server stops answering after
    that many simGetImages), ``slow`` (method -> seconds to wait before answering), ``short_scene``
    (a Scene image with bytes missing), ``skew_depth`` (the depth image 1 ms later than the scene).
    """

    def __init__(self, city: City, cfg, *, width: int = 640, height: int = 480, fov_deg: float = 90.0,
                 camera: str = "bottom_center") -> None:
        self.city, self.camera = city, camera
        self.cfg = replace(cfg, flight={"navigation_noise": False})
        self.k = Intrinsics.from_hfov(width, height, math.radians(fov_deg))
        self.fov_deg = fov_deg
        self.renderer = Renderer(city, self.cfg.render)
        self.calls: dict[str, int] = {}
        self.segmentation_ids: dict[str, int] = {}
        self.die_after_images: int | None = None
        self.slow: dict[str, float] = {}
        self.short_scene = self.skew_depth = False
        self.lock = threading.Lock()
        self.reset()

    # -- bookkeeping -----------------------------------------------------------------------------

    def clock_ns(self) -> int:
        return CLOCK0_NS + (0 if self.flight is None else round(self.flight.time * 1e9))

    def psi(self) -> float:
        """NED heading (rad) of the drone: landsite's yaw measured clockwise from north."""
        return math.pi / 2 - (0.0 if self.flight is None else self.flight.yaw)

    def position(self, true: bool) -> list[float]:
        if self.flight is None:
            return [0.0, 0.0, 0.0]
        return ned(self.flight.true_position if true else self.flight.commanded)

    # -- the AirSim API ---------------------------------------------------------------------------

    def ping(self):
        return True

    def reset(self):
        self.flight = None
        self.collision = None
        self.rng = np.random.default_rng(0)
        self.armed = self.api = False

    def enableApiControl(self, enabled, vehicle):
        self.api = bool(enabled)

    def armDisarm(self, arm, vehicle):
        self.armed = bool(arm)
        return True

    def simSetSegmentationObjectID(self, mesh, object_id, is_regex):
        self.segmentation_ids[mesh] = int(object_id)
        return mesh != "NoSuchMesh.*"

    def simGetCameraInfo(self, camera, vehicle):
        info = airsim.CameraInfo()
        info.pose, info.fov = airsim.Pose(vector([0, 0, 0]), quaternion(0, -math.pi / 2, 0)), self.fov_deg
        info.proj_mat = airsim.ProjectionMatrix()
        info.proj_mat.matrix = []
        return info

    def takeoff(self, timeout, vehicle):
        if not (self.api and self.armed):
            raise RuntimeError("vehicle is not armed under API control")
        start = [ORIGIN[0], ORIGIN[1], ORIGIN[2] + 3.0]
        self.flight = FlightModel(self.city, self.cfg.flight, np.random.default_rng(0), start,
                                  yaw=math.pi / 2)
        return True

    def moveToPosition(self, x, y, z, velocity, timeout, drivetrain, yaw_mode, lookahead, adaptive, vehicle):
        target = [ORIGIN[0] + y, ORIGIN[1] + x, ORIGIN[2] - z]
        yaw = None if yaw_mode["is_rate"] else math.pi / 2 - math.radians(yaw_mode["yaw_or_rate"])
        leg = self.flight.fly_to(target, yaw)
        if leg.collision:
            self.collision = (leg.collision_at.copy(), self.clock_ns())
        return True

    def hover(self, vehicle):
        self.flight.hover(self.cfg.flight.capture_time)
        return True

    def land(self, timeout, vehicle):
        self.flight.descend()
        return True

    def getMultirotorState(self, vehicle):
        st = airsim.MultirotorState()
        k = airsim.KinematicsState()
        k.position, k.orientation = vector(self.position(False)), quaternion(self.psi(), 0.0, 0.0)
        k.linear_velocity = k.angular_velocity = vector([0, 0, 0])
        k.linear_acceleration = k.angular_acceleration = vector([0, 0, 0])
        st.kinematics_estimated, st.timestamp = k, self.clock_ns()
        st.collision = self.simGetCollisionInfo(vehicle)
        st.landed_state = airsim.LandedState.Landed if self.flight is None or self.flight.landed else \
            airsim.LandedState.Flying
        return st

    def simGetCollisionInfo(self, vehicle):
        c = airsim.CollisionInfo()
        hit = self.collision is not None
        point = self.collision[0] if hit else [0.0, 0.0, 0.0]
        c.has_collided, c.impact_point = hit, vector(ned(point) if hit else point)
        c.normal, c.position, c.penetration_depth = vector([0, 0, 0]), vector(ned(point)), 0.0
        c.time_stamp = self.collision[1] if hit else 0
        c.object_name, c.object_id = ("Tower" if hit else ""), -1
        return c

    def simGetVehiclePose(self, vehicle):
        return airsim.Pose(vector(self.position(True)), quaternion(self.psi(), 0.0, 0.0))

    def simGetImages(self, requests, vehicle):
        t_true = camera_to_world(self.flight.true_pose(), Mount())
        rgb, depth, cov = self.renderer.render_with_coverage(t_true, self.k, self.rng)
        x, y, z = self.flight.true_position
        out = []
        for req in requests:
            r = airsim.ImageResponse()
            if req["camera_name"] != self.camera:
                raise RuntimeError(f"no camera {req['camera_name']!r}")
            kind = req["image_type"]
            if kind == airsim.ImageType.DepthPlanar:
                r.image_data_uint8 = b""
                r.image_data_float = np.nan_to_num(depth, nan=NO_HIT).ravel().tolist()
            elif kind == airsim.ImageType.Scene:
                r.image_data_uint8, r.image_data_float = rgb[..., ::-1].tobytes(), []
                if self.short_scene:
                    r.image_data_uint8 = r.image_data_uint8[:-3]
            elif kind == airsim.ImageType.Segmentation:  # the meshes' ids are their label ids
                colours = airsim.MultirotorClient.simGetSegmentationColorMap().astype(np.uint8)
                r.image_data_uint8, r.image_data_float = colours[cov.argmax(axis=0)][..., ::-1].tobytes(), []
            else:
                raise RuntimeError(f"image type {kind} is not served")
            r.camera_position = vector(ned([x, y, z]))
            r.camera_orientation = quaternion(self.psi(), -math.pi / 2, 0.0)
            r.time_stamp, r.message, r.pixels_as_float = self.clock_ns(), "", bool(req["pixels_as_float"])
            if self.skew_depth and kind == airsim.ImageType.DepthPlanar:
                r.time_stamp += 1_000_000
            r.compress, r.width, r.height, r.image_type = False, self.k.width, self.k.height, kind
            r.annotation_name = ""
            out.append(r)
        return out


def _pack(obj) -> bytes:
    return msgpack.packb(obj, default=lambda o: o.to_msgpack(), use_bin_type=True)


class _Handler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        api: FakeAirSim = self.server.api
        unpacker = msgpack.Unpacker(raw=False)
        while True:
            try:
                data = self.request.recv(1 << 16)
            except OSError:
                return
            if not data:
                return
            unpacker.feed(data)
            for kind, msgid, method, params in unpacker:
                if kind != 0:
                    continue
                limit = api.die_after_images
                if limit is not None and api.calls.get("simGetImages", 0) >= limit:
                    return  # the server died: this connection gets no answer any more
                time.sleep(api.slow.get(method, 0.0))
                with api.lock:
                    api.calls[method] = api.calls.get(method, 0) + 1
                    try:
                        fn = getattr(api, method, None)
                        if fn is None:
                            raise RuntimeError(f"rpc method {method!r} not found")
                        reply = [1, msgid, None, fn(*params)]
                    except Exception as exc:  # an AirSim error goes back to the client
                        reply = [1, msgid, f"{type(exc).__name__}: {exc}", None]
                self.request.sendall(_pack(reply))


class Server(socketserver.ThreadingTCPServer):
    """The RPC server on 127.0.0.1 (a free port) in a daemon thread; ``with Server(api) as s``."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, api: FakeAirSim, port: int = 0) -> None:
        super().__init__(("127.0.0.1", port), _Handler)
        self.api = api
        self.port = self.server_address[1]
        self.thread = threading.Thread(target=self.serve_forever, daemon=True)

    def __enter__(self) -> Server:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()
        self.server_close()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
