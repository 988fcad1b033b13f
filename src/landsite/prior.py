"""The prior map: label + height rasters -> per-cell Beta(alpha, beta) priors and obstacle heights.

The operator's prior knowledge is an outdated labelled surface model at cell resolution (paper
section 4, figs 6-9). Each label gets a prior Beta(alpha, beta) on the cell's fitness for landing K
from one table, :func:`default_prior_table`, which a ``[prior.table]`` TOML section can override
(:class:`landsite.config.PriorConfig`). The prior heights are also the planner's obstacle map.

The operator's map itself is a :class:`PriorMap` (labels and heights on the cell grid), read from
rasters by :func:`read_prior_map`; ``landsite.world.prior_map`` makes one from a simulated city.
Raster I/O lives here too: GeoTIFF (rasterio, imported only inside the I/O functions) and ``.npy``.
Arrays are always in grid order (row 0 at the south edge, ``docs/conventions.md``); GeoTIFFs are
north-up on disk, so they are flipped on read and on write.

>>> alpha, beta, obstacles = prior_layers(np.array([[3, 1]]))
>>> alpha.tolist(), beta.tolist(), obstacles.tolist()
([[3.0, 1.0]], [[2.0, 4.0]], [[0.0, 0.0]])
>>> try:
...     prior_layers(np.array([[3, 42]]))
... except InputError as exc:
...     print(exc)
label raster holds unknown label id 42 at index (0, 1); valid ids are 0..11
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landsite.belief.beta import exceedance
from landsite.errors import FileFormatError, InputError, require
from landsite.files import atomic_path
from landsite.grid import Grid, to_north_up
from landsite.inputs import MiB, load_npy, open_regular
from landsite.labels import LABELS, check_label_array, label_id

#: Suffixes read as GeoTIFF by :func:`read_raster`.
GEOTIFF_SUFFIXES = (".tif", ".tiff")

# (alpha, beta) per label. Only the pavement-like labels (sidewalk, plaza) have Pr(K > 0.5) > 0.5,
# as in the paper's figure 9; every prior is weak (alpha + beta <= 7), so that a few trials move it
# ("sufficient uncertainty ... to change the values"). Transient labels never occur in a prior map;
# their rows exist so that every label id has a prior.
_DEFAULT_TABLE: dict[str, tuple[float, float]] = {
    "void": (1.0, 2.0),              # Pr(K > 0.5) = 0.250: unknown, leaning unfit
    "building": (1.0, 4.0),          # 0.062: roofs are rarely reachable or flat enough
    "road": (1.5, 3.5),              # 0.160: traffic
    "sidewalk": (3.0, 2.0),          # 0.688: the paper's "somewhat appropriate"
    "plaza": (2.5, 2.0),             # 0.602: paved, but parked cars and kiosks come and go
    "grass": (2.0, 2.5),             # 0.398: landable, but uneven and often hides obstacles
    "tree": (1.0, 5.0),              # 0.031
    "water": (1.0, 6.0),             # 0.016
    "vehicle": (1.0, 4.0),           # 0.062 (transient)
    "street_furniture": (1.0, 4.0),  # 0.062 (transient)
    "person": (1.0, 4.0),            # 0.062 (transient)
    "construction": (1.0, 4.0),      # 0.062
}


def default_prior_table() -> dict[str, tuple[float, float]]:
    """The default prior table: label name -> (alpha, beta), one row per label of ``landsite.labels``.

    It reproduces the paper's figure 9: at kappa = 0.5 only sidewalk and plaza have
    Pr(K > kappa) > 0.5.

    >>> default_prior_table()["sidewalk"]
    (3.0, 2.0)
    """
    return dict(_DEFAULT_TABLE)


def prior_table(overrides: Mapping[str, tuple[float, float]] | None = None) -> dict[str, tuple[float, float]]:
    """The default table overlaid by ``overrides`` (label name -> (alpha, beta)), validated.

    Raises
    ------
    InputError
        On an unknown label name, or an alpha or beta that is not a finite number > 0.
    """
    table = default_prior_table()
    for name, value in (overrides or {}).items():
        label_id(name)  # raises, naming the unknown label
        try:
            a, b = (float(v) for v in value)
        except (TypeError, ValueError):
            raise InputError(
                f"prior for label {name!r} must be a pair (alpha, beta), got {value!r}"
            ) from None
        for what, v in (("alpha", a), ("beta", b)):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"prior {what} of label {name!r} must be finite and > 0, got {v!r}")
        table[name] = (a, b)
    return table


def label_exceedance(kappa: float = 0.5, table: Mapping[str, tuple[float, float]] | None = None
                     ) -> dict[str, float]:
    """Prior Pr(K > kappa) per label name, for ``table`` overlaid on the defaults.

    >>> sorted(n for n, p in label_exceedance(0.5).items() if p > 0.5)
    ['plaza', 'sidewalk']
    """
    a, b = table_arrays(table)
    p = exceedance(a, b, kappa)
    return {lab.name: float(p[lab.id]) for lab in LABELS}


def table_arrays(table: Mapping[str, tuple[float, float]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(C,) float64 alpha and beta indexed by label id, from ``table`` overlaid on the defaults."""
    full = prior_table(table)
    alpha = np.array([full[lab.name][0] for lab in LABELS], dtype=np.float64)
    beta = np.array([full[lab.name][1] for lab in LABELS], dtype=np.float64)
    return alpha, beta


