"""MAVLink to the autopilot that flies the drone: take control, stream setpoints, read progress back,
stream the landing target and command the landing.

:class:`Autopilot` is landsite's side of the link (MAVLink 2, ``pip install 'landsite[mavlink]'``;
the only module that imports pymavlink), for PX4 and ArduPilot (Copter). Two threads run while it
is open: a sender that streams, every 1 / ``mavlink.rate_hz`` s,

* a HEARTBEAT (``MAV_TYPE_ONBOARD_CONTROLLER``) once a second;
* SET_POSITION_TARGET_LOCAL_NED of the current target (``MAV_FRAME_LOCAL_NED``, position and yaw:
  :data:`POSITION_AND_YAW`), from a second before the autopilot is switched to OFFBOARD (PX4) or
  GUIDED (ArduPilot) until it has taken the landing command, without a gap (PX4 refuses, and
  leaves, offboard control whose stream falls under 2 Hz; ArduPilot ignores the setpoints before
  GUIDED);
* once the site is declared, LANDING_TARGET, until the autopilot reports the touchdown
  (EXTENDED_SYS_STATE ``MAV_LANDED_STATE_ON_GROUND``), in the one form each autopilot takes with a
  position (:meth:`Dialect.landing_target`): PX4 only ``MAV_FRAME_LOCAL_NED`` (x, y, z the site in
  its local frame), ArduPilot only ``MAV_FRAME_BODY_FRD`` (the site from the drone: forward, right,
  down, and the distance, which must be > 0); the angles ``angle_x`` (image right), ``angle_y``
  (image down) of the same point through the nadir camera come with both; beside it
  NAMED_VALUE_FLOATs ``LS_FOOT_P``, the probability that the touchdown footprint is safe, and (when
  measured) ``LS_CLEAR_P``, the probability that the whole site is clear (every cell truly safe) at
  touchdown;
* a TIMESYNC request once a second;

and a receiver that keeps the autopilot's latest HEARTBEAT (its type and mode), LOCAL_POSITION_NED,
ATTITUDE, EXTENDED_SYS_STATE, COMMAND_ACK and STATUSTEXT, and answers its TIMESYNC requests with
landsite's clock, the clock of every ``time_usec`` / ``time_boot_ms`` landsite sends (so that PX4's
time synchronisation maps them onto its own).

The link is lost when nothing arrives from the autopilot for ``mavlink.link_timeout_s``: a wait
(for a leg, a mode, the touchdown) then raises :class:`~landsite.errors.ConnectionLostError`; the
autopilot's own failsafe flies the drone. A shorter silence is waited out, the stream going on; when
the autopilot speaks again having left offboard control (PX4 holds after ``COM_OF_LOSS_T`` without
setpoints), control is taken back and the leg continues.

Positions are the autopilot's local NED frame, whose origin lies at ``mavlink.origin_*`` in
landsite's world (:func:`handoff_origin`); the conversions are :mod:`landsite.sim.ned`'s.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from landsite.config import Config
from landsite.errors import ConnectionLostError, InputError, SimulatorError, require
from landsite.sim.ned import NedFrame

mavutil = require("pymavlink.mavutil", "mavlink")
mavlink2 = require("pymavlink.dialects.v20.common", "mavlink")

#: SET_POSITION_TARGET_LOCAL_NED type_mask: position and yaw only (the ignore bits are distinct).
POSITION_AND_YAW = sum(getattr(mavlink2, f"POSITION_TARGET_TYPEMASK_{axis}_IGNORE")
                       for axis in ("VX", "VY", "VZ", "AX", "AY", "AZ", "YAW_RATE"))
#: PX4's modes as (main mode, sub mode) of its custom_mode (px4_custom_mode.h).
PX4_OFFBOARD, PX4_HOLD, PX4_LAND, PX4_PRECLAND = (6, 0), (4, 3), (4, 6), (4, 9)
#: ArduCopter's flight modes (custom_mode).
COPTER_GUIDED, COPTER_LAND = 4, 9
#: Seconds of setpoint stream before offboard control is asked for (PX4 refuses OFFBOARD without one).
STREAM_FIRST_S = 1.0
#: LANDING_TARGET messages sent before the landing is commanded (the autopilot has a target then).
TARGETS_FIRST = 3


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode of (main, sub) mode: main in bits 16-23, sub in bits 24-31."""
    return (int(main) << 16) | (int(sub) << 24)


