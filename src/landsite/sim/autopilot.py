"""A mission flown through an autopilot: the autopilot flies the drone, a world simulator plays its
camera and its truth.

:class:`AutopilotSimulator` is a :class:`~landsite.mission.simulator.Simulator` over two parts: an
:class:`~landsite.sim.mavlink.Autopilot` link (PX4 or ArduPilot over MAVLink) that flies every leg
and the landing, and a world (the embedded city, AirSim) that flies the same legs so that its
camera sees what the drone sees there and its truth judges where it lands:

* ``reset(seed)`` resets the world, waits for the autopilot (heartbeat, local position), streams its
  own position as the setpoint, takes offboard control (PX4 OFFBOARD, ArduPilot GUIDED) and flies it
  to the world's start;
* ``fly_to`` streams the leg's end as the setpoint and waits until the autopilot's LOCAL_POSITION_NED
  is within ``mavlink.acceptance_m`` of it; then the world flies the leg (its clock, path, energy and
  collision report are the FlightReport);
* ``capture`` is the world's, the autopilot holding at the last setpoint;
* the site, once the mission declares it (the ``"landing"`` progress event, :meth:`listen`), is
  streamed as LANDING_TARGET from then until the touchdown; ``land`` flies over it, commands the
  precision landing and waits for the autopilot's touchdown (EXTENDED_SYS_STATE), then the world
  lands for the TouchdownReport; :attr:`touchdown` is where the autopilot came down.

Time and position are the world's, kept where the autopilot flew (within ``mavlink.acceptance_m``);
the wall-clock pace is the autopilot's. Resuming a mission flies its legs again.
"""

from __future__ import annotations

import numpy as np

from landsite.config import Config
from landsite.errors import GeometryError, InputError, SimulatorError
from landsite.mission.events import Landing, MissionEvent
from landsite.mission.simulator import FlightReport, TouchdownReport
from landsite.sim.mavlink import Autopilot, handoff_origin
from landsite.sim.ned import NedFrame, yaw_to_ned
from landsite.validate import finite_vector


