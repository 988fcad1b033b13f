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
        if np.any((i < 0) | (i >= self.rows) | (j < 0) | (j >= self.cols)):
            raise InputError(f"cell index outside the {self.rows} x {self.cols} grid")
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

    def check_layer(self, layer: np.ndarray, what: str = "layer") -> np.ndarray:
        """Check that ``layer`` has this grid's (rows, cols) leading shape; return it as an array."""
        arr = np.asarray(layer)
        if arr.shape[:2] != self.shape:
            raise InputError(f"{what} has shape {arr.shape}, expected {self.shape} for this grid")
        return arr


def to_north_up(layer: np.ndarray) -> np.ndarray:
    """Grid-ordered layer (row 0 south) -> raster order (row 0 north), and back (its own inverse)."""
    return np.asarray(layer)[::-1]
