"""The planner's obstacle map: the prior DSM, raised where the drone sensed a taller surface.

The prior map's heights leave out what moves or was put up since (cars, people, a crane); each frame
senses the highest surface over the cells it saw, above the ground that frame sees
(``landsite.sensing.ground.frame_ground``), and a cell's obstacle height becomes the larger of its
prior and its sensed heights. The coverage plans read two maps derived from it: the occluders (each
cell's highest obstacle within :data:`~landsite.mission.geometry.OCCLUDER_WIDTH`) and the clearance
heights (the highest obstacle within the drone's clearance radius). They are brought up to date
over the bounding box of the cells raised since they were last read, not over the whole area: the
values the whole map would give, at a frame's cost.
"""

from __future__ import annotations

import numpy as np

from landsite.errors import InputError
from landsite.grid import Grid
from landsite.mission.geometry import (
    OCCLUDER_WIDTH,
    clearance_height,
    clearance_reach,
    occluders,
    refresh_box,
)


class ObstacleMap:
    """Obstacle heights (m) over ``grid``: ``prior`` (rows, cols), raised by what frames sensed.

    Parameters
    ----------
    prior : (rows, cols) float
        The prior DSM's obstacle heights (m); kept as given, never written.
    grid : Grid
    clearance_radius : float
        Horizontal radius (m) kept clear of obstacles around the drone (drone + margin).
    tolerance : float
        A sensed height raises a cell only where it tops the map by more than this (m).
    """

    def __init__(self, prior: np.ndarray, grid: Grid, clearance_radius: float, tolerance: float) -> None:
        self.grid, self.prior = grid, prior
        self.clearance_radius, self.tolerance = float(clearance_radius), float(tolerance)
        #: The obstacle map (m): max(prior, sensed), (rows, cols).
        self.height = prior.copy()
        self._occluders = occluders(self.height)
        self._clearance = clearance_height(self.height, self.clearance_radius, grid.cell_size)
        self._raised_box: tuple[int, int, int, int] | None = None  # rows, cols raised since the refresh

    def sense(self, cells, heights) -> int:
        """Raise the map with sensed surface heights: obstacle = max(prior, sensed).

        Parameters
        ----------
        cells : (n,) int
            Flat cell indices (i * cols + j).
        heights : (n,) float
            Sensed surface height of each (m), e.g. the highest back-projected point of a frame.

        Returns
        -------
        int
            The number of cells whose obstacle height went up (by more than the tolerance).
        """
        g = self.grid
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
        flat = self.height.reshape(-1)
        up = z > flat[cells] + self.tolerance
        if not up.any():
            return 0
        before = flat[cells[up]].copy()
        np.maximum.at(flat, cells[up], z[up])
        i, j = np.divmod(cells[up], g.cols)
        box = (int(i.min()), int(i.max()) + 1, int(j.min()), int(j.max()) + 1)
        if self._raised_box is not None:
            r0, r1, c0, c1 = self._raised_box
            box = (min(box[0], r0), max(box[1], r1), min(box[2], c0), max(box[3], c1))
        self._raised_box = box
        return int(np.count_nonzero(flat[cells[up]] > before))

    def raised(self) -> tuple[np.ndarray, np.ndarray]:
        """(cells, heights): flat ids and heights (m) where the map is above the prior (what a saved
        mission keeps, and :meth:`sense` of a fresh map restores)."""
        flat = self.height.reshape(-1)
        cells = np.flatnonzero(flat > self.prior.reshape(-1))
        return cells, flat[cells].copy()

    def occluders(self) -> np.ndarray:
        """(rows, cols) m: each cell's highest obstacle within ``OCCLUDER_WIDTH`` cells, up to date."""
        self._refresh()
        return self._occluders

    def clearance(self) -> np.ndarray:
        """(rows, cols) m: the highest obstacle within the clearance radius of each cell, up to date."""
        self._refresh()
        return self._clearance

    def _refresh(self) -> None:
        if self._raised_box is None:
            return
        g, box = self.grid, self._raised_box
        self._raised_box = None
        refresh_box(self._occluders, self.height, occluders, OCCLUDER_WIDTH, box)
        refresh_box(self._clearance, self.height,
                    lambda h: clearance_height(h, self.clearance_radius, g.cell_size),
                    clearance_reach(self.clearance_radius, g.cell_size), box)
