"""The drone waits for its own computer: each frame's processing latency, charged to the mission
clock before the decision that needs the frame.

The flight computer takes ``latency_s`` (``flight.processing_latency_s``) from a capture to the
decision it feeds (segmentation, counts, trials, belief, plan: ``python -m benchmarks pipeline``
measures it). It works on one frame at a time, in the order they were taken, starting each when it
is captured or when the one before is done. A decision that needs frames waits for them, the drone
hovering in place: at the end of each batch of the descent (the next batch is planned from all of
its frames), and after every frame of the geometric planner (each frame decides the next move).
Between the captures of a batch the drone flies on to the next capture point, planned before the
batch began, while the computer works: that time overlaps with flying and costs nothing, and the
record says how much of the computing it hid (the survey, with its many captures, hides the most).
A confirm capture is the batch's only frame: its whole latency is waited.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from landsite.errors import InputError


@dataclass
class ComputerClock:
    """When the flight computer is done with the frames taken so far.

    Attributes
    ----------
    latency_s : float
        Processing time of one frame (s), >= 0.
    hover : callable(seconds) -> report
        The simulator's wait: hover in place that long (the report has ``collision`` and
        ``collision_at``, as a ``FlightReport``).
    busy_until : float
        Mission time (s) at which the last frame taken will be processed.
    computing_s, waited_s : float
        Seconds of processing so far, and of them the seconds the drone hovered waiting.
    """

    latency_s: float
    hover: Callable[[float], object]
    busy_until: float = 0.0
    computing_s: float = 0.0
    waited_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise InputError(f"processing latency must be a finite number >= 0 s, got {self.latency_s!r}")

    def captured(self, t: float) -> None:
        """A frame was captured at mission time ``t`` (s): the computer takes it after the ones before."""
        self.busy_until = max(self.busy_until, float(t)) + self.latency_s
        self.computing_s += self.latency_s

    def pending(self, now: float) -> float:
        """Seconds (>= 0) from ``now`` until every frame taken is processed."""
        return max(self.busy_until - float(now), 0.0)

    def wait(self, now: float):
        """Hover until every frame taken is processed; return (seconds waited, the hover's report or
        None when there was nothing to wait for)."""
        w = self.pending(now)
        if w <= 0.0:
            return 0.0, None
        self.waited_s += w
        return w, self.hover(w)

    def state(self) -> dict:
        """The clock's numbers, JSON-able (the saved mission state)."""
        return {"busy_until": self.busy_until, "computing_s": self.computing_s, "waited_s": self.waited_s}

    def restore(self, state: dict) -> None:
        """Take back the numbers of :meth:`state`."""
        try:
            values = {k: float(state[k]) for k in ("busy_until", "computing_s", "waited_s")}
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"saved computer clock is incomplete or corrupt: {exc!r}") from None
        if not all(math.isfinite(v) and v >= 0 for v in values.values()):
            raise InputError(f"saved computer clock holds {values}, not finite times >= 0 s")
        self.busy_until, self.computing_s, self.waited_s = (values[k] for k in ("busy_until", "computing_s",
                                                                                  "waited_s"))


def flight_fields(computer: ComputerClock | None) -> dict:
    """The entries of a mission record's ``flight`` for ``computer``: its latency, the seconds of
    processing and of waiting (none without a computer clock)."""
    if computer is None:
        return {}
    return {"processing_latency_s": computer.latency_s, "computing_s": computer.computing_s,
            "waited_s": computer.waited_s}

