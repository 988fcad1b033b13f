"""From one frame's class probabilities to per-cell pixel counts (paper eqs. 8-9).

For every pixel (m, n) of a frame, the landing fitness is p[m, n] = sum_c w_c P[c, m, n] with the
label table's weights w_c (``landsite.labels.WEIGHTS``; truth never uses them). Each pixel is
back-projected with its planar depth and the frame's camera-to-world transform
(``landsite.sensing.camera.back_project_image``) and falls in the grid cell below its world point
(``landsite.grid.Grid.world_to_flat``); pixels with no valid depth or outside the area are dropped.
Per touched cell, N_pc counts its pixels and N_p those with p > ``threshold``; a view of a cell
succeeds when N_p / N_pc > rho (:func:`trial_outcome`, the one statement of that rule). The same pass
gives each cell its sensed surface height (m above the ground the frame sees, ``ground.frame_ground``: never
the navigation altitude): the ``min_points``-th highest back-projected point in it (1: the highest;
more: a few stray points, such as rays grazing a corner exactly, cannot raise it), which the planner
uses to raise its obstacle map where the prior DSM is stale. For its height,
a point counts in the cell of the point :data:`SURFACE_STEP` beyond it along its ray, inside the
surface it hit: in a 2.5-D city walls stand on cell edges, and a point on a wall belongs to the
wall's cell, not to the street in front of it. A point within :data:`CORNER_TOLERANCE` of a cell
corner (a ray grazing the vertical edge of a block exactly) could be any of the four cells' and
gives no height.

:func:`count_cells` does all of this in one compiled pass over the frame (it also validates P);
:func:`pixel_fitness`, :func:`pixel_cells` and :func:`pixel_heights` are the plain NumPy statements of
the same steps.

>>> import numpy as np
>>> from landsite.grid import Grid
>>> from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world
>>> k = Intrinsics.from_hfov(64, 48, np.pi / 2)           # fx = 32 px
>>> pose = BodyPose(20.0, 20.0, 16.0)                      # nadir, 16 m up: GSD 0.5 m
>>> frame = Frame(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 16.0, np.float32),
...               camera_to_world(pose), k, 0.0, 16.0, pose)
>>> p = np.zeros((12, 48, 64), np.float32); p[3] = 1.0    # all sidewalk (w = 0.8)
>>> counts = count_cells(frame, p, Grid(0.0, 0.0, 2.0, 20, 20))
>>> len(counts), int(counts.n_pc.sum()), int(counts.n_pc.max()), view_outcomes(counts, 0.99).all()
(192, 3072, 16, np.True_)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from landsite.errors import GeometryError, InputError
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, WEIGHTS
from landsite.sensing.camera import Frame, back_project_image
from landsite.sensing.ground import frame_ground

#: Planar depth (m) beyond a hit at which its height is attributed to a cell (inside the surface hit).
SURFACE_STEP = 0.001
#: Distance (m, along x and along y) from a cell corner within which a point gives no height.
CORNER_TOLERANCE = 1e-4


@dataclass(frozen=True)
class CellCounts:
    """Pixel counts of one frame over the cells it touched.

    Attributes
    ----------
    cells : (n,) int64
        Flat cell ids ``i * cols + j``, ascending, each once.
    n_pc : (n,) int32
        Pixels that fell in each cell (N_pc).
    n_p : (n,) int32
        Of those, pixels with fitness p > threshold (N_p).
    frame_id : int
        The frame the counts come from.
    surface_z : (n,) float32
        The cell's sensed surface height in this frame (m above the frame's ground, ``frame_ground``):
        the ``min_points``-th highest back-projected point whose surface lies in it (see
        :data:`SURFACE_STEP`); NaN where fewer points do (or heights were not computed).
    n_surface : (n,) int32
        The points whose surface lies in each cell.
    """

    cells: np.ndarray
    n_pc: np.ndarray
    n_p: np.ndarray
    frame_id: int
    surface_z: np.ndarray | None = None
    n_surface: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.surface_z is None:
            object.__setattr__(self, "surface_z", np.full(self.cells.shape, np.nan, dtype=np.float32))
        if self.n_surface is None:
            object.__setattr__(self, "n_surface", np.zeros(self.cells.shape, dtype=np.int32))

    def __len__(self) -> int:
        return int(self.cells.size)


def check_probabilities(p: np.ndarray, frame: Frame, tolerance: float = 1e-3) -> np.ndarray:
    """Check class probabilities P against a frame; return them as a C-contiguous float32 array.

    Parameters
    ----------
    p : (C, H, W) float32
        Class probabilities per pixel, C = ``landsite.labels.NUM_CLASSES``, (H, W) the frame's.
    frame : Frame
    tolerance : float
        Allowed |sum_c P[c] - 1| per pixel.

    Raises
    ------
    InputError
        Naming the dtype or shape that does not match, or the first pixel (row, column) whose
        probabilities are not finite, negative, or do not sum to 1.
    """
    _check_layout(p, frame)
    p = np.ascontiguousarray(p)
    total = p.sum(axis=0, dtype=np.float64)
    bad = ~(np.abs(total - 1.0) <= tolerance) | (p.min(axis=0) < 0)
    if bad.any():
        _raise_bad_pixel(p, bad, tolerance)
    return p


def _check_layout(p: np.ndarray, frame: Frame) -> None:
    if not isinstance(frame, Frame):
        raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
    if not isinstance(p, np.ndarray):
        raise InputError(f"class probabilities must be a NumPy array, got {type(p).__name__}")
    if p.dtype != np.float32:
        raise InputError(f"class probabilities must be float32, got {p.dtype}")
    expected = (NUM_CLASSES, *frame.shape)
    if p.shape != expected:
        raise InputError(
            f"class probabilities have shape {p.shape}, expected {expected} "
            f"({NUM_CLASSES} classes x the frame's {frame.shape[0]} x {frame.shape[1]} pixels; "
            f"frame {frame.frame_id})"
        )


def _raise_bad_pixel(p: np.ndarray, bad: np.ndarray, tolerance: float) -> None:
    v, u = (int(k) for k in np.argwhere(bad)[0])
    col = p[:, v, u].astype(np.float64)
    n_bad = int(np.count_nonzero(bad))
    if not np.all(np.isfinite(col)):
        why = "hold NaN or inf"
    elif col.min() < 0:
        why = f"hold a negative value {col.min():.6g}"
    else:
        why = f"sum to {col.sum():.6g}, not 1 within {tolerance:g}"
    raise InputError(f"class probabilities at pixel (row {v}, column {u}) {why}; "
                     f"{n_bad} pixel(s) are bad")


def pixel_fitness(p: np.ndarray, weights: np.ndarray = WEIGHTS) -> np.ndarray:
    """Per-pixel landing fitness p = sum_c w_c P[c] (paper eq. 8).

    Parameters
    ----------
    p : (C, H, W) float array
        Class probabilities.
    weights : (C,) float
        Landing weight of each class (default: the label table's).

    Returns
    -------
    (H, W) float64
    """
    w = _check_weights(weights)
    p = np.asarray(p)
    if p.ndim != 3 or p.shape[0] != w.size:
        raise InputError(f"class probabilities must be ({w.size}, H, W), got shape {p.shape}")
    out = np.zeros(p.shape[1:], dtype=np.float64)
    for c in range(w.size):  # same order and precision as the compiled kernel
        out += w[c] * p[c].astype(np.float64)
    return out


def pixel_cells(frame: Frame, grid: Grid) -> np.ndarray:
    """Flat cell id of every pixel of ``frame`` (back-projected with depth and pose), -1 if dropped.

    Returns
    -------
    (H, W) int64
        ``i * cols + j`` of the cell under each pixel's world point; -1 where the depth is NaN or the
        point is outside the grid.
    """
    with np.errstate(invalid="ignore"):  # inf depth: inf * 0 is NaN, and NaN drops
        pts = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
        return grid.world_to_flat(pts[..., 0], pts[..., 1])


def pixel_heights(frame: Frame, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Height (m) of every pixel's back-projected point above the frame's ground, and the cell its
    surface lies in.

    Returns ``(cells, z)``, both (H, W): int64 flat ids of the cell under the point
    :data:`SURFACE_STEP` beyond the hit along the ray (-1 where dropped, or within
    :data:`CORNER_TOLERANCE` of a cell corner), and float64 height of the hit itself above
    ``frame_ground(frame)`` (NaN where the depth is NaN).
    """
    with np.errstate(invalid="ignore"):
        hit = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
        beyond = back_project_image(frame.depth.astype(np.float64) + SURFACE_STEP, frame.t_world_camera,
                                    frame.intrinsics)
        s = grid.cell_size
        gx, gy = (hit[..., 0] - grid.x0) / s, (hit[..., 1] - grid.y0) / s
        corner = ((np.abs(gx - np.round(gx)) * s < CORNER_TOLERANCE)
                  & (np.abs(gy - np.round(gy)) * s < CORNER_TOLERANCE))
        cells = grid.world_to_flat(beyond[..., 0], beyond[..., 1])
        return np.where(corner, -1, cells), hit[..., 2] - frame_ground(frame).at(hit[..., 0], hit[..., 1])


def expected_pixels(frame: Frame, cell_size: float) -> float:
    """Expected pixels in one cell seen at nadir from the frame's altitude: (s / GSD)^2.

    GSD = ``Intrinsics.gsd(altitude)`` (m / px) across the image; with non-square pixels the count
    is s^2 / (GSD_x GSD_y), GSD_y = altitude / fy.
    """
    h = frame.altitude
    if not h > 0:
        raise GeometryError(f"frame {frame.frame_id} has altitude {h!r} m; it must be > 0 m")
    k = frame.intrinsics
    s = float(cell_size)
    return (s / k.gsd(h)) * (s * k.fy / h)


def trial_outcome(n_p, n_pc, rho: float):
    """The trial rule (paper eq. 9): True iff N_p / N_pc > rho, i.e. N_p > rho N_pc; elementwise."""
    return np.asarray(n_p) > float(rho) * np.asarray(n_pc)


def view_outcomes(counts: CellCounts, rho: float) -> np.ndarray:
    """Outcome of each view: True iff N_p / N_pc > rho (paper eq. 9); (n,) bool."""
    rho = float(rho)
    if not 0.0 <= rho < 1.0:
        raise InputError(f"rho must be in [0, 1), got {rho!r}")
    return trial_outcome(counts.n_p, counts.n_pc, rho)


def sensed_heights(counts: CellCounts) -> tuple[np.ndarray, np.ndarray]:
    """The cells with a sensed surface height, and that height (m): ``(cells, heights)``, (n,) each."""
    keep = np.isfinite(counts.surface_z)
    return counts.cells[keep], counts.surface_z[keep]


def count_cells(frame: Frame, p: np.ndarray, grid: Grid, *, weights: np.ndarray = WEIGHTS,
                threshold: float = 0.5, tolerance: float = 1e-3, min_points: int = 1) -> CellCounts:
    """Per-cell pixel counts N_pc and N_p of one frame, validated and compiled.

    Parameters
    ----------
    frame : Frame
        Its depth (planar, m, NaN where nothing was hit) and camera-to-world transform place every
        pixel on the grid.
    p : (C, H, W) float32
        Class probabilities (a segmenter's output) for this frame; each pixel must sum to 1 within
        ``tolerance`` and be non-negative.
    grid : Grid
    weights : (C,) float
        Landing weights w_c (default: the label table's).
    threshold : float
        A pixel is fit when its fitness p exceeds this (paper: 0.5).
    tolerance : float
        Allowed |sum_c P[c] - 1|.
    min_points : int
        A cell's sensed surface height is its ``min_points``-th highest point (1: the highest), 1..64.

    Returns
    -------
    CellCounts
        The touched cells (ascending flat ids) with N_pc, N_p and their sensed surface height.

    Raises
    ------
    InputError
        If P does not match the frame (dtype, shape) or a pixel's probabilities are invalid.
    """
    _check_layout(p, frame)
    w = _check_weights(weights)
    if w.size != p.shape[0]:
        raise InputError(f"{w.size} weights for {p.shape[0]} classes")
    threshold = float(threshold)
    tolerance = float(tolerance)
    if not 0.0 < threshold < 1.0:
        raise InputError(f"pixel fitness threshold must be in (0, 1), got {threshold!r}")
    if not tolerance > 0.0:
        raise InputError(f"probability tolerance must be > 0, got {tolerance!r}")
    if isinstance(min_points, bool) or not isinstance(min_points, int | np.integer) or not (
            1 <= min_points <= 64):
        raise InputError(f"min_points must be an integer in 1..64, got {min_points!r}")
    p = np.ascontiguousarray(p)
    depth = np.ascontiguousarray(frame.depth)
    k = frame.intrinsics
    t = frame.t_world_camera
    row, offset = frame_ground(frame).height_row(t)
    n_pc, n_p, top, n_z, bbox, n_bad = _count_kernel(
        p, depth, w, np.ascontiguousarray(t[:3, :3]), np.ascontiguousarray(t[:3, 3]), row, offset,
        k.fx, k.fy, k.cx, k.cy, float(grid.x0), float(grid.y0), float(grid.cell_size),
        grid.rows, grid.cols, threshold, tolerance, SURFACE_STEP, CORNER_TOLERANCE, int(min_points))
    if n_bad:
        total = p.sum(axis=0, dtype=np.float64)
        _raise_bad_pixel(p, ~(np.abs(total - 1.0) <= tolerance) | (p.min(axis=0) < 0), tolerance)
    cells, cpc, cp, cz, cnz = _compact(n_pc, n_p, top, n_z, bbox[0], bbox[1], bbox[2], bbox[3],
                                       grid.cols)
    return CellCounts(cells, cpc, cp, int(frame.frame_id), cz, cnz)


def _check_weights(weights) -> np.ndarray:
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any((w < 0) | (w > 1)):
        raise InputError(f"landing weights must be a 1-d array of values in [0, 1], got {weights!r}")
    return w


@numba.njit(cache=True, nogil=True)
def _count_kernel(p, depth, w, r, t, hrow, hoff, fx, fy, cx, cy, x0, y0, s, rows, cols, threshold,
                  tolerance, step, corner_tol, rank):  # pragma: no cover - compiled
    """One pass over the rows: validate P and compute fitness, back-project, count into dense arrays.

    The arithmetic is that of ``back_project_image`` and ``Grid.world_to_flat`` (same operations in
    the same order, float64); a point's height above the ground is ``hrow . (x_c, y_c, d) + hoff``
    (``GroundPlane.height_row``). Returns dense (rows * cols,) int32 N_pc and N_p, the ``rank``
    highest point heights per cell ((rank, rows * cols) float64, descending, -inf where fewer) and
    the int32 count
    of points per cell (each point in the cell ``step`` m of depth beyond it, none within
    ``corner_tol`` of a cell corner: ``pixel_heights``), the
    touched bounding box (i0, i1, j0, j1) (inclusive; empty when i0 > i1), and the number of invalid
    pixels.
    """
    n_classes, height, width = p.shape
    n_pc = np.zeros(rows * cols, dtype=np.int32)
    n_p = np.zeros(rows * cols, dtype=np.int32)
    top = np.full((rank, rows * cols), -np.inf)
    n_z = np.zeros(rows * cols, dtype=np.int32)
    zw = np.empty(width)
    hcell = np.empty(width, dtype=np.int64)
    total = np.empty(width)
    fit = np.empty(width)
    lowest = np.empty(width)
    cell = np.empty(width, dtype=np.int64)
    good = np.empty(width, dtype=np.int32)
    xr = np.empty(width)
    for u in range(width):
        xr[u] = (u - cx) / fx
    fi_lo, fi_hi, fj_lo, fj_hi = np.inf, -np.inf, np.inf, -np.inf
    n_bad = 0
    for v in range(height):
        for u in range(width):  # class sums, fitness and smallest probability of each pixel
            x = np.float64(p[0, v, u])
            total[u] = x
            fit[u] = w[0] * x
            lowest[u] = x
        for c in range(1, n_classes):
            wc = w[c]
            for u in range(width):
                x = np.float64(p[c, v, u])
                total[u] += x
                fit[u] += wc * x
                lowest[u] = min(lowest[u], x)
        yr = (v - cy) / fy
        for u in range(width):  # back-projection and cell index, branch-free where possible
            valid = (abs(total[u] - 1.0) <= tolerance) & (lowest[u] >= 0.0)  # False for NaN
            n_bad += 0 if valid else 1
            d = np.float64(depth[v, u])
            xc = xr[u] * d
            yc = yr * d
            xw = r[0, 0] * xc + r[0, 1] * yc + r[0, 2] * d + t[0]
            yw = r[1, 0] * xc + r[1, 1] * yc + r[1, 2] * d + t[1]
            zw[u] = hrow[0] * xc + hrow[1] * yc + hrow[2] * d + hoff
            d2 = d + step  # just beyond the hit, inside the surface: the cell its height belongs to
            xc2 = xr[u] * d2
            yc2 = yr * d2
            hj = math.floor((r[0, 0] * xc2 + r[0, 1] * yc2 + r[0, 2] * d2 + t[0] - x0) / s)
            hi = math.floor((r[1, 0] * xc2 + r[1, 1] * yc2 + r[1, 2] * d2 + t[1] - y0) / s)
            gx = (xw - x0) / s
            gy = (yw - y0) / s
            off_corner = ((abs(gx - np.round(gx)) * s >= corner_tol)
                          | (abs(gy - np.round(gy)) * s >= corner_tol))
            hok = valid & (d > 0.0) & (hi >= 0.0) & (hi < rows) & (hj >= 0.0) & (hj < cols) & off_corner
            hi = hi if hok else 0.0
            hj = hj if hok else 0.0
            hcell[u] = np.int64(hi) * cols + np.int64(hj) if hok else -1
            fj = math.floor((xw - x0) / s)
            fi = math.floor((yw - y0) / s)
            ok = valid & (d > 0.0) & (fi >= 0.0) & (fi < rows) & (fj >= 0.0) & (fj < cols)
            fi = fi if ok else 0.0
            fj = fj if ok else 0.0
            cell[u] = np.int64(fi) * cols + np.int64(fj) if ok else -1
            good[u] = 1 if fit[u] > threshold else 0
            if ok:
                fi_lo = min(fi_lo, fi)
                fi_hi = max(fi_hi, fi)
                fj_lo = min(fj_lo, fj)
                fj_hi = max(fj_hi, fj)
        for u in range(width):
            k = cell[u]
            if k >= 0:
                n_pc[k] += 1
                n_p[k] += good[u]
            k = hcell[u]
            if k >= 0:
                n_z[k] += 1
                z = zw[u]
                for q in range(rank):  # insert into the cell's descending top ``rank``
                    if z > top[q, k]:
                        z, top[q, k] = top[q, k], z
    if fi_hi < 0.0:
        return n_pc, n_p, top, n_z, (rows, -1, cols, -1), n_bad
    return n_pc, n_p, top, n_z, (int(fi_lo), int(fi_hi), int(fj_lo), int(fj_hi)), n_bad


@numba.njit(cache=True, nogil=True)
def _compact(n_pc, n_p, top, n_z, i0, i1, j0, j1, cols):  # pragma: no cover - compiled
    """Touched cells of the dense counts inside the bounding box, in ascending flat order.

    Heights whose cell no pixel fell in (N_pc = 0) are left out; a touched cell with fewer height
    points than the rank gets NaN.
    """
    rank = top.shape[0]
    n = 0
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            if n_pc[i * cols + j] > 0:
                n += 1
    cells = np.empty(n, dtype=np.int64)
    cpc = np.empty(n, dtype=np.int32)
    cp = np.empty(n, dtype=np.int32)
    cz = np.empty(n, dtype=np.float32)
    cnz = np.empty(n, dtype=np.int32)
    m = 0
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            k = i * cols + j
            if n_pc[k] > 0:
                cells[m] = k
                cpc[m] = n_pc[k]
                cp[m] = n_p[k]
                cz[m] = top[rank - 1, k] if n_z[k] >= rank else np.nan
                cnz[m] = n_z[k]
                m += 1
    return cells, cpc, cp, cz, cnz
