"""The prior map as an operator would have it: outdated, coarser, without transients.

:func:`operator_prior_map` reduces a city to cells of the belief grid: the majority label of the
operator's label layer (``City.prior_label``: the city before its staleness changes, with the
surface beneath every vehicle, piece of street furniture and person) and the tallest static
surface of each cell (DSM). The staleness changes themselves (new kiosks, construction, re-used
lots) are only in the truth, so the map carries nothing about them: :func:`stale_statistics`, an
evaluator-side function of the city, gives the share of the cells the map calls pavement that hold
one (mission code never sees it).

The ``prior_map`` configuration section degrades the map further, as real operator maps are
degraded (all off by default, which leaves the map exactly as above):

* **generalisation** (:func:`generalise_labels`): features of open ground (sidewalk, plaza, grass,
  water) narrower than ``generalise_width_m`` or smaller than ``generalise_area_m2`` are absorbed by
  their surroundings -- park paths, the planted edges of parking lots, pond shores, fountains and
  pools; buildings, roads, trees and construction sites are kept as they are;
* **misregistration** (:func:`shift_layer`): the map's labels and heights are shifted by
  (``offset_x_m``, ``offset_y_m``), rounded to whole texels.

Both act on the texel layers, before the reduction to cells. :func:`prior_agreement` (truth, for
evaluation) measures how far a map has drifted from the city.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from landsite.errors import InputError
from landsite.labels import NUM_CLASSES, TRANSIENT, label_id
from landsite.prior import PriorMap

SIDEWALK = label_id("sidewalk")
PLAZA = label_id("plaza")
PAVEMENT: tuple[int, ...] = (SIDEWALK, PLAZA)
#: Labels of open ground whose small features a generalised map absorbs (:func:`generalise_labels`).
OPEN_GROUND: tuple[int, ...] = (SIDEWALK, PLAZA, label_id("grass"), label_id("water"))
TREE = label_id("tree")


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


def shift_layer(layer: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """``layer`` (rows, cols, ...) with its content moved ``rows`` texels north and ``cols`` east.

    out[i, j] = layer[i - rows, j - cols]; beyond the edge the nearest edge texel is repeated.

    >>> shift_layer(np.array([[1, 2, 3]]), 0, 1).tolist()
    [[1, 1, 2]]
    """
    arr = np.asarray(layer)
    r = np.clip(np.arange(arr.shape[0]) - int(rows), 0, arr.shape[0] - 1)
    c = np.clip(np.arange(arr.shape[1]) - int(cols), 0, arr.shape[1] - 1)
    return arr[r[:, None], c[None, :]]


def generalise_labels(label: np.ndarray, texel: float, width_m: float, area_m2: float) -> np.ndarray:
    """Texel labels with the small features of open ground absorbed by the open ground around them.

    A feature is a region of one :data:`OPEN_GROUND` label; tree canopies count as part of every
    such feature (a map's ground runs on under them), so a sidewalk under street trees stays one
    wide strip. What a ``w`` x ``w`` square (``w = round(width_m / texel)`` texels) cannot fit in --
    the morphological opening -- is removed, and so is every 8-connected feature left with an area
    under ``area_m2``; each removed texel takes the label of the nearest open-ground texel kept.
    Other labels (buildings, roads, trees, construction) are neither removed nor spread. With nothing
    to remove, or no open ground kept, the labels come back unchanged.

    Parameters
    ----------
    label : (rows, cols) uint8
        Label ids per texel.
    texel : float
        Texel edge (m).
    width_m, area_m2 : float
        Narrowest feature kept (m; under two texels: no width test) and smallest feature kept
        (m^2; 0: no area test).

    Returns
    -------
    (rows, cols) uint8, a new array.
    """
    lab = np.asarray(label)
    w = round(float(width_m) / float(texel))
    min_texels = float(area_m2) / float(texel) ** 2
    under = lab == TREE
    removed = np.zeros(lab.shape, bool)
    kept_ground = np.zeros(lab.shape, bool)
    for c in OPEN_GROUND:
        own = lab == c
        if not own.any():
            continue
        kept = own | under
        if w >= 2:  # erosion, then dilation by the reflected square (its origin moves for an even w)
            shift = -1 if w % 2 == 0 else 0
            kept = ndimage.maximum_filter(ndimage.minimum_filter(kept, size=w, mode="nearest"),
                                          size=w, mode="nearest", origin=shift) & kept
        if min_texels > 0:
            parts, _ = ndimage.label(kept, structure=np.ones((3, 3), bool))
            small = np.bincount(parts.ravel()) < min_texels
            small[0] = False
            kept &= ~small[parts]
        kept &= own
        removed |= own & ~kept
        kept_ground |= kept
    if not removed.any() or not kept_ground.any():
        return lab.astype(np.uint8, copy=True)
    near = ndimage.distance_transform_edt(~kept_ground, return_distances=False, return_indices=True)
    out = lab.astype(np.uint8, copy=True)
    out[removed] = lab[near[0][removed], near[1][removed]]
    return out


def operator_prior_map(city, cfg=None, grid_cell: float | None = None) -> PriorMap:
    """The operator's prior map of ``city`` on cells of ``grid_cell`` metres.

    Parameters
    ----------
    city : landsite.world.city.City
        The city (movers may be stamped on it; they are ignored).
    cfg : landsite.config.Config, optional
        Gives the default cell size (``grid.cell_size``) and the map's degradations (the
        ``prior_map`` section: generalisation, then misregistration; none without a configuration).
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
    hidden = TRANSIENT[city.label]
    changes = np.asarray(city.changes, np.int64).reshape(-1, 5)
    for _, r0, r1, c0, c1 in changes:
        hidden[r0:r1, c0:c1] = True
    height = np.where(hidden, np.float32(0), city.height)
    pm = None if cfg is None else cfg.prior_map
    if pm is not None and (pm.generalise_width_m > 0 or pm.generalise_area_m2 > 0):
        labels = generalise_labels(labels, g.cell_size, pm.generalise_width_m, pm.generalise_area_m2)
    if pm is not None:
        dr, dc = round(pm.offset_y_m / g.cell_size), round(pm.offset_x_m / g.cell_size)
        if dr or dc:
            labels, height = shift_layer(labels, dr, dc), shift_layer(height, dr, dc)
    label = majority_labels(labels, k)
    height = height.reshape(cells.rows, k, cells.cols, k).max(axis=(1, 3)).astype(np.float32)
    return PriorMap(cells, label, height)


def prior_agreement(city, prior: PriorMap) -> float:
    """TRUTH (evaluation only): share of the cells whose ``prior`` label is the majority of the city's
    true labels in the cell, transients left out (as the map leaves them out).

    Raises :class:`InputError` when ``prior``'s grid is not a coarsening of the city's.
    """
    cells, k = city.grid.coarsen(prior.grid.cell_size)
    if cells != prior.grid:
        raise InputError(f"the prior map's grid {prior.grid} is not a coarsening of the city's {city.grid}")
    return float(np.mean(majority_labels(city.label, k) == prior.label))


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
