"""The levels of a mission, built once from the configuration and validated once.

A :class:`Level` is everything one altitude of the descent is: its altitude h_n (m), its flight-time
budget (s), and its sensor model -- the GBD dependence theta, the hit rate d = Pr(success | safe)
and the false-alarm rate f = Pr(success | unsafe) of its trials -- for every prior label, since a
calibration may fit the rates of a group of labels (grass, say) apart from the rest
(``[sensing.groups.<name>]``). :func:`build_levels` makes them from plain numbers and checks every
rule of a set of levels: strictly decreasing altitudes more than twice the level tolerance apart
(:func:`check_altitudes`, the one check of the altitudes, which the configuration, the planner's spec
and the ledger call on the altitudes they are given), one value per level (or one for all),
0 <= theta < 1 and 0 <= f < d <= 1 at every level and for every group. :func:`levels_of` gives the
levels of a :class:`~landsite.config.Config`; the ledger, the belief updates, the planner and the
reachability table all take their levels from it.

>>> lv = build_levels([100.0, 40.0], [60.0], theta=0.3, hit=[0.8, 0.9], false_alarm=0.1)
>>> [(round(l.altitude), l.budget_s, l.rates.hit) for l in lv]
[(100, 60.0, 0.8), (40, 60.0, 0.9)]
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from landsite.errors import InputError
from landsite.labels import BY_NAME, NUM_CLASSES
from landsite.validate import check_sensor, finite_number

#: Belief models: the GBD with the configured sensor model, or the paper's conjugate Beta-Binomial.
BELIEFS = ("gbd", "binomial")


@dataclass(frozen=True)
class Rates:
    """A sensor model at one level: GBD dependence, hit rate, false-alarm rate."""

    theta: float
    hit: float
    false_alarm: float

    def __post_init__(self) -> None:
        for name in ("theta", "hit", "false_alarm"):
            object.__setattr__(self, name, finite_number(name, getattr(self, name)))
        check_sensor(self.theta, self.hit, self.false_alarm)


@dataclass(frozen=True)
class Level:
    """One level of the descent.

    Attributes
    ----------
    altitude : float
        h_n (m).
    budget_s : float
        Flight-time budget of the level (s).
    rates : Rates
        The sensor model of the labels in no group.
    groups : tuple of (name, label ids, Rates)
        The sensor model of each group of prior labels fitted apart.
    """

    altitude: float
    budget_s: float
    rates: Rates
    groups: tuple[tuple[str, tuple[int, ...], Rates], ...] = ()

    def __post_init__(self) -> None:
        a = finite_number("level altitude", self.altitude)
        if not a > 0:
            raise InputError(f"level altitude must be > 0 m, got {self.altitude!r}")
        b = finite_number(f"budget of the level at {a:g} m", self.budget_s)
        if not b > 0:
            raise InputError(f"the budget of the level at {a:g} m must be > 0 s, got {self.budget_s!r}")
        object.__setattr__(self, "altitude", a)
        object.__setattr__(self, "budget_s", b)

    def table(self) -> np.ndarray:
        """(NUM_CLASSES, 3) float64: (theta, hit, false_alarm) of a cell of each prior label id."""
        out = np.tile([self.rates.theta, self.rates.hit, self.rates.false_alarm], (NUM_CLASSES, 1))
        for _, ids, r in self.groups:
            out[list(ids)] = (r.theta, r.hit, r.false_alarm)
        return out

    def rates_for(self, labels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta, hit, false_alarm), each (n,), of cells with prior label ids ``labels`` (n,)."""
        t = self.table()[np.asarray(labels, dtype=np.int64)]
        return t[:, 0], t[:, 1], t[:, 2]

    def rates_of(self, label: str) -> Rates:
        """The sensor model of one prior label (by name)."""
        lid = BY_NAME[label].id if label in BY_NAME else None
        if lid is None:
            raise InputError(f"unknown label name {label!r}")
        for _, ids, r in self.groups:
            if lid in ids:
                return r
        return self.rates


#: Why a sensor-model list may have the wrong length: the shipped rates are per default level.
_CALIBRATED_HINT = ("the shipped rates are calibrated per default level: give yours (or one for all) or "
                    "run `landsite calibrate`")


def _per_level(name: str, value, altitudes: Sequence[float], hint: str = "") -> list[float]:
    n = len(altitudes)
    values = list(value) if isinstance(value, list | tuple | np.ndarray) else [value]
    if len(values) == 1:
        values = values * n
    if len(values) != n:
        raise InputError(f"{name} has {len(values)} entries but the mission has {n} levels ({name} = "
                         f"{_plain(values)}, mission.levels = {_plain(altitudes)})"
                         + (f"; {hint}" if hint else ": give one per level or a single number"))
    return [finite_number(name, v) for v in values]


def _plain(values) -> str:
    """``values`` as a short list of plain numbers (no numpy reprs)."""
    try:
        return "[" + ", ".join(f"{float(v):g}" for v in values) + "]"
    except (TypeError, ValueError):
        return repr(list(values))


