"""Grid geometry: origin, cell size, shape and optional CRS; world (x, y) <-> cell (i, j).

Cell (i, j) covers x in [x0 + j s, x0 + (j + 1) s) and y in [y0 + i s, y0 + (i + 1) s): rows grow
northward (see ``docs/conventions.md``). Points outside the area are masked, never wrapped or
clipped. The geometry is a small frozen object; beliefs, priors and truth are layers over it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landsite.errors import InputError


@dataclass(frozen=True)
class Grid:
    """A regular north-up grid of square cells.

    Parameters
    ----------
    x0, y0 : float
        World coordinates (m, ENU) of the south-west corner of cell (0, 0).
    cell_size : float
        Cell edge s (m), > 0.
    rows, cols : int
        Number of cells northward (rows) and eastward (cols), > 0.
    crs : str or None
        Coordinate reference system, e.g. ``"EPSG:32633"``; ``None`` means a local engineering frame.
    """

    x0: float
    y0: float
    cell_size: float
    rows: int
    cols: int
    crs: str | None = None

    def __post_init__(self) -> None:
        for name in ("x0", "y0", "cell_size"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise InputError(f"Grid.{name} must be a finite number, got {value!r}")
        if self.cell_size <= 0:
            raise InputError(f"Grid.cell_size must be > 0 m, got {self.cell_size!r}")
        for name in ("rows", "cols"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value <= 0:
                raise InputError(f"Grid.{name} must be a positive integer, got {value!r}")
        object.__setattr__(self, "rows", int(self.rows))
        object.__setattr__(self, "cols", int(self.cols))

    @classmethod
    def covering(cls, width: float, height: float, cell_size: float = 2.0,
                 x0: float = 0.0, y0: float = 0.0, crs: str | None = None) -> Grid:
        """The grid of ``cell_size`` cells covering a width x height (m) area from (x0, y0).

        ``width`` and ``height`` must be whole multiples of ``cell_size``.
        """
        cols, rows = width / cell_size, height / cell_size
        if width <= 0 or height <= 0 or cell_size <= 0:
            raise InputError(f"area {width} x {height} m and cell size {cell_size} m must be > 0")
        if abs(cols - round(cols)) > 1e-9 or abs(rows - round(rows)) > 1e-9:
            raise InputError(
                f"area {width} x {height} m is not a whole number of {cell_size} m cells"
            )
        return cls(x0, y0, cell_size, round(rows), round(cols), crs)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return (self.rows, self.cols)

    @property
    def size(self) -> int:
        """Number of cells, rows * cols."""
        return self.rows * self.cols

    @property
    def width(self) -> float:
        """East-west extent (m)."""
        return self.cols * self.cell_size

    @property
    def height(self) -> float:
        """North-south extent (m)."""
        return self.rows * self.cell_size

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) in metres."""
        return (self.x0, self.y0, self.x0 + self.width, self.y0 + self.height)

    def contains(self, x: float, y: float) -> bool:
        """Whether the point (x, y) m lies in the area, its edges included (NaN does not).

        >>> g = Grid(0.0, 0.0, 2.0, 3, 4)
        >>> g.contains(8.0, 6.0), g.contains(8.01, 1.0), g.contains(float("nan"), 1.0)
        (True, False, False)
        """
        x_min, y_min, x_max, y_max = self.bounds
        return bool(x_min <= x <= x_max and y_min <= y <= y_max)

    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World coordinates (m) -> (i, j, inside), vectorised.

        ``i`` and ``j`` are int64 arrays of the broadcast shape of ``x`` and ``y``; where ``inside``
        is False (outside the area, or NaN) they are -1. Nothing is wrapped or clipped.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        fj = np.floor((x - self.x0) / self.cell_size)
        fi = np.floor((y - self.y0) / self.cell_size)
        with np.errstate(invalid="ignore"):
            inside = (fi >= 0) & (fi < self.rows) & (fj >= 0) & (fj < self.cols)
        i = np.where(inside, fi, -1).astype(np.int64)
        j = np.where(inside, fj, -1).astype(np.int64)
        return i, j, inside

    def world_to_flat(self, x, y) -> np.ndarray:
        """World coordinates (m) -> flat cell index i * cols + j (int64), -1 outside the area."""
        i, j, inside = self.world_to_cell(x, y)
        return np.where(inside, i * self.cols + j, -1)

    def cell_centre(self, i, j) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices -> world coordinates (m) of the cell centres; raises on indices outside."""
        i = np.asarray(i)
        j = np.asarray(j)
        i, j = np.broadcast_arrays(i, j)
        bad = (i < 0) | (i >= self.rows) | (j < 0) | (j >= self.cols)
        if np.any(bad):
            k = tuple(np.argwhere(bad)[0])
            raise InputError(f"cell index ({int(i[k])}, {int(j[k])}) is outside the "
                             f"{self.rows} x {self.cols} grid")
        return (self.x0 + (j + 0.5) * self.cell_size, self.y0 + (i + 0.5) * self.cell_size)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) arrays of the x and y (m) of every cell centre."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return self.cell_centre(i, j)

    def geotransform(self) -> tuple[float, float, float, float, float, float]:
        """GDAL geotransform of the north-up raster (row 0 at the north edge).

        (x_min, s, 0, y_max, 0, -s): use with arrays flipped by :func:`to_north_up`.
        """
        return (self.x0, self.cell_size, 0.0, self.y0 + self.height, 0.0, -self.cell_size)

    def coarsen(self, cell_size: float) -> tuple[Grid, int]:
        """The grid of ``cell_size`` (m) cells that tiles this grid exactly, and k = fine cells per edge.

        Raises :class:`InputError` unless ``cell_size`` is a whole number k of this grid's cells and
        the area a whole number of the new cells.

        >>> Grid(0.0, 0.0, 0.25, 800, 800).coarsen(2.0)
        (Grid(x0=0.0, y0=0.0, cell_size=2.0, rows=100, cols=100, crs=None), 8)
        """
        if not isinstance(cell_size, int | float) or not math.isfinite(cell_size) or cell_size <= 0:
            raise InputError(f"cell size must be a finite number > 0 m, got {cell_size!r}")
        k = cell_size / self.cell_size
        if abs(k - round(k)) > 1e-6 or round(k) < 1:
            raise InputError(f"cell size {cell_size:g} m is not a whole number of {self.cell_size:g} m cells")
        k = round(k)
        if self.rows % k or self.cols % k:
            raise InputError(f"a {self.rows} x {self.cols} grid of {self.cell_size:g} m cells is not a "
                             f"whole number of {cell_size:g} m cells ({k} x {k} each)")
        return Grid(self.x0, self.y0, float(cell_size), self.rows // k, self.cols // k, self.crs), k

    def placement_in(self, fine: Grid) -> tuple[int, int, int]:
        """Lay this grid over a finer one: (k fine cells per edge, fine row and column of cell (0, 0)).

        Raises :class:`InputError` unless the cells are whole numbers of fine cells, the origins
        align on a fine-cell corner, and this grid lies inside ``fine``.
        """
        k = self.cell_size / fine.cell_size
        if abs(k - round(k)) > 1e-6 or round(k) < 1:
            raise InputError(f"cell size {self.cell_size:g} m is not a whole number of "
                             f"{fine.cell_size:g} m cells")
        k = round(k)
        c0 = (self.x0 - fine.x0) / fine.cell_size
        r0 = (self.y0 - fine.y0) / fine.cell_size
        if abs(c0 - round(c0)) > 1e-6 or abs(r0 - round(r0)) > 1e-6:
            raise InputError(f"grid origin ({self.x0:g}, {self.y0:g}) m is not on a cell corner of the finer "
                             f"grid (origin ({fine.x0:g}, {fine.y0:g}) m, cell {fine.cell_size:g} m)")
        r0, c0 = round(r0), round(c0)
        if r0 < 0 or c0 < 0 or r0 + self.rows * k > fine.rows or c0 + self.cols * k > fine.cols:
            raise InputError(f"grid bounds {self.bounds} m extend outside the finer grid's {fine.bounds} m")
        return k, r0, c0

    def check_layer(self, layer: np.ndarray, what: str = "layer") -> np.ndarray:
        """Check that ``layer`` has this grid's (rows, cols) leading shape; return it as an array."""
        arr = np.asarray(layer)
        if arr.shape[:2] != self.shape:
            raise InputError(f"{what} has shape {arr.shape}, expected {self.shape} for this grid")
        return arr


def to_north_up(layer: np.ndarray) -> np.ndarray:
    """Grid-ordered layer (row 0 south) -> raster order (row 0 north), and back (its own inverse)."""
    return np.asarray(layer)[::-1]
