"""The level ledger: one Bernoulli trial per cell per level, from the cell's best view at that level.

The mission flies levels h_1 > ... > h_L. Each frame comes with the level it was flown at (the
caller's one decision of it); its views count when its altitude is within ``tolerance`` of that
level's h_n, and frames between levels (descending, transiting) give no trials. While a level is
open, each cell keeps its **best view**: of the views that count -- N_pc at least ``n_min_fraction``
x the expected (s / GSD)^2 of their frame -- the one with the most pixels, with its N_p and the frame
that gave it (the earlier view wins a tie; a later frame can only improve a cell's view, never take
its trial away). When the level is closed (:meth:`LevelLedger.close_level`), each cell with a best
view gets exactly one trial, H = 1 iff N_p / N_pc > rho, which the evidence store
(:mod:`landsite.sensing.evidence`) applies to the belief grid with that level's sensor model
(:class:`landsite.levels.Level`). A cell that already had its trial at a level gets no second one if
the level is opened again. The ledger knows the levels by
their altitudes only; what a level's trials are worth is the level's, not the ledger's.

The ledger keeps the record of every trial (level, cell, outcome, frame id, N_pc, N_p) and is saved
with the mission state as a plain ``.npz`` (no pickle), written atomically; a loaded ledger goes on
exactly where the saved one stopped.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landsite.errors import FileFormatError, InputError
from landsite.files import atomic_path
from landsite.grid import Grid
from landsite.inputs import MiB, load_npz
from landsite.levels import check_altitudes, levels_of
from landsite.sensing.camera import Frame
from landsite.sensing.trials import CellCounts, expected_pixels, trial_outcome

#: Version of the saved ledger layout.
LEDGER_VERSION = 2


@dataclass(frozen=True)
class ViewUpdate:
    """What one frame changed in the ledger: the cells whose best view it now is.

    Attributes
    ----------
    level : int or None
        Index of the frame's level (0 = h_1), None for a frame between levels (nothing changed).
    frame_id : int
    cells : (n,) int64
        Flat ids of the cells whose best view at this level is now this frame's.
    n_pc, n_p : (n,) int32
        Their pixel counts in this frame.
    outcomes : (n,) bool
        The trial each view would give if the level closed now (N_p / N_pc > rho).
    n_min : float
        Pixels a view of this frame needs to count.
    """

    level: int | None
    frame_id: int
    cells: np.ndarray
    n_pc: np.ndarray
    n_p: np.ndarray
    outcomes: np.ndarray
    n_min: float


@dataclass(frozen=True)
class LevelTrials:
    """The trials committed when a level closed: one per cell, with the view that gave it.

    Attributes
    ----------
    level : int
    altitude : float, the level's altitude (m)
    cells : (n,) int64, ascending flat ids
    outcomes : (n,) bool, H = 1 iff N_p / N_pc > rho
    frame_ids : (n,) int64, the frame of each cell's best view
    n_pc, n_p : (n,) int32, its pixel counts
    """

    level: int
    altitude: float
    cells: np.ndarray
    outcomes: np.ndarray
    frame_ids: np.ndarray
    n_pc: np.ndarray
    n_p: np.ndarray

    def __len__(self) -> int:
        return int(self.cells.size)


def _empty(dtype) -> np.ndarray:
    return np.zeros(0, dtype=dtype)


class LevelLedger:
    """Best view per cell per level, and the one trial per cell per level it turns into.

    Parameters
    ----------
    grid : Grid
    altitudes : sequence of float
        h_1 > ... > h_L (m), strictly decreasing, more than ``2 * tolerance`` apart.
    tolerance : float
        A frame belongs to level n when |altitude - h_n| <= tolerance (m).
    n_min_fraction : float
        A view counts when N_pc >= n_min_fraction x (s / GSD)^2, in (0, 1].
    rho : float
        A trial succeeds when N_p / N_pc > rho, in [0, 1).
    """

    def __init__(self, grid: Grid, altitudes: Sequence[float], *, tolerance: float,
                 n_min_fraction: float, rho: float) -> None:
        if not isinstance(grid, Grid):
            raise InputError(f"grid must be a landsite Grid, got {type(grid).__name__}")
        tolerance, n_min_fraction, rho = float(tolerance), float(n_min_fraction), float(rho)
        if not (math.isfinite(tolerance) and tolerance > 0):
            raise InputError(f"level tolerance must be > 0 m, got {tolerance!r}")
        if not 0.0 < n_min_fraction <= 1.0:
            raise InputError(f"n_min_fraction must be in (0, 1], got {n_min_fraction!r}")
        if not 0.0 <= rho < 1.0:
            raise InputError(f"rho must be in [0, 1), got {rho!r}")
        alts = check_altitudes(altitudes, tolerance, name="the ledger's levels")
        self.grid = grid
        self.altitudes = alts
        self.tolerance = tolerance
        self.n_min_fraction = n_min_fraction
        self.rho = rho
        self._open: int | None = None
        # np.full, not np.zeros: the pages are touched now, not on the first frames of the mission
        self._tried = np.full((len(alts), grid.size), False)
        self._best_pc = np.full(grid.size, 0, dtype=np.int32)
        self._best_p = np.full(grid.size, 0, dtype=np.int32)
        self._best_frame = np.full(grid.size, -1, dtype=np.int64)
        self._records: list[LevelTrials] = []

    @classmethod
    def from_config(cls, grid: Grid, cfg, altitudes: Sequence[float] | None = None) -> LevelLedger:
        """The ledger of a :class:`~landsite.config.Config`: the altitudes of its levels
        (:func:`landsite.levels.levels_of`, which answers "the levels of this configuration" for every
        tool) unless others are given, with the view and trial rules of ``sensing``."""
        s = cfg.sensing
        if altitudes is None:
            altitudes = [lv.altitude for lv in levels_of(cfg)]
        return cls(grid, altitudes, tolerance=s.level_tolerance, n_min_fraction=s.n_min_fraction, rho=s.rho)

    # -- queries ------------------------------------------------------------------------------

    @property
    def open_level(self) -> int | None:
        """Index of the level now open (collecting views), or None."""
        return self._open

    def level_of(self, altitude: float) -> int | None:
        """Index of the level whose altitude is within ``tolerance`` of ``altitude`` (m), or None: the
        level of a frame known only by its altitude (a recording that did not store its levels)."""
        a = float(altitude)
        for n, h in enumerate(self.altitudes):
            if abs(a - h) <= self.tolerance:
                return n
        return None

    def view_level(self, frame: Frame, level: int | None) -> int | None:
        """The level a frame flown at ``level`` (an index, or None between levels) gives views at:
        ``level``, or None when the frame's altitude is more than ``tolerance`` from the level's."""
        if level is None:
            return None
        n = self._level_index(level)
        return n if abs(float(frame.altitude) - self.altitudes[n]) <= self.tolerance else None

    def n_min(self, frame: Frame) -> float:
        """Pixels a view from ``frame`` needs to count: n_min_fraction x (s / GSD)^2."""
        return self.n_min_fraction * expected_pixels(frame, self.grid.cell_size)

    def view_outcomes(self, frame: Frame, counts: CellCounts, cells) -> np.ndarray:
        """What one frame alone says of ``cells`` (flat ids): 1 success, 0 failure, -1 no view that counts.

        The rules of a trial without the level bookkeeping: a view counts when N_pc >= :meth:`n_min`,
        and succeeds when N_p / N_pc > rho. Returns int8 of the shape of ``cells``.
        """
        self._check_counts(frame, counts)
        cells = np.asarray(cells, dtype=np.int64)
        pos = np.searchsorted(counts.cells, cells.ravel())
        found = pos < counts.cells.size
        found[found] = counts.cells[pos[found]] == cells.ravel()[found]
        n_pc = np.zeros(cells.size, np.int64)
        n_p = np.zeros(cells.size, np.int64)
        n_pc[found], n_p[found] = counts.n_pc[pos[found]], counts.n_p[pos[found]]
        out = np.where(n_pc >= self.n_min(frame), trial_outcome(n_p, n_pc, self.rho).astype(np.int8),
                       np.int8(-1))
        return out.astype(np.int8).reshape(cells.shape)

    def tried(self, level: int) -> np.ndarray:
        """(rows, cols) bool: cells that already had their trial at ``level``."""
        return self._tried[self._level_index(level)].reshape(self.grid.shape).copy()

    def pending(self) -> LevelTrials | None:
        """The trials the open level would commit if it closed now (None if no level is open)."""
        if self._open is None:
            return None
        return self._collect(self._open)

    @property
    def records(self) -> tuple[LevelTrials, ...]:
        """Every committed batch of trials, in the order the levels were closed."""
        return tuple(self._records)

    def no_trials(self, level: int) -> LevelTrials:
        """An empty batch of trials at ``level`` (a batch whose frames gave no view)."""
        n = self._level_index(level)
        return LevelTrials(n, self.altitudes[n], _empty(np.int64), _empty(bool), _empty(np.int64),
                           _empty(np.int32), _empty(np.int32))

    def trials(self, level: int) -> LevelTrials:
        """All trials committed at ``level`` (merged over re-openings), cells ascending."""
        n = self._level_index(level)
        batches = [r for r in self._records if r.level == n]
        if not batches:
            return self.no_trials(n)
        parts = [np.concatenate([getattr(b, k) for b in batches])
                 for k in ("cells", "outcomes", "frame_ids", "n_pc", "n_p")]
        order = np.argsort(parts[0], kind="stable")
        return LevelTrials(n, self.altitudes[n], *(a[order] for a in parts))

    # -- updates ------------------------------------------------------------------------------

    def add_view(self, frame: Frame, counts: CellCounts, level: int | None) -> ViewUpdate:
        """Offer one frame's pixel counts as views, at ``level``: the index of the level the caller
        flew the frame at (its one decision of the frame's level), None for a frame between levels.

        A frame between levels, or one whose altitude is more than ``tolerance`` from its level's,
        gives no view and changes nothing (``level`` None in the update). A frame of a level opens it
        if no level is open; a frame of another level than the open one is an error (close it first).
        """
        self._check_counts(frame, counts)
        n = self.view_level(frame, level)
        if n is None:
            return ViewUpdate(None, int(frame.frame_id), _empty(np.int64), _empty(np.int32),
                              _empty(np.int32), _empty(bool), math.nan)
        if self._open is None:
            self._open = n
        elif self._open != n:
            raise InputError(
                f"frame {frame.frame_id} at {frame.altitude:g} m belongs to level {n} "
                f"({self.altitudes[n]:g} m) but level {self._open} "
                f"({self.altitudes[self._open]:g} m) is still open: close it first")
        n_min = self.n_min(frame)
        cells = counts.cells
        better = (counts.n_pc >= n_min) & (counts.n_pc > self._best_pc[cells]) & ~self._tried[n, cells]
        c = cells[better]
        pc, p = counts.n_pc[better], counts.n_p[better]
        self._best_pc[c] = pc
        self._best_p[c] = p
        self._best_frame[c] = frame.frame_id
        return ViewUpdate(n, int(frame.frame_id), c, pc, p, trial_outcome(p, pc, self.rho), n_min)

    def _check_counts(self, frame: Frame, counts: CellCounts) -> None:
        """Raise unless ``counts`` are this grid's counts of ``frame`` (an id >= 0: -1 marks no view)."""
        if not isinstance(counts, CellCounts):
            raise InputError(f"counts must be CellCounts, got {type(counts).__name__}")
        fid = frame.frame_id
        if counts.frame_id != fid:
            raise InputError(f"counts are of frame {counts.frame_id!r}, not of frame {fid!r}")
        if isinstance(fid, bool) or not isinstance(fid, int | np.integer) or fid < 0:
            raise InputError(f"frame ids must be integers >= 0, got {fid!r}")
        cells = counts.cells
        if cells.size and (cells.min() < 0 or cells.max() >= self.grid.size):
            bad = int(cells.min()) if cells.min() < 0 else int(cells.max())
            raise InputError(f"cell id {bad} of frame {fid} is outside the grid's 0..{self.grid.size - 1}")

    def close_level(self) -> LevelTrials:
        """Close the open level: one trial per cell whose best view counts (the evidence store
        applies them to the belief grid). Closing with no level open is an error."""
        if self._open is None:
            raise InputError("no level is open: there is nothing to close")
        n = self._open
        trials = self._collect(n)
        self._tried[n, trials.cells] = True
        self._records.append(trials)
        self._reset_views()
        self._open = None
        return trials

    def _collect(self, n: int) -> LevelTrials:
        cells = np.flatnonzero(self._best_frame >= 0)
        pc, p = self._best_pc[cells], self._best_p[cells]
        return LevelTrials(n, self.altitudes[n], cells, trial_outcome(p, pc, self.rho),
                           self._best_frame[cells].copy(), pc, p)

    def _reset_views(self) -> None:
        self._best_pc[:] = 0
        self._best_p[:] = 0
        self._best_frame[:] = -1

    def _level_index(self, level) -> int:
        if isinstance(level, bool) or not isinstance(level, int | np.integer) or not (
                0 <= level < len(self.altitudes)):
            raise InputError(f"level must be an index in 0..{len(self.altitudes) - 1}, got {level!r}")
        return int(level)

    # -- persistence --------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The whole ledger as named plain arrays (for a mission-state ``.npz``)."""
        g = self.grid
        views = np.flatnonzero(self._best_frame >= 0)
        rec = self._records

        def cat(key: str, dtype) -> np.ndarray:
            return np.concatenate([getattr(r, key) for r in rec]).astype(dtype) if rec else _empty(dtype)

        return {
            "version": np.array(LEDGER_VERSION, dtype=np.int64),
            "grid": np.array([g.x0, g.y0, g.cell_size, g.rows, g.cols], dtype=np.float64),
            "grid_crs": np.array(g.crs or ""),
            "altitudes": np.array(self.altitudes, dtype=np.float64),
            "params": np.array([self.tolerance, self.n_min_fraction, self.rho], dtype=np.float64),
            "open_level": np.array(-1 if self._open is None else self._open, dtype=np.int64),
            "view_cells": views.astype(np.int64),
            "view_n_pc": self._best_pc[views],
            "view_n_p": self._best_p[views],
            "view_frame": self._best_frame[views],
            "trial_batch": (np.concatenate([np.full(len(r), b, dtype=np.int64)
                                            for b, r in enumerate(rec)]) if rec else _empty(np.int64)),
            "batch_level": np.array([r.level for r in rec], dtype=np.int64),
            "trial_cells": cat("cells", np.int64),
            "trial_outcomes": cat("outcomes", bool),
            "trial_frames": cat("frame_ids", np.int64),
            "trial_n_pc": cat("n_pc", np.int32),
            "trial_n_p": cat("n_p", np.int32),
        }

    @classmethod
    def from_arrays(cls, arrays, what: str = "ledger") -> LevelLedger:
        """Rebuild a ledger from :meth:`to_arrays` output; :class:`FileFormatError` if inconsistent."""
        a = _Reader(arrays, what)
        if int(a.get("version", (), "i")) != LEDGER_VERSION:
            raise FileFormatError(f"{what}: layout version {int(a.get('version', (), 'i'))} is not "
                                  f"{LEDGER_VERSION}")
        gv = a.get("grid", (5,), "f")
        crs = str(a.get("grid_crs", (), "U")) or None
        try:
            grid = Grid(float(gv[0]), float(gv[1]), float(gv[2]), int(gv[3]), int(gv[4]), crs)
            levels = [float(h) for h in a.get("altitudes", (-1,), "f")]
            tol, nmf, rho = (float(x) for x in a.get("params", (3,), "f"))
            led = cls(grid, levels, tolerance=tol, n_min_fraction=nmf, rho=rho)
        except InputError as exc:
            raise FileFormatError(f"{what}: {exc}") from None
        open_level = int(a.get("open_level", (), "i"))
        if not -1 <= open_level < len(levels):
            raise FileFormatError(f"{what}: open level {open_level} is not a level index")
        led._open = None if open_level < 0 else open_level
        vc = a.cells("view_cells", grid.size)
        npc, npix = a.get("view_n_pc", vc.shape, "i"), a.get("view_n_p", vc.shape, "i")
        vf = a.get("view_frame", vc.shape, "i")
        a.check_counts("view", npc, npix)
        if vc.size and (led._open is None or vf.min() < 0 or np.any(np.diff(vc) <= 0)):
            raise FileFormatError(f"{what}: holds views but no open level, a view with no frame, or "
                                  "view cells that are not ascending")
        if vc.size and np.any(led._tried[led._open, vc]):
            raise FileFormatError(f"{what}: a view is held for a cell already tried at level "
                                  f"{led._open}")
        led._best_pc[vc], led._best_p[vc], led._best_frame[vc] = npc, npix, vf
        tb = a.get("trial_batch", (-1,), "i")
        bl = a.get("batch_level", (-1,), "i")
        tc = a.cells("trial_cells", grid.size)
        if tc.shape != tb.shape:
            raise FileFormatError(f"{what}: {tc.size} trial cells but {tb.size} trial batch ids")
        to, tf = a.get("trial_outcomes", tc.shape, "b"), a.get("trial_frames", tc.shape, "i")
        tpc, tp = a.get("trial_n_pc", tc.shape, "i"), a.get("trial_n_p", tc.shape, "i")
        a.check_counts("trial", tpc, tp)
        if bl.size and (bl.min() < 0 or bl.max() >= len(levels)):
            raise FileFormatError(f"{what}: a trial batch has a level outside 0..{len(levels) - 1}")
        if tb.size and (tb.min() < 0 or tb.max() >= bl.size or np.any(np.diff(tb) < 0)):
            raise FileFormatError(f"{what}: trial batch ids are not sorted indices into the batches")
        for b, n in enumerate(bl):
            sel = tb == b
            n = int(n)
            if np.any(led._tried[n, tc[sel]]):
                raise FileFormatError(f"{what}: a cell has two trials at level {n}")
            if np.any(np.diff(tc[sel]) <= 0):
                raise FileFormatError(f"{what}: trial cells of batch {b} are not ascending")
            if not np.array_equal(to[sel], trial_outcome(tp[sel], tpc[sel], rho)):
                raise FileFormatError(f"{what}: trial outcomes of batch {b} disagree with their "
                                      f"pixel counts and rho = {rho:g}")
            led._tried[n, tc[sel]] = True
            led._records.append(LevelTrials(n, led.altitudes[n], tc[sel], to[sel], tf[sel],
                                            tpc[sel].astype(np.int32), tp[sel].astype(np.int32)))
        return led

    def save(self, path: str | os.PathLike) -> Path:
        """Write the ledger to ``path`` (``.npz``, no pickle), atomically; return the path."""
        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **self.to_arrays())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, grid: Grid | None = None,
             altitudes: Sequence[float] | None = None) -> LevelLedger:
        """Read a ledger written by :meth:`save`; check it against ``grid`` and ``levels`` if given.

        Raises :class:`FileFormatError` for a missing, corrupt or inconsistent file, or one saved
        for another grid or other levels.
        """
        path = Path(path)
        arrays = load_npz(path, "ledger file", FILE_LIMIT)
        led = cls.from_arrays(arrays, what=f"ledger file {str(path)!r}")
        if grid is not None and led.grid != grid:
            raise FileFormatError(f"ledger file {str(path)!r} was saved for {led.grid}, not {grid}")
        if altitudes is not None and tuple(float(h) for h in altitudes) != led.altitudes:
            raise FileFormatError(f"ledger file {str(path)!r} was saved for levels {led.altitudes} m, "
                                  f"not {tuple(float(h) for h in altitudes)} m")
        return led


