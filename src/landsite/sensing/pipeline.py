"""Frame -> segmenter -> pixel counts -> evidence store, timed per stage.

The pipeline is the one path from a capture to evidence. It gets class probabilities only from a
segmenter's ``segment(frame) -> P`` (BiSeNet or the oracle alike) and never sees truth. Each frame
comes with the level the caller flew it at (:meth:`SensingPipeline.process`); the pipeline counts
its pixels per cell and offers them to the :class:`~landsite.sensing.evidence.EvidenceStore` as
views at that level, and reports what changed (:class:`FrameUpdate`): the cells whose best view at
the level the frame now is, with their pixel counts and the outcome they would give, and the cells'
sensed surface heights. The caller closes each level (:meth:`SensingPipeline.close_level`); what the
trials did to the belief is the store's to answer.

A frame between levels (``level`` None) is not segmented and changes nothing.
:meth:`SensingPipeline.check` judges a frame's view of given cells with the ledger's rules without
recording it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from landsite.errors import InputError
from landsite.labels import WEIGHTS
from landsite.sensing.camera import Frame
from landsite.sensing.evidence import EvidenceStore, LevelClosed
from landsite.sensing.ledger import ViewUpdate
from landsite.sensing.trials import CellCounts, count_cells, sensed_heights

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
    sensed : (cells, heights) or None
        Flat ids of the cells with a sensed surface height in this frame, and that height (m).
    timings : dict of str -> float
        Seconds spent in each of :data:`STAGES` for this frame.
    """

    frame_id: int
    level: int | None
    counts: CellCounts | None
    views: ViewUpdate | None
    sensed: tuple[np.ndarray, np.ndarray] | None = None
    timings: dict[str, float] = field(default_factory=dict)


class SensingPipeline:
    """Turns frames into views in an evidence store, and closes its levels.

    Parameters
    ----------
    segmenter : Segmenter
        Source of the class probabilities P (the only one).
    evidence : EvidenceStore
        Where the views go and the trials are committed.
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

    def __init__(self, segmenter: Segmenter, evidence: EvidenceStore, *, weights: np.ndarray = WEIGHTS,
                 threshold: float = 0.5, tolerance: float = 1e-3, min_points: int = 1) -> None:
        if not isinstance(segmenter, Segmenter):
            raise InputError(f"segmenter must have segment(frame) -> P, got {type(segmenter).__name__}")
        if not isinstance(evidence, EvidenceStore):
            raise InputError(f"evidence must be an EvidenceStore, got {type(evidence).__name__}")
        self.segmenter = segmenter
        self.evidence = evidence
        self.weights = np.asarray(weights, dtype=np.float64)
        self.threshold = float(threshold)
        self.tolerance = float(tolerance)
        self.min_points = int(min_points)
        #: Total seconds per stage over every frame and level close so far.
        self.timings: dict[str, float] = dict.fromkeys(STAGES, 0.0)

    @classmethod
    def from_config(cls, segmenter: Segmenter, evidence: EvidenceStore, cfg) -> SensingPipeline:
        """The pipeline of a :class:`~landsite.config.Config` into ``evidence``: the pixel threshold,
        probability tolerance and sensed-height rank (``obstacle_min_points``) of ``sensing``."""
        s = cfg.sensing
        return cls(segmenter, evidence, threshold=s.pixel_threshold, tolerance=s.probability_tolerance,
                   min_points=s.obstacle_min_points)

    @property
    def ledger(self):
        """The evidence store's level ledger."""
        return self.evidence.ledger

    @property
    def belief(self):
        """The evidence store's belief grid (None: trials recorded only)."""
        return self.evidence.belief

    def process(self, frame: Frame, level: int | None) -> FrameUpdate:
        """Segment one frame flown at ``level`` (an index; None between levels), count its pixels per
        cell and offer them to the evidence store as views at that level. A frame between levels, or
        more than the ledger's tolerance off its level's altitude, is not segmented and gives no view."""
        if not isinstance(frame, Frame):
            raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
        times = dict.fromkeys(STAGES, 0.0)
        if self.evidence.ledger.view_level(frame, level) is None:  # between levels, or off its altitude
            return FrameUpdate(int(frame.frame_id), None, None, None, None, times)
        counts = self._count(frame, times)
        t0 = time.perf_counter()
        views = self.evidence.add_view(frame, counts, level)
        times["ledger"] += time.perf_counter() - t0
        self._account(times)
        return FrameUpdate(int(frame.frame_id), views.level, counts, views, sensed_heights(counts), times)

    def check(self, frame: Frame, cells) -> tuple[np.ndarray, FrameUpdate]:
        """What ``frame`` alone says of ``cells`` (flat ids), by the ledger's rules, recording nothing.

        Returns the outcomes (int8 of the shape of ``cells``: 1 success, 0 failure, -1 no view that
        counts; :meth:`LevelLedger.view_outcomes`) and the frame's update (its counts; no views, no
        level).
        """
        if not isinstance(frame, Frame):
            raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
        times = dict.fromkeys(STAGES, 0.0)
        counts = self._count(frame, times)
        t0 = time.perf_counter()
        out = self.evidence.view_outcomes(frame, counts, cells)
        times["ledger"] += time.perf_counter() - t0
        self._account(times)
        return out, FrameUpdate(int(frame.frame_id), None, counts, None, sensed_heights(counts), times)

    def _count(self, frame: Frame, times: dict[str, float]) -> CellCounts:
        """Segment the frame and count its pixels per cell (timed into ``times``)."""
        t0 = time.perf_counter()
        p = self.segmenter.segment(frame)
        t1 = time.perf_counter()
        counts = count_cells(frame, p, self.evidence.ledger.grid, weights=self.weights,
                             threshold=self.threshold, tolerance=self.tolerance, min_points=self.min_points)
        times["segment"] += t1 - t0
        times["count"] += time.perf_counter() - t1
        return counts

    def close_level(self, level: int | None = None) -> LevelClosed:
        """Close the open level, its trials committed to the evidence store
        (:meth:`EvidenceStore.close_level`: ``level`` as there), timed as the ``belief`` stage."""
        t0 = time.perf_counter()
        closed = self.evidence.close_level(level)
        self.timings["belief"] += time.perf_counter() - t0
        return closed

    def _account(self, times: dict[str, float]) -> None:
        for k, v in times.items():
            self.timings[k] += v