def check_altitudes(altitudes: Sequence[float], tolerance: float | None = None,
                    name: str = "mission.levels") -> tuple[float, ...]:
    """The level altitudes (m) as floats, checked against their rule: at least one (the confirm
    level), each finite and > 0 m, strictly decreasing, and, given the level ``tolerance`` (m),
    neighbours more than twice it apart (else a frame could belong to two levels).

    >>> check_altitudes([100, 40.0], tolerance=3.0)
    (100.0, 40.0)
    >>> check_altitudes([40.0, 100.0])
    Traceback (most recent call last):
    ...
    landsite.errors.InputError: mission.levels = [40.0, 100.0]: altitudes must be strictly decreasing

    Raises
    ------
    InputError
        Naming ``name`` and the altitudes, or the two levels too close together.
    """
    alts = tuple(finite_number(f"{name} altitude", a) for a in altitudes)
    if not alts:
        raise InputError(f"{name} is empty: at least the confirm level is needed")
    if any(a <= 0 for a in alts):
        raise InputError(f"{name} = {list(alts)!r}: every altitude must be > 0 m")
    for a, b in itertools.pairwise(alts):
        if not b < a:
            raise InputError(f"{name} = {list(alts)!r}: altitudes must be strictly decreasing")
        if tolerance is not None and a - b <= 2.0 * tolerance:
            raise InputError(f"{name} {a:g} m and {b:g} m are not more than twice sensing.level_tolerance"
                             f" = {tolerance:g} m apart: a frame could belong to both")
    return alts


def build_levels(altitudes: Sequence[float], budgets, *, theta, hit, false_alarm,
                 groups: Mapping[str, Mapping] | None = None, belief: str = "gbd",
                 tolerance: float | None = None) -> tuple[Level, ...]:
    """The levels of a mission, checked (see the module docstring).

    Parameters
    ----------
    altitudes : sequence of float
        h_1 > ... > h_L (m).
    budgets : float or sequence of float
        Flight-time budget of each level (s), or one for all.
    theta, hit, false_alarm : float or sequence of float
        The sensor model of each level (or one for all), for labels in no group.
    groups : mapping of name -> {"labels": [names], "theta": ..., "hit": ..., "false_alarm": ...}
        Groups of prior labels with their own rates (a missing rate is the default one).
    belief : {"gbd", "binomial"}
        "binomial" is the paper's conjugate update: theta 0, hit 1, false alarm 0 everywhere, whatever
        the rates say.
    tolerance : float, optional
        The level tolerance (m): neighbouring levels must be more than twice it apart.

    Raises
    ------
    InputError
        Naming the level, the group and the value that break a rule.
    """
    if belief not in BELIEFS:
        raise InputError(f"belief model must be one of {', '.join(BELIEFS)}, got {belief!r}")
    alts = list(check_altitudes(altitudes, tolerance))
    buds = _per_level("mission.level_budget_s", budgets, alts)
    default = _rates("sensing", theta, hit, false_alarm, alts, belief)
    grouped: list[tuple[str, tuple[int, ...], list[Rates]]] = []
    seen: dict[int, str] = {}
    for name, g in (groups or {}).items():
        labels = list(g.get("labels", []))
        if not labels:
            raise InputError(f"sensing group {name!r} names no labels")
        ids = []
        for lab in labels:
            if lab not in BY_NAME:
                raise InputError(f"sensing group {name!r}: unknown label name {lab!r}; known labels: "
                                 f"{', '.join(BY_NAME)}")
            lid = BY_NAME[lab].id
            if lid in seen:
                raise InputError(f"label {lab!r} is in two sensing groups, {seen[lid]!r} and {name!r}")
            seen[lid] = name
            ids.append(lid)
        rates = _rates(f"sensing.groups.{name}", g.get("theta", theta), g.get("hit", hit),
                       g.get("false_alarm", false_alarm), alts, belief)
        grouped.append((name, tuple(sorted(ids)), rates))
    return tuple(Level(alts[k], buds[k], default[k], tuple((nm, ids, r[k]) for nm, ids, r in grouped))
                 for k in range(len(alts)))


def _rates(where: str, theta, hit, false_alarm, altitudes: Sequence[float], belief: str) -> list[Rates]:
    if belief == "binomial":
        return [Rates(0.0, 1.0, 0.0)] * len(altitudes)
    cols = [_per_level(f"{where}.{name}", v, altitudes, _CALIBRATED_HINT) for name, v in
            (("theta", theta), ("hit", hit), ("false_alarm", false_alarm))]
    out = []
    for k, (t, d, f) in enumerate(zip(*cols, strict=True)):
        if not f < d:
            raise InputError(f"level {k + 1}: {where}.false_alarm = {f!r} must be below {where}.hit = {d!r}")
        try:
            out.append(Rates(t, d, f))
        except InputError as exc:
            raise InputError(f"level {k + 1}: {where}: {exc}") from None
    return out


def levels_of(cfg) -> tuple[Level, ...]:
    """The levels a :class:`~landsite.config.Config`'s missions fly: ``mission.levels`` at or below
    ``mission.ceiling_m``, with their ``level_budget_s`` and the sensor model of ``sensing`` (and its
    groups) for ``mission.belief``. Every rule of :func:`build_levels` is checked over all the
    configured levels, flown or not. A validated Config built them once and keeps them: this
    returns that tuple."""
    kept = getattr(cfg, "_levels", ())
    if kept:
        return kept
    m, s = cfg.mission, cfg.sensing
    levels = build_levels(m.levels, m.level_budget_s, theta=s.theta, hit=s.hit, false_alarm=s.false_alarm,
                          groups={k: {f: v for f, v in g.model_dump().items() if v is not None}
                                  for k, g in s.groups.items()}, belief=m.belief,
                          tolerance=s.level_tolerance)
    return tuple(lv for lv in levels if lv.altitude <= m.ceiling_m)
