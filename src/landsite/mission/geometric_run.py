"""The closed loop of the ``geometric`` baseline over a simulator: :class:`GeometricMission` flies the
state machine of :mod:`landsite.mission.geometric` (PX4's waypoint generator) and writes its record.

The record follows the schema of every strategy (``landsite.app.strategies``): outcome, the
declared site (the belief-grid cells the landing mask overlaps; no score), the touchdown, and in
``decisions`` one entry per hover point (where, the ground seen, the loiter altitude, how many cells
could land after the votes, the patch found as its offset in cells from the drone).
"""

from __future__ import annotations

import math
import time

import numpy as np

from landsite.errors import InputError, SimulatorError
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.mission import events
from landsite.mission.geometric import (
    END_STATES,
    FLYING_STATES,
    PX4_DEFAULTS,
    CellStats,
    Event,
    SlpParams,
    State,
    blend,
    cell_statistics,
    classify,
    find_patch,
    ground_height,
    landing_mask,
    local_grid,
    next_spiral_index,
    patch_cells,
    spiral_goal,
    transition,
    vote,
)
from landsite.mission.geometry import CAPTURE_YAW, corridor_height, destination, site_cells, transit
from landsite.mission.latency import ComputerClock
from landsite.mission.record import MissionRecord, compute_times, config_digest, flight_totals
from landsite.mission.run import thumbnail
from landsite.mission.sites import nearest_block
from landsite.sensing.camera import back_project_image

#: Captures of ALTITUDE_CHANGE at one hover point before the drone gives the point up (not in PX4).
MAX_ALTITUDE_STEPS = 8

#: Thumbnails kept for the GIF: each hover point's first and last frame, up to this many.
MAX_THUMBS = 120

#: The prior-map labels a PX4 operator puts the LAND waypoint on: open ground the map shows.
WAYPOINT_LABELS = ("plaza", "grass")


def land_waypoint(cfg, prior_label: np.ndarray, grid: Grid) -> tuple[float, float] | None:
    """Where a PX4 operator puts the LAND waypoint: the centre (x, y) m of the k x k block of
    prior-map cells (``prior_label`` (rows, cols)) all plaza or grass whose centre is nearest the
    destination, k the site edge of every strategy; None when the map shows no such block."""
    k = site_cells(cfg.flight.drone_radius, cfg.mission.clearance_margin, grid.cell_size)
    open_ground = np.isin(prior_label, [label_id(n) for n in WAYPOINT_LABELS])
    found = nearest_block(open_ground, k, grid, destination(cfg, grid))
    if found is None:
        return None
    x, y = grid.cell_centre(found[0] + (k - 1) / 2.0, found[1] + (k - 1) / 2.0)
    return float(x), float(y)


