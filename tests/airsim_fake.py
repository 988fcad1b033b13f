"""A local AirSim for the tests: a real msgpack-RPC socket server that answers the AirSim methods the
adapter uses, over a hand-built landsite world, as Cosys-AirSim or as Microsoft AirSim 1.8 does.

The server speaks the wire protocol itself (plain ``socket`` + ``msgpack``: requests
``[0, id, method, params]``, responses ``[1, id, error, result]``), so the real ``cosysairsim`` client
talks to it over TCP. It is as strict as the C++ servers (rpclib over msgpack-c), per flavour
(:data:`SIGNATURES`, read from both servers' ``RpcLibServerBase`` / ``MultirotorRpcLibServer``):

* rpclib refuses a call with another number of arguments than the function binds ("Function 'X'
  was called with an invalid number of arguments. Expected: N, got: M"), and one it does not know;
  Microsoft AirSim 1.8 binds a third argument, ``external`` (bool), to ``simGetImages`` and
  ``simGetCameraInfo``; Cosys-AirSim binds two;
* msgpack-c converts each argument to its C++ type or throws ``std::bad_cast``: a ``bool`` takes only
  a msgpack boolean, an ``int`` (and an enum) only an integer, a ``float`` an integer or a float, a
  ``std::string`` a str or bin; a struct (MSGPACK_DEFINE_MAP) a map with str keys, its known fields
  converted and the others ignored;
* each image of a ``simGetImages`` answer is stamped after its own readback
  (:attr:`FakeAirSim.readback_ns` apart); the bytes of an uncompressed image are R, G, B on
  Cosys-AirSim and B, G, R on Microsoft AirSim; a segmentation id's colour is Cosys-AirSim's
  instance colour map (the one its client ships) or Microsoft AirSim's 256-entry palette;
  ``getServerVersion`` answers 4 (Cosys-AirSim) or 1 (Microsoft); the answers' structs carry exactly
  the fields each server's adaptors define (Cosys-AirSim's add ``annotation_name``).

Answers are built from the installed ``cosysairsim`` types (``MultirotorState``, ``Pose`` ...) where
both servers agree. The world behind it flies with landsite's flight model (exact navigation) and
renders with landsite's renderer at the true pose.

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
from pathlib import Path

import cosysairsim as airsim
import msgpack
import numpy as np

from landsite.app.fly import fan_out
from landsite.config import load_config, replace
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, label_id
from landsite.mission.events import Ready
from landsite.mission.run import Mission
from landsite.sensing.camera import BodyPose, Intrinsics, Mount, camera_to_world
from landsite.sensing.ground import frame_heights
from landsite.sim.embedded import EmbeddedSimulator
from landsite.sim.recording import Recorder
from landsite.world.city import City
from landsite.world.flight import FlightModel
from landsite.world.render import Renderer

TEX = 0.25
#: The plaza mission's configuration (exact navigation, the destination on the plaza's corner).
BASE = {"flight": {"navigation_noise": False}, "mission": {"destination_x": 22.0, "destination_y": 42.0}}
#: Where the NED origin (the vehicle's start) lies in landsite's world (m).
ORIGIN = (20.0, 40.0, 0.0)
#: Depth AirSim reports where nothing was hit (beyond any airsim.max_depth of the tests).
NO_HIT = 65504.0
#: AirSim's clock at reset (ns), so that the adapter must subtract it.
CLOCK0_NS = 7_000_000_000
#: Microsoft AirSim 1.8's segmentation palette as landsite ships it (R G B per object id).
MICROSOFT_PALETTE = Path(__file__).resolve().parents[1] / "src" / "landsite" / "data" / \
    "airsim_microsoft_palette.txt"

# msgpack-c's conversions of the C++ argument types (see the module docstring)
B, I, F, S = "bool", "int", "float", "str"
_REQUEST = {"camera_name": S, "image_type": I, "pixels_as_float": B, "compress": B}
_YAW_MODE = ("map", {"is_rate": B, "yaw_or_rate": F})
_COMMON = {"ping": (), "getServerVersion": (), "reset": (), "enableApiControl": (B, S), "armDisarm": (B, S),
           "simSetSegmentationObjectID": (S, I, B), "simGetCollisionInfo": (S,), "simGetVehiclePose": (S,),
           "takeoff": (F, S), "land": (F, S), "hover": (S,), "getMultirotorState": (S,),
           "moveToPosition": (F, F, F, F, F, I, _YAW_MODE, F, F, S)}
#: The argument types of every method each server binds (those the adapter may call).
SIGNATURES = {
    "cosys": {**_COMMON, "simGetCameraInfo": (S, S),
              "simGetImages": (("array", ("map", {**_REQUEST, "annotation_name": S})), S)},
    "microsoft": {**_COMMON, "simGetCameraInfo": (S, S, B),
                  "simGetImages": (("array", ("map", _REQUEST)), S, B)},
}
#: ``getServerVersion`` of each server.
VERSIONS = {"cosys": 4, "microsoft": 1}
#: The fields of an ImageResponse each server sends.
_RESPONSE_FIELDS = ("image_data_uint8", "image_data_float", "camera_position", "camera_name",
                    "camera_orientation", "time_stamp", "message", "pixels_as_float", "compress", "width",
                    "height", "image_type")
RESPONSE_FIELDS = {"cosys": (*_RESPONSE_FIELDS, "annotation_name"), "microsoft": _RESPONSE_FIELDS}


def converts(value, spec) -> bool:
    """Whether msgpack-c converts the unpacked ``value`` to the C++ type ``spec`` (see SIGNATURES)."""
    if spec == B:
        return isinstance(value, bool)
    if spec == I:
        return isinstance(value, int) and not isinstance(value, bool)
    if spec == F:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if spec == S:
        return isinstance(value, str | bytes)
    kind, inner = spec
    if kind == "array":
        return isinstance(value, list) and all(converts(v, inner) for v in value)
    return isinstance(value, dict) and all(isinstance(k, str) for k in value) and all(
        converts(value[k], t) for k, t in inner.items() if k in value)


def palette(flavour: str) -> np.ndarray:
    """(256, 3) uint8 R, G, B of segmentation object ids 0..255 on ``flavour``'s server."""
    if flavour == "cosys":
        return airsim.MultirotorClient.simGetSegmentationColorMap()[:256].astype(np.uint8)
    return np.loadtxt(MICROSOFT_PALETTE, dtype=np.uint8, comments="#")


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


