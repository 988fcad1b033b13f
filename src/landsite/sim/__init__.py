"""Simulators behind one interface: the adapters and their conformance check.

The interface, :class:`Simulator` and its report types, is the mission's
(:mod:`landsite.mission.simulator`); ``conformance`` holds :func:`check_simulator`; ``embedded``
is the procedural city, ``airsim`` a running AirSim (its NED conventions converted by ``ned``).
``recording`` writes and replays what a flight saw; ``mavlink`` is the link to an autopilot (PX4,
ArduPilot) and ``autopilot`` a simulator flown through it. Adapters are imported from their own modules
(``landsite.sim.embedded``), so that importing this package loads no renderer and no optional client.
"""

from landsite.mission.simulator import FlightReport, Simulator, TouchdownReport
from landsite.sim.conformance import check_simulator

__all__ = ["FlightReport", "Simulator", "TouchdownReport", "check_simulator"]
