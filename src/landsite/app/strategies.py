"""The strategies the evaluation compares, each flown by the same simulator, sensor and evaluator on
the same seeds (``landsite evaluate --strategies ...``, ``landsite fly --strategy ...``).

=============  ==================================================================================
``ours``       the multi-resolution descent (:class:`landsite.mission.run.Mission`) with the GBD
               belief, default configuration
``binomial``   the same descent with the paper's own Beta-Binomial update: theta = 0, hit = 1,
               false alarm = 0, the conjugate update exactly as the paper states it
``single-high`` one level only, the survey level of the start altitude: survey around the
               destination, declare from those images alone, no descent (:class:`SingleLevel`)
``single-low`` one level only, the confirm level: cover the area around the destination at that
               altitude, nearest first, and land at the first site that passes
``geometric``  PX4-Avoidance's ``safe_landing_planner`` on the depth image alone: flat 0.25 m cells
               voted from a loiter 8 m above the ground, a square spiral when none fits
               (:mod:`landsite.mission.geometric`); no network, no labels. Its LAND waypoint is
               where a PX4 operator puts it: the prior map's nearest plaza or grass site to the
               destination
``geometric-centre`` the same, its LAND waypoint at the destination itself (the area centre)
``omniscient`` the floor: knows the truth, flies straight to the truly safe site nearest the
               destination and lands (:mod:`landsite.app.omniscient`)
=============  ==================================================================================

A strategy adapts the configuration (:meth:`Strategy.configure`), then flies one mission
(:meth:`Strategy.fly`) and hands back the truth-free record with the simulator it flew, for the
evaluator's verdict, and a writer of its outputs.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from landsite.errors import InputError
from landsite.mission import events


@dataclass
class Flight:
    """One flown mission: the simulator (for the evaluator), the truth-free record, and a writer
    ``write(out, judged_record) -> {name: path}`` of its outputs."""

    sim: object
    record: dict
    write: Callable[[Path, dict], dict[str, Path]]


class Strategy(abc.ABC):
    """One way to find a landing site (see the module docstring).

    Attributes
    ----------
    name : str
    summary : str
        One line for ``--help`` and the evaluation's summary.
    uses_network : bool
        Flies with a segmenter (``sensor``); False: flies without one, as :attr:`sensor`.
    sensor : str
        What a strategy without a network senses with ("depth", "truth").
    resumable : bool
        An interrupted mission continues with ``--resume`` (else it is flown again from scratch).
    outputs : tuple of str
        The files its writer may write into ``--out``: one set, replaced whole.
    """

    name = ""
    summary = ""
    uses_network = True
    sensor = ""
    resumable = False
    outputs: tuple[str, ...] = ("mission.json",)

    def configure(self, cfg, belief: str | None):
        """The configuration this strategy flies, from the user's (and a ``--belief`` override)."""
        if belief is not None:
            raise InputError(f"strategy {self.name!r} has no belief model to choose (--belief {belief})")
        return cfg

    def describe(self, cfg) -> dict:
        """What is about to fly, for the start message: plain JSON-able numbers."""
        return {}

    @abc.abstractmethod
    def fly(self, cfg, seed: int, *, sensor: str, simulator: str, state_dir: Path | None, progress,
            resume: bool) -> Flight:
        """Fly one mission from ``reset(seed)`` in ``simulator`` (a name of
        :data:`landsite.app.parts.SIMULATORS`); ``progress`` gets the mission's events
        (:mod:`landsite.mission.events`), among them Ready once the world is built."""


class Descent(Strategy):
    """The multi-resolution descent (:class:`~landsite.mission.run.Mission`) with a belief model."""

    uses_network = True
    resumable = True
    outputs = ("mission.json", "report.html", "descent.gif")

    def __init__(self, name: str, summary: str, belief: str | None) -> None:
        self.name, self.summary, self.belief = name, summary, belief

    def configure(self, cfg, belief: str | None):
        from landsite.config import replace

        if self.belief is not None and belief not in (None, self.belief):
            raise InputError(f"strategy {self.name!r} flies the {self.belief} belief; --belief {belief} "
                             f"contradicts it")
        chosen = self.belief or belief
        if chosen is None or chosen == cfg.mission.belief:
            return cfg
        return replace(cfg, mission={"belief": chosen})

    def describe(self, cfg) -> dict:
        from landsite.mission.reachability import check_reachability

        reach = check_reachability(cfg)
        return {"belief": cfg.mission.belief, "levels": list(cfg.mission.flown_levels()),
                "risk": cfg.mission.risk, "declared": reach.declared,
                "best_site_probability": reach.best.best_site_probability}

    def fly(self, cfg, seed: int, *, sensor: str, simulator: str, state_dir: Path | None, progress,
            resume: bool) -> Flight:
        from landsite.app.parts import make_segmenter, make_simulator
        from landsite.mission.run import Mission
        from landsite.sim.embedded import EmbeddedSimulator

        sim = make_simulator(simulator, cfg, seed, truth_at_capture=sensor == "oracle")
        if progress is not None:
            progress(events.Ready(sim))
        mission = Mission(cfg, sim, make_segmenter(sensor, sim, cfg, seed), seed=seed, sensor=sensor,
                          state_dir=state_dir, progress=progress,
                          computer=computer_of(sim, cfg))
        if resume:
            if progress is not None:
                progress(events.Resuming())
            mission.resume()
        record = mission.run()

        def write(out: Path, judged: dict) -> dict[str, Path]:
            from landsite.report.mission import write_outputs

            return write_outputs(out, mission, judged,
                                 city=sim.city if isinstance(sim, EmbeddedSimulator) else None)

        return Flight(sim, record, write)


