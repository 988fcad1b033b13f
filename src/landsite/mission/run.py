"""The closed loop: fly, capture, segment, ledger, update, plan — until the mission ends.

:class:`Mission` drives a :class:`~landsite.mission.planner.MissionPlanner` over any
:class:`~landsite.mission.simulator.Simulator` with any segmenter (BiSeNet or the oracle) and either belief
model (GBD or Binomial). Mission code sees what the drone senses — Frames, their segmentation and
depth, the prior map — and never the truth. Its record keeps the true touchdown point the simulator
reports, and ``site_safe`` stays None: the verdict (truth at the true touchdown footprint) is the
evaluator's, :mod:`landsite.app.verdict`, asked by the caller after the mission ended.

After every frame the highest back-projected point of each cell (its sensed surface height) raises
the planner's obstacle map, so an obstacle the prior DSM does not know (a crane on a new building
site) is flown over, not into.

Interrupt and resume
--------------------
With a state directory, the whole mission state is saved after every frame and every decision, as
one generation of a :class:`~landsite.mission.checkpoint.StateStore` (written whole or not at all, every
file with its SHA-256): the level ledger (the evidence store's one record of the trials: the belief
grid, exceedance and outlook are rebuilt from it), planner (with its sensed obstacles), the per-level
exceedance maps, the record so far, and the simulator's command log. The simulator is restored by
replaying that log from its seed (the embedded simulator is deterministic given its seed and
commands; the replay checks the clock and position against the saved ones), and the segmenters are
stateless functions of (seed, frame id), so a resumed mission continues exactly where the saved one
stopped and ends with the same record, timings aside; a state that was changed after it was saved is
refused.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from landsite.belief import BeliefGrid, posterior
from landsite.errors import FileFormatError, InputError, SimulatorError
from landsite.files import atomic_path
from landsite.inputs import load_npy, load_npz
from landsite.levels import Level, levels_of
from landsite.mission.checkpoint import ARRAY_LIMIT, StateStore
from landsite.mission.events import (
    BatchPlanned,
    Captured,
    Decision,
    Ended,
    FrameDone,
    Landing,
    LevelDone,
    Progress,
    Waypoint,
    ignore,
)
from landsite.mission.geometry import CAPTURE_YAW
from landsite.mission.latency import ComputerClock
from landsite.mission.plan import PlannerSpec, survey_level
from landsite.mission.planner import MissionPlanner
from landsite.mission.planner_state import planner_state, restore_planner
from landsite.mission.reachability import check_reachability
from landsite.mission.record import MissionRecord, compute_times, config_digest, flight_totals, plain_json
from landsite.mission.simulator import Simulator, TouchdownReport
from landsite.mission.states import LEVEL_STATES, State
from landsite.prior import prior_layers, prior_table
from landsite.sensing.evidence import EvidenceStore
from landsite.sensing.ledger import LevelLedger
from landsite.sensing.pipeline import FrameUpdate, Segmenter, SensingPipeline
from landsite.validate import clipped, shown

#: Compute stages timed for mission.json, in order.
STAGES = ("render", "segment", "trials", "belief", "plan", "flight", "io")
#: Edge (px) of the longer side of the thumbnails kept for the descent GIF.
THUMB_PX = 240


class Mission:
    """One mission of the multi-resolution descent over a simulator.

    Parameters
    ----------
    cfg : Config
        The whole configuration (``mission``, ``sensing``, ``flight``, ``camera``, ``grid``, ``prior``).
    sim : Simulator
        The world (embedded or AirSim), freshly reset with ``seed`` (its position is the start).
    segmenter : object with ``segment(frame) -> P``
        BiSeNet or the oracle.
    seed : int
        The mission's seed (the simulator was reset with it; replayed on resume).
    sensor : str
        Name of the segmenter, for the record ("oracle", "bisenet").
    state_dir : path, optional
        Where the mission state is saved after every frame (None: not saved).
    progress : callable(event), optional
        Called with each :mod:`landsite.mission.events` event as the mission goes: BatchPlanned,
        Waypoint after every leg flown, Captured with every Frame, FrameDone, LevelDone when a
        batch's level is closed, Decision for every transition of the planner, Landing when the site
        is declared (before the drone flies over it and lands), Ended.
    keep_thumbnails : bool
        Keep a small copy of every captured image for the descent GIF.
    computer : ComputerClock, optional
        The flight computer's processing latency (:mod:`landsite.mission.latency`): the drone hovers
        at the end of each batch until the batch's frames are processed. None: decisions are free.
    """

    def __init__(self, cfg, sim: Simulator, segmenter: Segmenter, *, seed: int, sensor: str = "oracle",
                 state_dir: str | Path | None = None,
                 progress: Progress | None = None,
                 keep_thumbnails: bool = True, computer: ComputerClock | None = None) -> None:
        self.cfg, self.sim, self.segmenter = cfg, sim, segmenter
        self.computer = computer
        self.waits: dict[int, float] = {}  # batch -> seconds hovered waiting for the computer
        self.seed, self.sensor = int(seed), str(sensor)
        self.state_dir = None if state_dir is None else Path(state_dir)
        self.store = None if state_dir is None else StateStore(state_dir)
        self.progress = progress or ignore
        self.keep_thumbnails = keep_thumbnails
        self.timings = dict.fromkeys(STAGES, 0.0)
        m = cfg.mission
        t0 = time.perf_counter()
        self.table = prior_table(cfg.prior.table)
        self.reach = check_reachability(cfg, self.table)
        self.grid = sim.grid
        prior = sim.prior_map()
        if prior.grid != self.grid:
            raise InputError(f"the prior map's grid {prior.grid} is not the simulator's belief grid "
                             f"{self.grid}")
        self.prior_label = np.asarray(prior.label)
        alpha, beta, obstacles = prior_layers(prior.label, prior.height, self.table)
        self.obstacles = obstacles
        self._prior_beta = (alpha, beta)
        self.levels = levels_of(cfg)
        self.evidence = self._evidence()
        self.pipeline = SensingPipeline.from_config(segmenter, self.evidence, cfg)
        survey = survey_level([lv.altitude for lv in self.levels], float(np.asarray(sim.position)[2]),
                              cfg.sensing.level_tolerance)
        self.spec = PlannerSpec.from_config(
            cfg, self.grid, obstacles, self.levels,
            survey_mask=worth_surveying(alpha, beta, self.prior_label, self.levels[survey], m.kappa,
                                        m.tau_feasible))
        self.planner = MissionPlanner(self.spec, self.evidence)
        self.timings["plan"] += time.perf_counter() - t0
        # the record so far (all JSON-able), and what the report needs
        self.commands: list[list] = []
        self.trajectory: list[list[float]] = []      # [t, x, y, z] navigation positions
        self.frames: list[dict] = []                 # one entry per capture
        self.level_maps: list[np.ndarray] = []       # exceedance (rows, cols) after each batch
        self.level_map_info: list[dict] = []
        self.landing: dict | None = None             # planned and flown time of the landing
        self.touchdown: dict | None = None
        self.error: str | None = None
        self.thumbs: list[np.ndarray] = []
        self.touchdown_report: TouchdownReport | None = None  # the simulator's (no verdict)
        self._told = 0                               # planner transitions handed to progress

    def _evidence(self, ledger: LevelLedger | None = None) -> EvidenceStore:
        """The one construction path of the mission's evidence: the prior's belief grid, the
        configuration's levels, and their ledger (a saved one: its trials committed in order)."""
        alpha, beta = self._prior_beta
        return EvidenceStore.from_config(self.grid, self.cfg, BeliefGrid(alpha, beta, n_max=len(self.levels)),
                                         prior_label=self.prior_label, ledger=ledger, levels=self.levels)

    @property
    def ledger(self) -> LevelLedger:
        """The level ledger (the evidence store's)."""
        return self.evidence.ledger

    @property
    def belief(self) -> BeliefGrid:
        """The belief grid (the evidence store's)."""
        return self.evidence.belief

    # ---- the loop ----------------------------------------------------------------------

    def run(self) -> dict:
        """Fly the mission to its end; return the record (see :meth:`record`)."""
        p = self.planner
        if not p.started:
            t0 = time.perf_counter()
            pos = np.asarray(self.sim.position, dtype=np.float64)
            self.trajectory.append([float(self.sim.time), *pos.tolist()])
            p.start(pos)
            self.timings["plan"] += time.perf_counter() - t0
            self._tell_decisions()
            self._announce()
            self._save(full=True)
        while not p.done:
            if p.state == State.LAND:
                self._land()
                self._save(full=True)
                continue
            cap = p.next_capture()
            if cap is None:
                self._end_of_batch()
                self._save(full=True)
                continue
            if not self._fly(cap.position):
                self._save(full=True)
                break
            self._capture(cap)
            self._save(full=False)
        self._tell_decisions()
        self.progress(Ended(p.state.value))
        return self.record()

    def _tell_decisions(self) -> None:
        """Hand the planner's transitions not yet told to ``progress`` (a Decision each)."""
        log = self.planner.log
        for entry in log[self._told:]:
            self.progress(Decision.of(entry))
        self._told = len(log)

    def _fly(self, target: np.ndarray) -> bool:
        """Fly to ``target`` along the planner's transit; False if the mission ended on the way."""
        p, sim = self.planner, self.sim
        for wp in p.transit(np.asarray(sim.position, dtype=np.float64), target):
            t0 = time.perf_counter()
            rep = sim.fly_to(wp, CAPTURE_YAW)
            self.timings["flight"] += time.perf_counter() - t0
            self.commands.append(["fly", *[float(v) for v in wp], CAPTURE_YAW])
            self.trajectory.append([float(rep.timestamp), *[float(v) for v in rep.position]])
            self.progress(Waypoint(float(rep.timestamp), tuple(float(v) for v in rep.position),
                                   tuple(float(v) for v in wp), CAPTURE_YAW))
            if rep.collision:
                p.collided(rep.collision_at)
                self.error = f"collision at {rep.collision_at}"
                return False
            t, d, e = self._odometry()
            if p.update_totals(t, e, d):
                return False
        return True

    def _odometry(self) -> tuple[float, float, float]:
        """(time s, distance m, energy J) of the mission so far (the simulator's ``odometry``)."""
        return tuple(float(v) for v in self.sim.odometry)

    def _capture(self, cap) -> None:
        p, sim = self.planner, self.sim
        t0 = time.perf_counter()
        try:
            frame = sim.capture()
        except SimulatorError as exc:
            self.timings["render"] += time.perf_counter() - t0
            self.commands.append(["capture"])
            p.collided(sim.position)
            self.error = str(exc)
            return
        self.timings["render"] += time.perf_counter() - t0
        self.commands.append(["capture"])
        if self.computer is not None:
            self.computer.captured(frame.timestamp)
        upd = self.pipeline.process(frame, cap.level)
        self._account(upd)
        entry = {"frame_id": int(frame.frame_id), "t": float(frame.timestamp), "purpose": cap.purpose,
                 "batch": len(p.records), "level": cap.level + 1,
                 "frame_level": None if upd.level is None else upd.level + 1,
                 "x": float(frame.pose.x), "y": float(frame.pose.y), "altitude": float(frame.altitude),
                 "views": 0 if upd.views is None else int(upd.views.cells.size),
                 "obstacles_raised": self._sense_obstacles(upd)}
        self.frames.append(entry)
        self.progress(Captured(frame, upd.level is not None, entry["frame_level"]))
        if self.keep_thumbnails:
            self.thumbs.append(thumbnail(frame.rgb))
        p.captured()
        t, d, e = self._odometry()
        p.update_totals(t, e, d)
        self.progress(FrameDone(entry["frame_id"], cap.purpose, entry["x"], entry["y"], entry["altitude"],
                                entry["t"], p.state.value, len(self.frames)))

    def _account(self, upd: FrameUpdate) -> None:
        """Add a frame's pipeline timings to the mission's stages."""
        self.timings["segment"] += upd.timings.get("segment", 0.0)
        self.timings["trials"] += upd.timings.get("count", 0.0) + upd.timings.get("ledger", 0.0)
        self.timings["belief"] += upd.timings.get("belief", 0.0)

    def _sense_obstacles(self, upd: FrameUpdate) -> int:
        """Raise the planner's obstacle map with the frame's sensed surface heights; cells raised."""
        if upd.sensed is None:
            return 0
        t0 = time.perf_counter()
        raised = self.planner.obstacles.sense(*upd.sensed)
        self.timings["plan"] += time.perf_counter() - t0
        return raised

    def _end_of_batch(self) -> None:
        """The batch's captures are flown: the drone waits for its computer, the pipeline closes the
        level, the planner decides."""
        p = self.planner
        if not self._wait_for_computer():
            return
        t0 = time.perf_counter()
        closed = self.pipeline.close_level(p.level)
        self.timings["belief"] += time.perf_counter() - t0
        self.progress(LevelDone(closed.level, len(closed.trials), float(self.sim.time),
                                self.evidence.exceedance, self.belief))
        trials = closed.trials
        self.level_maps.append(self.evidence.exceedance.astype(np.float32))
        self.level_map_info.append({"batch": len(p.records), "level": closed.level + 1,
                                    "altitude_m": trials.altitude, "trials": len(trials),
                                    "successes": int(np.count_nonzero(trials.outcomes))})
        t0 = time.perf_counter()
        p.batch_closed(closed, np.asarray(self.sim.position, dtype=np.float64))
        self.timings["plan"] += time.perf_counter() - t0
        self._tell_decisions()
        if p.batch is not None and p.state in LEVEL_STATES:
            self._announce()

    def _wait_for_computer(self) -> bool:
        """Hover until the flight computer has processed the batch's frames (the decision needs them);
        False when the mission ended while waiting (a budget spent, a collision)."""
        c = self.computer
        if c is None:
            return True
        waited, rep = c.wait(float(self.sim.time))
        if rep is None:
            return True
        p = self.planner
        self.commands.append(["wait", waited])
        self.trajectory.append([float(rep.timestamp), *[float(v) for v in rep.position]])
        batch = len(p.records)
        self.waits[batch] = self.waits.get(batch, 0.0) + waited
        if rep.collision:
            p.collided(rep.collision_at)
            self.error = f"collision while waiting for the flight computer at {rep.collision_at}"
            return False
        t, d, e = self._odometry()
        return not p.update_totals(t, e, d)

    def _announce(self) -> None:
        if self.planner.records:
            self.progress(BatchPlanned(dict(self.planner.records[-1])))

    def _land(self) -> None:
        """Fly over the site, check the budgets cover the descent, then touch down (always ``landed``)."""
        p, sim, s = self.planner, self.sim, self.spec
        x, y = p.landing_target
        t_start = self._odometry()[0]
        pos = np.asarray(sim.position, dtype=np.float64)
        # over the site at the confirm level, then the vertical descent
        planned = (s.travel_s(math.hypot(x - pos[0], y - pos[1]), max(pos[2] - s.levels[-1], 0.0))
                   + s.travel_s(0.0, s.levels[-1]))
        self.landing = {"planned_s": planned, "time_start_s": t_start}
        self.progress(Landing(float(x), float(y), p.site.p_footprint, p.site.p_clear,  # declared
                              float(sim.time), s.k * self.grid.cell_size))
        if not self._fly(np.array([x, y, max(s.levels[-1], float(pos[2]))])):
            return
        t, d, e = self._odometry()
        if not p.descent_fits(t, e, d, float(sim.position[2])):
            return
        t0 = time.perf_counter()
        rep = sim.land((x, y))
        self.timings["flight"] += time.perf_counter() - t0
        self.commands.append(["land", float(x), float(y)])
        self.trajectory.append([float(rep.timestamp), *[float(v) for v in sim.position]])  # navigation
        self.touchdown_report = rep
        if rep.collision:
            p.collided(rep.touchdown)
            self.error = "collision on the landing approach"
        else:
            p.touched_down()
        t, d, e = self._odometry()
        p.update_totals(t, e, d)  # recorded; the mission has ended, nothing can abort it now
        self.landing["flown_s"] = t - t_start
        # the true touchdown point the simulator reports; the verdict on it is the evaluator's
        self.touchdown = rep.as_record(s.destination)

    # ---- the record --------------------------------------------------------------------

    def phases(self) -> list[dict]:
        """Planned and flown time (s) of every phase: each batch (its first leg, from where the last
        one ended, holds the climb or transit to it) and the landing."""
        out = []
        for rec in self.planner.records:
            if "time_end_s" not in rec:
                continue
            first = next((f["t"] for f in self.frames if f["batch"] == rec["batch"]), None)
            phase = {"phase": f"{rec['kind']} level {rec['level']} ({rec['altitude_m']:g} m)",
                     "batch": rec["batch"], "planned_s": rec.get("estimated_time_s"),
                     "flown_s": rec["time_end_s"] - rec["time_start_s"],
                     "to_first_capture_s": None if first is None else first - rec["time_start_s"]}
            if self.computer is not None:  # its frames' processing, and what of it the drone waited
                frames = sum(1 for f in self.frames if f["batch"] == rec["batch"])
                phase.update(computing_s=frames * self.computer.latency_s,
                             waited_s=self.waits.get(rec["batch"], 0.0))
            out.append(phase)
        if self.landing is not None and "flown_s" in self.landing:
            out.append({"phase": "landing", "planned_s": self.landing["planned_s"],
                        "flown_s": self.landing["flown_s"]})
        return out

    def record(self) -> dict:
        """The mission record's JSON (:class:`~landsite.mission.record.MissionRecord`), with the
        descent's own parts: the levels flown, batches, phases, level closes, why, reachability and
        frames. The verdicts are the evaluator's (:func:`landsite.app.verdict.judge`)."""
        p = self.planner
        batches = [{**r, "frames": sum(1 for f in self.frames if f["batch"] == r["batch"])}
                   for r in p.records]
        site = (None if p.site is None or p.state not in (State.LANDED, State.LAND, State.COLLISION)
                else {**p.site.as_dict(), "declared_time_s": p.declared_time_s,
                      "cells": [[int(i), int(j)] for i, j in zip(*p.site.cells(), strict=True)]})
        return MissionRecord(
            p.state.value, self.seed, self.sensor, config_digest(self.cfg), self.spec.destination,
            flight_totals(self._odometry(), len(self.frames), self.computer), compute_times(self.timings),
            self.trajectory, weights_sha256=getattr(self.segmenter, "sha256", None),  # a learned sensor's
            belief=self.cfg.mission.belief, site=site, touchdown=self.touchdown, error=self.error,
            decisions=p.decisions(),
            details={"levels_flown": list(self.spec.levels), "batches": batches, "phases": self.phases(),
                     "level_closes": self.level_map_info, "why": self._why(),
                     "reachability": self.reach.as_dict(), "frames": self.frames},
        ).as_json()

    def _why(self) -> dict:
        """The planner's reasons, batch by batch, for the site's centre cell and the destination's."""
        g, p = self.grid, self.planner
        out = {}
        points = {"destination": self.spec.destination}
        if p.site is not None:
            points["site_centre"] = (p.site.x, p.site.y)
        for name, (x, y) in points.items():
            i, j, inside = g.world_to_cell(x, y)
            if bool(inside):
                out[name] = {"cell": [int(i), int(j)], "batches": p.explain(int(i), int(j))}
        return out

    def report_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for the report: prior labels, obstacles, exceedance after each batch, the deepest
        level each cell was tried at (-1 none), the planner's skipped levels and rejected sites."""
        p = self.planner
        return {"prior_label": self.prior_label, "obstacles": self.obstacles.astype(np.float32),
                "level_maps": (np.stack(self.level_maps) if self.level_maps
                               else np.zeros((0, *self.grid.shape), np.float32)),
                "planner_depth": self.evidence.deepest.copy(), "planner_skipped": p.skipped.copy(),
                "planner_rejected": p.rejected.copy()}

    # ---- saving and resuming -------------------------------------------------------------

    def _save(self, full: bool) -> None:
        """Save the mission state as a new generation: ledger and sensed obstacles after every frame,
        the planner (``full``, and the first time) after every decision."""
        if self.store is None:
            return
        t0 = time.perf_counter()
        cells, heights = self.planner.obstacles.raised()  # sparse: changes with every frame
        writers = {"ledger": self.ledger.save,
                   "obstacles": lambda path: _savez(path, cells=cells, heights=heights)}
        meta, arrays = planner_state(self.planner)
        if full or self.store.generation == 0:
            level_maps = (np.stack(self.level_maps) if self.level_maps
                          else np.zeros((0, *self.grid.shape), np.float32))
            writers["planner"] = lambda path: _savez(path, level_maps=level_maps, **arrays)
        mission = {
            "seed": self.seed, "sensor": self.sensor, "config_digest": config_digest(self.cfg),
            "finished": self.planner.done, "planner": meta, "commands": self.commands,
            "trajectory": self.trajectory, "frames": self.frames,
            "level_map_info": self.level_map_info, "landing": self.landing, "touchdown": self.touchdown,
            "error": self.error, "timings": self.timings, "odometry": list(self._odometry()),
            "computer": None if self.computer is None else {
                **self.computer.state(), "waits": [[b, w] for b, w in self.waits.items()]},
        }
        self.store.save(plain_json(mission), writers, self.thumbs)
        self.timings["io"] += time.perf_counter() - t0

    def resume(self) -> None:
        """Restore the state saved in ``state_dir`` and replay the simulator's commands.

        Raises
        ------
        FileFormatError
            No state, a corrupt or edited one (:meth:`StateStore.load`), or one saved for another
            seed, sensor or configuration.
        SimulatorError
            The replayed simulator does not arrive where the saved mission was.
        """
        if self.store is None:
            raise InputError("resume needs a state directory")
        d = self.state_dir
        state, paths, thumb_paths = self.store.load()
        for key, mine in (("seed", self.seed), ("sensor", self.sensor),
                          ("config_digest", config_digest(self.cfg))):
            if state[key] != mine:
                raise FileFormatError(f"the saved mission in {str(d)!r} has {key} {state[key]!r}, "
                                      f"this run has {mine!r}: resume with the same seed, sensor, belief "
                                      "and configuration")
        missing = sorted({"ledger", "planner", "obstacles"} - set(paths))
        if missing:
            raise FileFormatError(f"mission state in {str(d)!r} has no {', '.join(missing)} file")
        try:
            ledger = LevelLedger.load(paths["ledger"], grid=self.grid,
                                      altitudes=[lv.altitude for lv in self.levels])
            arrays = load_npz(paths["planner"], "mission state file", ARRAY_LIMIT)
            z = load_npz(paths["obstacles"], "mission state file", ARRAY_LIMIT,
                         shapes={"cells": (-1,), "heights": (-1,)})
            raised = (z["cells"], z["heights"])
            h, w = self.cfg.camera.height, self.cfg.camera.width
            thumbs = [load_npy(t, "thumbnail", 3 * h * w + 16 * 1024, shape=(-1, -1, 3), kinds="u")
                      for t in thumb_paths]
            level_maps = arrays.pop("level_maps")
            evidence = self._evidence(ledger)
            planner = restore_planner(self.spec, state["planner"], arrays, evidence)
            planner.obstacles.sense(*raised)
            self._check_saved(state, evidence, level_maps, thumbs)
        except (KeyError, TypeError, ValueError) as exc:
            # InputError and FileFormatError are ValueErrors; the files passed their digests, so this
            # is a state another version of landsite wrote, or one edited with its digests recomputed
            raise FileFormatError(f"mission state in {shown(str(d))} cannot be resumed "
                                  f"({type(exc).__name__}: {clipped(str(exc), 160)}); fly again with "
                                  "--overwrite") from None
        self.evidence = evidence
        self.pipeline = SensingPipeline.from_config(self.segmenter, evidence, self.cfg)
        self.planner = planner
        self._told = len(planner.log)  # told before the interruption
        self.level_maps = list(level_maps)
        self.commands = state["commands"]
        self.trajectory = state["trajectory"]
        self.frames = state["frames"]
        self.level_map_info = state["level_map_info"]
        self.landing = state["landing"]
        self.touchdown, self.error = state["touchdown"], state["error"]
        self.timings = {k: float(state["timings"].get(k, 0.0)) for k in STAGES}
        self.thumbs = thumbs
        if (state["computer"] is None) != (self.computer is None):
            raise FileFormatError(f"the saved mission in {shown(str(d))} was flown "
                                  f"{'without' if state['computer'] is None else 'with'} a processing "
                                  "latency, this run the other way: resume with the same configuration")
        if self.computer is not None:
            try:
                self.computer.restore(state["computer"])
                self.waits = {int(b): float(w) for b, w in state["computer"]["waits"]}
            except (KeyError, TypeError, ValueError) as exc:
                raise FileFormatError(f"mission state in {shown(str(d))} cannot be resumed: its computer "
                                      f"clock ({clipped(str(exc), 120)})") from None
        self._replay(state)

    def _check_saved(self, state: dict, evidence: EvidenceStore, level_maps: np.ndarray,
                     thumbs: list[np.ndarray]) -> None:
        """Raise :class:`InputError` unless the saved files agree with each other and with this mission:
        one level map per level close, the last the exceedance of the restored evidence, one
        thumbnail per frame, a capture command for every frame. Each file passed its own checks; this
        is what a state edited with its digests recomputed, or put together from two missions, fails."""
        g = self.grid
        n = len(state["level_map_info"])
        if level_maps.shape != (n, *g.shape) or level_maps.dtype != np.float32:
            raise InputError(f"the level maps are {level_maps.dtype} {level_maps.shape}, expected float32 "
                             f"{(n, *g.shape)} (one per level close)")
        if n and not np.array_equal(np.nan_to_num(level_maps[-1], nan=0.0),
                                    evidence.exceedance.astype(np.float32)):
            raise InputError("the last level map is not the Pr(K > kappa) of the saved ledger's trials")
        frames = len(state["frames"])
        captures = sum(c[0] == "capture" for c in state["commands"])
        if (self.keep_thumbnails and len(thumbs) != frames) or captures < frames:
            raise InputError(f"{frames} frames but {len(thumbs)} thumbnails and {captures} capture commands")

    def _replay(self, state: dict) -> None:
        """Bring the simulator to the saved state by replaying the command log from the seed."""
        t0 = time.perf_counter()
        sim = self.sim
        sim.reset(self.seed)
        for cmd in self.commands:
            if cmd[0] == "fly":
                sim.fly_to(np.array(cmd[1:4]), cmd[4])
            elif cmd[0] == "capture":
                try:
                    sim.capture()
                except SimulatorError:
                    continue
            elif cmd[0] == "land":
                self.touchdown_report = sim.land((cmd[1], cmd[2]))
            elif cmd[0] == "wait" and self.computer is not None:
                self.computer.hover(cmd[1])
            else:
                raise FileFormatError(f"unknown command {cmd[0]!r} in the saved mission's log")
        odo = np.array(self._odometry(), dtype=np.float64)
        saved = np.array([np.nan if v is None else v for v in state["odometry"]], dtype=np.float64)
        if not np.allclose(odo, saved, rtol=1e-9, atol=1e-6, equal_nan=True):
            raise SimulatorError(f"cannot resume: the replayed simulator is at (time, distance, energy) "
                                 f"{odo.tolist()}, the saved mission at {saved.tolist()}")
        self.timings["render"] += time.perf_counter() - t0


def worth_surveying(alpha: np.ndarray, beta: np.ndarray, labels: np.ndarray, level: Level, kappa: float,
                    tau_feasible: float) -> np.ndarray:
    """(rows, cols) bool: cells whose prior a success at ``level`` (with its rates for the cell's
    prior label) would lift to tau_feasible or above."""
    theta, hit, fa = level.rates_for(np.ravel(labels))
    keys = np.stack([np.ravel(alpha), np.ravel(beta), theta, hit, fa], axis=1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    ok = np.array([posterior(a, b, [1], t, d, f).exceedance(kappa) >= tau_feasible for a, b, t, d, f in uniq])
    return ok[inverse.ravel()].reshape(np.shape(alpha))


def _savez(path: Path, **arrays: np.ndarray) -> None:
    """Write ``arrays`` to ``path`` (.npz, no pickle) atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def thumbnail(rgb: np.ndarray) -> np.ndarray:
    """A small copy of an image (longer side :data:`THUMB_PX`), nearest-neighbour, uint8."""
    h, w = rgb.shape[:2]
    step = max(1, math.ceil(max(h, w) / THUMB_PX))
    return np.ascontiguousarray(rgb[::step, ::step])
