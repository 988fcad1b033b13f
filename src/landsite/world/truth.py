"""The one definition of "safe to land" (docs/conventions.md, Truth).

A region of the ground (a grid cell, or the true touchdown footprint of the drone) is **truly safe**
when

1. every texel in it has a landable label (``landsite.labels.LANDABLE``),
2. no texel in it is transient (``landsite.labels.TRANSIENT``: vehicle, street furniture, person),
3. its surface is flat: max - min of the height inside it is at most ``truth.flatness`` (m),
4. it keeps a horizontal gap of at least ``truth.clearance`` (m) from every *clearance obstacle*: a
   texel labelled building, tree or construction (:data:`CLEARANCE_LABELS`), or any texel at least
   ``truth.tall_object_height`` (m) tall whatever its label (lamp posts, phone booths, trucks). The
   gap is the exact distance between the region and the obstacle texel's square, so a clearance of
   1 m at 0.25 m texels forbids the four texels next to a wall and allows the fifth.

A region is a square of the ground anywhere (:func:`region_truth`, one compiled pass: the one
statement of the four tests); a texel is in it when its square overlaps the region's interior.

A site (a k x k block of cells) is safe iff every cell of it is (:func:`block_safe`). Truth reads the
labels' ``landable`` and ``transient`` flags, never their landing weights, so tuning the weights
cannot make the evaluation agree with itself. Every evaluation imports this module; nothing else
defines "safe". The city passed in is the city *as it is now*: transients that moved count where
they are.

**Truth in the drone's frame.** The drone sees, back-projects and lands in its own navigation frame,
offset from the world by its navigation error. A belief-grid cell is therefore judged where its ground
truly lies at the moment that matters (:func:`drone_frame_positions`): for a trial, where the pixels
the frame put in the cell truly saw the ground (through the frame's true pose); for a declared site,
under the site's true position at declaration and at touchdown. The prior map stays registered to the
world: its offset from the drone's frame is real, and the measured priors include it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from landsite.config import Config, TruthConfig
from landsite.errors import InputError
from landsite.grid import Grid
from landsite.labels import BY_NAME, LABELS, LANDABLE, NUM_CLASSES, TRANSIENT, label_id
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


@numba.njit(cache=True, nogil=True)
def _region_kernel(label, height, x0, y0, tex, xs, ys, half, clearance, flatness, tall, landable_lut,
                   transient_lut, clearance_lut, n_classes):  # pragma: no cover - compiled
    """The four tests, the majority label and the labels present of every square region (see
    :func:`region_truth`)."""
    rows, cols = label.shape
    n = xs.size
    out = np.zeros((4, n), dtype=np.bool_)
    majority = np.zeros(n, dtype=np.int64)
    present = np.zeros(n, dtype=np.int64)
    counts = np.zeros(n_classes, dtype=np.int64)
    eps = _EPS * tex
    reach = half + clearance + tex
    limit = clearance * (1.0 - _EPS)
    for m in range(n):
        x, y = xs[m], ys[m]
        # the texels whose squares overlap the region's interior
        ja = max(math.floor((x - half - x0) / tex), 0)
        jb = min(math.floor((x + half - x0) / tex) + 1, cols)
        ia = max(math.floor((y - half - y0) / tex), 0)
        ib = min(math.floor((y + half - y0) / tex) + 1, rows)
        counts[:] = 0
        inner = 0
        land, transient = True, False
        lo, hi = math.inf, -math.inf
        for i in range(ia, ib):
            if not abs(y0 + (i + 0.5) * tex - y) < 0.5 * tex + half - eps:
                continue
            for j in range(ja, jb):
                if not abs(x0 + (j + 0.5) * tex - x) < 0.5 * tex + half - eps:
                    continue
                lab = label[i, j]
                h = np.float64(height[i, j])
                inner += 1
                counts[lab] += 1
                present[m] |= np.int64(1) << np.int64(lab)
                land = land and landable_lut[lab]
                transient = transient or transient_lut[lab]
                lo = min(lo, h)
                hi = max(hi, h)
        if not inner:
            continue
        # the clearance: any obstacle texel whose square lies closer than the clearance
        j0 = max(math.floor((x - reach - x0) / tex), 0)
        j1 = min(math.floor((x + reach - x0) / tex) + 1, cols)
        i0 = max(math.floor((y - reach - y0) / tex), 0)
        i1 = min(math.floor((y + reach - y0) / tex) + 1, rows)
        clear = True
        for i in range(i0, i1):
            gy = max(abs(y0 + (i + 0.5) * tex - y) - 0.5 * tex - half, 0.0)
            if not gy < limit:
                continue
            for j in range(j0, j1):
                gx = max(abs(x0 + (j + 0.5) * tex - x) - 0.5 * tex - half, 0.0)
                if (clearance_lut[label[i, j]] or height[i, j] >= tall) and math.hypot(gy, gx) < limit:
                    clear = False
                    break
            if not clear:
                break
        out[0, m] = land
        out[1, m] = not transient
        out[2, m] = hi - lo <= flatness + 1e-6
        out[3, m] = clear
        majority[m] = np.argmax(counts)
    return out, majority, present


@dataclass(frozen=True)
class RegionTruth:
    """The truth tests of n square regions of the ground, each (n,) (``majority_label`` int64).

    ``landable``, ``no_transient``, ``flat`` and ``clear`` are the four tests of the module docstring;
    ``inside``: the region lies inside the city area; ``majority_label``: the most common true label
    of its texels (0 where none of its texels lies in the city); ``labels``: which true labels its
    texels have, bit ``l`` for label ``l`` (:func:`labels_in`).
    """

    landable: np.ndarray
    no_transient: np.ndarray
    flat: np.ndarray
    clear: np.ndarray
    inside: np.ndarray
    majority_label: np.ndarray
    labels: np.ndarray

    @property
    def surface(self) -> np.ndarray:
        """(n,) bool: the region's own surface is safe (landable, no transient, flat): what a sensor
        looking at it can see; the clearance depends on its surroundings."""
        return self.landable & self.no_transient & self.flat

    @property
    def safe(self) -> np.ndarray:
        """(n,) bool: every test passed and the region lies inside the city."""
        return self.inside & self.surface & self.clear


def region_truth(city: City, x, y, half_size: float, cfg: TruthConfig | Config) -> RegionTruth:
    """Truth of the axis-aligned squares of half-size ``half_size`` (m) centred at (x, y) (m, world).

    A texel belongs to a square when its square overlaps the square's interior; the clearance gap is
    the exact distance between the square and an obstacle texel's square. A square reaching outside
    the city area is not ``inside`` (and so not safe); only its texels inside the city are tested.
    ``x`` and ``y`` are broadcast to (n,) arrays; one compiled pass over the texels around each square.
    """
    t = _section(cfg)
    xs, ys = (np.ascontiguousarray(v, dtype=np.float64).ravel()
              for v in np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)))
    bad = ~(np.isfinite(xs) & np.isfinite(ys))
    if bad.any():
        m = int(np.argmax(bad))
        raise InputError(f"region centre ({xs[m]!r}, {ys[m]!r}) m must be finite")
    if not (isinstance(half_size, int | float | np.floating | np.integer) and math.isfinite(half_size)
            and half_size > 0):
        raise InputError(f"region half_size must be a finite number > 0 m, got {half_size!r}")
    g, tex = city.grid, city.texel
    tests, majority, present = _region_kernel(
        city.label, city.height, float(g.x0), float(g.y0), float(tex), xs, ys, float(half_size),
        float(t.clearance), float(t.flatness), np.float32(t.tall_object_height), LANDABLE, TRANSIENT,
        _CLEARANCE_LUT, NUM_CLASSES)
    x_min, y_min, x_max, y_max = g.bounds
    eps = _EPS * tex
    inside = ((xs - half_size >= x_min - eps) & (xs + half_size <= x_max + eps)
              & (ys - half_size >= y_min - eps) & (ys + half_size <= y_max + eps))
    return RegionTruth(*tests, inside, majority, present)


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

    ``grid`` must lie inside the city area, its cells a whole number of texels on texel corners, so
    that a cell is exactly its k x k texels (:func:`region_truth` of its square). ``window`` =
    (i0, i1, j0, j1) restricts the tests to the cells i0 <= i < i1, j0 <= j < j1 (the layers then
    have that shape); the result equals the same slice of the whole grid's.
    """
    grid.placement_in(city.grid)
    i0, i1, j0, j1 = (0, grid.rows, 0, grid.cols) if window is None else (int(v) for v in window)
    if not (0 <= i0 < i1 <= grid.rows and 0 <= j0 < j1 <= grid.cols):
        raise InputError(f"cell window {window!r} is not a non-empty (i0, i1, j0, j1) inside the "
                         f"{grid.rows} x {grid.cols} grid")
    j, i = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
    r = region_truth(city, *grid.cell_centre(i, j), 0.5 * grid.cell_size, cfg)
    shape = (i1 - i0, j1 - j0)
    return CellTruth(*(v.reshape(shape) for v in (r.landable, r.no_transient, r.flat, r.clear)))


