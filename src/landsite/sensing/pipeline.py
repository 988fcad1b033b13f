"""Frame -> segmenter -> pixel counts -> level ledger -> trials -> belief grid, timed per stage.

The pipeline is the one path from a capture to evidence, and the one owner of "the open level". It
gets class probabilities only from a segmenter's ``segment(frame) -> P`` (BiSeNet or the oracle
alike) and never sees truth. For each frame it reports what changed (:class:`FrameUpdate`): the
cells whose best view at the frame's level the frame now is, with their pixel counts and the outcome
they would give, and the cells' sensed surface heights. When a level closes it applies the trials
to the belief grid with the level's sensor model for each cell's prior label
(:class:`landsite.levels.Level`) and hands back one :class:`LevelClosed`: the trials, the
exceedance Pr(K > kappa) after them and the :class:`Outlook` (what the trials still to come could
do to each cell), which the planner uses as they are.

A frame between levels is not segmented and changes nothing. A frame of another level than the open
one first closes the open level (as :meth:`SensingPipeline.close_level` would).
:meth:`SensingPipeline.check` judges a frame's view of given cells with the ledger's rules without
recording it.

:meth:`SensingPipeline.from_config` is the one way to build the pipeline and its ledger from a
configuration (its levels, and the sensor model of its belief).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from landsite.errors import InputError
from landsite.labels import WEIGHTS
from landsite.levels import Level, levels_of
from landsite.sensing.camera import Frame
from landsite.sensing.ledger import LevelLedger, LevelTrials, ViewUpdate
from landsite.sensing.trials import CellCounts, count_cells, sensed_heights

#: The stages timed for every frame, in order.
STAGES = ("segment", "count", "ledger", "belief")


@runtime_checkable
class Segmenter(Protocol):
    """Anything that turns a frame into class probabilities: (C, H, W) float32 summing to 1."""

    def segment(self, frame: Frame) -> np.ndarray:
        """Class probabilities of the frame's pixels."""


@dataclass(frozen=True)
class LevelClosed:
    """What closing a level gave: its trials, applied, and the belief after them.

    Attributes
    ----------
    level : int
        The level's index (0 = h_1).
    trials : LevelTrials
        One trial per cell with a best view (cells, outcomes, frames, pixel counts).
    exceedance : (rows, cols) float64 or None
        Pr(K > kappa) of every cell after the trials (None without a belief grid).
    outlook : Outlook or None
        The outlook after the trials (None without a belief grid).
    """

    level: int
    trials: LevelTrials
    exceedance: np.ndarray | None
    outlook: Outlook | None = None


@dataclass(frozen=True)
class Outlook:
    """What the trials still to come could do to each cell, from the belief so far (the calibrated
    rates of each cell's prior label at each level).

    Attributes
    ----------
    success : (rows, cols) float64
        The predictive probability that the cell's trial at the confirm level (the last) succeeds
        (:meth:`landsite.belief.belief_grid.BeliefGrid.success_probability`); 1 where the cell already had
        it (nothing is left to pass).
    best : (rows, cols) float64
        Pr(K > kappa) if every level below the cell's deepest trial gave it a success
        (:meth:`~landsite.belief.belief_grid.BeliefGrid.exceedance_after`): the most its evidence can still
        become, since a success never lowers it; its exceedance as it is after the confirm trial.
    """

    success: np.ndarray
    best: np.ndarray


@dataclass(frozen=True)
class FrameUpdate:
    """What one frame changed.

    Attributes
    ----------
    frame_id : int
    level : int or None
        The frame's level (0 = h_1), None between levels (then nothing else is set).
    counts : CellCounts or None
        N_pc and N_p of every cell the frame touched.
    views : ViewUpdate or None
        The cells whose best view at this level the frame now is (cells, n_pc, n_p, outcomes).
    closed : LevelClosed or None
        The level this frame closed (it belongs to another level), else None.
    sensed : (cells, heights) or None
        Flat ids of the cells with a sensed surface height in this frame, and that height (m).
    timings : dict of str -> float
        Seconds spent in each of :data:`STAGES` for this frame.
    """

    frame_id: int
    level: int | None
    counts: CellCounts | None
    views: ViewUpdate | None
    closed: LevelClosed | None
    sensed: tuple[np.ndarray, np.ndarray] | None = None
    timings: dict[str, float] = field(default_factory=dict)


