"""The AirSim adapter: a Cosys-AirSim (or Microsoft AirSim) multirotor behind landsite's Simulator.

:class:`AirSimSimulator` talks to a running AirSim over its msgpack-RPC API with the ``cosysairsim``
client (``pip install 'landsite[airsim]'``; this is the only module that imports it). Every NED
position, attitude quaternion and camera axis AirSim reports is converted by
:mod:`landsite.sim.ned`, so a Frame from AirSim follows ``docs/conventions.md`` exactly as one from
the embedded city does.

* The area, its grid and the prior map come from the operator's rasters (``airsim.prior_labels``,
  ``airsim.prior_heights``); AirSim's NED origin (the vehicle's start) lies at ``airsim.origin_*``.
* ``reset(seed)`` resets AirSim, arms, takes off and climbs to ``flight.start_altitude`` (then flies
  to ``flight.start_x``, ``start_y`` when they are set); the mission clock starts there. AirSim has
  no randomness landsite can seed: ``seed`` only names the mission.
* ``fly_to`` is ``moveToPosition`` at the flight section's speed limits; time and position come from
  AirSim's own clock and state estimate, the path length is the straight leg flown, the energy the
  flight section's power model over that leg (AirSim reports none), and a collision is AirSim's
  collision report.
* ``capture`` hovers (``hoverAsync``), then asks for one uncompressed Scene image and one float
  DepthPlanar image of ``airsim.camera`` in one call. AirSim stamps each image after its own
  readback, so their timestamps may differ by up to ``airsim.capture_skew_s`` (one physics step), but
  their camera poses must be identical; depths at or beyond ``airsim.max_depth`` are no hit (NaN).
  The Frame's transform is the camera pose AirSim reports with the images; its body pose is the
  state estimate.
* Two servers speak this API, and differ where it matters (:class:`ServerFlavour`): Cosys-AirSim
  writes an uncompressed image's bytes as R, G, B and colours segmentation ids with its instance
  colour map; Microsoft AirSim 1.8 writes B, G, R, colours them with its own 256-entry palette, and
  binds a third argument, ``external``, to ``simGetImages`` and ``simGetCameraInfo``. ``airsim.server``
  names the server, or (``auto``) ``getServerVersion`` tells them apart.
* Truth exists only with ``airsim.segmentation``: a ``[labels]`` table of mesh names (``reset`` then
  sets the meshes' segmentation ids to label ids) or an ``[ids]`` table of the world's own ids; each
  capture then also asks for the Segmentation image, whose colours ``truth(frame)`` turns back into
  labels. Without it ``truth`` returns None.
* A flight command (takeoff, a leg, hover, land) may take ``airsim.timeout_s``: AirSim gets it as the
  command's timeout and answers false when the command did not complete, which is a
  :class:`~landsite.errors.SimulatorError`, as is AirSim refusing a call. No answer within
  ``airsim.rpc_timeout_s`` (beyond a command's own timeout), or a lost connection, raises
  :class:`~landsite.errors.ConnectionLostError` (the mission stops with its state saved).
  ``touchdown_truth``, ``cells_truth`` and ``square_truth`` always return None: AirSim cannot judge
  a footprint.

The image size and field of view are landsite's ``camera`` section; AirSim's settings.json must
agree (``CameraDefaults.CaptureSettings`` Width, Height, FOV_Degrees), which the adapter checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landsite.config import CONFIG_LIMIT, Config
from landsite.errors import (
    ConfigError,
    ConnectionLostError,
    FileFormatError,
    GeometryError,
    InputError,
    SimulatorError,
    require,
)
from landsite.inputs import parse_toml, read_text
from landsite.labels import NUM_CLASSES, label_id
from landsite.mission.simulator import FlightReport, TouchdownReport
from landsite.prior import PriorMap, read_prior_map
from landsite.sensing.camera import Frame, Intrinsics
from landsite.sim.ned import NedFrame, yaw_to_ned
from landsite.validate import finite_vector
from landsite.world.flight import power

airsim = require("cosysairsim", "airsim")
msgpackrpc = require("msgpackrpc", "airsim")

#: AirSim's image types (its ImageType enum) that a capture asks for.
SCENE, DEPTH_PLANAR, SEGMENTATION = (airsim.ImageType.Scene, airsim.ImageType.DepthPlanar,
                                     airsim.ImageType.Segmentation)
_NS = 1e-9  # AirSim timestamps are nanoseconds
#: Microsoft AirSim 1.8's segmentation palette (R G B of object ids 0..255), shipped with landsite.
MICROSOFT_PALETTE = Path(__file__).resolve().parents[1] / "data" / "airsim_microsoft_palette.txt"


@dataclass(frozen=True)
class ServerFlavour:
    """What differs between the AirSim servers landsite talks to.

    Attributes
    ----------
    name : str, ``airsim.server``'s value ("cosys", "microsoft")
    title : str, the server's name in messages
    rgb : bool, an uncompressed 8-bit image's bytes are R, G, B (else B, G, R)
    external : bool, ``simGetImages`` and ``simGetCameraInfo`` take a third argument, ``external``
        (False: the vehicle's own camera)
    """

    name: str
    title: str
    rgb: bool
    external: bool

    def palette(self) -> np.ndarray:
        """(256, 3) uint8: the R, G, B colour of each segmentation object id 0..255."""
        if self.name == "cosys":  # Cosys-AirSim's instance colour map, shipped with its client
            return np.asarray(airsim.MultirotorClient.simGetSegmentationColorMap()[:256], dtype=np.uint8)
        return np.loadtxt(MICROSOFT_PALETTE, dtype=np.uint8, comments="#").reshape(256, 3)


#: The servers by ``airsim.server`` name.
FLAVOURS = {"cosys": ServerFlavour("cosys", "Cosys-AirSim", rgb=True, external=False),
            "microsoft": ServerFlavour("microsoft", "Microsoft AirSim", rgb=False, external=True)}


def flavour_of_version(version) -> ServerFlavour | None:
    """The server flavour that answers ``getServerVersion`` with ``version`` (Microsoft AirSim: 1,
    Cosys-AirSim: 2 and above), or None for an answer that is neither."""
    if isinstance(version, bool) or not isinstance(version, int):
        return None
    return FLAVOURS["microsoft"] if version == 1 else FLAVOURS["cosys"] if version >= 2 else None


def load_prior(cfg: Config) -> PriorMap:
    """The operator's prior map of an AirSim area from ``airsim.prior_labels`` (and ``prior_heights``),
    on cells of ``grid.cell_size`` (:func:`landsite.prior.read_prior_map`).

    Raises :class:`ConfigError` when no label raster is configured or the rasters do not make a prior
    map of ``grid.cell_size`` cells, and the errors of :func:`landsite.prior.read_raster` for
    unreadable files.
    """
    ac = cfg.airsim
    if ac.prior_labels is None:
        raise ConfigError("airsim.prior_labels is unset: an AirSim flight needs the operator's label "
                          "raster of the area (GeoTIFF or .npy)")
    try:
        return read_prior_map(ac.prior_labels, ac.prior_heights, cell_size=cfg.grid.cell_size)
    except InputError as exc:
        raise ConfigError(f"airsim.prior_labels / prior_heights: {exc}") from None


def settings(cfg: Config) -> dict:
    """An AirSim ``settings.json`` (as a dict) for landsite's nadir camera: a SimpleFlight multirotor
    (``airsim.vehicle``, "Drone" if unset) whose ``airsim.camera`` looks straight down (pitch -90 deg)
    with the ``camera`` section's size and field of view for the Scene, DepthPlanar and Segmentation
    image types."""
    cam, ac = cfg.camera, cfg.airsim
    capture = [{"ImageType": t, "Width": cam.width, "Height": cam.height, "FOV_Degrees": cam.hfov_deg}
               for t in (SCENE, DEPTH_PLANAR, SEGMENTATION)]
    camera = {"CaptureSettings": capture, "X": 0.0, "Y": 0.0, "Z": 0.0, "Pitch": -90.0, "Roll": 0.0,
              "Yaw": 0.0}
    return {"SettingsVersion": 2.0, "SimMode": "Multirotor", "CameraDefaults": {"CaptureSettings": capture},
            "Vehicles": {ac.vehicle or "Drone": {"VehicleType": "SimpleFlight", "AutoCreate": True,
                                                 "Cameras": {ac.camera: camera}}}}


@dataclass(frozen=True)
class SegmentationMapping:
    """How AirSim's segmentation becomes landsite labels (``airsim.segmentation``).

    Attributes
    ----------
    patterns : tuple of (str, int)
        ``[labels]``: (mesh-name regex, label id), in file order; ``reset`` sets every mesh to void,
        then each pattern's meshes to its label id, so that segmentation ids are label ids.
    label_of_id : (256,) int16
        Label id of each segmentation id (object ids 0..255), -1 where unknown.
    """

    patterns: tuple[tuple[str, int], ...]
    label_of_id: np.ndarray


def load_segmentation_mapping(path: str | Path) -> SegmentationMapping:
    """The segmentation mapping of a TOML file: a ``[labels]`` table ("mesh-name regex" = "label
    name", set at every reset) or an ``[ids]`` table ("segmentation id" = "label name", for a world
    whose meshes already carry ids).

    Raises :class:`ConfigError` for a missing or malformed file, an unknown label name or an id
    outside 0..255.
    """
    path = Path(path)
    try:
        data = parse_toml(read_text(path, "airsim.segmentation file", CONFIG_LIMIT),
                          f"airsim.segmentation file {str(path)!r}")
    except FileFormatError as exc:
        raise ConfigError(str(exc)) from None
    tables = {k: data[k] for k in ("labels", "ids") if k in data}
    if len(tables) != 1 or not isinstance(next(iter(tables.values())), dict) or not any(tables.values()):
        raise ConfigError(f"airsim.segmentation file {str(path)!r} needs one [labels] table of "
                          '"mesh-name regex" = "label name" lines, or one [ids] table of "segmentation id" '
                          '= "label name" lines')
    (kind, table), = tables.items()
    pairs = []
    for key, name in table.items():
        try:
            lid = label_id(name)
        except InputError as exc:
            raise ConfigError(f"airsim.segmentation file {str(path)!r}, {key!r}: {exc}") from None
        if kind == "ids" and not (key.isdigit() and int(key) <= 255):
            raise ConfigError(f"airsim.segmentation file {str(path)!r}: segmentation id {key!r} is not an "
                              "integer in 0..255")
        pairs.append((key, lid))
    label_of_id = np.full(256, -1, np.int16)
    if kind == "labels":
        label_of_id[:NUM_CLASSES] = np.arange(NUM_CLASSES)
        return SegmentationMapping(tuple(pairs), label_of_id)
    for key, lid in pairs:
        label_of_id[int(key)] = lid
    return SegmentationMapping((), label_of_id)


@dataclass(frozen=True)
class _Capture:
    """Private record of one capture with truth: its labels and what identifies the frame."""

    timestamp: float
    t_wc: np.ndarray
    labels: np.ndarray


class AirSimSimulator:
    """A multirotor in a running AirSim (see the module docstring).

    Parameters
    ----------
    cfg : Config
        ``airsim`` (server, vehicle, camera, prior rasters, origin, depth range, segmentation),
        ``camera``, ``grid`` and ``flight`` are used.
    seed : int
        The first mission's seed (``reset(seed)`` is called: the drone takes off).

    Attributes
    ----------
    grid : Grid, the prior rasters' grid
    intrinsics : Intrinsics, of the ``camera`` section (checked against AirSim's field of view)
    ned : NedFrame, AirSim's NED origin in landsite's world
    address : str, ``host:port`` of the server
    flavour : ServerFlavour, the server's (``airsim.server``, or found from its version)
    """

    def __init__(self, cfg: Config, seed: int = 0) -> None:
        if not isinstance(cfg, Config):
            raise InputError(f"cfg must be a landsite Config, got {type(cfg).__name__}")
        self.cfg = cfg
        ac = cfg.airsim
        self.address = f"{ac.host}:{ac.port}"
        self._prior = load_prior(cfg)
        self.grid = self._prior.grid
        cx, cy = self.grid.x0 + self.grid.width / 2, self.grid.y0 + self.grid.height / 2
        self.ned = NedFrame((cx if ac.origin_x is None else ac.origin_x,
                             cy if ac.origin_y is None else ac.origin_y, ac.origin_z))
        self._mapping = None if ac.segmentation is None else load_segmentation_mapping(ac.segmentation)
        cam = cfg.camera
        self.intrinsics = Intrinsics.from_hfov(cam.width, cam.height, math.radians(cam.hfov_deg))
        # calls answer within rpc_timeout_s; a flight command's answer comes when it has flown
        self._client = airsim.MultirotorClient(ac.host, ac.port, timeout_value=ac.rpc_timeout_s)
        self._commands = airsim.MultirotorClient(ac.host, ac.port,
                                                 timeout_value=ac.timeout_s + ac.rpc_timeout_s)
        if not self._call("ping", self._client.ping):
            raise SimulatorError(f"AirSim at {self.address} did not answer ping")
        self.flavour = self._flavour(self._call("getServerVersion", self._client.getServerVersion))
        info = airsim.CameraInfo.from_msgpack(self._rpc("simGetCameraInfo", ac.camera, ac.vehicle))
        fov = float(info.fov)
        if abs(fov - cam.hfov_deg) > 0.01:
            raise SimulatorError(f"AirSim camera {ac.camera!r} has a {fov:g} deg field of view, "
                                 f"camera.hfov_deg is {cam.hfov_deg:g} deg: set FOV_Degrees in "
                                 "settings.json (CameraDefaults.CaptureSettings) or camera.hfov_deg")
        if self._mapping is not None:  # segmentation colour (24-bit code) of each object id, sorted
            codes = _colour_codes(self.flavour.palette())
            self._id_of = np.argsort(codes, kind="stable")
            self._codes = codes[self._id_of]
        self.reset(seed)

    def _flavour(self, version) -> ServerFlavour:
        """The server flavour: ``airsim.server``, checked against the server's ``version``, or found
        from it (``auto``). Raises :class:`ConfigError` when they disagree or cannot tell."""
        name = self.cfg.airsim.server
        found = flavour_of_version(version)
        if name == "auto":
            if found is None:
                raise ConfigError(f"AirSim at {self.address} answers getServerVersion with {version!r}, "
                                  "neither Cosys-AirSim's nor Microsoft AirSim's: set airsim.server to "
                                  "'cosys' or 'microsoft'")
            return found
        if found is not None and found.name != name:
            raise ConfigError(f"airsim.server is {name!r} but AirSim at {self.address} reports server "
                              f"version {version!r}, {found.title}'s: set airsim.server = "
                              f"{found.name!r} (or 'auto')")
        return FLAVOURS[name]

    # -- plumbing ------------------------------------------------------------------------------

    def _call(self, what: str, fn, *args):
        """``fn(*args)`` (a client call). AirSim refusing the call is a :class:`SimulatorError`; no
        answer in time (``airsim.rpc_timeout_s``, after a flight command's ``airsim.timeout_s``), a
        refused or lost connection a :class:`ConnectionLostError`."""
        try:
            return fn(*args)
        except (msgpackrpc.error.TimeoutError, msgpackrpc.error.TransportError, OSError) as exc:
            raise ConnectionLostError(f"AirSim at {self.address} did not answer {what} "
                                      f"({type(exc).__name__}: {exc})") from None
        except msgpackrpc.error.RPCError as exc:
            raise SimulatorError(f"AirSim at {self.address}: {what} failed: {exc}") from None

    def _rpc(self, method: str, camera_or_requests, vehicle: str):
        """A call of ``simGetImages`` / ``simGetCameraInfo`` with the arguments this server binds
        (Microsoft's third, ``external``: False, the vehicle's own camera); its raw answer."""
        extra = (False,) if self.flavour.external else ()
        return self._call(method, self._client.client.call, method, camera_or_requests, vehicle, *extra)

    def _command(self, what: str, fn, *args) -> None:
        """Run a flight command of the commands' client (``fn(*args)`` returns its future) and wait for
        it to finish; AirSim answering false (not completed within its timeout) is an error."""
        if not self._call(what, lambda: fn(*args).get()):
            raise SimulatorError(f"AirSim at {self.address}: {what} did not complete (it answered false; "
                                 f"airsim.timeout_s is {self.cfg.airsim.timeout_s:g} s)")

    def _state(self):
        """AirSim's multirotor state, and the navigation position (ENU, m) of its state estimate."""
        st = self._call("getMultirotorState", self._client.getMultirotorState, self.cfg.airsim.vehicle)
        k = st.kinematics_estimated
        return st, self.ned.to_enu(_vector(k.position))

    def _clock(self, stamp_ns) -> float:
        return (int(stamp_ns) - self._t0) * _NS

    def _require_flying(self) -> None:
        if self._crashed:
            raise SimulatorError("the drone has crashed; reset the simulator")
        if self._landed:
            raise SimulatorError("the drone has landed; reset the simulator")

    def _move(self, target_enu: np.ndarray, yaw: float | None) -> None:
        """moveToPosition to ``target_enu`` within the flight section's speed limits, then wait."""
        fc, ac = self.cfg.flight, self.cfg.airsim
        d = target_enu - self._position
        dh, dv = float(np.hypot(d[0], d[1])), abs(float(d[2]))
        length = math.hypot(dh, dv)
        speed = fc.max_horizontal_speed if length == 0 else min(
            fc.max_horizontal_speed * length / dh if dh > 0 else math.inf,
            fc.max_vertical_speed * length / dv if dv > 0 else math.inf)
        mode = (airsim.YawMode(True, 0.0) if yaw is None
                else airsim.YawMode(False, math.degrees(yaw_to_ned(yaw))))
        n, e, down = (float(v) for v in self.ned.to_ned(target_enu))
        self._command(f"moveToPosition({n:.2f}, {e:.2f}, {down:.2f})", self._commands.moveToPositionAsync,
                      n, e, down, speed, ac.timeout_s, airsim.DrivetrainType.MaxDegreeOfFreedom, mode, -1, 1,
                      ac.vehicle)

    def _new_collision(self):
        """AirSim's collision report if the drone hit something since the last check, else None."""
        info = self._call("simGetCollisionInfo", self._client.simGetCollisionInfo, self.cfg.airsim.vehicle)
        stamp = int(info.time_stamp)
        if not info.has_collided or stamp <= self._collision_stamp:
            return None
        self._collision_stamp = stamp
        return tuple(float(v) for v in self.ned.to_enu(_vector(info.impact_point)))

    # -- state ---------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Mission clock (s) since the last reset (AirSim's clock)."""
        return self._time

    @property
    def position(self) -> np.ndarray:
        """(3,) the navigation's position (m, ENU): AirSim's state estimate."""
        return self._position.copy()

    @property
    def odometry(self) -> tuple[float, float, float]:
        """(flight time s, path length m, energy J) since the last reset."""
        return self._time, self._distance, self._energy

    def prior_map(self) -> PriorMap:
        """The operator's prior map (``airsim.prior_labels``, ``prior_heights``) on :attr:`grid`."""
        return self._prior

    # -- the protocol --------------------------------------------------------------------------

    def reset(self, seed: int) -> None:
        """Reset AirSim, arm, take off and climb to ``flight.start_altitude``; the clock starts at 0."""
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise InputError(f"seed must be an integer, got {seed!r}")
        self.seed = int(seed)
        c, ac, fc = self._client, self.cfg.airsim, self.cfg.flight
        self._call("reset", c.reset)
        self._call("enableApiControl", c.enableApiControl, True, ac.vehicle)
        if not self._call("armDisarm", c.armDisarm, True, ac.vehicle):
            raise SimulatorError(f"AirSim at {self.address} refused to arm the vehicle")
        if self._mapping is not None and self._mapping.patterns:
            self._call("simSetSegmentationObjectID", c.simSetSegmentationObjectID, ".*", label_id("void"),
                       True)
            for pattern, lid in self._mapping.patterns:
                if not self._call("simSetSegmentationObjectID", c.simSetSegmentationObjectID, pattern,
                                  lid, True):
                    raise SimulatorError(f"airsim.segmentation: no mesh of the AirSim world matches "
                                         f"{pattern!r}")
        self._command("takeoff", self._commands.takeoffAsync, ac.timeout_s, ac.vehicle)
        self._landed = self._crashed = False
        _, self._position = self._state()
        origin = np.asarray(self.ned.origin)
        start = [origin[0], origin[1], fc.start_altitude]
        self._move(np.array(start), None)
        _, self._position = self._state()
        if fc.start_x is not None or fc.start_y is not None:
            start[:2] = [origin[0] if fc.start_x is None else fc.start_x,
                         origin[1] if fc.start_y is None else fc.start_y]
            self._move(np.array(start), None)
        st, self._position = self._state()
        self._t0 = int(st.timestamp)
        self._time = self._distance = self._energy = 0.0
        self._collision_stamp = int(self._call("simGetCollisionInfo", c.simGetCollisionInfo,
                                               ac.vehicle).time_stamp)
        self._next_id = 0
        self._records: dict[int, _Capture] = {}

    def _leg(self, target: np.ndarray, yaw: float | None) -> FlightReport:
        p0, t0 = self._position, self._time
        self._move(target, yaw)
        st, self._position = self._state()
        self._time = max(self._time, self._clock(st.timestamp))
        hit = self._new_collision()
        if hit is not None:
            self._crashed = True
        dt = self._time - t0
        d = self._position - p0
        dist = float(np.linalg.norm(d))
        energy = float(power(math.hypot(d[0], d[1]) / dt, d[2] / dt, self.cfg.flight) * dt) if dt > 0 else 0.0
        self._distance += dist
        self._energy += energy
        return FlightReport(time=dt, distance=dist, energy=energy, collision=hit is not None,
                            collision_at=hit, timestamp=self._time,
                            position=tuple(float(v) for v in self._position))

    def fly_to(self, position, yaw: float | None = None) -> FlightReport:
        """Fly straight to ``position`` (3,) m (ENU), turning to ``yaw`` rad (None keeps the heading).

        Raises :class:`GeometryError` for a target at or below the ground (z <= 0), and
        :class:`SimulatorError` after a landing or a collision, or when AirSim fails.
        """
        p = finite_vector("fly_to position", position, 3)
        if p[2] <= 0:
            raise GeometryError(f"fly_to target {p.tolist()} is at or below the ground (z <= 0 m)")
        self._require_flying()
        return self._leg(p, yaw)

    def capture(self) -> Frame:
        """Hover, then one RGB-D capture of ``airsim.camera`` at the current pose (and its segmentation
        if mapped). Raises :class:`SimulatorError` for images of the wrong size, a torn capture
        (images of different times or poses) or a collision while hovering."""
        self._require_flying()
        ac, k = self.cfg.airsim, self.intrinsics
        self._command("hover", self._commands.hoverAsync, ac.vehicle)
        hit = self._new_collision()
        if hit is not None:
            self._crashed = True
            raise SimulatorError(f"collision while hovering for a capture at {list(hit)}")
        requests = [airsim.ImageRequest(ac.camera, SCENE, False, False),
                    airsim.ImageRequest(ac.camera, DEPTH_PLANAR, True, False)]
        if self._mapping is not None:
            requests.append(airsim.ImageRequest(ac.camera, SEGMENTATION, False, False))
        responses = [airsim.ImageResponse.from_msgpack(r) for r in self._rpc("simGetImages", requests,
                                                                            ac.vehicle)]
        if len(responses) != len(requests):
            raise SimulatorError(f"AirSim answered {len(responses)} images to {len(requests)} requests")
        for r in responses:
            if (int(r.width), int(r.height)) != (k.width, k.height):
                raise SimulatorError(f"AirSim camera {ac.camera!r} gives {r.width} x {r.height} px images, "
                                     f"the camera section {k.width} x {k.height}: set Width and Height in "
                                     "settings.json (CameraDefaults.CaptureSettings) or camera.width/height")
        scene, depth_r = responses[0], responses[1]
        stamps = [int(r.time_stamp) for r in responses]
        for r in responses[1:]:
            same_pose = (np.allclose(_vector(r.camera_position), _vector(scene.camera_position), atol=1e-6)
                         and np.allclose(_quaternion(r.camera_orientation),
                                         _quaternion(scene.camera_orientation), atol=1e-6))
            if not same_pose:
                raise SimulatorError(f"AirSim's images of one capture differ in camera pose (position "
                                     f"{_vector(r.camera_position).tolist()} against "
                                     f"{_vector(scene.camera_position).tolist()}): not one capture")
        skew = (max(stamps) - min(stamps)) * _NS
        if skew > ac.capture_skew_s:
            raise SimulatorError(f"AirSim's images of one capture are {skew * 1e3:.3f} ms apart (timestamps "
                                 f"{stamps} ns), more than airsim.capture_skew_s = "
                                 f"{ac.capture_skew_s * 1e3:g} ms: not one capture")
        rgb = self._rgb_image(scene)
        depth = np.asarray(depth_r.image_data_float, dtype=np.float32)
        if depth.size != k.width * k.height:
            raise SimulatorError(f"AirSim depth image has {depth.size} values, expected {k.width * k.height}")
        depth = depth.reshape(k.height, k.width)
        depth[~np.isfinite(depth) | (depth <= 0) | (depth >= ac.max_depth)] = np.nan
        t_wc = self.ned.camera_to_world(_vector(scene.camera_position), _quaternion(scene.camera_orientation))
        st, self._position = self._state()
        kin = st.kinematics_estimated
        pose = self.ned.body_pose(_vector(kin.position), _quaternion(kin.orientation))
        self._time = max(self._time, self._clock(max(stamps)), self._clock(st.timestamp))
        frame = Frame(rgb=rgb, depth=depth, t_world_camera=t_wc, intrinsics=k, timestamp=self._time,
                      altitude=float(t_wc[2, 3]), pose=pose, frame_id=self._next_id)
        if self._mapping is not None:
            self._records[self._next_id] = _Capture(self._time, frame.t_world_camera.copy(),
                                                    self._labels(responses[2], depth))
        self._next_id += 1
        return frame

    def _labels(self, response, depth: np.ndarray) -> np.ndarray:
        """(H, W) uint8 label ids of a Segmentation image (void where nothing was hit)."""
        rgb = self._rgb_image(response)
        code = _colour_codes(rgb)
        pos = np.clip(np.searchsorted(self._codes, code), 0, self._codes.size - 1)
        lab = np.where(self._codes[pos] == code, self._mapping.label_of_id[self._id_of[pos]], -1)
        hit = np.isfinite(depth)
        if np.any(hit & (lab < 0)):
            r, c = (int(v) for v in np.argwhere(hit & (lab < 0))[0])
            raise SimulatorError(f"segmentation colour (r, g, b) = {tuple(int(v) for v in rgb[r, c])} "
                                 f"at row {r}, column {c} is no label's: every mesh must match "
                                 "airsim.segmentation")
        labels = np.where(lab >= 0, lab, label_id("void")).astype(np.uint8)
        labels[~hit] = label_id("void")
        return labels

    def _rgb_image(self, response) -> np.ndarray:
        """An uncompressed 8-bit image response -> (H, W, 3) uint8 R, G, B (this server's byte order)."""
        data = np.frombuffer(bytes(response.image_data_uint8), dtype=np.uint8)
        k = self.intrinsics
        if data.size != k.width * k.height * 3:
            raise SimulatorError(f"AirSim image of type {response.image_type} has {data.size} bytes, "
                                 f"expected {k.width} x {k.height} x 3 (uncompressed)")
        image = data.reshape(k.height, k.width, 3)
        return image.copy() if self.flavour.rgb else image[..., ::-1].copy()

    def truth(self, frame: Frame) -> np.ndarray | None:
        """TRUTH: (C, H, W) float32 one-hot class coverage of ``frame`` from AirSim's segmentation, or
        None without ``airsim.segmentation``. Raises :class:`SimulatorError` for a frame this
        simulator did not capture since its last reset."""
        if not isinstance(frame, Frame):
            raise InputError(f"truth() needs a Frame, got {type(frame).__name__}")
        if self._mapping is None:
            return None
        rec = self._records.get(frame.frame_id)
        if (rec is None or rec.timestamp != frame.timestamp
                or not np.array_equal(rec.t_wc, frame.t_world_camera)):
            raise SimulatorError(f"frame {frame.frame_id} was not captured by this simulator since its "
                                 "last reset")
        cov = np.zeros((NUM_CLASSES, *rec.labels.shape), np.float32)
        np.put_along_axis(cov, rec.labels[None].astype(np.int64), 1.0, axis=0)
        return cov

    def land(self, position) -> TouchdownReport:
        """Fly to above ``position`` (x, y) m at the current altitude, then AirSim's land; the report's
        touchdown point is AirSim's true vehicle pose, and holds no verdict."""
        xy = finite_vector("land position", position, 2)
        self._require_flying()
        t0, d0, e0 = self.odometry
        rep = self._leg(np.array([xy[0], xy[1], self._position[2]]), None)
        if rep.collision:
            cx, cy, cz = rep.collision_at
            t1, d1, e1 = self.odometry
            return TouchdownReport((float(xy[0]), float(xy[1])), (cx, cy, cz),
                                   math.hypot(cx - xy[0], cy - xy[1]), t1 - t0, d1 - d0, e1 - e0, t1, True)
        ac = self.cfg.airsim
        z0, t_before = float(self._position[2]), self._time
        self._command("land", self._commands.landAsync, ac.timeout_s, ac.vehicle)
        st, self._position = self._state()
        self._time = max(self._time, self._clock(st.timestamp))
        self._landed = True
        self._collision_stamp = int(self._call("simGetCollisionInfo", self._client.simGetCollisionInfo,
                                               ac.vehicle).time_stamp)  # touching the ground is no crash
        pose = self._call("simGetVehiclePose", self._client.simGetVehiclePose, ac.vehicle)
        tx, ty, tz = (float(v) for v in self.ned.to_enu(_vector(pose.position)))
        dt = self._time - t_before
        self._distance += abs(z0 - float(self._position[2]))
        self._energy += float(power(0.0, -1.0, self.cfg.flight) * dt)
        t1, d1, e1 = self.odometry
        return TouchdownReport((float(xy[0]), float(xy[1])), (tx, ty, tz), math.hypot(tx - xy[0], ty - xy[1]),
                               t1 - t0, d1 - d0, e1 - e0, t1, False)

    def touchdown_truth(self, touchdown) -> None:
        """TRUTH: None -- AirSim cannot judge a touchdown footprint."""
        return None

    def cells_truth(self, cells, timestamp: float, tests: bool = False) -> None:
        """TRUTH: None -- AirSim cannot judge belief-grid cells."""
        return None

    def square_truth(self, x: float, y: float, half_size: float, timestamp: float,
                     tests: bool = False) -> None:
        """TRUTH: None -- AirSim cannot judge a patch of ground."""
        return None

    def seen_ground(self, x: float, y: float, timestamp: float) -> None:
        """TRUTH: None -- AirSim cannot tell where its views truly saw the ground."""
        return None


def _vector(v) -> np.ndarray:
    """An AirSim Vector3r -> (3,) float64 (x, y, z)."""
    return np.array([float(v.x_val), float(v.y_val), float(v.z_val)])


def _quaternion(q) -> tuple[float, float, float, float]:
    """An AirSim Quaternionr -> (w, x, y, z), read by name (its constructor puts w last)."""
    return float(q.w_val), float(q.x_val), float(q.y_val), float(q.z_val)


def _colour_codes(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) R, G, B -> (...) int64 24-bit colour codes (R << 16 | G << 8 | B)."""
    c = np.asarray(rgb).astype(np.int64)
    return (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