def _check_to_world(to_world) -> np.ndarray:
    m = np.asarray(to_world, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)) or abs(m[2, 2]) < 0.5:
        raise InputError(f"the drone-to-world transform must be a finite, nearly level 4 x 4 rigid "
                         f"transform, got {np.array2string(m, precision=3)}")
    return m


def drone_frame_positions(to_world, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Where on the ground the drone's frame puts the points (x, y) (m, drone's frame): (x, y) in the world.

    ``to_world`` (4 x 4) maps the drone's (navigation) frame to the world at one moment: for the
    pixels of a frame the true camera-to-world transform times the inverse of the navigation's; for
    a position at a time, the translation by minus the navigation's position bias then. A point is
    taken on the vertical through (x, y) where that line meets the true ground (z = 0 in the world),
    which is where the pixels the frame puts at (x, y) saw the ground.
    """
    m = _check_to_world(to_world)
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    z = -(m[2, 0] * x + m[2, 1] * y + m[2, 3]) / m[2, 2]  # drone-frame z of the true ground there
    return (m[0, 0] * x + m[0, 1] * y + m[0, 2] * z + m[0, 3],
            m[1, 0] * x + m[1, 1] * y + m[1, 2] * z + m[1, 3])


def ground_in_drone_frame(to_world, x, y) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`drone_frame_positions`: where the drone's frame puts the true ground
    point (x, y, 0) (m, world), as (x, y) in the drone's frame."""
    m = _check_to_world(to_world)
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    inv = np.linalg.inv(m)
    return inv[0, 0] * x + inv[0, 1] * y + inv[0, 3], inv[1, 0] * x + inv[1, 1] * y + inv[1, 3]


