"""Simulators behind one interface: the protocol, its conformance check, and the adapters.

``protocol`` defines :class:`Simulator`, the report types and :func:`check_simulator`; ``embedded``
is the procedural city. Adapters are imported from their own modules (``landsite.sim.embedded``), so
that importing this package loads no renderer.
"""

from landsite.sim.protocol import FlightReport, Simulator, TouchdownReport, check_simulator

__all__ = ["FlightReport", "Simulator", "TouchdownReport", "check_simulator"]