class GeometricMission:
    """One mission of the geometric planner over a simulator (see the module docstring).

    Parameters
    ----------
    cfg : Config
        ``mission`` (destination, budgets, transit margin, clearance margin), ``flight``.
    sim : Simulator
        The world, freshly reset with ``seed``; only its depth, poses and the prior DSM are used.
    seed : int
        Recorded in the record.
    params : SlpParams
        The planner's parameters (PX4's defaults).
    progress : callable(event), optional
        :mod:`landsite.mission.events`' FrameDone, Decision and Ended, as the descent's.
    computer : ComputerClock, optional
        The flight computer's processing latency (:mod:`landsite.mission.latency`): every frame
        decides the next move, so the drone hovers after each until it is processed.
    land_at : (x, y) m, optional
        The LAND waypoint, where the first loiter and the spiral are: the destination when None
        (:func:`land_waypoint` is where a PX4 operator puts it). Distances are still reported from
        the destination.
    """

    def __init__(self, cfg, sim, seed: int, *, params: SlpParams = PX4_DEFAULTS, progress=None,
                 computer: ComputerClock | None = None, land_at: tuple[float, float] | None = None) -> None:
        if not isinstance(params, SlpParams):
            raise InputError(f"params must be SlpParams, got {type(params).__name__}")
        self.cfg, self.sim, self.seed, self.params = cfg, sim, int(seed), params
        self.computer = computer
        self.progress = progress or events.ignore
        self.grid = sim.grid
        self.dest = destination(cfg, self.grid)
        if land_at is not None:
            x, y = (float(v) for v in land_at)
            if not self.grid.contains(x, y):
                raise InputError(f"the LAND waypoint {land_at!r} is not a point (x, y) m of the area "
                                 f"{self.grid.bounds}")
        self.land_at = self.dest if land_at is None else (x, y)
        self.heights = sim.prior_map().height
        self.mask = landing_mask(params.smoothing_land_cell)
        self.timings = dict.fromkeys(("render", "statistics", "decision", "flight"), 0.0)
        self.trajectory = [[float(sim.time), *np.asarray(sim.position, dtype=float).tolist()]]
        self.frames = 0
        self.thumbs: list[np.ndarray] = []
        self.captions: list[str] = []
        self.hover_points: list[dict] = []
        self.error: str | None = None
        self.site: dict | None = None
        self.touchdown: dict | None = None
        self.why = ""
        # the hover point being worked on
        self.goal = np.zeros(3)
        self.local: Grid | None = None
        self.stats: CellStats | None = None
        self.anchor: tuple[tuple[float, float], float] | None = None  # ((x, y), z) of the first loiter
        self.spiral_index = -1
        self.patch: tuple[float, float] | None = None
        self.can_land = np.zeros((params.cells, params.cells), dtype=bool)
        self.declared = ""

    # -- flight primitives -----------------------------------------------------------------

    def _spent(self) -> bool:
        t, _, e = self.sim.odometry
        m = self.cfg.mission
        if t > m.time_budget_s or e > m.energy_budget_j:
            self.why = (f"budget spent: {t:.0f} s of {m.time_budget_s:g} s, {e:.0f} J of "
                        f"{m.energy_budget_j:g} J")
            return True
        return False

    def _fly(self, waypoints) -> Event | None:
        """Fly the waypoints; COLLIDED or BUDGET_SPENT, or None when all went well."""
        for wp in waypoints:
            t0 = time.perf_counter()
            rep = self.sim.fly_to(wp, CAPTURE_YAW)
            self.timings["flight"] += time.perf_counter() - t0
            self.trajectory.append([float(rep.timestamp), *[float(v) for v in rep.position]])
            if rep.collision:
                self.error = f"collision at {rep.collision_at}"
                return Event.COLLIDED
            if self._spent():
                return Event.BUDGET_SPENT
        return None

    def _capture(self, purpose: str) -> CellStats | Event:
        """One frame's statistics on the hover point's grid, or COLLIDED."""
        t0 = time.perf_counter()
        try:
            frame = self.sim.capture()
        except SimulatorError as exc:
            self.error = str(exc)
            return Event.COLLIDED
        self.timings["render"] += time.perf_counter() - t0
        self.frames += 1
        if self.computer is not None:  # the next move needs this frame: wait for it
            self.computer.captured(frame.timestamp)
            _, rep = self.computer.wait(float(self.sim.time))
            if rep is not None:
                self.trajectory.append([float(rep.timestamp), *[float(v) for v in rep.position]])
                if rep.collision:
                    self.error = f"collision while waiting for the flight computer at {rep.collision_at}"
                    return Event.COLLIDED
        t0 = time.perf_counter()
        pts = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
        stats = cell_statistics(pts, self.local)
        self.timings["statistics"] += time.perf_counter() - t0
        self.progress(events.FrameDone(int(frame.frame_id), purpose, float(frame.pose.x), float(frame.pose.y),
                                       float(frame.altitude), float(frame.timestamp)))
        point = self.hover_points[-1]
        if len(self.thumbs) < MAX_THUMBS and (point["frames"] == 0 or purpose == "vote-last"):
            self.thumbs.append(thumbnail(frame.rgb))
            self.captions.append(f"#{frame.frame_id} point {len(self.hover_points) - 1} {purpose} "
                                 f"{frame.altitude:.1f} m  t={frame.timestamp:.0f} s")
        point["frames"] += 1
        return stats

    # -- the states ------------------------------------------------------------------------

    def _goto(self) -> Event:
        """Pick the goal (the destination, then the spiral's next point) and fly there."""
        pos = np.asarray(self.sim.position, dtype=np.float64)
        r = self.cfg.flight.drone_radius + self.cfg.mission.clearance_margin
        margin = self.cfg.mission.transit_margin
        if not self.hover_points:
            xy, z = self.land_at, pos[2]
        else:
            if self.anchor is None:
                self.anchor = (float(pos[0]), float(pos[1])), float(pos[2])
            n = next_spiral_index(self.anchor[0], self.spiral_index, self.grid.bounds, self.params)
            if n is None:
                self.why = (f"the spiral around {_xy(self.anchor[0])} left the area after "
                            f"{len(self.hover_points)} hover points")
                return Event.EXHAUSTED
            self.spiral_index = n
            xy, z = spiral_goal(self.anchor[0], n, self.params), self.anchor[1]
        floor = corridor_height(np.array(xy), np.array(xy), self.heights, self.grid, r) + margin
        self.goal = np.array([xy[0], xy[1], max(z, floor)])
        self.hover_points.append({"x": round(xy[0], 3), "y": round(xy[1], 3),
                                  "spiral_index": None if self.anchor is None else self.spiral_index,
                                  "frames": 0, "altitude_steps": 0, "ground_m": None,
                                  "loiter_altitude_m": None, "can_land_cells": None, "patch": None})
        self.local = local_grid(xy[0], xy[1], self.params)
        end = self._fly(transit(pos, self.goal, self.heights, self.grid, r, margin))
        self.stats = None
        if end is None:
            self.why = f"over {_xy(self.goal)} at {self.goal[2]:.1f} m"
        return end or Event.ARRIVED

    def _altitude_change(self) -> Event:
        point = self.hover_points[-1]
        stats = self._capture("altitude")
        if isinstance(stats, Event):
            return stats
        self.stats = stats  # the drone moved since the last frame: the blend starts here
        t0 = time.perf_counter()
        ground = ground_height(stats.mean, self.params.smoothing_land_cell, self.params.ground_percentile)
        self.timings["decision"] += time.perf_counter() - t0
        z = float(np.asarray(self.sim.position)[2])
        if ground is None:
            self.why = "no depth over the central cells"
            return Event.UNSETTLED
        point["ground_m"] = round(ground, 3)
        if abs(abs(z - ground) - self.params.loiter_height) < self.params.vertical_range_error:
            point["loiter_altitude_m"] = round(z, 3)
            self.why = f"{z - ground:.2f} m above the ground at {ground:.2f} m"
            return Event.IN_RANGE
        if point["altitude_steps"] >= MAX_ALTITUDE_STEPS:
            self.why = f"not settled at the loiter height after {MAX_ALTITUDE_STEPS} altitude changes"
            return Event.UNSETTLED
        point["altitude_steps"] += 1
        target = np.array([self.goal[0], self.goal[1], ground + self.params.loiter_height])
        self.why = f"ground at {ground:.2f} m: {z:.1f} m -> {target[2]:.1f} m"
        return self._fly([target]) or Event.ALTITUDE_STEP

    def _loiter(self) -> Event:
        p = self.params
        h = np.zeros((p.cells, p.cells))
        for k in range(p.decision_frames):
            stats = self._capture("vote-last" if k == p.decision_frames - 1 else "vote")
            if isinstance(stats, Event):
                return stats
            t0 = time.perf_counter()
            self.stats = blend(self.stats, stats, p.alpha)
            self.timings["statistics"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            h = vote(h, classify(self.stats, p), p.beta)
            self.timings["decision"] += time.perf_counter() - t0
            if self._spent():
                return Event.BUDGET_SPENT
        self.can_land = h > p.can_land_thr
        self.hover_points[-1]["can_land_cells"] = int(self.can_land.sum())
        self.why = f"{int(self.can_land.sum())} of {h.size} cells can land after {p.decision_frames} votes"
        return Event.VOTED

    def _evaluate(self) -> Event:
        t0 = time.perf_counter()
        found = find_patch(self.can_land, self.mask)
        self.timings["decision"] += time.perf_counter() - t0
        if found is None:
            self.why = "no landing patch in the grid"
            return Event.NO_PATCH
        r, c = found
        half = self.params.cells // 2
        self.hover_points[-1]["patch"] = [int(r - half), int(c - half)]
        xs, ys = self.local.cell_centre(r, c)
        x, y = float(xs), float(ys)
        cells = patch_cells(self.local, found, self.mask, self.grid)
        i = [a for a, _ in cells]
        j = [b for _, b in cells]
        self.site = {"i0": min(i), "j0": min(j), "k": max(max(i) - min(i), max(j) - min(j)) + 1,
                     "x": x, "y": y, "score": None, "declared_time_s": float(self.sim.time), "cells": cells,
                     "patch_half_m": (self.params.smoothing_land_cell + 0.5) * self.params.cell_size}
        self.patch = (x, y)
        off = math.hypot(x - self.dest[0], y - self.dest[1])
        self.declared = self.why = (f"patch at ({r - half:+d}, {c - half:+d}) cells from the drone, "
                                    f"{off:.1f} m from the destination")
        return Event.PATCH_FOUND

    def _goto_land(self) -> Event:
        z = float(np.asarray(self.sim.position)[2])
        self.why = f"over the patch centre {_xy(self.patch)}"
        return self._fly([np.array([self.patch[0], self.patch[1], z])]) or Event.ARRIVED

    def _land(self) -> Event:
        t0 = time.perf_counter()
        td = self.sim.land(self.patch)
        self.timings["flight"] += time.perf_counter() - t0
        self.trajectory.append([float(td.timestamp), *[float(v) for v in self.sim.position]])
        self.touchdown = td.as_record(self.dest)
        if td.collision:
            self.error = "collision on the landing approach"
            return Event.COLLIDED
        self.why = f"touched down at {_xy(td.touchdown)}"
        return Event.TOUCHED_DOWN

    # -- the loop --------------------------------------------------------------------------

    def run(self) -> dict:
        """Fly the mission to an end state; return its record (no verdict: the evaluator judges)."""
        handlers = {State.GOTO: self._goto, State.ALTITUDE_CHANGE: self._altitude_change,
                    State.LOITER: self._loiter, State.EVALUATE_GRID: self._evaluate,
                    State.GOTO_LAND: self._goto_land, State.LAND: self._land}
        state = State.GOTO
        while state not in END_STATES:
            self.why = ""
            event = Event.BUDGET_SPENT if state in FLYING_STATES and self._spent() else handlers[state]()
            new = transition(state, event)
            self.progress(events.Decision(state.value, event.value, new.value, self.why or self.error or ""))
            state = new
        self.progress(events.Ended(state.value))
        return self._record(state)

    def _record(self, state: State) -> dict:
        m = self.params
        return MissionRecord(
            state.value, self.seed, "depth", config_digest(self.cfg), self.dest,
            flight_totals(self.sim.odometry, self.frames, self.computer), compute_times(self.timings),
            self.trajectory, site=self.site, touchdown=self.touchdown, error=self.error,
            decisions={"land_waypoint": list(self.land_at), "hover_points": self.hover_points,
                       "why": self.declared if state is State.LANDED else self.why or self.error,
                       "cell_size_m": m.cell_size, "grid_cells": m.cells,
                       "loiter_height_m": m.loiter_height, "decision_frames": m.decision_frames},
        ).as_json()


def _xy(p) -> str:
    return f"({float(p[0]):.1f}, {float(p[1]):.1f}) m"