def cells_region_truth(city: City, grid: Grid, cells, cfg: TruthConfig | Config,
                       to_world=None) -> RegionTruth:
    """Truth of some cells of ``grid`` (flat ids i * cols + j), as :class:`RegionTruth` (n,).

    With ``to_world`` (4 x 4, :func:`drone_frame_positions`) ``grid`` is the drone's: each cell is
    judged where its ground truly lies at that moment (its square moved there), which is where the
    drone's pixels of it saw the ground and where it lands when it aims at it. Without, the cell is
    judged where the grid puts it in the world.
    """
    flat = np.asarray(cells, dtype=np.int64).ravel()
    if flat.size and (flat.min() < 0 or flat.max() >= grid.size):
        bad = int(flat.min()) if flat.min() < 0 else int(flat.max())
        raise InputError(f"cell id {bad} is not a flat index of the {grid.rows} x {grid.cols} grid")
    x, y = grid.cell_centre(*np.divmod(flat, grid.cols))
    if to_world is not None:
        x, y = drone_frame_positions(to_world, x, y)
    return region_truth(city, x, y, 0.5 * grid.cell_size, cfg)


def cells_safe(city: City, grid: Grid, cells, cfg: TruthConfig | Config, to_world=None) -> np.ndarray:
    """Truth of some cells of ``grid``: (n,) bool, cell ``cells[m]`` (flat id i * cols + j) is safe
    (:func:`cells_region_truth`; with ``to_world``, in the drone's frame)."""
    return cells_region_truth(city, grid, cells, cfg, to_world).safe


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


#: The tests of a touchdown footprint, in the order a verdict names the failed ones.
FOOTPRINT_TESTS = ("inside", "landable", "no_transient", "flat", "clear")
#: The hazards a verdict names when they lie on the ground judged: the transient labels (the label
#: table's), the small and moving things a high view cannot resolve.
HAZARDS: tuple[str, ...] = tuple(lab.name for lab in LABELS if lab.transient)


def hazards_in(labels) -> tuple[str, ...]:
    """The :data:`HAZARDS` among the labels of a region's bitmask ``labels`` (``RegionTruth.labels``)."""
    bits = int(labels)
    return tuple(name for name in HAZARDS if bits >> BY_NAME[name].id & 1)


@dataclass(frozen=True)
class FootprintTruth:
    """Truth of one touchdown footprint: the four tests, the majority label, the :data:`HAZARDS` on
    it, and ``safe``."""

    landable: bool
    no_transient: bool
    flat: bool
    clear: bool
    inside: bool
    majority_label: int
    hazards: tuple[str, ...] = ()

    @property
    def safe(self) -> bool:
        """Every test passed and the footprint lies inside the city."""
        return self.inside and self.landable and self.no_transient and self.flat and self.clear

    @property
    def failed(self) -> tuple[str, ...]:
        """Names of the failed tests (empty when safe)."""
        return tuple(n for n in FOOTPRINT_TESTS if not getattr(self, n))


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
        bounds its disk. The tests are those of :func:`region_truth` for this one square.
    cfg : TruthConfig or Config
    """
    for name, v in (("x", x), ("y", y), ("half_size", half_size)):
        if not isinstance(v, int | float | np.floating | np.integer) or not math.isfinite(v):
            raise InputError(f"footprint {name} must be a finite number, got {v!r}")
    if half_size <= 0:
        raise InputError(f"footprint half_size must be > 0 m, got {half_size!r}")
    r = region_truth(city, float(x), float(y), float(half_size), cfg)
    return FootprintTruth(landable=bool(r.landable[0]), no_transient=bool(r.no_transient[0]),
                          flat=bool(r.flat[0]), clear=bool(r.clear[0]), inside=bool(r.inside[0]),
                          majority_label=int(r.majority_label[0]), hazards=hazards_in(r.labels[0]))


def footprint_safe(city: City, x, y, half_size: float, cfg: TruthConfig | Config) -> np.ndarray | bool:
    """Is the square touchdown footprint of half-size ``half_size`` (m) centred at (x, y) truly safe?

    ``x`` and ``y`` (m) may be arrays (broadcast together); the result then has their shape.
    See :func:`region_truth` for the footprint and the tests.
    """
    xs, ys = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    out = region_truth(city, xs, ys, half_size, cfg).safe
    if xs.ndim == 0:
        return bool(out[0])
    return out.reshape(xs.shape)
