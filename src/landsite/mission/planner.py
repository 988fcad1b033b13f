"""The descent planner: an explicit state machine over arrays (DESIGN.md, Decision and descent).

The planner is pure: it sees the grid geometry, the prior DSM (its obstacle map), the per-level trial
outcomes and the exceedance Pr(K > kappa) of every cell, and it answers with capture points, transits
and a landing target. It never sees a simulator, a frame or the truth.

The descent
-----------
Levels h_1 > ... > h_L; the last is the confirm level. Level 1 covers the search region (the whole
area, or a disc around the destination). After level n the feasible set L_n holds the cells with a
trial at every level so far and Pr(K > kappa) >= tau_feasible that lie in at least one k x k block of
such cells (a lone cell can never become a site). L_n is ranked by exceedance, then by distance to
the destination, and level n + 1 covers it, best first, with overlapping image footprints until the
level's flight-time budget is spent; the capture points are ordered into a short path (nearest
neighbour, then 2-opt). After the confirm level, sites are the k x k blocks whose every cell had a
successful trial there; a site's score is the union bound 1 - sum_i (1 - e_i) (valid under any
dependence between cells) and it is declared only when the score reaches tau_land. The drone hovers
over the best declared site at the confirm altitude, checks it once more, and lands there or moves on
to the next one. When nothing is left, the search region is widened once, then the outcome is
``no_site``. Transits fly above the tallest prior obstacle on the segment plus a margin; climbs and
descents are vertical.

States and events
-----------------
The state machine is :data:`landsite.mission.states.TRANSITIONS`; every move is logged with the
numbers that caused it, and every cell considered at a stage records why it was kept or dropped
(:class:`~landsite.mission.states.Reason`); :meth:`MissionPlanner.explain` turns that into sentences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from landsite.errors import InputError
from landsite.grid import Grid
from landsite.mission.coverage import SURVEY_MIN_GAIN, VIEW_EDGE, plan_coverage
from landsite.mission.geometry import (
    CAPTURE_YAW,
    core_half_cells,
    corridor_height,
    destination,
    disc,
    occluders,
    safe_viewpoints,
    site_cells,
    transit,
)
from landsite.mission.sites import block_cover, feasible_set, site_scores
from landsite.mission.states import (
    END_STATES,
    LEVEL_STATES,
    REASON_TEXT,
    Event,
    Reason,
    State,
    transition,
)
from landsite.sensing.camera import Intrinsics

# --------------------------------------------------------------------------------------------
# The mission planner (state machine)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannerSpec:
    """Everything the planner needs, as plain numbers and arrays (no simulator, no truth).

    Attributes
    ----------
    grid : Grid
        The belief grid.
    obstacle_height : (rows, cols) float
        Prior DSM heights (m): the planner's obstacle map.
    intrinsics : Intrinsics
        The camera.
    levels : tuple of float
        Altitudes h_1 > ... > h_L (m); the last is the confirm level.
    kappa, tau_feasible, tau_land : float
        Fitness threshold, feasibility and landing thresholds.
    k : int
        Site edge (cells).
    level_budget_s : tuple of float
        Flight-time budget of each level (s).
    time_budget_s, energy_budget_j : float
        Totals after which the mission is aborted (s, J).
    destination : (float, float)
        (x, y) m.
    search_radius : float or None
        Radius of the search region (m) around the destination; None: the whole area.
    widen_factor : float
        The radius grows by this once when nothing is found.
    transit_margin : float
        Height (m) kept above the tallest prior obstacle on a transit or under a capture.
    clearance_radius : float
        Horizontal radius (m) around the drone kept clear of prior obstacles (drone + margin).
    overlap : float
        Footprint overlap fraction.
    speed_h, speed_v, dwell_s : float
        Horizontal and vertical speeds (m/s) and time per capture (s), for the time estimates.
    hover_check : bool
        Hover over a declared site and look again before landing.
    max_sites : int
        Hover checks per pass before giving up on the pass.
    survey_mask : (rows, cols) bool, optional
        Cells worth surveying: those a success at level 1 would make feasible (from their prior).
        None: every cell of the search region.
    sensed_tolerance : float
        A sensed surface height raises the obstacle map only where it tops it by more than this (m).
    """

    grid: Grid
    obstacle_height: np.ndarray
    intrinsics: Intrinsics
    levels: tuple[float, ...]
    kappa: float
    tau_feasible: float
    tau_land: float
    k: int
    level_budget_s: tuple[float, ...]
    time_budget_s: float
    energy_budget_j: float
    destination: tuple[float, float]
    search_radius: float | None
    widen_factor: float
    transit_margin: float
    clearance_radius: float
    overlap: float
    speed_h: float
    speed_v: float
    dwell_s: float
    hover_check: bool = True
    max_sites: int = 5
    survey_mask: np.ndarray | None = None
    sensed_tolerance: float = 0.0

    def __post_init__(self) -> None:
        h = np.asarray(self.obstacle_height, dtype=np.float64)
        if h.shape != self.grid.shape or not np.all(np.isfinite(h)):
            raise InputError(f"obstacle_height must be finite with the grid's shape {self.grid.shape}, "
                             f"got {h.shape}")
        object.__setattr__(self, "obstacle_height", h)
        if self.survey_mask is not None:
            sm = np.asarray(self.survey_mask)
            if sm.shape != self.grid.shape or sm.dtype != bool:
                raise InputError(f"survey_mask must be bool with the grid's shape {self.grid.shape}, got "
                                 f"{sm.dtype} {sm.shape}")
        lv = tuple(float(x) for x in self.levels)
        if len(lv) < 2 or any(lv[n + 1] >= lv[n] for n in range(len(lv) - 1)) or lv[-1] <= 0:
            raise InputError(f"levels must be at least two strictly decreasing altitudes > 0 m, got {lv}")
        object.__setattr__(self, "levels", lv)
        if len(self.level_budget_s) != len(lv):
            raise InputError(f"level_budget_s needs one value per level ({len(lv)}), got "
                             f"{self.level_budget_s!r}")
        for name in ("kappa", "tau_feasible", "tau_land"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise InputError(f"{name} must be in (0, 1), got {getattr(self, name)!r}")
        if not (isinstance(self.k, int) and self.k >= 1):
            raise InputError(f"site edge k must be a positive integer, got {self.k!r}")
        if self.search_radius is not None and not self.search_radius > 0:
            raise InputError(f"search_radius must be > 0 m or None, got {self.search_radius!r}")
        for name in ("speed_h", "speed_v"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be > 0 m/s, got {getattr(self, name)!r}")
        if not (math.isfinite(self.sensed_tolerance) and self.sensed_tolerance >= 0):
            raise InputError(f"sensed_tolerance must be a finite number >= 0 m, got "
                             f"{self.sensed_tolerance!r}")

    @classmethod
    def from_config(cls, cfg, grid: Grid, obstacle_height: np.ndarray,
                    survey_mask: np.ndarray | None = None) -> PlannerSpec:
        """The spec of a :class:`~landsite.config.Config` over ``grid`` with the prior DSM."""
        m, fl, cam = cfg.mission, cfg.flight, cfg.camera
        dest = destination(cfg, grid)
        return cls(
            grid=grid, obstacle_height=obstacle_height,
            intrinsics=Intrinsics.from_hfov(cam.width, cam.height, math.radians(cam.hfov_deg)),
            levels=tuple(m.levels), kappa=m.kappa, tau_feasible=m.tau_feasible, tau_land=m.tau_land,
            k=site_cells(fl.drone_radius, m.clearance_margin, grid.cell_size),
            level_budget_s=tuple(m.level_budget_s), time_budget_s=m.time_budget_s,
            energy_budget_j=m.energy_budget_j, destination=dest, search_radius=m.search_radius,
            widen_factor=m.widen_factor, transit_margin=m.transit_margin,
            clearance_radius=fl.drone_radius + m.clearance_margin, overlap=m.footprint_overlap,
            speed_h=fl.max_horizontal_speed, speed_v=fl.max_vertical_speed, dwell_s=fl.capture_time,
            hover_check=m.hover_check, max_sites=m.max_sites, survey_mask=survey_mask,
            sensed_tolerance=cfg.sensing.obstacle_tolerance,
        )

    @property
    def confirm(self) -> int:
        """Index of the confirm level."""
        return len(self.levels) - 1


@dataclass(frozen=True)
class Capture:
    """One capture point: where (m), at which level (index; -1 for a hover check) and why."""

    x: float
    y: float
    z: float
    level: int
    purpose: str  # "survey", "descend", "confirm", "hover_check"

    @property
    def position(self) -> np.ndarray:
        """(3,) m."""
        return np.array([self.x, self.y, self.z])

    @property
    def yaw(self) -> float:
        """Yaw (rad) of the capture."""
        return CAPTURE_YAW

    def as_dict(self) -> dict:
        """Plain JSON-able fields."""
        return {"x": self.x, "y": self.y, "z": self.z, "level": self.level, "purpose": self.purpose}


@dataclass
class Site:
    """A k x k block of cells: south-west cell (i0, j0), its centre (m) and union-bound score."""

    i0: int
    j0: int
    k: int
    x: float
    y: float
    score: float
    min_exceedance: float

    def cells(self) -> tuple[np.ndarray, np.ndarray]:
        """(k * k,) row and column indices of the block."""
        i, j = np.meshgrid(np.arange(self.i0, self.i0 + self.k), np.arange(self.j0, self.j0 + self.k),
                           indexing="ij")
        return i.ravel(), j.ravel()

    def as_dict(self) -> dict:
        """Plain JSON-able fields."""
        return {"i0": self.i0, "j0": self.j0, "k": self.k, "x": self.x, "y": self.y,
                "score": self.score, "min_exceedance": self.min_exceedance}


#: Number of candidate sites kept in the queue of one pass.
SITE_QUEUE = 256


@dataclass
class _Stage:
    """Bookkeeping of one stage: a level (or the site choice) of one pass."""

    pass_: int
    level: int          # level index; -1 for the site choice
    kind: str           # "level" or "sites"
    record: dict = field(default_factory=dict)


class MissionPlanner:
    """The descent as a state machine over arrays (see the module docstring).

    Drive it with :meth:`start`, then repeatedly take :meth:`next_capture` (fly there along
    :meth:`transit`, capture, then :meth:`captured`) until it returns None, and report the end of
    the batch: :meth:`level_closed` (levels), :meth:`hover_checked` (hover check) or
    :meth:`touched_down` (landing). :meth:`update_totals` and :meth:`collided` may end the mission
    at any time. :attr:`state` is the current :class:`State`; :attr:`log` the transitions.
    """

    def __init__(self, spec: PlannerSpec) -> None:
        self.spec = spec
        g = spec.grid
        self.state = State.SURVEY
        self.started = False
        self.pass_ = 0
        self.radius = spec.search_radius
        self.level = 0
        self.captures: list[Capture] = []
        self.cursor = 0
        self.level_outcome = np.full((len(spec.levels), *g.shape), -1, dtype=np.int8)
        self.excluded = np.zeros(g.shape, dtype=bool)
        self.feasible = np.zeros(g.shape, dtype=bool)
        self.region = np.zeros(g.shape, dtype=bool)
        self.stages: list[_Stage] = []
        self.reasons: list[np.ndarray] = []      # per stage (rows, cols) int8
        self.exceedance: list[np.ndarray] = []   # per stage (rows, cols) float32, NaN where unused
        self.rank: list[np.ndarray] = []         # per stage (rows, cols) int32, -1 where unranked
        self.sites: list[Site] = []
        self.site_log: list[dict] = []
        self.sites_tried = 0
        self.site: Site | None = None
        self.log: list[dict] = []
        self.time_s = 0.0
        self.energy_j = 0.0
        self.distance_m = 0.0
        cx, cy = g.centres()
        self._dist = np.hypot(cx - spec.destination[0], cy - spec.destination[1])
        #: The obstacle map (m): the prior DSM, raised where the drone sensed a taller surface.
        self.obstacle_height = spec.obstacle_height.copy()
        self._occluders = occluders(self.obstacle_height)
        self._occluders_stale = False

    # ---- the state machine --------------------------------------------------------------

    @property
    def done(self) -> bool:
        """True in an end state."""
        return self.state in END_STATES

    def _fire(self, event: Event, why: str, **numbers) -> Event:
        new = transition(self.state, event)
        self.log.append({"from": self.state.value, "event": event.value, "to": new.value, "why": why,
                         "time_s": round(self.time_s, 3), **numbers})
        self.state = new
        return event

    # ---- driving -----------------------------------------------------------------------

    def start(self, position) -> None:
        """Begin the mission at ``position`` (3,) m: plan the survey of the search region."""
        if self.started:
            raise InputError("the mission planner was already started")
        self.started = True
        self._begin_pass(np.asarray(position, dtype=np.float64))

    def next_capture(self) -> Capture | None:
        """The next capture of the current batch, or None when the batch is done (or the mission is).

        A level capture whose point is no longer clear of the obstacle map (a sensed obstacle within
        the clearance radius reaches above its altitude less the transit margin) is skipped, and
        counted in the stage record as ``skipped_unsafe``.
        """
        while not self.done and self.cursor < len(self.captures):
            cap = self.captures[self.cursor]
            if cap.level < 0 or self._viewpoint_clear(cap):
                return cap
            rec = self.stages[-1].record
            rec["skipped_unsafe"] = rec.get("skipped_unsafe", 0) + 1
            self.cursor += 1
        return None

    def _viewpoint_clear(self, cap: Capture) -> bool:
        """Is the capture point still clear of the obstacle map? (the rule of :func:`safe_viewpoints`)"""
        s, g = self.spec, self.spec.grid
        i, j, inside = g.world_to_cell(cap.x, cap.y)
        if not inside:
            return True
        mask_all = disc(s.clearance_radius, g.cell_size)
        n = mask_all.shape[0] // 2
        i, j = int(i), int(j)
        i0, i1, j0, j1 = max(i - n, 0), min(i + n + 1, g.rows), max(j - n, 0), min(j + n + 1, g.cols)
        win = self.obstacle_height[i0:i1, j0:j1]
        mask = mask_all[i0 - i + n:i1 - i + n, j0 - j + n:j1 - j + n]
        return float(win[mask].max(initial=0.0)) <= cap.z - s.transit_margin

    def captured(self) -> None:
        """The current capture was taken."""
        if self.next_capture() is None:
            raise InputError("no capture is pending")
        self.cursor += 1

    def transit(self, a, b) -> list[np.ndarray]:
        """Waypoints from ``a`` to ``b`` (each (3,) m) above the obstacle map (:func:`transit`)."""
        s = self.spec
        return transit(a, b, self.obstacle_height, s.grid, s.clearance_radius, s.transit_margin)

    def sensed(self, cells, heights) -> int:
        """Raise the obstacle map with sensed surface heights: obstacle = max(prior, sensed).

        A height counts where it tops the map by more than ``spec.sensed_tolerance`` (the
        navigation's height and attitude errors lift the sensed ground a little everywhere).

        Parameters
        ----------
        cells : (n,) int
            Flat cell indices (i * cols + j).
        heights : (n,) float
            Sensed surface height of each (m), e.g. the highest back-projected point of a frame.

        Returns
        -------
        int
            The number of cells whose obstacle height went up.
        """
        g = self.spec.grid
        cells = np.asarray(cells, dtype=np.int64).ravel()
        z = np.asarray(heights, dtype=np.float64).ravel()
        if cells.shape != z.shape:
            raise InputError(f"{cells.size} cells but {z.size} sensed heights: one height per cell")
        bad = (cells < 0) | (cells >= g.size)
        if bad.any():
            raise InputError(f"cell index {int(cells[bad][0])} is not a flat index in [0, {g.size})")
        if not np.all(np.isfinite(z)):
            raise InputError(f"sensed height {float(z[~np.isfinite(z)][0])!r} m of cell "
                             f"{int(cells[~np.isfinite(z)][0])} is not finite")
        flat = self.obstacle_height.reshape(-1)
        up = z > flat[cells] + self.spec.sensed_tolerance
        if not up.any():
            return 0
        before = flat[cells[up]].copy()
        np.maximum.at(flat, cells[up], z[up])
        self._occluders_stale = True
        return int(np.count_nonzero(flat[cells[up]] > before))

    def raised_obstacles(self) -> tuple[np.ndarray, np.ndarray]:
        """(cells, heights): flat ids and heights (m) where the obstacle map is above the prior DSM."""
        flat = self.obstacle_height.reshape(-1)
        cells = np.flatnonzero(flat > self.spec.obstacle_height.reshape(-1))
        return cells, flat[cells].copy()

    def update_totals(self, time_s: float, energy_j: float, distance_m: float) -> bool:
        """Record the mission's flight time (s), energy (J) and path length (m) so far.

        Returns True, and ends the mission as ``aborted``, when a budget is spent.
        """
        self.time_s, self.energy_j, self.distance_m = float(time_s), float(energy_j), float(distance_m)
        if self.done:
            return False
        s = self.spec
        if self.time_s > s.time_budget_s or self.energy_j > s.energy_budget_j:
            self._fire(Event.BUDGET_SPENT,
                       f"flight time {self.time_s:.1f} s of {s.time_budget_s:g} s, energy "
                       f"{self.energy_j:.0f} J of {s.energy_budget_j:g} J",
                       time_budget_s=s.time_budget_s, energy_j=self.energy_j,
                       energy_budget_j=s.energy_budget_j)
            return True
        return False

    def descent_fits(self, time_s: float, energy_j: float, distance_m: float, altitude: float) -> bool:
        """Before the touchdown is commanded: record the totals and check the budgets cover the descent.

        The vertical descent from ``altitude`` m takes about ``altitude / speed_v`` s, at the mission's
        mean power so far. Returns True when both budgets cover it; otherwise ends the mission as
        ``aborted`` (the drone still in the air) and returns False. Once the descent is commanded, the
        touchdown ends as ``landed`` whatever it cost.
        """
        if self.state != State.LAND:
            raise InputError(f"descent_fits is only valid in state 'land', not {self.state.value!r}")
        self.time_s, self.energy_j, self.distance_m = float(time_s), float(energy_j), float(distance_m)
        s = self.spec
        t_down = max(float(altitude), 0.0) / s.speed_v
        power = self.energy_j / self.time_s if self.time_s > 0 else 0.0
        t_end, e_end = self.time_s + t_down, self.energy_j + power * t_down
        if t_end > s.time_budget_s or e_end > s.energy_budget_j:
            self._fire(Event.BUDGET_SPENT,
                       f"the descent from {altitude:.1f} m (about {t_down:.1f} s) would end at {t_end:.1f} s "
                       f"of {s.time_budget_s:g} s, {e_end:.0f} J of {s.energy_budget_j:g} J",
                       time_budget_s=s.time_budget_s, energy_j=self.energy_j,
                       energy_budget_j=s.energy_budget_j, descent_s=t_down)
            return False
        return True

    def collided(self, where=None) -> None:
        """The simulator reported a collision (at ``where``, (3,) m, if known)."""
        if not self.done:
            pos = None if where is None else [float(v) for v in np.asarray(where).ravel()[:3]]
            self._fire(Event.COLLIDED, "the simulator reported a collision", position=pos)

    # ---- levels ------------------------------------------------------------------------

    def _region_mask(self) -> np.ndarray:
        if self.radius is None:
            return np.ones(self.spec.grid.shape, dtype=bool)
        return self._dist <= self.radius

    def _begin_pass(self, position: np.ndarray) -> None:
        self.region = self._region_mask()
        self.feasible = self.region & ~self.excluded
        self.sites, self.sites_tried, self.site = [], 0, None
        self._plan_level(0, position)

    def _rank(self, cells: np.ndarray, exceedance: np.ndarray | None) -> np.ndarray:
        """Flat indices of ``cells`` (bool mask), best first: exceedance desc, then distance."""
        flat = np.flatnonzero(cells)
        d = self._dist.ravel()[flat]
        if exceedance is None:
            return flat[np.argsort(d, kind="stable")]
        e = np.nan_to_num(exceedance.ravel()[flat], nan=-1.0)
        return flat[np.lexsort((d, -e))]

    def _new_stage(self, level: int, kind: str) -> int:
        g = self.spec.grid
        self.stages.append(_Stage(self.pass_, level, kind))
        self.reasons.append(np.zeros(g.shape, dtype=np.int8))
        self.exceedance.append(np.full(g.shape, np.nan, dtype=np.float32))
        self.rank.append(np.full(g.shape, -1, dtype=np.int32))
        return len(self.stages) - 1

    def _plan_level(self, n: int, position: np.ndarray, exceedance: np.ndarray | None = None) -> None:
        """Plan the captures of level ``n`` over the current feasible set (the region for n = 0)."""
        s = self.spec
        self.level = n
        if self._occluders_stale:
            self._occluders = occluders(self.obstacle_height)
            self._occluders_stale = False
        si = self._new_stage(n, "level")
        required = self.feasible & (self.level_outcome[n] < 0)
        if n == 0 and s.survey_mask is not None:
            self.reasons[si][required & ~s.survey_mask] = Reason.PRIOR_TOO_LOW
            required &= s.survey_mask
        order = self._rank(required, exceedance)
        self.rank[si].ravel()[order] = np.arange(len(order), dtype=np.int32)
        h = s.levels[n]
        remaining = max(s.time_budget_s - self.time_s, 0.0)
        budget = min(s.level_budget_s[n], remaining)
        cov = plan_coverage(order, required, s.grid, core_half_cells(h, s.intrinsics, s.grid.cell_size,
                                                                      s.overlap),
                            safe_viewpoints(self.obstacle_height, h, s.clearance_radius, s.transit_margin,
                                            s.grid.cell_size),
                            position, h, budget, s.speed_h, s.speed_v, s.dwell_s, self._occluders,
                            core_half_cells(h, s.intrinsics, s.grid.cell_size, VIEW_EDGE),
                            self._min_gain(n, h, int(required.sum())))
        r = self.reasons[si]
        r[cov.budget_cut] = Reason.BUDGET_CUT
        r[cov.no_viewpoint] = Reason.NO_VIEWPOINT
        r[cov.low_gain] = Reason.LOW_GAIN
        purpose = "survey" if n == 0 else ("confirm" if n == s.confirm else "descend")
        self.captures = [Capture(float(x), float(y), h, n, purpose) for x, y in cov.points]
        self.cursor = 0
        self.stages[si].record = {
            "pass": self.pass_ + 1, "level": n + 1, "altitude_m": h, "kind": purpose,
            "candidates": int(self.feasible.sum()), "required": int(required.sum()),
            "captures": len(self.captures), "budget_s": budget,
            "estimated_time_s": round(cov.estimated_time, 3),
            "budget_cut": int(cov.budget_cut.sum()), "no_viewpoint": int(cov.no_viewpoint.sum()),
            "low_gain": int(cov.low_gain.sum()),
            "search_radius_m": self.radius,
        }
        if required.any() and not self.captures and cov.budget_cut.any() and remaining < s.level_budget_s[n]:
            self._fire(Event.BUDGET_SPENT, f"the remaining flight time {remaining:.1f} s cannot reach "
                       f"level {n + 1} ({h:g} m)", level=n + 1, remaining_s=remaining)

    def _min_gain(self, n: int, altitude: float, required: int) -> int:
        """Required cells a capture of level ``n`` must newly see to be flown.

        One site's k x k at the descent levels (every feasible block counts); at the survey also
        :data:`SURVEY_MIN_GAIN` of a core (or of the ``required`` cells, if fewer), so the survey does
        not chase every cell hidden in the lee of a building.
        """
        s = self.spec
        if n > 0:
            return s.k * s.k
        nr, nc = core_half_cells(altitude, s.intrinsics, s.grid.cell_size, s.overlap)
        return max(s.k * s.k, math.ceil(SURVEY_MIN_GAIN * min((2 * nr + 1) * (2 * nc + 1), required)))

    def level_closed(self, cells, outcomes, exceedance, position) -> Event:
        """The current level ended: its trials and the updated exceedance; plan what comes next.

        Parameters
        ----------
        cells : (m,) int
            Flat indices (i * cols + j) of the cells that got a trial at this level.
        outcomes : (m,) int
            Their outcomes, 1 success and 0 failure.
        exceedance : (rows, cols) float
            Pr(K > kappa) of every cell after the update.
        position : (3,) float
            Current position (m).

        Returns
        -------
        Event
            The event fired.
        """
        if self.state not in LEVEL_STATES or self.next_capture() is not None:
            raise InputError(f"level_closed is only valid at the end of a level (state "
                             f"{self.state.value!r}, {len(self.captures) - self.cursor} captures left)")
        s, n, g = self.spec, self.level, self.spec.grid
        cells = np.asarray(cells, dtype=np.int64).ravel()
        outcomes = np.asarray(outcomes).ravel()
        if cells.shape != outcomes.shape:
            raise InputError(f"{cells.size} cells but {outcomes.size} outcomes: one outcome per cell")
        out_of_grid = (cells < 0) | (cells >= g.size)
        if out_of_grid.any():
            raise InputError(f"cell index {int(cells[out_of_grid][0])} is not a flat index in [0, {g.size})")
        not01 = (outcomes != 0) & (outcomes != 1)
        if not01.any():
            m = int(np.flatnonzero(not01)[0])
            raise InputError(f"outcomes must be 0 or 1, got {outcomes[m].item()!r} for cell "
                             f"{divmod(int(cells[m]), g.cols)} (flat {int(cells[m])})")
        e = np.asarray(exceedance, dtype=np.float64)
        if e.shape != g.shape:
            raise InputError(f"exceedance has shape {e.shape}, expected {g.shape}")
        lo = self.level_outcome[n].ravel()
        again = lo[cells] >= 0
        if again.any() or np.unique(cells).size != cells.size:
            srt = np.sort(cells)
            c = int(cells[again][0]) if again.any() else int(srt[np.flatnonzero(np.diff(srt) == 0)[0]])
            raise InputError(f"cell {divmod(c, g.cols)} (flat {c}) got a second trial at level {n + 1} "
                             f"({s.levels[n]:g} m)")
        lo[cells] = outcomes
        position = np.asarray(position, dtype=np.float64)
        si = len(self.stages) - 1
        rec = self.stages[si].record
        r = self.reasons[si]
        self.exceedance[si][self.feasible] = e[self.feasible]
        observed = self.level_outcome[n] >= 0
        prev = self.feasible
        planned = r != Reason.NONE  # budget-cut or no-viewpoint, recorded at planning
        r[prev & ~observed & ~planned] = Reason.UNOBSERVED
        rec["trials"] = int(cells.size)
        rec["successes"] = int(outcomes.sum())
        if n < s.confirm:
            kept, why = feasible_set(e, prev & observed, s.tau_feasible, s.k)
            r[prev & observed] = why[prev & observed]
            self.feasible = kept
            rec["kept"] = int(kept.sum())
            rec["dropped"] = self._counts(r, prev & ~kept)
            if not kept.any():
                return self._nothing_left(position, f"no cell is feasible after level {n + 1} "
                                          f"(tau_feasible {s.tau_feasible:g})")
            nxt = n + 1
            ev = Event.FEASIBLE_LAST if nxt == s.confirm else Event.FEASIBLE
            self._fire(ev, f"{int(kept.sum())} feasible cells after level {n + 1} "
                       f"({s.levels[n]:g} m); next level {nxt + 1} at {s.levels[nxt]:g} m",
                       level=n + 1, kept=int(kept.sum()))
            self._plan_level(nxt, position, e)
            return Event(self.log[-1]["event"])  # BUDGET_SPENT if the next level cannot be flown
        # the confirm level
        ok = prev & observed & (self.level_outcome[n] == 1)
        r[prev & observed & (self.level_outcome[n] == 0)] = Reason.FAILED_TRIAL
        r[ok] = Reason.KEPT
        rec["kept"] = int(ok.sum())
        rec["dropped"] = self._counts(r, prev & ~ok)
        self._choose_sites(e)
        return self._next_site(position)

    @staticmethod
    def _counts(reason: np.ndarray, mask: np.ndarray) -> dict[str, int]:
        vals, cnt = np.unique(reason[mask], return_counts=True)
        return {Reason(int(v)).name.lower(): int(c) for v, c in zip(vals, cnt, strict=True)}

    def _choose_sites(self, e: np.ndarray) -> None:
        """Score the k x k blocks of confirmed cells; queue those reaching tau_land, best first."""
        s, g = self.spec, self.spec.grid
        confirmed = (self.level_outcome[s.confirm] == 1) & ~self.excluded
        score, valid = site_scores(e, confirmed, s.k)
        si = self._new_stage(-1, "sites")
        r = self.reasons[si]
        self.exceedance[si][confirmed] = e[confirmed]
        good = valid & (score >= s.tau_land)
        i0, j0 = np.nonzero(good)
        cx, cy = g.cell_centre(i0 + (s.k - 1) / 2.0, j0 + (s.k - 1) / 2.0)  # the block's centre
        d = np.hypot(cx - s.destination[0], cy - s.destination[1])
        order = np.lexsort((d, -score[i0, j0]))[:SITE_QUEUE]
        en = np.nan_to_num(e, nan=0.0)
        self.sites = []
        for m in order:
            a, b = int(i0[m]), int(j0[m])
            self.sites.append(Site(a, b, s.k, float(cx[m]), float(cy[m]), float(score[a, b]),
                                   float(en[a:a + s.k, b:b + s.k].min())))
        in_good = block_cover(good, s.k, g.shape)
        r[confirmed] = Reason.SITE_BELOW_TAU
        r[confirmed & in_good] = Reason.KEPT
        best_valid = float(score[valid].max()) if valid.any() else None
        self.stages[si].record = {
            "pass": self.pass_ + 1, "level": None, "kind": "sites", "confirmed_cells": int(confirmed.sum()),
            "blocks_all_confirmed": int(valid.sum()), "sites_reaching_tau_land": int(good.sum()),
            "best_score": best_valid, "tau_land": s.tau_land, "k": s.k,
            "top": [site.as_dict() for site in self.sites[:10]],
        }

    def _next_site(self, position: np.ndarray) -> Event:
        """Declare the best queued site (or widen / give up)."""
        s = self.spec
        while self.sites:
            site = self.sites.pop(0)
            if self.excluded[site.i0:site.i0 + site.k, site.j0:site.j0 + site.k].any():
                continue
            if self.sites_tried >= s.max_sites:
                break
            if site.score < s.tau_land:  # cannot happen: the queue holds only sites >= tau_land
                raise InputError(f"site score {site.score} below tau_land {s.tau_land}")
            above = corridor_height((site.x, site.y), (site.x, site.y), self.obstacle_height, s.grid,
                                    s.clearance_radius)
            if s.hover_check and above > s.levels[-1] - s.transit_margin:
                self.site_log.append({"pass": self.pass_ + 1, **site.as_dict(), "declared": False,
                                      "why": f"no clear hover point: a {above:g} m prior obstacle within "
                                             f"{s.clearance_radius:g} m"})
                continue
            self.sites_tried += 1
            self.site = site
            entry = {"pass": self.pass_ + 1, **site.as_dict(), "declared": True,
                     "time_s": round(self.time_s, 3),
                     "why": f"every cell confirmed at {s.levels[-1]:g} m and score {site.score:.4f} >= "
                            f"tau_land {s.tau_land:g}"}
            self.site_log.append(entry)
            if not s.hover_check:
                ev = Event.SITE_DECLARED_UNCHECKED
            else:
                ev = Event.SITE_DECLARED if self.state == State.CONFIRM else Event.CHECK_FAILED
            what = "hover check next" if s.hover_check else "hover check off"
            self._fire(ev, f"site at ({site.x:.1f}, {site.y:.1f}) m, score {site.score:.4f} >= "
                       f"tau_land {s.tau_land:g}; {what}", score=site.score, x=site.x, y=site.y)
            self.captures = [Capture(site.x, site.y, s.levels[-1], -1, "hover_check")] if s.hover_check \
                else []
            self.cursor = 0
            return ev
        self.site = None
        why = ("hover checks exhausted" if self.sites_tried >= s.max_sites
               else "no site reaches tau_land" if self.sites_tried == 0 else "every declared site failed")
        return self._nothing_left(position, why)

    def _nothing_left(self, position: np.ndarray, why: str) -> Event:
        """Widen the search region once, or end as no_site."""
        s, g = self.spec, self.spec.grid
        far = float(self._dist.max()) + g.cell_size
        can = self.pass_ == 0 and self.radius is not None and self.radius < far
        if can:
            self.radius = min(self.radius * s.widen_factor, far)
            self.pass_ += 1
            self._fire(Event.WIDEN, f"{why}; search radius widened to {self.radius:g} m",
                       search_radius_m=self.radius)
            self._begin_pass(position)
            return Event.WIDEN
        self.captures, self.cursor = [], 0
        if self.pass_ > 0:
            why += "; the search region was already widened once"
        elif self.radius is None or self.radius >= far:
            why += "; the search region is already the whole area"
        self._fire(Event.EXHAUSTED, why)
        return Event.EXHAUSTED

    # ---- hover check and landing --------------------------------------------------------

    def hover_checked(self, outcomes, position) -> Event:
        """Result of the hover check: (k, k) outcomes of the site's cells (1 pass, 0 fail, -1 unseen)."""
        if self.state != State.HOVER_CHECK or self.next_capture() is not None or self.site is None:
            raise InputError(f"hover_checked is only valid after the hover-check capture (state "
                             f"{self.state.value!r})")
        site = self.site
        o = np.asarray(outcomes).reshape(site.k, site.k)
        passed = bool(np.all(o == 1))
        entry = self.site_log[-1]
        entry["hover_check"] = {"passed": passed, "failed_cells": int((o == 0).sum()),
                                "unseen_cells": int((o < 0).sum())}
        if passed:
            self.captures, self.cursor = [], 0
            self._fire(Event.CHECK_PASSED, f"hover check: all {site.k * site.k} cells pass again",
                       x=site.x, y=site.y)
            return Event.CHECK_PASSED
        bad = o != 1
        ii, jj = site.cells()
        self.excluded[ii[bad.ravel()], jj[bad.ravel()]] = True
        self.reasons[-1][ii[bad.ravel()], jj[bad.ravel()]] = Reason.FAILED_CHECK
        entry["why"] += (f"; hover check failed: {int((o == 0).sum())} cells failed, "
                         f"{int((o < 0).sum())} unseen")
        return self._next_site(np.asarray(position, dtype=np.float64))

    @property
    def declared_time_s(self) -> float | None:
        """Flight time (s) at which the current site was declared (None without a site)."""
        if self.site is None:
            return None
        return next(e["time_s"] for e in reversed(self.site_log) if e["declared"])

    @property
    def landing_target(self) -> tuple[float, float] | None:
        """(x, y) m of the site to land on, in state LAND."""
        return (self.site.x, self.site.y) if self.state == State.LAND and self.site else None

    def touched_down(self) -> Event:
        """The drone touched down on the site."""
        if self.state != State.LAND:
            raise InputError(f"touched_down is only valid in state 'land', not {self.state.value!r}")
        site = self.site
        ii, jj = site.cells()
        self.reasons[-1][ii, jj] = Reason.LANDED_ON
        self.site_log[-1]["landed"] = True
        self._fire(Event.TOUCHED_DOWN, f"touched down at site ({site.x:.1f}, {site.y:.1f}) m, score "
                   f"{site.score:.4f}", score=site.score)
        return Event.TOUCHED_DOWN

    # ---- why ---------------------------------------------------------------------------

    def explain(self, i: int, j: int) -> list[str]:
        """Why cell (i, j) was kept or dropped at each stage it was considered, with the numbers."""
        g, s = self.spec.grid, self.spec
        if not (0 <= i < g.rows and 0 <= j < g.cols):
            raise InputError(f"cell ({i}, {j}) is outside the {g.rows} x {g.cols} grid")
        out = []
        for st, r, e, rk in zip(self.stages, self.reasons, self.exceedance, self.rank, strict=True):
            code = Reason(int(r[i, j]))
            if code == Reason.NONE and rk[i, j] < 0 and math.isnan(e[i, j]):
                continue
            where = (f"pass {st.pass_ + 1}, level {st.level + 1} ({s.levels[st.level]:g} m)"
                     if st.kind == "level" else f"pass {st.pass_ + 1}, site choice")
            bits = [REASON_TEXT[code]]
            if not math.isnan(e[i, j]):
                bits.append(f"Pr(K > {s.kappa:g}) = {e[i, j]:.4f} (tau_feasible {s.tau_feasible:g})")
            if rk[i, j] >= 0:
                bits.append(f"rank {int(rk[i, j]) + 1}")
            if code == Reason.BUDGET_CUT:
                bits.append(f"budget {st.record.get('budget_s', float('nan')):g} s")
            if st.kind == "level" and self.level_outcome[st.level, i, j] >= 0:
                bits.append(f"trial {'success' if self.level_outcome[st.level, i, j] else 'failure'}")
            out.append(f"{where}: " + "; ".join(bits))
        return out

    def decisions(self) -> dict:
        """The decision log as plain JSON-able data: transitions, stages (counts by reason), sites."""
        return {"transitions": list(self.log), "stages": [dict(st.record) for st in self.stages],
                "sites": [dict(x) for x in self.site_log]}

    def stage_arrays(self) -> dict[str, np.ndarray]:
        """Per-stage reason, exceedance and rank arrays (S, rows, cols), and the level outcomes."""
        g = self.spec.grid
        empty = np.zeros((0, *g.shape))
        return {
            "reasons": np.stack(self.reasons) if self.reasons else empty.astype(np.int8),
            "exceedance": np.stack(self.exceedance) if self.exceedance else empty.astype(np.float32),
            "rank": np.stack(self.rank) if self.rank else empty.astype(np.int32),
            "level_outcome": self.level_outcome.copy(),
            "excluded": self.excluded.copy(),
            "feasible": self.feasible.copy(),
            "region": self.region.copy(),
        }

    # ---- resume ------------------------------------------------------------------------

    def state_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        """The planner's whole state: JSON-able metadata and arrays (for an atomic save)."""
        meta = {
            "state": self.state.value, "started": self.started, "pass": self.pass_,
            "radius": self.radius, "level": self.level, "cursor": self.cursor,
            "captures": [c.as_dict() for c in self.captures],
            "stages": [{"pass": st.pass_, "level": st.level, "kind": st.kind, "record": st.record}
                       for st in self.stages],
            "sites": [x.as_dict() for x in self.sites], "site": None if self.site is None
            else self.site.as_dict(), "site_log": self.site_log, "sites_tried": self.sites_tried,
            "log": self.log, "time_s": self.time_s, "energy_j": self.energy_j,
            "distance_m": self.distance_m,
        }
        return meta, self.stage_arrays()

    @classmethod
    def from_state_dict(cls, spec: PlannerSpec, meta: dict, arrays: dict[str, np.ndarray]
                        ) -> MissionPlanner:
        """Rebuild a planner saved by :meth:`state_dict` (same spec)."""
        p = cls(spec)
        try:
            p.state = State(meta["state"])
            p.started = bool(meta["started"])
            p.pass_ = int(meta["pass"])
            p.radius = meta["radius"]
            p.level = int(meta["level"])
            p.cursor = int(meta["cursor"])
            p.captures = [Capture(**c) for c in meta["captures"]]
            p.stages = [_Stage(st["pass"], st["level"], st["kind"], st["record"]) for st in meta["stages"]]
            p.sites = [Site(**x) for x in meta["sites"]]
            p.site = None if meta["site"] is None else Site(**meta["site"])
            p.site_log, p.sites_tried, p.log = meta["site_log"], int(meta["sites_tried"]), meta["log"]
            p.time_s, p.energy_j, p.distance_m = meta["time_s"], meta["energy_j"], meta["distance_m"]
            n = len(p.stages)
            shape = spec.grid.shape
            for name, dt in (("reasons", np.int8), ("exceedance", np.float32), ("rank", np.int32)):
                a = np.asarray(arrays[name])
                if a.shape != (n, *shape) or a.dtype != dt:
                    raise InputError(f"saved planner array {name!r} has {a.dtype} {a.shape}, expected "
                                     f"{np.dtype(dt)} {(n, *shape)}")
                setattr(p, name, list(a.copy()))
            lo = np.asarray(arrays["level_outcome"])
            if lo.shape != p.level_outcome.shape or lo.dtype != np.int8:
                raise InputError(f"saved level outcomes have {lo.dtype} {lo.shape}, expected int8 "
                                 f"{p.level_outcome.shape}")
            p.level_outcome = lo.copy()
            for name in ("excluded", "feasible", "region"):
                a = np.asarray(arrays[name])
                if a.shape != shape or a.dtype != bool:
                    raise InputError(f"saved planner mask {name!r} has {a.dtype} {a.shape}")
                setattr(p, name, a.copy())
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"saved planner state is incomplete or corrupt: {exc!r}") from None
        return p