def prior_layers(labels, heights=None, table: Mapping[str, tuple[float, float]] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Label (and height) rasters -> per-cell prior alpha, beta and obstacle height.

    Parameters
    ----------
    labels : (rows, cols) array of int
        Label id per cell, grid order (row 0 south).
    heights : (rows, cols) array of float, optional
        Surface height above ground per cell (m), finite and >= 0. ``None`` means no DSM: the
        obstacle map is then 0 m everywhere.
    table : mapping, optional
        Label name -> (alpha, beta), overlaid on :func:`default_prior_table`.

    Returns
    -------
    alpha, beta, obstacle_height : (rows, cols) float64
        Prior Beta shape parameters and obstacle height (m) per cell.

    Raises
    ------
    InputError
        On a raster that is not 2-D, an unknown label id (naming the value and its index), heights
        of another shape, NaN, infinite or negative heights, or a bad table.
    """
    arr = np.asarray(labels)
    if arr.ndim != 2:
        raise InputError(f"label raster must be 2-D (rows, cols), got shape {arr.shape}")
    ids = check_label_array(arr, "label raster")
    a_by_id, b_by_id = table_arrays(table)
    alpha, beta = a_by_id[ids], b_by_id[ids]
    if heights is None:
        obstacles = np.zeros(ids.shape, dtype=np.float64)
    else:
        obstacles = check_heights(heights, ids.shape)
    return alpha, beta, obstacles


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



def read_prior_map(labels, heights=None, *, cell_size: float, x0: float = 0.0, y0: float = 0.0,
                   crs: str | None = None, shape: tuple[int, int] | None = None) -> PriorMap:
    """An operator's prior map read from a label raster and an optional DSM (surface heights, m).

    Both are GeoTIFF (georeferenced) or ``.npy`` in grid order with the given ``cell_size`` (m),
    south-west corner (``x0``, ``y0``) and ``crs`` (:func:`landsite.prior.read_raster`), of
    ``shape`` (rows, cols) when given (checked before the cells are read). Without ``heights`` the
    map is 0 m high. Raises :class:`InputError` for cells that are not ``cell_size``, a DSM on
    another grid, unknown label ids or bad heights, and the errors of ``read_raster``.
    """
    raw, grid = read_raster(labels, cell_size=cell_size, x0=x0, y0=y0, crs=crs, shape=shape)
    if not math.isclose(grid.cell_size, cell_size, rel_tol=1e-9):
        raise InputError(f"label raster {str(labels)!r} has {grid.cell_size:g} m cells, expected "
                         f"{cell_size:g} m")
    label = check_label_array(raw, f"label raster {str(labels)!r}")
    if heights is None:
        return PriorMap(grid, label, np.zeros(grid.shape, np.float32))
    h, hgrid = read_raster(heights, cell_size=cell_size, x0=grid.x0, y0=grid.y0, crs=grid.crs,
                           shape=grid.shape)
    if hgrid != grid:
        raise InputError(f"height raster {str(heights)!r} lies on {hgrid}, the label raster on {grid}")
    return PriorMap(grid, label, check_heights(h, grid.shape).astype(np.float32))


def check_heights(heights, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Return ``heights`` (m) as float64 after checking shape, finiteness and sign.

    Raises :class:`InputError` naming the first bad value and its index.
    """
    h = np.asarray(heights)
    if h.dtype.kind not in "iuf":
        raise InputError(f"height raster must be numeric, got dtype {h.dtype}")
    h = h.astype(np.float64)
    if shape is not None and h.shape != tuple(shape):
        raise InputError(f"height raster has shape {h.shape}, expected {tuple(shape)} like the labels")
    for bad, what in ((~np.isfinite(h), "a non-finite height"), (h < 0, "a negative height")):
        if bad.any():
            idx = tuple(int(k) for k in np.argwhere(bad)[0])
            raise InputError(
                f"height raster holds {what} {h[idx]!r} m at index {idx} "
                f"({int(np.count_nonzero(bad))} such cell(s)); heights must be finite and >= 0 m"
            )
    return h


# --------------------------------------------------------------------------------------------
# Raster I/O
# --------------------------------------------------------------------------------------------


def read_raster(path: str | os.PathLike, *, cell_size: float = 2.0, x0: float = 0.0, y0: float = 0.0,
                crs: str | None = None, shape: tuple[int, int] | None = None) -> tuple[np.ndarray, Grid]:
    """Read a single-band raster as a grid-ordered array and its :class:`~landsite.grid.Grid`.

    Parameters
    ----------
    path : path-like
        A GeoTIFF (``.tif``/``.tiff``) or a ``.npy`` array. A GeoTIFF carries its own georeferencing
        (a north-up file is flipped into grid order; float nodata becomes NaN). A ``.npy`` holds the
        array already in grid order (row 0 south) and has no georeferencing.
    cell_size, x0, y0, crs
        Georeferencing of a ``.npy`` array: cell edge (m), south-west corner (m) and CRS. Ignored for
        GeoTIFF.
    shape : (rows, cols), optional
        The shape the raster must have, checked from its header before its cells are read; without
        it a raster may have at most :data:`MAX_RASTER_CELLS` cells.

    Returns
    -------
    array : (rows, cols) ndarray
        The values in grid order.
    grid : Grid

    Raises
    ------
    InputError
        If the file does not exist or has an unknown suffix.
    FileFormatError
        If the file cannot be read, is not 2-D / single-band, or its georeferencing is rotated,
        has non-square cells, or is missing.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"raster file {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = load_npy(path, "raster", _raster_limit(shape), kinds="biuf",
                       shape=(-1, -1) if shape is None else tuple(shape))
        if arr.size > MAX_RASTER_CELLS:
            raise FileFormatError(f"raster {str(path)!r} has {arr.size} cells, more than {MAX_RASTER_CELLS}")
        return arr, Grid(x0, y0, cell_size, arr.shape[0], arr.shape[1], crs)
    if suffix in GEOTIFF_SUFFIXES:
        return _read_geotiff(path, shape)
    raise InputError(f"raster {str(path)!r}: unknown suffix {path.suffix!r}; use .tif, .tiff or .npy")


#: The most cells a raster may have when its shape is not known beforehand (8192 x 8192: 16 km at 2 m).
MAX_RASTER_CELLS = 8192 * 8192


def _raster_limit(shape: tuple[int, int] | None) -> int:
    """Largest raster file (bytes) of ``shape`` (or of :data:`MAX_RASTER_CELLS`): 8-byte cells, a
    header, and room for a GeoTIFF's tags and tiling."""
    cells = MAX_RASTER_CELLS if shape is None else int(shape[0]) * int(shape[1])
    return 8 * cells + 16 * MiB


def _read_geotiff(path: Path, shape: tuple[int, int] | None = None) -> tuple[np.ndarray, Grid]:
    rasterio = require("rasterio", "geo")
    Affine = require("rasterio.transform", "geo").Affine

    with open_regular(path, "GeoTIFF", _raster_limit(shape)):
        pass  # a regular file of a plausible size: only then does GDAL open it
    try:
        with rasterio.open(path) as src:
            if src.count != 1:
                raise FileFormatError(f"GeoTIFF {str(path)!r} has {src.count} bands, expected 1")
            if shape is not None and (src.height, src.width) != tuple(shape):
                raise FileFormatError(f"GeoTIFF {str(path)!r} is {src.height} x {src.width} cells, expected "
                                      f"{shape[0]} x {shape[1]}")
            if src.height * src.width > MAX_RASTER_CELLS:
                raise FileFormatError(f"GeoTIFF {str(path)!r} is {src.height} x {src.width} cells, more "
                                      f"than {MAX_RASTER_CELLS}")
            t = src.transform
            arr = src.read(1)
            nodata = src.nodata
            crs = src.crs.to_string() if src.crs else None
    except rasterio.errors.RasterioError as exc:
        raise FileFormatError(f"cannot read GeoTIFF {str(path)!r}: {exc}") from None
    if t == Affine.identity() and crs is None:
        raise FileFormatError(f"GeoTIFF {str(path)!r} has no georeferencing (no geotransform)")
    if t.b != 0 or t.d != 0:
        raise FileFormatError(f"GeoTIFF {str(path)!r} has a rotated geotransform {tuple(t)[:6]}")
    if t.a <= 0 or not math.isclose(t.a, abs(t.e), rel_tol=1e-9):
        raise FileFormatError(
            f"GeoTIFF {str(path)!r} has non-square or mirrored cells {t.a!r} x {t.e!r}; expected s x -s"
        )
    if nodata is not None and arr.dtype.kind == "f":
        arr = np.where(arr == nodata, np.nan, arr)
    rows, cols = arr.shape
    if t.e < 0:  # north-up: row 0 at the north edge
        arr = to_north_up(arr)
        y0 = t.f + t.e * rows
    else:  # south-up file: already in grid order
        y0 = t.f
    return np.ascontiguousarray(arr), Grid(float(t.c), float(y0), float(t.a), rows, cols, crs)


def write_geotiff(path: str | os.PathLike, array, grid: Grid, *, nodata: float | None = None) -> Path:
    """Write a grid-ordered (rows, cols) layer as a north-up single-band GeoTIFF, atomically.

    The geotransform is ``grid.geotransform()`` and the CRS ``grid.crs`` (none for a local frame).
    Booleans are written as uint8, float16 as float32; other dtypes are kept. Returns the path.
    """
    rasterio = require("rasterio", "geo")
    Affine = require("rasterio.transform", "geo").Affine

    arr = grid.check_layer(array, "raster layer")
    if arr.ndim != 2:
        raise InputError(f"raster layer must be 2-D (rows, cols), got shape {arr.shape}")
    if arr.dtype == bool:
        arr = arr.astype(np.uint8)
    elif arr.dtype == np.float16:
        arr = arr.astype(np.float32)
    elif arr.dtype.kind not in "iuf":
        raise InputError(f"cannot write a raster of dtype {arr.dtype}")
    path = Path(path)
    with atomic_path(path) as tmp, rasterio.open(
        tmp, "w", driver="GTiff", height=grid.rows, width=grid.cols, count=1, dtype=arr.dtype,
        crs=grid.crs, transform=Affine.from_gdal(*grid.geotransform()), nodata=nodata,
        compress="deflate",
    ) as dst:
        dst.write(np.ascontiguousarray(to_north_up(arr)), 1)
    return path

