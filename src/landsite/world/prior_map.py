"""The prior map as an operator would have it: outdated, coarser, without transients.

:func:`operator_prior_map` reduces a city to cells of the belief grid: the majority label of the
operator's label layer (``City.prior_label``: the city before its staleness changes, with the
surface beneath every vehicle, piece of street furniture and person) and the tallest static
surface of each cell (DSM). The staleness changes themselves (new kiosks, construction, re-used
lots) are only in the truth, so the map carries nothing about them: :func:`stale_statistics`, an
evaluator-side function of the city, gives the share of the cells the map calls pavement that hold
one (mission code never sees it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from landsite.errors import InputError
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, TRANSIENT, check_label_array, label_id
from landsite.prior import check_heights, read_raster

SIDEWALK = label_id("sidewalk")
PLAZA = label_id("plaza")
PAVEMENT: tuple[int, ...] = (SIDEWALK, PLAZA)


@dataclass(frozen=True)
class PriorMap:
    """An operator's map on the cell grid.

    Attributes
    ----------
    grid : Grid
        The cell grid (same origin and extent as the city).
    label : (rows, cols) uint8
        Majority label per cell; never a transient label.
    height : (rows, cols) float32
        Tallest static surface in each cell (m), transients and staleness changes excluded.
    """

    grid: Grid
    label: np.ndarray
    height: np.ndarray


@dataclass(frozen=True)
class StaleStatistics:
    """How stale a prior map is (truth, for evaluation): of the ``n_pavement`` cells the map calls
    pavement (sidewalk, plaza), ``n_stale`` hold a staleness change; ``share`` = n_stale / n_pavement."""

    share: float
    n_pavement: int
    n_stale: int


def majority_labels(label: np.ndarray, k: int, exclude: np.ndarray = TRANSIENT) -> np.ndarray:
    """(rows, cols) texel labels -> (rows/k, cols/k) majority label of the texels not excluded.

    Ties go to the lower id. A cell with only excluded texels takes the label of the nearest
    cell that has some (all void if none has).
    """
    rows, cols = label.shape
    shape = (rows // k, k, cols // k, k)
    present = np.bincount(label.ravel(), minlength=NUM_CLASSES)
    best = np.zeros((rows // k, cols // k), np.int32)
    out = np.zeros((rows // k, cols // k), np.uint8)
    for c in range(NUM_CLASSES):
        if present[c] == 0 or exclude[c]:
            continue
        n = (label == c).reshape(shape).sum(axis=(1, 3), dtype=np.int32)
        better = n > best
        out[better] = c
        best = np.maximum(best, n)
    empty = best == 0
    if empty.any() and not empty.all():
        idx = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        out = out[idx[0], idx[1]]
    return out


def change_cells(changes: np.ndarray, cell_shape: tuple[int, int], k: int) -> np.ndarray:
    """(rows, cols) bool: the cells that any change box (kind, r0, r1, c0, c1) touches."""
    out = np.zeros(cell_shape, bool)
    for _, r0, r1, c0, c1 in np.asarray(changes, np.int64).reshape(-1, 5):
        out[r0 // k:(r1 - 1) // k + 1, c0 // k:(c1 - 1) // k + 1] = True
    return out


def operator_prior_map(city, cfg=None, grid_cell: float | None = None) -> PriorMap:
    """The operator's prior map of ``city`` on cells of ``grid_cell`` metres.

    Parameters
    ----------
    city : landsite.world.city.City
        The city (movers may be stamped on it; they are ignored).
    cfg : landsite.config.Config, optional
        Gives the default cell size (``grid.cell_size``).
    grid_cell : float, optional
        Cell edge (m), a whole number of texels dividing the city; default ``cfg.grid.cell_size``
        (2 m without a configuration).

    Returns
    -------
    PriorMap
    """
    if grid_cell is None:
        grid_cell = cfg.grid.cell_size if cfg is not None else 2.0
    g = city.grid
    cells, k = g.coarsen(float(grid_cell))
    labels = city.prior_label if city.prior_label is not None else city.label
    label = majority_labels(labels, k)
    hidden = TRANSIENT[city.label]
    changes = np.asarray(city.changes, np.int64).reshape(-1, 5)
    for _, r0, r1, c0, c1 in changes:
        hidden[r0:r1, c0:c1] = True
    height = np.where(hidden, np.float32(0), city.height)
    height = height.reshape(cells.rows, k, cells.cols, k).max(axis=(1, 3)).astype(np.float32)
    return PriorMap(cells, label, height)


def stale_statistics(city, prior: PriorMap) -> StaleStatistics:
    """TRUTH (evaluation only): the share of ``prior``'s pavement cells that hold a staleness change
    of ``city`` (``City.changes``); ``prior`` is :func:`operator_prior_map` of that city."""
    cells, k = city.grid.coarsen(prior.grid.cell_size)
    if cells != prior.grid:
        raise InputError(f"the prior map's grid {prior.grid} is not a coarsening of the city's {city.grid}")
    changes = np.asarray(city.changes, np.int64).reshape(-1, 5)
    pave = np.isin(prior.label, PAVEMENT)
    stale = change_cells(changes, cells.shape, k) & pave
    n_pave, n_stale = int(pave.sum()), int(stale.sum())
    return StaleStatistics(n_stale / n_pave if n_pave else 0.0, n_pave, n_stale)


def read_prior_map(labels, heights=None, *, cell_size: float, x0: float = 0.0, y0: float = 0.0,
                   crs: str | None = None) -> PriorMap:
    """An operator's prior map read from a label raster and an optional DSM (surface heights, m).

    Both are GeoTIFF (georeferenced) or ``.npy`` in grid order with the given ``cell_size`` (m),
    south-west corner (``x0``, ``y0``) and ``crs`` (:func:`landsite.prior.read_raster`). Without
    ``heights`` the map is 0 m high. Raises :class:`InputError` for cells that are not
    ``cell_size``, a DSM on another grid, unknown label ids or bad heights, and the errors of
    ``read_raster``.
    """
    raw, grid = read_raster(labels, cell_size=cell_size, x0=x0, y0=y0, crs=crs)
    if not math.isclose(grid.cell_size, cell_size, rel_tol=1e-9):
        raise InputError(f"label raster {str(labels)!r} has {grid.cell_size:g} m cells, expected "
                         f"{cell_size:g} m")
    label = check_label_array(raw, f"label raster {str(labels)!r}")
    if heights is None:
        return PriorMap(grid, label, np.zeros(grid.shape, np.float32))
    h, hgrid = read_raster(heights, cell_size=cell_size, x0=grid.x0, y0=grid.y0, crs=grid.crs)
    if hgrid != grid:
        raise InputError(f"height raster {str(heights)!r} lies on {hgrid}, the label raster on {grid}")
    return PriorMap(grid, label, check_heights(h, grid.shape).astype(np.float32))
