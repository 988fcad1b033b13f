"""Simulators behind one interface: the protocol, its conformance check, and the adapters.

``protocol`` defines :class:`Simulator`, the report types and :func:`check_simulator`; ``embedded``
is the procedural city, ``airsim`` a running AirSim (its NED conventions converted by ``ned``).
``recording`` writes and replays what a flight saw; ``mavlink`` is the link to an autopilot (PX4,
ArduPilot) and ``autopilot`` a simulator flown through it. Adapters are imported from their own modules
(``landsite.sim.embedded``), so that importing this package loads no renderer and no optional client.
"""

from landsite.sim.protocol import FlightReport, Simulator, TouchdownReport, check_simulator

__all__ = ["FlightReport", "Simulator", "TouchdownReport", "check_simulator"]