class ColourSegmenter:
    """A deterministic sensor of :func:`plaza_world` from the frame alone: tall -> building, bright ->
    plaza, else road."""

    def segment(self, frame):
        h = np.nan_to_num(frame_heights(frame), nan=0.0)
        bright = frame.rgb.mean(axis=2) > 140
        lab = np.where(h > 2.0, label_id("building"), np.where(bright, label_id("plaza"), label_id("road")))
        p = np.full((NUM_CLASSES, *lab.shape), 0.01 / (NUM_CLASSES - 1), np.float32)
        np.put_along_axis(p, lab[None], 0.99, axis=0)
        return p


def fly_plaza(path, *listeners):
    """Fly the plaza mission in the embedded simulator with :class:`ColourSegmenter`, recorded into
    ``path`` (a new recording), each of ``listeners`` hearing its progress too; (mission, record)."""
    cfg = load_config(overrides=BASE)
    sim = EmbeddedSimulator(cfg, 0, city=plaza_world())
    recorder = Recorder(path, cfg, seed=0, sensor="colour")
    progress = fan_out(recorder, *listeners)
    progress(Ready(sim))
    mission = Mission(cfg, sim, ColourSegmenter(), seed=0, sensor="colour", progress=progress)
    record = mission.run()
    for listener in (recorder, *listeners):
        listener.close()
    return mission, record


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
    """The AirSim API methods the adapter calls, over ``city`` (one multirotor, one camera), as the
    ``flavour`` server ("cosys" or "microsoft") answers them.

    ``width`` x ``height`` px and ``fov_deg`` play settings.json's CaptureSettings; ``calls`` counts
    the methods called; ``readback_ns`` is the time between the readbacks (and so the timestamps) of
    the images of one ``simGetImages``. Faults for the tests: ``die_after_images`` (the server stops
    answering after that many simGetImages), ``slow`` (method -> seconds to wait before answering),
    ``short_scene`` (a Scene image with bytes missing), ``torn`` (the drone moves 0.2 m between the
    scene's readback and the next image's), ``refuse`` (commands answered false: not completed).
    """

    def __init__(self, city: City, cfg, *, flavour: str = "cosys", width: int = 640, height: int = 480,
                 fov_deg: float = 90.0, camera: str = "bottom_center") -> None:
        self.city, self.camera, self.flavour = city, camera, flavour
        self.signatures = SIGNATURES[flavour]
        self.colours = palette(flavour)
        self.readback_ns = 1_000_000
        self.refuse: set[str] = set()
        self.cfg = replace(cfg, flight={"navigation_noise": False})
        self.k = Intrinsics.from_hfov(width, height, math.radians(fov_deg))
        self.fov_deg = fov_deg
        self.renderer = Renderer(city, self.cfg.render)
        # the renderer's first frame compiles it: before the server answers (AirSim renders at once)
        self.renderer.render_with_coverage(camera_to_world(BodyPose(50.0, 50.0, 50.0, 0.0), Mount()),
                                           Intrinsics.from_hfov(8, 6, 1.0), np.random.default_rng(0))
        self.calls: dict[str, int] = {}
        self.segmentation_ids: dict[str, int] = {}
        self.die_after_images: int | None = None
        self.slow: dict[str, float] = {}
        self.short_scene = self.torn = False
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

    def getServerVersion(self):
        return VERSIONS[self.flavour]

    def reset(self):
        self.flight = None
        self.collision = None
        self.rng = np.random.default_rng(0)
        self.armed = self.api = False

    def enableApiControl(self, enabled, vehicle):
        self.api = bool(enabled)

    def armDisarm(self, arm, vehicle):
        self.armed = bool(arm) and "armDisarm" not in self.refuse
        return self.armed

    def simSetSegmentationObjectID(self, mesh, object_id, is_regex):
        self.segmentation_ids[mesh] = int(object_id)
        return mesh != "NoSuchMesh.*"

    def simGetCameraInfo(self, camera, vehicle, external=False):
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
        if "moveToPosition" in self.refuse:
            return False  # AirSim gave up at the command's timeout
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

    def simGetImages(self, requests, vehicle, external=False):
        t_true = camera_to_world(self.flight.true_pose(), Mount())
        rgb, depth, cov = self.renderer.render_with_coverage(t_true, self.k, self.rng)
        x, y, z = self.flight.true_position
        order = slice(None) if self.flavour == "cosys" else slice(None, None, -1)  # R, G, B or B, G, R
        out = []
        for n, req in enumerate(requests):
            if req["camera_name"] != self.camera:
                raise RuntimeError(f"no camera {req['camera_name']!r}")
            kind = req["image_type"]
            r = {"image_data_uint8": b"", "image_data_float": [], "camera_name": req["camera_name"],
                 "message": "", "pixels_as_float": bool(req["pixels_as_float"]), "compress": False,
                 "width": self.k.width, "height": self.k.height, "image_type": kind, "annotation_name": ""}
            if kind == airsim.ImageType.DepthPlanar:
                r["image_data_float"] = np.nan_to_num(depth, nan=NO_HIT).ravel().tolist()
            elif kind == airsim.ImageType.Scene:
                r["image_data_uint8"] = rgb[..., order].tobytes()
                if self.short_scene:
                    r["image_data_uint8"] = r["image_data_uint8"][:-3]
            elif kind == airsim.ImageType.Segmentation:  # the meshes' ids are their label ids
                r["image_data_uint8"] = self.colours[cov.argmax(axis=0)][..., order].tobytes()
            else:
                raise RuntimeError(f"image type {kind} is not served")
            moved = 0.2 if self.torn and n > 0 else 0.0
            r["camera_position"] = vector(ned([x + moved, y, z])).to_msgpack()
            r["camera_orientation"] = quaternion(self.psi(), -math.pi / 2, 0.0).to_msgpack()
            r["time_stamp"] = self.clock_ns() + n * self.readback_ns  # stamped after its own readback
            out.append({k: r[k] for k in RESPONSE_FIELDS[self.flavour]})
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
                    reply = [1, msgid, *dispatch(api, method, params)]
                self.request.sendall(_pack(reply))


def dispatch(api: FakeAirSim, method: str, params: list) -> tuple:
    """(error, result) of one call, as rpclib's dispatcher answers it (see the module docstring)."""
    types = api.signatures.get(method)
    if types is None:
        return f"rpclib: server could not find function '{method}' with argument count {len(params)}.", None
    if len(params) != len(types):
        return (f"rpclib: client error C0002: Function '{method}' was called with an invalid number of "
                f"arguments. Expected: {len(types)}, got: {len(params)}"), None
    failed = "std::bad_cast" if not all(converts(v, t) for v, t in zip(params, types, strict=True)) else None
    try:
        if failed is None:
            return None, getattr(api, method)(*params)
    except Exception as exc:  # an AirSim error goes back to the client
        failed = str(exc)
    return (f"rpclib: function '{method}' (called with {len(params)} arg(s)) threw an exception. The "
            f"exception contained this information: {failed}."), None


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
