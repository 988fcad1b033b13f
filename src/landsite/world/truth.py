"""The one definition of "safe to land" (DESIGN.md, Truth and evaluation).

A region of the ground (a grid cell, or the true touchdown footprint of the drone) is **truly safe**
when

1. every texel in it has a landable label (``landsite.labels.LANDABLE``),
2. no texel in it is transient (``landsite.labels.TRANSIENT``: vehicle, street furniture, person),
3. its surface is flat: max - min of the height inside it is at most ``truth.flatness`` (m),
4. it keeps a horizontal gap of at least ``truth.clearance`` (m) from every *clearance obstacle*: a
   texel labelled building, tree or construction, or any texel at least ``truth.tall_object_height``
   (m) tall whatever its label (lamp posts, phone booths, trucks). The gap is the exact distance
   between the region and the obstacle texel's square, so a clearance of 1 m at 0.25 m texels
   forbids the four texels next to a wall and allows the fifth.

A site (a k x k block of cells) is safe iff every cell of it is (:func:`block_safe`). Truth reads the
labels' ``landable`` and ``transient`` flags, never their landing weights, so tuning the weights
cannot make the evaluation agree with itself. Every evaluation imports this module; nothing else
defines "safe". The city passed in is the city *as it is now*: transients that moved count where
they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from landsite.config import Config, TruthConfig
from landsite.errors import InputError
from landsite.grid import Grid
from landsite.labels import LANDABLE, NUM_CLASSES, TRANSIENT, label_id
from landsite.world.city import City

#: Labels that need the clearance whatever their height.
CLEARANCE_LABELS: tuple[str, ...] = ("building", "tree", "construction")

_CLEARANCE_LUT = np.zeros(NUM_CLASSES, dtype=bool)
for _name in CLEARANCE_LABELS:
    _CLEARANCE_LUT[label_id(_name)] = True

#: Relative tolerance (of the texel edge) for region edges that fall on texel edges.
_EPS = 1e-6


def _section(cfg: TruthConfig | Config) -> TruthConfig:
    if isinstance(cfg, Config):
        return cfg.truth
    if isinstance(cfg, TruthConfig):
        return cfg
    raise InputError(f"expected a TruthConfig or Config, got {type(cfg).__name__}")


def clearance_obstacles(label: np.ndarray, height: np.ndarray, cfg: TruthConfig | Config) -> np.ndarray:
    """Texels that need the clearance: building, tree, construction, or at least the tall height.

    Parameters
    ----------
    label : (rows, cols) uint8 label ids
    height : (rows, cols) float heights above ground (m)

    Returns
    -------
    (rows, cols) bool
    """
    t = _section(cfg)
    return _CLEARANCE_LUT[label] | (np.asarray(height) >= t.tall_object_height)


def within_gap(mask: np.ndarray, gap: float) -> np.ndarray:
    """(rows, cols) bool: texels whose square lies less than ``gap`` texels from a True texel's square.

    The gap between the squares of texels (i, j) and (i + n, j + m) is
    ``sqrt(max(|n| - 1, 0)^2 + max(|m| - 1, 0)^2)`` texels. The dilation by that exact structuring
    element is done row offset by row offset with 1-D maximum filters (O(rows cols gap)).

    >>> within_gap(np.eye(1, 7, 3, dtype=bool), 2.0).astype(int)
    array([[0, 1, 1, 1, 1, 1, 0]])
    """
    m = np.asarray(mask, dtype=bool)
    out = np.zeros(m.shape, dtype=bool)
    if gap <= 0 or not m.any():
        return out
    src = m.view(np.uint8)
    rows_done: dict[int, np.ndarray] = {}
    for dy in range(-math.ceil(gap), math.ceil(gap) + 1):
        a = max(abs(dy) - 1, 0)
        if a >= gap:
            continue
        b = math.floor(gap * math.sqrt(1.0 - (a / gap) ** 2))  # largest b with hypot(a, b) < gap
        while b > 0 and math.hypot(a, b) >= gap:
            b -= 1
        while math.hypot(a, b + 1) < gap:
            b += 1
        w = b + 1  # |dx| <= w keeps max(|dx| - 1, 0) <= b
        row = rows_done.get(w)
        if row is None:
            row = ndimage.maximum_filter1d(src, size=2 * w + 1, axis=1, mode="constant").view(bool)
            rows_done[w] = row
        if dy > 0:
            out[dy:] |= row[:-dy]
        elif dy < 0:
            out[:dy] |= row[-dy:]
        else:
            out |= row
    return out


def texel_clear(city: City, cfg: TruthConfig | Config) -> np.ndarray:
    """(rows, cols) bool on the texel grid: the texel keeps the clearance from every obstacle.

    The gap is the exact distance between texel squares (:func:`within_gap`); a gap of exactly the
    clearance is clear.
    """
    t = _section(cfg)
    obstacles = clearance_obstacles(city.label, city.height, t)
    return ~within_gap(obstacles, t.clearance * (1.0 - _EPS) / city.texel)


def _blocks(layer: np.ndarray, grid: Grid, k: int, r0: int, c0: int) -> np.ndarray:
    """(rows*k, cols*k) texel window -> (rows, cols, k*k) texels of each cell."""
    win = layer[r0:r0 + grid.rows * k, c0:c0 + grid.cols * k]
    return win.reshape(grid.rows, k, grid.cols, k).swapaxes(1, 2).reshape(grid.rows, grid.cols, k * k)


@dataclass(frozen=True)
class CellTruth:
    """Per-cell truth layers on a cell grid, each (rows, cols) bool; ``safe`` is their conjunction."""

    landable: np.ndarray
    no_transient: np.ndarray
    flat: np.ndarray
    clear: np.ndarray

    @property
    def safe(self) -> np.ndarray:
        """(rows, cols) bool: every test passed."""
        return self.landable & self.no_transient & self.flat & self.clear


def cell_truth(city: City, grid: Grid, cfg: TruthConfig | Config,
               window: tuple[int, int, int, int] | None = None) -> CellTruth:
    """Each of the four truth tests for every cell of ``grid`` (see the module docstring).

    ``grid`` must lie inside the city area, its cells a whole number of texels on texel corners.
    ``window`` = (i0, i1, j0, j1) restricts the tests to the cells i0 <= i < i1, j0 <= j < j1 (the
    layers then have that shape); only the texels within the clearance of the window are read, and
    the result equals the same slice of the whole grid's.
    """
    t = _section(cfg)
    k, r0, c0 = grid.placement_in(city.grid)
    i0, i1, j0, j1 = (0, grid.rows, 0, grid.cols) if window is None else (int(v) for v in window)
    if not (0 <= i0 < i1 <= grid.rows and 0 <= j0 < j1 <= grid.cols):
        raise InputError(f"cell window {window!r} is not a non-empty (i0, i1, j0, j1) inside the "
                         f"{grid.rows} x {grid.cols} grid")
    sub = Grid(grid.x0 + j0 * grid.cell_size, grid.y0 + i0 * grid.cell_size, grid.cell_size,
               i1 - i0, j1 - j0, grid.crs)
    r0, c0 = r0 + i0 * k, c0 + j0 * k
    pad = math.ceil(t.clearance / city.texel) + 1  # obstacles farther than this cannot matter
    a0, a1 = max(r0 - pad, 0), min(r0 + sub.rows * k + pad, city.grid.rows)
    b0, b1 = max(c0 - pad, 0), min(c0 + sub.cols * k + pad, city.grid.cols)
    lab = _blocks(city.label, sub, k, r0, c0)
    hgt = _blocks(city.height, sub, k, r0, c0)
    landable = LANDABLE[lab].all(axis=2)
    no_transient = ~TRANSIENT[lab].any(axis=2)
    flat = (hgt.max(axis=2).astype(np.float64) - hgt.min(axis=2)) <= t.flatness + 1e-6
    obstacles = clearance_obstacles(city.label[a0:a1, b0:b1], city.height[a0:a1, b0:b1], t)
    near = within_gap(obstacles, t.clearance * (1.0 - _EPS) / city.texel)
    clear = _blocks(~near, sub, k, r0 - a0, c0 - b0).all(axis=2)
    return CellTruth(landable, no_transient, flat, clear)


def cells_safe(city: City, grid: Grid, cells, cfg: TruthConfig | Config) -> np.ndarray:
    """Truth of some cells of ``grid``: (n,) bool, cell ``cells[m]`` (flat id i * cols + j) is safe.

    Computed over the cells' bounding box only (:func:`cell_truth` with a window), so judging a site
    costs little on a large city.
    """
    flat = np.asarray(cells, dtype=np.int64).ravel()
    if flat.size == 0:
        return np.zeros(0, dtype=bool)
    if flat.min() < 0 or flat.max() >= grid.size:
        bad = int(flat.min()) if flat.min() < 0 else int(flat.max())
        raise InputError(f"cell id {bad} is not a flat index of the {grid.rows} x {grid.cols} grid")
    i, j = np.divmod(flat, grid.cols)
    i0, j0 = int(i.min()), int(j.min())
    safe = cell_truth(city, grid, cfg, (i0, int(i.max()) + 1, j0, int(j.max()) + 1)).safe
    return safe[i - i0, j - j0]


def cell_safe(city: City, grid: Grid, cfg: TruthConfig | Config) -> np.ndarray:
    """(rows, cols) bool: the cell of ``grid`` is truly safe.

    Parameters
    ----------
    city : City
        The city as it is now (transients where they are).
    grid : Grid
        Cell grid inside the city area; cell size a whole number of texels, origin on a texel corner.
    cfg : TruthConfig or Config
    """
    return cell_truth(city, grid, cfg).safe


def block_safe(safe: np.ndarray, k: int) -> np.ndarray:
    """Safety of every k x k block of cells: safe iff every cell of it is.

    Parameters
    ----------
    safe : (rows, cols) bool, per-cell truth (:func:`cell_safe`)
    k : int, block edge in cells, >= 1

    Returns
    -------
    (rows - k + 1, cols - k + 1) bool; element (i, j) is the block of cells (i .. i+k-1, j .. j+k-1).
    Empty along an axis shorter than ``k``.

    >>> block_safe(np.array([[1, 1, 0], [1, 1, 1]], dtype=bool), 2)
    array([[ True, False]])
    """
    s = np.asarray(safe)
    if s.ndim != 2 or s.dtype != bool:
        raise InputError(f"safe must be a 2-D bool array, got {s.dtype} of shape {s.shape}")
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise InputError(f"block size k must be an integer >= 1, got {k!r}")
    k = int(k)
    rows, cols = s.shape
    if k > rows or k > cols:
        return np.zeros((max(rows - k + 1, 0), max(cols - k + 1, 0)), dtype=bool)
    sat = np.zeros((rows + 1, cols + 1), dtype=np.int64)  # summed-area table of unsafe cells
    sat[1:, 1:] = (~s).astype(np.int64).cumsum(axis=0).cumsum(axis=1)
    unsafe = sat[k:, k:] - sat[:-k, k:] - sat[k:, :-k] + sat[:-k, :-k]
    return unsafe == 0


@dataclass(frozen=True)
class FootprintTruth:
    """Truth of one touchdown footprint: the four tests, the majority label, and ``safe``."""

    landable: bool
    no_transient: bool
    flat: bool
    clear: bool
    inside: bool
    majority_label: int

    @property
    def safe(self) -> bool:
        """Every test passed and the footprint lies inside the city."""
        return self.inside and self.landable and self.no_transient and self.flat and self.clear

    @property
    def failed(self) -> tuple[str, ...]:
        """Names of the failed tests (empty when safe)."""
        names = ("inside", "landable", "no_transient", "flat", "clear")
        return tuple(n for n in names if not getattr(self, n))


def footprint_truth(city: City, x: float, y: float, half_size: float,
                    cfg: TruthConfig | Config) -> FootprintTruth:
    """Truth of the axis-aligned square touchdown footprint centred at (x, y) m.

    Parameters
    ----------
    city : City
        The city as it is at touchdown.
    x, y : float
        Centre of the footprint (m, world frame).
    half_size : float
        Half the edge of the footprint square (m), > 0; the drone radius gives a square that
        bounds its disk. A texel belongs to the footprint when its square overlaps the footprint's
        interior. A footprint reaching outside the city area is not safe (``inside`` False).
    cfg : TruthConfig or Config
    """
    t = _section(cfg)
    for name, v in (("x", x), ("y", y), ("half_size", half_size)):
        if not isinstance(v, int | float | np.floating | np.integer) or not math.isfinite(v):
            raise InputError(f"footprint {name} must be a finite number, got {v!r}")
    if half_size <= 0:
        raise InputError(f"footprint half_size must be > 0 m, got {half_size!r}")
    g, tex = city.grid, city.texel
    reach = half_size + t.clearance + tex
    j0 = max(math.floor((x - reach - g.x0) / tex), 0)
    j1 = min(math.floor((x + reach - g.x0) / tex) + 1, g.cols)
    i0 = max(math.floor((y - reach - g.y0) / tex), 0)
    i1 = min(math.floor((y + reach - g.y0) / tex) + 1, g.rows)
    x_min, y_min, x_max, y_max = g.bounds
    eps = _EPS * tex
    inside = (x - half_size >= x_min - eps and x + half_size <= x_max + eps
              and y - half_size >= y_min - eps and y + half_size <= y_max + eps)
    if j0 >= j1 or i0 >= i1:
        return FootprintTruth(False, False, False, False, False, 0)
    lab = city.label[i0:i1, j0:j1]
    hgt = city.height[i0:i1, j0:j1]
    cx = g.x0 + (np.arange(j0, j1) + 0.5) * tex
    cy = g.y0 + (np.arange(i0, i1) + 0.5) * tex
    # gap between each texel's square and the footprint square, per axis (m)
    gx = np.maximum(np.abs(cx - x) - 0.5 * tex - half_size, 0.0)
    gy = np.maximum(np.abs(cy - y) - 0.5 * tex - half_size, 0.0)
    ox = np.abs(cx - x) < 0.5 * tex + half_size - eps
    oy = np.abs(cy - y) < 0.5 * tex + half_size - eps
    inner = oy[:, None] & ox[None, :]
    if not inner.any():
        return FootprintTruth(False, False, False, False, inside, 0)
    lab_in = lab[inner]
    h_in = hgt[inner].astype(np.float64)
    gap = np.hypot(gy[:, None], gx[None, :])
    obst = clearance_obstacles(lab, hgt, t)
    clear = not np.any(obst & (gap < t.clearance * (1.0 - _EPS)))
    return FootprintTruth(
        landable=bool(LANDABLE[lab_in].all()),
        no_transient=not bool(TRANSIENT[lab_in].any()),
        flat=bool(h_in.max() - h_in.min() <= t.flatness + 1e-6),
        clear=bool(clear),
        inside=bool(inside),
        majority_label=int(np.bincount(lab_in, minlength=NUM_CLASSES).argmax()),
    )


def footprint_safe(city: City, x, y, half_size: float, cfg: TruthConfig | Config) -> np.ndarray | bool:
    """Is the square touchdown footprint of half-size ``half_size`` (m) centred at (x, y) truly safe?

    ``x`` and ``y`` (m) may be arrays (broadcast together); the result then has their shape.
    See :func:`footprint_truth` for the footprint and the tests.
    """
    xs, ys = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    out = np.array([footprint_truth(city, float(a), float(b), half_size, cfg).safe
                    for a, b in zip(xs.ravel(), ys.ravel(), strict=True)], dtype=bool)
    if xs.ndim == 0:
        return bool(out[0])
    return out.reshape(xs.shape)
