"""The evidence store: the one holder of every cell's trials, and what they say.

A mission's evidence is its level ledger (:class:`~landsite.sensing.ledger.LevelLedger`: each
cell's best view at the open level and every trial committed when a level closed) and the belief
grid those trials update (:class:`~landsite.belief.belief_grid.BeliefGrid`). The store owns both
and is the only place they change: a view goes in with the level the caller flew it at
(:meth:`EvidenceStore.add_view`), a level's trials are committed when the caller closes it
(:meth:`EvidenceStore.close_level`), each with the level's sensor model for the cell's prior label
(:class:`landsite.levels.Level`). Between closes it answers, read-only:

* :attr:`~EvidenceStore.exceedance`: Pr(K > kappa) of every cell;
* :attr:`~EvidenceStore.outlook`: what the trials still to come could do to each cell
  (:class:`Outlook`);
* :attr:`~EvidenceStore.deepest`: the deepest level each cell has a trial at;
* :attr:`~EvidenceStore.open_level`: the level collecting views now.

The planner reads these and keeps no copy. What a mission saves of its evidence is the ledger
alone: :meth:`EvidenceStore.from_config` with a saved ledger commits its trials to a fresh belief in
the order they were closed, the same computation the flight made, so the belief, the exceedance
and the outlook come back to the bit and there is no second copy to check against the first.

A store without a belief grid records trials only (to measure the sensor).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from landsite.errors import InputError
from landsite.levels import Level, levels_of
from landsite.sensing.camera import Frame
from landsite.sensing.ledger import LevelLedger, LevelTrials, ViewUpdate
from landsite.sensing.trials import CellCounts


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
    confirmed : (rows, cols) float64
        Pr(K > kappa) if the confirm trial came next and succeeded, the levels between left out; its
        exceedance as it is after the confirm trial.
    """

    success: np.ndarray
    best: np.ndarray
    confirmed: np.ndarray


@dataclass(frozen=True)
class LevelClosed:
    """A closed level: its index (0 = h_1) and the trials it committed (one per cell with a best view:
    cells, outcomes, frames, pixel counts). What they did to the belief is the store's to answer."""

    level: int
    trials: LevelTrials


class EvidenceView(Protocol):
    """What a reader of the evidence sees (the planner): read-only (rows, cols) maps."""

    @property
    def exceedance(self) -> np.ndarray:
        """Pr(K > kappa) of every cell, float64."""

    @property
    def outlook(self) -> Outlook:
        """What the trials still to come could do to each cell."""

    @property
    def deepest(self) -> np.ndarray:
        """The deepest level (index) each cell has a trial at, -1 for none, int8."""