def handoff_origin(cfg: Config, grid) -> tuple[float, float, float]:
    """The autopilot's local NED origin (x, y, z) m in landsite's world: ``mavlink.origin_*``; unset
    x, y: ``airsim.origin_*`` when set (AirSim with PX4 shares that origin), else the area centre."""
    mc, ac = cfg.mavlink, cfg.airsim
    cx, cy = grid.x0 + grid.width / 2, grid.y0 + grid.height / 2
    x = mc.origin_x if mc.origin_x is not None else ac.origin_x if ac.origin_x is not None else cx
    y = mc.origin_y if mc.origin_y is not None else ac.origin_y if ac.origin_y is not None else cy
    return float(x), float(y), float(mc.origin_z)


@dataclass(frozen=True)
class Dialect:
    """How one autopilot is driven (what differs between PX4 and ArduPilot).

    Attributes
    ----------
    name : str, ``mavlink.autopilot``'s value ("px4", "ardupilot")
    title : str
    control : (custom mode, param2, param3) of MAV_CMD_DO_SET_MODE into offboard control
    land : the same for the precision landing (PX4: AUTO.PRECLAND; ArduPilot: LAND, which lands
        precisely with the operator's PLND_ENABLED = 1 and PLND_TYPE = 1, MAVLink)
    """

    name: str
    title: str
    control: tuple[int, float, float]
    land: tuple[int, float, float]

    def in_control(self, custom_mode: int) -> bool:
        """Whether a HEARTBEAT's custom_mode is the offboard-control mode."""
        return int(custom_mode) == self.control[0]

    def landing_target(self, target_ned: np.ndarray, drone_ned: np.ndarray, yaw_ned: float) -> tuple:
        """LANDING_TARGET's (frame, angle_x, angle_y, distance, x, y, z) of the site centre
        ``target_ned`` (3,) m seen from the drone at ``drone_ned`` (3,) m heading ``yaw_ned`` rad
        (clockwise from north): the angles through the nadir camera (image x right, y down, the
        image's top forward) and, in this autopilot's frame, its position."""
        rel = np.asarray(target_ned, dtype=np.float64) - np.asarray(drone_ned, dtype=np.float64)
        c, s = math.cos(yaw_ned), math.sin(yaw_ned)
        fwd, right, down = c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], float(rel[2])
        depth = max(down, 1e-3)
        angle_x, angle_y = math.atan(right / depth), math.atan(-fwd / depth)
        distance = float(np.linalg.norm(rel))
        if self.name == "px4":
            return (mavlink2.MAV_FRAME_LOCAL_NED, angle_x, angle_y, distance, *map(float, target_ned))
        return mavlink2.MAV_FRAME_BODY_FRD, angle_x, angle_y, max(distance, 1e-3), fwd, right, down


#: The autopilots by ``mavlink.autopilot`` name.
DIALECTS = {
    "px4": Dialect("px4", "PX4", (px4_custom_mode(*PX4_OFFBOARD), *map(float, PX4_OFFBOARD)),
                   (px4_custom_mode(*PX4_PRECLAND), *map(float, PX4_PRECLAND))),
    "ardupilot": Dialect("ardupilot", "ArduPilot", (COPTER_GUIDED, float(COPTER_GUIDED), 0.0),
                         (COPTER_LAND, float(COPTER_LAND), 0.0)),
}
#: HEARTBEAT autopilot field -> dialect name.
BY_HEARTBEAT = {mavlink2.MAV_AUTOPILOT_PX4: "px4", mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}


