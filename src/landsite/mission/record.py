"""The mission record: what one mission did, whatever strategy flew it (``mission.json``).

Every strategy's mission (the descent, ``landsite.mission.run.Mission``; PX4's planner,
``landsite.mission.geometric_run.GeometricMission``; the omniscient floor,
``landsite.app.omniscient.fly_omniscient``) ends by building one :class:`MissionRecord`: the same
named fields with the same meaning, and under ``details`` the parts only that strategy has (the
descent's batches, phases and reasons). The record holds no truth: ``site_safe`` is None in it, and
the evaluator (``landsite.app.verdict.judge``) adds the verdicts to its JSON object, which is what
``mission.json``, the evaluation's rows and the report read.

>>> r = MissionRecord("landed", 3, "oracle", "0123abcd", (10.0, 20.0),
...                   flight_totals((42.0, 120.0, 9000.0), 6), compute_times({"plan": 0.5}), [])
>>> list(r.as_json())[:8]
['outcome', 'seed', 'sensor', 'weights_sha256', 'belief', 'config_digest', 'site', 'site_safe']
>>> r.as_json()["compute_s"]
{'plan': 0.5, 'total': 0.5}
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from landsite.errors import InputError
from landsite.mission.latency import ComputerClock, flight_fields

#: The keys every record's ``flight`` holds: time (s), path length (m), energy (J), frames captured.
FLIGHT_KEYS = ("time_s", "path_length_m", "energy_j", "frames")


def plain_json(x):
    """numpy scalars and arrays -> plain Python, recursively; non-finite floats -> None (for JSON)."""
    if isinstance(x, dict):
        return {str(k): plain_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain_json(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating | float):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def config_digest(cfg) -> str:
    """16 hex digits identifying a configuration (every value of it): the same digest, the same
    missions for the same seeds."""
    return hashlib.sha256(json.dumps(plain_json(cfg.model_dump()), sort_keys=True).encode()).hexdigest()[:16]


def flight_totals(odometry: Sequence[float], frames: int, computer: ComputerClock | None = None) -> dict:
    """A record's ``flight``: the odometry (time s, path m, energy J), the frames captured and, with
    a flight computer's clock, its latency and the seconds of processing and of waiting."""
    t, d, e = (float(v) for v in odometry)
    return {"time_s": t, "path_length_m": d, "energy_j": e, "frames": int(frames), **flight_fields(computer)}


def compute_times(timings: dict[str, float]) -> dict[str, float]:
    """A record's ``compute_s``: each stage's seconds and their total, to 0.1 ms."""
    return {**{k: round(v, 4) for k, v in timings.items()}, "total": round(sum(timings.values()), 4)}


@dataclass
class MissionRecord:
    """One flown mission, before the evaluator's verdicts.

    Attributes
    ----------
    outcome : str
        The end state: ``landed``, ``no_site``, ``aborted``, ``collision`` (and ``land`` for a
        descent cut off over its site).
    seed, sensor, config_digest : int, str, str
        What flew: the mission's seed, the sensor by name (``depth`` and ``truth`` for the strategies
        without a network) and the configuration's digest (:func:`config_digest`).
    destination : (2,) float
        The destination (x, y) m.
    flight : dict
        :func:`flight_totals`.
    compute_s : dict
        :func:`compute_times`.
    trajectory : list of [t, x, y, z]
        Navigation positions (s, m); the true touchdown point is ``touchdown["true"]``.
    weights_sha256, belief : str or None
        A learned sensor's weights and the belief model (None where there is none).
    site, touchdown : dict or None
        The declared site (cells, centre m, score, declared_time_s) and the touchdown report
        (``TouchdownReport.as_record``); None without.
    error : str or None
        Why the mission ended early, in words.
    decisions : dict
        The strategy's decision log (transitions, batches, sites; or hover points and why).
    details : dict
        What only this strategy has, under keys of their own (none of the fields above).
    """

    outcome: str
    seed: int
    sensor: str
    config_digest: str
    destination: Sequence[float]
    flight: dict
    compute_s: dict
    trajectory: list
    weights_sha256: str | None = None
    belief: str | None = None
    site: dict | None = None
    touchdown: dict | None = None
    error: str | None = None
    decisions: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.outcome, str) and self.outcome):
            raise InputError(f"a mission record's outcome must be a state's name, got {self.outcome!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise InputError(f"a mission record's seed must be an integer >= 0, got {self.seed!r}")
        missing = [k for k in FLIGHT_KEYS if k not in self.flight]
        if missing or "total" not in self.compute_s:
            raise InputError(f"a mission record's flight needs {', '.join(FLIGHT_KEYS)} and its compute_s "
                             f"a total; missing {', '.join(missing) or 'total'}")
        if len(self.destination) != 2:
            raise InputError(f"a mission record's destination is (x, y) m, got {self.destination!r}")
        clash = sorted(set(self.details) & {*self.__dataclass_fields__, "site_safe"})
        if clash:
            raise InputError(f"a mission record's details repeat its fields: {', '.join(clash)}")

    def as_json(self) -> dict:
        """The record as ``mission.json``'s object (plain JSON values): the common fields,
        ``site_safe`` None until the evaluator's verdict, the strategy's own parts, the trajectory."""
        return plain_json({
            "outcome": self.outcome, "seed": int(self.seed), "sensor": self.sensor,
            "weights_sha256": self.weights_sha256, "belief": self.belief, "config_digest": self.config_digest,
            "site": self.site, "site_safe": None, "touchdown": self.touchdown,
            "destination": list(self.destination), "error": self.error, "decisions": self.decisions,
            "flight": self.flight, "compute_s": self.compute_s, **self.details, "trajectory": self.trajectory,
        })