class EvidenceStore:
    """The ledger and the belief grid, changed only here (see the module docstring).

    Parameters
    ----------
    ledger : LevelLedger
        Best views and committed trials. A ledger that already holds trials (a saved one) needs a
        belief grid without any: its trials are committed to it in the order they were closed.
    belief : BeliefGrid or None
        Receives each closed level's trials; its shape must be the ledger's grid. None: trials are
        only recorded.
    levels : sequence of Level, optional
        The ledger's levels with their sensor models (needed with a belief grid); the same altitudes.
    prior_label : (rows, cols) int, optional
        The prior label of every cell: which group's rates its trials get (needed with a belief grid).
    kappa : float
        The fitness threshold of :attr:`exceedance`.
    """

    def __init__(self, ledger: LevelLedger, belief=None, *, levels: Sequence[Level] | None = None,
                 prior_label: np.ndarray | None = None, kappa: float = 0.5) -> None:
        if not isinstance(ledger, LevelLedger):
            raise InputError(f"ledger must be a LevelLedger, got {type(ledger).__name__}")
        shape = ledger.grid.shape
        if belief is not None:
            if not callable(getattr(belief, "apply_trials", None)):
                raise InputError(f"belief must have apply_trials(...), got {type(belief).__name__}")
            if tuple(belief.shape) != shape:
                raise InputError(f"belief grid shape {belief.shape} differs from the ledger's grid {shape}")
            if levels is None or prior_label is None:
                raise InputError("an evidence store with a belief grid needs the levels' sensor models and "
                                 "the cells' prior labels")
            if ledger.records and np.any(belief.trial_counts()):
                raise InputError("a ledger that holds trials needs a belief grid without any: its trials "
                                 "are committed to it here")
        if levels is not None:
            levels = tuple(levels)
            if tuple(lv.altitude for lv in levels) != ledger.altitudes:
                raise InputError(f"the levels {[lv.altitude for lv in levels]} m are not the ledger's "
                                 f"{list(ledger.altitudes)} m")
        if prior_label is not None:
            prior_label = np.asarray(prior_label)
            if prior_label.shape != shape:
                raise InputError(f"prior labels have shape {prior_label.shape}, expected the grid's {shape}")
            prior_label = prior_label.reshape(-1)
        self._ledger, self._belief = ledger, belief
        self.levels, self.prior_label, self.kappa = levels, prior_label, float(kappa)
        size = ledger.grid.size
        self._deepest = np.full(size, -1, dtype=np.int8)
        self._exceedance = self._success = self._best = self._confirmed = None
        self._stale = np.arange(size, dtype=np.int64)  # cells whose outlook is out of date
        if belief is not None:
            self._refresh()
        for trials in ledger.records:
            self._commit(trials)

    @classmethod
    def from_config(cls, grid, cfg, belief=None, *, prior_label: np.ndarray | None = None,
                    ledger: LevelLedger | None = None, levels: Sequence[Level] | None = None
                    ) -> EvidenceStore:
        """The store of a :class:`~landsite.config.Config` over ``grid``.

        ``levels`` default to the configuration's (:func:`landsite.levels.levels_of`); the ledger is
        :meth:`LevelLedger.from_config` at their altitudes unless a saved one is given (it must have
        them, and the belief none of its trials); kappa is ``mission.kappa``.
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
        return cls(ledger, belief, levels=levels, prior_label=prior_label, kappa=cfg.mission.kappa)

    # -- what the evidence says (read-only) -----------------------------------------------------

    @property
    def ledger(self) -> LevelLedger:
        """The level ledger (its rules and its record; change it only through the store)."""
        return self._ledger

    @property
    def belief(self):
        """The belief grid, or None (change it only through the store)."""
        return self._belief

    @property
    def open_level(self) -> int | None:
        """Index of the level now collecting views, or None."""
        return self._ledger.open_level

    @property
    def exceedance(self) -> np.ndarray:
        """Pr(K > kappa) of every cell (0 where it is undefined), (rows, cols) float64, read-only."""
        self._need_belief("exceedance")
        return _readonly(self._exceedance)

    @property
    def outlook(self) -> Outlook:
        """The :class:`Outlook` of every cell under the evidence so far, read-only."""
        self._need_belief("outlook")
        shape = self._ledger.grid.shape
        return Outlook(*(_readonly(a.reshape(shape)) for a in (self._success, self._best, self._confirmed)))

    @property
    def deepest(self) -> np.ndarray:
        """The deepest level (index) each cell has a trial at, -1 for none, (rows, cols) int8, read-only."""
        return _readonly(self._deepest.reshape(self._ledger.grid.shape))

    def view_outcomes(self, frame: Frame, counts: CellCounts, cells) -> np.ndarray:
        """What ``frame`` alone says of ``cells`` by the ledger's rules, recording nothing
        (:meth:`LevelLedger.view_outcomes`)."""
        return self._ledger.view_outcomes(frame, counts, cells)

    # -- evidence in --------------------------------------------------------------------------

    def add_view(self, frame: Frame, counts: CellCounts, level: int | None) -> ViewUpdate:
        """Offer a frame's pixel counts as views at ``level``, the level it was flown at
        (:meth:`LevelLedger.add_view`)."""
        return self._ledger.add_view(frame, counts, level)

    def close_level(self, level: int | None = None) -> LevelClosed:
        """Close the open level and commit its trials (one per cell with a best view).

        With ``level`` (an index), the caller flew a batch at that level: when none of its frames
        gave a view no level is open, and the batch closes with no trials; when another level is
        open, that is an error. Without it, a level must be open.
        """
        ledger = self._ledger
        if level is not None:
            empty = ledger.no_trials(level)  # checks the index
            if ledger.open_level is None:
                return LevelClosed(empty.level, empty)
            if ledger.open_level != empty.level:
                alt, n = ledger.altitudes, ledger.open_level
                raise InputError(f"level {n + 1} ({alt[n]:g} m) is open, not level {empty.level + 1} "
                                 f"({alt[empty.level]:g} m): its frames were taken during another "
                                 "level's batch")
        trials = ledger.close_level()
        self._commit(trials)
        return LevelClosed(trials.level, trials)

    # -- inside -------------------------------------------------------------------------------

    def _need_belief(self, what: str) -> None:
        if self._belief is None:
            raise InputError(f"an evidence store without a belief grid has no {what}")

    def _commit(self, trials: LevelTrials) -> None:
        """Apply one closed level's trials to the belief and bring the answers up to date."""
        d = self._deepest
        d[trials.cells] = np.maximum(d[trials.cells], trials.level)
        if self._belief is not None:
            if len(trials):
                rates = self.levels[trials.level].rates_for(self.prior_label[trials.cells])
                self._belief.apply_trials(trials.cells, trials.outcomes, *rates)
                self._stale = np.union1d(self._stale, trials.cells)
            self._refresh()

    def _refresh(self) -> None:
        """Exceedance of every cell, and the outlook of the cells whose belief changed since."""
        belief, cells = self._belief, self._stale
        self._exceedance = np.nan_to_num(belief.exceedance(self.kappa), nan=0.0)
        if self._success is None:
            size = self._ledger.grid.size
            self._success, self._best, self._confirmed = np.ones(size), np.zeros(size), np.zeros(size)
        n_levels = len(self.levels)
        deepest = self._deepest[cells]
        labels = self.prior_label[cells]
        rates = [lv.rates_for(labels) for lv in self.levels]
        open_ = deepest < n_levels - 1  # the confirm level (the last) is still to come
        self._success[cells[~open_]] = 1.0
        if open_.any():
            self._success[cells[open_]] = belief.success_probability(cells[open_],
                                                                     *(r[open_] for r in rates[-1]))
        self._best[cells] = belief.exceedance_after(
            self.kappa, cells, [(deepest < n, *rates[n]) for n in range(n_levels)])
        self._confirmed[cells] = belief.exceedance_after(self.kappa, cells, [(open_, *rates[-1])])
        self._stale = np.zeros(0, np.int64)


def _readonly(arr: np.ndarray) -> np.ndarray:
    view = arr.view()
    view.flags.writeable = False
    return view
