"""What a mission tells its listeners as it flies: one small frozen dataclass per kind of event.

A mission's ``progress`` callback gets one :class:`MissionEvent` at a time (``progress(event)``); the
listeners (the ``landsite fly`` printer, the flight recorder, the autopilot link, the MCAP log)
read its fields by name and choose by type. In the order a mission emits them:

* :class:`Started` -- what is about to fly; :class:`Building` -- before the world is built;
  :class:`Ready` -- the simulator is built (its listeners may start); :class:`Resuming` -- a saved
  mission is being replayed;
* :class:`BatchPlanned` -- the planner planned a batch; :class:`Waypoint` -- a leg was flown;
  :class:`Captured` -- a frame was taken; :class:`FrameDone` -- the frame was processed;
  :class:`LevelDone` -- a batch's level was closed; :class:`Decision` -- the planner changed state;
  :class:`Landing` -- a site was declared, before the drone flies over it and lands;
* :class:`Ended` -- the mission is over.

:attr:`MissionEvent.name` is each kind's short name, as it appears in the listeners' logs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar


@dataclass(frozen=True)
class MissionEvent:
    """A mission event; its kind is its class (and :attr:`name`)."""

    name: ClassVar[str] = ""


@dataclass(frozen=True)
class Started(MissionEvent):
    """What is about to fly: the seed, strategy and sensor, whether the strategy reads the network,
    and the strategy's own description (plain JSON-able numbers, ``Strategy.describe``)."""

    name: ClassVar[str] = "start"
    seed: int
    strategy: str
    sensor: str
    uses_network: bool
    description: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Building(MissionEvent):
    """The world is about to be built (it may take a while)."""

    name: ClassVar[str] = "build"


@dataclass(frozen=True)
class Ready(MissionEvent):
    """The simulator is built and reset: listeners that talk to it (a recorder, an autopilot) start."""

    name: ClassVar[str] = "ready"
    sim: Any


@dataclass(frozen=True)
class Resuming(MissionEvent):
    """A saved mission is being replayed up to where it stopped."""

    name: ClassVar[str] = "resume"


@dataclass(frozen=True)
class BatchPlanned(MissionEvent):
    """The planner planned a batch: its record (batch, level, altitude_m, kind, captures, and the
    planner's numbers behind it, e.g. required, candidates, estimated_time_s, budget_s, budget_cut)."""

    name: ClassVar[str] = "batch"
    record: dict


@dataclass(frozen=True)
class Waypoint(MissionEvent):
    """A leg was flown: the time (s) and navigation position (m) at its end, its target (m), the yaw (rad)."""

    name: ClassVar[str] = "waypoint"
    t: float
    position: tuple[float, float, float]
    target: tuple[float, float, float]
    yaw: float


@dataclass(frozen=True)
class Captured(MissionEvent):
    """A frame was taken; ``sensed``: it went to the sensing pipeline, at ``level`` (1-based, or None)."""

    name: ClassVar[str] = "capture"
    frame: Any
    sensed: bool
    level: int | None


@dataclass(frozen=True)
class FrameDone(MissionEvent):
    """A frame was processed: its id, purpose, navigation position (m) and time (s), and where the
    strategy says them, the planner's state after it and the number of frames so far."""

    name: ClassVar[str] = "frame"
    frame_id: int
    purpose: str
    x: float
    y: float
    altitude: float
    t: float
    state: str | None = None
    frames: int | None = None


@dataclass(frozen=True)
class LevelDone(MissionEvent):
    """A batch's level was closed: its index (0-based), the trials it committed, the time (s), and
    the evidence after them: Pr(K > kappa) (rows, cols) and the belief grid."""

    name: ClassVar[str] = "level_closed"
    level: int
    trials: int
    t: float
    exceedance: Any
    belief: Any


@dataclass(frozen=True)
class Decision(MissionEvent):
    """The planner changed state: from (``source``), event and to (``target``): the state machine's
    names; why (a sentence), and where the strategy logs them, the flight time (s) and the numbers
    that caused it."""

    name: ClassVar[str] = "decision"
    source: str
    event: str
    target: str
    why: str
    time_s: float | None = None
    numbers: dict = field(default_factory=dict)

    @classmethod
    def of(cls, entry: dict) -> Decision:
        """The event of one entry of a planner's transition log (``from``, ``event``, ``to``, ``why``,
        ``time_s`` and its numbers)."""
        rest = {k: v for k, v in entry.items() if k not in ("from", "event", "to", "why", "time_s")}
        return cls(entry["from"], entry["event"], entry["to"], entry["why"], float(entry["time_s"]), rest)


@dataclass(frozen=True)
class Landing(MissionEvent):
    """A site was declared: its centre (m), its P(touchdown footprint safe) and P(site clear) (None:
    not measured), the time (s) and its edge (m)."""

    name: ClassVar[str] = "landing"
    x: float
    y: float
    p_footprint: float
    p_clear: float | None
    t: float
    size_m: float


@dataclass(frozen=True)
class Ended(MissionEvent):
    """The mission is over, with this outcome (a state of the state machine, e.g. ``landed``; None
    for a replay of a recording, which flies nothing)."""

    name: ClassVar[str] = "end"
    outcome: str | None


#: A mission's progress callback.
Progress = Callable[[MissionEvent], None]


def ignore(event: MissionEvent) -> None:
    """The progress callback that listens to nothing."""
