"""A simulated autopilot for the tests: PX4 or ArduPilot (Copter) on a UDP port of 127.0.0.1, MAVLink 2,
with simple dynamics (straight flight to the setpoint at bounded speeds), that accepts or refuses
what landsite sends as the real ones do.

The rules it enforces, read from the autopilots' sources:

PX4 (``mavlink_receiver.cpp``, ``commander``, ``navigator/precland.cpp``, its parameters):

* a COMMAND_LONG is for it only when ``target_system`` is its system id and ``target_component``
  its component or 0 (``evaluate_target_ok``); otherwise it answers MAV_RESULT_FAILED;
* SET_POSITION_TARGET_LOCAL_NED is used when addressed to it (or to 0) in ``MAV_FRAME_LOCAL_NED``
  with the position bits of ``type_mask`` clear (PX4 takes other frames too; this simulation models
  the local one only and counts the rest as refused);
* OFFBOARD (DO_SET_MODE, custom main mode 6) is refused (MAV_RESULT_TEMPORARILY_REJECTED) unless
  setpoints are streaming: the last one younger than ``COM_OF_LOSS_T`` (1 s) and at least two in
  the last second (2 Hz); in OFFBOARD, no setpoint for ``COM_OF_LOSS_T`` is the offboard-loss
  failsafe, here ``COM_OBL_RC_ACT`` = Hold: AUTO.LOITER where the drone is;
* LANDING_TARGET with ``position_valid`` is taken only in ``MAV_FRAME_LOCAL_NED`` (x, y, z the
  target in the local frame); another frame is refused with STATUSTEXT "landing target:
  coordinate frame N unsupported"; its time is ``time_usec`` mapped through TIMESYNC (the time
  of receipt before the offset is known);
* AUTO.PRECLAND (main mode 4, sub mode 9) flies over the target at the current altitude, then
  descends onto it; a target older than ``PLD_BTOUT`` (5 s) is lost (the landing then goes on
  where the drone is, and the loss is counted);
* it sends HEARTBEAT (``MAV_AUTOPILOT_PX4``, custom_mode main << 16 | sub << 24) at 1 Hz,
  LOCAL_POSITION_NED at 20 Hz, ATTITUDE at 10 Hz, EXTENDED_SYS_STATE at 5 Hz, a TIMESYNC request at
  1 Hz, and answers TIMESYNC requests.

ArduPilot Copter (``GCS_Mavlink.cpp`` of ArduCopter, ``AC_PrecLand_MAVLink.cpp``, ``mode_guided``):

* messages and commands are handled only when addressed to its system id;
* SET_POSITION_TARGET_LOCAL_NED is ignored unless the mode is GUIDED (4); a position target holds
  until the next one (``GUID_TIMEOUT`` applies to velocity and attitude targets only), so a silent
  companion leaves the drone holding in GUIDED; a companion is no GCS, so no GCS failsafe follows;
* LANDING_TARGET is taken only in ``MAV_FRAME_BODY_FRD`` or ``MAV_FRAME_LOCAL_FRD``; any other
  frame is dropped, with STATUSTEXT "Plnd: Frame not supported" the first time; with
  ``position_valid`` the distance must be > 0 (else dropped) and the line of sight is (x, y, z) /
  distance, else (-tan(angle_y), tan(angle_x), 1) normalised; a sight is valid for 1000 ms after
  its receipt; the target lies where the line of sight meets the ground (the height above it from
  the drone's altitude, as a rangefinder gives);
* LAND (9) with precision landing (``PLND_ENABLED``) descends while it steers over a valid target,
  vertically without one (counted as a loss);
* telemetry as PX4's, with ``MAV_AUTOPILOT_ARDUPILOTMEGA`` and custom_mode the mode number.

:meth:`SimAutopilot.sever` cuts the link both ways for a while (nothing in, nothing out).
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

PX4_OFFBOARD = (6 << 16)
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_PRECLAND = (4 << 16) | (9 << 24)
COPTER_LOITER, COPTER_GUIDED, COPTER_LAND = 5, 4, 9
COM_OF_LOSS_T, PLD_BTOUT, PLD_HACC_RAD = 1.0, 5.0, 0.2
ARDU_LOS_TIMEOUT = 1.0


class SimAutopilot:
    """PX4 (``kind`` "px4") or ArduPilot ("ardupilot") on 127.0.0.1:``port`` (see the module docstring).

    It starts armed and airborne at ``start_ned`` (m), holding (PX4 AUTO.LOITER, ArduPilot LOITER);
    ``speed_h``, ``speed_v`` and ``land_speed`` (m/s) bound its flight; the ground is at down = 0.

    Attributes
    ----------
    port : int
    mode : int, its custom_mode
    position : (3,) NED m
    log : list of (time s, str), what it did (mode changes, failsafes, touchdown)
    setpoints : set of (x, y, z, yaw), every setpoint taken; setpoint_times : list of their times s
    named : dict of str -> float, the NAMED_VALUE_FLOATs received
    targets : dict, LANDING_TARGET counts: "accepted", "refused" and the times of the accepted ones
    refused : dict of str -> list of float, the times other messages were refused, by reason
    """

    def __init__(self, kind: str, start_ned=(0.0, 0.0, -100.0), *, speed_h: float = 40.0,
                 speed_v: float = 40.0, land_speed: float = 20.0, sysid: int = 1, compid: int = 1) -> None:
        self.kind, self.sysid, self.compid = kind, sysid, compid
        self.speed_h, self.speed_v, self.land_speed = speed_h, speed_v, land_speed
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peer = None
        self.mav = mav.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.t0 = time.monotonic()
        self.position = np.array(start_ned, dtype=np.float64)
        self.yaw = 0.0
        self.mode = PX4_HOLD if kind == "px4" else COPTER_LOITER
        self.hold = self.position.copy()
        self.setpoint = None              # (3,) NED, yaw
        self.setpoint_times: list[float] = []
        self.setpoints: set[tuple] = set()   # every setpoint taken (x, y, z m, yaw rad), rounded
        self.named: dict[str, float] = {}    # NAMED_VALUE_FLOAT received, the latest by name
        self.landed = mav.MAV_LANDED_STATE_IN_AIR
        self.offset_ns = None             # companion clock - own clock (TIMESYNC)
        self.target = None                # (local NED (2,), own time s) of the last accepted target
        self.targets = {"accepted": 0, "refused": 0, "times": [], "lost": 0}
        self.refused: dict[str, list[float]] = {}
        self.log: list[tuple[float, str]] = []
        self.texts: list[str] = []
        self._wrong_frame_said = False
        self._severed = (math.inf, -math.inf)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -- the link --------------------------------------------------------------------------------

    def write(self, buf) -> None:  # pymavlink's output file
        if self.peer is not None and not self.cut():
            self.sock.sendto(bytes(buf), self.peer)

    def now(self) -> float:
        return time.monotonic() - self.t0

    def cut(self) -> bool:
        return self._severed[0] <= self.now() < self._severed[1]

    def sever(self, after_s: float, for_s: float) -> None:
        """Cut the link both ways from ``after_s`` s from now, for ``for_s`` s."""
        start = self.now() + after_s
        self._severed = (start, start + for_s)

    def _refuse(self, why: str) -> None:
        self.refused.setdefault(why, []).append(self.now())

    def _say(self, text: str) -> None:
        self.texts.append(text)
        self.mav.statustext_send(mav.MAV_SEVERITY_CRITICAL, text.encode()[:50])

    def _set_mode(self, mode: int, why: str) -> None:
        if mode != self.mode:
            self.log.append((self.now(), f"{why}: mode {self.mode} -> {mode}"))
        self.mode = mode
        self.hold = self.position.copy()

    # -- what it receives ------------------------------------------------------------------------

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            if self.cut():
                continue
            self.peer = addr
            for msg in self.parser.parse_buffer(bytearray(data)) or []:
                handler = getattr(self, f"_on_{msg.get_type().lower()}", None)
                if handler is not None:
                    handler(msg)

    def _for_me(self, system: int, component: int) -> bool:
        return system in (self.sysid, 0) if self.kind == "ardupilot" else (
            system in (self.sysid, 0) and component in (self.compid, 0))

    def _on_set_position_target_local_ned(self, m) -> None:
        if not self._for_me(m.target_system, m.target_component):
            return self._refuse("setpoint for another system")
        if m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
            return self._refuse(f"setpoint frame {m.coordinate_frame}")
        position_bits = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
                         | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE)
        if m.type_mask & position_bits:
            return self._refuse("setpoint without a position")
        if self.kind == "ardupilot" and self.mode != COPTER_GUIDED:
            return self._refuse("setpoint outside GUIDED")
        self.setpoint = (np.array([m.x, m.y, m.z]), float(m.yaw))
        self.setpoint_times.append(self.now())
        self.setpoints.add((round(m.x, 3), round(m.y, 3), round(m.z, 3), round(m.yaw, 6)))

    def _on_named_value_float(self, m) -> None:
        self.named[m.name] = float(m.value)

    def _on_command_long(self, m) -> None:
        if not self._for_me(m.target_system, m.target_component):
            if self.kind == "px4":
                self.mav.command_ack_send(m.command, mav.MAV_RESULT_FAILED)
            return
        if m.command != mav.MAV_CMD_DO_SET_MODE:
            self.mav.command_ack_send(m.command, mav.MAV_RESULT_UNSUPPORTED)
            return
        if self.kind == "px4":
            mode = (int(m.param2) << 16) | (int(m.param3) << 24)
            now = self.now()
            streaming = (self.setpoint_times and now - self.setpoint_times[-1] < COM_OF_LOSS_T
                         and sum(1 for t in self.setpoint_times if t > now - 1.0) >= 2)
            ok = mode == PX4_PRECLAND or (mode == PX4_OFFBOARD and streaming)
        else:
            mode = int(m.param2)
            ok = mode in (COPTER_GUIDED, COPTER_LAND)
        if ok:
            self._set_mode(mode, "commanded")
        self.mav.command_ack_send(m.command, mav.MAV_RESULT_ACCEPTED if ok else
                                  mav.MAV_RESULT_TEMPORARILY_REJECTED)

    def _on_landing_target(self, m) -> None:
        if self.kind == "px4":
            if m.position_valid and m.frame == mav.MAV_FRAME_LOCAL_NED:
                own = (self.now() if self.offset_ns is None
                       else (m.time_usec * 1000 - self.offset_ns) * 1e-9)
                return self._accept_target(np.array([m.x, m.y]), own)
            if m.position_valid:
                self._say(f"landing target: coordinate frame {m.frame} unsupported")
            self.targets["refused"] += 1  # no position: an IR-LOCK report, not a landing target here
            return None
        if m.frame not in (mav.MAV_FRAME_BODY_FRD, mav.MAV_FRAME_LOCAL_FRD):
            if not self._wrong_frame_said:
                self._wrong_frame_said = True
                self._say("Plnd: Frame not supported")
            self.targets["refused"] += 1
            return None
        if m.position_valid:
            if not m.distance > 0:
                self.targets["refused"] += 1
                return None
            los = np.array([m.x, m.y, m.z]) / m.distance
        else:
            los = np.array([-math.tan(m.angle_y), math.tan(m.angle_x), 1.0])
            los /= np.linalg.norm(los)
        if m.frame == mav.MAV_FRAME_BODY_FRD:  # body -> local (level flight: the heading only)
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            los = np.array([c * los[0] - s * los[1], s * los[0] + c * los[1], los[2]])
        height = -self.position[2]
        ground = (self.position[:2] + los[:2] * height / los[2] if los[2] > 0 and height > 0
                  else self.position[:2])  # on the ground, or looking up: the sight meets nothing
        return self._accept_target(ground, self.now())

    def _accept_target(self, xy: np.ndarray, stamp: float) -> None:
        self.target = (xy, stamp)
        self.targets["accepted"] += 1
        self.targets["times"].append(self.now())

    def _on_timesync(self, m) -> None:
        now_ns = round(self.now() * 1e9)
        if m.tc1 == 0:
            self.mav.timesync_send(now_ns, m.ts1)
        else:  # the answer to our request: the companion's clock against ours, half the round trip
            self.offset_ns = m.tc1 - (m.ts1 + now_ns) // 2

    # -- dynamics ----------------------------------------------------------------------------------

    def _target_valid(self) -> bool:
        if self.target is None:
            return False
        age = self.now() - self.target[1]
        return age <= (PLD_BTOUT if self.kind == "px4" else ARDU_LOS_TIMEOUT)

    def _move(self, goal: np.ndarray, dt: float, vh: float, vv: float) -> None:
        d = goal - self.position
        h = math.hypot(d[0], d[1])
        step_h = min(h, vh * dt)
        if h > 0:
            self.position[:2] += d[:2] / h * step_h
        self.position[2] += float(np.clip(d[2], -vv * dt, vv * dt))

    def _step(self, dt: float) -> None:
        if self.landed == mav.MAV_LANDED_STATE_ON_GROUND:
            return
        now = self.now()
        in_control = self.mode in (PX4_OFFBOARD, COPTER_GUIDED)
        lost = not self.setpoint_times or now - self.setpoint_times[-1] > COM_OF_LOSS_T
        if self.mode == PX4_OFFBOARD and lost:
            self._set_mode(PX4_HOLD, "offboard lost (COM_OF_LOSS_T): failsafe Hold")
            in_control = False
        if in_control and self.setpoint is not None:
            goal, self.yaw = self.setpoint[0], self.setpoint[1]
            self._move(goal, dt, self.speed_h, self.speed_v)
        elif self.mode in (PX4_PRECLAND, COPTER_LAND):
            self._land(dt)
        else:
            self._move(self.hold, dt, self.speed_h, self.speed_v)

    def _land(self, dt: float) -> None:
        valid = self._target_valid()
        if not valid:
            self.targets["lost"] += 1
        goal = self.position.copy()
        goal[2] = 0.0
        if valid:
            goal[:2] = self.target[0]
            off = math.dist(goal[:2], self.position[:2])
            if self.kind == "px4" and off > PLD_HACC_RAD:  # over the target first, then down
                goal[2] = self.position[2]
        self._move(goal, dt, self.speed_h, self.land_speed)
        if self.position[2] >= 0.0:
            self.position[2] = 0.0
            self.landed = mav.MAV_LANDED_STATE_ON_GROUND
            self.log.append((self.now(), f"touchdown at {self.position.round(3).tolist()}"))

    # -- telemetry ---------------------------------------------------------------------------------

    def _telemetry(self, tick: int) -> None:
        ms = round(self.now() * 1e3)
        if tick % 50 == 0:
            autopilot = mav.MAV_AUTOPILOT_PX4 if self.kind == "px4" else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
            self.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, autopilot,
                                    mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
                                    self.mode, mav.MAV_STATE_ACTIVE)
            self.mav.timesync_send(0, round(self.now() * 1e9))
        if tick % 5 == 0:
            self.mav.attitude_send(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0)
        if tick % 10 == 0:
            self.mav.extended_sys_state_send(mav.MAV_VTOL_STATE_UNDEFINED, self.landed)
        if tick % 2 == 0:
            x, y, z = (float(v) for v in self.position)
            self.mav.local_position_ned_send(ms, x, y, z, 0.0, 0.0, 0.0)

    def _run(self) -> None:
        tick, dt = 0, 0.02
        last = self.now()
        while not self._stop.is_set():
            self._receive()
            now = self.now()
            self._step(now - last)
            last = now
            if self.peer is not None:  # telemetry from the first message heard on
                self._telemetry(tick)
                tick += 1
            self._stop.wait(dt)

    @property
    def failsafes(self) -> list[tuple[float, str]]:
        """The failsafes it took (time s, what), e.g. offboard lost after COM_OF_LOSS_T without a setpoint."""
        return [(t, why) for t, why in self.log if "failsafe" in why]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()