class SingleLevel(Descent):
    """The descent with one level: the survey level the start altitude reaches (``high``) or the
    confirm level (``low``), with that level's calibrated sensor model. The planner then has
    nothing to descend to: ``high`` surveys ring by ring and decides from the survey; ``low`` covers
    the rings at the confirm altitude, cheapest (nearest) cells first, and lands at the first site
    that passes.

    One trial per cell cannot reach the default risk with a sensor as noisy as the shipped BiSeNet
    (``landsite config`` refuses such a configuration), so a single level lands where every cell of
    a site succeeded, as the paper's rule does: ``mission.risk`` is raised, where it must be, until
    an all-success site of every label the planner may choose (prior Pr(K > kappa) >= tau_feasible)
    is declared -- 1 - the least of their best site probabilities
    (:func:`landsite.mission.reachability.reachability`), rounded up to 0.001. The evaluation's
    unsafe and false-accept rates show what that costs.

    ``high`` gives up the confirm level's resolution on purpose: its hazard rule is relaxed to what
    its altitude resolves (``mission.hazard_pixels``), and its clearance margin raised to 2 sigma of
    the ground-projection error there (:func:`landsite.config.required_clearance_margin`).
    """

    def __init__(self, name: str, summary: str, which: str) -> None:
        super().__init__(name, summary, None)
        self.which = which

    def configure(self, cfg, belief: str | None):
        from landsite.config import replace, required_clearance_margin
        from landsite.mission.plan import survey_level
        from landsite.mission.reachability import reachability
        from landsite.prior import prior_table
        from landsite.validate import focal_from_hfov

        cfg = super().configure(cfg, belief)
        m, s = cfg.mission, cfg.sensing
        flown = m.flown_levels()
        n = (survey_level(flown, cfg.flight.start_altitude, s.level_tolerance) if self.which == "high"
             else len(flown) - 1)
        k = m.levels.index(flown[n])

        def pick(v):
            return [v[k]] if isinstance(v, list) and len(v) == len(m.levels) else v

        sensing = {"theta": pick(s.theta), "hit": pick(s.hit), "false_alarm": pick(s.false_alarm),
                   "groups": {name: {f: pick(v) for f, v in g.model_dump().items() if v is not None}
                              for name, g in s.groups.items()}}
        mission = {"levels": [flown[n]], "level_budget_s": [m.level_budget_s[k]]}
        if self.which == "high":
            cam = cfg.camera
            fx = focal_from_hfov(cam.width, cam.height, math.radians(cam.hfov_deg))
            mission["hazard_pixels"] = min(m.hazard_pixels, m.hazard_size * fx / flown[n])
            need = required_clearance_margin(cfg.flight, m.model_copy(update={"levels": [flown[n]]}))
            mission["clearance_margin"] = max(m.clearance_margin, math.ceil(need * 1e4) / 1e4)
        one = replace(cfg, mission=mission, sensing=sensing)
        rows = reachability(one, prior_table(one.prior.table)).rows
        worst = min(r.best_site_probability for r in rows
                    if not r.transient and r.prior_exceedance >= m.tau_feasible)
        return replace(one, mission={"risk": max(m.risk, math.ceil((1.0 - worst) * 1000.0) / 1000.0)})