class SensingPipeline:
    """Turns frames into views, and closed levels into trials on a belief grid.

    Parameters
    ----------
    segmenter : Segmenter
        Source of the class probabilities P (the only one).
    ledger : LevelLedger
        Best views and committed trials (saved with the mission state).
    belief : BeliefGrid or None
        Receives each closed level's trials (``apply_trials``); its shape must be the ledger's grid.
        None: the trials are only recorded in the ledger (e.g. to calibrate the sensor).
    levels : sequence of Level, optional
        The ledger's levels with their sensor models (needed with a belief grid); the same altitudes.
    prior_label : (rows, cols) int, optional
        The prior label of every cell: which group's rates its trials get (needed with a belief grid).
    kappa : float
        The fitness threshold of the exceedance handed back with each closed level.
    weights : (C,) float
        Landing weights w_c (default: the label table's).
    threshold : float
        Pixel fitness threshold (paper: 0.5).
    tolerance : float
        Allowed |sum_c P[c] - 1| per pixel.
    min_points : int
        A cell's sensed surface height in a frame is its ``min_points``-th highest point
        (:func:`~landsite.sensing.trials.count_cells`).
    """

    def __init__(self, segmenter: Segmenter, ledger: LevelLedger, belief, *,
                 levels: Sequence[Level] | None = None, prior_label: np.ndarray | None = None,
                 kappa: float = 0.5, weights: np.ndarray = WEIGHTS, threshold: float = 0.5,
                 tolerance: float = 1e-3, min_points: int = 1) -> None:
        if not isinstance(segmenter, Segmenter):
            raise InputError(f"segmenter must have segment(frame) -> P, got {type(segmenter).__name__}")
        if not isinstance(ledger, LevelLedger):
            raise InputError(f"ledger must be a LevelLedger, got {type(ledger).__name__}")
        if belief is not None:
            if not callable(getattr(belief, "apply_trials", None)):
                raise InputError(f"belief must have apply_trials(...), got {type(belief).__name__}")
            if tuple(belief.shape) != ledger.grid.shape:
                raise InputError(f"belief grid shape {belief.shape} differs from the ledger's grid "
                                 f"{ledger.grid.shape}")
            if levels is None or prior_label is None:
                raise InputError("a pipeline with a belief grid needs the levels' sensor models and the "
                                 "cells' prior labels")
        if levels is not None:
            levels = tuple(levels)
            if tuple(lv.altitude for lv in levels) != ledger.altitudes:
                raise InputError(f"the levels {[lv.altitude for lv in levels]} m are not the ledger's "
                                 f"{list(ledger.altitudes)} m")
        if prior_label is not None:
            prior_label = np.asarray(prior_label)
            if prior_label.shape != ledger.grid.shape:
                raise InputError(f"prior labels have shape {prior_label.shape}, expected the grid's "
                                 f"{ledger.grid.shape}")
            prior_label = prior_label.reshape(-1)
        self.segmenter = segmenter
        self.ledger = ledger
        self.belief = belief
        self.levels = levels
        self.prior_label = prior_label
        self.kappa = float(kappa)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.threshold = float(threshold)
        self.tolerance = float(tolerance)
        self.min_points = int(min_points)
        #: Total seconds per stage over every frame and level close so far.
        self.timings: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        self._outlook: Outlook | None = None  # kept whole; a close recomputes its cells
        self._stale = np.zeros(0, np.int64)

    @classmethod
    def from_config(cls, segmenter: Segmenter, belief, grid, cfg, *, prior_label: np.ndarray | None = None,
                    ledger: LevelLedger | None = None, levels: Sequence[Level] | None = None
                    ) -> SensingPipeline:
        """The pipeline of a :class:`~landsite.config.Config` over ``grid``.

        ``levels`` default to the configuration's (:func:`landsite.levels.levels_of`); the ledger is
        :meth:`LevelLedger.from_config` at their altitudes unless a saved one is given (it must have
        them); kappa (``mission.kappa``), the pixel threshold, probability tolerance and sensed-height
        rank (``obstacle_min_points``) come from the configuration.
        """
        levels = levels_of(cfg) if levels is None else tuple(levels)
        altitudes = [lv.altitude for lv in levels]
        if ledger is None:
            ledger = LevelLedger.from_config(grid, cfg, altitudes)
        elif not isinstance(ledger, LevelLedger):
            raise InputError(f"ledger must be a LevelLedger, got {type(ledger).__name__}")
        elif ledger.grid != grid or ledger.altitudes != tuple(altitudes):
            raise InputError(f"the ledger's grid and levels ({ledger.grid}, {ledger.altitudes} m) are not "
                             f"those of the configuration ({grid}, {tuple(altitudes)} m)")
        s = cfg.sensing
        return cls(segmenter, ledger, belief, levels=levels, prior_label=prior_label, kappa=cfg.mission.kappa,
                   threshold=s.pixel_threshold, tolerance=s.probability_tolerance,
                   min_points=s.obstacle_min_points)

    def process(self, frame: Frame) -> FrameUpdate:
        """Segment one frame, count its pixels per cell and offer them to the ledger."""
        if not isinstance(frame, Frame):
            raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
        times = dict.fromkeys(STAGES, 0.0)
        level = self.ledger.level_of(frame.altitude)
        if level is None:
            return FrameUpdate(int(frame.frame_id), None, None, None, None, None, times)
        closed = None
        if self.ledger.open_level is not None and self.ledger.open_level != level:
            closed = self._close(times)
        counts = self._count(frame, times)
        t0 = time.perf_counter()
        views = self.ledger.add_view(frame, counts)
        times["ledger"] += time.perf_counter() - t0
        self._account(times)
        return FrameUpdate(int(frame.frame_id), level, counts, views, closed, sensed_heights(counts), times)

    def check(self, frame: Frame, cells) -> tuple[np.ndarray, FrameUpdate]:
        """What ``frame`` alone says of ``cells`` (flat ids), by the ledger's rules, recording nothing.

        Returns the outcomes (int8 of the shape of ``cells``: 1 success, 0 failure, -1 no view that
        counts; :meth:`LevelLedger.view_outcomes`) and the frame's update (its counts; no views, no trials).
        """
        if not isinstance(frame, Frame):
            raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
        times = dict.fromkeys(STAGES, 0.0)
        counts = self._count(frame, times)
        t0 = time.perf_counter()
        out = self.ledger.view_outcomes(frame, counts, cells)
        times["ledger"] += time.perf_counter() - t0
        self._account(times)
        return out, FrameUpdate(int(frame.frame_id), self.ledger.level_of(frame.altitude), counts, None,
                                None, sensed_heights(counts), times)

    def _count(self, frame: Frame, times: dict[str, float]) -> CellCounts:
        """Segment the frame and count its pixels per cell (timed into ``times``)."""
        t0 = time.perf_counter()
        p = self.segmenter.segment(frame)
        t1 = time.perf_counter()
        counts = count_cells(frame, p, self.ledger.grid, weights=self.weights, threshold=self.threshold,
                             tolerance=self.tolerance, min_points=self.min_points)
        times["segment"] += t1 - t0
        times["count"] += time.perf_counter() - t1
        return counts

    def close_level(self, level: int | None = None) -> LevelClosed:
        """Close the open level: its trials (one per cell with a best view) go to the belief grid.

        With ``level`` (an index), the caller flew a batch at that level: when none of its frames
        gave a view (none was taken, or none at the level's altitude) no level is open, and the
        batch closes with no trials; when another level is open, that is an error.
        """
        times = dict.fromkeys(STAGES, 0.0)
        open_level = self.ledger.open_level
        if level is not None:
            empty = self.ledger.no_trials(level)  # checks the index
            if open_level is None:
                if self.belief is None:
                    return LevelClosed(empty.level, empty, None)
                return LevelClosed(empty.level, empty, self.belief.exceedance(self.kappa),
                                   self.outlook())
            if open_level != empty.level:
                alt = self.ledger.altitudes
                raise InputError(f"level {open_level + 1} ({alt[open_level]:g} m) is open, not level "
                                 f"{empty.level + 1} ({alt[empty.level]:g} m): its frames were taken "
                                 "during another level's batch")
        closed = self._close(times)
        self._account(times)
        return closed

    def _close(self, times: dict[str, float]) -> LevelClosed:
        t0 = time.perf_counter()
        trials = self.ledger.close_level()
        exceedance = outlook = None
        if self.belief is not None:
            if len(trials):
                rates = self.levels[trials.level].rates_for(self.prior_label[trials.cells])
                self.belief.apply_trials(trials.cells, trials.outcomes, *rates)
                self._stale = np.union1d(self._stale, trials.cells)
            exceedance = self.belief.exceedance(self.kappa)
            outlook = self.outlook()
        times["belief"] += time.perf_counter() - t0
        return LevelClosed(trials.level, trials, exceedance, outlook)

    def outlook(self) -> Outlook:
        """The :class:`Outlook` of every cell under the belief so far; after the first call only the
        cells whose belief changed since are recomputed."""
        if self.belief is None:
            raise InputError("a pipeline without a belief grid has no outlook")
        rows, cols = self.ledger.grid.shape
        if self._outlook is None:
            self._outlook = Outlook(np.ones(rows * cols), np.zeros(rows * cols))
            cells = np.arange(rows * cols, dtype=np.int64)
        else:
            cells = self._stale
        n_levels = len(self.levels)
        tried = np.stack([self.ledger.tried(n).reshape(-1)[cells] for n in range(n_levels)])
        deepest = np.where(tried.any(axis=0), n_levels - 1 - np.argmax(tried[::-1], axis=0), -1)
        labels = self.prior_label[cells]
        rates = [lv.rates_for(labels) for lv in self.levels]
        succ, best = self._outlook.success, self._outlook.best
        open_ = ~tried[-1]
        succ[cells[~open_]] = 1.0
        if open_.any():
            succ[cells[open_]] = self.belief.success_probability(cells[open_],
                                                                 *(r[open_] for r in rates[-1]))
        best[cells] = self.belief.exceedance_after(
            self.kappa, cells, [(deepest < n, *rates[n]) for n in range(n_levels)])
        self._stale = np.zeros(0, np.int64)
        return Outlook(succ.reshape(rows, cols).copy(), best.reshape(rows, cols).copy())

    def _account(self, times: dict[str, float]) -> None:
        for k, v in times.items():
            self.timings[k] += v
