"""The MAVLink hand-off: the mission's setpoints and its landing target, streamed to an autopilot.

:class:`MavlinkHandoff` listens to a mission's progress events (``handoff(event, info)``) and streams
MAVLink 2 messages (``pip install 'landsite[mavlink]'``; the only module that imports pymavlink) to
the autopilot (PX4, ArduPilot) that flies the drone while landsite runs on its companion computer.
A sender thread sends, every 1 / ``mavlink.rate_hz`` s of wall time (PX4's offboard mode needs a
stream of at least 2 Hz):

* SET_POSITION_TARGET_LOCAL_NED of the latest waypoint flown (``"waypoint"``): the position in the
  autopilot's local NED frame (``MAV_FRAME_LOCAL_NED``; position and yaw only: the velocity,
  acceleration and yaw-rate bits of ``type_mask`` are set);
* once the site is handed over for touchdown (``"landing"``: declared after its confirm capture),
  LANDING_TARGET with ``position_valid`` 1, the site centre on the prior map's surface as x, y, z in
  the same frame, and the angular offsets and distance of that point seen from the
  drone's last position through its nadir camera (``angle_x`` along the image's x axis, right;
  ``angle_y`` along its y axis, down), for the autopilot's precision landing; beside it
  NAMED_VALUE_FLOAT ``LS_SITE_P``, the declared probability that the site is safe (its score);

and a HEARTBEAT (``MAV_TYPE_ONBOARD_CONTROLLER``) at 1 Hz. ``time_boot_ms`` / ``time_usec`` count
from the hand-off's start. :meth:`MavlinkHandoff.close` sends the latest state once more, then stops.

The local NED origin lies at ``mavlink.origin_*`` in landsite's world (unset x, y: AirSim's origin
when ``airsim.origin_*`` is set, else the area centre); the conversions are :mod:`landsite.sim.ned`'s.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from landsite.config import Config
from landsite.errors import InputError, SimulatorError, require
from landsite.sensing.camera import BodyPose, camera_to_world, project
from landsite.sim.ned import NedFrame, yaw_to_ned

mavutil = require("pymavlink.mavutil", "mavlink")
mavlink2 = require("pymavlink.dialects.v20.common", "mavlink")

#: SET_POSITION_TARGET_LOCAL_NED type_mask: position and yaw only (the ignore bits are distinct).
POSITION_AND_YAW = sum(getattr(mavlink2, f"POSITION_TARGET_TYPEMASK_{axis}_IGNORE")
                       for axis in ("VX", "VY", "VZ", "AX", "AY", "AZ", "YAW_RATE"))


def handoff_origin(cfg: Config, grid) -> tuple[float, float, float]:
    """The autopilot's local NED origin (x, y, z) m in landsite's world (see the module docstring)."""
    mc, ac = cfg.mavlink, cfg.airsim
    cx, cy = grid.x0 + grid.width / 2, grid.y0 + grid.height / 2
    x = mc.origin_x if mc.origin_x is not None else ac.origin_x if ac.origin_x is not None else cx
    y = mc.origin_y if mc.origin_y is not None else ac.origin_y if ac.origin_y is not None else cy
    return float(x), float(y), float(mc.origin_z)


class MavlinkHandoff:
    """Streams a mission to an autopilot over MAVLink 2 (see the module docstring).

    Parameters
    ----------
    cfg : Config
        ``mavlink`` (ids, origin, rate) is used.
    connection : str, optional
        A pymavlink connection string (``udpout:HOST:PORT``, ``tcp:HOST:PORT``, a serial device);
        default ``mavlink.connection``.

    Attributes
    ----------
    sent : dict of str -> int, messages sent by name
    """

    def __init__(self, cfg: Config, connection: str | None = None) -> None:
        self.cfg = cfg
        self.connection = connection or cfg.mavlink.connection
        if not self.connection:
            raise InputError("the MAVLink hand-off needs a connection (mavlink.connection or --mavlink), "
                             "e.g. udpout:127.0.0.1:14540")
        mc = cfg.mavlink
        try:
            self._link = mavutil.mavlink_connection(self.connection, source_system=mc.source_system,
                                                    source_component=mc.source_component)
        except (OSError, ValueError) as exc:
            raise SimulatorError(f"MAVLink connection {self.connection!r} cannot be opened: {exc}") from None
        self._mav = mavlink2.MAVLink(self._link, srcSystem=mc.source_system, srcComponent=mc.source_component)
        self.sent: dict[str, int] = {}
        self.ned: NedFrame | None = None
        self._prior = self._intrinsics = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self._next_beat = 0.0
        self._pose = None      # (position, yaw) of the last waypoint flown
        self._setpoint = None  # (n, e, d, yaw_ned)
        self._target = None    # LANDING_TARGET fields after time_usec, and the score
        self._error: SimulatorError | None = None

    def __call__(self, event: str, info: dict) -> None:
        if self._error is not None:
            raise self._error
        if event == "ready":
            sim = info["sim"]
            self._prior, self._intrinsics = sim.prior_map(), sim.intrinsics
            self.ned = NedFrame(handoff_origin(self.cfg, sim.grid))
            self._thread = threading.Thread(target=self._run, name="mavlink-handoff", daemon=True)
            self._thread.start()
        elif event == "waypoint":
            self.waypoint(info["position"], info["yaw"])
        elif event == "landing":
            self.landing_target(info["x"], info["y"], info["score"])

    def _require_ready(self) -> None:
        if self.ned is None:
            raise InputError("the MAVLink hand-off got a flight event before the simulator was ready")

    def waypoint(self, position, yaw: float) -> None:
        """Stream the ENU ``position`` (3,) m and landsite ``yaw`` rad as the setpoint from now on."""
        self._require_ready()
        p = np.asarray(position, dtype=np.float64)
        n, e, d = (float(v) for v in self.ned.to_ned(p))
        with self._lock:
            self._pose = (p, float(yaw))
            self._setpoint = (n, e, d, yaw_to_ned(yaw))

    def landing_target(self, x: float, y: float, score: float) -> None:
        """Stream the site centre (x, y) m on the prior map's surface, seen from the last waypoint
        flown through the nadir camera, as the landing target, with its declared probability."""
        self._require_ready()
        if self._pose is None:
            raise InputError("a landing target needs the drone's position: no waypoint was flown")
        pos, yaw = self._pose
        g = self._prior.grid
        i, j, inside = g.world_to_cell(x, y)
        z = float(np.asarray(self._prior.height)[int(i), int(j)]) if bool(inside) else 0.0
        target = np.array([x, y, z], dtype=np.float64)
        (pu, pv), _ = project(target, camera_to_world(BodyPose(*pos, yaw=yaw)), self._intrinsics)
        k = self._intrinsics
        angle_x = math.atan((pu - k.cx) / k.fx) if math.isfinite(pu) else 0.0
        angle_y = math.atan((pv - k.cy) / k.fy) if math.isfinite(pv) else 0.0
        n, e, d = (float(v) for v in self.ned.to_ned(target))
        with self._lock:
            self._target = ((0, mavlink2.MAV_FRAME_LOCAL_NED, angle_x, angle_y,
                             float(np.linalg.norm(target - pos)), 0.0, 0.0, n, e, d, (1.0, 0.0, 0.0, 0.0),
                             mavlink2.LANDING_TARGET_TYPE_VISION_OTHER, 1), float(score))

    # -- the sender thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.cfg.mavlink.rate_hz
        while not self._stop.wait(0.0 if not self.sent else period):
            try:
                self._send_round()
            except SimulatorError as exc:
                self._error = exc
                return

    def _send(self, name: str, fn, *args) -> None:
        try:
            fn(*args)
        except OSError as exc:
            raise SimulatorError(f"MAVLink {name} to {self.connection!r} failed: {exc}") from None
        self.sent[name] = self.sent.get(name, 0) + 1

    def _send_round(self) -> None:
        """One round of the stream: heartbeat when due, the setpoint, the landing target."""
        now = time.monotonic() - self._t0
        with self._lock:
            setpoint, target = self._setpoint, self._target
        if now >= self._next_beat:
            self._send("HEARTBEAT", self._mav.heartbeat_send, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                       mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE)
            self._next_beat = now + 1.0
        mc = self.cfg.mavlink
        ms = round(now * 1e3)
        if setpoint is not None:
            n, e, d, yaw = setpoint
            self._send("SET_POSITION_TARGET_LOCAL_NED", self._mav.set_position_target_local_ned_send, ms,
                       mc.target_system, mc.target_component, mavlink2.MAV_FRAME_LOCAL_NED, POSITION_AND_YAW,
                       n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0)
        if target is not None:
            fields, score = target
            self._send("LANDING_TARGET", self._mav.landing_target_send, round(now * 1e6), *fields)
            self._send("NAMED_VALUE_FLOAT", self._mav.named_value_float_send, ms, b"LS_SITE_P", score)

    def close(self) -> None:
        """Send the latest state once more, stop the stream and close the connection."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            if self._error is None:
                self._send_round()
        self._link.close()