#: Largest ledger file read (bytes).
FILE_LIMIT = 512 * MiB


class _Reader:
    """Typed, shape-checked access to saved arrays, raising FileFormatError naming the key."""

    def __init__(self, arrays, what: str) -> None:
        self.arrays, self.what = arrays, what

    def get(self, key: str, shape: tuple, kind: str) -> np.ndarray:
        if key not in self.arrays:
            raise FileFormatError(f"{self.what}: missing array {key!r}")
        arr = np.asarray(self.arrays[key])
        if arr.dtype.kind not in {"i": "iu", "f": "f", "b": "b", "U": "U"}[kind]:
            raise FileFormatError(f"{self.what}: array {key!r} has dtype {arr.dtype}")
        if len(shape) != arr.ndim or any(s not in (-1, t) for s, t in zip(shape, arr.shape, strict=True)):
            raise FileFormatError(f"{self.what}: array {key!r} has shape {arr.shape}, expected {shape}")
        if kind == "f" and not np.all(np.isfinite(arr)):
            raise FileFormatError(f"{self.what}: array {key!r} holds NaN or inf")
        return arr

    def cells(self, key: str, size: int) -> np.ndarray:
        arr = self.get(key, (-1,), "i").astype(np.int64)
        if arr.size and (arr.min() < 0 or arr.max() >= size):
            raise FileFormatError(f"{self.what}: array {key!r} holds cell ids outside the grid")
        return arr

    def check_counts(self, what: str, n_pc: np.ndarray, n_p: np.ndarray) -> None:
        if n_pc.size and (n_pc.min() < 1 or n_p.min() < 0 or np.any(n_p > n_pc)):
            raise FileFormatError(f"{self.what}: {what} pixel counts need 0 <= N_p <= N_pc, N_pc >= 1")
