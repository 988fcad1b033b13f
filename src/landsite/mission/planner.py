"""The descent planner: a best-first, anytime search over candidate sites (docs/descent.md).

The planner is pure: it sees the grid geometry, its obstacle map (the prior DSM, raised where the
drone sensed a taller surface) and, through a read-only view of the evidence store
(:class:`~landsite.sensing.evidence.EvidenceView`), the exceedance Pr(K > kappa) of every cell, its
outlook and the deepest level it was tried at; it keeps no copy of them. It answers with batches of
capture points, transits and a landing target. It never sees a simulator, a frame or the truth.

The search
----------
Levels h_1 > ... > h_L lie under the ceiling (``mission.ceiling_m``); the last is the **confirm
level**, low enough to resolve the smallest hazard. The survey flies at the highest level the start
altitude reaches, never climbing above it unless nothing lower is a level. The search region is a
disc around the destination, first as wide as one survey image, grown by ``widen_factor`` ring by
ring, only when no candidate is left in it.

A **candidate** is a k x k site of cells that are still feasible (Pr(K > kappa) >= tau_feasible),
inside the region, not rejected, and not hopeless: a site whose probability would stay below
1 - ``risk`` even if every trial still to come succeeded
(:class:`~landsite.sensing.evidence.Outlook`) is no candidate. Each has a depth (the deepest level
every one of its cells has a trial at) and a next level: the survey level while some cell is
unsurveyed, then the levels below, one by one, down to the confirm level -- except that a surveyed
site whose confirm trial alone would declare it (its probability, were that trial to come next and
succeed, reaches 1 - ``risk``: :attr:`~landsite.sensing.evidence.Outlook.confirmed`) goes to the
confirm level next, the levels between left out (``direct_confirm``). Candidates are ranked by
one explicit cost (docs/descent.md),

    cost = T / P_pass + distance_cost_s_per_m * d,

T the flight time to finish the site (fly there, descend through its remaining levels to the ground,
capture), P_pass the chance it passes its confirm capture (the product over its cells of the
predictive probability that the cell's confirm trial succeeds, from the calibrated sensor model and
the cell's evidence so far) and d its distance from the destination. Without the distance term,
taking candidates in increasing T / P_pass is the order that minimises the expected time to the
first pass when each try costs its own T. Each decision takes the cheapest candidate and flies one
batch at its next level: at the survey and the levels in between, the cells of every candidate
waiting for that level, best first, with overlapping footprints within the level's budget
(``level_budget_s``); cells the budget cuts stay on the frontier and come back when they are the
best again (backtracking: the next batch may be at a level above the last). At the confirm level the
batch is one capture directly above the site, right before touchdown: its trials update the site's
cells, and the site is declared when its declared probability -- P(touchdown footprint safe) or
P(site clear), as ``declare_on`` says (:class:`landsite.belief.decision.SiteModel`: the calibrated
maps of the union bound over its cells) -- reaches 1 - ``risk``; otherwise it is rejected and the
search goes on. A declared site therefore lies in the last feasible set, every cell tried at the
confirm level. ``no_site`` comes only when no candidate is left in the whole area; ``aborted`` when
the time or energy budget is spent. Transits fly above the tallest obstacle on the segment plus a
margin; climbs and descents are vertical. The state machine is
:data:`landsite.mission.states.TRANSITIONS`; every move is logged with the numbers that caused it,
every cell a batch considered records why it was kept or dropped
(:class:`~landsite.mission.states.Reason`), and :meth:`MissionPlanner.explain` turns that into
sentences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from landsite.errors import InputError
from landsite.mission.coverage import SURVEY_MIN_GAIN, VIEW_EDGE, plan_coverage
from landsite.mission.geometry import clear_above, core_half_cells, disc, footprint_size, transit
from landsite.mission.obstacles import ObstacleMap
from landsite.mission.plan import Capture, PlannerSpec, Site
from landsite.mission.sites import block_all, block_min, union_bounds, window_sum
from landsite.mission.states import (
    END_STATES,
    LEVEL_STATES,
    REASON_TEXT,
    Event,
    Reason,
    State,
    transition,
)
from landsite.sensing.evidence import EvidenceView, LevelClosed

#: Most decisions one batch end may take before a batch is flown (each rejects, skips or widens).
_MAX_DECISIONS = 100_000


@dataclass
class _Candidates:
    """Every candidate site at one decision, as arrays over the sites (see the module docstring)."""

    i0: np.ndarray
    j0: np.ndarray
    x: np.ndarray
    y: np.ndarray
    depth: np.ndarray
    next_level: np.ndarray
    union: np.ndarray
    probability: np.ndarray
    cost: np.ndarray
    distance: np.ndarray
    hopeless: int  # sites left out: below 1 - risk even if every trial still to come succeeded

    def __len__(self) -> int:
        return int(self.i0.size)


@dataclass
class Batch:
    """The batch being flown: its level, kind, captures, and for a confirm batch its site."""

    level: int
    kind: str
    captures: list[Capture] = field(default_factory=list)
    cursor: int = 0
    site: Site | None = None
    required: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    left_out: dict[str, np.ndarray] = field(default_factory=dict)


class MissionPlanner:
    """The search as a state machine over arrays (see the module docstring).

    Drive it with :meth:`start`, then repeatedly take :meth:`next_capture` (fly there along
    :meth:`transit`, capture, then :meth:`captured`) until it returns None, and report the end of the
    batch with :meth:`batch_closed` (the level's trials and the exceedance after them), or, in state
    ``land``, fly to :attr:`landing_target`, check :meth:`descent_fits` and report
    :meth:`touched_down`. :meth:`update_totals` and :meth:`collided` may end the mission at any time.
    :attr:`state` is the current :class:`State`; :attr:`log` the transitions.
    """

    def __init__(self, spec: PlannerSpec, evidence: EvidenceView) -> None:
        g, k = spec.grid, spec.k
        for name in ("exceedance", "deepest"):
            a = getattr(evidence, name, None)
            if not isinstance(a, np.ndarray) or a.shape != g.shape:
                raise InputError(f"the evidence's {name} must be an array of the grid's shape {g.shape}, "
                                 f"got {getattr(a, 'shape', type(a).__name__)}")
        self.spec = spec
        #: The evidence store's read-only view: exceedance, outlook, deepest level tried.
        self.evidence = evidence
        self.state = State.SURVEY
        self.started = False
        self.survey = 0
        self.radius = 0.0
        self.ring = 0
        self.skipped = np.full(g.shape, -1, dtype=np.int8)   # deepest level passed over without a trial
        self._window_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.rejected = np.zeros((max(g.rows - k + 1, 0), max(g.cols - k + 1, 0)), dtype=bool)
        self.batch: Batch | None = None
        self.records: list[dict] = []
        self.reasons: list[tuple[np.ndarray, np.ndarray]] = []  # per batch: (flat cells, codes)
        self.site_log: list[dict] = []
        self.site: Site | None = None
        self.log: list[dict] = []
        self._rejected_why: list[str] = []
        self.time_s = 0.0
        self.energy_j = 0.0
        self.distance_m = 0.0
        cx, cy = g.centres()
        self._dist = np.hypot(cx - spec.destination[0], cy - spec.destination[1])
        #: The obstacle map: the prior DSM, raised where the drone sensed a taller surface.
        self.obstacles = ObstacleMap(spec.obstacle_height, g, spec.clearance_radius, spec.sensed_tolerance)

    # ---- the state machine --------------------------------------------------------------

    @property
    def done(self) -> bool:
        """True in an end state."""
        return self.state in END_STATES

    @property
    def level(self) -> int:
        """Index of the level of the batch being flown (-1 when none is)."""
        return -1 if self.batch is None else self.batch.level

    def _fire(self, event: Event, why: str, **numbers) -> Event:
        if self._rejected_why:  # the sites judged and rejected since the last transition, first
            why = "; ".join(self._rejected_why) + "; then " + why
            self._rejected_why = []
        new = transition(self.state, event)
        self.log.append({"from": self.state.value, "event": event.value, "to": new.value, "why": why,
                         "time_s": round(self.time_s, 3), **numbers})
        self.state = new
        return event

    # ---- driving -----------------------------------------------------------------------

    def start(self, position) -> None:
        """Begin the mission at ``position`` (3,) m: choose the survey level, size the first region,
        and plan the first batch."""
        if self.started:
            raise InputError("the mission planner was already started")
        s = self.spec
        p = np.asarray(position, dtype=np.float64)
        self.started = True
        self.survey = s.survey_level(float(p[2]))
        fw, fh = footprint_size(s.levels[self.survey], s.intrinsics)
        self.radius = s.search_radius if s.search_radius is not None else 0.5 * min(fw, fh)
        self.radius = min(self.radius, self._far)
        self._decide(p)

    @property
    def _far(self) -> float:
        """A radius that holds the whole area."""
        return float(self._dist.max()) + self.spec.grid.cell_size

    def next_capture(self) -> Capture | None:
        """The next capture of the current batch, or None when the batch is done (or the mission is).

        A capture whose point is no longer clear of the obstacle map (a sensed obstacle within the
        clearance radius reaches above its altitude less the transit margin) is skipped, and counted
        in the batch record as ``skipped_unsafe``.
        """
        b = self.batch
        while not self.done and b is not None and b.cursor < len(b.captures):
            cap = b.captures[b.cursor]
            if self._viewpoint_clear(cap.x, cap.y, cap.z):
                return cap
            rec = self.records[-1]
            rec["skipped_unsafe"] = rec.get("skipped_unsafe", 0) + 1
            b.cursor += 1
        return None

    def _viewpoint_clear(self, x: float, y: float, z: float) -> bool:
        """Is a capture at (x, y, z) m clear of the obstacle map? (the rule of :func:`safe_viewpoints`)"""
        s, g = self.spec, self.spec.grid
        i, j, inside = g.world_to_cell(x, y)
        if not inside:
            return True
        mask_all = disc(s.clearance_radius, g.cell_size)
        n = mask_all.shape[0] // 2
        i, j = int(i), int(j)
        i0, i1, j0, j1 = max(i - n, 0), min(i + n + 1, g.rows), max(j - n, 0), min(j + n + 1, g.cols)
        win = self.obstacles.height[i0:i1, j0:j1]
        mask = mask_all[i0 - i + n:i1 - i + n, j0 - j + n:j1 - j + n]
        return float(win[mask].max(initial=0.0)) <= z - s.transit_margin

    def captured(self) -> None:
        """The capture :meth:`next_capture` returned was taken (even if what the frame sensed has
        since made its point unclear: the next call skips only the captures still to come)."""
        b = self.batch
        if self.done or b is None or b.cursor >= len(b.captures):
            raise InputError("no capture is pending")
        b.cursor += 1

    def transit(self, a, b) -> list[np.ndarray]:
        """Waypoints from ``a`` to ``b`` (each (3,) m) above the obstacle map (:func:`transit`)."""
        s = self.spec
        return transit(a, b, self.obstacles.height, s.grid, s.clearance_radius, s.transit_margin)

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
        t_down = s.travel_s(0.0, max(float(altitude), 0.0))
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

    # ---- candidates ----------------------------------------------------------------------

    def _region(self) -> np.ndarray:
        return self._dist <= self.radius

    def _windows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Per k x k block, under the evidence so far: the union bound, log P_pass, the union bound if
        every trial still to come succeeded, and the union bound if the confirm trial alone came next
        and succeeded (None without ``direct_confirm``; cached until the next batch closes)."""
        if self._window_cache is None:
            k, o = self.spec.k, self.evidence.outlook
            self._window_cache = (union_bounds(np.clip(self.evidence.exceedance, 1e-12, 1.0), k),
                                  window_sum(np.log(np.clip(o.success, 1e-12, 1.0)), k),
                                  union_bounds(np.clip(o.best, 1e-12, 1.0), k),
                                  union_bounds(np.clip(o.confirmed, 1e-12, 1.0), k)
                                  if self.spec.direct_confirm else None)
        return self._window_cache

    def _candidates(self, position: np.ndarray) -> _Candidates:
        """Every candidate site with its depth, next level, probability and cost."""
        s, g = self.spec, self.spec.grid
        k = s.k
        tried = self.evidence.deepest
        depth = np.maximum(tried, self.skipped)
        seen = tried >= 0
        surveyable = seen | (True if s.survey_mask is None else s.survey_mask)
        alive = (self.evidence.exceedance >= s.tau_feasible) & self._region() & surveyable
        blocks = block_all(alive, k) & ~self.rejected
        i0, j0 = np.nonzero(blocks)
        site_depth = block_min(depth, k)[i0, j0].astype(np.int64)
        nxt = np.maximum(site_depth + 1, self.survey)
        union_now, log_pass, union_if, union_confirmed = self._windows()
        # a surveyed site whose confirm trial alone would declare it goes to its confirm view next:
        # the levels between could only add to what that trial decides
        if s.direct_confirm:
            direct = (site_depth >= self.survey) & (s.declared(union_confirmed[i0, j0]) >= 1.0 - s.risk)
            nxt = np.where(direct, np.maximum(nxt, s.confirm), nxt)
        hopeless = s.declared(union_if[i0, j0]) < 1.0 - s.risk
        keep = ~hopeless
        i0, j0, site_depth, nxt = i0[keep], j0[keep], site_depth[keep], nxt[keep]
        union = union_now[i0, j0]
        cx, cy = g.cell_centre(i0 + (k - 1) / 2.0, j0 + (k - 1) / 2.0)
        cx, cy = np.atleast_1d(cx), np.atleast_1d(cy)
        dist = np.hypot(cx - s.destination[0], cy - s.destination[1])
        h_next = np.asarray(s.levels)[np.minimum(nxt, s.confirm)]
        t = (s.travel_s(np.hypot(cx - position[0], cy - position[1]), np.abs(position[2] - h_next) + h_next)
             + (s.confirm - np.minimum(nxt, s.confirm) + 1) * s.dwell_s)
        p_pass = np.maximum(np.exp(log_pass[i0, j0]), 1e-6)
        prob = s.declared(union)
        return _Candidates(i0, j0, cx, cy, site_depth, nxt, union, prob,
                           t / p_pass + s.distance_cost * dist, dist, int(hopeless.sum()))

    def _site(self, c: _Candidates, m: int) -> Site:
        k = self.spec.k
        a, b = int(c.i0[m]), int(c.j0[m])
        foot, clear = self.spec.probabilities(c.union[m])
        return Site(a, b, k, float(c.x[m]), float(c.y[m]), float(c.probability[m]), float(c.union[m]),
                    float(self.evidence.exceedance[a:a + k, b:b + k].min()), float(foot),
                    None if clear is None else float(clear))

    # ---- decisions ---------------------------------------------------------------------

    def _decide(self, position: np.ndarray) -> Event:
        """Plan the next batch (or land, widen, give up): see the module docstring."""
        s = self.spec
        for _ in range(_MAX_DECISIONS):
            if self.done:
                return Event(self.log[-1]["event"])
            c = self._candidates(position)
            if not len(c):
                left_out = self._left_out(c.hopeless)
                if self.radius >= self._far:
                    self.batch = None
                    return self._fire(Event.EXHAUSTED, "no candidate site is left in the whole area"
                                      f"{left_out}", search_radius_m=self.radius, hopeless=c.hopeless)
                self.radius = min(self.radius * s.widen_factor, self._far)
                self.ring += 1
                self._fire(Event.WIDEN, f"no candidate site is left in the region{left_out}: its radius "
                           f"grows to {self.radius:g} m", search_radius_m=self.radius, ring=self.ring,
                           hopeless=c.hopeless)
                continue
            done = c.next_level > s.confirm  # every cell tried at the confirm level
            ready = done & (c.probability >= 1.0 - s.risk)
            if ready.any():
                m = int(np.flatnonzero(ready)[np.argmin(c.cost[ready])])
                return self._declare(self._site(c, m))
            if done.any():  # confirmed and still below 1 - risk: nothing left to learn about these
                self.rejected[c.i0[done], c.j0[done]] = True
                for m in np.flatnonzero(done)[:20]:
                    self.site_log.append({"batch": len(self.records), **self._site(c, m).as_dict(),
                                          "declared": False, "why": "every cell tried at the confirm level, "
                                          f"{s.declared_name} {c.probability[m]:.4f} < {1 - s.risk:g}"})
                continue
            best = int(np.argmin(c.cost))
            n = int(c.next_level[best])
            planned = (self._plan_confirm(self._site(c, best), position, c.hopeless) if n == s.confirm
                       else self._plan_level(n, c, position))
            if planned is not None:
                return planned
        raise RuntimeError(f"the planner took {_MAX_DECISIONS} decisions at one batch end without "
                           "planning a batch, declaring or giving up: each rejects, skips or widens, so "
                           "this is a bug")

    def _left_out(self, hopeless: int) -> str:
        """The decision log's words for the sites left out as unable to pass."""
        return (f" ({hopeless} sites left out: below {1 - self.spec.risk:g} even if every trial still to "
                "come succeeded)" if hopeless else "")

    def _plan_confirm(self, site: Site, position: np.ndarray, hopeless: int) -> Event | None:
        """One capture above ``site`` at the confirm level; None (the site rejected) when its point is
        not clear of the obstacle map. ``hopeless``: the sites left out as unable to pass."""
        s = self.spec
        h = s.levels[s.confirm]
        if not self._viewpoint_clear(site.x, site.y, h):
            self.rejected[site.i0, site.j0] = True
            self.site_log.append({"batch": len(self.records), **site.as_dict(), "declared": False,
                                  "why": f"no capture point clear of the obstacles {h:g} m above it"})
            return None
        rec = self._new_batch(s.confirm, "confirm", position,
                              [Capture(site.x, site.y, h, s.confirm, "confirm")],
                              site=site)
        rec["site"] = site.as_dict()
        rec["estimated_time_s"] = round(s.travel_s(math.hypot(site.x - position[0], site.y - position[1]),
                                                   abs(float(position[2]) - h)) + s.dwell_s, 3)
        ii, jj = site.cells()
        self.batch.required = ii * s.grid.cols + jj
        return self._fire(Event.CONFIRM_NEXT, f"the best site, ({site.x:.1f}, {site.y:.1f}) m "
                          f"{float(np.hypot(site.x - s.destination[0], site.y - s.destination[1])):.0f} m "
                          f"from the destination, has {s.declared_name} {site.score:.4f}: confirm it from "
                          f"{h:g} m{self._left_out(hopeless)}", x=site.x, y=site.y, score=site.score,
                          hopeless=hopeless)

    def _plan_level(self, n: int, c: _Candidates, position: np.ndarray) -> Event | None:
        """A batch at level ``n`` over the cells of every candidate waiting for it, best first.

        None when nothing could be covered (the cells without a viewpoint or worth at this level skip
        it) and a new decision is needed.
        """
        s, g = self.spec, self.spec.grid
        k = s.k
        waiting = np.flatnonzero(c.next_level == n)
        ranked = waiting[np.argsort(c.cost[waiting], kind="stable")]
        # each cell's rank: the best rank of a waiting site holding it that needs the level
        depth = np.maximum(self.evidence.deepest, self.skipped)
        rank = np.full(g.size, np.iinfo(np.int64).max, dtype=np.int64)
        r = np.arange(ranked.size, dtype=np.int64)
        for di in range(k):
            for dj in range(k):
                flat = (c.i0[ranked] + di) * g.cols + (c.j0[ranked] + dj)
                np.minimum.at(rank, flat, r)
        needs = (rank < np.iinfo(np.int64).max) & (depth.reshape(-1) < n)
        order = np.flatnonzero(needs)
        order = order[np.argsort(rank[order], kind="stable")]
        required = np.zeros(g.shape, dtype=bool)
        required.reshape(-1)[order] = True
        h = s.levels[n]
        remaining = max(s.time_budget_s - self.time_s, 0.0)
        best = int(ranked[0])  # the level's budget starts once the drone is over its best candidate
        reach = s.travel_s(math.hypot(c.x[best] - position[0], c.y[best] - position[1]), abs(position[2] - h))
        budget = min(s.level_budget_s[n] + reach, remaining)
        cov = plan_coverage(order, required, g, core_half_cells(h, s.intrinsics, g.cell_size, s.overlap),
                            clear_above(self.obstacles.clearance(), h, s.transit_margin),
                            position, h, budget, s.speed_h, s.speed_v, s.dwell_s, self.obstacles.occluders(),
                            core_half_cells(h, s.intrinsics, g.cell_size, VIEW_EDGE),
                            self._min_gain(n, h, int(required.sum())))
        kind = "survey" if n == self.survey else "descend"
        if not len(cov.points):
            blind = cov.no_viewpoint | cov.low_gain
            if blind.any():  # this level cannot see them: they go on to the next one
                self.skipped[blind] = np.maximum(self.skipped[blind], n)
                return None
            return self._fire(Event.BUDGET_SPENT, f"the remaining flight time {remaining:.1f} s cannot "
                              f"fly a batch at level {n + 1} ({h:g} m)", level=n + 1, remaining_s=remaining)
        captures = [Capture(float(x), float(y), h, n, kind) for x, y in cov.points]
        rec = self._new_batch(n, kind, position, captures)
        rec.update(required=int(required.sum()), candidates=int(ranked.size),
                   estimated_time_s=round(cov.estimated_time, 3), budget_s=budget,
                   budget_cut=int(cov.budget_cut.sum()), no_viewpoint=int(cov.no_viewpoint.sum()),
                   low_gain=int(cov.low_gain.sum()), best_site=self._site(c, int(ranked[0])).as_dict())
        self.batch.required = order
        self.batch.left_out = {"budget_cut": cov.budget_cut, "no_viewpoint": cov.no_viewpoint,
                               "low_gain": cov.low_gain}
        skip = cov.no_viewpoint | cov.low_gain
        self.skipped[skip] = np.maximum(self.skipped[skip], n)
        previous = self.records[-2]["level"] - 1 if len(self.records) > 1 else -1
        if kind == "survey":
            ev = Event.SURVEY_NEXT
        elif self.state in (State.DESCEND, State.CONFIRM) and n < previous:
            ev = Event.BACKTRACK
        else:
            ev = Event.DESCEND_NEXT
        top = rec["best_site"]
        back = (f"back to level {n + 1} from level {previous + 1}: the best candidate left is still "
                f"waiting there (cut by a budget, or behind sites that failed); " if ev == Event.BACKTRACK
                else "")
        return self._fire(ev, f"{back}level {n + 1} ({h:g} m) over {int(required.sum())} cells of "
                          f"{ranked.size} candidate sites, the best ({top['x']:.1f}, {top['y']:.1f}) m: "
                          f"{len(captures)} captures, about {cov.estimated_time:.0f} s",
                          level=n + 1, captures=len(captures), revisit=ev == Event.BACKTRACK)

    def _min_gain(self, n: int, altitude: float, required: int) -> int:
        """Required cells a capture of level ``n`` must newly see to be flown: one site's k x k, and at
        the survey also :data:`SURVEY_MIN_GAIN` of a core (or of the ``required`` cells, if fewer), so
        the survey does not chase every cell hidden in the lee of a building."""
        s = self.spec
        if n != self.survey:
            return s.k * s.k
        nr, nc = core_half_cells(altitude, s.intrinsics, s.grid.cell_size, s.overlap)
        return max(s.k * s.k, math.ceil(SURVEY_MIN_GAIN * min((2 * nr + 1) * (2 * nc + 1), required)))

    def _new_batch(self, n: int, kind: str, position: np.ndarray, captures: list[Capture],
                   site: Site | None = None) -> dict:
        s = self.spec
        self.batch = Batch(n, kind, captures, site=site)
        rec = {"batch": len(self.records) + 1, "level": n + 1, "altitude_m": s.levels[n], "kind": kind,
               "captures": len(captures), "search_radius_m": self.radius, "ring": self.ring,
               "time_start_s": round(self.time_s, 3),
               "from": [round(float(v), 2) for v in np.asarray(position)[:3]]}
        self.records.append(rec)
        return rec

    # ---- the end of a batch --------------------------------------------------------------

    def batch_closed(self, closed: LevelClosed, position) -> Event:
        """The current batch ended: its level was closed (``closed``: the trials it got, already in the
        evidence the planner reads) with the drone at ``position`` (3,) m."""
        if self.state not in LEVEL_STATES or self.batch is None or self.next_capture() is not None:
            raise InputError(f"batch_closed is only valid at the end of a batch (state {self.state.value!r})")
        g, b = self.spec.grid, self.batch
        if closed.level != b.level:
            raise InputError(f"level {closed.level + 1} was closed, the batch flew level "
                             f"{b.level + 1}")
        cells, outcomes = closed.trials.cells, closed.trials.outcomes
        self._window_cache = None
        # cells the batch planned but that got no trial at its level: the level passed them over
        got = np.zeros(g.size, dtype=bool)
        got[cells] = True
        planned = b.required[~got[b.required]]
        if b.left_out:
            planned = planned[~b.left_out["budget_cut"].reshape(-1)[planned]]
        flat_skip = self.skipped.reshape(-1)
        flat_skip[planned] = np.maximum(flat_skip[planned], b.level)
        rec = self.records[-1]
        rec.update(trials=int(cells.size), successes=int(np.count_nonzero(outcomes == 1)),
                   time_end_s=round(self.time_s, 3))
        self._record_reasons(b, got)
        if b.kind == "confirm":
            return self._judge(b.site, np.asarray(position, dtype=np.float64), cells[outcomes == 0])
        return self._decide(np.asarray(position, dtype=np.float64))

    def _record_reasons(self, b: Batch, got: np.ndarray) -> None:
        """Why each cell the batch planned was kept or dropped (sparse: only those cells)."""
        s = self.spec
        req = b.required
        codes = np.full(req.size, Reason.KEPT, dtype=np.int8)
        codes[self.evidence.exceedance.reshape(-1)[req] < s.tau_feasible] = Reason.BELOW_TAU
        codes[~got[req]] = Reason.UNOBSERVED
        for name, reason in (("budget_cut", Reason.BUDGET_CUT), ("no_viewpoint", Reason.NO_VIEWPOINT),
                             ("low_gain", Reason.LOW_GAIN)):
            if name in b.left_out:
                codes[b.left_out[name].reshape(-1)[req]] = reason
        self.reasons.append((req.astype(np.int32), codes))
        counts = np.bincount(codes, minlength=len(Reason))
        self.records[-1]["cells"] = {Reason(v).name.lower(): int(n) for v, n in enumerate(counts) if n}

    def _judge(self, site: Site, position: np.ndarray, failed: np.ndarray) -> Event:
        """After the confirm capture above ``site``, whose cells ``failed`` (flat indices) failed their
        trial: declare it, or reject it and decide again."""
        s = self.spec
        ii, jj = site.cells()
        spot = site.touchdown_cells(s.grid.cols)
        e = np.clip(self.evidence.exceedance[ii, jj], 0.0, 1.0)
        union = float(union_bounds(e.reshape(site.k, site.k), site.k)[0, 0])
        prob = float(s.declared(union))
        foot, clear = s.probabilities(union)
        judged = Site(site.i0, site.j0, site.k, site.x, site.y, prob, union, float(e.min()), float(foot),
                      None if clear is None else float(clear))
        self.records[-1]["site"] = judged.as_dict()
        tried = bool(np.all(self.evidence.deepest[ii, jj] >= s.confirm))
        feasible = bool(np.all(e >= s.tau_feasible))
        seen_clear = not np.isin(spot, failed).any()
        if tried and feasible and seen_clear and prob >= 1.0 - s.risk:
            return self._declare(judged)
        self.rejected[site.i0, site.j0] = True
        why = ("a cell got no trial at the confirm level" if not tried else
               f"a cell fell below tau_feasible (lowest Pr(K > kappa) {e.min():.4f})" if not feasible else
               "the cell under the touchdown point failed its confirm trial: the last view saw something "
               "on the spot the drone would land on" if not seen_clear else
               f"{s.declared_name} {prob:.4f} < {1 - s.risk:g}")
        self.site_log.append({"batch": len(self.records), **judged.as_dict(), "declared": False, "why": why})
        self._rejected_why.append(f"site ({site.x:.1f}, {site.y:.1f}) m rejected after its confirm capture: "
                                  f"{why}")
        ci = self.reasons[-1][0]
        codes = self.reasons[-1][1]
        codes[np.isin(ci, ii * s.grid.cols + jj) & (codes == Reason.KEPT)] = Reason.SITE_REJECTED
        return self._decide(position)

    def _declare(self, site: Site) -> Event:
        s = self.spec
        self.site = site
        self.batch = None
        self.site_log.append({"batch": len(self.records), **site.as_dict(), "declared": True,
                              "time_s": round(self.time_s, 3),
                              "why": f"every cell tried at the confirm level ({s.levels[s.confirm]:g} m) and "
                                     f"{s.declared_name} {site.score:.4f} >= {1 - s.risk:g}"})
        return self._fire(Event.SITE_DECLARED, f"site at ({site.x:.1f}, {site.y:.1f}) m: {s.declared_name} "
                          f"{site.score:.4f} >= {1 - s.risk:g}", score=site.score, x=site.x, y=site.y)

    # ---- landing -------------------------------------------------------------------------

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
        self.site_log[-1]["landed"] = True
        return self._fire(Event.TOUCHED_DOWN, f"touched down at site ({site.x:.1f}, {site.y:.1f}) m, "
                          f"{self.spec.declared_name} {site.score:.4f}", score=site.score)

    # ---- why ---------------------------------------------------------------------------

    def explain(self, i: int, j: int) -> list[str]:
        """Why cell (i, j) was kept or dropped in each batch that considered it, with the numbers."""
        g, s = self.spec.grid, self.spec
        if not (0 <= i < g.rows and 0 <= j < g.cols):
            raise InputError(f"cell ({i}, {j}) is outside the {g.rows} x {g.cols} grid")
        c = i * g.cols + j
        out = []
        for rec, (cells, codes) in zip(self.records, self.reasons, strict=False):
            hit = np.flatnonzero(cells == c)
            if not hit.size:
                continue
            code = Reason(int(codes[hit[0]]))
            out.append(f"batch {rec['batch']}, level {rec['level']} ({rec['altitude_m']:g} m, "
                       f"{rec['kind']}): "
                       f"{REASON_TEXT[code]}")
        if self.site is not None:
            ii, jj = self.site.cells()
            if np.any((ii == i) & (jj == j)):
                what = REASON_TEXT[Reason.LANDED_ON] if self.state == State.LANDED else "in the declared site"
                out.append(f"{what}"
                           f": {s.declared_name} {self.site.score:.4f}")
        if not out:
            never = s.survey_mask is not None and not s.survey_mask[i, j]
            out.append(REASON_TEXT[Reason.OUTSIDE if self._dist[i, j] > self.radius else
                                   Reason.PRIOR_TOO_LOW if never else Reason.NONE])
        e, d = self.evidence.exceedance[i, j], int(self.evidence.deepest[i, j])
        out.append(f"now: Pr(K > {s.kappa:g}) = {e:.4f} (tau_feasible {s.tau_feasible:g}), "
                   f"deepest trial at level {d + 1 if d >= 0 else 'none'}")
        return out

    def decisions(self) -> dict:
        """The decision log as plain JSON-able data: transitions, batches, sites."""
        return {"transitions": list(self.log), "batches": [dict(r) for r in self.records],
                "sites": [dict(x) for x in self.site_log]}
