"""The simulator interface: what the mission computer flies through, and what it gets back.

Every world landsite flies in — the embedded city, AirSim — is reached only through a
:class:`Simulator`: ``reset(seed)``, ``fly_to(position, yaw) -> FlightReport``,
``capture() -> Frame``, ``land(position) -> TouchdownReport``, ``odometry``, ``truth(frame)``,
``touchdown_truth(touchdown)`` and ``cells_truth(cells, timestamp)``. A Frame carries what the
drone senses and believes (the navigation pose), never truth; a TouchdownReport carries the true
touchdown point and the flight's bookkeeping, never a verdict. The truth methods are for the
evaluator (``landsite.app.verdict``) and the oracle sensor only: ``truth(frame)`` returns the
per-pixel class coverage of a capture (or None from a world without truth, e.g. AirSim with no
segmentation), ``touchdown_truth`` the verdict of ``landsite.world.truth``
on the true touchdown footprint, and ``cells_truth`` that of belief-grid cells at a past time (the
declared site, judged as it was when it was declared), or each of its tests; ``square_truth``
judges a square of ground the same way (a planner's own landing patch).

:func:`landsite.sim.conformance.check_simulator` is the conformance test of an adapter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from landsite.grid import Grid
from landsite.sensing.camera import Frame, Intrinsics


@dataclass(frozen=True)
class FlightReport:
    """What one ``fly_to`` cost, and whether it ended in a collision.

    Attributes
    ----------
    time : float, duration of the flight (s)
    distance : float, length of the path actually flown (m)
    energy : float, electrical energy spent (J)
    collision : bool, the flight hit the world (the mission is then over)
    collision_at : (x, y, z) true point of first contact (m), or None
    timestamp : float, mission clock at the end of the flight (s)
    position : (x, y, z) the navigation's position at the end (m)
    """

    time: float
    distance: float
    energy: float
    collision: bool
    collision_at: tuple[float, float, float] | None
    timestamp: float
    position: tuple[float, float, float]


@dataclass(frozen=True)
class TouchdownReport:
    """Where the drone truly touched down after ``land(position)``, and what the landing cost.

    Attributes
    ----------
    commanded : (x, y) where landing was asked (m)
    touchdown : (x, y, z) true touchdown point after the navigation error (m); for a collision on
        the way, the contact point
    error : float, horizontal distance between ``commanded`` and the true touchdown (m)
    time, distance, energy : float, cost of the approach and the descent (s, m, J)
    timestamp : float, mission clock at touchdown (s)
    collision : bool, the approach hit the world before the descent began

    No verdict: whether the footprint is safe is truth, asked of ``touchdown_truth`` by the evaluator.
    """

    commanded: tuple[float, float]
    touchdown: tuple[float, float, float]
    error: float
    time: float
    distance: float
    energy: float
    timestamp: float
    collision: bool

    def as_record(self, destination: tuple[float, float]) -> dict:
        """The ``touchdown`` entry of a mission record (JSON-able), with the true touchdown point's
        distance (m) from ``destination`` (x, y) m; no verdict."""
        x, y, _ = self.touchdown
        return {"commanded": [float(v) for v in self.commanded], "true": [float(v) for v in self.touchdown],
                "error_m": float(self.error), "collision": bool(self.collision),
                "time_s": float(self.timestamp),
                "distance_to_destination_m": float(math.hypot(x - destination[0], y - destination[1]))}


@runtime_checkable
class Simulator(Protocol):
    """The simulator interface every adapter implements.

    Attributes
    ----------
    grid : Grid, the belief grid over the area (cell size from the configuration)
    intrinsics : Intrinsics, of the downward camera
    time : float, mission clock (s) since the last ``reset``
    position : (3,) float, the navigation's current position (m)
    """

    grid: Grid
    intrinsics: Intrinsics

    @property
    def time(self) -> float: ...

    @property
    def position(self) -> np.ndarray: ...

    @property
    def odometry(self) -> tuple[float, float, float]:
        """(flight time s, path length m, energy J) since the last ``reset``."""

    def reset(self, seed: int) -> None:
        """Start a new mission: clock 0, drone at its start, randomness from ``seed``."""

    def fly_to(self, position, yaw: float | None = None) -> FlightReport:
        """Fly straight to ``position`` (3,) m (navigation frame), turning to ``yaw`` rad."""

    def capture(self) -> Frame:
        """One RGB-D capture at the current pose."""

    def land(self, position) -> TouchdownReport:
        """Fly to above ``position`` (x, y) m at the current altitude, descend and touch down."""

    def truth(self, frame: Frame) -> np.ndarray | None:
        """TRUTH: (C, H, W) float32 true class coverage of the pixels of ``frame`` (evaluator, oracle),
        or None when the simulator has no truth."""

    def touchdown_truth(self, touchdown) -> Any:
        """TRUTH (evaluator only): the verdict on the true footprint of the last touchdown.

        ``touchdown`` is the TouchdownReport of the last ``land`` (or its true touchdown point
        (x, y, z) m). Returns an object with ``safe`` (bool), ``failed`` (tuple of str) and
        ``majority_label`` (int), or None when the simulator cannot judge it.
        """

    def cells_truth(self, cells, timestamp: float, tests: bool = False
                    ) -> np.ndarray | dict[str, np.ndarray] | None:
        """TRUTH (evaluator only): (n,) bool, each belief-grid cell (flat ids ``cells``) truly safe
        at mission time ``timestamp`` s (0 <= timestamp <= ``time``), or None when the simulator
        cannot judge; with ``tests``, each truth test's (n,) bool by name (inside, landable,
        no_transient, flat, clear) instead, and ``hazards``: per cell, the names of the transient
        labels on it (vehicle, street_furniture, person)."""

    def square_truth(self, x: float, y: float, half_size: float, timestamp: float, tests: bool = False
                     ) -> np.ndarray | dict[str, np.ndarray] | None:
        """TRUTH (evaluator only): the square of half-size ``half_size`` m centred at (``x``, ``y``)
        m of the belief grid's frame (a planner's own landing patch) at mission time ``timestamp``,
        judged as ``cells_truth`` judges a cell: (1,) bool, or with ``tests`` its tests and hazards;
        None when the simulator cannot judge."""

    def seen_ground(self, x: float, y: float, timestamp: float) -> tuple[float, float] | None:
        """TRUTH (evaluator only): the true ground point (x, y) m that the drone's last view at or
        before mission time ``timestamp`` s put at (``x``, ``y``) m of the belief grid's frame (its
        navigation error then, attitude included): where a drone aiming there should come down.
        None when the simulator cannot tell."""

    def prior_map(self) -> Any:
        """The operator's prior map on ``grid``: ``.grid``, ``.label`` and ``.height`` (rows, cols)."""