class Geometric(Strategy):
    """PX4's safe landing planner on depth alone
    (:class:`landsite.mission.geometric_run.GeometricMission`), its LAND waypoint where a PX4
    operator puts it (``waypoint``: the prior map's nearest plaza or grass site to the destination,
    :func:`~landsite.mission.geometric_run.land_waypoint`) or at the destination itself (``centre``),
    with PX4's default parameters or another preset (``params``: its simulation preset)."""

    uses_network = False
    sensor = "depth"
    outputs = ("mission.json", "descent.gif")

    def __init__(self, name: str, summary: str, anchor: str, preset: str = "defaults") -> None:
        if anchor not in ("waypoint", "centre"):
            raise InputError(f"the LAND waypoint is 'waypoint' or 'centre', got {anchor!r}")
        if preset not in ("defaults", "simulation"):
            raise InputError(f"PX4's parameters are its 'defaults' or its 'simulation' preset, got "
                             f"{preset!r}")
        self.name, self.summary, self.anchor, self.preset = name, summary, anchor, preset

    @property
    def params(self):
        """The planner's parameters (:class:`landsite.mission.geometric.SlpParams`)."""
        from landsite.mission.geometric import PX4_DEFAULTS, PX4_SIMULATION

        return PX4_SIMULATION if self.preset == "simulation" else PX4_DEFAULTS

    def describe(self, cfg) -> dict:
        p = self.params
        return {"cell_size_m": p.cell_size, "loiter_height_m": p.loiter_height,
                "n_points_threshold": p.n_points_threshold, "decision_frames": p.decision_frames}

    def fly(self, cfg, seed: int, *, sensor: str, simulator: str, state_dir: Path | None, progress,
            resume: bool) -> Flight:
        from landsite.app.parts import make_simulator
        from landsite.mission.geometric_run import GeometricMission, land_waypoint

        sim = make_simulator(simulator, cfg, seed)
        land_at = land_waypoint(cfg, sim.prior_map().label, sim.grid) if self.anchor == "waypoint" else None
        mission = GeometricMission(cfg, sim, seed, params=self.params, progress=progress,
                                   computer=computer_of(sim, cfg), land_at=land_at)
        record = mission.run()

        def write(out: Path, judged: dict) -> dict[str, Path]:
            from landsite.files import write_json_atomic
            from landsite.report.mission import write_descent_gif

            paths = {"mission": write_json_atomic(Path(out) / "mission.json", judged)}
            if mission.thumbs:
                paths["gif"] = write_descent_gif(Path(out) / "descent.gif", mission.thumbs, mission.captions)
            return paths

        return Flight(sim, record, write)


class Omniscient(Strategy):
    """The floor (:func:`landsite.app.omniscient.fly_omniscient`)."""

    name = "omniscient"
    summary = "knows the truth: flies straight to the truly safe site nearest the destination"
    uses_network = False
    sensor = "truth"

    def configure(self, cfg, belief: str | None):
        return cfg  # no belief: it knows

    def fly(self, cfg, seed: int, *, sensor: str, simulator: str, state_dir: Path | None, progress,
            resume: bool) -> Flight:
        from landsite.app.omniscient import fly_omniscient
        from landsite.sim.embedded import EmbeddedSimulator

        if simulator != "embedded":
            raise InputError(f"strategy {self.name!r} flies on the truth of every cell: only the embedded "
                             f"simulator has it, not {simulator!r}")
        sim = EmbeddedSimulator(cfg, seed)
        record = fly_omniscient(cfg, sim, seed)
        if progress is not None:
            progress(events.Ended(record["outcome"]))

        def write(out: Path, judged: dict) -> dict[str, Path]:
            from landsite.files import write_json_atomic

            return {"mission": write_json_atomic(Path(out) / "mission.json", judged)}

        return Flight(sim, record, write)


def computer_of(sim, cfg):
    """The flight computer's clock (:class:`landsite.mission.latency.ComputerClock`) that the embedded
    simulator charges (its ``wait``) at ``flight.processing_latency_s`` a frame; None for a latency
    of 0, or a world whose own clock runs while the computer works (AirSim, an autopilot)."""
    from landsite.mission.latency import ComputerClock
    from landsite.sim.embedded import EmbeddedSimulator

    latency = cfg.flight.processing_latency_s
    if latency <= 0 or not isinstance(sim, EmbeddedSimulator):
        return None
    return ComputerClock(float(latency), sim.wait)


#: Every strategy, by name, in the order the evaluation reports them.
STRATEGIES: dict[str, Strategy] = {s.name: s for s in (
    Descent("ours", "the multi-resolution descent, GBD belief, default configuration", None),
    Descent("binomial", "the same descent with the paper's Beta-Binomial update (theta 0, hit 1, "
            "false alarm 0)", "binomial"),
    SingleLevel("single-high", "one level, the survey level of the start altitude: decide from the "
                "survey, no descent", "high"),
    SingleLevel("single-low", "one level, the confirm level: cover around the destination nearest "
                "first, land at the first site that passes", "low"),
    Geometric("geometric", "PX4-Avoidance's safe_landing_planner on the depth image alone (flat 0.25 m "
              "cells, no semantics), its LAND waypoint on the prior map's nearest plaza or grass site",
              "waypoint"),
    Geometric("geometric-centre", "the same planner with its LAND waypoint at the destination itself",
              "centre"),
    Geometric("geometric-sim", "the same planner at the same LAND waypoint with PX4's simulation "
              "preset (a cell needs 1 point, not 50; loiter 7 m above the ground, not 8)", "waypoint",
              "simulation"),
    Omniscient(),
)}


def get_strategy(name: str) -> Strategy:
    """The strategy called ``name``; :class:`InputError` naming the known ones otherwise."""
    try:
        return STRATEGIES[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown strategy {name!r}: use one of {', '.join(STRATEGIES)}") from None
