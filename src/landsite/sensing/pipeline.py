"""Frame -> segmenter -> pixel counts -> level ledger -> trials -> belief grid, timed per stage.

The pipeline is the one path from a capture to evidence. It gets class probabilities only from a
segmenter's ``segment(frame) -> P`` (BiSeNet or the oracle alike) and never sees truth. For each
frame it reports what changed -- the cells whose best view at the frame's level the frame now is,
with their pixel counts and the outcome they would give -- and, when a level closes, the trials
committed to the belief grid and the frame that gave each.

A frame between levels is not segmented and changes nothing. A frame of another level than the open
one first closes the open level (as :meth:`SensingPipeline.close_level` would). :meth:`SensingPipeline.check`
judges a frame's view of given cells with the ledger's rules without recording it (the hover check).

:meth:`SensingPipeline.from_config` is the one way to build the pipeline and its ledger from a
configuration (the mission's levels, and the sensor model of its belief).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from landsite.errors import InputError
from landsite.labels import WEIGHTS
from landsite.sensing.camera import Frame
from landsite.sensing.ledger import LevelLedger, LevelModel, LevelTrials, ViewUpdate
from landsite.sensing.trials import CellCounts, count_cells

#: The stages timed for every frame, in order.
STAGES = ("segment", "count", "ledger", "belief")


@runtime_checkable
class Segmenter(Protocol):
    """Anything that turns a frame into class probabilities: (C, H, W) float32 summing to 1."""

    def segment(self, frame: Frame) -> np.ndarray:
        """Class probabilities of the frame's pixels."""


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
    closed : LevelTrials or None
        The trials of a level this frame closed (it belongs to another level), else None.
    timings : dict of str -> float
        Seconds spent in each of :data:`STAGES` for this frame.
    """

    frame_id: int
    level: int | None
    counts: CellCounts | None
    views: ViewUpdate | None
    closed: LevelTrials | None
    timings: dict[str, float] = field(default_factory=dict)


class SensingPipeline:
    """Turns frames into views, and closed levels into trials on a belief grid.

    Parameters
    ----------
    segmenter : Segmenter
        Source of the class probabilities P (the only one).
    ledger : LevelLedger
        Best views and committed trials (saved with the mission state).
    belief : BeliefGrid
        Receives each closed level's trials (``apply_trials``); its shape must be the ledger's grid.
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
                 weights: np.ndarray = WEIGHTS, threshold: float = 0.5,
                 tolerance: float = 1e-3, min_points: int = 1) -> None:
        if not isinstance(segmenter, Segmenter):
            raise InputError(f"segmenter must have segment(frame) -> P, got {type(segmenter).__name__}")
        if not isinstance(ledger, LevelLedger):
            raise InputError(f"ledger must be a LevelLedger, got {type(ledger).__name__}")
        if not callable(getattr(belief, "apply_trials", None)):
            raise InputError(f"belief must have apply_trials(...), got {type(belief).__name__}")
        if tuple(getattr(belief, "shape", ledger.grid.shape)) != ledger.grid.shape:
            raise InputError(f"belief grid shape {belief.shape} differs from the ledger's grid "
                             f"{ledger.grid.shape}")
        self.segmenter = segmenter
        self.ledger = ledger
        self.belief = belief
        self.weights = np.asarray(weights, dtype=np.float64)
        self.threshold = float(threshold)
        self.tolerance = float(tolerance)
        self.min_points = int(min_points)
        #: Total seconds per stage over every frame and level close so far.
        self.timings: dict[str, float] = dict.fromkeys(STAGES, 0.0)

    @classmethod
    def from_config(cls, segmenter: Segmenter, belief, grid, cfg, ledger: LevelLedger | None = None,
                    levels: Sequence[LevelModel] | None = None) -> SensingPipeline:
        """The pipeline of a :class:`~landsite.config.Config` over ``grid``.

        The ledger is :meth:`LevelLedger.from_config` (``mission.levels``, each level's sensor model
        for ``mission.belief``, or ``levels`` when given: an experiment at altitudes of its own)
        unless a saved one is given (it must have those levels); the pixel threshold, probability
        tolerance and sensed-height rank (``obstacle_min_points``) come from ``sensing``.
        """
        expected = LevelLedger.config_levels(cfg) if levels is None else tuple(levels)
        if ledger is None:
            ledger = LevelLedger.from_config(grid, cfg, expected)
        elif not isinstance(ledger, LevelLedger):
            raise InputError(f"ledger must be a LevelLedger, got {type(ledger).__name__}")
        elif ledger.grid != grid or ledger.levels != expected:
            raise InputError(f"the ledger's grid and levels ({ledger.grid}, {ledger.levels}) are not those "
                             f"of the configuration ({grid}, {expected})")
        s = cfg.sensing
        return cls(segmenter, ledger, belief, threshold=s.pixel_threshold, tolerance=s.probability_tolerance,
                   min_points=s.obstacle_min_points)

    def process(self, frame: Frame) -> FrameUpdate:
        """Segment one frame, count its pixels per cell and offer them to the ledger."""
        if not isinstance(frame, Frame):
            raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
        times = dict.fromkeys(STAGES, 0.0)
        level = self.ledger.level_of(frame.altitude)
        if level is None:
            return FrameUpdate(int(frame.frame_id), None, None, None, None, times)
        closed = None
        if self.ledger.open_level is not None and self.ledger.open_level != level:
            closed = self._close(times)
        counts = self._count(frame, times)
        t0 = time.perf_counter()
        views = self.ledger.add_view(frame, counts)
        times["ledger"] += time.perf_counter() - t0
        self._account(times)
        return FrameUpdate(int(frame.frame_id), level, counts, views, closed, times)

    def check(self, frame: Frame, cells) -> tuple[np.ndarray, FrameUpdate]:
        """What ``frame`` alone says of ``cells`` (flat ids), by the ledger's rules, recording nothing.

        Returns the outcomes (int8 of the shape of ``cells``: 1 success, 0 failure, -1 no view that
        counts; :meth:`LevelLedger.judge`) and the frame's update (its counts; no views, no trials).
        """
        if not isinstance(frame, Frame):
            raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
        times = dict.fromkeys(STAGES, 0.0)
        counts = self._count(frame, times)
        t0 = time.perf_counter()
        out = self.ledger.judge(frame, counts, cells)
        times["ledger"] += time.perf_counter() - t0
        self._account(times)
        return out, FrameUpdate(int(frame.frame_id), self.ledger.level_of(frame.altitude), counts, None,
                                None, times)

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

    def close_level(self) -> LevelTrials:
        """Commit the open level's trials to the belief grid (one per cell with a best view)."""
        times = dict.fromkeys(STAGES, 0.0)
        trials = self._close(times)
        self._account(times)
        return trials

    def _close(self, times: dict[str, float]) -> LevelTrials:
        t0 = time.perf_counter()
        trials = self.ledger.close_level(self.belief)
        times["belief"] += time.perf_counter() - t0
        return trials

    def _account(self, times: dict[str, float]) -> None:
        for k, v in times.items():
            self.timings[k] += v