class AutopilotSimulator:
    """A drone flown by an autopilot over MAVLink, seen and judged by ``world`` (see the module
    docstring).

    Parameters
    ----------
    cfg : Config
        ``mavlink`` (connection, autopilot, origin, timeouts) is used.
    world : Simulator
        The camera's and the truth's world, flying the same legs.
    connection : str, optional
        The pymavlink connection (default ``mavlink.connection``).

    Attributes
    ----------
    grid, intrinsics : the world's
    ned : NedFrame, the autopilot's local NED frame in landsite's world
    link : Autopilot
    touchdown : (3,) float or None, where the autopilot touched down (m, landsite's world)
    """

    def __init__(self, cfg: Config, world, connection: str | None = None) -> None:
        if not isinstance(cfg, Config):
            raise InputError(f"cfg must be a landsite Config, got {type(cfg).__name__}")
        self.cfg, self.world = cfg, world
        self.grid, self.intrinsics = world.grid, world.intrinsics
        self.ned = NedFrame(handoff_origin(cfg, world.grid))
        self._prior = world.prior_map()
        self.link = Autopilot(cfg, self.ned, connection)
        self.touchdown: np.ndarray | None = None
        self._yaw = 0.0  # the heading streamed (rad, NED)
        self._started = False

    # -- the world's state ------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Mission clock (s) since the last reset (the world's)."""
        return self.world.time

    @property
    def position(self) -> np.ndarray:
        """(3,) the navigation's position (m): the world's, where the autopilot flew."""
        return self.world.position

    @property
    def odometry(self) -> tuple[float, float, float]:
        """(flight time s, path length m, energy J) since the last reset (the world's)."""
        return self.world.odometry

    def prior_map(self):
        """The operator's prior map (the world's)."""
        return self._prior

    # -- flying through the autopilot ------------------------------------------------------------

    def reset(self, seed: int) -> None:
        """Reset the world; take offboard control of the autopilot and fly it to the world's start."""
        self.world.reset(seed)
        self.touchdown = None
        if not self._started:
            here = self.link.start()
            self.link.take_control(here, self._yaw)
            self._started = True
        if self.link.on_ground:
            raise SimulatorError("the autopilot reports the drone on the ground: a mission through the "
                                 "autopilot starts in the air (take off first)")
        self._go(np.asarray(self.world.position, dtype=np.float64))

    def _go(self, target_enu: np.ndarray) -> None:
        self.link.go(self.ned.to_ned(target_enu), self._yaw, self.cfg.mavlink.leg_timeout_s)

    def fly_to(self, position, yaw: float | None = None) -> FlightReport:
        """The autopilot flies to ``position`` (3,) m, turning to ``yaw`` rad (None keeps the heading);
        then the world flies the leg, whose report this is."""
        p = finite_vector("fly_to position", position, 3)
        if p[2] <= 0:
            raise GeometryError(f"fly_to target {p.tolist()} is at or below the ground (z <= 0 m)")
        if yaw is not None:
            self._yaw = yaw_to_ned(float(yaw))
        self._go(p)
        return self.world.fly_to(p, yaw)

    def capture(self):
        """The world's capture, the autopilot holding where it flew."""
        return self.world.capture()

    def declare(self, x: float, y: float, probabilities: dict[str, float] | None = None) -> None:
        """Stream the site centre (x, y) m, on the prior map's surface, as the landing target from now
        until the touchdown, with its probabilities by MAVLink name (``LS_FOOT_P``: P(touchdown
        footprint safe), ``LS_CLEAR_P``: P(site clear); none for a site declared without)."""
        g = self._prior.grid
        i, j, inside = g.world_to_cell(x, y)
        z = float(np.asarray(self._prior.height)[int(i), int(j)]) if bool(inside) else 0.0
        self.link.declare(self.ned.to_ned(np.array([x, y, z], dtype=np.float64)), probabilities)

    def listen(self, event: MissionEvent) -> None:
        """A mission progress listener: the declaration (a Landing event) starts the landing target."""
        if isinstance(event, Landing):
            values = {"LS_FOOT_P": event.p_footprint, "LS_CLEAR_P": event.p_clear}
            self.declare(event.x, event.y, {k: v for k, v in values.items() if v is not None})

    def land(self, position) -> TouchdownReport:
        """Fly over ``position`` (x, y) m at the current altitude, land there precisely through the
        autopilot (the landing target streamed until its touchdown), then land the world."""
        xy = finite_vector("land position", position, 2)
        if not self.link.declared:  # no declaration came: the point asked is the target
            self.declare(float(xy[0]), float(xy[1]), None)
        self._go(np.array([xy[0], xy[1], float(self.world.position[2])]))
        down = self.link.land(self.cfg.mavlink.leg_timeout_s)
        self.touchdown = self.ned.to_enu(down)
        return self.world.land(xy)

    # -- truth: the world's ------------------------------------------------------------------------

    def truth(self, frame):
        """TRUTH: the world's class coverage of ``frame``."""
        return self.world.truth(frame)

    def touchdown_truth(self, touchdown):
        """TRUTH: the world's verdict on the touchdown footprint."""
        return self.world.touchdown_truth(touchdown)

    def cells_truth(self, cells, timestamp: float, tests: bool = False):
        """TRUTH: the world's verdict on belief-grid cells at a past time (each test's with ``tests``)."""
        return self.world.cells_truth(cells, timestamp, tests)

    def square_truth(self, x: float, y: float, half_size: float, timestamp: float, tests: bool = False):
        """TRUTH: the world's verdict on a square of ground at a past time (each test's with ``tests``)."""
        return self.world.square_truth(x, y, half_size, timestamp, tests)

    def seen_ground(self, x: float, y: float, timestamp: float):
        """TRUTH: where the world's last view before ``timestamp`` saw the ground at (x, y)."""
        return self.world.seen_ground(x, y, timestamp)

    def close(self) -> None:
        """Close the link (the autopilot keeps flying on its own failsafe from here)."""
        self.link.close()