class Autopilot:
    """landsite's MAVLink link to the autopilot (see the module docstring).

    Parameters
    ----------
    cfg : Config
        ``mavlink`` (connection, ids, autopilot, rate, timeouts) is used.
    ned : NedFrame
        The autopilot's local NED frame in landsite's world.
    connection : str, optional
        A pymavlink connection string (``udpout:HOST:PORT``, ``udpin:HOST:PORT``, ``tcp:HOST:PORT``,
        a serial device); default ``mavlink.connection``.

    Attributes
    ----------
    dialect : Dialect or None, once :meth:`start` heard the autopilot
    sent : dict of str -> int, messages sent by name
    texts : list of str, the autopilot's STATUSTEXT messages
    """

    def __init__(self, cfg: Config, ned: NedFrame, connection: str | None = None) -> None:
        self.cfg, self.ned = cfg, ned
        self.connection = connection or cfg.mavlink.connection
        if not self.connection:
            raise InputError("flying through an autopilot needs a connection (mavlink.connection or "
                             "--mavlink), e.g. udpout:127.0.0.1:14540")
        mc = cfg.mavlink
        try:
            self._link = mavutil.mavlink_connection(self.connection, source_system=mc.source_system,
                                                    source_component=mc.source_component)
        except (OSError, ValueError) as exc:
            raise SimulatorError(f"MAVLink connection {self.connection!r} cannot be opened: {exc}") from None
        self._mav = mavlink2.MAVLink(self._link, srcSystem=mc.source_system, srcComponent=mc.source_component)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.dialect: Dialect | None = None
        self.sent: dict[str, int] = {}
        self.texts: list[str] = []
        self._lock = threading.Lock()     # the state below, and sending
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._heard = None                # monotonic time of the last message from the autopilot
        self._beat = None                 # the autopilot's last HEARTBEAT
        self._local = None                # its last LOCAL_POSITION_NED
        self._yaw = None                  # its heading (rad, NED), from ATTITUDE
        self._landed = None               # its MAV_LANDED_STATE
        self._acks: dict[int, int] = {}   # command -> result
        self._setpoint = None             # (n, e, d, yaw_ned)
        self._streaming_since = 0.0       # link time the setpoint stream began
        self._target = None               # (site NED (3,), score or None)
        self._targets_before = 0          # LANDING_TARGET sent before the declaration
        self._error: Exception | None = None
        self._threads = [threading.Thread(target=self._receive, name="mavlink-receive", daemon=True),
                         threading.Thread(target=self._stream, name="mavlink-stream", daemon=True)]
        for t in self._threads:
            t.start()

    # -- time ---------------------------------------------------------------------------------------

    def _now(self) -> float:
        """landsite's link clock (s since the link opened): the time of every stamp it sends."""
        return time.monotonic() - self._t0

    # -- receiving ----------------------------------------------------------------------------------

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._link.recv()
            except OSError as exc:
                self._error = ConnectionLostError(f"MAVLink connection {self.connection!r} failed: {exc}")
                return
            if not data:
                time.sleep(0.002)
                continue
            for msg in self._parser.parse_buffer(bytearray(data)) or []:
                self._handle(msg)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if msg.get_srcSystem() != self.cfg.mavlink.target_system or kind == "BAD_DATA":
            return
        with self._lock:
            self._heard = time.monotonic()
            if kind == "HEARTBEAT" and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                self._beat = msg
            elif kind == "LOCAL_POSITION_NED":
                self._local = msg
            elif kind == "ATTITUDE":
                self._yaw = float(msg.yaw)
            elif kind == "EXTENDED_SYS_STATE":
                self._landed = int(msg.landed_state)
            elif kind == "COMMAND_ACK":
                self._acks[int(msg.command)] = int(msg.result)
            elif kind == "STATUSTEXT":
                self.texts.append(msg.text)
        if kind == "TIMESYNC" and msg.tc1 == 0:  # a request: answer with landsite's clock (ns)
            self._send("TIMESYNC", self._mav.timesync_send, round(self._now() * 1e9), msg.ts1)

    # -- sending ------------------------------------------------------------------------------------

    def _send(self, name: str, fn, *args) -> None:
        with self._lock:
            try:
                fn(*args)
            except OSError as exc:
                self._error = ConnectionLostError(f"MAVLink {name} to {self.connection!r} failed: {exc}")
                return
            self.sent[name] = self.sent.get(name, 0) + 1

    def _stream(self) -> None:
        period = 1.0 / self.cfg.mavlink.rate_hz
        next_beat = 0.0
        while not self._stop.is_set():
            now = self._now()
            if now >= next_beat:
                self._send("HEARTBEAT", self._mav.heartbeat_send, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                           mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE)
                self._send("TIMESYNC", self._mav.timesync_send, 0, round(now * 1e9))
                next_beat = now + 1.0
            self._send_round(now)
            self._stop.wait(period)

    def _send_round(self, now: float) -> None:
        """The setpoint and, once declared, the landing target, stamped ``now`` (s)."""
        mc = self.cfg.mavlink
        with self._lock:
            setpoint, target, local, yaw = self._setpoint, self._target, self._local, self._yaw
        ms = round(now * 1e3)
        if setpoint is not None:
            n, e, d, psi = setpoint
            self._send("SET_POSITION_TARGET_LOCAL_NED", self._mav.set_position_target_local_ned_send, ms,
                       mc.target_system, mc.target_component, mavlink2.MAV_FRAME_LOCAL_NED, POSITION_AND_YAW,
                       n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, psi, 0.0)
        if target is not None and local is not None and self.dialect is not None:
            site, values = target
            heading = yaw if yaw is not None else (setpoint[3] if setpoint is not None else 0.0)
            frame, ax, ay, dist, x, y, z = self.dialect.landing_target(
                site, np.array([local.x, local.y, local.z]), heading)
            self._send("LANDING_TARGET", self._mav.landing_target_send, round(now * 1e6), 0, frame, ax, ay,
                       dist, 0.0, 0.0, x, y, z, (1.0, 0.0, 0.0, 0.0),
                       mavlink2.LANDING_TARGET_TYPE_VISION_OTHER, 1)
            for name, value in values.items():
                self._send("NAMED_VALUE_FLOAT", self._mav.named_value_float_send, ms, name.encode(),
                           float(value))

    # -- waiting on the autopilot -------------------------------------------------------------------

    def _wait(self, what: str, done, timeout_s: float):
        """Wait until ``done()`` (called under the lock) returns a value that is not None; return it.

        Silences shorter than ``mavlink.link_timeout_s`` are waited out; a longer one raises
        :class:`ConnectionLostError`, and ``timeout_s`` s without ``done`` :class:`SimulatorError`.
        """
        mc = self.cfg.mavlink
        start = time.monotonic()
        while True:
            if self._error is not None:
                raise self._error
            with self._lock:
                result = done()
                heard = self._heard
            if result is not None:
                return result
            now = time.monotonic()
            silent = now - (start if heard is None else max(heard, start))
            if silent > mc.link_timeout_s:
                raise ConnectionLostError(f"the autopilot at {self.connection!r} has not been heard for "
                                          f"{silent:.1f} s (mavlink.link_timeout_s = "
                                          f"{mc.link_timeout_s:g} s) while {what}")
            if now - start > timeout_s:
                raise SimulatorError(f"the autopilot at {self.connection!r} did not finish {what} within "
                                     f"{timeout_s:g} s")
            time.sleep(0.01)

    def start(self) -> np.ndarray:
        """Wait for the autopilot's HEARTBEAT and local position (``mavlink.connect_timeout_s``), tell
        PX4 from ArduPilot (or check ``mavlink.autopilot``); return its position (3,) m, NED."""
        mc = self.cfg.mavlink
        beat = self._wait("announcing itself (HEARTBEAT and LOCAL_POSITION_NED)",
                          lambda: self._beat if self._local is not None else None, mc.connect_timeout_s)
        found = BY_HEARTBEAT.get(int(beat.autopilot))
        name = found if mc.autopilot == "auto" else mc.autopilot
        if name is None:
            raise SimulatorError(f"the autopilot at {self.connection!r} announces MAV_AUTOPILOT "
                                 f"{beat.autopilot}, neither PX4 nor ArduPilot: set mavlink.autopilot")
        if found is not None and found != name:
            raise SimulatorError(f"mavlink.autopilot is {name!r} but the autopilot at {self.connection!r} is "
                                 f"{DIALECTS[found].title}: set mavlink.autopilot = {found!r} (or 'auto')")
        self.dialect = DIALECTS[name]
        return self.position()

    def position(self) -> np.ndarray:
        """The autopilot's latest local position (3,) m, NED."""
        with self._lock:
            p = self._local
        return np.array([p.x, p.y, p.z], dtype=np.float64)

    @property
    def on_ground(self) -> bool:
        """Whether the autopilot's latest EXTENDED_SYS_STATE says the drone is on the ground."""
        return self._landed == mavlink2.MAV_LANDED_STATE_ON_GROUND

    def _set_mode(self, mode: tuple[int, float, float], what: str) -> None:
        """MAV_CMD_DO_SET_MODE into ``mode``; wait for the acknowledgement and the HEARTBEAT showing it."""
        mc = self.cfg.mavlink
        custom, p2, p3 = mode
        with self._lock:
            self._acks.pop(mavlink2.MAV_CMD_DO_SET_MODE, None)
        self._send("COMMAND_LONG", self._mav.command_long_send, mc.target_system, mc.target_component,
                   mavlink2.MAV_CMD_DO_SET_MODE, 0, float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), p2, p3,
                   0.0, 0.0, 0.0, 0.0)
        result = self._wait(f"acknowledging {what}", lambda: self._acks.get(mavlink2.MAV_CMD_DO_SET_MODE),
                            mc.connect_timeout_s)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            results = mavlink2.enums["MAV_RESULT"]
            name = results[result].name if result in results else result
            raise SimulatorError(f"the autopilot refused {what} ({name})"
                                 + (f"; it said: {self.texts[-1]}" if self.texts else ""))
        self._wait(f"entering {what}", lambda: True if int(self._beat.custom_mode) == custom else None,
                   mc.connect_timeout_s)

    def take_control(self, hold_ned: np.ndarray, yaw_ned: float) -> None:
        """Stream ``hold_ned`` (3,) m as the setpoint, then switch the autopilot to offboard control
        (PX4 OFFBOARD, ArduPilot GUIDED) once the stream has run for a second, as PX4 requires."""
        self._require_started()
        self.set_setpoint(hold_ned, yaw_ned)
        time.sleep(max(0.0, STREAM_FIRST_S - (self._now() - self._streaming_since)))
        self._set_mode(self.dialect.control, "offboard control")

    def _require_started(self) -> None:
        if self.dialect is None:
            raise InputError("the autopilot link has not been started")

    def set_setpoint(self, target_ned, yaw_ned: float) -> None:
        """Stream ``target_ned`` (3,) m and ``yaw_ned`` rad as the setpoint from now on."""
        n, e, d = (float(v) for v in target_ned)
        with self._lock:
            if self._setpoint is None:
                self._streaming_since = self._now()
            self._setpoint = (n, e, d, float(yaw_ned))

    def go(self, target_ned, yaw_ned: float, timeout_s: float) -> np.ndarray:
        """Fly to ``target_ned`` (3,) m: stream it and wait until the autopilot's local position is
        within ``mavlink.acceptance_m``; offboard control lost on the way (a silence the autopilot
        held through) is taken back. Returns the position reached (3,) m, NED."""
        self._require_started()
        target = np.asarray(target_ned, dtype=np.float64)
        self.set_setpoint(target, yaw_ned)
        radius = self.cfg.mavlink.acceptance_m
        deadline = time.monotonic() + timeout_s

        def arrived():
            p = self._local
            if not self.dialect.in_control(self._beat.custom_mode):
                return "lost control"
            return "arrived" if math.dist((p.x, p.y, p.z), target) <= radius else None

        while True:
            state = self._wait(f"flying to {target.round(2).tolist()} (NED)", arrived,
                               max(deadline - time.monotonic(), 0.0))
            if state == "arrived":
                return self.position()
            self._set_mode(self.dialect.control, "offboard control again")

    def declare(self, site_ned, values: dict[str, float] | None = None) -> None:
        """Stream the site centre ``site_ned`` (3,) m as LANDING_TARGET from now until the touchdown,
        with each of ``values`` (MAVLink name of at most 10 characters -> number: the site's
        probabilities) as a NAMED_VALUE_FLOAT beside it."""
        self._require_started()
        values = {} if values is None else {str(k): float(v) for k, v in values.items()}
        bad = [k for k in values if not (0 < len(k) <= 10 and k.isascii())]
        if bad:
            raise InputError(f"NAMED_VALUE_FLOAT names are 1-10 ASCII characters, got {bad[0]!r}")
        with self._lock:
            self._target = (np.asarray(site_ned, dtype=np.float64), values)
            self._targets_before = self.sent.get("LANDING_TARGET", 0)

    @property
    def declared(self) -> bool:
        """Whether a landing target is being streamed."""
        return self._target is not None

    def land(self, timeout_s: float) -> np.ndarray:
        """Command the precision landing and wait for the touchdown (EXTENDED_SYS_STATE on ground);
        the landing target stays streamed until then. Returns the touchdown position (3,) m, NED."""
        self._require_started()
        if self._target is None:
            raise InputError("a precision landing needs the landing target: declare the site first")
        mc = self.cfg.mavlink
        self._wait("hearing the landing target", lambda: True if self.sent.get("LANDING_TARGET", 0)
                   >= self._targets_before + TARGETS_FIRST else None, mc.connect_timeout_s)
        self._set_mode(self.dialect.land, "the precision landing")
        with self._lock:  # the autopilot lands on its own now: no more setpoints
            self._setpoint = None
        self._wait("landing", lambda: True if self.on_ground else None, timeout_s)
        with self._lock:
            self._target = None
        return self.position()

    def close(self) -> None:
        """Stop both threads and close the connection."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._link.close()
