"""The MAVLink hand-off: the mission's waypoints and its landing target, streamed to an autopilot.

:class:`MavlinkHandoff` listens to a mission's progress events (``handoff(event, info)``) and sends
MAVLink 2 messages (``pip install 'landsite[mavlink]'``; the only module that imports pymavlink) to
the autopilot (PX4, ArduPilot) that flies the drone while landsite runs on its companion computer:

* a HEARTBEAT (``MAV_TYPE_ONBOARD_CONTROLLER``) with every message, so the link stays alive;
* SET_POSITION_TARGET_LOCAL_NED for every waypoint flown (``"waypoint"``): the position in the
  autopilot's local NED frame (``MAV_FRAME_LOCAL_NED``; only position and yaw: the velocity,
  acceleration and yaw-rate bits of ``type_mask`` are set) -- offboard control of the transits and
  captures;
* LANDING_TARGET when the site is handed over for touchdown (``"landing"``): ``position_valid`` 1
  with the site centre on the prior map's surface as x, y, z in the same frame, and the angular
  offsets and distance of that point seen from the drone's last position through its nadir camera
  (``angle_x`` along the image's x axis, right; ``angle_y`` along its y axis, down), for the
  autopilot's precision landing.

The local NED origin lies at ``mavlink.origin_*`` in landsite's world (unset x, y: AirSim's origin
when ``airsim.origin_*`` is set, else the area centre); the conversions are :mod:`landsite.sim.ned`'s.
"""

from __future__ import annotations

import math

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
        ``mavlink`` (ids, origin) is used.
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
        self._pose = None  # last (t, position, yaw) flown
        self._prior = self._intrinsics = None

    def __call__(self, event: str, info: dict) -> None:
        if event == "ready":
            sim = info["sim"]
            self._prior, self._intrinsics = sim.prior_map(), sim.intrinsics
            self.ned = NedFrame(handoff_origin(self.cfg, sim.grid))
            self._heartbeat()
        elif event == "waypoint":
            self.waypoint(info["t"], info["target"], info["yaw"])
            self._pose = (float(info["t"]), np.asarray(info["position"], dtype=np.float64),
                          float(info["yaw"]))
        elif event == "landing":
            self.landing_target(info["x"], info["y"])

    def _send(self, name: str, fn, *args) -> None:
        try:
            fn(*args)
        except OSError as exc:
            raise SimulatorError(f"MAVLink {name} to {self.connection!r} failed: {exc}") from None
        self.sent[name] = self.sent.get(name, 0) + 1

    def _heartbeat(self) -> None:
        self._send("HEARTBEAT", self._mav.heartbeat_send, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                   mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE)

    def _require_ready(self) -> None:
        if self.ned is None:
            raise InputError("the MAVLink hand-off got a flight event before the simulator was ready")

    def waypoint(self, t: float, position, yaw: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED of the ENU ``position`` (3,) m and landsite ``yaw`` rad, at
        mission time ``t`` s."""
        self._require_ready()
        n, e, d = (float(v) for v in self.ned.to_ned(position))
        mc = self.cfg.mavlink
        self._heartbeat()
        self._send("SET_POSITION_TARGET_LOCAL_NED", self._mav.set_position_target_local_ned_send,
                   round(t * 1e3), mc.target_system, mc.target_component, mavlink2.MAV_FRAME_LOCAL_NED,
                   POSITION_AND_YAW, n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_to_ned(yaw), 0.0)

    def landing_target(self, x: float, y: float) -> None:
        """LANDING_TARGET of the site centre (x, y) m on the prior map's surface, seen from the last
        waypoint flown through the nadir camera."""
        self._require_ready()
        if self._pose is None:
            raise InputError("a landing target needs the drone's position: no waypoint was flown")
        t, pos, yaw = self._pose
        g = self._prior.grid
        i, j, inside = g.world_to_cell(x, y)
        z = float(np.asarray(self._prior.height)[int(i), int(j)]) if bool(inside) else 0.0
        target = np.array([x, y, z])
        t_wc = camera_to_world(BodyPose(*pos, yaw=yaw))
        (pu, pv), _ = project(target, t_wc, self._intrinsics)
        k = self._intrinsics
        angle_x = math.atan((pu - k.cx) / k.fx) if math.isfinite(pu) else 0.0
        angle_y = math.atan((pv - k.cy) / k.fy) if math.isfinite(pv) else 0.0
        n, e, d = (float(v) for v in self.ned.to_ned(target))
        self._heartbeat()
        self._send("LANDING_TARGET", self._mav.landing_target_send, round(t * 1e6), 0,
                   mavlink2.MAV_FRAME_LOCAL_NED, angle_x, angle_y, float(np.linalg.norm(target - pos)), 0.0,
                   0.0, n, e, d, (1.0, 0.0, 0.0, 0.0), mavlink2.LANDING_TARGET_TYPE_VISION_OTHER, 1)

    def close(self) -> None:
        """Close the MAVLink connection."""
        self._link.close()
